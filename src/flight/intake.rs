//! The measurement intake: what each tick reads from the links, how fresh it is, the state the
//! controller closes the loop on, and the online thrust estimate the measurements feed.

use super::sample::Sample;
use crate::control::ControlState;
use crate::estimation::thrust::{ThrustEstimator, ThrustEstimatorConfig, ThrustSample};
use crate::link::{BaseState, LinkMeasurement};
use crate::vehicle::{Vehicle, GRAVITY};
use nalgebra::Vector3;

/// What a tick measured: whether the state is fresh and every value finite, the feet on the
/// ground, the battery [V], and the attitude's roll and pitch [rad].
pub(super) struct Measured {
    pub(super) fresh: bool,
    pub(super) finite: bool,
    pub(super) on_ground: bool,
    pub(super) battery: f64,
    pub(super) roll: f64,
    pub(super) pitch: f64,
}

/// The measurement intake owns the latest measured state and the stamps it came with (its
/// staleness), the state predicted over its latency that the controller flies on, and the online
/// thrust estimate with its switch.
pub(super) struct Intake {
    /// The measured state: the estimate, or the simulator's measured state.
    state: ControlState,
    /// The state the controller closes the loop on: the measured state, predicted forward over
    /// its age with the latency compensation (`FlightConfig::lag_compensation`).
    predicted: ControlState,
    /// Stamp of the last base state received [s].
    last_state: f64,
    /// Stamp of the newest arm measurement [s].
    last_arm: f64,
    /// The online thrust estimate (`estimation::thrust`) and whether it corrects the thrust
    /// feed-forward now (`FlightConfig::thrust_estimator`).
    thrust: ThrustEstimator,
    thrust_on: bool,
}

impl Intake {
    /// At rest, nothing received yet, the thrust estimate at `vehicle`'s mass.
    pub(super) fn new(vehicle: &Vehicle, thrust_on: bool) -> Self {
        let n = vehicle.link_count();
        Self {
            state: ControlState::at_rest(n),
            predicted: ControlState::at_rest(n),
            last_state: f64::NEG_INFINITY,
            last_arm: f64::NEG_INFINITY,
            thrust: ThrustEstimator::new(vehicle.total_mass(), ThrustEstimatorConfig::default()),
            thrust_on,
        }
    }

    /// The measured state.
    pub(super) fn state(&self) -> &ControlState {
        &self.state
    }

    /// The state the controller flies on (the measured one, or its latency prediction).
    pub(super) fn predicted(&self) -> &ControlState {
        &self.predicted
    }

    /// The online thrust estimate, and whether it corrects the thrust feed-forward now.
    pub(super) fn thrust(&self) -> (&ThrustEstimator, bool) {
        (&self.thrust, self.thrust_on)
    }

    /// The thrust feed-forward's scale (1 with the estimate off).
    pub(super) fn thrust_scale(&self) -> f64 {
        self.thrust.scale()
    }

    /// Switches the thrust estimate's correction of the feed-forward on or off.
    pub(super) fn set_thrust_on(&mut self, on: bool) {
        self.thrust_on = on;
    }

    /// The best known mass [kg]: the file's (`total_mass`), corrected by the thrust estimate.
    pub(super) fn mass(&self, total_mass: f64) -> f64 {
        self.thrust.scale() * total_mass
    }

    /// The measurements of `n` links at `t` [s] into the state, with their freshness (no older
    /// than `stale_state` [s]) and whether every value is finite; the state's age and whether it
    /// is degraded into `sample`. Allocation-free.
    pub(super) fn take(
        &mut self,
        t: f64,
        link: Option<&LinkMeasurement>,
        base: Option<&BaseState>,
        n: usize,
        stale_state: f64,
        sample: &mut Sample,
    ) -> Measured {
        if let Some(b) = base {
            self.last_state = self.last_state.max(b.stamp);
        }
        let fresh = t - self.last_state <= stale_state;
        sample.state_age = t - self.last_state;
        sample.state_degraded = base.is_some_and(|b| b.degraded);
        let mut finite = true;
        if let Some(b) = base {
            self.state.p0 = b.p0_in_world;
            self.state.v0 = b.v0_in_world;
            self.state.r0 = b.world_from_body.to_rotation_matrix().into_inner();
            self.state.omega0 = b.omega_in_body;
            finite &= b
                .p0_in_world
                .iter()
                .chain(b.v0_in_world.iter())
                .all(|v| v.is_finite())
                && b.omega_in_body.iter().all(|v| v.is_finite())
                && b.world_from_body.coords.iter().all(|v| v.is_finite());
        }
        let mut on_ground = false;
        let mut battery = f64::INFINITY;
        if let Some(l) = link {
            self.last_arm = self.last_arm.max(l.stamp);
            self.state.theta.copy_from_slice(&l.theta[..n]);
            self.state.dtheta.copy_from_slice(&l.dtheta[..n]);
            finite &= l.theta[..n]
                .iter()
                .chain(&l.dtheta[..n])
                .all(|v| v.is_finite());
            on_ground = l.on_ground;
            battery = l.battery_voltage;
        }
        let (roll, pitch, _) =
            nalgebra::Rotation3::from_matrix_unchecked(self.state.r0).euler_angles();

        Measured {
            fresh,
            finite,
            on_ground,
            battery,
            roll,
            pitch,
        }
    }

    /// Feeds the online thrust estimate (`estimation::thrust`) one sample: the measured vertical
    /// velocity of the system's CoM (P0's plus the arm's share, from the measured pitch, joint
    /// angles and rates), and the thrust the last tick commanded (`thrusts`, the mixer's) along
    /// the measured body axis. Only free flight along the plan (`free`: not the take-off or the
    /// landing, where the ground carries part of the weight) updates it. Allocation-free.
    pub(super) fn estimate_thrust(
        &mut self,
        t: f64,
        pitch: f64,
        base: Option<&BaseState>,
        free: bool,
        thrusts: &[f64],
        vehicle: &Vehicle,
    ) {
        let Some(b) = base else {
            return;
        };
        // f0 = −u_t R0 e3 (CONVENTIONS §1): its world z part, with the collective the mixer gave.
        let u_t: f64 = thrusts.iter().sum();
        let thrust_z = -u_t * self.state.r0[(2, 2)];
        // ṗ_C = ṗ_0 + Σ m_i ṙ_i / m_s (eq. 11–13).
        let moment = vehicle.arms_first_moment_rate(
            pitch,
            self.state.omega0.y,
            &self.state.theta,
            &self.state.dtheta,
        );
        let sample = ThrustSample {
            stamp: b.stamp,
            vc_z: b.v0_in_world.z + moment[1] / vehicle.total_mass(),
            thrust_z,
            lag: vehicle.rotors.time_constant + (t - b.stamp).clamp(0.0, 0.05),
            airborne: free,
        };
        self.thrust.update(&sample);
    }

    /// Moves the feed-forward's correction toward the thrust estimate at its bounded rate over
    /// `dt` [s], when it is on.
    pub(super) fn apply_thrust(&mut self, dt: f64) {
        self.thrust.apply(dt, self.thrust_on);
    }

    /// The latency compensation (`FlightConfig::lag_compensation`, when `latency`): the
    /// controller's state is the measured one moved forward over its age at its measured rates,
    /// first order: p0 + v0 Δ, R0 exp([ω0 Δ]×), θ + θ̇ Δ, with Δ the tick's time less the newest
    /// stamp (at most `horizon`, the stale-state limit). Without it, the measured state itself.
    /// `mixed` is the thrusts the mixer gave last tick in free flight (`None` on the ground, or
    /// when idle or cut rotors were not mixed), over a vehicle of `total_mass` [kg] in the file.
    /// Allocation-free.
    pub(super) fn predict(
        &mut self,
        t: f64,
        latency: bool,
        horizon: f64,
        mixed: Option<&[f64]>,
        total_mass: f64,
    ) {
        self.predicted.copy_from(&self.state);
        if !latency {
            return;
        }
        let age = |stamp: f64| {
            let a = t - stamp;
            if a.is_finite() {
                a.clamp(0.0, horizon)
            } else {
                0.0
            }
        };
        let dt_base = age(self.last_state);
        // P0's acceleration from the thrust the last tick commanded (the collective along the
        // measured −z0, over the best known mass) and gravity: a = g e3 − (Σ f_i / m) R0 e3.
        // Only in free flight on the mixer's thrusts: on the ground the ground carries the
        // rest, and idle or cut rotors were not mixed.
        let accel = if let Some(thrusts) = mixed {
            let m = self.thrust.scale() * total_mass;
            let collective: f64 = thrusts.iter().sum();
            GRAVITY * Vector3::z() - self.state.r0.column(2) * (collective / m)
        } else {
            Vector3::zeros()
        };
        let p = &mut self.predicted;
        p.p0 += self.state.v0 * dt_base + accel * (0.5 * dt_base * dt_base);
        p.v0 += accel * dt_base;
        p.r0 = self.state.r0 * nalgebra::Rotation3::new(self.state.omega0 * dt_base).into_inner();
        // The joints from their newest reading, whether or not one came this tick.
        let dt_arm = age(self.last_arm);
        for (th, rate) in p.theta.iter_mut().zip(&self.state.dtheta) {
            *th += rate * dt_arm;
        }
    }

    /// Its part of the tick's sample besides the state's age: the thrust estimate.
    pub(super) fn fill(&self, s: &mut Sample) {
        s.thrust_mass = self.thrust.mass();
        s.thrust_mass_std = self.thrust.mass_std();
        s.thrust_correction = self.thrust.correction();
        s.thrust_on = self.thrust_on;
    }
}
