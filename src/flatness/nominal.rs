//! Nominal states and inputs of a planar PAM from its flat outputs: eq. (9)–(17).
//!
//! Everything is computed with 4th-order jets, so p_c⁽²⁾…p_c⁽⁴⁾ (eq. 11–13), w (eq. 9) and θ0,
//! θ̇0, θ̈0, u_t (eq. 10) are exact. The joint torques of eq. (14) come from an equivalent planar
//! recursive Newton–Euler pass along each arm, and u_r from eq. (15).
//!
//! The arms are taken as attached at P0 (protocentric), as the flatness requires: a vehicle file's
//! attachment offset describes the true geometry for simulation and error metrics, and is ignored
//! here.

use super::jet::{rotate_xz, Jet, Jet2};
use super::plan::Plan;
use super::trajectory::FlatOutputs;
use crate::vehicle::{Vehicle, GRAVITY, MAX_LINKS};
use nalgebra::{Matrix3, Vector3};
use std::fmt;
use std::str::FromStr;

/// Below this ‖w‖ [m/s²] the thrust direction, hence θ0, is undefined (free fall).
pub const FREE_FALL_THRESHOLD: f64 = 1e-3 * GRAVITY;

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

/// Preallocated scratch and outputs for [`evaluate`]; one per vehicle.
#[derive(Debug, Clone)]
pub struct Workspace {
    pub flat: FlatOutputs,
    sc: Vec<(Jet, Jet)>,
    joint: Vec<Jet2>,
    com: Vec<Jet2>,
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
        Self {
            flat: FlatOutputs::new(n),
            sc: vec![(Jet::ZERO, Jet::ZERO); n],
            joint: vec![[Jet::ZERO; 2]; n],
            com: vec![[Jet::ZERO; 2]; n],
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
    let p0 = ws.flat.base_position(vehicle, &ws.sc);

    // Joint and CoM positions along each arm, eq. (12)–(13).
    let mut k = 0;
    for arm in &vehicle.arms {
        let mut joint = p0;
        for link in &arm.links {
            ws.joint[k] = joint; // eq. (12): p_m = p0 + Σ_{i<ν} R(q_i) d̄_i
            let d = rotate_xz(ws.sc[k], link.d);
            ws.com[k] = [joint[0] + d[0], joint[1] + d[1]]; // eq. (13)
            let d_bar = rotate_xz(ws.sc[k], link.d_bar());
            joint = [joint[0] + d_bar[0], joint[1] + d_bar[1]];
            k += 1;
        }
    }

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
    let u_t = m_s * w_norm;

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
    let sum_tau1 = first_joint_torques(vehicle, ws);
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
            let sum_tau1_static = first_joint_ff(vehicle, ws);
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
fn joint_torques(vehicle: &Vehicle, ws: &mut Workspace, dynamics: Dynamics) {
    let full = dynamics == Dynamics::Full;
    let mut start = 0;
    for arm in &vehicle.arms {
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
