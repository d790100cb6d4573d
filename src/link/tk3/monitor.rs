//! The watch a flight keeps on a tk3 board, as LAAS's host keeps it while it servoes
//! (`mk_servo`, `rotorcraft_main_codels.c`): every requested stream at 80 % of its rate, every
//! motor starting or spinning, none in emergency. Pure: the board's status and the time in, the
//! alarm out; what to do about it is the flight's.

use super::codec::{Stream, MAX_MOTORS};
use super::connect::{MotorsState, Tk3Status};
use crate::link::{VtolAlarm, WatchedStream};

/// A stream below 80 % of its rate raises its alarm after this long [s] (a single late burst
/// does not).
pub const LOW_RATE_S: f64 = 0.2;
/// The rates are not watched for this long after the first look [s]: a measured rate is a
/// running median that needs tens of samples to reach a new stream's rate (the start's own
/// 80 % check, within its 30 s, covers a board that streams slowly from the outset).
pub const SETTLE_S: f64 = 2.0;

/// The streams watched, in the order they are reported.
const WATCHED: [(Stream, WatchedStream); 3] = [
    (Stream::Imu, WatchedStream::Imu),
    (Stream::Mag, WatchedStream::Mag),
    (Stream::Motor, WatchedStream::Motor),
];

/// When each watched stream fell below its rate.
#[derive(Debug, Clone, Copy, Default)]
pub struct VtolMonitor {
    low_since: [Option<f64>; 3],
    first: Option<f64>,
}

impl VtolMonitor {
    /// The alarm of `status` at `now` [s], for rotors `ids[..rotors]`: a motor in emergency
    /// first (at any time), then one stopped while the motors run, then a stream below 80 % of
    /// its requested rate for more than [`LOW_RATE_S`], after [`SETTLE_S`]. A stream that is
    /// off is not watched.
    pub fn update(
        &mut self,
        status: &Tk3Status,
        ids: &[u8; MAX_MOTORS],
        rotors: usize,
        now: f64,
    ) -> Option<VtolAlarm> {
        let rotors = rotors.min(MAX_MOTORS);
        let mut alarm = None;
        for (k, m) in status.motors[..rotors].iter().enumerate() {
            let (rotor, id) = (k as u8 + 1, ids[k]);
            if m.emergency {
                return Some(VtolAlarm::MotorEmergency { rotor, id });
            }
            if matches!(status.state, MotorsState::Running | MotorsState::Ramping)
                && !m.starting
                && !m.spinning
            {
                alarm = alarm.or(Some(VtolAlarm::MotorStopped { rotor, id }));
            }
        }
        let first = *self.first.get_or_insert(now);
        if now - first < SETTLE_S {
            return alarm;
        }
        for (slot, (stream, watched)) in self.low_since.iter_mut().zip(WATCHED) {
            let r = status.rates[stream.index()];
            if r.ok() {
                *slot = None;
                continue;
            }
            let since = *slot.get_or_insert(now);
            if now - since > LOW_RATE_S {
                alarm = alarm.or(Some(VtolAlarm::Rate {
                    stream: watched,
                    measured: r.measured,
                    requested: r.requested,
                }));
            }
        }
        alarm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::tk3::sync::StreamRate;

    fn status(imu: f64, state: MotorsState) -> Tk3Status {
        let mut s = Tk3Status::default();
        s.rates[Stream::Imu.index()] = StreamRate {
            requested: 1000.0,
            measured: imu,
        };
        s.rates[Stream::Motor.index()] = StreamRate {
            requested: 100.0,
            measured: 100.0,
        };
        // The battery is never watched, however slow.
        s.rates[Stream::Battery.index()] = StreamRate {
            requested: 1.0,
            measured: 0.0,
        };
        s.state = state;
        for m in &mut s.motors[..4] {
            m.spinning = true;
        }
        s
    }

    const IDS: [u8; MAX_MOTORS] = [1, 2, 3, 4, 0, 0, 0, 0];

    /// 70 % of the IMU's rate raises `imu-rate` only once it has lasted 0.2 s, with both rates;
    /// back at rate, the alarm clears and its clock restarts. The magnetometer is off (0 Hz
    /// requested) and the battery silent: neither is raised.
    #[test]
    fn a_slow_stream_raises_its_alarm_after_0_2_s_with_both_rates() {
        let mut m = VtolMonitor::default();
        let slow = status(700.0, MotorsState::Running);
        // Not while the rates settle after the connection.
        assert_eq!(m.update(&slow, &IDS, 4, -1.0), None);
        assert_eq!(m.update(&slow, &IDS, 4, 0.9), None);
        assert_eq!(m.update(&slow, &IDS, 4, 1.0), None);
        assert_eq!(
            m.update(&slow, &IDS, 4, 1.2),
            None,
            "not more than 0.2 s yet"
        );
        let a = m.update(&slow, &IDS, 4, 1.21);
        assert_eq!(
            a,
            Some(VtolAlarm::Rate {
                stream: WatchedStream::Imu,
                measured: 700.0,
                requested: 1000.0
            })
        );
        assert!(
            a.unwrap().to_string().contains("700 Hz") && a.unwrap().to_string().contains("1000 Hz")
        );
        let ok = status(990.0, MotorsState::Running);
        assert_eq!(m.update(&ok, &IDS, 4, 1.3), None);
        assert_eq!(m.update(&slow, &IDS, 4, 1.4), None, "the clock restarted");
        // 80 % exactly passes (LAAS's check is `>=`).
        assert_eq!(
            m.update(&status(800.0, MotorsState::Running), &IDS, 4, 9.0),
            None
        );
    }

    /// A motor in emergency is raised at once, on the ground too, naming rotor and motor id; a
    /// motor neither starting nor spinning only while the motors run (on the ground before the
    /// start none spins, rightly).
    #[test]
    fn motor_flags_name_the_rotor_and_its_id() {
        let mut m = VtolMonitor::default();
        let ids = [3, 1, 4, 2, 0, 0, 0, 0];
        let mut s = status(1000.0, MotorsState::Idle);
        for r in &mut s.motors[..4] {
            r.spinning = false;
        }
        assert_eq!(m.update(&s, &ids, 4, 0.0), None);
        s.motors[2].emergency = true;
        assert_eq!(
            m.update(&s, &ids, 4, 0.0),
            Some(VtolAlarm::MotorEmergency { rotor: 3, id: 4 })
        );
        let mut s = status(1000.0, MotorsState::Running);
        s.motors[1].spinning = false;
        let a = m.update(&s, &ids, 4, 0.0);
        assert_eq!(a, Some(VtolAlarm::MotorStopped { rotor: 2, id: 1 }));
        assert_eq!(
            a.unwrap().to_string(),
            "rotor 2 (motor 1) is neither starting nor spinning"
        );
        s.motors[1].starting = true;
        assert_eq!(m.update(&s, &ids, 4, 0.0), None, "a starting motor is fine");
    }
}
