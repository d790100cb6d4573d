//! The controller and the mixer, and what they commanded.

use super::sample::Sample;
use crate::control::{ControlOutput, ControlState, Controller, JointReference, Mixer, Saturation};
use crate::flatness::FeedForward3d;
use crate::link::ActuatorCommand;
use crate::vehicle::{Gains, Vehicle, MAX_LINKS};

/// The actuation owns the controller (the gains it flies, its mode), the mixer, and their
/// outputs: the controller's last output, the rotor thrusts and speeds the mixer gave, whether
/// the last tick's rotor commands came from the mixer at all, and the rotors' idle speed.
pub(super) struct Actuation {
    controller: Controller,
    mixer: Mixer,
    out: ControlOutput,
    /// The thrusts [N] and speeds [rad/s] the mixer gave each rotor last.
    thrusts: Vec<f64>,
    speeds: Vec<f64>,
    /// The last tick's rotor commands came from the mixer (`thrusts` is what was asked), not
    /// from equal idle speeds or nothing: the latency prediction's thrust.
    mixed: bool,
    /// The rotors' speed at their least thrust [rad/s]: on the ground, armed.
    idle_speed: f64,
}

impl Actuation {
    pub(super) fn new(vehicle: &Vehicle, gains: Gains) -> Self {
        let r = vehicle.rotors.count();
        Self {
            controller: Controller::new(vehicle, gains),
            mixer: Mixer::new(vehicle),
            out: ControlOutput::new(vehicle),
            thrusts: vec![0.0; r],
            speeds: vec![0.0; r],
            mixed: false,
            idle_speed: vehicle.rotors.speed_for_thrust(vehicle.rotors.thrust_min),
        }
    }

    /// The gains the controller flies now.
    pub(super) fn gains(&self) -> &Gains {
        self.controller.gains()
    }

    /// The controller, for what changes it from outside the tick: the operator's gains and
    /// mode, arming, a divergence alarm's revert.
    pub(super) fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// The thrusts [N] the mixer gave each rotor last.
    pub(super) fn thrusts(&self) -> &[f64] {
        &self.thrusts
    }

    /// The mixer's thrusts, when the last tick's rotor commands came from it.
    pub(super) fn mixed(&self) -> Option<&[f64]> {
        self.mixed.then_some(&self.thrusts[..])
    }

    pub(super) fn idle_speed(&self) -> f64 {
        self.idle_speed
    }

    /// A new tick's commands: nothing mixed yet.
    pub(super) fn start_tick(&mut self) {
        self.mixed = false;
    }

    /// The controller on the state it flies on (`state`), the feed-forward `ff` and the joint
    /// references `joints`, over `dt` [s]. Allocation-free.
    pub(super) fn update(
        &mut self,
        vehicle: &Vehicle,
        state: &ControlState,
        ff: &FeedForward3d,
        joints: &JointReference,
        dt: f64,
    ) {
        self.controller
            .update(vehicle, state, ff, joints, dt, &mut self.out);
    }

    /// Mixes the controller's output into rotor speeds, and passes the motor commands (on the
    /// arm's ticks, `arm_due`). Allocation-free.
    pub(super) fn actuate(
        &mut self,
        vehicle: &Vehicle,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        let o = &self.out;
        let sat = self.mixer.mix(
            vehicle,
            [o.u_t.max(0.0), o.u_r.x, o.u_r.y, o.u_r.z],
            &mut self.thrusts,
            &mut self.speeds,
        );
        let r = self.thrusts.len();
        cmd.rotor_speed[..r].copy_from_slice(&self.speeds);
        self.mixed = true;
        if arm_due {
            let n = o.motor.len();
            cmd.motor[..n].copy_from_slice(&o.motor);
        }
        sat
    }

    /// The joints' commands alone by eq. (7) on the references `joints` (a hold's), into
    /// `cmd`'s motors. Allocation-free.
    pub(super) fn joint_commands(
        &mut self,
        vehicle: &Vehicle,
        state: &ControlState,
        joints: &JointReference,
        cmd: &mut ActuatorCommand,
    ) {
        crate::control::joint_commands(
            vehicle,
            self.controller.gains(),
            state,
            joints,
            &mut self.out.joint,
            &mut self.out.motor,
        );
        let n = self.out.motor.len().min(MAX_LINKS);
        cmd.motor[..n].copy_from_slice(&self.out.motor[..n]);
    }

    /// Their part of the tick's sample: the commanded inputs and thrusts (zero when not
    /// `armed`, whatever the controller last computed), and the gains flown.
    pub(super) fn fill(&self, armed: bool, s: &mut Sample) {
        let r = self.thrusts.len();
        if armed {
            s.u_t = self.out.u_t;
            s.u_r = [self.out.u_r.x, self.out.u_r.y, self.out.u_r.z];
            s.thrust[..r].copy_from_slice(&self.thrusts);
        } else {
            // Motors cut or off: nothing is commanded, whatever the controller last computed.
            s.u_t = 0.0;
            s.u_r = [0.0; 3];
            s.thrust[..r].fill(0.0);
        }
        let g = self.controller.gains();
        s.gains.vtol = g.vtol;
        let mut k = 0;
        for arm in &g.arms {
            for (p, d) in arm.k_p.iter().zip(&arm.k_d) {
                if k < MAX_LINKS {
                    s.gains.k_p[k] = *p;
                    s.gains.k_d[k] = *d;
                }
                k += 1;
            }
        }
    }
}
