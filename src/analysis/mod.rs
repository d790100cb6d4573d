//! Closed-loop analysis: the decentralized controller of Sec. III (eq. 3–8) on the planar PAM,
//! linearised about hover or about an instant of a task, in exact discrete time.
//!
//! The model:
//! - the plant is the planar chain of [`plant`] (eq. 1–2 as a Lagrangian chain), with the rotors'
//!   and the velocity servos' first-order lags;
//! - the controller is the station's own [`Controller`] with the mode's feed-forward
//!   (CONVENTIONS §3), differentiated numerically, so the analysis follows the code that flies;
//! - sampling: the propellers' command is held for a 500 Hz period and the arm's for a 250 Hz
//!   period (zero-order hold); the state latency is a whole number of base steps (half the
//!   propeller period, 1 ms); the loop is lifted over the arm's period, where it is time-invariant.
//!
//! Outputs: the closed-loop eigenvalues grouped into named modes ([`Mode`]), the delay margin
//! ([`delay_margin`]), the gain margins of each loop and the inertia margin ([`margins`]).
//! Pure: no clock, no threads, no I/O.

pub mod design;
mod lifted;
mod margins;
pub mod modes;
pub mod plant;
pub mod step;

pub use design::{design, DesignReport, DesignTargets, Scenario};
pub use lifted::Lifted;
pub use margins::{gain_bounds, margins, GainBound, LoopMargin, Margins};
pub use modes::{Mode, ModeKind};
pub use plant::{PlantModel, PlantParams};

use crate::control::{ControlOutput, ControlState, Controller, JointReference};
use crate::flatness::{
    from_flat_outputs, joint_references, rotation_y, FeedForwardMode, LinkNominal, Nominal, Plan,
    Workspace,
};
use crate::vehicle::{Gains, Vehicle};
use nalgebra::{DMatrix, DVector, Vector3};

/// Why an analysis cannot be made. Each names the field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisError {
    /// A gain, lag, rate or latency is NaN or infinite, or out of its range.
    #[error("{field}: {reason}")]
    BadInput { field: String, reason: String },
    /// The vehicle lacks what the linearisation needs (a massless, inertialess chain).
    #[error("the vehicle cannot be linearised: {0}")]
    Singular(String),
    /// The flat outputs at the operating point have no nominal (free fall).
    #[error("no nominal at the operating point: {0}")]
    Nominal(String),
    /// The eigenvalue solver did not converge (a NaN or a wildly scaled model).
    #[error("the eigenvalue solver did not converge on the closed loop")]
    NoConvergence,
}

fn bad(field: impl Into<String>, reason: impl Into<String>) -> AnalysisError {
    AnalysisError::BadInput {
        field: field.into(),
        reason: reason.into(),
    }
}

/// What the loop runs on besides the vehicle and the gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    pub plant: PlantParams,
    /// State latency [s], rounded to whole base steps.
    pub latency: f64,
    /// Propeller and arm command rates [Hz] (the arm's divides the propellers').
    pub prop_rate: f64,
    pub arm_rate: f64,
    /// The feed-forward mode (it changes the joint references, CONVENTIONS §3).
    pub mode: FeedForwardMode,
}

impl LoopConfig {
    /// Ideal actuators, no latency, protocentric, at the given rates.
    pub fn ideal(prop_rate: f64, arm_rate: f64) -> Self {
        Self {
            plant: PlantParams::IDEAL,
            latency: 0.0,
            prop_rate,
            arm_rate,
            mode: FeedForwardMode::Dynamic,
        }
    }

    /// Checks every number; names the first that is wrong.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let p = &self.plant;
        for (name, v) in [
            ("rotor_lag_s", p.rotor_lag),
            ("servo_lag_s", p.servo_lag),
            ("servo_inner_lag_s", p.servo_inner_lag),
            ("latency_s", self.latency),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(bad(name, format!("{v} is not in [0, 1] s")));
            }
        }
        if !(p.servo_integral_rate.is_finite() && p.servo_integral_rate >= 0.0) {
            return Err(bad(
                "servo_integral_rate_per_s",
                format!("{} is not a rate ≥ 0", p.servo_integral_rate),
            ));
        }
        if !p.attachment_offset_z.is_finite() || p.attachment_offset_z.abs() > 1.0 {
            return Err(bad(
                "attachment_offset_z_m",
                format!("{} is not in [−1, 1] m", p.attachment_offset_z),
            ));
        }
        if !(p.base_inertia_scale.is_finite() && p.base_inertia_scale > 0.0) {
            return Err(bad(
                "base_inertia_scale",
                format!("{} is not a positive number", p.base_inertia_scale),
            ));
        }
        for (name, v) in [
            ("prop_rate_hz", self.prop_rate),
            ("arm_rate_hz", self.arm_rate),
        ] {
            if !(v.is_finite() && (1.0..=10_000.0).contains(&v)) {
                return Err(bad(name, format!("{v} is not in [1, 10000] Hz")));
            }
        }
        let every = self.prop_rate / self.arm_rate;
        if (every - every.round()).abs() > 1e-9 || every.round() < 1.0 {
            return Err(bad(
                "arm_rate_hz",
                format!(
                    "{} Hz does not divide the propeller rate {} Hz",
                    self.arm_rate, self.prop_rate
                ),
            ));
        }
        Ok(())
    }

    /// Base steps per propeller period (the latency's resolution is one base step).
    pub const STEPS_PER_PROP: usize = 2;

    /// The base step [s].
    pub fn base_step(&self) -> f64 {
        1.0 / (self.prop_rate * Self::STEPS_PER_PROP as f64)
    }

    /// Propeller periods per arm period.
    pub fn arm_every(&self) -> usize {
        (self.prop_rate / self.arm_rate).round().max(1.0) as usize
    }

    /// The latency in whole base steps.
    pub fn latency_steps(&self) -> usize {
        (self.latency / self.base_step()).round() as usize
    }
}

/// The nominal the loop is linearised about: the dynamic nominal's state, and the mode's
/// feed-forward (CONVENTIONS §3).
#[derive(Debug, Clone)]
pub struct OperatingPoint {
    pub nominal: Nominal,
    pub links: Vec<LinkNominal>,
}

impl OperatingPoint {
    /// Hover with P0 at altitude `z0` [m] (NED) and the links at absolute angles `q` [rad].
    pub fn hover(
        vehicle: &Vehicle,
        z0: f64,
        q: &[f64],
        mode: FeedForwardMode,
    ) -> Result<Self, AnalysisError> {
        if q.len() != vehicle.link_count() {
            return Err(bad(
                "q",
                format!(
                    "{} link angles for a vehicle with {} links",
                    q.len(),
                    vehicle.link_count()
                ),
            ));
        }
        if let Some(k) = q.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("q[{k}]"), "not a finite angle"));
        }
        let mut ws = Workspace::new(vehicle);
        ws.flat.form = crate::flatness::Form::Base;
        ws.flat.p = [
            crate::flatness::Jet::constant(0.0),
            crate::flatness::Jet::constant(z0),
        ];
        for (j, v) in ws.flat.q.iter_mut().zip(q) {
            *j = crate::flatness::Jet::constant(*v);
        }
        Self::from_workspace(vehicle, 0.0, mode, &mut ws)
    }

    /// The instant `t` [s] of `plan` (frozen-time linearisation along a task).
    pub fn on_plan(
        vehicle: &Vehicle,
        plan: &Plan,
        t: f64,
        mode: FeedForwardMode,
    ) -> Result<Self, AnalysisError> {
        let mut ws = Workspace::new(vehicle);
        plan.eval(t, &mut ws.flat);
        Self::from_workspace(vehicle, t, mode, &mut ws)
    }

    fn from_workspace(
        vehicle: &Vehicle,
        t: f64,
        mode: FeedForwardMode,
        ws: &mut Workspace,
    ) -> Result<Self, AnalysisError> {
        let nominal = from_flat_outputs(vehicle, t, mode, ws)
            .map_err(|e| AnalysisError::Nominal(e.to_string()))?;
        Ok(Self {
            nominal,
            links: ws.links.clone(),
        })
    }
}

/// Index layout of the continuous state `X = [q, q̇_free, s, a, v_ref, ∫e]`: coordinates, the
/// free coordinates' rates, the prescribed joints' rates (ideal servos), the rotors' actual
/// thrust and pitch torque (when they lag), and each PI-looped servo's filtered reference and
/// integral.
#[derive(Debug, Clone)]
pub struct StateLayout {
    pub nq: usize,
    pub free: Vec<usize>,
    pub prescribed: Vec<usize>,
    pub rotor_states: bool,
    /// Joints (0-based) whose servo runs its inner PI loop, with its gains (k_p, k_i).
    pub servo_loop: Vec<(usize, f64, f64)>,
}

impl StateLayout {
    pub fn len(&self) -> usize {
        self.nq
            + self.free.len()
            + self.prescribed.len()
            + if self.rotor_states { 2 } else { 0 }
            + 2 * self.servo_loop.len()
    }
    pub(crate) fn servo(&self) -> usize {
        self.rotor() + if self.rotor_states { 2 } else { 0 }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Index of the rate of coordinate `i` in X.
    pub fn rate(&self, i: usize) -> usize {
        if let Some(k) = self.free.iter().position(|&f| f == i) {
            self.nq + k
        } else {
            let k = self.prescribed.iter().position(|&f| f == i).unwrap_or(0);
            self.nq + self.free.len() + k
        }
    }
    fn rotor(&self) -> usize {
        self.nq + self.free.len() + self.prescribed.len()
    }
}

/// The linearised loop in continuous time: `δẊ = A δX + B δU` and the controller
/// `δU = K δX_measured`. U = [u_t, u_r, joint commands] (torque or velocity per joint).
#[derive(Debug, Clone)]
pub struct Linearised {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub k: DMatrix<f64>,
    pub layout: StateLayout,
    /// Coordinates' names: x, z, pitch, joint a.l.
    pub names: Vec<String>,
    /// The plant's rigid pitch inertia about the system CoM at the point [kg m²].
    pub locked_pitch_inertia: f64,
    /// The operating state X the loop is linearised about (its rotor and servo states
    /// included): where a step test's [`step::predict`] starts from and goes to.
    pub x0: DVector<f64>,
    /// The controller's output there, U = [u_t, u_r, joint commands].
    pub u0: DVector<f64>,
}

/// Checks the gains against the vehicle: finite, non-negative, one per joint (the gains file's
/// own validation; the GUI's edits come here without a file).
pub fn check_gains(vehicle: &Vehicle, gains: &Gains) -> Result<(), AnalysisError> {
    gains
        .clone()
        .validate(vehicle)
        .map_err(|e| AnalysisError::BadInput {
            field: e.field,
            reason: e.reason,
        })
}

fn coordinate_names(vehicle: &Vehicle) -> Vec<String> {
    let mut names = vec!["x".to_string(), "z".to_string(), "pitch".to_string()];
    for (a, arm) in vehicle.arms.iter().enumerate() {
        for l in 0..arm.links.len() {
            names.push(format!("joint {}.{}", a + 1, l + 1));
        }
    }
    names
}

/// Linearises plant and controller about `op`.
pub fn linearise(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    op: &OperatingPoint,
) -> Result<Linearised, AnalysisError> {
    cfg.validate()?;
    check_gains(vehicle, gains)?;
    let plant = PlantModel::new(vehicle, cfg.plant);
    // The servos' inner loops are tuned on their load at the rest pose (as the simulator's).
    let servo_loop = if cfg.plant.servo_inner_lag > 0.0 {
        let mut rest = vec![0.0; plant.nq];
        vehicle.rest_joint_angles(&mut rest[3..]);
        let j = plant.servo_load_inertia(&rest);
        (0..vehicle.link_count())
            .filter(|&k| plant.is_velocity_joint(k))
            .map(|k| {
                let kp = j[k] / cfg.plant.servo_inner_lag;
                (k, kp, kp * cfg.plant.servo_integral_rate)
            })
            .collect()
    } else {
        Vec::new()
    };
    let layout = StateLayout {
        nq: plant.nq,
        free: plant.free.clone(),
        prescribed: plant.prescribed.clone(),
        rotor_states: cfg.plant.rotor_lag > 0.0,
        servo_loop,
    };
    let n = vehicle.link_count();
    let nx = layout.len();
    let nu = 2 + n;

    // The operating point: the dynamic nominal's configuration and rates.
    let nom = &op.nominal;
    let mut q = vec![0.0; plant.nq];
    let mut dq = vec![0.0; plant.nq];
    q[0] = nom.p0[0];
    q[1] = nom.p0[1];
    q[2] = nom.theta0;
    dq[0] = nom.dp0[0];
    dq[1] = nom.dp0[1];
    dq[2] = nom.dtheta0;
    for (j, l) in op.links.iter().enumerate() {
        q[3 + j] = l.theta;
        dq[3 + j] = l.dtheta;
    }
    let (m0, _) = plant.mass_and_bias(&q, &dq);
    let mff = select(&m0, &layout.free, &layout.free);
    if mff.clone().try_inverse().is_none() || !m0.iter().all(|v| v.is_finite()) {
        return Err(AnalysisError::Singular(
            "the mass matrix is singular: a body without mass or inertia?".into(),
        ));
    }

    // The controller, evaluated on a measured state built from X.
    let mut law = ControlLaw::new(vehicle, gains, op);
    let mut x0 = DVector::zeros(nx);
    for i in 0..plant.nq {
        x0[i] = q[i];
        x0[layout.rate(i)] = dq[i];
    }
    let u0 = law.eval(vehicle, &layout, &x0);
    if layout.rotor_states {
        let r = layout.rotor();
        x0[r] = u0[0];
        x0[r + 1] = u0[1];
    }
    // Looped servos: the reference sits at the commanded motor rate. The integral, which holds
    // the static load, enters linearly, so its operating value does not change A or B.
    {
        let cmd: Vec<f64> = (0..n).map(|j| u0[2 + j]).collect();
        let s0 = layout.servo();
        for (i, (k, _, _)) in layout.servo_loop.iter().enumerate() {
            x0[s0 + i] = plant.motor_rate(*k, &cmd);
        }
    }
    let dyn_f = |x: &DVector<f64>, u: &DVector<f64>| dynamics(&plant, &layout, x, u);

    // Central differences (the functions are smooth; steps well above round-off).
    let mut a = DMatrix::zeros(nx, nx);
    let mut b = DMatrix::zeros(nx, nu);
    let mut k = DMatrix::zeros(nu, nx);
    let eps = 1e-6;
    for i in 0..nx {
        let h = eps * (1.0 + x0[i].abs());
        let mut xp = x0.clone();
        let mut xm = x0.clone();
        xp[i] += h;
        xm[i] -= h;
        let col = (dyn_f(&xp, &u0) - dyn_f(&xm, &u0)) / (2.0 * h);
        a.set_column(i, &col);
        let kc = (law.eval(vehicle, &layout, &xp) - law.eval(vehicle, &layout, &xm)) / (2.0 * h);
        k.set_column(i, &kc);
    }
    for i in 0..nu {
        let h = eps * (1.0 + u0[i].abs());
        let mut up = u0.clone();
        let mut um = u0.clone();
        up[i] += h;
        um[i] -= h;
        let col = (dyn_f(&x0, &up) - dyn_f(&x0, &um)) / (2.0 * h);
        b.set_column(i, &col);
    }
    if !(a
        .iter()
        .chain(b.iter())
        .chain(k.iter())
        .all(|v| v.is_finite()))
    {
        return Err(AnalysisError::Singular(
            "the linearised loop has non-finite entries".into(),
        ));
    }
    Ok(Linearised {
        a,
        b,
        k,
        names: coordinate_names(vehicle),
        locked_pitch_inertia: plant.locked_pitch_inertia(&q),
        layout,
        x0,
        u0,
    })
}

fn select(m: &DMatrix<f64>, rows: &[usize], cols: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), cols.len(), |i, j| m[(rows[i], cols[j])])
}

/// Ẋ = f(X, U) of the planar plant with its lags.
fn dynamics(
    plant: &PlantModel,
    layout: &StateLayout,
    x: &DVector<f64>,
    u: &DVector<f64>,
) -> DVector<f64> {
    let nq = layout.nq;
    let n = nq - 3;
    let q: Vec<f64> = (0..nq).map(|i| x[i]).collect();
    let dq: Vec<f64> = (0..nq).map(|i| x[layout.rate(i)]).collect();
    let mut dx = DVector::zeros(layout.len());
    for i in 0..nq {
        dx[i] = dq[i];
    }
    // Rotors: the actual collective thrust and pitch torque lag their commands.
    let (u_t, u_r) = if layout.rotor_states {
        let r = layout.rotor();
        let tau = plant.params.rotor_lag;
        dx[r] = (u[0] - x[r]) / tau;
        dx[r + 1] = (u[1] - x[r + 1]) / tau;
        (x[r], x[r + 1])
    } else {
        (u[0], u[1])
    };
    // Velocity servos: the joint rate lags its command (eq. 8 through the servo).
    let servo_tau = plant.params.servo_lag.max(plant::IDEAL_SERVO_LAG);
    let mut ddq = vec![0.0; nq];
    for &i in &layout.prescribed {
        ddq[i] = (u[2 + (i - 3)] - dq[i]) / servo_tau;
    }
    let mut tau = vec![0.0; n];
    for j in 0..n {
        if !plant.is_velocity_joint(j) {
            tau[j] = u[2 + j];
        }
    }
    // Looped servos: the motor-rate command through the first-order response, then the PI
    // loop on the motor rate; the motor torques reach the joints through τ = Tᵀ m.
    if !layout.servo_loop.is_empty() {
        let s0 = layout.servo();
        let ns = layout.servo_loop.len();
        let cmd: Vec<f64> = (0..n).map(|j| u[2 + j]).collect();
        let rates: Vec<f64> = (0..n).map(|j| dq[3 + j]).collect();
        let mut motor = vec![0.0; n];
        for (i, &(k, kp, ki)) in layout.servo_loop.iter().enumerate() {
            let v_ref = x[s0 + i];
            let e = v_ref - plant.motor_rate(k, &rates);
            motor[k] = kp * e + ki * x[s0 + ns + i];
            dx[s0 + i] = (plant.motor_rate(k, &cmd) - v_ref) / servo_tau;
            dx[s0 + ns + i] = e;
        }
        for (k, m) in motor.iter().enumerate() {
            let (a, b) = plant.transmission[k];
            tau[k] += b * m;
            if a != 0.0 && k > 0 {
                tau[k - 1] += a * m;
            }
        }
    }
    let (m, h) = plant.mass_and_bias(&q, &dq);
    let rhs_all = plant.input_force(&q, u_t, u_r, &tau) + h;
    // M_ff q̈_f = (Q + h)_f − M_fp q̈_p.
    let free = &layout.free;
    let mut rhs = DVector::from_fn(free.len(), |a, _| rhs_all[free[a]]);
    for (a, &i) in free.iter().enumerate() {
        for &p in &layout.prescribed {
            rhs[a] -= m[(i, p)] * ddq[p];
        }
    }
    let mff = select(&m, free, free);
    let sol = mff
        .lu()
        .solve(&rhs)
        .unwrap_or_else(|| DVector::from_element(free.len(), f64::NAN));
    for (a, &i) in free.iter().enumerate() {
        ddq[i] = sol[a];
    }
    for i in 0..nq {
        dx[layout.rate(i)] = ddq[i];
    }
    dx
}

/// The station's controller and the mode's references at a fixed operating point.
struct ControlLaw {
    controller: Controller,
    state: ControlState,
    joints: JointReference,
    out: ControlOutput,
    /// The mode's 3D feed-forward at the point (the same for every evaluation).
    ff: crate::flatness::FeedForward3d,
    nominal: Nominal,
    links: Vec<LinkNominal>,
}

impl ControlLaw {
    fn new(vehicle: &Vehicle, gains: &Gains, op: &OperatingPoint) -> Self {
        let n = vehicle.link_count();
        Self {
            controller: Controller::new(vehicle, gains.clone()),
            state: ControlState::at_rest(n),
            joints: JointReference {
                theta_d: vec![0.0; n],
                dtheta_d: vec![0.0; n],
                tau_d: op.links.iter().map(|l| l.tau_ff).collect(),
                velocity_lead: vec![0.0; n],
            },
            out: ControlOutput::new(vehicle),
            ff: op.nominal.lift(vehicle),
            nominal: op.nominal,
            links: op.links.clone(),
        }
    }

    /// U for the measured state X: what the flight loop's tick computes (flight/tick.rs).
    fn eval(&mut self, vehicle: &Vehicle, layout: &StateLayout, x: &DVector<f64>) -> DVector<f64> {
        let nq = layout.nq;
        let s = &mut self.state;
        s.p0 = Vector3::new(x[0], 0.0, x[1]);
        s.v0 = Vector3::new(x[layout.rate(0)], 0.0, x[layout.rate(1)]);
        s.r0 = rotation_y(x[2]);
        s.omega0 = Vector3::new(0.0, x[layout.rate(2)], 0.0);
        for j in 0..nq - 3 {
            s.theta[j] = x[3 + j];
            s.dtheta[j] = x[layout.rate(3 + j)];
        }
        joint_references(
            vehicle,
            &self.nominal,
            &self.links,
            (x[2], x[layout.rate(2)]),
            &mut self.joints.theta_d,
            &mut self.joints.dtheta_d,
        );
        self.controller.reset();
        self.controller.update(
            vehicle,
            &self.state,
            &self.ff,
            &self.joints,
            0.0,
            &mut self.out,
        );
        let mut u = DVector::zeros(2 + nq - 3);
        u[0] = self.out.u_t;
        u[1] = self.out.u_r.y;
        for j in 0..nq - 3 {
            u[2 + j] = self.out.joint[j];
        }
        u
    }
}

/// Modes and the delay margin: what the GUI shows on every edit.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// Every closed-loop mode, least damped first.
    pub modes: Vec<Mode>,
    /// All eigenvalues inside the unit circle.
    pub stable: bool,
    /// Extra state latency before the first mode goes unstable [s]: 0 when already unstable,
    /// infinite when no latency destabilises the loop.
    pub delay_margin: f64,
    /// The rigid pitch inertia about the system CoM at the operating point [kg m²].
    pub locked_pitch_inertia: f64,
    /// The sampling: base step [s] and lifted period [s].
    pub base_step: f64,
    pub period: f64,
}

impl Analysis {
    /// The least damped plant mode (the one a ring-down shows), if any.
    pub fn dominant(&self) -> Option<&Mode> {
        self.modes
            .iter()
            .filter(|m| m.kind == ModeKind::Plant && m.frequency_hz > 0.0)
            .max_by(|a, b| a.growth_rate().total_cmp(&b.growth_rate()))
    }

    /// The least damped mode of all.
    pub fn least_damped(&self) -> Option<&Mode> {
        self.modes.first()
    }

    /// One line in plain words, for an arming check or an edit warning.
    pub fn verdict(&self) -> Option<String> {
        let m = self.least_damped()?;
        if !self.stable {
            Some(format!(
                "the {} mode is unstable with these gains: ζ = {:.3} at {:.2} Hz",
                m.name, m.damping, m.frequency_hz
            ))
        } else {
            None
        }
    }
}

/// Linearises, lifts and analyses: modes and the delay margin.
pub fn analyse(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    op: &OperatingPoint,
) -> Result<Analysis, AnalysisError> {
    let lin = linearise(vehicle, gains, cfg, op)?;
    let lifted = Lifted::new(&lin, cfg);
    let eig = lifted.closed_loop_eigenvalues()?;
    let modes = modes::classify(&lifted, &lin, &eig);
    let stable = eig.iter().all(|l| l.norm() < 1.0);
    let delay_margin = if stable { lifted.delay_margin()? } else { 0.0 };
    Ok(Analysis {
        modes,
        stable,
        delay_margin,
        locked_pitch_inertia: lin.locked_pitch_inertia,
        base_step: cfg.base_step(),
        period: lifted.period,
    })
}

/// Only the stability (the spectral radius of the lifted closed loop), for margins and design.
pub fn spectral_radius(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    op: &OperatingPoint,
) -> Result<f64, AnalysisError> {
    let lin = linearise(vehicle, gains, cfg, op)?;
    let lifted = Lifted::new(&lin, cfg);
    let eig = lifted.closed_loop_eigenvalues()?;
    Ok(eig.iter().map(|l| l.norm()).fold(0.0, f64::max))
}

#[cfg(test)]
mod tests;
