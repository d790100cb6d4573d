//! Dynamixel Protocol 2.0 (CONVENTIONS §6.2): packets, byte stuffing, CRC, the MX(2.0) control
//! table, status errors and units. Pure and allocation-free; used by the arm link and by the HIL's
//! servo emulator. Protocol 1.0 (the stock firmware) lives in [`super::dxl1`].
//!
//! Packet: `FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H`, LEN = stuffed params + 3.
//! Inside INST and params, `FF FF FD` is sent as `FF FF FD FD`.

/// Instructions.
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
    pub const STATUS: u8 = 0x55;
}

/// MX(2.0) control table addresses.
pub mod reg {
    pub const MODEL_NUMBER: u16 = 0;
    pub const RETURN_DELAY: u16 = 9;
    pub const OPERATING_MODE: u16 = 11;
    pub const VELOCITY_LIMIT: u16 = 44;
    pub const TORQUE_ENABLE: u16 = 64;
    pub const HARDWARE_ERROR: u16 = 70;
    pub const BUS_WATCHDOG: u16 = 98;
    pub const GOAL_VELOCITY: u16 = 104;
    pub const PRESENT_LOAD: u16 = 126;
    pub const PRESENT_VELOCITY: u16 = 128;
    pub const PRESENT_POSITION: u16 = 132;
    /// Size of the emulated table [bytes].
    pub const TABLE_SIZE: usize = 147;
}

/// The Baud Rate register's rates (address 8) [bps], by value 0–7.
pub const BAUD_RATES: [u32; 8] = [
    9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
];
/// Baud Rate register (address 8), ID (7) and Firmware Version (6) of the MX(2.0) table.
pub const REG_BAUD_RATE: u16 = 8;
pub const REG_ID: u16 = 7;
pub const REG_FIRMWARE: u16 = 6;

/// The rate of a Baud Rate register value [bps].
///
/// ```
/// # use pam_station::link::dxl::baud_from_register;
/// assert_eq!(baud_from_register(1), Some(57_600)); // as shipped
/// assert_eq!(baud_from_register(3), Some(1_000_000));
/// assert_eq!(baud_from_register(8), None);
/// ```
pub fn baud_from_register(value: u8) -> Option<u32> {
    BAUD_RATES.get(usize::from(value)).copied()
}

/// The Baud Rate register value of a rate [bps], if the register has it.
pub fn register_for_baud(bps: u32) -> Option<u8> {
    BAUD_RATES.iter().position(|b| *b == bps).map(|i| i as u8)
}

/// Operating Mode 1: velocity control.
pub const MODE_VELOCITY: u8 = 1;
/// Broadcast ID.
pub const BROADCAST: u8 = 0xFE;
/// Largest packet this codec handles [bytes].
pub const MAX_PACKET: usize = 160;

/// 0.229 rpm per Goal/Present Velocity unit, in rad/s.
pub const VELOCITY_UNIT: f64 = 0.229 * std::f64::consts::TAU / 60.0;
/// Present Position: 4096 ticks per revolution, in rad.
pub const POSITION_UNIT: f64 = std::f64::consts::TAU / 4096.0;
/// Bus Watchdog unit [s].
pub const WATCHDOG_UNIT: f64 = 0.02;

/// How much faster than its speed limit a servo may seem to move between two reads before the
/// move counts as impossible (overshoot, a back-driven joint, the servo's own sampling): 2×.
pub const JUMP_SPEED_FACTOR: f64 = 2.0;
/// Ticks a reading may move beyond that before it is impossible (encoder quantisation): 8, 0.7°.
pub const JUMP_MARGIN_TICKS: f64 = 8.0;

/// A velocity [rad/s] as a Goal/Present Velocity value [0.229 rpm], rounded; `None` when it does
/// not fit the 4-byte signed register (not finite, or beyond `i32`). Never wraps or saturates.
///
/// ```
/// # use pam_station::link::dxl::{velocity_to_register, VELOCITY_UNIT};
/// assert_eq!(velocity_to_register(1.0), Some(42));
/// assert_eq!(velocity_to_register(-0.5), Some(-21));
/// assert_eq!(velocity_to_register(f64::NAN), None);
/// assert_eq!(velocity_to_register(3e9 * VELOCITY_UNIT), None);
/// ```
pub fn velocity_to_register(v: f64) -> Option<i32> {
    let r = (v / VELOCITY_UNIT).round();
    // Both bounds are exact in f64, so a value that passes converts exactly.
    (r.is_finite() && r >= f64::from(i32::MIN) && r <= f64::from(i32::MAX)).then_some(r as i32)
}

/// Motor angle [rad] of a Present Position reading `ticks` through its calibration: `direction ·
/// (ticks − zero) · 2π/4096`. The difference is taken in `i64`, so no reading and no zero can
/// wrap it (`i32::MIN − 2048` is −2 147 485 696 ticks, not +2 147 481 600).
///
/// ```
/// # use pam_station::link::dxl::{motor_angle, POSITION_UNIT};
/// assert_eq!(motor_angle(3072, 2048, 1.0), 1024.0 * POSITION_UNIT);
/// assert!(motor_angle(i32::MIN, 2048, 1.0) < 0.0);
/// ```
pub fn motor_angle(ticks: i32, zero_ticks: i32, direction: f64) -> f64 {
    let d = i64::from(ticks) - i64::from(zero_ticks);
    // |d| < 2³³: exact in f64.
    direction * d as f64 * POSITION_UNIT
}

/// The largest change of Present Position [ticks] a servo limited to `velocity_limit` [rad/s]
/// can make in `dt` [s]: [`JUMP_SPEED_FACTOR`] × the limit × `dt`, plus [`JUMP_MARGIN_TICKS`].
/// No limit (infinite) allows any move; a limit that is not a number allows none.
pub fn max_position_change(velocity_limit: f64, dt: f64) -> f64 {
    let v = velocity_limit.abs();
    if v == f64::INFINITY {
        return f64::INFINITY;
    }
    JUMP_SPEED_FACTOR * v * dt.max(0.0) / POSITION_UNIT + JUMP_MARGIN_TICKS
}

/// Whether Present Position can have gone from `prev` to `now` [ticks] in `dt` [s] on a servo
/// limited to `velocity_limit` [rad/s] ([`max_position_change`]). The difference is exact (`i64`):
/// `i32::MIN` after `i32::MAX` is a jump of 2³² − 1 ticks, not of 1.
///
/// ```
/// # use pam_station::link::dxl::possible_move;
/// assert!(possible_move(2048, 2060, 6.6, 0.004));
/// assert!(!possible_move(2048, 6144, 6.6, 0.004)); // a turn in 4 ms
/// assert!(!possible_move(i32::MAX, i32::MIN, 6.6, 0.004));
/// ```
pub fn possible_move(prev: i32, now: i32, velocity_limit: f64, dt: f64) -> bool {
    let d = (i64::from(now) - i64::from(prev)).unsigned_abs() as f64;
    d <= max_position_change(velocity_limit, dt)
}

/// CRC-16 of Protocol 2.0: polynomial 0x8005, initial value 0, not reflected.
///
/// ```
/// # use pam_station::link::dxl::crc16;
/// assert_eq!(crc16(b"123456789"), 0xFEE8);
/// ```
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in data {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
        }
    }
    crc
}

/// Builds a packet for `id` with instruction `instruction` and `params` into `out`; returns its
/// length, or `None` if it does not fit.
pub fn encode(id: u8, instruction: u8, params: &[u8], out: &mut [u8; MAX_PACKET]) -> Option<usize> {
    out[..4].copy_from_slice(&[0xFF, 0xFF, 0xFD, 0x00]);
    out[4] = id;
    // Instruction and params, stuffed, from offset 7.
    let mut n = 7;
    let push = |b: u8, n: &mut usize, out: &mut [u8; MAX_PACKET]| -> Option<()> {
        if *n >= MAX_PACKET - 3 {
            return None;
        }
        out[*n] = b;
        *n += 1;
        // After FF FF FD in the stuffed region, insert FD.
        if *n >= 10 && out[*n - 3..*n] == [0xFF, 0xFF, 0xFD] && *n - 3 >= 7 {
            out[*n] = 0xFD;
            *n += 1;
        }
        Some(())
    };
    push(instruction, &mut n, out)?;
    for &p in params {
        push(p, &mut n, out)?;
    }
    let len = (n - 7 + 2) as u16;
    out[5..7].copy_from_slice(&len.to_le_bytes());
    let crc = crc16(&out[..n]);
    out[n..n + 2].copy_from_slice(&crc.to_le_bytes());
    Some(n + 2)
}

/// Decoder statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    pub packets: u64,
    pub crc_errors: u64,
    pub format_errors: u64,
    /// Bytes skipped while looking for a header.
    pub skipped: u64,
}

/// One decoded packet: ID, instruction, and the unstuffed params (for a status packet, the
/// error byte first).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Packet<'a> {
    pub id: u8,
    pub instruction: u8,
    pub params: &'a [u8],
}

/// A streaming decoder: finds headers, checks the CRC, unstuffs.
#[derive(Debug, Clone)]
pub struct Decoder {
    raw: [u8; MAX_PACKET],
    len: usize,
    params: [u8; MAX_PACKET],
    pub counters: Counters,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];

impl Decoder {
    pub fn new() -> Self {
        Self {
            raw: [0; MAX_PACKET],
            len: 0,
            params: [0; MAX_PACKET],
            counters: Counters::default(),
        }
    }

    /// Drops any partial packet (the counters stay). A request/reply bus calls this before each
    /// request: a corrupted length field must not swallow the next replies.
    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Feeds one byte; returns a packet when one completes with a valid CRC.
    pub fn push(&mut self, b: u8) -> Option<Packet<'_>> {
        // Header search: keep the longest prefix of the header that the bytes match.
        if self.len < 4 {
            if b == HEADER[self.len] {
                self.raw[self.len] = b;
                self.len += 1;
            } else if self.len == 2 && b == 0xFF {
                // FF FF FF: the last two may still begin a header.
                self.counters.skipped += 1;
            } else {
                self.counters.skipped += self.len as u64;
                self.len = 0;
                if b == 0xFF {
                    self.raw[0] = b;
                    self.len = 1;
                } else {
                    self.counters.skipped += 1;
                }
            }
            return None;
        }
        self.raw[self.len] = b;
        self.len += 1;
        if self.len < 7 {
            return None;
        }
        let declared = u16::from_le_bytes([self.raw[5], self.raw[6]]) as usize;
        if declared < 3 || 7 + declared > MAX_PACKET {
            self.counters.format_errors += 1;
            self.len = 0;
            return None;
        }
        if self.len < 7 + declared {
            return None;
        }
        let total = self.len;
        self.len = 0;
        let crc = u16::from_le_bytes([self.raw[total - 2], self.raw[total - 1]]);
        if crc16(&self.raw[..total - 2]) != crc {
            self.counters.crc_errors += 1;
            return None;
        }
        // Unstuff the instruction and params (offset 7 .. total − 2).
        let mut n = 0;
        let mut i = 7;
        while i < total - 2 {
            let v = self.raw[i];
            self.params[n] = v;
            n += 1;
            let after_ff_ff = n >= 3 && self.params[n - 3] == 0xFF && self.params[n - 2] == 0xFF;
            if v == 0xFD && after_ff_ff && i + 1 < total - 2 && self.raw[i + 1] == 0xFD {
                i += 1; // the stuffed FD
            }
            i += 1;
        }
        if n == 0 {
            self.counters.format_errors += 1;
            return None;
        }
        self.counters.packets += 1;
        Some(Packet {
            id: self.raw[4],
            instruction: self.params[0],
            params: &self.params[1..n],
        })
    }
}

/// The status error byte: bit 7 is the hardware alert, bits 0–6 the error number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusError {
    pub alert: bool,
    pub number: u8,
}

impl StatusError {
    pub fn from_byte(b: u8) -> Self {
        Self {
            alert: b & 0x80 != 0,
            number: b & 0x7F,
        }
    }
    pub fn is_ok(&self) -> bool {
        !self.alert && self.number == 0
    }
    /// The error number's name (CONVENTIONS §6).
    pub fn name(&self) -> &'static str {
        match self.number {
            0 => "none",
            1 => "result fail",
            2 => "instruction error",
            3 => "CRC error",
            4 => "data range error",
            5 => "data length error",
            6 => "data limit error",
            7 => "access error",
            _ => "unknown error",
        }
    }
}

/// The names of the bits of Hardware Error Status (address 70).
pub fn hardware_error_names(bits: u8) -> impl Iterator<Item = &'static str> {
    const NAMES: [(u8, &str); 5] = [
        (0x01, "input voltage"),
        (0x04, "overheating"),
        (0x08, "motor encoder"),
        (0x10, "electrical shock"),
        (0x20, "overload"),
    ];
    NAMES
        .into_iter()
        .filter(move |(bit, _)| bits & bit != 0)
        .map(|(_, n)| n)
}

/// Params of a Read/Sync Read-style request: address and length, little-endian.
pub fn addr_len(addr: u16, len: u16) -> [u8; 4] {
    let a = addr.to_le_bytes();
    let l = len.to_le_bytes();
    [a[0], a[1], l[0], l[1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn e_manual_vectors() {
        let mut out = [0u8; MAX_PACKET];
        let n = encode(1, inst::PING, &[], &mut out).unwrap();
        assert_eq!(
            out[..n],
            [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E]
        );
        let n = encode(1, inst::READ, &addr_len(132, 4), &mut out).unwrap();
        assert_eq!(
            out[..n],
            [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00, 0x1D, 0x15]
        );
    }

    #[test]
    fn byte_stuffing_round_trips() {
        let mut out = [0u8; MAX_PACKET];
        let params = [0xFF, 0xFF, 0xFD, 0x01, 0xFF, 0xFF, 0xFD, 0xFD];
        let n = encode(3, inst::WRITE, &params, &mut out).unwrap();
        // Each FF FF FD in the params gains an FD; LEN counts the stuffed bytes.
        assert_eq!(n, 7 + 1 + params.len() + 2 + 2);
        assert_eq!(
            u16::from_le_bytes([out[5], out[6]]) as usize,
            1 + params.len() + 2 + 2
        );
        let mut d = Decoder::new();
        let mut got = None;
        for &b in &out[..n] {
            if let Some(p) = d.push(b) {
                got = Some((p.id, p.instruction, p.params.to_vec()));
            }
        }
        assert_eq!(got, Some((3, inst::WRITE, params.to_vec())));
    }

    #[test]
    fn seeded_random_round_trips_and_garbage() {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        let mut d = Decoder::new();
        let mut out = [0u8; MAX_PACKET];
        for _ in 0..20_000 {
            // Garbage first, biased to header bytes.
            for _ in 0..(next() % 8) {
                let g = [0xFF, 0xFD, 0x00, next() as u8][(next() % 4) as usize];
                let _ = d.push(g);
            }
            let len = (next() % 40) as usize;
            let params: Vec<u8> = (0..len)
                .map(|_| [0xFF, 0xFD, next() as u8][(next() % 3) as usize])
                .collect();
            let id = (next() % 253) as u8;
            let n = encode(id, inst::SYNC_WRITE, &params, &mut out).unwrap();
            let mut got = None;
            for &b in &out[..n] {
                if let Some(p) = d.push(b) {
                    got = Some((p.id, p.params.to_vec()));
                }
            }
            // Garbage may have eaten into this packet's header; most must decode.
            if let Some(g) = got {
                assert_eq!(g, (id, params));
            }
        }
        assert!(d.counters.packets > 15_000, "{:?}", d.counters);
    }

    #[test]
    fn decoder_never_panics_on_ten_million_random_bytes() {
        let mut d = Decoder::new();
        let mut s = 99u64;
        for _ in 0..10_000_000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let b = (s >> 56) as u8;
            // Bias toward header bytes, and lengths that fit, so every path is taken.
            let b = match b % 6 {
                0 => 0xFF,
                1 => 0xFD,
                2 => 0x00,
                _ => b,
            };
            let _ = d.push(b);
        }
        // After the garbage, the next valid packet decodes (two tries: the garbage may end
        // inside a header that swallows the first one's bytes).
        let mut out = [0u8; MAX_PACKET];
        let n = encode(1, inst::PING, &[], &mut out).unwrap();
        let mut ok = 0;
        for _ in 0..2 {
            for &b in &out[..n] {
                ok += d.push(b).is_some() as usize;
            }
        }
        assert!(ok >= 1, "{:?}", d.counters);
    }

    /// The register conversions at their edges: exact where the value fits, `None` (never a
    /// wrap or a saturation) where it does not.
    #[test]
    fn velocity_goals_fit_the_register_or_are_refused() {
        let u = VELOCITY_UNIT;
        assert_eq!(velocity_to_register(0.0), Some(0));
        assert_eq!(
            velocity_to_register(f64::from(i32::MAX) * u),
            Some(i32::MAX)
        );
        assert_eq!(
            velocity_to_register(f64::from(i32::MIN) * u),
            Some(i32::MIN)
        );
        assert_eq!(velocity_to_register((f64::from(i32::MAX) + 1.0) * u), None);
        assert_eq!(velocity_to_register((f64::from(i32::MIN) - 1.0) * u), None);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, -1e300] {
            assert_eq!(velocity_to_register(bad), None, "{bad}");
        }
        // Rounding to the nearest unit, both signs.
        assert_eq!(velocity_to_register(2.6 * u), Some(3));
        assert_eq!(velocity_to_register(-2.6 * u), Some(-3));
    }

    /// Present Position minus the zero in i64: the extremes of both never wrap.
    #[test]
    fn motor_angles_never_wrap_at_the_extremes() {
        let p = POSITION_UNIT;
        let span = f64::from(i32::MAX) - f64::from(i32::MIN);
        assert_eq!(motor_angle(i32::MIN, i32::MAX, 1.0), -span * p);
        assert_eq!(motor_angle(i32::MAX, i32::MIN, 1.0), span * p);
        assert_eq!(motor_angle(i32::MAX, i32::MIN, -1.0), -span * p);
        // The wrapping subtraction would give +2 147 481 600 ticks here.
        assert_eq!(
            motor_angle(i32::MIN, 2048, 1.0),
            (f64::from(i32::MIN) - 2048.0) * p
        );
        assert_eq!(motor_angle(2048, 2048, -1.0), 0.0);
    }

    /// A move is possible up to twice the speed limit times the time, plus 8 ticks; the
    /// difference is exact at the extremes, so a wrap from `i32::MAX` to `i32::MIN` is a jump of
    /// 2³² − 1 ticks.
    #[test]
    fn jumps_beyond_twice_the_speed_limit_are_impossible() {
        let p = POSITION_UNIT;
        // 6.6 rad/s for 4 ms: 17.2 ticks; twice that plus 8 is 42.4.
        let max = max_position_change(6.6, 0.004);
        assert!((max - (2.0 * 6.6 * 0.004 / p + 8.0)).abs() < 1e-9 && (max - 42.4).abs() < 0.1);
        assert!(possible_move(1000, 1042, 6.6, 0.004));
        assert!(!possible_move(1000, 1043, 6.6, 0.004));
        assert!(possible_move(1000, 958, 6.6, 0.004), "either way");
        assert!(!possible_move(1000, 957, 6.6, 0.004));
        // No time: only the margin.
        assert!(possible_move(0, 8, 6.6, 0.0) && !possible_move(0, 9, 6.6, 0.0));
        assert!(
            !possible_move(0, 9, 6.6, -1.0),
            "a negative time is no time"
        );
        // The extremes and the wrap between them.
        assert!(!possible_move(i32::MAX, i32::MIN, 6.6, 0.004));
        assert!(!possible_move(i32::MIN, i32::MAX, 6.6, 0.004));
        assert!(possible_move(i32::MAX, i32::MAX, 6.6, 0.004));
        assert!(possible_move(i32::MAX - 40, i32::MAX, 6.6, 0.004));
        // A turn takes 0.95 s at 6.6 rad/s, so 0.476 s at twice that (less the margin).
        assert!(!possible_move(0, 4096, 6.6, 0.46));
        assert!(possible_move(0, 4096, 6.6, 0.48));
        // A limit that is not a number allows no move at all; no limit allows any.
        assert!(!possible_move(0, 0, f64::NAN, 0.004));
        assert!(possible_move(i32::MIN, i32::MAX, f64::INFINITY, 0.0));
    }

    #[test]
    fn status_errors_by_name() {
        let e = StatusError::from_byte(0x80 | 6);
        assert!(e.alert && e.name() == "data limit error");
        assert!(StatusError::from_byte(0).is_ok());
        let names: Vec<_> = hardware_error_names(0x24).collect();
        assert_eq!(names, ["overheating", "overload"]);
    }
}
