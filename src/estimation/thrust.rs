//! The online thrust estimate: the vehicle's effective mass from the measured vertical
//! acceleration against the thrust the loop commanded, and the bounded-rate correction of the
//! thrust feed-forward it gives (issue 17, item 3; `docs/control.md`, "Online thrust estimate").
//!
//! Anchor: PX4's hover-thrust estimator (`mc_hover_thrust_estimator`), a one-state Kalman filter
//! on the vertical acceleration against the collective thrust, with an innovation gate. Here:
//!
//! - **Model.** The system's centre of mass C obeys `m ä_Cz = m g + f_z` (NED, z down), with
//!   `f_z = −u_t (R0 e3)_z` the vertical part of the thrust f0 = −u_t R0 e3 (CONVENTIONS §1).
//!   With the state `x = 1/m` the measurement is linear: `y = ä_Cz − g = f_z · x`. The caller
//!   gives the CoM's measured velocity, P0's plus the arm's share
//!   (`Vehicle::arms_first_moment_rate`), so that the arm's motion is not taken for a mass
//!   change, whatever the feed-forward mode.
//! - **Filters.** The CoM's acceleration comes from its measured velocity through a first-order
//!   low-pass of time constant τ_f (the derivative of the filtered velocity); the thrust goes
//!   through the same low-pass, after a first-order lag of the rotors' time constant plus the
//!   state's age, so that both sides of `y = f_z x` see the same delays.
//! - **Kalman filter** on x, a random walk. A sample whose innovation exceeds the gate is an
//!   outlier: the estimate holds and the filters do not take the sample. After rejections for
//!   longer than [`ThrustEstimatorConfig::reinit_after`] the filters restart from the current
//!   measurement (a jump in the measured velocity, not a change of the vehicle).
//! - **Change detection.** A payload changes x at once. The innovation's low-pass (0.2 s) is
//!   then far from zero: beyond [`ThrustEstimatorConfig::change_threshold`] the variance is set
//!   back to its initial value, and the filter re-converges in a fraction of a second instead of
//!   its slow steady-state time constant.
//! - **Correction.** The thrust feed-forward is multiplied by the applied scale s, which follows
//!   m̂ / m_file at most [`ThrustEstimatorConfig::max_rate`] per second, within
//!   [`ThrustEstimatorConfig::min_scale`, `max_scale`], once σ_m / m̂ is below
//!   [`ThrustEstimatorConfig::apply_below`].
//!
//! Pure: no clock, no I/O; each sample carries its own time stamp. Allocation-free, `Copy`.

use crate::vehicle::GRAVITY;

/// Settings of the thrust estimator. Defaults are the values measured in `docs/control.md`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustEstimatorConfig {
    /// Time constant τ_f of the low-pass on both sides of the measurement [s], default 0.05.
    pub filter_time_constant: f64,
    /// σ of the filtered vertical acceleration per sample [m/s²], default 0.3: the measured
    /// state's velocity noise through the filter (about 0.2 at 1 cm/s) plus what the model
    /// leaves out.
    pub accel_noise: f64,
    /// Random walk of the mass, relative [1/√s], default 7e-4: with the other defaults a
    /// steady-state time constant of about 2 s on the paper's vehicle.
    pub process_noise: f64,
    /// σ of the first estimate, relative to the file's mass [-], default 0.1.
    pub initial_std: f64,
    /// Innovation gate [σ of the innovation], default 5: beyond it a sample is an outlier.
    pub gate: f64,
    /// Rejections in a row for this long restart the filters from the measurement [s],
    /// default 0.1.
    pub reinit_after: f64,
    /// Warm-up after a (re)start of the filters: samples filter but do not update [s],
    /// default 0.15 (three filter time constants).
    pub warm_up: f64,
    /// |low-pass of the innovation| beyond this is a change of the vehicle (a payload): the
    /// variance goes back to its initial value [m/s²], default 0.3 (about 3 % of the mass).
    pub change_threshold: f64,
    /// Time constant of that low-pass [s], default 0.2.
    pub change_time_constant: f64,
    /// The correction is applied once σ_m / m̂ is below this [-], default 0.02.
    pub apply_below: f64,
    /// Largest rate of the applied scale [1/s], default 0.1: the thrust feed-forward moves by
    /// at most 10 % of the file's weight per second (`docs/control.md` says why that is safe
    /// with the position PD of eq. 3–4).
    pub max_rate: f64,
    /// The applied scale's range [-], defaults 0.8 and 1.3: the realistic model's mass differs
    /// by ±5 % per body, and a payload may add up to what leaves 10 % of the rotors' thrust.
    pub min_scale: f64,
    pub max_scale: f64,
}

impl Default for ThrustEstimatorConfig {
    fn default() -> Self {
        Self {
            filter_time_constant: 0.05,
            accel_noise: 0.3,
            process_noise: 7e-4,
            initial_std: 0.1,
            gate: 5.0,
            reinit_after: 0.1,
            warm_up: 0.15,
            change_threshold: 0.3,
            change_time_constant: 0.2,
            apply_below: 0.02,
            max_rate: 0.1,
            min_scale: 0.8,
            max_scale: 1.3,
        }
    }
}

/// One sample for the estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustSample {
    /// Time of the measured state [s] (a repeated stamp is no new sample).
    pub stamp: f64,
    /// Measured vertical velocity of the system's CoM [m/s] (world z, down): P0's plus the
    /// arm's share, `Σ m_i ż_i / m_s`.
    pub vc_z: f64,
    /// Vertical part of the thrust the loop commanded, `f_z = −u_t (R0 e3)_z` [N] (negative:
    /// up), with the measured attitude.
    pub thrust_z: f64,
    /// Delay from command to measured response beyond the filters [s]: the rotors' time
    /// constant plus the state's age.
    pub lag: f64,
    /// The vehicle flies free (airborne, not taking off or landing, state fresh): only then
    /// does the sample update the estimate.
    pub airborne: bool,
}

/// What the estimator did with a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThrustUpdate {
    /// The estimate took the sample.
    Updated,
    /// Filters warming up after a (re)start.
    WarmingUp,
    /// Not airborne, no new sample, or a non-finite input: the estimate holds.
    Held,
    /// The innovation was beyond the gate: an outlier, held.
    Rejected,
}

/// The estimator: constant settings and the file's mass, the filters' state, the Kalman
/// filter's estimate and variance, and the applied correction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrustEstimator {
    config: ThrustEstimatorConfig,
    /// The vehicle file's total mass [kg].
    file_mass: f64,
    /// The filters hold a state (they restart after a hold).
    running: bool,
    last_stamp: f64,
    /// Since when the filters run [s].
    started: f64,
    /// Filtered velocity [m/s], lagged thrust [N], filtered thrust [N], filtered acceleration
    /// [m/s²].
    v_f: f64,
    f_lag: f64,
    h_f: f64,
    a_f: f64,
    /// x = 1/m [1/kg] and its variance.
    x: f64,
    p: f64,
    /// Low-pass of the innovation [m/s²].
    nu_f: f64,
    /// Rejected for this long in a row [s].
    rejected_for: f64,
    /// The applied scale of the thrust feed-forward [-].
    scale: f64,
    /// Counters: samples taken, outliers rejected, changes detected, filter restarts.
    pub updates: u64,
    pub rejections: u64,
    pub changes: u32,
    pub restarts: u32,
}

impl ThrustEstimator {
    /// A new estimator for a vehicle of `file_mass` [kg]: the estimate starts at the file's
    /// mass, the scale at 1.
    ///
    /// ```
    /// # use pam_station::estimation::thrust::{ThrustEstimator, ThrustEstimatorConfig};
    /// let e = ThrustEstimator::new(1.568, ThrustEstimatorConfig::default());
    /// assert!((e.mass() - 1.568).abs() < 1e-12);
    /// assert!((e.mass_std() - 0.1568).abs() < 1e-9); // 10 % at first
    /// assert_eq!(e.scale(), 1.0);
    /// ```
    pub fn new(file_mass: f64, config: ThrustEstimatorConfig) -> Self {
        let m = if file_mass.is_finite() && file_mass > 0.0 {
            file_mass
        } else {
            1.0
        };
        let x = 1.0 / m;
        Self {
            config,
            file_mass: m,
            running: false,
            last_stamp: f64::NEG_INFINITY,
            started: 0.0,
            v_f: 0.0,
            f_lag: 0.0,
            h_f: 0.0,
            a_f: 0.0,
            x,
            p: Self::initial_variance(&config, x),
            nu_f: 0.0,
            rejected_for: 0.0,
            scale: 1.0,
            updates: 0,
            rejections: 0,
            changes: 0,
            restarts: 0,
        }
    }

    /// The variance of x = 1/m for a relative σ of the mass: σ_x = x σ_m/m (δx = −δm/m²).
    fn initial_variance(config: &ThrustEstimatorConfig, x: f64) -> f64 {
        (x * config.initial_std).powi(2)
    }

    pub fn config(&self) -> &ThrustEstimatorConfig {
        &self.config
    }

    /// The effective mass m̂ = 1/x [kg]: the mass that the thrust, as commanded, accelerates
    /// as measured (a low thrust constant reads as more mass).
    pub fn mass(&self) -> f64 {
        1.0 / self.x
    }

    /// σ of m̂ [kg], to first order: σ_m = σ_x / x².
    pub fn mass_std(&self) -> f64 {
        self.p.sqrt() / (self.x * self.x)
    }

    /// The applied scale of the thrust feed-forward [-] (1: the file's mass).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// The applied correction, `scale − 1` [-] (0.02: the feed-forward is 2 % above the file's).
    pub fn correction(&self) -> f64 {
        self.scale - 1.0
    }

    /// Stops the filters: the estimate holds; the next sample restarts them.
    fn hold(&mut self) {
        self.running = false;
        self.rejected_for = 0.0;
    }

    /// Restarts the filters at a sample: velocity and thrust as they are, zero acceleration.
    fn restart(&mut self, s: &ThrustSample) {
        self.running = true;
        self.started = s.stamp;
        self.last_stamp = s.stamp;
        self.v_f = s.vc_z;
        self.f_lag = s.thrust_z;
        self.h_f = s.thrust_z;
        self.a_f = 0.0;
        self.nu_f = 0.0;
        self.rejected_for = 0.0;
        self.restarts += 1;
    }

    /// Takes one sample. Allocation-free; a non-finite input holds the estimate and never
    /// reaches it.
    pub fn update(&mut self, s: &ThrustSample) -> ThrustUpdate {
        let finite = [s.stamp, s.vc_z, s.thrust_z, s.lag]
            .iter()
            .all(|v| v.is_finite());
        if !finite || !s.airborne {
            self.hold();
            return ThrustUpdate::Held;
        }
        if !self.running {
            self.restart(s);
            return ThrustUpdate::WarmingUp;
        }
        let dt = s.stamp - self.last_stamp;
        if !(dt > 0.0) {
            // The same state again (or out of order): nothing new to learn.
            return ThrustUpdate::Held;
        }
        if dt > 4.0 * self.config.filter_time_constant {
            // A gap as long as the filters' memory: start them again.
            self.restart(s);
            return ThrustUpdate::WarmingUp;
        }
        let c = self.config;
        // First-order filters, discretised as x += dt/(τ + dt) (u − x): the thrust's lag,
        // then the same low-pass on both sides of y = f_z x.
        let alpha_lag = dt / (s.lag.max(0.0) + dt);
        let alpha = dt / (c.filter_time_constant + dt);
        let f_lag = self.f_lag + alpha_lag * (s.thrust_z - self.f_lag);
        let v_f = self.v_f + alpha * (s.vc_z - self.v_f);
        // The derivative of the filtered velocity is the filtered acceleration.
        let a_f = (v_f - self.v_f) / dt;
        let h_f = self.h_f + alpha * (f_lag - self.h_f);
        self.last_stamp = s.stamp;

        // Predict: x is a random walk of relative intensity `process_noise`.
        let q = (c.process_noise * self.x).powi(2);
        let p = self.p + q * dt;
        // The measurement y = ä_Cz − g = f_z x (module docs).
        let y = a_f - GRAVITY;
        let h = h_f;
        let nu = y - h * self.x;
        let r = c.accel_noise * c.accel_noise;
        let s_var = h * h * p + r;
        let warming = s.stamp - self.started < c.warm_up;
        if !warming && nu * nu > c.gate * c.gate * s_var {
            // An outlier: the filters do not take the sample either.
            self.p = p;
            self.rejections += 1;
            self.rejected_for += dt;
            if self.rejected_for > c.reinit_after {
                self.restart(s);
            }
            return ThrustUpdate::Rejected;
        }
        self.rejected_for = 0.0;
        self.f_lag = f_lag;
        self.v_f = v_f;
        self.a_f = a_f;
        self.h_f = h_f;
        if warming {
            self.p = p;
            return ThrustUpdate::WarmingUp;
        }
        // A change of the vehicle shows as an innovation that stays away from zero.
        let beta = dt / (c.change_time_constant + dt);
        self.nu_f += beta * (nu - self.nu_f);
        let mut p = p;
        let p0 = Self::initial_variance(&c, self.x);
        if self.nu_f.abs() > c.change_threshold && p < p0 {
            p = p0;
            self.nu_f = 0.0;
            self.changes += 1;
        }
        // Kalman update (scalar).
        let s_var = h * h * p + r;
        let k = p * h / s_var;
        let x = self.x + k * nu;
        let p = (1.0 - k * h) * p;
        // x = 1/m stays in a sane band of the file's mass (a tenth to ten times): beyond it the
        // data are not of this vehicle; keep the old estimate.
        let x_file = 1.0 / self.file_mass;
        if x.is_finite() && p.is_finite() && p > 0.0 && x > 0.1 * x_file && x < 10.0 * x_file {
            self.x = x;
            self.p = p;
        }
        self.updates += 1;
        ThrustUpdate::Updated
    }

    /// Moves the applied scale toward m̂ / m_file by at most `max_rate · dt`, within the
    /// configured range, once the estimate is good enough; with `enabled` false, back toward 1
    /// at the same rate. Returns the scale.
    ///
    /// ```
    /// # use pam_station::estimation::thrust::{ThrustEstimator, ThrustEstimatorConfig};
    /// let mut e = ThrustEstimator::new(1.5, ThrustEstimatorConfig::default());
    /// // The first estimate is too uncertain (10 %) to be applied: the scale stays.
    /// assert_eq!(e.apply(0.002, true), 1.0);
    /// ```
    pub fn apply(&mut self, dt: f64, enabled: bool) -> f64 {
        let c = &self.config;
        let m = self.mass();
        let target = if !enabled {
            1.0
        } else if self.mass_std() < c.apply_below * m {
            (m / self.file_mass).clamp(c.min_scale, c.max_scale)
        } else {
            // Not yet known well enough: hold what is applied.
            self.scale
        };
        let step = c.max_rate * dt.clamp(0.0, 0.1);
        self.scale += (target - self.scale).clamp(-step, step);
        self.scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vehicle of true mass `m` hovering with thrust `f_z` [N], observed without noise: the
    /// velocity integrates (g + f_z/m) exactly.
    struct ToyPlant {
        m: f64,
        v: f64,
        t: f64,
    }

    impl ToyPlant {
        fn step(&mut self, f_z: f64, dt: f64) {
            self.v += (GRAVITY + f_z / self.m) * dt;
            self.t += dt;
        }
        fn sample(&self, f_z: f64) -> ThrustSample {
            ThrustSample {
                stamp: self.t,
                vc_z: self.v,
                thrust_z: f_z,
                lag: 0.0,
                airborne: true,
            }
        }
    }

    /// A thrust that keeps the velocity near zero (a PD on velocity), plus a wobble that
    /// excites the filter.
    fn thrust(plant: &ToyPlant, m_file: f64) -> f64 {
        -m_file * GRAVITY + 2.0 * plant.v + 0.5 * (7.0 * plant.t).sin()
    }

    #[test]
    fn converges_to_the_true_mass_on_synthetic_data() {
        let (m_file, m_true, dt) = (1.568, 1.62, 0.002);
        let mut e = ThrustEstimator::new(m_file, ThrustEstimatorConfig::default());
        let mut plant = ToyPlant {
            m: m_true,
            v: 0.0,
            t: 0.0,
        };
        for _ in 0..2500 {
            let f = thrust(&plant, m_file);
            plant.step(f, dt);
            e.update(&plant.sample(f));
            e.apply(dt, true);
        }
        // 5 s: the estimate within 0.1 % and its σ honest; the scale has followed.
        assert!(
            (e.mass() - m_true).abs() < 1e-3 * m_true,
            "m̂ = {} kg, true {m_true}",
            e.mass()
        );
        assert!(e.mass_std() < 0.01 * m_true && (e.mass() - m_true).abs() < 3.0 * e.mass_std());
        assert!((e.scale() - m_true / m_file).abs() < 1e-3, "{}", e.scale());
        assert_eq!(e.rejections, 0);
    }

    #[test]
    fn a_payload_step_is_found_within_a_second() {
        let (m_file, dt) = (1.568, 0.002);
        let mut e = ThrustEstimator::new(m_file, ThrustEstimatorConfig::default());
        let mut plant = ToyPlant {
            m: m_file,
            v: 0.0,
            t: 0.0,
        };
        let run = |e: &mut ThrustEstimator, plant: &mut ToyPlant, ticks: usize| {
            for _ in 0..ticks {
                let f = thrust(plant, m_file);
                plant.step(f, dt);
                e.update(&plant.sample(f));
            }
        };
        run(&mut e, &mut plant, 2500);
        assert!((e.mass() - m_file).abs() < 2e-3);
        plant.m += 0.1;
        run(&mut e, &mut plant, 500);
        assert!(e.changes >= 1, "the step is detected");
        assert!(
            (e.mass() - plant.m).abs() < 0.005,
            "1 s after a 0.1 kg step: m̂ = {} kg, true {}",
            e.mass(),
            plant.m
        );
    }

    #[test]
    fn holds_on_nan_and_rejects_a_jump() {
        let (m_file, dt) = (1.568, 0.002);
        let mut e = ThrustEstimator::new(m_file, ThrustEstimatorConfig::default());
        let mut plant = ToyPlant {
            m: 1.6,
            v: 0.0,
            t: 0.0,
        };
        for _ in 0..2500 {
            let f = thrust(&plant, m_file);
            plant.step(f, dt);
            e.update(&plant.sample(f));
        }
        let (m, sd) = (e.mass(), e.mass_std());
        // NaN anywhere: held, nothing non-finite gets in.
        for bad in [
            ThrustSample {
                vc_z: f64::NAN,
                ..plant.sample(-15.0)
            },
            ThrustSample {
                thrust_z: f64::INFINITY,
                ..plant.sample(-15.0)
            },
            ThrustSample {
                stamp: f64::NAN,
                ..plant.sample(-15.0)
            },
        ] {
            assert_eq!(e.update(&bad), ThrustUpdate::Held);
            assert_eq!((e.mass(), e.mass_std()), (m, sd));
            assert!(e.apply(dt, true).is_finite());
        }
        // Back to good samples after a restart and warm-up; then a 1 m/s jump in the measured
        // velocity for one sample: rejected, and the estimate barely moves.
        for _ in 0..200 {
            let f = thrust(&plant, m_file);
            plant.step(f, dt);
            e.update(&plant.sample(f));
        }
        let before = e.mass();
        let f = thrust(&plant, m_file);
        plant.step(f, dt);
        let jump = ThrustSample {
            vc_z: plant.v + 1.0,
            ..plant.sample(f)
        };
        assert_eq!(e.update(&jump), ThrustUpdate::Rejected);
        for _ in 0..500 {
            let f = thrust(&plant, m_file);
            plant.step(f, dt);
            e.update(&plant.sample(f));
        }
        assert!((e.mass() - before).abs() < 1e-3, "{} vs {before}", e.mass());
        assert!(e.mass().is_finite() && e.mass_std().is_finite());
    }

    #[test]
    fn the_applied_scale_moves_at_a_bounded_rate_within_its_range() {
        let c = ThrustEstimatorConfig::default();
        let mut e = ThrustEstimator::new(1.0, c);
        // A confident estimate far above the range.
        e.x = 1.0 / 2.0;
        e.p = 1e-12;
        let dt = 0.002;
        let mut last = e.scale();
        for _ in 0..5000 {
            let s = e.apply(dt, true);
            assert!(s - last <= c.max_rate * dt + 1e-15);
            last = s;
        }
        assert_eq!(e.scale(), c.max_scale);
        // Off: back to 1 at the same rate.
        let s0 = e.scale();
        e.apply(1.0, false);
        assert!((s0 - e.scale() - c.max_rate * 0.1).abs() < 1e-12);
        for _ in 0..1000 {
            e.apply(0.01, false);
        }
        assert_eq!(e.scale(), 1.0);
    }

    #[test]
    fn not_airborne_never_updates() {
        let mut e = ThrustEstimator::new(1.5, ThrustEstimatorConfig::default());
        for k in 0..1000 {
            let s = ThrustSample {
                stamp: k as f64 * 0.002,
                vc_z: 0.0,
                // On the ground at idle: the ground carries the rest of the weight.
                thrust_z: -2.0,
                lag: 0.02,
                airborne: false,
            };
            assert_eq!(e.update(&s), ThrustUpdate::Held);
        }
        assert_eq!(e.mass(), 1.5);
        assert_eq!(e.updates, 0);
    }
}
