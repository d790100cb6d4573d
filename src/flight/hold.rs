//! Holding the arm still outside the plan: on the ground, during the landing descents and the
//! blind descent.
//!
//! "Hold still" means a zero velocity command to a velocity servo, but a zero torque to a
//! torque joint lets the arm fall under gravity (onto the ground, or below the landing gear
//! after a landing). So torque joints hold the pose latched when the phase began, by eq. (7)
//! with the gravity torques of that pose as τ^d (eq. 14 with all derivatives zero).

use crate::control::{ControlState, JointReference};
use crate::flatness::Workspace;
use crate::link::ActuatorCommand;
use crate::vehicle::{ActuatorKind, Vehicle, MAX_LINKS};

/// The hold owns the pose the arm holds outside the plan: the relative joint angles [rad]
/// latched at the first hold tick of each phase, and whether they are latched yet.
pub(super) struct Hold {
    theta: Vec<f64>,
    latched: bool,
}

impl Hold {
    /// For `n` links, nothing latched.
    pub(super) fn new(n: usize) -> Self {
        Self {
            theta: vec![0.0; n],
            latched: false,
        }
    }

    /// A new phase: its first hold tick latches the pose afresh.
    pub(super) fn release(&mut self) {
        self.latched = false;
    }

    /// The joint references of a hold into `joints`: the pose latched at the phase's first hold
    /// tick (from the measured `state`), at rest, with the gravity torques of that pose at the
    /// measured base pitch (`ws` is scratch). Allocation-free.
    pub(super) fn references(
        &mut self,
        joints: &mut JointReference,
        vehicle: &Vehicle,
        state: &ControlState,
        ws: &mut Workspace,
    ) {
        if !self.latched {
            self.theta.copy_from_slice(&state.theta);
            self.latched = true;
        }
        joints.theta_d.copy_from_slice(&self.theta);
        joints.dtheta_d.iter_mut().for_each(|v| *v = 0.0);
        joints.velocity_lead.iter_mut().for_each(|v| *v = 0.0);
        let n = self.theta.len().min(MAX_LINKS);
        let pitch = nalgebra::Rotation3::from_matrix_unchecked(state.r0)
            .euler_angles()
            .1;
        let mut q = [0.0; MAX_LINKS];
        vehicle.absolute_from_relative(pitch, &self.theta[..n], &mut q[..n]);
        crate::flatness::holding_torques(vehicle, &q[..n], ws, &mut joints.tau_d);
    }
}

/// Whether any joint of `vehicle` is torque-driven: only those need a hold's references.
pub(super) fn has_torque_joints(vehicle: &Vehicle) -> bool {
    vehicle
        .arms
        .iter()
        .flat_map(|a| a.links.iter())
        .any(|l| l.actuator.kind == ActuatorKind::Torque)
}

/// Zeroes the commands of `vehicle`'s velocity servos in `cmd`; torque joints keep theirs.
pub(super) fn hold_velocity_servos_in(vehicle: &Vehicle, cmd: &mut ActuatorCommand) {
    for (k, link) in vehicle
        .arms
        .iter()
        .flat_map(|a| a.links.iter())
        .enumerate()
        .take(MAX_LINKS)
    {
        if link.actuator.kind == ActuatorKind::Velocity {
            cmd.motor[k] = 0.0;
        }
    }
}
