//! Failsafes: why one fired, when, and firing it.

use super::*;
use crate::link::{VtolAlarm, WatchedStream};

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
    /// A board's stream below 80 % of its rate for more than 0.2 s: `imu-rate`, `mag-rate`,
    /// `motor-rate`.
    StreamRate(WatchedStream),
    /// Rotor N (1-based) in emergency: `motor-emergency:N`.
    MotorEmergency(u8),
    /// Rotor N neither starting nor spinning: `motor-stopped:N`.
    MotorStopped(u8),
}

/// `motor-emergency:N` and `motor-stopped:N` for rotors 1..=8, without allocating.
const MOTOR_EMERGENCY: [&str; 8] = [
    "motor-emergency:1",
    "motor-emergency:2",
    "motor-emergency:3",
    "motor-emergency:4",
    "motor-emergency:5",
    "motor-emergency:6",
    "motor-emergency:7",
    "motor-emergency:8",
];
const MOTOR_STOPPED: [&str; 8] = [
    "motor-stopped:1",
    "motor-stopped:2",
    "motor-stopped:3",
    "motor-stopped:4",
    "motor-stopped:5",
    "motor-stopped:6",
    "motor-stopped:7",
    "motor-stopped:8",
];

impl From<VtolAlarm> for FailsafeReason {
    fn from(a: VtolAlarm) -> Self {
        match a {
            VtolAlarm::Rate { stream, .. } => Self::StreamRate(stream),
            VtolAlarm::MotorEmergency { rotor, .. } => Self::MotorEmergency(rotor),
            VtolAlarm::MotorStopped { rotor, .. } => Self::MotorStopped(rotor),
        }
    }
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
            Self::StreamRate(WatchedStream::Imu) => "imu-rate",
            Self::StreamRate(WatchedStream::Mag) => "mag-rate",
            Self::StreamRate(WatchedStream::Motor) => "motor-rate",
            Self::MotorEmergency(n) => MOTOR_EMERGENCY[(*n as usize).clamp(1, 8) - 1],
            Self::MotorStopped(n) => MOTOR_STOPPED[(*n as usize).clamp(1, 8) - 1],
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
            // The board stopped a motor, or one fails: `x` at once (the link sends it too).
            FailsafeReason::MotorEmergency(_) | FailsafeReason::MotorStopped(_) => Phase::Cut,
            // The board's streams are failing: land now, from where the vehicle is, while the
            // state holds (a state that goes stale on the way becomes the blind descent); the
            // landing's disarm is the `x`.
            FailsafeReason::StreamRate(_) => Phase::EmergencyLand,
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

    /// Whether the board's alarm `a` acts now: a motor's whenever the motors may spin (it cuts);
    /// a stream's while the vehicle is airborne and not already coming down (on the ground the
    /// arming check and the start refuse it).
    pub(super) fn alarm_acts(&self, a: &VtolAlarm) -> bool {
        match a {
            VtolAlarm::MotorEmergency { .. } | VtolAlarm::MotorStopped { .. } => true,
            VtolAlarm::Rate { .. } => {
                self.phase.airborne_control()
                    && !matches!(
                        self.phase,
                        Phase::EmergencyLand | Phase::BlindDescent | Phase::Landed
                    )
            }
        }
    }

    /// Records that the real-time code panicked: the motors are cut (the caller sends the cut).
    pub fn panicked(&mut self, t: f64) {
        self.fire(FailsafeReason::Panic, t);
    }
}
