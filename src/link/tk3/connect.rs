//! The host's behaviour, as LAAS's `rotorcraft_main_codels.c` names its steps (CONVENTIONS
//! §6.1): [`Host::connect`] (the `?` handshake, the device matched against the table and the
//! vehicle file, the periods, a gravity check on the ground), then the start, servo and stop
//! steps that the VTOL I/O thread runs ([`Host::start_step`], [`Host::velocity`],
//! [`Host::stop_step`]). Also the line budget ([`line_budget`]).
//!
//! The host owns the port; the I/O thread owns the host. Nothing here allocates after connect.

use super::codec::{
    Deframer, Framed, Message, Stream, TextKind, MAX_MOTORS, MAX_WIRE, SLOWEST_WORD,
};
use super::device::{identify, Device, IdentError, Identified};
use super::inbound::{Calibration, Inbound, InboundConfig, Reading};
use crate::link::serial::port::{Port, PortGone};
use crate::vehicle::{AxisCalibration, Vehicle, GRAVITY};
use std::time::{Duration, Instant};

/// `?` is sent up to this many times…
pub const IDENTIFY_TRIES: usize = 4;
/// …this far apart.
pub const IDENTIFY_INTERVAL: Duration = Duration::from_millis(500);
/// A motor not yet starting is sent `g` again this often [s].
pub const START_RESEND_S: f64 = 0.1;
/// The start fails after this long [s] (LAAS's `servo.timeout`).
pub const START_TIMEOUT_S: f64 = 30.0;
/// The stop gives up waiting for the motors after this long [s].
pub const STOP_TIMEOUT_S: f64 = 3.0;
/// The gravity check averages the IMU this long [s]…
pub const GRAVITY_WINDOW_S: f64 = 0.3;
/// …and waits at most this long for samples [s].
pub const GRAVITY_WAIT_S: f64 = 1.5;
/// The calibrated acceleration on the ground must be −g along F0's z within this fraction of g.
pub const GRAVITY_TOLERANCE: f64 = 0.1;
/// Expected escapes per payload byte: 4 special bytes out of 256.
const ESCAPE_RATE: f64 = 4.0 / 256.0;

/// What the host needs of the vehicle file.
#[derive(Debug, Clone, PartialEq)]
pub struct Tk3Setup {
    pub device: Device,
    pub min_revision: f64,
    /// Accept the ICRA-era mkfl 1.7 (two ports, no `q`).
    pub icra: bool,
    /// Rotors.
    pub rotors: usize,
    /// The board's motor id of each rotor.
    pub ids: [u8; MAX_MOTORS],
    /// +1, or −1 for a reversed rotor.
    pub sign: [f64; MAX_MOTORS],
    /// Requested rates [Hz] by [`Stream::index`].
    pub rates: [f64; 4],
    /// 0: a USB CDC board.
    pub baud: u32,
    /// The `w` rate [Hz] (the loop's VTOL rate).
    pub command_hz: f64,
    /// The spin-up ramp [s] (0: none) and the ground idle it ends at [Hz, every rotor]:
    /// `rotors.thrust_min` a rotor.
    pub ramp_s: f64,
    pub idle_hz: f64,
    pub gyro: Calibration,
    pub acc: Calibration,
    pub mag: Calibration,
}

fn cal(c: &AxisCalibration) -> Calibration {
    Calibration { m: c.m, b: c.b }
}

impl Tk3Setup {
    /// From the vehicle's `[vtol]` table, for `w` at `command_hz`.
    pub fn from_vehicle(v: &Vehicle, command_hz: f64) -> Self {
        let t = &v.vtol;
        let device = Device::from_name(&t.device).unwrap_or(Device::Mkfl);
        let rotors = v.rotors.count().min(MAX_MOTORS);
        let mut ids = [0u8; MAX_MOTORS];
        let mut sign = [1.0; MAX_MOTORS];
        for k in 0..rotors {
            ids[k] = t.motor_ids.get(k).copied().unwrap_or(k as u8 + 1);
            if t.is_reversed(k) {
                sign[k] = -1.0;
            }
        }
        Self {
            device,
            // The two-port board is the ICRA-era 1.7, which the 2016 host accepted.
            min_revision: t.min_revision.unwrap_or(if t.aux_port.is_some() {
                super::device::ICRA_MKFL_REVISION
            } else {
                device.info().min_revision
            }),
            icra: t.aux_port.is_some(),
            rotors,
            ids,
            sign,
            rates: [t.imu_hz, t.mag_hz, t.motor_hz, t.battery_hz],
            baud: t.baud,
            command_hz,
            ramp_s: t.ramp_s,
            idle_hz: v.rotors.speed_for_thrust(v.rotors.thrust_min) / std::f64::consts::TAU,
            gyro: cal(&t.gyro),
            acc: cal(&t.acc),
            mag: cal(&t.mag),
        }
    }

    /// The spin-up ramp's speed [Hz] `elapsed` seconds into it: linear from the slowest speed
    /// tk3 can command to ground idle over `ramp_s`, then idle. (Never below the slowest: the
    /// board's own floor.)
    pub fn ramp_hz(&self, elapsed: f64) -> f64 {
        let idle = self.idle_hz.max(super::codec::SLOWEST_HZ);
        if !(self.ramp_s > 0.0) || elapsed >= self.ramp_s {
            return idle;
        }
        let a = (elapsed / self.ramp_s).clamp(0.0, 1.0);
        super::codec::SLOWEST_HZ + a * (idle - super::codec::SLOWEST_HZ)
    }

    /// The largest motor id: the number of words in `w`.
    pub fn words(&self) -> usize {
        self.ids[..self.rotors]
            .iter()
            .map(|&i| i as usize)
            .max()
            .unwrap_or(0)
    }
}

/// Why a connection is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConnectError {
    #[error("{port}: no answer to `?` after {IDENTIFY_TRIES} tries 500 ms apart; fix: check the wiring, the baud rate ({baud}) and that the board is powered")]
    NoAnswer { port: String, baud: u32 },
    #[error("{port}: {error}; fix: flash a supported tk3 firmware (mkfl, flymu, chimera…), or check that this port is the VTOL's")]
    Device { port: String, error: IdentError },
    #[error("{port}: the board is `{board}` but the vehicle file names `{file}`; fix: set [vtol] device = \"{board}\" or connect the right board")]
    OtherDevice {
        port: String,
        board: Device,
        file: Device,
    },
    #[error("{port}: the board's IMU reads {measured:.2} m/s² along F0's z with |a| = {norm:.2} m/s², not -9.81 ± 10 % on the ground; fix: [vtol] acc.m must map the board's axes onto F0 (a board mounted upside down needs diag(1, -1, -1))")]
    Gravity {
        port: String,
        measured: f64,
        norm: f64,
    },
    #[error("{port}: no IMU samples within {GRAVITY_WAIT_S} s of asking for them; fix: check [vtol] imu_hz and the board's firmware")]
    NoImu { port: String },
    #[error("{port}: {direction} needs {needed:.0} bytes/s ({what}) but {baud} baud carries {available:.0}; fix: a faster [vtol] baud (500000 or 2000000) or lower stream rates")]
    LineBudget {
        port: String,
        direction: &'static str,
        what: String,
        needed: f64,
        available: f64,
        baud: u32,
    },
    #[error("{port}: the ICRA-era board (mkfl1.7) streams its motors and battery on a second port, and none was given; fix: name it in the vehicle file's [vtol] aux_port, or with --vtol-aux PATH")]
    NoAuxPort { port: String },
    #[error("{port}: {reason}")]
    Io { port: String, reason: String },
}

impl ConnectError {
    /// Refusals the operator mends (a wrong board, file or wiring): exit 2. Port failures: 1.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, Self::Io { .. })
    }
}

/// Bytes a message of `len` bytes costs on the wire on average: start, end, the bytes and
/// their expected escapes.
fn expected(len: usize) -> f64 {
    2.0 + len as f64 * (1.0 + ESCAPE_RATE)
}

/// Refuses rates that do not fit the line, per direction, with the expected escapes (10 bits
/// a byte). A USB CDC port (baud 0) is not checked.
pub fn line_budget(port: &str, s: &Tk3Setup) -> Result<(), ConnectError> {
    if s.baud == 0 {
        return Ok(());
    }
    let available = s.baud as f64 / 10.0;
    let has_imu = s.device.info().gyro_scale.is_some();
    let r = |st: Stream| s.rates[st.index()];
    let imu = if has_imu {
        r(Stream::Imu) * expected(14)
    } else {
        0.0
    };
    let mag = if has_imu {
        r(Stream::Mag) * expected(8)
    } else {
        0.0
    };
    let motors = r(Stream::Motor) * expected(9) * s.rotors as f64;
    let battery = r(Stream::Battery) * expected(4);
    let up = imu + mag + motors + battery;
    // The ICRA board's motors and battery travel on its second port.
    let up_main = if s.icra { imu + mag } else { up };
    if up_main > available {
        return Err(ConnectError::LineBudget {
            port: port.into(),
            direction: "board → station",
            what: format!(
                "I at {} Hz {:.0}, C at {} Hz {:.0}, {} M at {} Hz {:.0}, B {:.0}",
                r(Stream::Imu),
                imu,
                r(Stream::Mag),
                mag,
                s.rotors,
                r(Stream::Motor),
                motors,
                battery
            ),
            needed: up_main,
            available,
            baud: s.baud,
        });
    }
    let down = s.command_hz * expected(1 + 2 * s.words());
    if down > available {
        return Err(ConnectError::LineBudget {
            port: port.into(),
            direction: "station → board",
            what: format!("w of {} words at {} Hz", s.words(), s.command_hz),
            needed: down,
            available,
            baud: s.baud,
        });
    }
    Ok(())
}

/// Why a start fails (fixed-size, for the I/O thread's slot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StartFailure {
    /// Motor `rotor` (1-based) raised emergency after its `g`.
    Emergency { rotor: usize, id: u8 },
    /// Motor `rotor` fell from starting to neither starting nor spinning.
    Dropped { rotor: usize, id: u8 },
    /// Motor `rotor` was still not spinning at the timeout.
    NotSpinning { rotor: usize, id: u8 },
    /// A stream still below 80 % of its rate at the timeout.
    Rate {
        stream: Stream,
        measured: f64,
        requested: f64,
    },
    /// The port went away.
    PortGone,
}

impl std::fmt::Display for StartFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Emergency { rotor, id } => {
                write!(f, "rotor {rotor} (motor {id}) raised emergency after its start")
            }
            Self::Dropped { rotor, id } => write!(
                f,
                "rotor {rotor} (motor {id}) stopped starting without spinning"
            ),
            Self::NotSpinning { rotor, id } => write!(
                f,
                "rotor {rotor} (motor {id}) was not spinning after {START_TIMEOUT_S} s"
            ),
            Self::Rate {
                stream,
                measured,
                requested,
            } => write!(
                f,
                "the {} stream measured {measured:.1} Hz, below 80 % of {requested} Hz, after {START_TIMEOUT_S} s",
                stream.as_str()
            ),
            Self::PortGone => write!(f, "the VTOL port went away"),
        }
    }
}

/// Where the start is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StartProgress {
    Running,
    Done,
    Failed(StartFailure),
}

/// The start step's state (LAAS's `mk_start_start`, `mk_start_monitor`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Starting {
    since: f64,
    /// Motors (by rotor) that have been seen starting, and that have been sent `g`.
    seen_starting: [bool; MAX_MOTORS],
    sent_g: [bool; MAX_MOTORS],
    last_g: [f64; MAX_MOTORS],
    /// Since when every watched stream has been at 80 % of its rate, once all motors spin.
    rates_ok_since: Option<f64>,
}

/// How long every watched stream must hold 80 % of its rate before the start is done [s]: the
/// airborne monitor's 0.2 s (`monitor::LOW_RATE_S`). LAAS's start takes a single reading; a
/// burst of frames delivered together after a stall of the machine pulls the running median
/// up for a moment, and a stream at 70 % of its rate was seen to pass on it.
pub const START_RATE_HOLD_S: f64 = super::monitor::LOW_RATE_S;

/// The ICRA-era board's second port (its motors and battery), with its own framing.
pub struct AuxPort<P: Port> {
    pub port: P,
    pub port_name: String,
    pub deframer: Deframer,
    buf: [u8; 512],
}

impl<P: Port> AuxPort<P> {
    pub fn new(port: P, port_name: &str) -> Self {
        Self {
            port,
            port_name: port_name.into(),
            deframer: Deframer::new(),
            buf: [0; 512],
        }
    }
}

/// The station's tk3 host on one port (two for the ICRA-era board).
pub struct Host<P: Port> {
    pub port: P,
    pub port_name: String,
    pub setup: Tk3Setup,
    pub identified: Identified,
    pub deframer: Deframer,
    /// The ICRA-era board's second port: `?`, `b` and `m` go there, `M` and `B` come from it.
    pub aux: Option<AuxPort<P>>,
    pub inbound: Inbound,
    epoch: Instant,
    buf: [u8; 512],
    wire: [u8; MAX_WIRE],
    starting: Option<Starting>,
    /// Texts the board sent, by kind, and the last one.
    pub texts: [u64; 3],
    pub last_text: [u8; 64],
    pub last_text_len: usize,
    /// Writes that failed.
    pub write_errors: u64,
}

impl<P: Port> Host<P> {
    /// Connects as LAAS's host does: flush, `?` up to 4 times 500 ms apart skipping other
    /// messages, the device matched against the table and `setup`, the periods sent (`b`, `m`,
    /// `i`, `c`), then the gravity check on the ground.
    pub fn connect(port: P, port_name: &str, setup: Tk3Setup) -> Result<Self, ConnectError> {
        Self::connect_with_aux(port, port_name, None, setup)
    }

    /// As [`Host::connect`], with the ICRA-era board's second port when `setup.icra`: each port
    /// identified as LAAS's 2016 host did (Release 1.5, `mk_connect`), the motor and battery
    /// periods sent to the second port and the IMU's to the main one (`mk_set_sensor_rate`).
    pub fn connect_with_aux(
        port: P,
        port_name: &str,
        aux: Option<(P, &str)>,
        setup: Tk3Setup,
    ) -> Result<Self, ConnectError> {
        line_budget(port_name, &setup)?;
        if setup.icra && aux.is_none() {
            return Err(ConnectError::NoAuxPort {
                port: port_name.into(),
            });
        }
        let identified = Identified {
            device: setup.device,
            revision: 0.0,
        };
        let mut h = Self::assume(port, port_name, setup, identified);
        h.port.clear_input();
        h.identified = h.handshake(false)?;
        h.check_identified(h.identified, &h.port_name)?;
        if let Some((p, name)) = aux.filter(|_| h.setup.icra) {
            h.aux = Some(AuxPort::new(p, name));
            if let Some(a) = h.aux.as_mut() {
                a.port.clear_input();
            }
            let second = h.handshake(true)?;
            h.check_identified(second, name)?;
        }
        h.send_periods();
        h.gravity_check()?;
        Ok(h)
    }

    /// The device the board named against the file's, and its revision against the minimum.
    fn check_identified(&self, id: Identified, port: &str) -> Result<(), ConnectError> {
        if id.device != self.setup.device {
            return Err(ConnectError::OtherDevice {
                port: port.into(),
                board: id.device,
                file: self.setup.device,
            });
        }
        if id.revision < self.setup.min_revision {
            return Err(ConnectError::Device {
                port: port.into(),
                error: IdentError::TooOld {
                    device: id.device,
                    revision: id.revision,
                    min: self.setup.min_revision,
                },
            });
        }
        Ok(())
    }

    /// A host over a board already identified as `identified`, with no handshake (tests of
    /// the steps after connect).
    pub fn assume(port: P, port_name: &str, setup: Tk3Setup, identified: Identified) -> Self {
        let inbound = Inbound::new(InboundConfig {
            device: identified.device.info(),
            motors: setup.words(),
            gyro: setup.gyro,
            acc: setup.acc,
            mag: setup.mag,
            rates: setup.rates,
        });
        Self {
            port,
            port_name: port_name.into(),
            identified,
            setup,
            deframer: Deframer::new(),
            aux: None,
            inbound,
            epoch: Instant::now(),
            buf: [0; 512],
            wire: [0; MAX_WIRE],
            starting: None,
            texts: [0; 3],
            last_text: [0; 64],
            last_text_len: 0,
            write_errors: 0,
        }
    }

    fn io_error(&self, reason: impl std::fmt::Display) -> ConnectError {
        ConnectError::Io {
            port: self.port_name.clone(),
            reason: reason.to_string(),
        }
    }

    /// Seconds since the host was made: the clock of every stamp.
    pub fn now(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// The instant of a stamp.
    pub fn instant(&self, stamp: f64) -> Instant {
        self.epoch + Duration::from_secs_f64(stamp.max(0.0))
    }

    /// Writes one message.
    pub fn send(&mut self, m: &Message) {
        let n = m.frame(&mut self.wire);
        if self.port.write_all(&self.wire[..n]).is_err() {
            self.write_errors += 1;
        }
    }

    /// Writes one message on the ICRA-era board's second port (on the main one without it).
    pub fn send_aux(&mut self, m: &Message) {
        let n = m.frame(&mut self.wire);
        let ok = match self.aux.as_mut() {
            Some(a) => a.port.write_all(&self.wire[..n]).is_ok(),
            None => self.port.write_all(&self.wire[..n]).is_ok(),
        };
        if !ok {
            self.write_errors += 1;
        }
    }

    /// `?` on the main port, or on the second one (`aux`), until the board answers.
    fn handshake(&mut self, aux: bool) -> Result<Identified, ConnectError> {
        let icra = self.setup.icra;
        for _ in 0..IDENTIFY_TRIES {
            if aux {
                self.send_aux(&Message::identify());
            } else {
                self.send(&Message::identify());
            }
            let asked = Instant::now();
            while asked.elapsed() < IDENTIFY_INTERVAL {
                let (port, deframer, buf, name) = match self.aux.as_mut() {
                    Some(a) if aux => (&mut a.port, &mut a.deframer, &mut a.buf, &a.port_name),
                    _ => (
                        &mut self.port,
                        &mut self.deframer,
                        &mut self.buf,
                        &self.port_name,
                    ),
                };
                let n = match port.read(buf) {
                    Ok(n) => n,
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
                    Err(e) => {
                        return Err(ConnectError::Io {
                            port: name.clone(),
                            reason: e.to_string(),
                        })
                    }
                };
                for &b in &buf[..n] {
                    // Anything else is skipped: a board may still stream from an earlier
                    // connection.
                    if let Some(Framed::Message(m)) = deframer.push(b) {
                        if m[0] == b'?' {
                            let end = m.iter().position(|&c| c == 0).unwrap_or(m.len());
                            return identify(&m[1..end], icra).map_err(|error| {
                                ConnectError::Device {
                                    port: name.clone(),
                                    error,
                                }
                            });
                        }
                    }
                }
                if n == 0 {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        }
        Err(ConnectError::NoAnswer {
            port: self.port_name.clone(),
            baud: self.setup.baud,
        })
    }

    /// Sends the periods, as `mk_set_sensor_rate`: `b`, `m`, `i`, `c`; the ICRA-era board's
    /// `b` and `m` on its second port.
    pub fn send_periods(&mut self) {
        let p = |hz: f64| super::codec::period_us(hz);
        let r = self.setup.rates;
        for s in [Stream::Battery, Stream::Motor, Stream::Imu, Stream::Mag] {
            let m = Message::period(s, p(r[s.index()]));
            if matches!(s, Stream::Battery | Stream::Motor) {
                self.send_aux(&m);
            } else {
                self.send(&m);
            }
        }
        self.inbound.set_rates(r);
    }

    /// Reads what has arrived (on both ports of the ICRA-era board) and hands each reading to
    /// `f`. `Err` when a port is gone.
    pub fn poll(
        &mut self,
        mut f: impl FnMut(&Reading<'_>, &Inbound, f64),
    ) -> Result<usize, PortGone> {
        let mut total = self.absorb(false, &mut f)?;
        if self.aux.is_some() {
            total += self.absorb(true, &mut f)?;
        }
        self.inbound.check_rates(self.now());
        Ok(total)
    }

    /// One read of the main port, or of the second one (`aux`), through its own framing.
    fn absorb(
        &mut self,
        aux: bool,
        f: &mut impl FnMut(&Reading<'_>, &Inbound, f64),
    ) -> Result<usize, PortGone> {
        let (port, deframer, buf) = match self.aux.as_mut() {
            Some(a) if aux => (&mut a.port, &mut a.deframer, &mut a.buf),
            _ => (&mut self.port, &mut self.deframer, &mut self.buf),
        };
        let n = match port.read(buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => return Err(PortGone),
        };
        // The bytes' arrival: when the read returned them, as LAAS's host stamps a message
        // when it completes (before the read, a frame that came during the wait was stamped
        // up to the read's timeout early).
        let now = self.epoch.elapsed().as_secs_f64();
        for &b in &buf[..n] {
            match deframer.push(b) {
                Some(Framed::Message(m)) => {
                    if let Some(r) = self.inbound.receive(m, now) {
                        f(&r, &self.inbound, now);
                    }
                }
                Some(Framed::Text(kind, t)) => {
                    let i = match kind {
                        TextKind::Info => 0,
                        TextKind::Warning => 1,
                        TextKind::Error => 2,
                    };
                    self.texts[i] += 1;
                    let l = t.len().min(self.last_text.len());
                    self.last_text[..l].copy_from_slice(&t[..l]);
                    self.last_text_len = l;
                }
                None => {}
            }
        }
        Ok(n)
    }

    fn gravity_check(&mut self) -> Result<(), ConnectError> {
        if self.setup.device.info().acc_scale.is_none() || self.setup.rates[0] <= 0.0 {
            return Ok(());
        }
        let t0 = Instant::now();
        let mut first: Option<f64> = None;
        let (mut sum, mut count) = ([0.0; 3], 0usize);
        while t0.elapsed().as_secs_f64() < GRAVITY_WAIT_S {
            let r = self.poll(|r, _, now| {
                if let Reading::Imu { acc, .. } = r {
                    if first.is_none() {
                        first = Some(now);
                    }
                    for (s, a) in sum.iter_mut().zip(acc) {
                        *s += a;
                    }
                    count += 1;
                }
            });
            if r.is_err() {
                return Err(self.io_error("the port went away during the gravity check"));
            }
            if first.is_some_and(|f| self.now() - f >= GRAVITY_WINDOW_S) && count >= 10 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if count == 0 {
            return Err(ConnectError::NoImu {
                port: self.port_name.clone(),
            });
        }
        let a = sum.map(|s| s / count as f64);
        let off = ((a[0]).powi(2) + (a[1]).powi(2) + (a[2] + GRAVITY).powi(2)).sqrt();
        if off > GRAVITY_TOLERANCE * GRAVITY {
            return Err(ConnectError::Gravity {
                port: self.port_name.clone(),
                measured: a[2],
                norm: (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt(),
            });
        }
        Ok(())
    }

    /// Rotor `k`'s motor, as the board last reported it.
    pub fn motor(&self, k: usize) -> &super::inbound::MotorReading {
        let id = self.setup.ids[k].max(1) as usize;
        &self.inbound.motors[(id - 1).min(MAX_MOTORS - 1)]
    }

    /// Begins the start: `g<id>` to each motor not in emergency (one in emergency is waited
    /// out, with `g` re-sent).
    pub fn begin_start(&mut self) {
        let now = self.now();
        let mut st = Starting {
            since: now,
            seen_starting: [false; MAX_MOTORS],
            sent_g: [false; MAX_MOTORS],
            last_g: [f64::NEG_INFINITY; MAX_MOTORS],
            rates_ok_since: None,
        };
        for k in 0..self.setup.rotors {
            let id = self.setup.ids[k];
            self.send(&Message::start(Some(id)));
            st.last_g[k] = now;
            st.sent_g[k] = !self.motor(k).emergency;
        }
        self.starting = Some(st);
    }

    /// One turn of the start (LAAS's `mk_start_monitor`), after [`Host::poll`].
    pub fn start_step(&mut self) -> StartProgress {
        let Some(mut st) = self.starting else {
            return StartProgress::Done;
        };
        let now = self.now();
        let timed_out = now - st.since >= START_TIMEOUT_S;
        let mut complete = true;
        for k in 0..self.setup.rotors {
            let m = *self.motor(k);
            let id = self.setup.ids[k];
            if m.starting {
                st.seen_starting[k] = true;
            }
            if m.spinning {
                continue;
            }
            if st.sent_g[k] && (m.emergency || (st.seen_starting[k] && !m.starting)) {
                self.send(&Message::stop(None));
                self.starting = None;
                let rotor = k + 1;
                return StartProgress::Failed(if m.emergency {
                    StartFailure::Emergency { rotor, id }
                } else {
                    StartFailure::Dropped { rotor, id }
                });
            }
            if !m.starting && now - st.last_g[k] >= START_RESEND_S {
                self.send(&Message::start(Some(id)));
                st.last_g[k] = now;
                if !m.emergency {
                    st.sent_g[k] = true;
                }
            }
            complete = false;
            if timed_out {
                self.send(&Message::stop(None));
                self.starting = None;
                return StartProgress::Failed(StartFailure::NotSpinning { rotor: k + 1, id });
            }
        }
        if !complete {
            self.starting = Some(st);
            return StartProgress::Running;
        }
        if let Some(s) = self.inbound.slow_stream() {
            st.rates_ok_since = None;
            self.starting = Some(st);
            if timed_out {
                self.send(&Message::stop(None));
                self.starting = None;
                let r = self.inbound.rates[s.index()];
                return StartProgress::Failed(StartFailure::Rate {
                    stream: s,
                    measured: r.measured,
                    requested: r.requested,
                });
            }
            return StartProgress::Running;
        }
        let since = *st.rates_ok_since.get_or_insert(now);
        self.starting = Some(st);
        if now - since < START_RATE_HOLD_S {
            return StartProgress::Running;
        }
        self.starting = None;
        StartProgress::Done
    }

    /// `w` for the rotors' speeds [Hz, magnitudes in rotor order]: each word signed by its
    /// rotor's direction, in id order; ids no rotor uses get the slowest word.
    pub fn velocity(&mut self, hz: &[f64]) {
        let n = self.setup.words();
        let mut v = [0.0f64; MAX_MOTORS];
        for k in 0..self.setup.rotors {
            let id = self.setup.ids[k] as usize;
            if (1..=n).contains(&id) {
                v[id - 1] = hz.get(k).copied().unwrap_or(0.0).abs() * self.setup.sign[k];
            }
        }
        if let Some(m) = Message::velocity(&v[..n]) {
            self.send(&m);
        }
    }

    /// `w` with the slowest word in every slot (LAAS sends 8), then `x`.
    pub fn begin_stop(&mut self) {
        if let Some(m) = Message::words(b'w', &[SLOWEST_WORD; MAX_MOTORS]) {
            self.send(&m);
        }
        self.send(&Message::stop(None));
        self.starting = None;
    }

    /// Whether any rotor's motor still spins.
    pub fn any_spinning(&self) -> bool {
        (0..self.setup.rotors).any(|k| self.motor(k).spinning)
    }
}

/// Where the VTOL link's motors are (the I/O thread's start, servo and stop steps).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum MotorsState {
    /// Not started (or stopped).
    #[default]
    Idle,
    Starting,
    /// Every motor spins: the spin-up ramp to ground idle (`[vtol] ramp_s`).
    Ramping,
    /// Started and ramped: `w` follows the loop's commands (ground idle until it arms).
    Running,
    /// The slowest speed, `x`, and waiting until no motor spins.
    Stopping,
    Failed(StartFailure),
}

/// What the VTOL link measures, for the link's measurement slot (fixed-size): the board, the
/// streams' requested and measured rates, each rotor's motor flags, lost and duplicate counts
/// and drops by cause. What to do about them is the flight's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tk3Status {
    pub device: Device,
    pub revision: f64,
    /// By [`Stream::index`].
    pub rates: [super::sync::StreamRate; 4],
    /// By rotor (not by motor id).
    pub motors: [super::inbound::MotorReading; MAX_MOTORS],
    pub frames: super::codec::FrameCounters,
    pub counts: super::inbound::InboundCounts,
    /// Texts the board sent: info, warning, error.
    pub texts: [u64; 3],
    pub state: MotorsState,
    /// Ticks whose speeds were not all finite: the last speeds were held.
    pub nonfinite_commands: u64,
}

impl Default for Tk3Status {
    fn default() -> Self {
        Self {
            device: Device::Mkfl,
            revision: 0.0,
            rates: [super::sync::StreamRate::default(); 4],
            motors: [super::inbound::MotorReading::default(); MAX_MOTORS],
            frames: Default::default(),
            counts: Default::default(),
            texts: [0; 3],
            state: MotorsState::Idle,
            nonfinite_commands: 0,
        }
    }
}

impl<P: Port> Host<P> {
    /// The status as of now.
    pub fn status(&self, state: MotorsState, nonfinite_commands: u64) -> Tk3Status {
        let mut motors = [super::inbound::MotorReading::default(); MAX_MOTORS];
        for (k, m) in motors.iter_mut().enumerate().take(self.setup.rotors) {
            *m = *self.motor(k);
        }
        Tk3Status {
            device: self.identified.device,
            revision: self.identified.revision,
            rates: self.inbound.rates,
            motors,
            frames: self.deframer.counters,
            counts: self.inbound.counts,
            texts: self.texts,
            state,
            nonfinite_commands,
        }
    }
}
