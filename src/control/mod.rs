//! The decentralized controller of Sec. III (eq. 3–8) and the rotor mixer.
//!
//! Pure: it computes commands from a measured state, a feed-forward (any mode of CONVENTIONS §3)
//! and the gains; time is an argument. Safety decides what to do with the result elsewhere.

pub mod mixer;

use crate::flatness::FeedForward3d;
use crate::vehicle::{ActuatorKind, Gains, Vehicle};
use nalgebra::{Matrix3, Vector3};

pub use mixer::{Mixer, Saturation};

/// Below this ‖f0‖ [N] the commanded thrust direction is undefined (eq. 5).
pub const MIN_THRUST_VECTOR: f64 = 1e-3;

/// The measured state the controller closes the loop on.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlState {
    /// P0 [m] and its velocity [m/s], world frame.
    pub p0: Vector3<f64>,
    pub v0: Vector3<f64>,
    /// R0: world from body.
    pub r0: Matrix3<f64>,
    /// ω0 in the body frame [rad/s].
    pub omega0: Vector3<f64>,
    /// Relative joint angles [rad] and rates [rad/s].
    pub theta: Vec<f64>,
    pub dtheta: Vec<f64>,
}

impl ControlState {
    /// Becomes a copy of `other` (same joint count) without allocating: the derived
    /// `clone_from` would allocate both vectors anew.
    pub fn copy_from(&mut self, other: &ControlState) {
        self.p0 = other.p0;
        self.v0 = other.v0;
        self.r0 = other.r0;
        self.omega0 = other.omega0;
        self.theta.copy_from_slice(&other.theta);
        self.dtheta.copy_from_slice(&other.dtheta);
    }

    /// At the origin, level, still, with `n` joints at 0.
    pub fn at_rest(n: usize) -> Self {
        Self {
            p0: Vector3::zeros(),
            v0: Vector3::zeros(),
            r0: Matrix3::identity(),
            omega0: Vector3::zeros(),
            theta: vec![0.0; n],
            dtheta: vec![0.0; n],
        }
    }
}

/// The joint references of the feed-forward mode (CONVENTIONS §3).
#[derive(Debug, Clone, PartialEq)]
pub struct JointReference {
    pub theta_d: Vec<f64>,
    pub dtheta_d: Vec<f64>,
    pub tau_d: Vec<f64>,
    /// Added to a velocity servo's command of eq. (8) [rad/s]: the lag compensation's lead
    /// τ_s θ̈^d (`docs/control.md`, "Lag compensation"); 0 without it. Torque joints ignore it.
    pub velocity_lead: Vec<f64>,
}

impl JointReference {
    /// All zero, for `n` joints.
    pub fn new(n: usize) -> Self {
        Self {
            theta_d: vec![0.0; n],
            dtheta_d: vec![0.0; n],
            tau_d: vec![0.0; n],
            velocity_lead: vec![0.0; n],
        }
    }
}

/// What the controller asks of the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// Controlled thrust vector f0 [N] (eq. 3) and commanded thrust u_t [N] (eq. 4).
    pub f0: Vector3<f64>,
    pub u_t: f64,
    /// Commanded attitude R0^c (eq. 5).
    pub r0_c: Matrix3<f64>,
    /// Attitude and rate errors (eq. 6) and the base torque u_r [N m] in F0.
    pub e_r: Vector3<f64>,
    pub e_omega: Vector3<f64>,
    pub u_r: Vector3<f64>,
    /// Per joint: commanded torque τ_c [N m] (eq. 7) or velocity θ̇_c [rad/s] (eq. 8).
    pub joint: Vec<f64>,
    /// Per motor, through the transmission: velocity [rad/s] or torque [N m], by actuator kind.
    pub motor: Vec<f64>,
    /// The thrust vector was too small to define a direction: R0^c fell back to R0^d.
    pub degenerate_thrust: bool,
    /// z0^c was parallel to e1: y0^c came from R0^d instead.
    pub degenerate_heading: bool,
}

impl ControlOutput {
    pub fn new(vehicle: &Vehicle) -> Self {
        let n = vehicle.link_count();
        Self {
            f0: Vector3::zeros(),
            u_t: 0.0,
            r0_c: Matrix3::identity(),
            e_r: Vector3::zeros(),
            e_omega: Vector3::zeros(),
            u_r: Vector3::zeros(),
            joint: vec![0.0; n],
            motor: vec![0.0; n],
            degenerate_thrust: false,
            degenerate_heading: false,
        }
    }
}

/// `(M)^∨` of a skew-symmetric matrix.
#[inline]
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// The commanded attitude of eq. (5), with the corrected `z0^c = −f0/‖f0‖` (CONVENTIONS §1).
/// Returns `None` when ‖f0‖ is too small to give a direction; the flag is true when z0^c ∥ e1 and
/// y0^c was taken from `fallback` (the desired attitude) instead.
///
/// ```
/// # use pam_station::control::commanded_attitude;
/// # use nalgebra::{Matrix3, Vector3};
/// let (r_c, _) = commanded_attitude(&Vector3::new(0.0, 0.0, -15.4), &Matrix3::identity()).unwrap();
/// assert!((r_c - Matrix3::identity()).norm() < 1e-15); // hover: R0^c = I
/// ```
pub fn commanded_attitude(
    f0: &Vector3<f64>,
    fallback: &Matrix3<f64>,
) -> Option<(Matrix3<f64>, bool)> {
    let norm = f0.norm();
    if !(norm > MIN_THRUST_VECTOR) {
        return None;
    }
    let z_c = -f0 / norm; // eq. (5), corrected sign
    let mut y = z_c.cross(&Vector3::x()); // eq. (5)
    let mut degenerate = false;
    if y.norm() < 1e-6 {
        // Thrust along ±x_W: e1 gives no heading. Keep the desired y axis, made orthogonal.
        let y_d = fallback.column(1).into_owned();
        y = y_d - z_c * z_c.dot(&y_d);
        degenerate = true;
        if y.norm() < 1e-6 {
            y = z_c.cross(&Vector3::z());
        }
    }
    let y_c = y.normalize();
    let x_c = y_c.cross(&z_c).normalize(); // eq. (5)
    Some((Matrix3::from_columns(&[x_c, y_c, z_c]), degenerate))
}

/// The controller: gains plus the bumpless-transfer state.
#[derive(Debug, Clone)]
pub struct Controller {
    gains: Gains,
    /// Bumpless transfer: the command offset at the last switch, decaying to zero.
    offset_u_t: f64,
    offset_u_r: Vector3<f64>,
    offset_motor: Vec<f64>,
    /// Last output, to measure the jump at a switch.
    last_u_t: f64,
    last_u_r: Vector3<f64>,
    last_motor: Vec<f64>,
    has_last: bool,
    pending_transfer: bool,
}

/// Time constant of the bumpless transfer [s], default 0.3.
pub const BUMPLESS_TIME_CONSTANT: f64 = 0.3;

impl Controller {
    pub fn new(vehicle: &Vehicle, gains: Gains) -> Self {
        let n = vehicle.link_count();
        Self {
            gains,
            offset_u_t: 0.0,
            offset_u_r: Vector3::zeros(),
            offset_motor: vec![0.0; n],
            last_u_t: 0.0,
            last_u_r: Vector3::zeros(),
            last_motor: vec![0.0; n],
            has_last: false,
            pending_transfer: false,
        }
    }

    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// New gains from the next tick on, without a jump in the command.
    pub fn set_gains(&mut self, gains: Gains) {
        self.gains = gains;
        self.pending_transfer = true;
    }

    /// New gains copied from `gains`, from the next tick on, without a jump in the command;
    /// allocation-free for gains of the same vehicle (the divergence alarm's revert).
    pub fn set_gains_from(&mut self, gains: &Gains) {
        self.gains.copy_from(gains);
        self.pending_transfer = true;
    }

    /// Call when the feed-forward mode changes, so that the next tick transfers bumplessly.
    pub fn mode_changed(&mut self) {
        self.pending_transfer = true;
    }

    /// Forgets the history (after a disarm).
    pub fn reset(&mut self) {
        self.has_last = false;
        self.pending_transfer = false;
        self.offset_u_t = 0.0;
        self.offset_u_r = Vector3::zeros();
        self.offset_motor.iter_mut().for_each(|v| *v = 0.0);
    }

    /// One control step (eq. 3–8): allocation-free. `dt` [s] is the time since the last call,
    /// for the bumpless transfer's decay.
    pub fn update(
        &mut self,
        vehicle: &Vehicle,
        state: &ControlState,
        ff: &FeedForward3d,
        joints: &JointReference,
        dt: f64,
        out: &mut ControlOutput,
    ) {
        let g = &self.gains.vtol;
        let kp = Vector3::from(g.k_p0_p);
        let kd = Vector3::from(g.k_p0_d);
        // eq. (3)
        out.f0 = ff.f0_d
            + kp.component_mul(&(ff.p0_d - state.p0))
            + kd.component_mul(&(ff.dp0_d - state.v0));
        // eq. (4)
        let z0 = state.r0.column(2);
        out.u_t = -z0.dot(&out.f0);
        // eq. (5)
        match commanded_attitude(&out.f0, &ff.r0_d) {
            Some((r, deg)) => {
                out.r0_c = r;
                out.degenerate_thrust = false;
                out.degenerate_heading = deg;
            }
            None => {
                out.r0_c = ff.r0_d;
                out.degenerate_thrust = true;
                out.degenerate_heading = false;
            }
        }
        // eq. (6), with the corrected sign of e_R.
        let rt_rc = state.r0.transpose() * out.r0_c;
        out.e_r = 0.5 * vee(&(rt_rc - rt_rc.transpose()));
        out.e_omega = state.r0.transpose() * ff.r0_d * ff.omega0_d - state.omega0;
        out.u_r = ff.u_r_d
            + Vector3::from(g.k_r0_p).component_mul(&out.e_r)
            + Vector3::from(g.k_r0_d).component_mul(&out.e_omega);

        joint_commands(
            vehicle,
            &self.gains,
            state,
            joints,
            &mut out.joint,
            &mut out.motor,
        );
        self.bumpless(out, dt);
    }

    fn bumpless(&mut self, out: &mut ControlOutput, dt: f64) {
        if self.pending_transfer && self.has_last {
            // Carry the old command over: the offset starts at the jump and decays.
            self.offset_u_t = self.last_u_t - out.u_t;
            self.offset_u_r = self.last_u_r - out.u_r;
            for (o, (l, m)) in self
                .offset_motor
                .iter_mut()
                .zip(self.last_motor.iter().zip(&out.motor))
            {
                *o = l - m;
            }
        } else {
            let decay = (-dt.max(0.0) / BUMPLESS_TIME_CONSTANT).exp();
            self.offset_u_t *= decay;
            self.offset_u_r *= decay;
            self.offset_motor.iter_mut().for_each(|o| *o *= decay);
        }
        self.pending_transfer = false;
        out.u_t += self.offset_u_t;
        out.u_r += self.offset_u_r;
        for (m, o) in out.motor.iter_mut().zip(&self.offset_motor) {
            *m += o;
        }
        self.last_u_t = out.u_t;
        self.last_u_r = out.u_r;
        self.last_motor.copy_from_slice(&out.motor);
        self.has_last = true;
    }
}

/// The joints' part of the controller, eq. (7) or (8) by actuator kind, then through each
/// transmission to the motors: `joint` gets τ_c [N m] or θ̇_c [rad/s] per joint, `motor` the
/// motor commands. Allocation-free; the slices hold one entry per joint.
pub fn joint_commands(
    vehicle: &Vehicle,
    gains: &Gains,
    state: &ControlState,
    joints: &JointReference,
    joint: &mut [f64],
    motor: &mut [f64],
) {
    let mut k = 0;
    for (arm, ag) in vehicle.arms.iter().zip(&gains.arms) {
        let start = k;
        for (j, link) in arm.links.iter().enumerate() {
            let e = joints.theta_d[k] - state.theta[k];
            joint[k] = match link.actuator.kind {
                // eq. (7)
                ActuatorKind::Torque => {
                    joints.tau_d[k]
                        + ag.k_p[j] * e
                        + ag.k_d[j] * (joints.dtheta_d[k] - state.dtheta[k])
                }
                // eq. (8), plus the servo lag's lead (0 without the compensation)
                ActuatorKind::Velocity => {
                    joints.dtheta_d[k] + joints.velocity_lead[k] + ag.k_p[j] * e
                }
            };
            k += 1;
        }
        motor_commands(vehicle, arm, &joint[start..k], &mut motor[start..k]);
    }
}

/// Joint commands to motor commands (CONVENTIONS §1): velocities φ̇ = T θ̇ (the belt motor gets
/// θ̇1 + θ̇2), torques m = T⁻ᵀ τ (m2 = τ2, m1 = τ1 − τ2). Each joint gets the map of its
/// actuator kind; the torque solve restarts below a velocity joint, which takes no torque.
pub fn motor_commands(
    vehicle: &Vehicle,
    arm: &crate::vehicle::Arm,
    joint: &[f64],
    motor: &mut [f64],
) {
    let _ = vehicle;
    let kind = |j: usize| arm.links[j].actuator.kind;
    arm.motor_from_joint_where(joint, |j| kind(j) == ActuatorKind::Velocity, motor);
    arm.motor_torque_from_joint_where(joint, |j| kind(j) == ActuatorKind::Torque, motor);
}

#[cfg(test)]
mod tests;
