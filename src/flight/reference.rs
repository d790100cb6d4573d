//! What the controller is asked to track at a tick: the nominal, the joint references built from
//! it (or from a hold), and the lag compensation's leads on them.

use super::config::FlightConfig;
use super::hold::Hold;
use crate::control::{ControlState, JointReference};
use crate::flatness::{joint_references, FeedForward3d, LinkNominal, Nominal, Workspace};
use crate::vehicle::{ActuatorKind, Vehicle, MAX_LINKS};
use nalgebra::Vector3;

/// The feed-forward of the last tracking tick, for the rotor lead's derivative.
#[derive(Debug, Clone, Copy)]
struct LeadMemory {
    /// Reference time [s] and whether it was the plan's clock (not a stop transition's).
    at: f64,
    plan: bool,
    f0_d: Vector3<f64>,
    u_r_d: Vector3<f64>,
}

/// The reference owns the last nominal evaluated (for telemetry and the divergence alarm), the
/// joint references handed to the controller, the rotor lead's memory of the last tick's
/// feed-forward, and the arm's hold pose outside the plan.
pub(super) struct Reference {
    /// The last nominal, for telemetry; `None` on a tick that tracked none.
    nominal: Option<Nominal>,
    joints: JointReference,
    /// The rotor lead's memory: the last tick's feed-forward, on its reference clock.
    lead: Option<LeadMemory>,
    /// The relative joint angles the arm holds outside the plan (hold.rs).
    hold: Hold,
}

impl Reference {
    /// For `n` links: no nominal, no lead, no hold latched.
    pub(super) fn new(n: usize) -> Self {
        Self {
            nominal: None,
            joints: JointReference::new(n),
            lead: None,
            hold: Hold::new(n),
        }
    }

    /// The last nominal evaluated.
    pub(super) fn nominal(&self) -> Option<&Nominal> {
        self.nominal.as_ref()
    }

    /// This tick's nominal (`None` until the tick tracks one).
    pub(super) fn set_nominal(&mut self, nominal: Option<Nominal>) {
        self.nominal = nominal;
    }

    /// The joint references handed to the controller.
    pub(super) fn joints(&self) -> &JointReference {
        &self.joints
    }

    /// A new phase: its hold keeps the pose the arm has when it begins (hold.rs), and the rotor
    /// lead never differentiates across a change of reference.
    pub(super) fn new_phase(&mut self) {
        self.hold.release();
        self.lead = None;
    }

    /// A reference that starts afresh (a stop, a new mode, a descent): no rotor lead across it.
    pub(super) fn drop_lead(&mut self) {
        self.lead = None;
    }

    /// The joint references of a nominal: its relative angles and rates (minimal mode turns the
    /// absolute link references into relative ones with the `measured` base pitch and its
    /// rate, CONVENTIONS §3) and its joint torques, from the workspace's `links`.
    pub(super) fn track(
        &mut self,
        vehicle: &Vehicle,
        nominal: &Nominal,
        links: &[LinkNominal],
        measured: (f64, f64),
    ) {
        joint_references(
            vehicle,
            nominal,
            links,
            measured,
            &mut self.joints.theta_d,
            &mut self.joints.dtheta_d,
        );
        for (t, l) in self.joints.tau_d.iter_mut().zip(links) {
            *t = l.tau_ff;
        }
    }

    /// The joint references of a hold (hold.rs), from the measured `state`.
    pub(super) fn hold(&mut self, vehicle: &Vehicle, state: &ControlState, ws: &mut Workspace) {
        self.hold.references(&mut self.joints, vehicle, state, ws);
    }

    /// The rotor lag's lead (`FlightConfig::lag_compensation`): the thrust's magnitude and the
    /// base torque of the feed-forward plus τ_r times their rate, so that the rotors'
    /// first-order response (time constant τ_r, the file's `rotors.time_constant`) delivers
    /// them on time: u^d + τ_r u̇^d. Only the magnitude of f0^d leads: its direction is the
    /// commanded attitude (eq. 5), which the base torque's lead already brings on time; leading
    /// it too would ask the attitude for τ_r of lead twice. The rate is the backward difference
    /// of two consecutive ticks' exact nominals on the reference clock, the derivative at half
    /// a tick ago (a 1 ms delay against τ_r = 20 ms). The first tick of a reference, a held or
    /// restarted clock, or a jump of more than two ticks gives no lead. Allocation-free.
    pub(super) fn lead_rotors(
        &mut self,
        ff: &mut FeedForward3d,
        at: (f64, bool),
        config: &FlightConfig,
        vehicle: &Vehicle,
    ) {
        let now = LeadMemory {
            at: at.0,
            plan: at.1,
            f0_d: ff.f0_d,
            u_r_d: ff.u_r_d,
        };
        let last = self.lead.replace(now);
        if !config.lag_compensation.rotor {
            return;
        }
        let Some(last) = last else {
            return;
        };
        let step = now.at - last.at;
        let tick = 1.0 / config.vtol_rate;
        if last.plan != now.plan || !(step > 0.0 && step <= 2.0 * tick + 1e-9) {
            return;
        }
        let tau_r = vehicle.rotors.time_constant;
        let (f, f_last) = (now.f0_d.norm(), last.f0_d.norm());
        if f > crate::control::MIN_THRUST_VECTOR {
            // ‖f0^d‖ (1 + τ_r (d‖f0^d‖/dt) / ‖f0^d‖) along f0^d.
            ff.f0_d *= 1.0 + tau_r * (f - f_last) / step / f;
        }
        ff.u_r_d += (now.u_r_d - last.u_r_d) * (tau_r / step);
    }

    /// The servo lag's lead (`FlightConfig::lag_compensation`) into the joint references: each
    /// velocity servo's command gets τ_s φ̈^d at its motor (τ_s its actuator's
    /// `time_constant`), carried back to the joints, φ̈^d = T θ̈^d, from the nominal and its
    /// `links`. Zero without it. Allocation-free.
    pub(super) fn lead_servos(
        &mut self,
        nominal: &Nominal,
        links: &[LinkNominal],
        config: &FlightConfig,
        vehicle: &Vehicle,
    ) {
        let lead = &mut self.joints.velocity_lead;
        lead.iter_mut().for_each(|v| *v = 0.0);
        if !config.lag_compensation.servo {
            return;
        }
        let n = lead.len().min(MAX_LINKS);
        let mut ddtheta = [0.0; MAX_LINKS];
        crate::flatness::joint_accelerations(vehicle, nominal, links, &mut ddtheta[..n]);
        let t = vehicle.transmissions();
        let mut ddphi = [0.0; MAX_LINKS];
        t.motor_from_joint(&ddtheta[..n], &mut ddphi[..n]);
        let links = vehicle.arms.iter().flat_map(|a| a.links.iter());
        for (a, link) in ddphi[..n].iter_mut().zip(links) {
            *a *= match link.actuator.kind {
                ActuatorKind::Velocity => link.actuator.time_constant,
                ActuatorKind::Torque => 0.0,
            };
        }
        t.joint_from_motor(&ddphi[..n], &mut lead[..n]);
    }
}
