//! Failsafes: why one fired, when, and firing it.

use super::*;

/// Why a failsafe fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeReason {
    StateStale,
    VtolLinkLost,
    ArmLinkLost,
    Tilt,
    NotANumber,
    Kill,
    Geofence,
    LowBattery,
    /// The real-time code panicked: the motors were cut.
    Panic,
}

impl FailsafeReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::StateStale => "state-stale",
            Self::VtolLinkLost => "vtol-link-lost",
            Self::ArmLinkLost => "arm-link-lost",
            Self::Tilt => "tilt",
            Self::NotANumber => "nan",
            Self::Kill => "kill",
            Self::Geofence => "geofence",
            Self::LowBattery => "low-battery",
            Self::Panic => "panic",
        }
    }
}

/// A failsafe and when it fired [s since the start of the flight].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeEvent {
    pub reason: FailsafeReason,
    pub t: f64,
}

impl Flight {
    pub(super) fn fire(&mut self, reason: FailsafeReason, t: f64) {
        if self.failsafe.is_none() {
            self.failsafe = Some(FailsafeEvent { reason, t });
        }
        let next = match reason {
            FailsafeReason::Kill
            | FailsafeReason::Tilt
            | FailsafeReason::NotANumber
            | FailsafeReason::Panic => Phase::Cut,
            FailsafeReason::StateStale => Phase::BlindDescent,
            // Nothing reaches the vehicle: its board's own watchdog drops the motors to their
            // slowest speed, still spinning (CONVENTIONS §6.1), and the vehicle falls. We cut,
            // so that the stop is what the board hears if the line comes back, and stop the arm.
            FailsafeReason::VtolLinkLost => Phase::Cut,
            // Land without folding: the arm cannot be commanded.
            FailsafeReason::ArmLinkLost => Phase::EmergencyLand,
            // Stop the task, hover back at its rest pose (inside the fence: the whole plan was
            // checked against it), fold and land, along the plan.
            FailsafeReason::Geofence | FailsafeReason::LowBattery => {
                self.land_requested = true;
                self.auto = true;
                if matches!(self.phase, Phase::Plan(SegmentKind::Task) | Phase::StepTest) {
                    self.begin_stop(t);
                } else if self.phase == Phase::Plan(SegmentKind::Unfold) && !self.task_started {
                    self.plan_t = self.fold_t0;
                }
                return;
            }
        };
        if next == Phase::EmergencyLand {
            self.descent_from = [self.state.p0.x, self.state.p0.z];
        }
        self.enter(next, t);
    }

    /// Records that the real-time code panicked: the motors are cut (the caller sends the cut).
    pub fn panicked(&mut self, t: f64) {
        self.fire(FailsafeReason::Panic, t);
    }
}
