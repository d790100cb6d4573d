//! Nominal states and inputs of a planar PAM from its flat outputs: eq. (9)–(17).
//!
//! Everything is computed with 4th-order jets, so p_c⁽²⁾…p_c⁽⁴⁾ (eq. 11–13), w (eq. 9) and θ0,
//! θ̇0, θ̈0, u_t (eq. 10) are exact. The joint torques of eq. (14) come from an equivalent planar
//! recursive Newton–Euler pass along each arm, and u_r from eq. (15).
//!
//! An arm attached off P0 (`Arm::attachment` = a ≠ 0) moves the system's CoM by R(θ0) a times
//! its mass fraction, so θ0 of eq. (10) depends on its own derivatives: it is solved as the
//! fixed point of eq. (9)–(10) on 10th-order jets ([`solve_pitch`]), and eq. (15) gains each
//! arm's reaction moment about P0. docs/flatness.md derives both and the contraction.

use super::jet::{rotate_xz, Jet, Jet2, JetN, HIGH_ORDER};
use super::plan::Plan;
use super::trajectory::{base_position, FlatOutputs, Form};
use crate::vehicle::{Vehicle, GRAVITY, MAX_LINKS};
use nalgebra::{Matrix3, Vector3};
use std::fmt;
use std::str::FromStr;

/// Below this ‖w‖ [m/s²] the thrust direction, hence θ0, is undefined (free fall).
pub const FREE_FALL_THRESHOLD: f64 = 1e-3 * GRAVITY;

/// Most fixed-point passes of the non-protocentric pitch ([`solve_pitch`]); the paper's
/// trajectories with the 6 cm offset converge in 9 or 10.
pub const MAX_PITCH_ITERATIONS: u32 = 16;
/// The pitch has converged when a pass changes θ0, θ̇0 and θ̈0/2 (its first three Taylor
/// coefficients) by at most this, relative to 1 + their size.
pub const PITCH_TOLERANCE: f64 = 1e-13;
/// The offset's second correction to θ0 must be at most this fraction of its first, or the
/// iteration does not contract (the offset is too large for the trajectory's accelerations).
pub const MAX_PITCH_CONTRACTION: f64 = 0.5;
/// Added to the change a correction is compared with (Taylor coefficients of θ0 [rad, rad/s,
/// rad/s²/2]), so that a pitch near zero does not make the ratio meaningless.
const PITCH_ALLOWANCE: f64 = 0.01;

/// The feed-forward methods of Sec. V, as CONVENTIONS §3 reads them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FeedForwardMode {
    /// Method 1: only the total mass is compensated; no nominal base attitude or joint torque.
    Minimal,
    /// Method 2: the nominal with all trajectory derivatives set to zero (gravity only).
    Static,
    /// Method 3: the full flatness-based nominal (the paper's proposal).
    Dynamic,
}

impl FeedForwardMode {
    pub const ALL: [FeedForwardMode; 3] = [Self::Minimal, Self::Static, Self::Dynamic];

    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Minimal => "minimal",
            Self::Static => "static",
            Self::Dynamic => "dynamic",
        }
    }
}

impl fmt::Display for FeedForwardMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for FeedForwardMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "minimal" => Ok(Self::Minimal),
            "static" => Ok(Self::Static),
            "dynamic" => Ok(Self::Dynamic),
            other => Err(format!(
                "unknown feed-forward mode `{other}` (expected minimal, static or dynamic)"
            )),
        }
    }
}

/// Why a nominal cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlatnessError {
    /// ‖w‖ → 0: the trajectory asks for free fall, and θ0 is undefined (eq. 10).
    #[error("the trajectory asks for free fall at t = {t:.4} s (|w| = {w_norm:.2e} m/s²): the base pitch is undefined there")]
    FreeFall { t: f64, w_norm: f64 },
    /// The fixed point of the non-protocentric pitch does not contract: each pass changes θ0 by
    /// `ratio` times the last (the arms' attachment offset is too large for this motion).
    #[error("the base pitch does not converge at t = {t:.4} s: with the arms' attachment offset each pass changes it by {ratio:.2} times the last (at most {MAX_PITCH_CONTRACTION}); the offset is too large for this motion")]
    NoContraction { t: f64, ratio: f64 },
}

/// How the last non-protocentric pitch was solved ([`solve_pitch`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PitchSolve {
    /// Fixed-point passes (0 for a protocentric vehicle: eq. (10) is explicit).
    pub iterations: u32,
    /// The offset's second correction over its first (0 when the first was below rounding):
    /// the observed contraction, about |c| Ω²/g for the trajectory's dominant frequency Ω.
    pub contraction: f64,
    /// The last pass's change of θ0, θ̇0 and θ̈0/2 (their Taylor coefficients): the accuracy of
    /// the solved pitch, below [`PITCH_TOLERANCE`] once converged.
    pub last_change: f64,
}

/// The base's nominal state and inputs at one instant. Per-link values are in
/// [`Workspace::links`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nominal {
    /// Time [s] on the plan's clock.
    pub t: f64,
    pub mode: FeedForwardMode,
    /// P0 position (x, z) [m], velocity [m/s] and acceleration [m/s²].
    pub p0: [f64; 2],
    pub dp0: [f64; 2],
    pub ddp0: [f64; 2],
    /// Pitch θ0 [rad] and its rates, eq. (10).
    pub theta0: f64,
    pub dtheta0: f64,
    pub ddtheta0: f64,
    /// Dynamic nominal thrust [N] (eq. 10) and base torque [N m] (eq. 15).
    pub u_t: f64,
    pub u_r: f64,
    /// The chosen mode's feed-forward thrust and base torque (CONVENTIONS §3).
    pub u_t_ff: f64,
    pub u_r_ff: f64,
}

/// One link's nominal.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkNominal {
    /// Absolute angle q from z_W [rad], rate, acceleration.
    pub q: f64,
    pub dq: f64,
    pub ddq: f64,
    /// Relative joint angle θ_k = q_k − q_{k−1} (q_0 = θ0) [rad], rate, acceleration.
    pub theta: f64,
    pub dtheta: f64,
    pub ddtheta: f64,
    /// Dynamic nominal joint torque [N m], eq. (14).
    pub tau: f64,
    /// The chosen mode's feed-forward torque [N m].
    pub tau_ff: f64,
}

impl LinkNominal {
    /// One field of every link, flat, for the vehicle's chain maps (kinematics.rs), which read
    /// slices: `f` picks the field. Entries past the links (at most `MAX_LINKS`) are 0.
    ///
    /// ```
    /// # use pam_station::flatness::LinkNominal;
    /// let links = [LinkNominal { q: 0.5, ..Default::default() }];
    /// assert_eq!(LinkNominal::gather(&links, |l| l.q)[0], 0.5);
    /// ```
    pub fn gather(links: &[LinkNominal], f: impl Fn(&LinkNominal) -> f64) -> [f64; MAX_LINKS] {
        let mut out = [0.0; MAX_LINKS];
        for (o, l) in out.iter_mut().zip(links) {
            *o = f(l);
        }
        out
    }
}

/// A jet of the non-protocentric pitch solve: value and derivatives 1 to 10.
type JetH = JetN<HIGH_ORDER>;

/// Preallocated scratch and outputs for [`evaluate`]; one per vehicle.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// The flat outputs; with their high-order jets when the vehicle is not protocentric.
    pub flat: FlatOutputs,
    sc: Vec<(Jet, Jet)>,
    joint: Vec<Jet2>,
    com: Vec<Jet2>,
    /// Per arm: the force [N] the base exerts on the arm at its first joint, dynamic and static
    /// (from the Newton–Euler pass; its moment about P0 enters eq. (15) when a ≠ 0).
    arm_force: Vec<[f64; 2]>,
    arm_force_static: Vec<[f64; 2]>,
    /// High-order scratch of the pitch solve: flat outputs and link sin/cos.
    high_p: [JetH; 2],
    high_q: Vec<JetH>,
    high_sc: Vec<(JetH, JetH)>,
    /// How the last pitch was solved.
    pub pitch_solve: PitchSolve,
    /// Per link, in the vehicle's order (arms, then links).
    pub links: Vec<LinkNominal>,
    /// The mode's feed-forward rotor thrusts [N].
    pub thrusts: Vec<f64>,
    /// The dynamic nominal's rotor thrusts [N] (what the vehicle must produce).
    pub thrusts_dynamic: Vec<f64>,
}

impl Workspace {
    pub fn new(vehicle: &Vehicle) -> Self {
        let n = vehicle.link_count();
        let r = vehicle.rotors.count();
        let a = vehicle.arms.len();
        Self {
            flat: if vehicle.is_protocentric() {
                FlatOutputs::new(n)
            } else {
                FlatOutputs::with_high_order(n)
            },
            sc: vec![(Jet::ZERO, Jet::ZERO); n],
            joint: vec![[Jet::ZERO; 2]; n],
            com: vec![[Jet::ZERO; 2]; n],
            arm_force: vec![[0.0; 2]; a],
            arm_force_static: vec![[0.0; 2]; a],
            high_p: [JetH::ZERO; 2],
            high_q: vec![JetH::ZERO; n],
            high_sc: vec![(JetH::ZERO, JetH::ZERO); n],
            pitch_solve: PitchSolve::default(),
            links: vec![LinkNominal::default(); n],
            thrusts: vec![0.0; r],
            thrusts_dynamic: vec![0.0; r],
        }
    }
}

/// The nominal of `plan` at time `t` for `mode`. Allocation-free.
pub fn evaluate(
    vehicle: &Vehicle,
    plan: &Plan,
    t: f64,
    mode: FeedForwardMode,
    ws: &mut Workspace,
) -> Result<Nominal, FlatnessError> {
    plan.eval(t, &mut ws.flat);
    from_flat_outputs(vehicle, t, mode, ws)
}

/// The nominal for the flat outputs already in `ws.flat` (time `t` only labels the result).
pub fn from_flat_outputs(
    vehicle: &Vehicle,
    t: f64,
    mode: FeedForwardMode,
    ws: &mut Workspace,
) -> Result<Nominal, FlatnessError> {
    let m_s = vehicle.total_mass();
    for (sc, q) in ws.sc.iter_mut().zip(&ws.flat.q) {
        *sc = q.sin_cos();
    }
    // Off P0, θ0 comes first: the fixed point of eq. (9)–(10) (docs/flatness.md).
    let pitch = if vehicle.is_protocentric() {
        ws.pitch_solve = PitchSolve::default();
        None
    } else {
        Some(solve_pitch(vehicle, t, ws)?)
    };
    let theta_sc = pitch.map(|p| p.theta.sin_cos());
    let mut p0 = ws.flat.base_position(vehicle, &ws.sc);
    if let (Some(sc0), Form::EndEffector, Some(arm)) =
        (theta_sc, ws.flat.form, vehicle.arms.first())
    {
        // Fact 1 with the offset: p0 = p_e − Σ R(q_i) d̄_i − R(θ0) a_1.
        let a = rotate_xz(sc0, arm.attachment);
        p0 = [p0[0] - a[0], p0[1] - a[1]];
    }

    // Joint and CoM positions along each arm, eq. (12)–(13), from the first joint at
    // p0 + R(θ0) a (a = 0 when protocentric).
    let mut k = 0;
    for arm in &vehicle.arms {
        let mut joint = match theta_sc {
            Some(sc0) => {
                let a = rotate_xz(sc0, arm.attachment);
                [p0[0] + a[0], p0[1] + a[1]]
            }
            None => p0,
        };
        for link in &arm.links {
            ws.joint[k] = joint; // eq. (12): p_m = p0 + Σ_{i<ν} R(q_i) d̄_i
            let d = rotate_xz(ws.sc[k], link.d);
            ws.com[k] = [joint[0] + d[0], joint[1] + d[1]]; // eq. (13)
            let d_bar = rotate_xz(ws.sc[k], link.d_bar());
            joint = [joint[0] + d_bar[0], joint[1] + d_bar[1]];
            k += 1;
        }
    }

    let (theta0, dtheta0, ddtheta0, u_t) = match pitch {
        // The fixed point already holds eq. (10) with the offset's CoM motion.
        Some(p) => (p.theta.v(), p.theta.d(1), p.theta.d(2), m_s * p.w_norm),
        None => protocentric_pitch(vehicle, ws, t, m_s)?,
    };

    // Relative joint angles: θ_k = q_k − q_{k−1}, with q_0 = θ0 (Sec. IV), for the angles, their
    // rates and their accelerations.
    for (l, q) in ws.links.iter_mut().zip(&ws.flat.q) {
        (l.q, l.dq, l.ddq) = (q.v(), q.d(1), q.d(2));
    }
    let n = ws.links.len().min(MAX_LINKS);
    let mut theta = [[0.0; MAX_LINKS]; 3];
    vehicle.relative_from_absolute(
        theta0,
        &LinkNominal::gather(&ws.links, |l| l.q)[..n],
        &mut theta[0][..n],
    );
    vehicle.relative_from_absolute(
        dtheta0,
        &LinkNominal::gather(&ws.links, |l| l.dq)[..n],
        &mut theta[1][..n],
    );
    vehicle.relative_from_absolute(
        ddtheta0,
        &LinkNominal::gather(&ws.links, |l| l.ddq)[..n],
        &mut theta[2][..n],
    );
    for (k, l) in ws.links.iter_mut().take(n).enumerate() {
        (l.theta, l.dtheta, l.ddtheta) = (theta[0][k], theta[1][k], theta[2][k]);
    }

    // Joint torques, eq. (14), by Newton–Euler along each arm.
    joint_torques(vehicle, ws, Dynamics::Full);
    let d_gx = vehicle.base.d_g.x;
    let mut sum_tau1 = first_joint_torques(vehicle, ws);
    if let Some(sc0) = theta_sc {
        // Off P0 the base also carries each arm's reaction force −F_j at R(θ0) a_j: its moment
        // about P0 joins the joint reactions of eq. (15) (docs/flatness.md).
        for (arm, f) in vehicle.arms.iter().zip(&ws.arm_force) {
            let a = rotate_xz(sc0, arm.attachment);
            sum_tau1 += moment_y([a[0].v(), a[1].v()], *f);
        }
    }
    let u_r = vehicle.j0() * ddtheta0 + sum_tau1 - d_gx * u_t; // eq. (15)

    let (u_t_ff, u_r_ff) = match mode {
        FeedForwardMode::Dynamic => {
            for l in &mut ws.links {
                l.tau_ff = l.tau;
            }
            (u_t, u_r)
        }
        FeedForwardMode::Static => {
            // Static: all derivatives of y zero, at the desired configuration. Then w = −g e_z, so
            // θ0 = 0 and u_t = m_s g, and eq. (14)–(15) keep their gravity terms only.
            joint_torques(vehicle, ws, Dynamics::GravityOnly);
            let mut sum_tau1_static = first_joint_ff(vehicle, ws);
            if pitch.is_some() {
                // The arms' weight at their attachments, with θ0 = 0 (R = I).
                for (arm, f) in vehicle.arms.iter().zip(&ws.arm_force_static) {
                    sum_tau1_static += moment_y(arm.attachment, *f);
                }
            }
            (m_s * GRAVITY, sum_tau1_static - d_gx * m_s * GRAVITY)
        }
        FeedForwardMode::Minimal => {
            for l in &mut ws.links {
                l.tau_ff = 0.0;
            }
            (m_s * GRAVITY, 0.0)
        }
    };

    let alloc = vehicle.allocation();
    alloc.thrusts_from_wrench([u_t, 0.0, u_r, 0.0], &mut ws.thrusts_dynamic);
    alloc.thrusts_from_wrench([u_t_ff, 0.0, u_r_ff, 0.0], &mut ws.thrusts);

    Ok(Nominal {
        t,
        mode,
        p0: [p0[0].v(), p0[1].v()],
        dp0: [p0[0].d(1), p0[1].d(1)],
        ddp0: [p0[0].d(2), p0[1].d(2)],
        theta0,
        dtheta0,
        ddtheta0,
        u_t,
        u_r,
        u_t_ff,
        u_r_ff,
    })
}

/// θ0, θ̇0, θ̈0 and u_t of a protocentric vehicle, explicitly from eq. (9)–(11) on the
/// 4th-order jets of the joint and CoM positions already in `ws`.
fn protocentric_pitch(
    vehicle: &Vehicle,
    ws: &Workspace,
    t: f64,
    m_s: f64,
) -> Result<(f64, f64, f64, f64), FlatnessError> {
    let p0 = ws.flat.base_position(vehicle, &ws.sc);
    // Whole-body CoM, eq. (11).
    let mut pc = [
        p0[0].scale(vehicle.base.mass),
        p0[1].scale(vehicle.base.mass),
    ];
    for (k, link) in vehicle.arms.iter().flat_map(|a| a.links.iter()).enumerate() {
        for c in 0..2 {
            pc[c] += ws.com[k][c].scale(link.mass) + ws.joint[k][c].scale(link.motor_mass);
        }
    }
    let pc = [pc[0].scale(1.0 / m_s), pc[1].scale(1.0 / m_s)];

    // eq. (9): w = p̈c − [0, g]; its rates are p_c⁽³⁾ and p_c⁽⁴⁾.
    let (wx, wz) = (pc[0].d(2), pc[1].d(2) - GRAVITY);
    let (dwx, dwz) = (pc[0].d(3), pc[1].d(3));
    let (ddwx, ddwz) = (pc[0].d(4), pc[1].d(4));
    let w2 = wx * wx + wz * wz;
    let w_norm = w2.sqrt();
    if !(w_norm >= FREE_FALL_THRESHOLD) {
        return Err(FlatnessError::FreeFall { t, w_norm });
    }
    // eq. (10)
    let theta0 = (-wx).atan2(-wz);
    let dtheta0 = (wz * dwx - wx * dwz) / w2;
    let ddtheta0 = (ddwx * wz - wx * ddwz) / w2
        - 2.0 * ((wz * wz - wx * wx) * dwx * dwz + (dwx * dwx - dwz * dwz) * wx * wz) / (w2 * w2);
    Ok((theta0, dtheta0, ddtheta0, m_s * w_norm))
}

/// The non-protocentric pitch: θ0 as a jet, and ‖w‖ [m/s²] at it.
#[derive(Debug, Clone, Copy)]
struct Pitch {
    theta: Jet,
    w_norm: f64,
}

/// θ0 of a vehicle whose arms are attached off P0, by fixed-point iteration on the jets
/// (docs/flatness.md, "Non-protocentric arms").
///
/// With each arm's first joint at p0 + R(θ0) a_j, the CoM of eq. (11) is
/// `p_c = p̄_c + R(θ0) c`, where p̄_c does not depend on θ0 and `c = Σ_j M_j a_j / m_s`
/// (minus a_1 in the end-effector form, where p0 itself moves by −R(θ0) a_1). Eq. (9)–(10)
/// then read θ0 = atan2(−w_x, −w_z) with w = p̈̄_c + (R(θ0) c)¨ − [0, g]: θ0 on the left, θ̈0 on
/// the right. Each pass evaluates the right side with the last θ0 jet; a pass's change shrinks
/// by about (|c| ω²/g) (0.005 for the paper's trajectories with the 6 cm offset). On jets of
/// [`HIGH_ORDER`] coefficients the derivatives above the 10th are not known and are taken as 0;
/// their effect on θ0, θ̇0, θ̈0 is far below the tolerance (docs/flatness.md).
///
/// Allocation-free. Stops when a pass changes θ0, θ̇0, θ̈0/2 by less than [`PITCH_TOLERANCE`],
/// when a pass no longer shrinks the change (the series is asymptotic there), or after
/// [`MAX_PITCH_ITERATIONS`]; `ws.pitch_solve` says which. Fails with
/// [`FlatnessError::NoContraction`] when the offset's second correction is more than
/// [`MAX_PITCH_CONTRACTION`] of its first (plus 0.01): the offset is no small perturbation
/// there.
fn solve_pitch(vehicle: &Vehicle, t: f64, ws: &mut Workspace) -> Result<Pitch, FlatnessError> {
    let m_s = vehicle.total_mass();
    // The flat outputs to the 10th derivative: the producer's, or (a pose set by hand) the
    // 4th-order ones with zero higher derivatives.
    let current = ws.flat.high_is_current();
    match (&ws.flat.high, current) {
        (Some(h), true) => {
            ws.high_p = h.p;
            for (o, q) in ws.high_q.iter_mut().zip(&h.q) {
                *o = *q;
            }
        }
        _ => {
            ws.high_p = [ws.flat.p[0].resize(), ws.flat.p[1].resize()];
            for (o, q) in ws.high_q.iter_mut().zip(&ws.flat.q) {
                *o = q.resize();
            }
        }
    }
    for (sc, q) in ws.high_sc.iter_mut().zip(&ws.high_q) {
        *sc = q.sin_cos();
    }
    // P0 without the attachment term (the only θ0-dependent part of Fact 1).
    let p0 = base_position(ws.flat.form, ws.high_p, vehicle, &ws.high_sc);
    // p̄_c − p0 = Σ (m_k (chain to the CoM) + m_m,k (chain to the joint)) / m_s, each chain
    // from its arm's first joint (eq. 11–13), and c.
    let mut chains = [JetH::ZERO; 2];
    let mut c = [0.0; 2];
    let mut k = 0;
    for arm in &vehicle.arms {
        let mut joint = [JetH::ZERO; 2];
        let mut m_arm = 0.0;
        for link in &arm.links {
            let sc = ws.high_sc[k];
            let d = rotate_xz(sc, link.d);
            for i in 0..2 {
                chains[i] += (joint[i] + d[i]).scale(link.mass) + joint[i].scale(link.motor_mass);
            }
            let d_bar = rotate_xz(sc, link.d_bar());
            joint = [joint[0] + d_bar[0], joint[1] + d_bar[1]];
            m_arm += link.mass + link.motor_mass;
            k += 1;
        }
        for i in 0..2 {
            c[i] += m_arm * arm.attachment[i] / m_s;
        }
    }
    if let (Form::EndEffector, Some(arm)) = (ws.flat.form, vehicle.arms.first()) {
        c = [c[0] - arm.attachment[0], c[1] - arm.attachment[1]];
    }
    let pc_bar = [
        p0[0] + chains[0].scale(1.0 / m_s),
        p0[1] + chains[1].scale(1.0 / m_s),
    ];

    // Θ = 0 to start: the first pass gives the protocentric pitch of p̄_c.
    let mut theta = JetH::ZERO;
    let mut last_change = f64::INFINITY;
    let mut contraction = 0.0;
    for pass in 1..=MAX_PITCH_ITERATIONS {
        let shift = rotate_xz(theta.sin_cos(), c);
        // eq. (9): w = p̈_c − [0, g], the CoM's acceleration as a jet.
        let wx = (pc_bar[0] + shift[0]).derivative().derivative();
        let wz = (pc_bar[1] + shift[1]).derivative().derivative() - JetH::constant(GRAVITY);
        let w_norm = (wx.v() * wx.v() + wz.v() * wz.v()).sqrt();
        if !(w_norm >= FREE_FALL_THRESHOLD) {
            return Err(FlatnessError::FreeFall { t, w_norm });
        }
        let next = JetH::atan2(-wx, -wz); // eq. (10): θ0 = atan2(−w_x, −w_z)
                                          // The change of θ0, θ̇0 and θ̈0/2; a NaN anywhere makes it NaN (f64::max would drop it).
        let (mut change, mut size) = (0.0f64, 0.0f64);
        for j in 0..3 {
            let dj = (next.0[j] - theta.0[j]).abs();
            if !(dj <= change) {
                change = dj;
            }
            size = size.max(next.0[j].abs());
        }
        theta = next;
        let converged = change <= PITCH_TOLERANCE * (1.0 + size);
        // The first pass's change is θ0 itself (Δ1), the second the offset's first correction
        // (Δ2), large where a ramp starts (its high derivatives jump there); Δ3/Δ2 is the
        // contraction (docs/flatness.md). The offset is no small perturbation when Δ3 is more
        // than half Δ2 plus 0.01 (the allowance keeps a correction near zero from making the
        // ratio meaningless).
        if pass == 3 && !converged {
            if last_change > 1e3 * PITCH_TOLERANCE * (1.0 + size) {
                contraction = change / last_change;
            }
            if !(change <= MAX_PITCH_CONTRACTION * (last_change + PITCH_ALLOWANCE)) {
                return Err(FlatnessError::NoContraction {
                    t,
                    ratio: change / last_change,
                });
            }
        }
        if !change.is_finite() {
            return Err(FlatnessError::NoContraction { t, ratio: f64::NAN });
        }
        // The series in ε is asymptotic where the flat outputs' high derivatives grow fast (a
        // short ramp): once a pass no longer shrinks the change, more passes do not help, and
        // the last change is the accuracy (docs/flatness.md, "Jet length").
        let stalled = pass > 3 && change >= last_change;
        if converged || stalled || pass == MAX_PITCH_ITERATIONS {
            ws.pitch_solve = PitchSolve {
                iterations: pass,
                contraction,
                last_change: change,
            };
            return Ok(Pitch {
                theta: theta.resize(),
                w_norm,
            });
        }
        last_change = change;
    }
    // MAX_PITCH_ITERATIONS ≥ 1: the loop returns.
    Err(FlatnessError::NoContraction {
        t,
        ratio: contraction,
    })
}

/// The torques that hold a pose against gravity: eq. (14) with every derivative zero (the
/// static τ^d of CONVENTIONS §3) at the absolute link angles `q` [rad], into `tau` [N m], one
/// per link. Torque joints need them to stay where they are; a zero torque lets the arm fall.
/// Allocation-free; `ws` is scratch (its per-link values are overwritten).
pub fn holding_torques(vehicle: &Vehicle, q: &[f64], ws: &mut Workspace, tau: &mut [f64]) {
    for (sc, q) in ws.sc.iter_mut().zip(q) {
        *sc = Jet::constant(*q).sin_cos();
    }
    joint_torques(vehicle, ws, Dynamics::GravityOnly);
    for (t, l) in tau.iter_mut().zip(&ws.links) {
        *t = l.tau_ff;
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Dynamics {
    /// Accelerations from the trajectory: eq. (14) in full, into `tau`.
    Full,
    /// Zero accelerations: the gravity terms of eq. (14) only, into `tau_ff`.
    GravityOnly,
}

/// Moment about +y of a force `f` applied at `r` (planar x–z): `r_z f_x − r_x f_z`.
#[inline]
fn moment_y(r: [f64; 2], f: [f64; 2]) -> f64 {
    r[1] * f[0] - r[0] * f[1]
}

/// Planar Newton–Euler from the tip to the root of each arm; equivalent to eq. (14).
///
/// With F_k the force of the proximal body on link k and F'_{k+1} = F_{k+1} + m_m(a_j − g e_z)
/// what link k carries at its distal joint (link k+1 and the motor sitting there):
///   F_k = m_k (a_k − g e_z) + F'_{k+1}
///   τ_k = J_k q̈_k + τ_{k+1} + (R d_k) × F_k + (R d̃_k) × F'_{k+1}.
///
/// What is left at the root, F_1 plus the motor at joint 1, is the force the base exerts on the
/// arm: into `ws.arm_force` (or `arm_force_static`).
fn joint_torques(vehicle: &Vehicle, ws: &mut Workspace, dynamics: Dynamics) {
    let full = dynamics == Dynamics::Full;
    let mut start = 0;
    for (i, arm) in vehicle.arms.iter().enumerate() {
        let n = arm.links.len();
        let mut f_next = [0.0; 2];
        let mut tau_next = 0.0;
        for j in (0..n).rev() {
            let k = start + j;
            let link = &arm.links[j];
            let (s, c) = (ws.sc[k].0.v(), ws.sc[k].1.v());
            let rot = |v: [f64; 2]| [c * v[0] + s * v[1], -s * v[0] + c * v[1]];
            let acc = |p: &Jet2| {
                if full {
                    [p[0].d(2), p[1].d(2)]
                } else {
                    [0.0, 0.0]
                }
            };
            let a = acc(&ws.com[k]);
            let f = [
                link.mass * a[0] + f_next[0],
                link.mass * (a[1] - GRAVITY) + f_next[1],
            ];
            let ddq = if full { ws.flat.q[k].d(2) } else { 0.0 };
            let tau = link.inertia * ddq
                + tau_next
                + moment_y(rot(link.d), f)
                + moment_y(rot(link.d_tilde), f_next);
            if full {
                ws.links[k].tau = tau;
            } else {
                ws.links[k].tau_ff = tau;
            }
            // What link k−1 carries at joint k: link k's force plus the motor at joint k.
            let aj = acc(&ws.joint[k]);
            f_next = [
                f[0] + link.motor_mass * aj[0],
                f[1] + link.motor_mass * (aj[1] - GRAVITY),
            ];
            tau_next = tau;
        }
        let slot = if full {
            ws.arm_force.get_mut(i)
        } else {
            ws.arm_force_static.get_mut(i)
        };
        if let Some(f) = slot {
            *f = f_next;
        }
        start += n;
    }
}

/// Σ_j τ_{1^j}, the reaction of every arm's first joint on the base (eq. 15), dynamic.
fn first_joint_torques(vehicle: &Vehicle, ws: &Workspace) -> f64 {
    first_links(vehicle).map(|k| ws.links[k].tau).sum()
}

fn first_joint_ff(vehicle: &Vehicle, ws: &Workspace) -> f64 {
    first_links(vehicle).map(|k| ws.links[k].tau_ff).sum()
}

fn first_links(vehicle: &Vehicle) -> impl Iterator<Item = usize> + '_ {
    vehicle.arms.iter().scan(0, |start, arm| {
        let k = *start;
        *start += arm.links.len();
        Some(k)
    })
}

/// The 3D feed-forward of a mode (CONVENTIONS §3 table; eq. 16–17 for dynamic).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedForward3d {
    /// Desired P0 [m] and velocity [m/s] in F_W (y ≡ 0, eq. 17).
    pub p0_d: Vector3<f64>,
    pub dp0_d: Vector3<f64>,
    /// f0^d [N] in F_W.
    pub f0_d: Vector3<f64>,
    /// R0^d (world from desired body).
    pub r0_d: Matrix3<f64>,
    /// ω0^d in the desired body frame [rad/s].
    pub omega0_d: Vector3<f64>,
    /// u_r^d [N m] in F0.
    pub u_r_d: Vector3<f64>,
}

/// `R_y(θ)` of eq. (16): `[[c, 0, s], [0, 1, 0], [−s, 0, c]]`.
///
/// ```
/// # use pam_station::flatness::rotation_y;
/// let r = rotation_y(0.3);
/// assert!((r[(0, 2)] - 0.3f64.sin()).abs() < 1e-15);
/// ```
pub fn rotation_y(theta: f64) -> Matrix3<f64> {
    let (s, c) = theta.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

impl Nominal {
    /// Lifts the planar nominal to 3D for the controller of Sec. III.
    pub fn lift(&self, vehicle: &Vehicle) -> FeedForward3d {
        let m_s = vehicle.total_mass();
        let p0_d = Vector3::new(self.p0[0], 0.0, self.p0[1]);
        let dp0_d = Vector3::new(self.dp0[0], 0.0, self.dp0[1]);
        match self.mode {
            FeedForwardMode::Dynamic => {
                let r0_d = rotation_y(self.theta0); // eq. (16)
                FeedForward3d {
                    p0_d,
                    dp0_d,
                    f0_d: -self.u_t * (r0_d * Vector3::z()), // eq. (17)
                    r0_d,
                    omega0_d: self.dtheta0 * Vector3::y(), // eq. (16)
                    u_r_d: self.u_r * Vector3::y(),        // eq. (17)
                }
            }
            FeedForwardMode::Static | FeedForwardMode::Minimal => FeedForward3d {
                p0_d,
                dp0_d,
                f0_d: -m_s * GRAVITY * Vector3::z(),
                r0_d: Matrix3::identity(),
                omega0_d: Vector3::zeros(),
                u_r_d: self.u_r_ff * Vector3::y(),
            },
        }
    }
}

/// Relative joint references θ^d, θ̇^d of a mode (CONVENTIONS §3): from the absolute q^d with
/// the dynamic θ0^d, with θ0 = 0 (static), or with the *measured* base pitch (minimal).
///
/// `measured` is (θ0, θ̇0) of the vehicle; only minimal mode reads it.
pub fn joint_references(
    vehicle: &Vehicle,
    nominal: &Nominal,
    links: &[LinkNominal],
    measured: (f64, f64),
    theta_d: &mut [f64],
    dtheta_d: &mut [f64],
) {
    let base = match nominal.mode {
        FeedForwardMode::Dynamic => (nominal.theta0, nominal.dtheta0),
        FeedForwardMode::Static => (0.0, 0.0),
        FeedForwardMode::Minimal => measured,
    };
    let n = links.len().min(MAX_LINKS);
    let (q, dq) = (
        LinkNominal::gather(links, |l| l.q),
        LinkNominal::gather(links, |l| l.dq),
    );
    vehicle.relative_from_absolute(base.0, &q[..n], theta_d);
    vehicle.relative_from_absolute(base.1, &dq[..n], dtheta_d);
}

/// The relative joint accelerations θ̈^d [rad/s²] of the feed-forward mode's references
/// (the derivative of [`joint_references`]' rates): the absolute q̈ less the base pitch's
/// acceleration, which is θ̈0 in dynamic mode and 0 otherwise (static holds the base level;
/// minimal's measured base has no measured acceleration). Allocation-free.
pub fn joint_accelerations(
    vehicle: &Vehicle,
    nominal: &Nominal,
    links: &[LinkNominal],
    ddtheta_d: &mut [f64],
) {
    let base = match nominal.mode {
        FeedForwardMode::Dynamic => nominal.ddtheta0,
        FeedForwardMode::Static | FeedForwardMode::Minimal => 0.0,
    };
    let n = links.len().min(MAX_LINKS);
    let ddq = LinkNominal::gather(links, |l| l.ddq);
    vehicle.relative_from_absolute(base, &ddq[..n], ddtheta_d);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flatness::Trajectory;

    /// With every attachment at P0 the fixed point is eq. (10) itself: its first pass is the
    /// protocentric pitch, and the second changes nothing.
    #[test]
    fn pitch_fixed_point_without_offset_is_eq_10() {
        let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
        let traj =
            Trajectory::from_toml(include_str!("../../assets/trajectories/c.toml"), &v).unwrap();
        let plan = Plan::task_only(traj.with_ramp(1.0).unwrap());
        let mut ws = Workspace::new(&v);
        ws.flat = FlatOutputs::with_high_order(v.link_count());
        for t in [0.3, 0.9, 1.7, 4.2] {
            let n = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
            assert!(ws.flat.high_is_current());
            let p = solve_pitch(&v, t, &mut ws).unwrap();
            assert_eq!(ws.pitch_solve.iterations, 2);
            let scale = 1.0 + n.ddtheta0.abs();
            assert!((p.theta.v() - n.theta0).abs() < 1e-15, "θ0 at {t}");
            assert!(
                (p.theta.d(1) - n.dtheta0).abs() < 1e-13 * scale,
                "θ̇0 at {t}"
            );
            assert!(
                (p.theta.d(2) - n.ddtheta0).abs() < 1e-13 * scale,
                "θ̈0 at {t}"
            );
            assert!(
                (v.total_mass() * p.w_norm - n.u_t).abs() < 1e-12 * n.u_t,
                "u_t at {t}"
            );
        }
    }
}
