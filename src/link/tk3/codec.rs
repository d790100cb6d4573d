//! tk3's two layers, as LAAS's host has them (CONVENTIONS §6.1, `docs/protocol-vtol.md`):
//! - the framing (`tty.c`: `mk_send_msg`, `mk_recv_msg`): [`frame`] writes a message,
//!   [`Deframer`] completes messages of any type and length from a byte stream;
//! - the message layer (`rotorcraft_comm_codels.c`: `mk_comm_recv_msg`): [`parse_board`] and
//!   [`parse_host`] take each known type only at its length, and say why they drop the rest.
//!
//! Pure and allocation-free: bytes in, messages out, fixed-size buffers.

/// Starts a frame, discarding an unfinished one.
pub const START: u8 = b'^';
/// Ends a frame.
pub const END: u8 = b'$';
/// Aborts a frame.
pub const ABORT: u8 = b'!';
/// Makes the next other byte complemented.
pub const ESCAPE: u8 = b'\\';

/// Longest message the framing completes, type byte included [bytes] (`mk_channel_s.msg`).
pub const MAX_MESSAGE: usize = 64;
/// Longest frame on the wire: start, every byte escaped, end [bytes].
pub const MAX_WIRE: usize = 2 + 2 * MAX_MESSAGE;
/// Most motors a board drives (`or_rotorcraft_max_rotors`): the most words in `w` and `q`.
pub const MAX_MOTORS: usize = 8;

/// The word that asks for the slowest closed-loop speed (sign: the direction).
pub const SLOWEST_WORD: i16 = 32767;
/// Below this speed [Hz] the velocity word is [`SLOWEST_WORD`]: 1e6 / 65535, about 15.26 Hz.
pub const SLOWEST_HZ: f64 = 1e6 / 65535.0;

/// Whether the framing escapes `b`.
pub fn is_special(b: u8) -> bool {
    matches!(b, START | END | ESCAPE | ABORT)
}

/// Frames `message` (type byte, then payload) into `out` as `mk_send_msg` does: `^`, each byte
/// (a special one as `\` and its complement), `$`. Returns the frame's length, or `None` for an
/// empty message or one longer than [`MAX_MESSAGE`] (no board could complete it).
///
/// ```
/// # use pam_station::link::tk3::codec::{frame, MAX_WIRE};
/// let mut out = [0u8; MAX_WIRE];
/// let n = frame(&[b'g', 1], &mut out).unwrap();
/// assert_eq!(&out[..n], &[0x5e, 0x67, 0x01, 0x24]);
/// ```
pub fn frame(message: &[u8], out: &mut [u8; MAX_WIRE]) -> Option<usize> {
    if message.is_empty() || message.len() > MAX_MESSAGE {
        return None;
    }
    let mut n = 0;
    out[n] = START;
    n += 1;
    for &b in message {
        if is_special(b) {
            out[n] = ESCAPE;
            out[n + 1] = !b;
            n += 2;
        } else {
            out[n] = b;
            n += 1;
        }
    }
    out[n] = END;
    Some(n + 1)
}

/// Bytes a message costs on the wire, escapes included (the line budget).
pub fn wire_len(message: &[u8]) -> usize {
    2 + message
        .iter()
        .map(|&b| if is_special(b) { 2 } else { 1 })
        .sum::<usize>()
}

/// The velocity word for a speed `hz` [Hz, rev/s], signed by the direction (LAAS's
/// `mk_set_velocity`): below [`SLOWEST_HZ`] the slowest word with the speed's sign, else the
/// signed half-period in µs, truncated toward zero. NaN is taken as +0.
///
/// ```
/// # use pam_station::link::tk3::codec::velocity_word;
/// assert_eq!(velocity_word(60.0), 8333);
/// assert_eq!(velocity_word(-75.5), -6622);
/// assert_eq!(velocity_word(-0.0), -32767);
/// assert_eq!(velocity_word(f64::NAN), 32767);
/// ```
pub fn velocity_word(hz: f64) -> i16 {
    let f = if hz.is_nan() { 0.0 } else { hz };
    if f.abs() < SLOWEST_HZ {
        if f.is_sign_negative() {
            -SLOWEST_WORD
        } else {
            SLOWEST_WORD
        }
    } else {
        // |f| ≥ 15.26 Hz keeps the half-period within ±32765 µs; `as` truncates toward zero
        // (an infinite speed gives 0, as the C conversion does).
        (500_000.0 / f) as i16
    }
}

/// The speed a velocity word asks for [Hz]: 1e6 / (2 word), signed; the slowest word gives
/// about ±15.26 Hz. Word 0 (an infinite speed) gives `None`.
///
/// ```
/// # use pam_station::link::tk3::codec::word_hz;
/// assert_eq!(word_hz(5000), Some(100.0));
/// assert!((word_hz(32767).unwrap() - 15.259).abs() < 1e-3);
/// ```
pub fn word_hz(word: i16) -> Option<f64> {
    (word != 0).then(|| 500_000.0 / word as f64)
}

/// A text the board sends to be logged (`N`, `A`, `E`): not a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextKind {
    Info,
    Warning,
    Error,
}

impl TextKind {
    /// The type byte of a text, if `b` is one.
    pub fn from_type(b: u8) -> Option<Self> {
        match b {
            b'N' => Some(Self::Info),
            b'A' => Some(Self::Warning),
            b'E' => Some(Self::Error),
            _ => None,
        }
    }
    pub fn type_byte(self) -> u8 {
        match self {
            Self::Info => b'N',
            Self::Warning => b'A',
            Self::Error => b'E',
        }
    }
    /// `info`, `warning`, `error`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Info => "info",
            Self::Warning => "warning",
            Self::Error => "error",
        }
    }
}

/// What the framing completes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Framed<'a> {
    /// A message: its type byte, then its payload, unescaped.
    Message(&'a [u8]),
    /// A text, without its type byte.
    Text(TextKind, &'a [u8]),
}

/// What the framing saw besides messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCounters {
    pub messages: u64,
    pub texts: u64,
    /// `^$`: nothing.
    pub empty: u64,
    /// A `!` inside a frame.
    pub aborted: u64,
    /// A `^` inside a frame: what it had so far is discarded.
    pub restarted: u64,
    /// A frame longer than [`MAX_MESSAGE`]: dropped.
    pub overlong: u64,
    /// Bytes outside any frame, ignored.
    pub outside: u64,
}

/// The receiving half of the framing, byte by byte, as `mk_recv_msg`:
/// - `^` starts a frame (discarding an unfinished one), `$` ends it, `!` aborts it; these keep
///   their meaning even right after a `\`;
/// - `\` makes the next other byte complemented;
/// - a frame longer than [`MAX_MESSAGE`] is dropped; an empty one gives nothing;
/// - texts (`N`, `A`, `E`) are handed out as [`Framed::Text`].
#[derive(Debug, Clone)]
pub struct Deframer {
    msg: [u8; MAX_MESSAGE],
    len: usize,
    start: bool,
    escape: bool,
    pub counters: FrameCounters,
}

impl Default for Deframer {
    fn default() -> Self {
        Self::new()
    }
}

impl Deframer {
    pub fn new() -> Self {
        Self {
            msg: [0; MAX_MESSAGE],
            len: 0,
            start: false,
            escape: false,
            counters: FrameCounters::default(),
        }
    }

    /// Forgets any unfinished frame (a flushed port).
    pub fn reset(&mut self) {
        self.start = false;
        self.escape = false;
        self.len = 0;
    }

    /// Feeds one byte; returns what it completes.
    pub fn push(&mut self, c: u8) -> Option<Framed<'_>> {
        match c {
            START => {
                if self.start {
                    self.counters.restarted += 1;
                }
                self.start = true;
                self.escape = false;
                self.len = 0;
                None
            }
            END => {
                if !self.start {
                    self.counters.outside += 1;
                    return None;
                }
                self.start = false;
                if self.len == 0 {
                    self.counters.empty += 1;
                    return None;
                }
                let msg = &self.msg[..self.len];
                match TextKind::from_type(msg[0]) {
                    Some(k) => {
                        self.counters.texts += 1;
                        Some(Framed::Text(k, &msg[1..]))
                    }
                    None => {
                        self.counters.messages += 1;
                        Some(Framed::Message(msg))
                    }
                }
            }
            ABORT => {
                if self.start {
                    self.counters.aborted += 1;
                } else {
                    self.counters.outside += 1;
                }
                self.start = false;
                None
            }
            ESCAPE => {
                // LAAS sets the flag even outside a frame; the next `^` clears it.
                if !self.start {
                    self.counters.outside += 1;
                }
                self.escape = true;
                None
            }
            _ => {
                if !self.start {
                    self.counters.outside += 1;
                    return None;
                }
                if self.len >= MAX_MESSAGE {
                    self.start = false;
                    self.counters.overlong += 1;
                    return None;
                }
                let b = if self.escape {
                    self.escape = false;
                    !c
                } else {
                    c
                };
                self.msg[self.len] = b;
                self.len += 1;
                None
            }
        }
    }
}

/// Why the message layer drops a complete message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropCause {
    /// A type it does not know.
    UnknownType,
    /// A known type at another length.
    WrongLength,
}

/// A board's stream period message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// `i`: the IMU (`I`).
    Imu,
    /// `c`: the magnetometer (`C`).
    Mag,
    /// `m`: the motors (`M`, one per motor).
    Motor,
    /// `b`: the battery (`B`).
    Battery,
}

impl Stream {
    pub const ALL: [Stream; 4] = [Stream::Imu, Stream::Mag, Stream::Motor, Stream::Battery];

    /// The host's period message type.
    pub fn period_type(self) -> u8 {
        match self {
            Self::Imu => b'i',
            Self::Mag => b'c',
            Self::Motor => b'm',
            Self::Battery => b'b',
        }
    }
    pub fn from_period_type(b: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.period_type() == b)
    }
    /// `imu`, `mag`, `motor`, `battery` (LAAS's names).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::Mag => "mag",
            Self::Motor => "motor",
            Self::Battery => "battery",
        }
    }
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The period message for a rate [Hz] (LAAS's `mk_set_sensor_rate`: `1000000 / rate` µs,
/// truncated; 0 Hz is 0, off).
pub fn period_us(rate_hz: f64) -> u32 {
    if rate_hz > 0.0 {
        (1e6 / rate_hz) as u32
    } else {
        0
    }
}

/// Big-endian i16 words of a `w` or `q` payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Words<'a>(&'a [u8]);

impl<'a> Words<'a> {
    pub fn len(&self) -> usize {
        self.0.len() / 2
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    pub fn get(&self, k: usize) -> Option<i16> {
        let b = self.0.get(2 * k..2 * k + 2)?;
        Some(i16::from_be_bytes([b[0], b[1]]))
    }
    pub fn iter(&self) -> impl Iterator<Item = i16> + 'a {
        self.0
            .chunks_exact(2)
            .map(|b| i16::from_be_bytes([b[0], b[1]]))
    }
}

/// A message from the host to the board.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostMsg<'a> {
    /// `?`
    Identify,
    /// `w`: one velocity word per motor, in id order.
    Velocity(Words<'a>),
    /// `q`: one open-loop throttle word per motor, −1023..1023.
    Throttle(Words<'a>),
    /// `g`, `g<id>`: start every motor, or motor `id` (1-based).
    Start(Option<u8>),
    /// `x`, `x<id>`: stop every motor, or motor `id`.
    Stop(Option<u8>),
    /// `i`, `c`, `m`, `b`: a stream's period [µs], 0 = off.
    Period(Stream, u32),
    /// `~`: beep at that frequency [Hz].
    Beep(u16),
    /// `%`: an ESC's PID (Kp, Ki, Kd, filter, each × 10000), `teensy` only.
    EscPid { id: u8, gains: [u16; 4] },
}

fn be16(b: &[u8]) -> u16 {
    u16::from_be_bytes([b[0], b[1]])
}
fn be32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

/// The board's message layer: a host message of a known type at its length.
pub fn parse_host(msg: &[u8]) -> Result<HostMsg<'_>, DropCause> {
    let Some((&t, p)) = msg.split_first() else {
        return Err(DropCause::UnknownType);
    };
    let bad = Err(DropCause::WrongLength);
    match t {
        b'?' => {
            if p.is_empty() {
                Ok(HostMsg::Identify)
            } else {
                bad
            }
        }
        b'w' | b'q' => {
            if p.is_empty() || p.len() % 2 != 0 || p.len() > 2 * MAX_MOTORS {
                bad
            } else if t == b'w' {
                Ok(HostMsg::Velocity(Words(p)))
            } else {
                Ok(HostMsg::Throttle(Words(p)))
            }
        }
        b'g' | b'x' => {
            let id = match p.len() {
                0 => None,
                1 => Some(p[0]),
                _ => return bad,
            };
            Ok(if t == b'g' {
                HostMsg::Start(id)
            } else {
                HostMsg::Stop(id)
            })
        }
        b'i' | b'c' | b'm' | b'b' => {
            if p.len() != 4 {
                return bad;
            }
            let s = Stream::from_period_type(t).ok_or(DropCause::UnknownType)?;
            Ok(HostMsg::Period(s, be32(p)))
        }
        b'~' => {
            if p.len() == 2 {
                Ok(HostMsg::Beep(be16(p)))
            } else {
                bad
            }
        }
        b'%' => {
            if p.len() != 9 {
                return bad;
            }
            Ok(HostMsg::EscPid {
                id: p[0],
                gains: [be16(&p[1..]), be16(&p[3..]), be16(&p[5..]), be16(&p[7..])],
            })
        }
        _ => Err(DropCause::UnknownType),
    }
}

/// `I`: one IMU sample, raw (scales in the device table).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImuRaw {
    pub seq: u8,
    pub acc: [i16; 3],
    pub gyro: [i16; 3],
}

/// `C`: one magnetometer sample, raw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MagRaw {
    pub seq: u8,
    pub mag: [i16; 3],
}

/// `M` state bits: the low nibble is the motor id.
pub mod motor_state {
    pub const EMERGENCY: u8 = 0x80;
    pub const SPINNING: u8 = 0x20;
    pub const STARTING: u8 = 0x10;
    pub const ID_MASK: u8 = 0x0f;
}

/// `M`: one motor's report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorRaw {
    pub seq: u8,
    pub state: u8,
    /// The measured half-period [µs], signed by the direction.
    pub period: i16,
    /// The throttle, −1023..1023.
    pub throttle: i16,
    /// Current [mA].
    pub current_ma: u16,
}

impl MotorRaw {
    /// The motor's id (1-based; 0 is no motor).
    pub fn id(&self) -> u8 {
        self.state & motor_state::ID_MASK
    }
    pub fn emergency(&self) -> bool {
        self.state & motor_state::EMERGENCY != 0
    }
    pub fn spinning(&self) -> bool {
        self.state & motor_state::SPINNING != 0
    }
    pub fn starting(&self) -> bool {
        self.state & motor_state::STARTING != 0
    }
    /// The measured speed [Hz]: 1e6 / (2 period) while spinning, else 0. `None` for a period
    /// of 0 while spinning (implausible).
    pub fn velocity_hz(&self) -> Option<f64> {
        if !self.spinning() {
            return Some(0.0);
        }
        word_hz(self.period)
    }
}

/// `B`: the battery.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatteryRaw {
    /// Unused (no timestamp).
    pub seq: u8,
    pub voltage_mv: u16,
}

/// A message from the board to the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoardMsg<'a> {
    /// `?`: the device string, up to its first NUL.
    Ident(&'a [u8]),
    Imu(ImuRaw),
    Mag(MagRaw),
    Motor(MotorRaw),
    Battery(BatteryRaw),
    /// `T`: an ESC's clock rate, logged only.
    Clock {
        id: u8,
        rate: u8,
    },
}

fn be_i16(b: &[u8]) -> i16 {
    i16::from_be_bytes([b[0], b[1]])
}

/// The host's message layer (`mk_comm_recv_msg`): a board message of a known type at its
/// length (counting the type byte: `I` 14, `C` 8, `M` 9, `B` 4, `T` 3, `?` any).
pub fn parse_board(msg: &[u8]) -> Result<BoardMsg<'_>, DropCause> {
    let Some((&t, p)) = msg.split_first() else {
        return Err(DropCause::UnknownType);
    };
    let need = |n: usize| {
        if msg.len() == n {
            Ok(())
        } else {
            Err(DropCause::WrongLength)
        }
    };
    match t {
        b'?' => {
            let end = p.iter().position(|&b| b == 0).unwrap_or(p.len());
            Ok(BoardMsg::Ident(&p[..end]))
        }
        b'I' => {
            need(14)?;
            Ok(BoardMsg::Imu(ImuRaw {
                seq: p[0],
                acc: [be_i16(&p[1..]), be_i16(&p[3..]), be_i16(&p[5..])],
                gyro: [be_i16(&p[7..]), be_i16(&p[9..]), be_i16(&p[11..])],
            }))
        }
        b'C' => {
            need(8)?;
            Ok(BoardMsg::Mag(MagRaw {
                seq: p[0],
                mag: [be_i16(&p[1..]), be_i16(&p[3..]), be_i16(&p[5..])],
            }))
        }
        b'M' => {
            need(9)?;
            Ok(BoardMsg::Motor(MotorRaw {
                seq: p[0],
                state: p[1],
                period: be_i16(&p[2..]),
                throttle: be_i16(&p[4..]),
                current_ma: be16(&p[6..]),
            }))
        }
        b'B' => {
            need(4)?;
            Ok(BoardMsg::Battery(BatteryRaw {
                seq: p[0],
                voltage_mv: be16(&p[1..]),
            }))
        }
        b'T' => {
            need(3)?;
            Ok(BoardMsg::Clock {
                id: p[0],
                rate: p[1],
            })
        }
        _ => Err(DropCause::UnknownType),
    }
}

/// A message being built (type byte, then big-endian payload), in a fixed buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Message {
    buf: [u8; MAX_MESSAGE],
    len: usize,
}

impl Message {
    /// A message of type `kind` with no payload yet.
    pub fn new(kind: u8) -> Self {
        let mut buf = [0; MAX_MESSAGE];
        buf[0] = kind;
        Self { buf, len: 1 }
    }

    /// Type byte then payload.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// Appends bytes; `None` beyond [`MAX_MESSAGE`].
    pub fn push(&mut self, bytes: &[u8]) -> Option<&mut Self> {
        let end = self.len + bytes.len();
        if end > MAX_MESSAGE {
            return None;
        }
        self.buf[self.len..end].copy_from_slice(bytes);
        self.len = end;
        Some(self)
    }

    /// Frames it into `out` ([`frame`]); returns the frame's length.
    pub fn frame(&self, out: &mut [u8; MAX_WIRE]) -> usize {
        // A message is never empty nor longer than MAX_MESSAGE.
        frame(self.as_bytes(), out).unwrap_or(0)
    }

    /// `?`
    pub fn identify() -> Self {
        Self::new(b'?')
    }

    /// `w` or `q` with these words; `None` for none or more than [`MAX_MOTORS`].
    pub fn words(kind: u8, words: &[i16]) -> Option<Self> {
        if words.is_empty() || words.len() > MAX_MOTORS {
            return None;
        }
        let mut m = Self::new(kind);
        for w in words {
            m.push(&w.to_be_bytes())?;
        }
        Some(m)
    }

    /// `w` for speeds in Hz, signed ([`velocity_word`]).
    pub fn velocity(hz: &[f64]) -> Option<Self> {
        let mut w = [0i16; MAX_MOTORS];
        if hz.len() > MAX_MOTORS {
            return None;
        }
        for (d, &f) in w.iter_mut().zip(hz) {
            *d = velocity_word(f);
        }
        Self::words(b'w', &w[..hz.len()])
    }

    /// `g` (every motor) or `g<id>`.
    pub fn start(id: Option<u8>) -> Self {
        let mut m = Self::new(b'g');
        if let Some(id) = id {
            m.buf[1] = id;
            m.len = 2;
        }
        m
    }

    /// `x` (every motor) or `x<id>`.
    pub fn stop(id: Option<u8>) -> Self {
        let mut m = Self::new(b'x');
        if let Some(id) = id {
            m.buf[1] = id;
            m.len = 2;
        }
        m
    }

    /// A stream's period [µs], 0 = off.
    pub fn period(stream: Stream, us: u32) -> Self {
        let mut m = Self::new(stream.period_type());
        m.buf[1..5].copy_from_slice(&us.to_be_bytes());
        m.len = 5;
        m
    }

    /// `~` at `hz`.
    pub fn beep(hz: u16) -> Self {
        let mut m = Self::new(b'~');
        m.buf[1..3].copy_from_slice(&hz.to_be_bytes());
        m.len = 3;
        m
    }

    /// `%`: an ESC's PID gains (× 10000).
    pub fn esc_pid(id: u8, gains: [u16; 4]) -> Self {
        let mut m = Self::new(b'%');
        m.buf[1] = id;
        for (k, g) in gains.iter().enumerate() {
            m.buf[2 + 2 * k..4 + 2 * k].copy_from_slice(&g.to_be_bytes());
        }
        m.len = 10;
        m
    }

    /// The board's `?` reply: `?` and the device string (cut at [`MAX_MESSAGE`]).
    pub fn ident(device: &[u8]) -> Self {
        let mut m = Self::new(b'?');
        let n = device.len().min(MAX_MESSAGE - 1);
        m.buf[1..1 + n].copy_from_slice(&device[..n]);
        m.len = 1 + n;
        m
    }

    /// A text (`N`, `A`, `E`), cut at [`MAX_MESSAGE`].
    pub fn text(kind: TextKind, text: &[u8]) -> Self {
        let mut m = Self::new(kind.type_byte());
        let n = text.len().min(MAX_MESSAGE - 1);
        m.buf[1..1 + n].copy_from_slice(&text[..n]);
        m.len = 1 + n;
        m
    }

    /// `I`.
    pub fn imu(s: &ImuRaw) -> Self {
        let mut m = Self::new(b'I');
        m.buf[1] = s.seq;
        for (k, v) in s.acc.iter().chain(s.gyro.iter()).enumerate() {
            m.buf[2 + 2 * k..4 + 2 * k].copy_from_slice(&v.to_be_bytes());
        }
        m.len = 14;
        m
    }

    /// `C`.
    pub fn mag(s: &MagRaw) -> Self {
        let mut m = Self::new(b'C');
        m.buf[1] = s.seq;
        for (k, v) in s.mag.iter().enumerate() {
            m.buf[2 + 2 * k..4 + 2 * k].copy_from_slice(&v.to_be_bytes());
        }
        m.len = 8;
        m
    }

    /// `M`.
    pub fn motor(s: &MotorRaw) -> Self {
        let mut m = Self::new(b'M');
        m.buf[1] = s.seq;
        m.buf[2] = s.state;
        m.buf[3..5].copy_from_slice(&s.period.to_be_bytes());
        m.buf[5..7].copy_from_slice(&s.throttle.to_be_bytes());
        m.buf[7..9].copy_from_slice(&s.current_ma.to_be_bytes());
        m.len = 9;
        m
    }

    /// `B`.
    pub fn battery(s: &BatteryRaw) -> Self {
        let mut m = Self::new(b'B');
        m.buf[1] = s.seq;
        m.buf[2..4].copy_from_slice(&s.voltage_mv.to_be_bytes());
        m.len = 4;
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type Deframed = (Vec<Vec<u8>>, Vec<(TextKind, Vec<u8>)>, FrameCounters);

    fn deframe_all(bytes: &[u8]) -> Deframed {
        let mut d = Deframer::new();
        let (mut m, mut t) = (Vec::new(), Vec::new());
        for &b in bytes {
            match d.push(b) {
                Some(Framed::Message(x)) => m.push(x.to_vec()),
                Some(Framed::Text(k, x)) => t.push((k, x.to_vec())),
                None => {}
            }
        }
        (m, t, d.counters)
    }

    #[test]
    fn every_message_round_trips_through_the_framing() {
        let mut out = [0u8; MAX_WIRE];
        for len in 1..=MAX_MESSAGE {
            let msg: Vec<u8> = (0..len)
                .map(|k| [b'I', b'^', b'$', b'\\', b'!', 0, 0xff][k % 7])
                .collect();
            let n = frame(&msg, &mut out).unwrap();
            assert_eq!(n, wire_len(&msg));
            let (m, _, c) = deframe_all(&out[..n]);
            assert_eq!(m, vec![msg], "length {len}");
            assert_eq!(c.messages, 1);
        }
        assert_eq!(frame(&[0; MAX_MESSAGE + 1], &mut out), None);
        assert_eq!(frame(&[], &mut out), None);
    }

    #[test]
    fn specials_keep_their_meaning_after_an_escape() {
        // `\` then `$` ends the frame; `\` `\` `A` is one complemented A.
        let (m, _, _) = deframe_all(b"^B\\$^B\\\\\xbe$");
        assert_eq!(m, vec![b"B".to_vec(), b"BA".to_vec()]);
        // `\` then `^` restarts, clearing the escape.
        let (m, _, c) = deframe_all(b"^I\\^Bx$");
        assert_eq!(m, vec![b"Bx".to_vec()]);
        assert_eq!(c.restarted, 1);
    }

    #[test]
    fn empty_frames_and_texts_are_not_messages() {
        let (m, t, c) = deframe_all(b"^$^Nhello$^A$^Eoops$");
        assert!(m.is_empty());
        assert_eq!(
            t,
            vec![
                (TextKind::Info, b"hello".to_vec()),
                (TextKind::Warning, vec![]),
                (TextKind::Error, b"oops".to_vec())
            ]
        );
        assert_eq!(c.empty, 1);
    }

    #[test]
    fn a_frame_of_exactly_the_longest_message_is_kept_and_one_more_byte_dropped() {
        let mut s = vec![b'^'];
        s.extend(std::iter::repeat_n(b'z', MAX_MESSAGE));
        s.push(b'$');
        let (m, _, _) = deframe_all(&s);
        assert_eq!(m.len(), 1);
        s.insert(1, b'z');
        let (m, _, c) = deframe_all(&s);
        assert!(m.is_empty());
        assert_eq!(c.overlong, 1);
    }

    #[test]
    fn the_message_layer_takes_known_types_only_at_their_length() {
        assert!(matches!(
            parse_board(&[b'I', 7, 0, 10, 0, 20, 0xff, 0xd8, 0, 1, 0, 2, 0, 3]),
            Ok(BoardMsg::Imu(ImuRaw {
                seq: 7,
                acc: [10, 20, -40],
                gyro: [1, 2, 3]
            }))
        ));
        assert_eq!(parse_board(&[b'I', 7, 0]), Err(DropCause::WrongLength));
        assert_eq!(parse_board(&[b'M'; 10]), Err(DropCause::WrongLength));
        assert_eq!(parse_board(&[b'B', 0, 1]), Err(DropCause::WrongLength));
        assert_eq!(parse_board(b"Zzz"), Err(DropCause::UnknownType));
        assert_eq!(
            parse_board(b"?mkfl1.8\0junk"),
            Ok(BoardMsg::Ident(b"mkfl1.8"))
        );
        assert_eq!(parse_host(b"?x"), Err(DropCause::WrongLength));
        assert_eq!(parse_host(&[b'g', 3]), Ok(HostMsg::Start(Some(3))));
        assert_eq!(parse_host(b"x"), Ok(HostMsg::Stop(None)));
        assert_eq!(parse_host(&[b'w', 1, 2, 3]), Err(DropCause::WrongLength));
        assert_eq!(
            parse_host(&[b'i', 0, 0, 3, 0xe8]),
            Ok(HostMsg::Period(Stream::Imu, 1000))
        );
        assert_eq!(parse_host(&[b'i', 0, 3, 0xe8]), Err(DropCause::WrongLength));
    }

    #[test]
    fn built_messages_parse_back() {
        let imu = ImuRaw {
            seq: 200,
            acc: [-1, 2, -9810],
            gyro: [94, 36, 33],
        };
        assert_eq!(
            parse_board(Message::imu(&imu).as_bytes()),
            Ok(BoardMsg::Imu(imu))
        );
        let mot = MotorRaw {
            seq: 3,
            state: 0x22,
            period: 3333,
            throttle: -200,
            current_ma: 1500,
        };
        assert_eq!(
            parse_board(Message::motor(&mot).as_bytes()),
            Ok(BoardMsg::Motor(mot))
        );
        let m = Message::velocity(&[60.0, -75.5]).unwrap();
        match parse_host(m.as_bytes()) {
            Ok(HostMsg::Velocity(w)) => assert_eq!(w.iter().collect::<Vec<_>>(), [8333, -6622]),
            other => panic!("{other:?}"),
        }
        assert!(Message::velocity(&[0.0; MAX_MOTORS + 1]).is_none());
    }

    #[test]
    fn velocity_words_round_trip_to_within_a_microsecond() {
        for hz in [15.3, 20.0, 60.0, -60.0, 99.9, 150.0, -400.0] {
            let w = velocity_word(hz);
            let back = word_hz(w).unwrap();
            // Truncation: the half-period is at most 1 µs short.
            let p = 500_000.0 / hz;
            assert!((p - w as f64).abs() < 1.0, "{hz}");
            assert!(
                back.signum() == hz.signum() && (back - hz).abs() / hz.abs() < 1e-2,
                "{hz}"
            );
        }
    }
}
