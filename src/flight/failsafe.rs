//! Failsafes: why one fired and when, the monitors that fire them, and what each does.

use super::config::{FlightConfig, LinkStatus};
use super::phases::Phase;
use crate::link::{VtolAlarm, WatchedStream};

/// Why a failsafe fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeReason {
    StateStale,
    VtolLinkLost,
    ArmLinkLost,
    Tilt,
    NotANumber,
    /// The nominal (eq. 9–17) could not be computed at a tick of the plan, the state sound: a
    /// base pitch that stopped converging with the arms attached off P0, between the samples
    /// the plan was checked at. `nominal`.
    Nominal,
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
            Self::Nominal => "nominal",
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

/// What the monitors read at a tick: the measurements as the tick found them, and where the
/// flight is. Built once per tick, on the stack.
pub(super) struct Watch {
    /// Every measured value is finite.
    pub finite: bool,
    pub roll: f64,
    pub pitch: f64,
    pub links: LinkStatus,
    /// The state is no older than the stale-state limit.
    pub fresh: bool,
    pub phase: Phase,
    /// A failsafe already fired in this flight.
    pub fired: bool,
    /// Inside the site's geofence (true without one).
    pub inside: bool,
    pub battery: f64,
    /// The board's alarm, if it acts now ([`alarm_acts`]).
    pub alarm: Option<VtolAlarm>,
}

/// One monitor: the condition it watches, and its one check.
pub(super) struct Monitor {
    /// What it watches, as `docs/safety.md`'s table names it (a test holds them together; the
    /// loop itself needs only the check).
    #[cfg_attr(not(test), allow(dead_code))]
    pub watches: &'static str,
    pub check: fn(&Watch, &FlightConfig) -> Option<FailsafeReason>,
}

/// The monitors, in their order of priority (`docs/safety.md`, "Monitors"): at each tick the
/// first that fires decides; the kill and a panic act outside the tick (an operator command and
/// the runner's unwind guard), before all of these. A new failsafe is one more entry here.
pub(super) const MONITORS: [Monitor; 8] = [
    Monitor {
        watches: "a non-finite measurement",
        check: |w, _| (!w.finite).then_some(FailsafeReason::NotANumber),
    },
    Monitor {
        watches: "roll or pitch beyond the tilt limit",
        check: |w, c| {
            (w.roll.abs() > c.max_tilt || w.pitch.abs() > c.max_tilt)
                .then_some(FailsafeReason::Tilt)
        },
    },
    Monitor {
        watches: "the VTOL line silent for 100 ms, or its port gone",
        check: |w, _| (!w.links.vtol_ok).then_some(FailsafeReason::VtolLinkLost),
    },
    Monitor {
        watches: "the board's motors and streams (tk3)",
        check: |w, _| w.alarm.map(FailsafeReason::from),
    },
    Monitor {
        watches: "a stale state",
        check: |w, _| {
            (!w.fresh && !matches!(w.phase, Phase::BlindDescent | Phase::SpoolUp | Phase::Armed))
                .then_some(FailsafeReason::StateStale)
        },
    },
    Monitor {
        watches: "the arm bus silent",
        check: |w, _| {
            (!w.links.arm_ok && w.phase != Phase::EmergencyLand)
                .then_some(FailsafeReason::ArmLinkLost)
        },
    },
    Monitor {
        watches: "the geofence",
        check: |w, _| {
            (!w.fired && w.phase.airborne_control() && !w.inside)
                .then_some(FailsafeReason::Geofence)
        },
    },
    Monitor {
        watches: "the battery below its low voltage",
        check: |w, c| {
            (!w.fired && w.phase.airborne_control() && w.battery < c.battery_low)
                .then_some(FailsafeReason::LowBattery)
        },
    },
];

/// A failsafe and when it fired [s since the start of the flight].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeEvent {
    pub reason: FailsafeReason,
    pub t: f64,
}

/// What the flight does when a failsafe fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Response {
    /// Enter this phase at once.
    Enter(Phase),
    /// Stop the task, hover back at its rest pose (inside the fence: the whole plan was
    /// checked against it), fold and land, along the plan.
    LandAlongPlan,
}

impl FailsafeReason {
    /// What the flight does when this fires (`docs/safety.md`'s failsafe table).
    pub(super) fn response(&self) -> Response {
        let next = match self {
            Self::Kill | Self::Tilt | Self::NotANumber | Self::Panic => Phase::Cut,
            // The board stopped a motor, or one fails: `x` at once (the link sends it too).
            Self::MotorEmergency(_) | Self::MotorStopped(_) => Phase::Cut,
            // The board's streams are failing: land now, from where the vehicle is, while the
            // state holds (a state that goes stale on the way becomes the blind descent); the
            // landing's disarm is the `x`.
            Self::StreamRate(_) => Phase::EmergencyLand,
            // The feed-forward is lost, not the vehicle: land from where it is, arm held
            // (the descent needs no nominal).
            Self::Nominal => Phase::EmergencyLand,
            Self::StateStale => Phase::BlindDescent,
            // Nothing reaches the vehicle: its board's own watchdog drops the motors to their
            // slowest speed, still spinning (CONVENTIONS §6.1), and the vehicle falls. We cut,
            // so that the stop is what the board hears if the line comes back, and stop the arm.
            Self::VtolLinkLost => Phase::Cut,
            // Land without folding: the arm cannot be commanded.
            Self::ArmLinkLost => Phase::EmergencyLand,
            Self::Geofence | Self::LowBattery => return Response::LandAlongPlan,
        };
        Response::Enter(next)
    }
}

/// Whether the board's alarm `a` acts in `phase`: a motor's whenever the motors may spin (it
/// cuts); a stream's while the vehicle is airborne and not already coming down (on the ground
/// the arming check and the start refuse it).
pub(super) fn alarm_acts(phase: Phase, a: &VtolAlarm) -> bool {
    match a {
        VtolAlarm::MotorEmergency { .. } | VtolAlarm::MotorStopped { .. } => true,
        VtolAlarm::Rate { .. } => {
            phase.airborne_control()
                && !matches!(
                    phase,
                    Phase::EmergencyLand | Phase::BlindDescent | Phase::Landed
                )
        }
    }
}
