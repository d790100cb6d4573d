//! Identification of the vehicle's mass properties from flight data: the planar floating-base
//! force equation written linear in the inertial parameters (the regressor form of manipulator
//! identification), solved by least squares with each estimate's standard deviation and the
//! data's condition number. `docs/identification.md` derives it.
//!
//! **The model.** The system's CoM p_c obeys `m_s p̈_c = f_thrust + m_s g e_z` (eq. 9), and by
//! eq. (11)–(13) the first moment of the whole vehicle is linear in the parameters:
//!
//! `m_s p_c = M p0 + Σ_arms R(θ0) h_a + Σ_links R(q_k) h_k = Φ(p0, θ0, q) π`
//!
//! with `π = [M, h_a (per arm), h_k (per link)]`: the total mass M, each arm's attachment moment
//! `h_a = m_arm a` (the arm's whole mass, its motors included, times the first joint's position
//! `a` in F0) and each link's lumped first moment about its joint,
//! `h_k = m_k d_k + (Σ_{j>k} m_j + m_motor,j) d̄_k` (the link and everything it carries). So
//! `Y(q, q̇, q̈) π = f_thrust` with `Y = Φ̈ − [g e_z, 0 …]` ([`regressor`]).
//!
//! **From measured data** ([`identify`]): the measured state is shifted by the known latency,
//! the thrust follows from the commanded rotor speeds through the rotor's first-order lag
//! ([`rotor_thrust`]), and both sides are filtered by the same zero-phase Gaussian kernel: the
//! regressor as the kernel's second derivative applied to Φ (so no measured signal is
//! differentiated), the thrust by the kernel itself. The equation holds exactly for the
//! filtered signals, whatever the filter.
//!
//! **What it returns** ([`Identification`]): π and its covariance (Newey–West, as the filtered
//! residuals are correlated), the condition number of the column-equilibrated regressor, and
//! the derived mass properties ([`MassProperties`]): the total mass, each arm's attachment
//! offset and each link's first moment m_k d_k, each with its σ and a status: a parameter the
//! data do not excite is reported as such, never as a number.
//!
//! Pure: no clock, no I/O.

use crate::vehicle::{rotate_xz, Vehicle, GRAVITY};
use nalgebra::{DMatrix, DVector};

#[cfg(test)]
mod tests;

/// Number of parameters of `vehicle`'s force equation: 1 + 2 per arm + 2 per link.
pub fn parameter_count(vehicle: &Vehicle) -> usize {
    1 + 2 * vehicle.arms.len() + 2 * vehicle.link_count()
}

/// Index of arm `i`'s attachment moment h_a (x, then z) in π.
pub fn arm_index(i: usize) -> usize {
    1 + 2 * i
}

/// Index of flat link `k`'s first moment h_k (x, then z) in π.
pub fn link_index(vehicle: &Vehicle, k: usize) -> usize {
    1 + 2 * vehicle.arms.len() + 2 * k
}

/// The parameters π the vehicle file implies (its attachment and geometry, its masses).
///
/// ```
/// # use pam_station::vehicle::Vehicle;
/// # use pam_station::identification::nominal_parameters;
/// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
/// let pi = nominal_parameters(&v);
/// assert!((pi[0] - 1.568).abs() < 1e-12);                  // total mass [kg]
/// assert!((pi[6] - 0.123 * 0.125).abs() < 1e-12);          // link 2's m d [kg m]
/// assert!((pi[4] - (0.145 * 0.145 + 0.123 * 0.29)).abs() < 1e-12); // link 1 with link 2
/// ```
pub fn nominal_parameters(vehicle: &Vehicle) -> Vec<f64> {
    let mut pi = vec![0.0; parameter_count(vehicle)];
    pi[0] = vehicle.total_mass();
    let mut k0 = 0;
    for (i, arm) in vehicle.arms.iter().enumerate() {
        let m_arm: f64 = arm.links.iter().map(|l| l.mass + l.motor_mass).sum();
        pi[arm_index(i)] = m_arm * arm.attachment[0];
        pi[arm_index(i) + 1] = m_arm * arm.attachment[1];
        for (j, link) in arm.links.iter().enumerate() {
            // The mass link j carries beyond its far joint: the next links and their motors.
            let distal: f64 = arm.links[j + 1..]
                .iter()
                .map(|l| l.mass + l.motor_mass)
                .sum();
            let db = link.d_bar();
            let at = link_index(vehicle, k0 + j);
            pi[at] = link.mass * link.d[0] + distal * db[0];
            pi[at + 1] = link.mass * link.d[1] + distal * db[1];
        }
        k0 += arm.links.len();
    }
    pi
}

/// The first-moment map Φ at one instant: column j of the 2 × P matrix is written to
/// `out[j]` as (x, z), so that `m_s p_c = Σ_j out[j] π_j` (eq. 11–13). `q` holds the absolute
/// link angles [rad].
pub fn first_moment_map(
    vehicle: &Vehicle,
    p0: [f64; 2],
    theta0: f64,
    q: &[f64],
    out: &mut [[f64; 2]],
) {
    out[0] = p0;
    for i in 0..vehicle.arms.len() {
        // R(θ0) h_a = h_ax R(θ0) e_x + h_az R(θ0) e_z (CONVENTIONS §1).
        out[arm_index(i)] = rotate_xz(theta0, [1.0, 0.0]);
        out[arm_index(i) + 1] = rotate_xz(theta0, [0.0, 1.0]);
    }
    for (k, qk) in q.iter().enumerate().take(vehicle.link_count()) {
        let at = link_index(vehicle, k);
        out[at] = rotate_xz(*qk, [1.0, 0.0]);
        out[at + 1] = rotate_xz(*qk, [0.0, 1.0]);
    }
}

/// An angle with its first two derivatives: value [rad], rate [rad/s], acceleration [rad/s²].
pub type AngleJet = [f64; 3];

/// Second time derivative of the rotated unit vectors R(θ) e_x and R(θ) e_z (x, z), from θ's jet.
fn rotated_dd(th: AngleJet) -> ([f64; 2], [f64; 2]) {
    let (s, c) = th[0].sin_cos();
    let (w2, a) = (th[1] * th[1], th[2]);
    // R(θ) e_x = (cos θ, −sin θ), R(θ) e_z = (sin θ, cos θ), differentiated twice.
    (
        [-c * w2 - s * a, s * w2 - c * a],
        [-s * w2 + c * a, -c * w2 - s * a],
    )
}

/// The regressor Y(q, q̇, q̈) of the force equation `Y π = f_thrust` at one instant (eq. 9–13):
/// column j to `out[j]` as its (x, z) rows. `p0_dd` is P0's acceleration [m/s²], `theta0` and
/// `q` the base pitch's and the absolute link angles' jets.
///
/// ```
/// # use pam_station::vehicle::Vehicle;
/// # use pam_station::identification::{regressor, nominal_parameters, parameter_count};
/// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
/// let mut y = vec![[0.0; 2]; parameter_count(&v)];
/// // Hover at rest: Y π = −m_s g e_z, the thrust that holds the weight.
/// regressor(&v, [0.0, 0.0], [0.0; 3], &[[0.0; 3], [0.0; 3]], &mut y);
/// let pi = nominal_parameters(&v);
/// let f_z: f64 = y.iter().zip(&pi).map(|(c, p)| c[1] * p).sum();
/// assert!((f_z + 1.568 * 9.81).abs() < 1e-12);
/// ```
pub fn regressor(
    vehicle: &Vehicle,
    p0_dd: [f64; 2],
    theta0: AngleJet,
    q: &[AngleJet],
    out: &mut [[f64; 2]],
) {
    out[0] = [p0_dd[0], p0_dd[1] - GRAVITY];
    let (ex, ez) = rotated_dd(theta0);
    for i in 0..vehicle.arms.len() {
        out[arm_index(i)] = ex;
        out[arm_index(i) + 1] = ez;
    }
    for (k, qk) in q.iter().enumerate().take(vehicle.link_count()) {
        let (ex, ez) = rotated_dd(*qk);
        let at = link_index(vehicle, k);
        out[at] = ex;
        out[at + 1] = ez;
    }
}

/// The thrust force in the world x–z plane [N]: `−u_t (sin θ0, cos θ0)` (eq. 9, CONVENTIONS §1).
pub fn thrust_force(u_t: f64, theta0: f64) -> [f64; 2] {
    let (s, c) = theta0.sin_cos();
    [-u_t * s, -u_t * c]
}

/// The rotors' model the thrust is computed with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotorModel {
    /// Thrust coefficient [N/(rad/s)²].
    pub k_f: f64,
    /// First-order speed response time constant [s]; 0: the speed follows its command at once.
    pub time_constant: f64,
    /// Largest speed [rad/s] (the command is clamped to it, as the ESC does).
    pub speed_max: f64,
}

impl RotorModel {
    /// The vehicle file's rotors, with the lag `time_constant` [s].
    pub fn of(vehicle: &Vehicle, time_constant: f64) -> Self {
        Self {
            k_f: vehicle.rotors.k_f,
            time_constant,
            speed_max: vehicle.rotors.speed_for_thrust(vehicle.rotors.thrust_max),
        }
    }
}

/// Total thrust u_t [N] at each tick from the rotor speeds commanded at each tick (one slice per
/// rotor, sampled every `dt` [s], each command held until the next): the first-order lag solved
/// exactly over each hold, thrust = k_f ω² at the tick. Without lag the speed is the command's
/// over the previous hold and this one, averaged (the tick sits on the step).
pub fn rotor_thrust(model: &RotorModel, dt: f64, commands: &[&[f64]]) -> Vec<f64> {
    let n = commands.iter().map(|c| c.len()).min().unwrap_or(0);
    let mut u_t = vec![0.0; n];
    let decay = if model.time_constant > 0.0 {
        (-dt / model.time_constant).exp()
    } else {
        0.0
    };
    for c in commands {
        let mut w = c.first().map_or(0.0, |w| w.clamp(0.0, model.speed_max));
        for k in 0..n {
            let target = c[k].clamp(0.0, model.speed_max);
            if model.time_constant > 0.0 {
                // ω(t_k) is set by the commands up to tick k − 1.
                u_t[k] += model.k_f * w * w;
                w = target + (w - target) * decay;
            } else {
                let prev = if k > 0 {
                    c[k - 1].clamp(0.0, model.speed_max)
                } else {
                    target
                };
                u_t[k] += model.k_f * 0.5 * (prev * prev + target * target);
                w = target;
            }
        }
    }
    u_t
}

/// Measured flight data, sampled every `dt` seconds (the loop's ticks).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FlightData {
    /// Sample period [s].
    pub dt: f64,
    /// Measured P0 position (x, z) [m], world.
    pub x0: Vec<f64>,
    pub z0: Vec<f64>,
    /// Measured pitch θ0 [rad].
    pub theta0: Vec<f64>,
    /// Measured relative joint angles [rad], one series per link (flat order).
    pub theta: Vec<Vec<f64>>,
    /// The total thrust u_t the rotors produced at each sample [N] ([`rotor_thrust`]).
    pub u_t: Vec<f64>,
}

impl FlightData {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.x0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.x0.is_empty()
    }
    /// Length [s].
    pub fn duration(&self) -> f64 {
        self.len() as f64 * self.dt
    }
}

/// How the estimator treats the data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// σ of the zero-phase Gaussian kernel [s], default 0.08 (−3 dB near 2.3 Hz): the
    /// excitation's harmonics pass, and the noise that the regressor's second derivative
    /// amplifies (as 1/σ⁵) does not.
    pub filter_sigma: f64,
    /// Spacing of the filtered samples the least squares use [s], default 0.02.
    pub step: f64,
    /// The measured state's latency [s]: the state is read that much later, default 0.
    pub latency: f64,
    /// What counts as identified.
    pub acceptance: Acceptance,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            filter_sigma: 0.08,
            step: 0.02,
            latency: 0.0,
            acceptance: Acceptance::default(),
        }
    }
}

/// The largest standard deviation at which each derived quantity counts as identified: by
/// default half the issue's targets (0.5 % of the mass, 5 mm of offset, 3 % of a first
/// moment), so that a target is at least 2σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Acceptance {
    /// Of the total mass, relative [-], default 0.0025.
    pub mass_rel: f64,
    /// Of each attachment offset component [m], default 0.0025.
    pub offset: f64,
    /// Of each link's first moment and mass, relative to the file's [-], default 0.015.
    pub first_moment_rel: f64,
}

impl Default for Acceptance {
    fn default() -> Self {
        Self {
            mass_rel: 0.0025,
            offset: 0.0025,
            first_moment_rel: 0.015,
        }
    }
}

/// Why the estimator could not run at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentError {
    #[error("{got:.1} s of data leave {usable:.1} s once the filter's edges are cut; at least {needed:.1} s are needed")]
    TooShort { got: f64, usable: f64, needed: f64 },
    #[error("the data's series have different lengths ({0})")]
    Ragged(String),
    #[error("sample {index} of `{series}` is not finite")]
    NotFinite { series: String, index: usize },
    #[error("option `{0}` must be positive and finite")]
    BadOption(&'static str),
    #[error("the least-squares solve failed: {0}")]
    Solve(String),
}

/// The least signal-to-noise power ratio of a regressor column for its parameters to count as
/// excited: below it, what moves the column is mostly the measurement noise (a hover's).
pub const MIN_SNR: f64 = 30.0;

/// White-noise variance of a sampled series from its second differences: for white noise
/// var(x_{k+1} − 2 x_k + x_{k−1}) = 6 σ², while a signal far below the sampling rate adds
/// (ωh)⁴ of its own, nothing.
fn noise_variance(x: &[f64]) -> f64 {
    if x.len() < 3 {
        return 0.0;
    }
    let s: f64 = x
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).powi(2))
        .sum();
    s / (6.0 * (x.len() - 2) as f64)
}

/// The least usable data once the filter's edges are cut [s].
pub const MIN_USABLE_S: f64 = 4.0;

/// The filtered linear system `A π = b`, two rows (x, z) per filtered sample.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearSystem {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    /// Per column, the variance its rows would have from the measurement noise alone (the
    /// noise estimated from the data, `noise_variance`); 0 where unknown (exact data).
    pub noise_var: Vec<f64>,
}

/// A least-squares estimate of π.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub pi: Vec<f64>,
    /// Covariance of π (Newey–West, rows weighted by their residual σ).
    pub covariance: DMatrix<f64>,
    /// Condition number of the row-weighted, column-equilibrated regressor.
    pub condition_number: f64,
    /// RMS residual of the x and z rows [N].
    pub residual_rms: [f64; 2],
    /// Norm of each regressor column (unweighted).
    pub column_norms: Vec<f64>,
    /// Parameters the data cannot tell: a column they never move (norm below 1e-12 of the
    /// largest), or a share of a direction they leave flat. Their variance is infinite.
    pub unexcited: Vec<bool>,
    /// Per column, its rows' mean square over what the measurement noise alone would give
    /// (∞ for exact data): below [`MIN_SNR`] the column's motion is the noise's.
    pub snr: Vec<f64>,
}

/// Whether a derived quantity is identified.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    Identified,
    /// Not identified, and why.
    NotIdentified(String),
}

impl Status {
    pub fn is_identified(&self) -> bool {
        matches!(self, Status::Identified)
    }
}

/// One derived quantity: value(s), σ(s), status.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantity<const N: usize> {
    pub value: [f64; N],
    pub std: [f64; N],
    pub status: Status,
}

/// One link's derived mass properties.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkProperties {
    /// The link's mass [kg], from its first moment along the file's CoM direction.
    pub mass: Quantity<1>,
    /// Its first moment about its joint, m_k d_k (x, z) [kg m].
    pub first_moment: Quantity<2>,
}

/// One arm's derived mass properties.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmProperties {
    /// The first joint's position in F0, a = h_a / m_arm (x, z) [m].
    pub attachment: Quantity<2>,
    pub links: Vec<LinkProperties>,
}

/// The derived mass properties.
#[derive(Debug, Clone, PartialEq)]
pub struct MassProperties {
    pub total_mass: Quantity<1>,
    pub arms: Vec<ArmProperties>,
}

impl MassProperties {
    /// Every quantity identified.
    pub fn all_identified(&self) -> bool {
        self.total_mass.status.is_identified()
            && self.arms.iter().all(|a| {
                a.attachment.status.is_identified()
                    && a.links.iter().all(|l| {
                        l.first_moment.status.is_identified() && l.mass.status.is_identified()
                    })
            })
    }

    /// Each quantity not identified, named, with why.
    pub fn not_identified(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut push = |name: String, s: &Status| {
            if let Status::NotIdentified(why) = s {
                out.push(format!("{name}: {why}"));
            }
        };
        push("total mass".into(), &self.total_mass.status);
        for (i, a) in self.arms.iter().enumerate() {
            push(
                format!("arm {} attachment offset", i + 1),
                &a.attachment.status,
            );
            for (j, l) in a.links.iter().enumerate() {
                push(
                    format!("link {}_{} first moment", i + 1, j + 1),
                    &l.first_moment.status,
                );
            }
        }
        out
    }
}

/// The outcome of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    pub estimate: Estimate,
    pub properties: MassProperties,
    /// Filtered samples used, and the span they cover [s].
    pub samples: usize,
    pub span: f64,
    /// The latency the state was shifted by [s].
    pub latency: f64,
}

/// `x` read at `t + shift` by linear interpolation between samples (held at the ends).
fn shifted(x: &[f64], dt: f64, shift: f64) -> Vec<f64> {
    let s = shift / dt;
    let (whole, frac) = (s.floor() as isize, s - s.floor());
    let n = x.len() as isize;
    let at = |i: isize| x[i.clamp(0, n - 1) as usize];
    (0..n)
        .map(|k| {
            let i = k + whole;
            at(i) * (1.0 - frac) + at(i + 1) * frac
        })
        .collect()
}

/// The zero-phase Gaussian kernel with σ = `sigma` [s] at spacing `dt`, truncated at 6σ, and its
/// second derivative, normalised so that the discrete sums are exact on quadratics
/// (Σ w0 = 1; Σ w2 = 0, Σ w2 t²/2 = 1).
fn kernels(sigma: f64, dt: f64) -> (Vec<f64>, Vec<f64>, usize) {
    let half = (6.0 * sigma / dt).ceil() as usize;
    let g = |t: f64| (-0.5 * (t / sigma).powi(2)).exp();
    let ts: Vec<f64> = (0..=2 * half)
        .map(|j| (j as f64 - half as f64) * dt)
        .collect();
    let mut w0: Vec<f64> = ts.iter().map(|t| g(*t)).collect();
    let s0: f64 = w0.iter().sum();
    w0.iter_mut().for_each(|w| *w /= s0);
    let s2 = sigma * sigma;
    let mut w2: Vec<f64> = ts
        .iter()
        .map(|t| g(*t) * (t * t / (s2 * s2) - 1.0 / s2))
        .collect();
    let mean: f64 = w2.iter().sum::<f64>();
    for (w, g0) in w2.iter_mut().zip(&w0) {
        *w -= mean * g0;
    }
    let m2: f64 = w2.iter().zip(&ts).map(|(w, t)| w * t * t / 2.0).sum();
    w2.iter_mut().for_each(|w| *w /= m2);
    (w0, w2, half)
}

fn check_data(vehicle: &Vehicle, data: &FlightData) -> Result<(), IdentError> {
    let n = data.len();
    let mut series: Vec<(String, &[f64])> = vec![
        ("x0".into(), data.x0.as_slice()),
        ("z0".into(), data.z0.as_slice()),
        ("theta0".into(), data.theta0.as_slice()),
        ("u_t".into(), data.u_t.as_slice()),
    ];
    if data.theta.len() != vehicle.link_count() {
        return Err(IdentError::Ragged(format!(
            "{} joint series for {} links",
            data.theta.len(),
            vehicle.link_count()
        )));
    }
    for (k, t) in data.theta.iter().enumerate() {
        series.push((format!("theta[{k}]"), t.as_slice()));
    }
    for (name, s) in &series {
        if s.len() != n {
            return Err(IdentError::Ragged(format!(
                "`{name}` has {} samples, x0 {n}",
                s.len()
            )));
        }
        if let Some(i) = s.iter().position(|v| !v.is_finite()) {
            return Err(IdentError::NotFinite {
                series: name.clone(),
                index: i,
            });
        }
    }
    Ok(())
}

/// Builds the filtered system `A π = b` from measured data (module docs): the state shifted by
/// the latency, Φ filtered by the kernel's second derivative, the thrust by the kernel.
pub fn build_system(
    vehicle: &Vehicle,
    data: &FlightData,
    options: &Options,
) -> Result<LinearSystem, IdentError> {
    for (name, v) in [
        ("dt", data.dt),
        ("filter_sigma", options.filter_sigma),
        ("step", options.step),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(IdentError::BadOption(name));
        }
    }
    if !(options.latency.is_finite() && options.latency >= 0.0) {
        return Err(IdentError::BadOption("latency"));
    }
    check_data(vehicle, data)?;
    let dt = data.dt;
    let (w0, w2, half) = kernels(options.filter_sigma, dt);
    let n = data.len();
    // The latency's samples at the end are lost to the shift.
    let lost = (options.latency / dt).ceil() as usize + 1;
    let usable = (n as f64 - (2 * half + lost) as f64).max(0.0) * dt;
    if usable < MIN_USABLE_S {
        return Err(IdentError::TooShort {
            got: data.duration(),
            usable,
            needed: MIN_USABLE_S + (2 * half + lost) as f64 * dt,
        });
    }
    // The true state at t is the one measured at t + latency.
    let sh = |x: &[f64]| shifted(x, dt, options.latency);
    let (x0, z0, th0) = (sh(&data.x0), sh(&data.z0), sh(&data.theta0));
    let theta: Vec<Vec<f64>> = data.theta.iter().map(|t| sh(t)).collect();
    let p = parameter_count(vehicle);
    let nl = vehicle.link_count();
    // Φ at every sample, column-major per parameter: phi[j][k] = (x, z).
    let mut phi = vec![vec![[0.0; 2]; n]; p];
    let mut f = vec![[0.0; 2]; n];
    let (mut col, mut th, mut q) = (vec![[0.0; 2]; p], vec![0.0; nl], vec![0.0; nl]);
    for k in 0..n {
        for (t, s) in th.iter_mut().zip(&theta) {
            *t = s[k];
        }
        vehicle.absolute_from_relative(th0[k], &th, &mut q);
        first_moment_map(vehicle, [x0[k], z0[k]], th0[k], &q, &mut col);
        for (j, c) in col.iter().enumerate() {
            phi[j][k] = *c;
        }
        f[k] = thrust_force(data.u_t[k], th0[k]);
    }
    // The noise each Φ column carries, from the unshifted measurements (the shift's
    // interpolation would hide part of it from the second differences), as the filter passes it.
    let w2_energy: f64 = w2.iter().map(|w| w * w).sum();
    let mut noise_var = vec![0.0; p];
    {
        let mut raw = vec![vec![[0.0; 2]; n]; p];
        for k in 0..n {
            for (t, s) in th.iter_mut().zip(&data.theta) {
                *t = s[k];
            }
            vehicle.absolute_from_relative(data.theta0[k], &th, &mut q);
            first_moment_map(
                vehicle,
                [data.x0[k], data.z0[k]],
                data.theta0[k],
                &q,
                &mut col,
            );
            for (j, c) in col.iter().enumerate() {
                raw[j][k] = *c;
            }
        }
        for (j, r) in raw.iter().enumerate() {
            let xs: Vec<f64> = r.iter().map(|v| v[0]).collect();
            let zs: Vec<f64> = r.iter().map(|v| v[1]).collect();
            noise_var[j] = 0.5 * (noise_variance(&xs) + noise_variance(&zs)) * w2_energy;
        }
    }
    let stride = ((options.step / dt).round() as usize).max(1);
    let last = n - lost - half;
    let centres: Vec<usize> = (half..last).step_by(stride).collect();
    let rows = 2 * centres.len();
    let mut a = DMatrix::zeros(rows, p);
    let mut b = DVector::zeros(rows);
    for (r, &c) in centres.iter().enumerate() {
        let lo = c - half;
        for j in 0..p {
            let (mut sx, mut sz) = (0.0, 0.0);
            for (w, v) in w2.iter().zip(&phi[j][lo..=c + half]) {
                sx += w * v[0];
                sz += w * v[1];
            }
            a[(2 * r, j)] = sx;
            a[(2 * r + 1, j)] = sz;
        }
        // The M column's gravity: Y = Φ̈ − [g e_z, 0 …].
        a[(2 * r + 1, 0)] -= GRAVITY;
        let (mut fx, mut fz) = (0.0, 0.0);
        for (w, v) in w0.iter().zip(&f[lo..=c + half]) {
            fx += w * v[0];
            fz += w * v[1];
        }
        b[2 * r] = fx;
        b[2 * r + 1] = fz;
    }
    Ok(LinearSystem { a, b, noise_var })
}

/// A column whose norm is below this fraction of the largest is one the data never move.
const UNEXCITED: f64 = 1e-12;

/// Newey–West lags of the covariance [filtered samples].
fn hac_lags(options: &Options) -> usize {
    // The filtered noise is correlated over a few kernel widths; half a second covers it.
    ((0.5 / options.step).ceil() as usize).max(1)
}

/// Weighted least squares on `sys` (x and z rows each weighted by their residual σ), with the
/// covariance of π and the condition number. `lags` sets the Newey–West window.
pub fn solve(sys: &LinearSystem, lags: usize) -> Result<Estimate, IdentError> {
    let (rows, p) = sys.a.shape();
    if rows < 2 * p {
        return Err(IdentError::Solve(format!("{rows} rows for {p} parameters")));
    }
    let column_norms: Vec<f64> = (0..p).map(|j| sys.a.column(j).norm()).collect();
    let largest = column_norms.iter().cloned().fold(0.0, f64::max);
    let unexcited: Vec<bool> = column_norms
        .iter()
        .map(|c| !(*c > UNEXCITED * largest))
        .collect();
    // Unweighted first, for the rows' residual σ; then weighted.
    let ones = vec![1.0; rows];
    let first = lstsq(&sys.a, &sys.b, &ones, &unexcited)?;
    let r0 = &sys.b - &sys.a * DVector::from_column_slice(&first.0);
    let rms = |parity: usize| {
        let (s, c) = r0
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 2 == parity)
            .fold((0.0, 0usize), |(s, c), (_, r)| (s + r * r, c + 1));
        (s / c.max(1) as f64).sqrt()
    };
    // Weights relative to the noisier row type, so that exact data stay finite.
    let top = rms(0).max(rms(1));
    let sig = [rms(0).max(1e-12 * top), rms(1).max(1e-12 * top)];
    let weights: Vec<f64> = (0..rows)
        .map(|i| if top > 0.0 { top / sig[i % 2] } else { 1.0 })
        .collect();
    let (pi, cond, inv_ata, flat) = lstsq(&sys.a, &sys.b, &weights, &unexcited)?;
    let snr: Vec<f64> = (0..p)
        .map(|j| {
            let ms = column_norms[j] * column_norms[j] / rows as f64;
            match sys.noise_var.get(j) {
                Some(&nv) if nv > 0.0 => ms / nv,
                _ => f64::INFINITY,
            }
        })
        .collect();
    let piv = DVector::from_column_slice(&pi);
    let r = &sys.b - &sys.a * &piv;
    let residual_rms = {
        let (mut s, mut c) = ([0.0; 2], [0usize; 2]);
        for (i, v) in r.iter().enumerate() {
            s[i % 2] += v * v;
            c[i % 2] += 1;
        }
        [
            (s[0] / c[0].max(1) as f64).sqrt(),
            (s[1] / c[1].max(1) as f64).sqrt(),
        ]
    };
    // Scores per filtered sample: g_t = Σ_rows w² a_row r_row (the two rows of one sample).
    let samples = rows / 2;
    let mut g = DMatrix::zeros(samples, p);
    for t in 0..samples {
        for row in [2 * t, 2 * t + 1] {
            let w2 = weights[row] * weights[row];
            for j in 0..p {
                g[(t, j)] += w2 * sys.a[(row, j)] * r[row];
            }
        }
    }
    // Newey–West: S = Σ_l k(l) Σ_t g_t g_{t−l}ᵀ with Bartlett weights.
    let mut s = g.transpose() * &g;
    for l in 1..=lags.min(samples.saturating_sub(1)) {
        let k = 1.0 - l as f64 / (lags as f64 + 1.0);
        let a = g.rows(l, samples - l).transpose() * g.rows(0, samples - l);
        s += (&a + a.transpose()) * k;
    }
    // Degrees of freedom: rows / (rows − P).
    let dof = rows as f64 / (rows as f64 - p as f64).max(1.0);
    let mut covariance = &inv_ata * s * &inv_ata * dof;
    // What the data cannot tell has no variance to speak of: infinite, uncorrelated.
    for j in (0..p).filter(|&j| flat[j]) {
        covariance.row_mut(j).fill(0.0);
        covariance.column_mut(j).fill(0.0);
        covariance[(j, j)] = f64::INFINITY;
    }
    Ok(Estimate {
        pi,
        covariance,
        condition_number: cond,
        residual_rms,
        column_norms,
        unexcited: flat,
        snr,
    })
}

/// What [`lstsq`] gives: π, the condition number, (Aᵀ W² A)⁻¹, the parameters the data cannot
/// tell.
type Solved = (Vec<f64>, f64, DMatrix<f64>, Vec<bool>);

/// Row-weighted least squares by the SVD of the column-equilibrated matrix: π, the condition
/// number, (Aᵀ W² A)⁻¹ on the identifiable parameters, and which parameters are not: a column
/// the data never move (`unexcited`) is left out of the solve, and a direction they leave flat
/// (a singular value below 1e-13 of the largest) is not inverted; the parameters with a share
/// of it are marked.
fn lstsq(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    weights: &[f64],
    unexcited: &[bool],
) -> Result<Solved, IdentError> {
    let (rows, p) = a.shape();
    let live: Vec<usize> = (0..p).filter(|&j| !unexcited[j]).collect();
    let mut aw = DMatrix::zeros(rows, live.len());
    let mut bw = DVector::zeros(rows);
    let mut cs = vec![0.0; live.len()];
    for (c, &j) in live.iter().enumerate() {
        for i in 0..rows {
            aw[(i, c)] = a[(i, j)] * weights[i];
        }
        cs[c] = aw.column(c).norm().max(1e-300);
        let inv = 1.0 / cs[c];
        aw.column_mut(c).scale_mut(inv);
    }
    for i in 0..rows {
        bw[i] = b[i] * weights[i];
    }
    let mut flat = unexcited.to_vec();
    let m = live.len();
    let mut pi = vec![0.0; p];
    let mut inv_full = DMatrix::zeros(p, p);
    if m == 0 {
        return Ok((pi, f64::INFINITY, inv_full, flat));
    }
    let svd = aw.svd(true, true);
    let sv = &svd.singular_values;
    let smax = sv.iter().cloned().fold(0.0, f64::max);
    let smin = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    let cond = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    let (Some(u), Some(vt)) = (&svd.u, &svd.v_t) else {
        return Err(IdentError::Solve("no singular vectors".into()));
    };
    let mut ps = vec![0.0; m];
    let utb = u.transpose() * &bw;
    let mut inv = DMatrix::<f64>::zeros(m, m);
    for s in 0..sv.len() {
        if sv[s] <= 1e-13 * smax {
            for c in 0..m {
                if vt[(s, c)].abs() > 1e-6 {
                    flat[live[c]] = true;
                }
            }
            continue;
        }
        for c in 0..m {
            ps[c] += vt[(s, c)] * utb[s] / sv[s];
            for d in 0..m {
                inv[(c, d)] += vt[(s, c)] * vt[(s, d)] / (sv[s] * sv[s]);
            }
        }
    }
    for (c, &j) in live.iter().enumerate() {
        pi[j] = ps[c] / cs[c];
        for (d, &k) in live.iter().enumerate() {
            inv_full[(j, k)] = inv[(c, d)] / (cs[c] * cs[d]);
        }
    }
    Ok((pi, cond, inv_full, flat))
}

/// The derived quantities as one vector, from π: [M, per arm (a_x, a_z, per link (m, md_x,
/// md_z))]. Each link's mass comes from its first moment along the file's CoM direction d
/// (the geometry d, d̄ of the file is trusted; the masses are what is identified), from the
/// tip inwards: `m_k d_k = h_k − (Σ_{j>k} m_j + m_motor,j) d̄_k`, `m_k = (m_k d_k)·d_k / |d_k|²`;
/// then `a = h_a / m_arm`.
fn derive(vehicle: &Vehicle, pi: &[f64]) -> Vec<f64> {
    let mut out = vec![pi[0]];
    let mut k0 = 0;
    for (i, arm) in vehicle.arms.iter().enumerate() {
        let nl = arm.links.len();
        let mut masses = vec![0.0; nl];
        let mut md = vec![[0.0; 2]; nl];
        let mut distal = 0.0;
        for j in (0..nl).rev() {
            let link = &arm.links[j];
            let at = link_index(vehicle, k0 + j);
            let db = link.d_bar();
            md[j] = [pi[at] - distal * db[0], pi[at + 1] - distal * db[1]];
            let d2 = link.d[0] * link.d[0] + link.d[1] * link.d[1];
            masses[j] = if d2 > 0.0 {
                (md[j][0] * link.d[0] + md[j][1] * link.d[1]) / d2
            } else {
                link.mass
            };
            distal += masses[j] + link.motor_mass;
        }
        let m_arm = distal;
        let h = [pi[arm_index(i)], pi[arm_index(i) + 1]];
        out.push(h[0] / m_arm);
        out.push(h[1] / m_arm);
        for j in 0..nl {
            out.push(masses[j]);
            out.push(md[j][0]);
            out.push(md[j][1]);
        }
        k0 += nl;
    }
    out
}

/// Covariance of the derived quantities by linearisation: J C Jᵀ, J by central differences.
fn derived_covariance(vehicle: &Vehicle, pi: &[f64], cov: &DMatrix<f64>) -> Vec<f64> {
    let base = derive(vehicle, pi);
    let (p, m) = (pi.len(), base.len());
    let mut jac = DMatrix::zeros(m, p);
    for j in 0..p {
        let h = 1e-7 * pi[j].abs().max(1e-3);
        let mut up = pi.to_vec();
        let mut dn = pi.to_vec();
        up[j] += h;
        dn[j] -= h;
        let (fu, fd) = (derive(vehicle, &up), derive(vehicle, &dn));
        for i in 0..m {
            jac[(i, j)] = (fu[i] - fd[i]) / (2.0 * h);
        }
    }
    // An infinite variance stays infinite where it is used (0 × ∞ is no information).
    (0..m)
        .map(|i| {
            let mut v = 0.0;
            for j in 0..p {
                for k in 0..p {
                    let (a, b) = (jac[(i, j)], jac[(i, k)]);
                    if a != 0.0 && b != 0.0 {
                        v += a * cov[(j, k)] * b;
                    }
                }
            }
            v.max(0.0).sqrt()
        })
        .collect()
}

/// The derived mass properties with their σ and status, from an estimate.
pub fn mass_properties(vehicle: &Vehicle, est: &Estimate, acc: &Acceptance) -> MassProperties {
    let d = derive(vehicle, &est.pi);
    let s = derived_covariance(vehicle, &est.pi, &est.covariance);
    let nominal = derive(vehicle, &nominal_parameters(vehicle));
    let zero_col = |j: usize| est.unexcited[j];
    // The better of a parameter pair's columns (x and z of one vector).
    let snr = |j: usize| est.snr[j].max(est.snr.get(j + 1).copied().unwrap_or(0.0));
    // `unit`: the scale and name σ is reported in (g, mm, g·m).
    let judge = |std: &[f64], limit: &[f64], unmoved: bool, what: &str, unit: (f64, &str)| {
        if unmoved {
            return Status::NotIdentified(format!(
                "the data never move {what}, or only together with other parameters (a zero or collinear regressor column)"
            ));
        }
        match std.iter().zip(limit).find(|(s, l)| !(**s <= **l)) {
            None => Status::Identified,
            Some((s, l)) => Status::NotIdentified(format!(
                "σ = {} {u} exceeds the {} {u} it needs: the data do not excite it enough (it needs {what} to move more, or for longer)",
                fmt_sig(*s * unit.0),
                fmt_sig(*l * unit.0),
                u = unit.1
            )),
        }
    };
    const GRAM: (f64, &str) = (1e3, "g");
    const MM: (f64, &str) = (1e3, "mm");
    const GRAM_METRE: (f64, &str) = (1e3, "g·m");
    let m_lim = acc.mass_rel * d[0].abs();
    let total_mass = Quantity {
        value: [d[0]],
        std: [s[0]],
        status: judge(&[s[0]], &[m_lim], zero_col(0), "the vehicle", GRAM),
    };
    let mut arms = Vec::new();
    let mut at = 1;
    let mut k0 = 0;
    for (i, arm) in vehicle.arms.iter().enumerate() {
        let unmoved = zero_col(arm_index(i)) && zero_col(arm_index(i) + 1);
        let noisy = noise_only(snr(arm_index(i)), "the base's pitch");
        let attachment = Quantity {
            value: [d[at], d[at + 1]],
            std: [s[at], s[at + 1]],
            status: noisy.unwrap_or_else(|| {
                judge(
                    &s[at..at + 2],
                    &[acc.offset, acc.offset],
                    unmoved,
                    "the base's pitch",
                    MM,
                )
            }),
        };
        at += 2;
        let mut links = Vec::new();
        for j in 0..arm.links.len() {
            let li = link_index(vehicle, k0 + j);
            let unmoved = zero_col(li) && zero_col(li + 1);
            let what = format!("link {}_{}", i + 1, j + 1);
            let noisy = noise_only(snr(li), &what);
            let norm = (nominal[at + 1].powi(2) + nominal[at + 2].powi(2)).sqrt();
            let lim = acc.first_moment_rel * norm;
            let first_moment = Quantity {
                value: [d[at + 1], d[at + 2]],
                std: [s[at + 1], s[at + 2]],
                status: noisy.clone().unwrap_or_else(|| {
                    judge(&s[at + 1..at + 3], &[lim, lim], unmoved, &what, GRAM_METRE)
                }),
            };
            let mass = Quantity {
                value: [d[at]],
                std: [s[at]],
                status: noisy.unwrap_or_else(|| {
                    judge(
                        &[s[at]],
                        &[acc.first_moment_rel * nominal[at].abs()],
                        unmoved,
                        &what,
                        GRAM,
                    )
                }),
            };
            links.push(LinkProperties { mass, first_moment });
            at += 3;
        }
        k0 += arm.links.len();
        arms.push(ArmProperties { attachment, links });
    }
    MassProperties { total_mass, arms }
}

/// Not identified when a column's signal is the noise's (`snr` below [`MIN_SNR`]).
fn noise_only(snr: f64, what: &str) -> Option<Status> {
    (snr < MIN_SNR).then(|| {
        Status::NotIdentified(format!(
            "the data do not excite it: what moves {what} in them is the measurement noise (signal-to-noise {snr:.1}, at least {MIN_SNR} needed)"
        ))
    })
}

fn fmt_sig(v: f64) -> String {
    if v.is_finite() && v >= 0.01 {
        format!("{v:.3}")
    } else if v.is_finite() {
        format!("{v:.2e}")
    } else {
        "∞".into()
    }
}

/// Identifies the mass properties from measured flight data (module docs).
pub fn identify(
    vehicle: &Vehicle,
    data: &FlightData,
    options: &Options,
) -> Result<Identification, IdentError> {
    let sys = build_system(vehicle, data, options)?;
    let estimate = solve(&sys, hac_lags(options))?;
    let properties = mass_properties(vehicle, &estimate, &options.acceptance);
    let samples = sys.b.len() / 2;
    Ok(Identification {
        estimate,
        properties,
        samples,
        span: samples as f64 * options.step,
        latency: options.latency,
    })
}

/// [`identify`] at each candidate latency [s], keeping the one whose weighted residual is
/// least: the latency estimated from the data themselves.
pub fn identify_latency_search(
    vehicle: &Vehicle,
    data: &FlightData,
    options: &Options,
    candidates: &[f64],
) -> Result<Identification, IdentError> {
    let mut best: Option<(f64, Identification)> = None;
    for &l in candidates {
        let o = Options {
            latency: l,
            ..*options
        };
        let id = identify(vehicle, data, &o)?;
        let r = &id.estimate.residual_rms;
        let score = r[0] * r[0] + r[1] * r[1];
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            best = Some((score, id));
        }
    }
    best.map(|(_, id)| id)
        .ok_or(IdentError::BadOption("latency candidates"))
}
