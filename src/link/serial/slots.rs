//! The mailboxes between the loop and the serial link's I/O threads: the latest-value slot the
//! threads publish into ([`IoSlots`]) and the one the loop posts its commands to ([`Outbox`]).
//! The loop only copies them under `try_lock`, so a slow port can never delay a tick.

use super::super::dxl;
use super::super::tk3::connect::Tk3Status;
use super::super::truth::TruthFrame;
use super::super::{ActuatorCommand, BaseState, LinkMeasurement, MAX_ARMS, MAX_LINKS};
use super::arm_bus::ArmChecks;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::time::Instant;

/// What the I/O threads publish.
#[derive(Debug, Clone, Copy)]
pub(super) struct IoSlots {
    pub meas: LinkMeasurement,
    pub base: BaseState,
    pub have_base: bool,
    /// Instants of the last good frame on each link, and of the last base state.
    pub vtol_rx: Option<Instant>,
    pub arm_rx: Option<Instant>,
    pub base_rx: Option<Instant>,
    /// What the VTOL link measures (rates, motor flags, counts).
    pub vtol: Tk3Status,
    pub arm_counters: dxl::Counters,
    /// Arm readings and goals refused by the checks.
    pub arm_checks: ArmChecks,
    pub vtol_lost: bool,
    pub arm_lost: bool,
    /// When each I/O thread last ran: a station that was not scheduled cannot have heard the
    /// vehicle, so silence is measured from here, not from the loop's clock.
    pub vtol_poll: Option<Instant>,
    pub arm_poll: Option<Instant>,
    /// Servo alerts seen (hardware error status bits), by joint.
    pub arm_alerts: [u8; MAX_LINKS],
    /// Arm round-trip time of the last cycle [s].
    pub arm_rtt: f64,
    /// What the board's monitors raise ([`crate::link::tk3::monitor`]).
    pub vtol_alarm: Option<crate::link::VtolAlarm>,
}

impl Default for IoSlots {
    fn default() -> Self {
        Self {
            meas: LinkMeasurement::default(),
            base: BaseState::default(),
            have_base: false,
            vtol_rx: None,
            arm_rx: None,
            base_rx: None,
            vtol: Tk3Status::default(),
            arm_counters: dxl::Counters::default(),
            arm_checks: ArmChecks::default(),
            vtol_lost: false,
            arm_lost: false,
            vtol_poll: None,
            arm_poll: None,
            arm_alerts: [0; MAX_LINKS],
            arm_rtt: 0.0,
            vtol_alarm: None,
        }
    }
}

/// The HIL's ground truth in fixed-size form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct HilTruth {
    pub p0: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
    pub theta: [f64; MAX_LINKS],
    pub ends: [Vector3<f64>; MAX_LINKS],
    pub attachments: [[f64; 2]; MAX_ARMS],
}

impl HilTruth {
    /// From the side channel's frame.
    pub fn from_frame(t: &TruthFrame) -> Self {
        let v = |a: &[f64; 3]| Vector3::new(a[0], a[1], a[2]);
        let mut f = Self {
            p0: v(&t.p0),
            q: UnitQuaternion::from_quaternion(Quaternion::new(t.q[0], t.q[1], t.q[2], t.q[3])),
            theta: [0.0; MAX_LINKS],
            ends: [Vector3::zeros(); MAX_LINKS],
            attachments: t.attachments,
        };
        let n = t.links.min(MAX_LINKS);
        f.theta[..n].copy_from_slice(&t.theta[..n]);
        for k in 0..n {
            f.ends[k] = v(&t.link_ends[k]);
        }
        f
    }
}

/// Commands for the I/O threads, with a sequence number per link.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Outbox {
    pub cmd: ActuatorCommand,
    pub vtol_seq: u64,
    pub arm_seq: u64,
    /// Bumped to ask the VTOL thread to start the motors.
    pub start_seq: u64,
}

/// One IMU sample as the VTOL thread hands it to the estimator: its arrival, its stamp from
/// the sequence numbers (passive synchronisation), rates [rad/s], specific force [m/s²].
pub(super) type ImuMsg = (Instant, Instant, [f64; 3], [f64; 3]);
