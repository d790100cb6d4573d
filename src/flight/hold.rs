//! Holding the arm still outside the plan: on the ground, during the landing descents and the
//! blind descent.
//!
//! "Hold still" means a zero velocity command to a velocity servo, but a zero torque to a
//! torque joint lets the arm fall under gravity (onto the ground, or below the landing gear
//! after a landing). So torque joints hold the pose latched when the phase began, by eq. (7)
//! with the gravity torques of that pose as τ^d (eq. 14 with all derivatives zero).

use super::Flight;
use crate::link::ActuatorCommand;
use crate::vehicle::{ActuatorKind, MAX_LINKS};

impl Flight {
    /// The joint references of a hold: the pose latched at the phase's first hold tick, at
    /// rest, with the gravity torques of that pose at the measured base pitch. Allocation-free.
    pub(super) fn hold_references(&mut self) {
        if !self.hold_latched {
            self.hold_theta.copy_from_slice(&self.intake.state().theta);
            self.hold_latched = true;
        }
        self.joints.theta_d.copy_from_slice(&self.hold_theta);
        self.joints.dtheta_d.iter_mut().for_each(|v| *v = 0.0);
        self.joints.velocity_lead.iter_mut().for_each(|v| *v = 0.0);
        let n = self.hold_theta.len().min(MAX_LINKS);
        let pitch = nalgebra::Rotation3::from_matrix_unchecked(self.intake.state().r0)
            .euler_angles()
            .1;
        let mut q = [0.0; MAX_LINKS];
        self.vehicle
            .absolute_from_relative(pitch, &self.hold_theta[..n], &mut q[..n]);
        crate::flatness::holding_torques(
            &self.vehicle,
            &q[..n],
            &mut self.ws,
            &mut self.joints.tau_d,
        );
    }

    /// The motor commands of a hold into `cmd`: torque joints by [`Flight::hold_references`]
    /// and eq. (7), velocity servos at zero velocity. Allocation-free.
    pub(super) fn hold_arm(&mut self, cmd: &mut ActuatorCommand) {
        if !self
            .vehicle
            .arms
            .iter()
            .flat_map(|a| a.links.iter())
            .any(|l| l.actuator.kind == ActuatorKind::Torque)
        {
            return;
        }
        self.hold_references();
        self.actuation
            .joint_commands(&self.vehicle, self.intake.predicted(), &self.joints, cmd);
        self.hold_velocity_servos_in(cmd);
    }

    /// Zeroes the commands of the velocity servos in `cmd`; torque joints keep theirs.
    pub(super) fn hold_velocity_servos_in(&self, cmd: &mut ActuatorCommand) {
        for (k, link) in self
            .vehicle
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
}
