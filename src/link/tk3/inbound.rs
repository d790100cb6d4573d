//! The host's side of the message layer (`mk_comm_recv_msg`): each board message taken at its
//! length, scaled with the device's scales and the vehicle's calibration, stamped from its
//! sequence number ([`super::sync`]), its stream's rate measured, and everything dropped
//! counted by cause. Pure: the arrival time is passed in. Allocation-free.

use super::codec::{parse_board, BoardMsg, DropCause, Stream, MAX_MOTORS};
use super::device::DeviceInfo;
use super::sync::{PassiveSync, StreamRate};

/// One sensor's calibration, in the board's axes: `out = M · (scale · raw + b)`. M also maps
/// the board's axes onto F0. The scale is the device's, never the vehicle file's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Row-major 3×3 matrix, default identity.
    pub m: [[f64; 3]; 3],
    /// Bias in the board's axes [SI], default 0.
    pub b: [f64; 3],
}

impl Default for Calibration {
    fn default() -> Self {
        Self {
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            b: [0.0; 3],
        }
    }
}

impl Calibration {
    /// `M · (scale · raw + b)`.
    ///
    /// ```
    /// # use pam_station::link::tk3::inbound::Calibration;
    /// let c = Calibration { b: [0.0, 0.0, 0.19], ..Default::default() };
    /// assert_eq!(c.apply(1e-3, [0, 0, -10000]), [0.0, 0.0, -9.81]);
    /// ```
    pub fn apply(&self, scale: f64, raw: [i16; 3]) -> [f64; 3] {
        let v = [
            scale * raw[0] as f64 + self.b[0],
            scale * raw[1] as f64 + self.b[1],
            scale * raw[2] as f64 + self.b[2],
        ];
        let mut out = [0.0; 3];
        for (o, row) in out.iter_mut().zip(&self.m) {
            *o = row[0] * v[0] + row[1] * v[1] + row[2] * v[2];
        }
        out
    }
}

/// What the host knows of the board before it streams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InboundConfig {
    pub device: DeviceInfo,
    /// The board's motors, ids 1..=motors (at most [`MAX_MOTORS`]).
    pub motors: usize,
    pub gyro: Calibration,
    pub acc: Calibration,
    pub mag: Calibration,
    /// Requested rates [Hz], by [`Stream::index`].
    pub rates: [f64; 4],
}

/// One motor as its last `M` said.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorReading {
    /// Stamp of the last report [s]; −∞ before any.
    pub stamp: f64,
    pub emergency: bool,
    pub spinning: bool,
    pub starting: bool,
    /// Measured speed [Hz], signed; 0 unless spinning.
    pub velocity_hz: f64,
    /// Throttle [%].
    pub throttle: f64,
    /// Current [A].
    pub current: f64,
    /// Reports received.
    pub reports: u64,
}

/// What was dropped or lost, by cause.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InboundCounts {
    /// Messages taken.
    pub taken: u64,
    pub unknown_type: u64,
    pub wrong_length: u64,
    /// A repeated sequence number (`I`, `C`, a motor's `M`).
    pub duplicate: u64,
    /// Samples missing between two sequence numbers, by [`Stream::index`].
    pub lost: [u64; 4],
    /// Implausible values: not finite after scaling, an unknown motor id, period 0 while
    /// spinning.
    pub implausible: u64,
    /// A sensor message the board should not send (an IMU stream from a board with none).
    pub unexpected: u64,
}

/// One reading, ready for the link's slot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reading<'a> {
    /// A `?` reply while streaming (LAAS ignores it).
    Ident(&'a [u8]),
    /// Calibrated gyroscope [rad/s] and accelerometer [m/s², specific force] in F0's axes.
    Imu {
        stamp: f64,
        gyro: [f64; 3],
        acc: [f64; 3],
    },
    /// Calibrated magnetic field [T].
    Mag { stamp: f64, field: [f64; 3] },
    /// Motor `index` (0-based) reported: see [`Inbound::motors`].
    Motor { index: usize },
    /// Battery voltage [V].
    Battery { volts: f64 },
    /// An ESC's clock rate, logged only.
    Clock { id: u8, rate: u8 },
}

/// One stream's sample stamped from its sequence number (§6.1's passive synchronisation) at
/// the stream's requested rate: a duplicate is dropped and counted, lost samples counted.
fn stamp_sample(
    sync: &mut PassiveSync,
    rate: &mut StreamRate,
    counts: &mut InboundCounts,
    stream: Stream,
    seq: u8,
    arrival: f64,
) -> Option<super::sync::Stamped> {
    let Some(st) = sync.stamp(seq, arrival, rate.requested, &mut rate.measured) else {
        counts.duplicate += 1;
        return None;
    };
    counts.lost[stream.index()] += u64::from(st.lost);
    Some(st)
}

/// The host's inbound state.
#[derive(Debug, Clone)]
pub struct Inbound {
    pub config: InboundConfig,
    imu: PassiveSync,
    mag: PassiveSync,
    motor: [PassiveSync; MAX_MOTORS],
    /// The streams' requested and measured rates, by [`Stream::index`].
    pub rates: [StreamRate; 4],
    pub motors: [MotorReading; MAX_MOTORS],
    pub counts: InboundCounts,
    /// The last battery reading's arrival [s].
    battery_at: Option<f64>,
    /// The last battery voltage [V].
    pub battery_volts: Option<f64>,
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Inbound {
    pub fn new(config: InboundConfig) -> Self {
        let mut config = config;
        config.motors = config.motors.min(MAX_MOTORS);
        let mut rates = [StreamRate::default(); 4];
        for (r, &q) in rates.iter_mut().zip(&config.rates) {
            *r = StreamRate::new(q);
        }
        Self {
            config,
            imu: PassiveSync::new(),
            mag: PassiveSync::new(),
            motor: [PassiveSync::new(); MAX_MOTORS],
            rates,
            motors: [MotorReading {
                stamp: f64::NEG_INFINITY,
                ..Default::default()
            }; MAX_MOTORS],
            counts: InboundCounts::default(),
            battery_at: None,
            battery_volts: None,
        }
    }

    /// New requested rates (periods sent again): the offsets start over.
    pub fn set_rates(&mut self, rates: [f64; 4]) {
        self.config.rates = rates;
        for (r, &q) in self.rates.iter_mut().zip(&rates) {
            r.requested = q;
        }
        self.imu.reset_offset();
        self.mag.reset_offset();
        for m in &mut self.motor {
            m.reset_offset();
        }
    }

    fn drop_cause(&mut self, c: DropCause) {
        match c {
            DropCause::UnknownType => self.counts.unknown_type += 1,
            DropCause::WrongLength => self.counts.wrong_length += 1,
        }
    }

    /// Takes one complete message (type byte first) that arrived at `arrival` [s].
    pub fn receive<'a>(&mut self, msg: &'a [u8], arrival: f64) -> Option<Reading<'a>> {
        let m = match parse_board(msg) {
            Ok(m) => m,
            Err(c) => {
                self.drop_cause(c);
                return None;
            }
        };
        let dev = self.config.device;
        let r = match m {
            BoardMsg::Ident(s) => Reading::Ident(s),
            BoardMsg::Imu(s) => {
                let (Some(gs), Some(as_)) = (dev.gyro_scale, dev.acc_scale) else {
                    self.counts.unexpected += 1;
                    return None;
                };
                let gyro = self.config.gyro.apply(gs, s.gyro);
                let acc = self.config.acc.apply(as_, s.acc);
                if !finite3(&gyro) || !finite3(&acc) {
                    self.counts.implausible += 1;
                    return None;
                }
                let st = stamp_sample(
                    &mut self.imu,
                    &mut self.rates[Stream::Imu.index()],
                    &mut self.counts,
                    Stream::Imu,
                    s.seq,
                    arrival,
                )?;
                Reading::Imu {
                    stamp: st.stamp,
                    gyro,
                    acc,
                }
            }
            BoardMsg::Mag(s) => {
                let Some(ms) = dev.mag_scale else {
                    self.counts.unexpected += 1;
                    return None;
                };
                let field = self.config.mag.apply(ms, s.mag);
                if !finite3(&field) {
                    self.counts.implausible += 1;
                    return None;
                }
                let st = stamp_sample(
                    &mut self.mag,
                    &mut self.rates[Stream::Mag.index()],
                    &mut self.counts,
                    Stream::Mag,
                    s.seq,
                    arrival,
                )?;
                Reading::Mag {
                    stamp: st.stamp,
                    field,
                }
            }
            BoardMsg::Motor(s) => {
                let id = s.id() as usize;
                if id == 0 || id > self.config.motors {
                    self.counts.implausible += 1;
                    return None;
                }
                let Some(velocity_hz) = s.velocity_hz() else {
                    self.counts.implausible += 1;
                    return None;
                };
                let k = id - 1;
                let st = stamp_sample(
                    &mut self.motor[k],
                    &mut self.rates[Stream::Motor.index()],
                    &mut self.counts,
                    Stream::Motor,
                    s.seq,
                    arrival,
                )?;
                let m = &mut self.motors[k];
                m.stamp = st.stamp;
                m.emergency = s.emergency();
                m.spinning = s.spinning();
                m.starting = s.starting();
                m.velocity_hz = velocity_hz;
                m.throttle = s.throttle as f64 * 100.0 / 1023.0;
                m.current = s.current_ma as f64 / 1e3;
                m.reports += 1;
                Reading::Motor { index: k }
            }
            BoardMsg::Battery(b) => {
                self.battery_at = Some(arrival);
                let volts = b.voltage_mv as f64 / 1e3;
                self.battery_volts = Some(volts);
                Reading::Battery { volts }
            }
            BoardMsg::Clock { id, rate } => {
                if id == 0 || id as usize > self.config.motors {
                    self.counts.implausible += 1;
                    return None;
                }
                Reading::Clock { id, rate }
            }
        };
        self.counts.taken += 1;
        Some(r)
    }

    /// Zeroes the measured rate of every stream silent for 10 requested periods at `now` [s]
    /// (LAAS's main task does it every 1 ms). A motor stream is silent when any configured
    /// motor is.
    pub fn check_rates(&mut self, now: f64) {
        self.rates[Stream::Imu.index()].check_silence(self.imu.last_arrival(), now);
        self.rates[Stream::Mag.index()].check_silence(self.mag.last_arrival(), now);
        let mi = Stream::Motor.index();
        for k in 0..self.config.motors {
            self.rates[mi].check_silence(self.motor[k].last_arrival(), now);
        }
        let bi = Stream::Battery.index();
        self.rates[bi].check_silence(self.battery_at, now);
    }

    /// The first stream (IMU, magnetometer, motors; never the battery) below 80 % of its
    /// requested rate, if any.
    pub fn slow_stream(&self) -> Option<Stream> {
        [Stream::Imu, Stream::Mag, Stream::Motor]
            .into_iter()
            .find(|s| !self.rates[s.index()].ok())
    }
}

#[cfg(test)]
mod tests {
    use super::super::codec::{ImuRaw, Message, MotorRaw};
    use super::super::device::Device;
    use super::*;

    fn inbound(device: Device) -> Inbound {
        Inbound::new(InboundConfig {
            device: device.info(),
            motors: 4,
            gyro: Calibration::default(),
            acc: Calibration::default(),
            mag: Calibration::default(),
            rates: [1000.0, 0.0, 100.0, 1.0],
        })
    }

    #[test]
    fn imu_samples_are_scaled_per_device_and_duplicates_dropped() {
        let mut h = inbound(Device::Chimera);
        let s = ImuRaw {
            seq: 1,
            acc: [0, 0, -4096],
            gyro: [32767, 0, 0],
        };
        match h.receive(Message::imu(&s).as_bytes(), 1.0) {
            Some(Reading::Imu { acc, gyro, .. }) => {
                assert!((acc[2] + 9.81).abs() < 1e-12, "{acc:?}");
                assert!((gyro[0] - 1000f64.to_radians()).abs() < 0.1);
            }
            other => panic!("{other:?}"),
        }
        assert!(h.receive(Message::imu(&s).as_bytes(), 1.001).is_none());
        assert_eq!(h.counts.duplicate, 1);
        let s3 = ImuRaw { seq: 4, ..s };
        assert!(h.receive(Message::imu(&s3).as_bytes(), 1.004).is_some());
        assert_eq!(h.counts.lost[0], 2);
        // A teensy has no IMU.
        let mut t = inbound(Device::Teensy);
        assert!(t.receive(Message::imu(&s).as_bytes(), 1.0).is_none());
        assert_eq!(t.counts.unexpected, 1);
    }

    #[test]
    fn implausible_values_are_dropped_and_counted() {
        let mut h = inbound(Device::Mkfl);
        let m = |id: u8, state: u8, period: i16| {
            Message::motor(&MotorRaw {
                seq: id,
                state: state | id,
                period,
                throttle: 0,
                current_ma: 0,
            })
        };
        // An unknown motor id, 0 and beyond the board's motors.
        assert!(h.receive(m(0, 0x20, 1000).as_bytes(), 1.0).is_none());
        assert!(h.receive(m(5, 0x20, 1000).as_bytes(), 1.0).is_none());
        // Period 0 while spinning; not spinning it means nothing.
        assert!(h.receive(m(2, 0x20, 0).as_bytes(), 1.0).is_none());
        assert_eq!(h.counts.implausible, 3);
        assert!(h.receive(m(2, 0x00, 0).as_bytes(), 1.0).is_some());
        assert!(h.receive(m(3, 0x20, -5000).as_bytes(), 1.0).is_some());
        assert_eq!(h.motors[2].velocity_hz, -100.0);
        // Not finite after scaling: a calibration that overflows.
        let mut big = inbound(Device::Mkfl);
        big.config.acc.m[0][0] = f64::MAX;
        let s = ImuRaw {
            seq: 0,
            acc: [30000, 0, 0],
            gyro: [0; 3],
        };
        assert!(big.receive(Message::imu(&s).as_bytes(), 1.0).is_none());
        assert_eq!(big.counts.implausible, 1);
        assert_eq!(h.receive(b"Mxx", 1.0), None);
        assert_eq!(h.counts.wrong_length, 1);
        assert_eq!(h.receive(b"Zxx", 1.0), None);
        assert_eq!(h.counts.unknown_type, 1);
    }

    #[test]
    fn a_stream_that_stops_measures_zero_and_fails_the_rate_check() {
        let mut h = inbound(Device::Mkfl);
        for k in 0..2000u32 {
            let s = ImuRaw {
                seq: k as u8,
                acc: [0; 3],
                gyro: [0; 3],
            };
            h.receive(Message::imu(&s).as_bytes(), k as f64 * 1e-3);
            for id in 1..=4u8 {
                if k % 10 == 0 {
                    let m = MotorRaw {
                        seq: (k / 10) as u8,
                        state: id,
                        period: 0,
                        throttle: 0,
                        current_ma: 0,
                    };
                    h.receive(Message::motor(&m).as_bytes(), k as f64 * 1e-3);
                }
            }
            h.check_rates(k as f64 * 1e-3);
        }
        assert_eq!(h.slow_stream(), None, "{:?}", h.rates);
        h.check_rates(2.0 + 0.02);
        assert_eq!(h.slow_stream(), Some(Stream::Imu));
    }
}
