//! The HIL's VTOL terminal: a tk3 board (tk3-mikrokopter's flight board, flymu or chimera),
//! and nothing else, on the station's own codec ([`crate::link::tk3`]).
//!
//! It answers `?` as its device, streams `I` (and `C` when asked), one `M` per motor and `B` at
//! the requested periods with sequence numbers, and runs one ESC per motor:
//! - `g<id>` starts a motor: an open-loop spin-up, spinning [`SPIN_UP_S`] later;
//! - a spinning motor follows the `w` words (the simulator's rotor time constant does the rest);
//! - after [`WATCHDOG_S`] without `w` it falls back to the slowest word and keeps spinning, as
//!   the real ESC does (its `settings.wdog`);
//! - `x` and `x<id>` stop; `~` is accepted; what it refuses it says in an `N`/`A`/`E` text.
//!
//! Pure: bytes and time in, bytes out; the HIL's thread owns the port and the simulator.

use crate::link::tk3::codec::{
    motor_state, parse_host, BatteryRaw, Deframer, DropCause, Framed, HostMsg, ImuRaw, MagRaw,
    Message, MotorRaw, Stream, TextKind, MAX_MOTORS, MAX_WIRE, SLOWEST_WORD,
};
use crate::link::tk3::device::Device;

/// The board's own watchdog [s]: without a velocity command for this long, each spinning ESC
/// falls back to the slowest word (32767, about 15.26 Hz) and keeps spinning. A firmware setting
/// (`settings.wdog`) on the real board; the HIL and the simulated link share one value.
pub const WATCHDOG_S: f64 = crate::link::sim::VTOL_WATCHDOG;
/// An ESC's open-loop spin-up: from `g` to spinning [s].
pub const SPIN_UP_S: f64 = 0.5;
/// A motor that fails (`--fail-motor`) raises its emergency this long after its `g` [s].
pub const FAIL_AFTER_S: f64 = 0.2;
/// Shortest stream period the board accepts [µs]: 2 kHz.
pub const MIN_PERIOD_US: u32 = 500;
/// A stream late by more than this many periods starts over instead of catching up.
pub const MAX_CATCH_UP: u32 = 8;

/// How the board answers `?`, and at which IMU scales it streams.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardIdentity {
    pub device: Device,
    /// The `?` reply after its `?`.
    pub ident: String,
    /// The ICRA-era mkfl 1.7: no `q`, and the motors and the battery on a second port.
    pub icra: bool,
}

impl BoardIdentity {
    /// `--vtol-device`: `mkfl`, `flymu`, `chimera` or `mkfl1.7`.
    pub fn from_name(name: &str) -> Option<Self> {
        let (device, ident, icra) = match name {
            "mkfl" => (Device::Mkfl, "mkfl1.8", false),
            "flymu" => (Device::Flymu, "flymu1.8", false),
            "chimera" => (Device::Chimera, "chimera1.1", false),
            "mkfl1.7" => (Device::Mkfl, "mkfl1.7", true),
            _ => return None,
        };
        Some(Self {
            device,
            ident: ident.into(),
            icra,
        })
    }
}

/// The board's faults, for tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BoardFaults {
    /// This motor (1-based) raises emergency after its `g`; 0: none.
    pub fail_motor: usize,
    /// The IMU streams at this multiple of the requested rate (1: as asked).
    pub imu_rate_factor: f64,
    /// This motor (1-based) reports its speed with the wrong sign (wired backwards); 0: none.
    pub reversed_motor: usize,
    /// The IMU stream stops this long [s] after every motor spins (the station's spin-up ramp
    /// is the first `[vtol] ramp_s` of it); `None`: never.
    pub imu_stop_after_spin: Option<f64>,
}

/// What the simulated vehicle's sensors read this instant, in the board's axes (F0 here).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BoardSensors {
    /// Body rates [rad/s].
    pub gyro: [f64; 3],
    /// Specific force [m/s²].
    pub acc: [f64; 3],
    /// Magnetic field [T].
    pub mag: [f64; 3],
    /// Each rotor's measured speed magnitude [Hz].
    pub rotor_hz: [f64; MAX_MOTORS],
    /// Battery voltage [V].
    pub battery_v: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Esc {
    Off,
    /// Open-loop spin-up since that time [s].
    Starting(f64),
    Spinning,
    /// Stopped by a fault; cleared by `x`.
    Emergency,
}

#[derive(Debug, Clone, Copy)]
struct Motor {
    esc: Esc,
    /// The last velocity word obeyed.
    word: i16,
    /// The direction it turns: +1 or −1.
    direction: f64,
    /// When its `g` came [s] (for the failing motor).
    started_at: f64,
    seq: u8,
}

impl Motor {
    fn off() -> Self {
        Self {
            esc: Esc::Off,
            word: SLOWEST_WORD,
            direction: 1.0,
            started_at: 0.0,
            seq: 0,
        }
    }
}

/// The ports' outputs: the main one, and the ICRA-era board's second (motors, battery).
pub struct BoardOutput {
    pub main: Vec<u8>,
    pub aux: Vec<u8>,
}

/// Counters of what the board received.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BoardCounts {
    pub messages: u64,
    pub refused: u64,
}

/// One emulated tk3 board.
pub struct Tk3Board {
    pub identity: BoardIdentity,
    pub faults: BoardFaults,
    motors: usize,
    deframer: Deframer,
    /// The ICRA-era board's second port's framing.
    aux_deframer: Deframer,
    /// Whether the message being handled came on the second port (its answers go back there).
    on_aux: bool,
    esc: [Motor; MAX_MOTORS],
    period_us: [u32; 4],
    next_due: [f64; 4],
    seq: [u8; 4],
    last_w: f64,
    /// Whether any `w` has come since the last watchdog fall-back.
    fresh_w: bool,
    /// Since when every motor spins [s].
    all_spinning_since: Option<f64>,
    pub out: BoardOutput,
    pub counts: BoardCounts,
    wire: [u8; MAX_WIRE],
}

impl Tk3Board {
    /// A board driving `motors` ESCs (ids 1..=motors, at most [`MAX_MOTORS`]).
    pub fn new(identity: BoardIdentity, motors: usize, faults: BoardFaults) -> Self {
        Self {
            identity,
            faults,
            motors: motors.min(MAX_MOTORS),
            deframer: Deframer::new(),
            aux_deframer: Deframer::new(),
            on_aux: false,
            esc: [Motor::off(); MAX_MOTORS],
            period_us: [0; 4],
            next_due: [0.0; 4],
            seq: [0; 4],
            last_w: f64::NEG_INFINITY,
            fresh_w: false,
            all_spinning_since: None,
            out: BoardOutput {
                main: Vec::with_capacity(4096),
                aux: Vec::with_capacity(4096),
            },
            counts: BoardCounts::default(),
            wire: [0; MAX_WIRE],
        }
    }

    fn send(&mut self, m: &Message, aux: bool) {
        let n = m.frame(&mut self.wire);
        let to = if aux && self.identity.icra {
            &mut self.out.aux
        } else {
            &mut self.out.main
        };
        to.extend_from_slice(&self.wire[..n]);
    }

    fn text(&mut self, kind: TextKind, text: &str) {
        self.counts.refused += u64::from(kind != TextKind::Info);
        let aux = self.on_aux;
        self.send(&Message::text(kind, text.as_bytes()), aux);
    }

    /// Bytes from the host's main port at `now` [s].
    pub fn receive(&mut self, bytes: &[u8], now: f64) {
        self.receive_on(bytes, now, false);
    }

    /// Bytes from the host on the ICRA-era board's second port at `now` [s]: it answers `?`
    /// and takes the motor and battery periods, as LAAS's 2016 host sends them there
    /// (`mk_set_sensor_rate`, Release 1.5). A board with one port ignores them.
    pub fn receive_aux(&mut self, bytes: &[u8], now: f64) {
        if self.identity.icra {
            self.receive_on(bytes, now, true);
        }
    }

    fn receive_on(&mut self, bytes: &[u8], now: f64, aux: bool) {
        for &b in bytes {
            let mut msg = [0u8; crate::link::tk3::codec::MAX_MESSAGE];
            let framer = if aux {
                &mut self.aux_deframer
            } else {
                &mut self.deframer
            };
            let len = match framer.push(b) {
                Some(Framed::Message(m)) => {
                    msg[..m.len()].copy_from_slice(m);
                    m.len()
                }
                // A host sends no texts; ignore them as the framing does.
                _ => continue,
            };
            self.counts.messages += 1;
            self.on_aux = aux;
            self.handle(&msg[..len], now);
            self.on_aux = false;
        }
    }

    fn motor_index(&mut self, id: u8) -> Option<usize> {
        let k = id as usize;
        if k == 0 || k > self.motors {
            let mut s = [0u8; 32];
            let t = fmt_into(&mut s, format_args!("no motor {id}"));
            self.text(TextKind::Error, t);
            return None;
        }
        Some(k - 1)
    }

    fn handle(&mut self, msg: &[u8], now: f64) {
        let m = match parse_host(msg) {
            Ok(m) => m,
            Err(c) => {
                let mut s = [0u8; 48];
                let t = fmt_into(
                    &mut s,
                    format_args!(
                        "{} message `{}'",
                        match c {
                            DropCause::UnknownType => "unknown",
                            DropCause::WrongLength => "bad length for",
                        },
                        msg[0] as char
                    ),
                );
                self.text(TextKind::Error, t);
                return;
            }
        };
        // The ICRA-era board's ports split the work: the second one identifies itself and takes
        // the motor and battery periods, nothing else; the main one takes everything else.
        if self.identity.icra {
            let motors_or_battery =
                matches!(m, HostMsg::Period(Stream::Motor | Stream::Battery, _));
            let here = matches!(m, HostMsg::Identify) || motors_or_battery == self.on_aux;
            if !here {
                self.text(
                    TextKind::Error,
                    if self.on_aux {
                        "this port streams motors and battery only"
                    } else {
                        "motors and battery are on the second port"
                    },
                );
                return;
            }
        }
        match m {
            HostMsg::Identify => {
                let ident = Message::ident(self.identity.ident.as_bytes());
                let aux = self.on_aux;
                self.send(&ident, aux);
            }
            HostMsg::Velocity(w) => {
                self.last_w = now;
                self.fresh_w = true;
                // LAAS's stop sends 8 words whatever the motor count: the extra ones are for
                // no motor.
                for (k, word) in w.iter().take(self.motors).enumerate() {
                    let e = &mut self.esc[k];
                    e.word = word;
                    // The direction follows the word's sign (on a real ESC a change is a
                    // manoeuvre: it brakes, then restarts the other way).
                    if word != 0 {
                        e.direction = if word < 0 { -1.0 } else { 1.0 };
                    }
                }
            }
            HostMsg::Throttle(_) => {
                if self.identity.icra {
                    self.text(TextKind::Error, "unknown message `q'");
                } else {
                    self.text(TextKind::Warning, "open-loop throttle not emulated");
                }
            }
            HostMsg::Start(id) => {
                let range = match id {
                    Some(id) => match self.motor_index(id) {
                        Some(k) => k..k + 1,
                        None => return,
                    },
                    None => 0..self.motors,
                };
                for k in range {
                    let e = &mut self.esc[k];
                    match e.esc {
                        Esc::Off => {
                            e.esc = Esc::Starting(now);
                            e.started_at = now;
                            e.word = SLOWEST_WORD * if e.direction < 0.0 { -1 } else { 1 };
                        }
                        Esc::Emergency => {
                            self.text(TextKind::Warning, "motor in emergency: send x first");
                        }
                        Esc::Starting(_) | Esc::Spinning => {}
                    }
                }
                // The watchdog counts from the start too.
                self.last_w = now;
            }
            HostMsg::Stop(id) => {
                let range = match id {
                    Some(id) => match self.motor_index(id) {
                        Some(k) => k..k + 1,
                        None => return,
                    },
                    None => 0..self.motors,
                };
                for k in range {
                    let e = &mut self.esc[k];
                    e.esc = Esc::Off;
                    e.word = SLOWEST_WORD;
                    e.direction = 1.0;
                }
            }
            HostMsg::Period(s, us) => {
                if us != 0 && us < MIN_PERIOD_US {
                    self.text(TextKind::Error, "period below 500 us (2 kHz)");
                    return;
                }
                let i = s.index();
                self.period_us[i] = us;
                self.next_due[i] = now;
            }
            HostMsg::Beep(_) => {}
            HostMsg::EscPid { .. } => {
                self.text(TextKind::Error, "ESC PID: teensy only");
            }
        }
    }

    /// The ESCs' state machines at `now` [s]: spin-up, the failing motor, the watchdog.
    pub fn update(&mut self, now: f64) {
        let watchdog = now - self.last_w > WATCHDOG_S;
        for k in 0..self.motors {
            let fail = self.faults.fail_motor == k + 1;
            let e = &mut self.esc[k];
            match e.esc {
                Esc::Starting(t) if fail && now - t >= FAIL_AFTER_S => e.esc = Esc::Emergency,
                Esc::Starting(t) if now - t >= SPIN_UP_S => e.esc = Esc::Spinning,
                _ => {}
            }
            if watchdog && e.esc == Esc::Spinning {
                // Keeps spinning, slowest, in its direction.
                e.word = if e.direction < 0.0 {
                    -SLOWEST_WORD
                } else {
                    SLOWEST_WORD
                };
            }
        }
        if watchdog && self.fresh_w {
            self.fresh_w = false;
            self.text(TextKind::Warning, "no velocity command: slowest speed");
        }
        let all = self.motors > 0
            && self.esc[..self.motors]
                .iter()
                .all(|m| m.esc == Esc::Spinning);
        self.all_spinning_since = match (all, self.all_spinning_since) {
            (true, None) => Some(now),
            (true, since) => since,
            (false, _) => None,
        };
    }

    /// Whether the IMU has stopped by [`BoardFaults::imu_stop_after_spin`].
    fn imu_stopped(&self, now: f64) -> bool {
        match (self.faults.imu_stop_after_spin, self.all_spinning_since) {
            (Some(after), Some(since)) => now >= since + after,
            _ => false,
        }
    }

    /// What motor `k` (0-based) asks of the rotor [Hz, magnitude]: the open-loop spin-up
    /// ramps to the slowest speed, then the word's speed; 0 when stopped.
    pub fn rotor_target_hz(&self, k: usize, now: f64) -> f64 {
        let Some(e) = self.esc.get(k) else {
            return 0.0;
        };
        let slowest = 500_000.0 / SLOWEST_WORD as f64;
        match e.esc {
            Esc::Off | Esc::Emergency => 0.0,
            Esc::Starting(t) => slowest * ((now - t) / SPIN_UP_S).clamp(0.0, 1.0),
            Esc::Spinning => {
                if e.word == 0 {
                    // Word 0 is an infinite speed: the ESC's top.
                    f64::INFINITY
                } else {
                    (500_000.0 / e.word as f64).abs()
                }
            }
        }
    }

    /// Streams what is due at `now` [s] from `sensors` into [`Tk3Board::out`].
    pub fn stream(&mut self, now: f64, sensors: &BoardSensors) {
        for s in Stream::ALL {
            let i = s.index();
            let p = self.period_us[i];
            if p == 0 {
                continue;
            }
            if s == Stream::Imu && self.imu_stopped(now) {
                continue;
            }
            let mut period = p as f64 * 1e-6;
            if s == Stream::Imu && self.faults.imu_rate_factor > 0.0 {
                period /= self.faults.imu_rate_factor;
            }
            // Every due instant gets its sample, so that a late tick (a loaded machine) keeps
            // the rate; more than MAX_CATCH_UP periods behind starts over from now.
            if now - self.next_due[i] > MAX_CATCH_UP as f64 * period {
                self.next_due[i] = now;
            }
            while now + 1e-9 >= self.next_due[i] {
                self.next_due[i] += period;
                self.emit(s, sensors);
            }
        }
    }

    /// One sample of stream `s`.
    fn emit(&mut self, s: Stream, sensors: &BoardSensors) {
        let scales = self.identity.device.info();
        let i = s.index();
        let seq = self.seq[i];
        self.seq[i] = seq.wrapping_add(1);
        match s {
            Stream::Imu => {
                let (Some(gs), Some(as_)) = (scales.gyro_scale, scales.acc_scale) else {
                    return;
                };
                let m = Message::imu(&ImuRaw {
                    seq,
                    acc: raw3(&sensors.acc, as_),
                    gyro: raw3(&sensors.gyro, gs),
                });
                self.send(&m, false);
            }
            Stream::Mag => {
                let Some(ms) = scales.mag_scale else {
                    return;
                };
                let m = Message::mag(&MagRaw {
                    seq,
                    mag: raw3(&sensors.mag, ms),
                });
                self.send(&m, false);
            }
            Stream::Motor => {
                for k in 0..self.motors {
                    let m = self.motor_report(k, sensors.rotor_hz[k]);
                    self.send(&m, true);
                }
            }
            Stream::Battery => {
                let mv = (sensors.battery_v * 1e3).round().clamp(0.0, 65535.0) as u16;
                let m = Message::battery(&BatteryRaw {
                    seq,
                    voltage_mv: mv,
                });
                self.send(&m, true);
            }
        }
    }

    fn motor_report(&mut self, k: usize, hz: f64) -> Message {
        let e = &mut self.esc[k];
        let seq = e.seq;
        e.seq = e.seq.wrapping_add(1);
        let mut state = (k as u8 + 1) & motor_state::ID_MASK;
        match e.esc {
            Esc::Off => {}
            Esc::Starting(_) => state |= motor_state::STARTING,
            Esc::Spinning => state |= motor_state::SPINNING,
            Esc::Emergency => state |= motor_state::EMERGENCY,
        }
        let mut dir = e.direction;
        if self.faults.reversed_motor == k + 1 {
            dir = -dir;
        }
        // The measured half-period [µs]; a stopped rotor reads the slowest.
        let period = if hz > MIN_REPORT_HZ {
            (500_000.0 / hz).min(SLOWEST_WORD as f64)
        } else {
            SLOWEST_WORD as f64
        };
        let throttle = match e.esc {
            Esc::Spinning | Esc::Starting(_) => (hz / 110.0 * 1023.0).clamp(0.0, 1023.0),
            _ => 0.0,
        };
        Message::motor(&MotorRaw {
            seq,
            state,
            period: (dir * period) as i16,
            throttle: throttle as i16,
            current_ma: (throttle * 10.0) as u16,
        })
    }

    /// Whether motor `k` (0-based) spins (for the HIL's report).
    pub fn spinning(&self, k: usize) -> bool {
        self.esc.get(k).is_some_and(|e| e.esc == Esc::Spinning)
    }
}

/// Below this speed a rotor reads as stopped [Hz].
pub const MIN_REPORT_HZ: f64 = 1.0;

fn raw3(v: &[f64; 3], scale: f64) -> [i16; 3] {
    let r = |x: f64| (x / scale).round().clamp(-32768.0, 32767.0) as i16;
    [r(v[0]), r(v[1]), r(v[2])]
}

/// Formats into a stack buffer (no allocation); cut at its size.
fn fmt_into<'a>(buf: &'a mut [u8], args: std::fmt::Arguments) -> &'a str {
    struct W<'b> {
        buf: &'b mut [u8],
        n: usize,
    }
    impl std::fmt::Write for W<'_> {
        fn write_str(&mut self, s: &str) -> std::fmt::Result {
            for &b in s.as_bytes() {
                if self.n < self.buf.len() {
                    self.buf[self.n] = b;
                    self.n += 1;
                }
            }
            Ok(())
        }
    }
    let mut w = W { buf, n: 0 };
    let _ = std::fmt::write(&mut w, args);
    let n = w.n;
    std::str::from_utf8(&w.buf[..n]).unwrap_or("")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::tk3::codec::{frame, parse_board, BoardMsg};

    fn send(b: &mut Tk3Board, m: &Message, now: f64) {
        let mut w = [0u8; MAX_WIRE];
        let n = frame(m.as_bytes(), &mut w).unwrap();
        b.receive(&w[..n], now);
    }

    fn messages(bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut d = Deframer::new();
        let mut v = Vec::new();
        for &x in bytes {
            if let Some(Framed::Message(m)) = d.push(x) {
                v.push(m.to_vec());
            }
        }
        assert_eq!(d.counters.outside, 0);
        v
    }

    fn board(name: &str) -> Tk3Board {
        Tk3Board::new(
            BoardIdentity::from_name(name).unwrap(),
            4,
            BoardFaults {
                imu_rate_factor: 1.0,
                ..Default::default()
            },
        )
    }

    #[test]
    fn it_answers_as_its_device() {
        for (name, reply) in [
            ("mkfl", &b"?mkfl1.8"[..]),
            ("flymu", b"?flymu1.8"),
            ("chimera", b"?chimera1.1"),
            ("mkfl1.7", b"?mkfl1.7"),
        ] {
            let mut b = board(name);
            send(&mut b, &Message::identify(), 0.0);
            assert_eq!(messages(&b.out.main), vec![reply.to_vec()]);
        }
    }

    #[test]
    fn streams_at_the_requested_periods_with_sequence_numbers() {
        let mut b = board("mkfl");
        send(&mut b, &Message::period(Stream::Imu, 1000), 0.0);
        send(&mut b, &Message::period(Stream::Motor, 10_000), 0.0);
        send(&mut b, &Message::period(Stream::Battery, 1_000_000), 0.0);
        let s = BoardSensors {
            acc: [0.0, 0.0, -9.81],
            battery_v: 15.2,
            ..Default::default()
        };
        for k in 0..=4000 {
            let t = k as f64 * 2.5e-4;
            b.update(t);
            b.stream(t, &s);
        }
        let ms = messages(&b.out.main);
        let imu: Vec<_> = ms.iter().filter(|m| m[0] == b'I').collect();
        let mot: Vec<_> = ms.iter().filter(|m| m[0] == b'M').collect();
        let bat: Vec<_> = ms.iter().filter(|m| m[0] == b'B').collect();
        assert!((1000..=1001).contains(&imu.len()), "{}", imu.len());
        assert_eq!(mot.len(), 4 * 101);
        assert_eq!(bat.len(), 2);
        for (k, m) in imu.iter().enumerate() {
            match parse_board(m) {
                Ok(BoardMsg::Imu(s)) => {
                    assert_eq!(s.seq, k as u8);
                    assert_eq!(s.acc, [0, 0, -9810]);
                }
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn a_motor_starts_on_its_g_follows_w_and_falls_back_to_the_slowest() {
        let mut b = board("mkfl");
        send(&mut b, &Message::start(Some(2)), 0.0);
        b.update(0.1);
        assert!(b.rotor_target_hz(1, 0.1) > 0.0 && !b.spinning(1));
        assert_eq!(b.rotor_target_hz(0, 0.1), 0.0);
        b.update(0.6);
        assert!(b.spinning(1));
        send(
            &mut b,
            &Message::velocity(&[60.0, 60.0, 60.0, 60.0]).unwrap(),
            0.6,
        );
        b.update(0.7);
        assert!((b.rotor_target_hz(1, 0.7) - 60.0).abs() < 0.01);
        b.update(1.3);
        assert!((b.rotor_target_hz(1, 1.3) - 15.26).abs() < 0.01);
        assert!(b.spinning(1));
        send(&mut b, &Message::stop(None), 1.4);
        assert_eq!(b.rotor_target_hz(1, 1.4), 0.0);
        // No motor 9: an error text, nothing else.
        b.out.main.clear();
        send(&mut b, &Message::start(Some(9)), 1.5);
        let mut d = Deframer::new();
        let texts: Vec<_> = b
            .out
            .main
            .iter()
            .filter_map(|&x| match d.push(x) {
                Some(Framed::Text(k, t)) => Some((k, t.to_vec())),
                _ => None,
            })
            .collect();
        assert_eq!(texts, vec![(TextKind::Error, b"no motor 9".to_vec())]);
    }

    #[test]
    fn the_failing_motor_raises_emergency_after_its_g() {
        let mut b = board("mkfl");
        b.faults.fail_motor = 3;
        send(&mut b, &Message::start(Some(3)), 0.0);
        send(&mut b, &Message::period(Stream::Motor, 10_000), 0.0);
        b.update(0.3);
        b.stream(0.3, &BoardSensors::default());
        let ms = messages(&b.out.main);
        let m3 = ms
            .iter()
            .filter_map(|m| match parse_board(m) {
                Ok(BoardMsg::Motor(r)) if r.id() == 3 => Some(r),
                _ => None,
            })
            .next()
            .unwrap();
        assert!(m3.emergency() && !m3.spinning());
    }

    /// The ICRA-era board, as LAAS's 2016 host talks to it: `?` answered on each port, the
    /// motor and battery periods taken on the second one only, the IMU's on the main one only,
    /// each stream on its own port, and no `q`.
    #[test]
    fn the_icra_board_puts_motors_and_battery_on_its_second_port_and_refuses_q() {
        let mut b = board("mkfl1.7");
        let aux = |b: &mut Tk3Board, m: &Message| {
            let mut w = [0u8; MAX_WIRE];
            let n = frame(m.as_bytes(), &mut w).unwrap();
            b.receive_aux(&w[..n], 0.0);
        };
        aux(&mut b, &Message::identify());
        send(&mut b, &Message::identify(), 0.0);
        assert_eq!(messages(&b.out.aux), vec![b"?mkfl1.7".to_vec()]);
        assert_eq!(messages(&b.out.main), vec![b"?mkfl1.7".to_vec()]);
        b.out.main.clear();
        b.out.aux.clear();
        // On the wrong port each period is refused, on its own port's line.
        send(&mut b, &Message::period(Stream::Motor, 10_000), 0.0);
        aux(&mut b, &Message::period(Stream::Imu, 1000));
        assert_eq!(b.counts.refused, 2);
        assert!(messages(&b.out.main).iter().all(|m| m[0] == b'E'));
        assert!(messages(&b.out.aux).iter().all(|m| m[0] == b'E'));
        b.out.main.clear();
        b.out.aux.clear();
        aux(&mut b, &Message::period(Stream::Motor, 10_000));
        send(&mut b, &Message::period(Stream::Imu, 1000), 0.0);
        b.stream(0.0, &BoardSensors::default());
        assert!(messages(&b.out.main).iter().all(|m| m[0] == b'I'));
        assert_eq!(messages(&b.out.aux).len(), 4);
        send(&mut b, &Message::words(b'q', &[0; 4]).unwrap(), 0.0);
        assert_eq!(b.counts.refused, 3);
    }
}
