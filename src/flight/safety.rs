//! What the flight's safety keeps from tick to tick: the failsafe latch and the divergence
//! alarm's state. The monitors themselves are a table without state (`failsafe::MONITORS`).

use super::calm::CalmGains;
use super::divergence::{self, Alarm, AlarmAction, AlarmLog, Finding, Limit};
use super::failsafe::{FailsafeEvent, FailsafeReason};
use super::sample::Sample;
use crate::control::Controller;
use crate::vehicle::{ActuatorKind, Gains, Vehicle, MAX_LINKS};

/// What the divergence alarm reads at a tick: the tracking errors (NaN when not watched), each
/// rotor's limit, how many arm links the vehicle has, whether the reference is ramping in, and
/// the frequencies the reference itself oscillates at [Hz].
pub(super) struct AlarmInput<'a> {
    pub(super) errors: [f64; divergence::CHANNELS],
    pub(super) rotors: &'a [Limit],
    pub(super) links: usize,
    pub(super) ramping: bool,
    pub(super) forced: &'a [f64],
}

/// The safety owns the failsafe latch (the first failsafe of the flight) and the divergence
/// alarm's state (`docs/safety.md`): its detector, each arm motor's limit at the last arm tick,
/// the alarms raised, and the gains an alarm reverts to.
pub(super) struct Safety {
    /// The first failsafe since arming.
    failsafe: Option<FailsafeEvent>,
    detector: divergence::Detector,
    motor_limits: [Limit; MAX_LINKS],
    alarms: AlarmLog,
    calm: CalmGains,
}

impl Safety {
    /// Nothing fired, no alarm, `gains` (the flight's first) not yet proved calm.
    pub(super) fn new(gains: Gains) -> Self {
        Self {
            failsafe: None,
            detector: divergence::Detector::new(),
            motor_limits: [Limit::None; MAX_LINKS],
            alarms: AlarmLog::new(),
            calm: CalmGains::new(gains),
        }
    }

    /// Arming at `t` [s]: the latch opens, the detector starts afresh, the gains flying are
    /// unproven. The alarms raised stay.
    pub(super) fn arm(&mut self, t: f64) {
        self.failsafe = None;
        self.detector.reset();
        self.calm.armed(t);
    }

    /// The operator changed the gains at `t` [s].
    pub(super) fn gains_changed(&mut self, t: f64) {
        self.calm.changed(t);
    }

    /// Latches the failsafe `reason` at `t` [s], unless one fired already.
    pub(super) fn latch(&mut self, reason: FailsafeReason, t: f64) {
        if self.failsafe.is_none() {
            self.failsafe = Some(FailsafeEvent { reason, t });
        }
    }

    pub(super) fn failsafe(&self) -> Option<FailsafeEvent> {
        self.failsafe
    }

    /// A failsafe fired since arming.
    pub(super) fn fired(&self) -> bool {
        self.failsafe.is_some()
    }

    pub(super) fn alarms(&self) -> &[Alarm] {
        self.alarms.as_slice()
    }

    /// Each arm motor's limit: none outside `controlled` phases; on an arm tick (`arm_due`),
    /// whether its command in `motor` is at its actuator's velocity or torque limit.
    pub(super) fn motor_limits(
        &mut self,
        controlled: bool,
        arm_due: bool,
        motor: &[f64],
        vehicle: &Vehicle,
    ) {
        if !controlled {
            self.motor_limits = [Limit::None; MAX_LINKS];
        } else if arm_due {
            let links = vehicle.arms.iter().flat_map(|a| a.links.iter());
            for ((limit, m), link) in self.motor_limits.iter_mut().zip(motor).zip(links) {
                let a = &link.actuator;
                *limit = match a.kind {
                    ActuatorKind::Velocity if m.abs() >= a.velocity_limit => Limit::Velocity,
                    ActuatorKind::Torque if m.abs() >= a.torque_limit => Limit::Torque,
                    _ => Limit::None,
                };
            }
        }
    }

    /// The divergence alarm at `t` [s] after `dt` [s]: feeds the detector `input` and the arm
    /// motors' limits, raises what it finds (an oscillation reverts `controller`'s gains when
    /// `revert` allows: [`CalmGains::on_oscillation`]), and promotes gains that flew calm long
    /// enough. Allocation-free.
    pub(super) fn watch_divergence(
        &mut self,
        t: f64,
        dt: f64,
        input: &AlarmInput,
        revert: bool,
        controller: &mut Controller,
    ) {
        if input.ramping {
            self.detector.reference_ramping(t);
        }
        // The task's own frequencies are its forced response, not the loop's modes.
        self.detector.forced(input.forced);
        let found = self.detector.update(
            t,
            dt,
            input.errors,
            input.rotors,
            &self.motor_limits[..input.links],
        );
        if let Some(finding) = found {
            let mut action = AlarmAction::AlarmOnly;
            if let Finding::Oscillation { .. } = finding {
                action = self.calm.on_oscillation(revert, controller);
            }
            self.alarms.push(Alarm { t, finding, action });
        }
        // Gains that flew calm for PROVE_TIME become the set an alarm reverts to.
        self.calm.promote(t, &self.detector, controller);
    }

    /// Their part of the tick's sample: the failsafe, the latest alarm and how many so far.
    pub(super) fn fill(&self, s: &mut Sample) {
        s.failsafe = self.failsafe;
        s.alarm = self.alarms.last();
        s.alarms = self.alarms.raised;
    }
}
