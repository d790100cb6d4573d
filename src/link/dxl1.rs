//! Dynamixel Protocol 1.0 (CONVENTIONS §6.2): packets, checksum, the instructions the arm bus
//! uses (ping, read, write, sync write, bulk read), status packets with their error bits by name,
//! the MX control table of the stock (1.0) firmware and its units. Pure and allocation-free;
//! used by the arm bus and by the HIL's servo emulator. Protocol 2.0 lives in [`super::dxl`].
//!
//! Packet: `FF FF | ID | LEN | INST | params | CHK`, LEN = params + 2,
//! CHK = ~(ID + LEN + INST + Σ params) & 0xFF. A status packet carries the error byte where a
//! request carries its instruction. There is no byte stuffing: the header is found by `FF FF`
//! followed by an ID other than `FF`, and the checksum confirms it.

/// Instructions.
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const SYNC_WRITE: u8 = 0x83;
    /// MX series only.
    pub const BULK_READ: u8 = 0x92;
}

/// The MX control table of the Protocol 1.0 firmware (MX-28, MX-64, MX-106).
pub mod reg {
    pub const MODEL_NUMBER: u8 = 0;
    pub const FIRMWARE_VERSION: u8 = 2;
    pub const ID: u8 = 3;
    /// bps = 2 000 000 / (value + 1) for 0–249; 250, 251, 252 = 2.25, 2.5, 3 Mbps.
    pub const BAUD_RATE: u8 = 4;
    /// 2 µs per unit.
    pub const RETURN_DELAY: u8 = 5;
    pub const CW_ANGLE_LIMIT: u8 = 6;
    pub const CCW_ANGLE_LIMIT: u8 = 8;
    pub const STATUS_RETURN_LEVEL: u8 = 16;
    pub const ALARM_LED: u8 = 17;
    pub const SHUTDOWN: u8 = 18;
    pub const TORQUE_ENABLE: u8 = 24;
    pub const GOAL_POSITION: u8 = 30;
    pub const MOVING_SPEED: u8 = 32;
    pub const TORQUE_LIMIT: u8 = 34;
    pub const PRESENT_POSITION: u8 = 36;
    pub const PRESENT_SPEED: u8 = 38;
    pub const PRESENT_LOAD: u8 = 40;
    pub const PRESENT_VOLTAGE: u8 = 42;
    pub const PRESENT_TEMPERATURE: u8 = 43;
    pub const MOVING: u8 = 46;
    /// 1 locks the EEPROM area (addresses below 24) until power-off.
    pub const LOCK: u8 = 47;
    /// EEPROM: the addresses below this one.
    pub const RAM_START: u8 = 24;
    /// Size of the table [bytes] (the MX-64/106's ends at Goal Acceleration, 73).
    pub const TABLE_SIZE: usize = 74;
}

/// Broadcast ID: no status is returned, except to a Bulk Read.
pub const BROADCAST: u8 = 0xFE;
/// Largest packet: `FF FF ID LEN` and LEN ≤ 255 bytes [bytes].
pub const MAX_PACKET: usize = 4 + 255;
/// Largest parameter count (LEN − 2).
pub const MAX_PARAMS: usize = 253;

/// Moving Speed / Present Speed in wheel mode: 0.114 rpm per unit, in rad/s.
pub const SPEED_UNIT: f64 = 0.114 * std::f64::consts::TAU / 60.0;
/// Largest speed magnitude [units] (bits 0–9); bit 10 is the direction.
pub const SPEED_MAX: u16 = 1023;
/// Bit 10 of Moving Speed / Present Speed: clockwise (Present Position decreasing).
pub const SPEED_CW: u16 = 1024;
/// Present Position: 4096 ticks per turn, 0–4095, in rad.
pub const POSITION_UNIT: f64 = std::f64::consts::TAU / 4096.0;
/// Ticks per turn.
pub const TICKS_PER_TURN: i32 = 4096;
/// Return Delay Time unit [s].
pub const RETURN_DELAY_UNIT: f64 = 2e-6;
/// What a stock servo ships with: ID 1, Baud Rate 34 (57142 bps), Return Delay 250 (500 µs),
/// Status Return Level 2, Shutdown 36 (overheating, overload), Torque Limit 1023.
pub const STOCK_ID: u8 = 1;
pub const STOCK_BAUD_REGISTER: u8 = 34;
pub const STOCK_RETURN_DELAY: u8 = 250;
pub const STOCK_SHUTDOWN: u8 = 0x24;
pub const TORQUE_LIMIT_MAX: u16 = 1023;

/// The bit rate of a Baud Rate register value [bps]; `None` for an undefined value (253–255).
///
/// ```
/// # use pam_station::link::dxl1::baud_from_register;
/// assert_eq!(baud_from_register(1), Some(1_000_000));
/// assert_eq!(baud_from_register(34), Some(57_142)); // as shipped
/// assert_eq!(baud_from_register(252), Some(3_000_000));
/// assert_eq!(baud_from_register(253), None);
/// ```
pub fn baud_from_register(value: u8) -> Option<u32> {
    match value {
        0..=249 => Some(2_000_000 / (u32::from(value) + 1)),
        250 => Some(2_250_000),
        251 => Some(2_500_000),
        252 => Some(3_000_000),
        _ => None,
    }
}

/// The standard rates a host asks for, each with the register value that gives it (the
/// e-manual's table: 57600 is really 57142, 115200 is 117647, within a UART's tolerance).
pub const STANDARD_BAUDS: [(u32, u8); 12] = [
    (9_600, 207),
    (19_200, 103),
    (57_600, 34),
    (115_200, 16),
    (200_000, 9),
    (250_000, 7),
    (400_000, 4),
    (500_000, 3),
    (1_000_000, 1),
    (2_250_000, 250),
    (2_500_000, 251),
    (3_000_000, 252),
];

/// The Baud Rate register value for a host rate [bps]: an exact value of the formula, or a
/// standard rate of [`STANDARD_BAUDS`]; `None` otherwise.
///
/// ```
/// # use pam_station::link::dxl1::register_for_baud;
/// assert_eq!(register_for_baud(1_000_000), Some(1));
/// assert_eq!(register_for_baud(57_600), Some(34));
/// assert_eq!(register_for_baud(57_142), Some(34));
/// assert_eq!(register_for_baud(123_456), None);
/// ```
pub fn register_for_baud(bps: u32) -> Option<u8> {
    if let Some((_, r)) = STANDARD_BAUDS.iter().find(|(b, _)| *b == bps) {
        return Some(*r);
    }
    (0..=252u8).find(|&r| baud_from_register(r) == Some(bps))
}

/// Whether a UART at `host` bps talks to one at `servo` bps: within 3 % of each other.
pub fn bauds_match(host: u32, servo: u32) -> bool {
    let (h, s) = (f64::from(host), f64::from(servo));
    s > 0.0 && ((h - s) / s).abs() <= 0.03
}

/// A speed [rad/s] as a wheel-mode Moving Speed value: the magnitude in 0.114 rpm (rounded) in
/// bits 0–9, bit 10 set for clockwise (negative: Present Position decreasing). `None` when it
/// is not finite or beyond 1023 units (12.2 rad/s): never wrapped or saturated.
///
/// ```
/// # use pam_station::link::dxl1::{speed_to_register, SPEED_UNIT};
/// assert_eq!(speed_to_register(1.0), Some(84));
/// assert_eq!(speed_to_register(-1.0), Some(1024 + 84));
/// assert_eq!(speed_to_register(1023.0 * SPEED_UNIT), Some(1023));
/// assert_eq!(speed_to_register(1024.0 * SPEED_UNIT), None);
/// assert_eq!(speed_to_register(f64::NAN), None);
/// ```
pub fn speed_to_register(v: f64) -> Option<u16> {
    let r = (v.abs() / SPEED_UNIT).round();
    if !(r.is_finite() && r <= f64::from(SPEED_MAX)) {
        return None;
    }
    // r ≤ 1023: exact as u16. A negative zero is no speed, not a clockwise one.
    let m = r as u16;
    Some(if v < 0.0 && m > 0 { m | SPEED_CW } else { m })
}

/// A Present Speed (or Moving Speed) value as a signed speed [units of 0.114 rpm]: positive
/// counter-clockwise (Present Position increasing). Bits above 10 are ignored.
///
/// ```
/// # use pam_station::link::dxl1::signed_speed;
/// assert_eq!(signed_speed(100), 100);
/// assert_eq!(signed_speed(1024 + 100), -100);
/// assert_eq!(signed_speed(1024), 0);
/// ```
pub fn signed_speed(raw: u16) -> i32 {
    let m = i32::from(raw & SPEED_MAX);
    if raw & SPEED_CW != 0 {
        -m
    } else {
        m
    }
}

/// The continuous position [ticks] of a Present Position reading `raw` (0–4095, one turn),
/// taking the turn nearest the previous continuous position `prev`: the servo moves well under
/// half a turn between two cycles (6.6 rad/s is 17 ticks per 4 ms), so the unwrapped position
/// follows it across turns. `None` for a reading beyond one turn.
///
/// ```
/// # use pam_station::link::dxl1::unwrap_position;
/// assert_eq!(unwrap_position(4090, 5), Some(4101)); // across 4095 → 0, forward
/// assert_eq!(unwrap_position(3, 4093), Some(-3));   // and back
/// assert_eq!(unwrap_position(-8192 + 10, 20), Some(-8192 + 20));
/// assert_eq!(unwrap_position(0, 4096), None);
/// ```
pub fn unwrap_position(prev: i32, raw: u16) -> Option<i32> {
    let raw = i64::from(raw);
    if raw >= i64::from(TICKS_PER_TURN) {
        return None;
    }
    let t = i64::from(TICKS_PER_TURN);
    let prev = i64::from(prev);
    // The step from prev's position in its turn to raw, folded into [−2048, 2048).
    let step = (raw - prev.rem_euclid(t) + t / 2).rem_euclid(t) - t / 2;
    i32::try_from(prev + step).ok()
}

/// Checksum of a packet's `ID LEN INST/ERR params` bytes: the complement of their sum's low
/// byte.
///
/// ```
/// # use pam_station::link::dxl1::checksum;
/// // The e-manual's ping of ID 1: FF FF 01 02 01 FB.
/// assert_eq!(checksum(&[0x01, 0x02, 0x01]), 0xFB);
/// ```
pub fn checksum(body: &[u8]) -> u8 {
    !body.iter().fold(0u8, |s, &b| s.wrapping_add(b))
}

/// Builds a packet for `id` with `instruction` (or, for a status packet, its error byte) and
/// `params` into `out`; returns its length, or `None` if the params exceed [`MAX_PARAMS`].
pub fn encode(id: u8, instruction: u8, params: &[u8], out: &mut [u8; MAX_PACKET]) -> Option<usize> {
    if params.len() > MAX_PARAMS {
        return None;
    }
    let n = params.len();
    out[0] = 0xFF;
    out[1] = 0xFF;
    out[2] = id;
    // n ≤ 253: LEN ≤ 255.
    out[3] = (n + 2) as u8;
    out[4] = instruction;
    out[5..5 + n].copy_from_slice(params);
    out[5 + n] = checksum(&out[2..5 + n]);
    Some(6 + n)
}

/// A ping of `id`.
pub fn ping(id: u8, out: &mut [u8; MAX_PACKET]) -> usize {
    // Never too long.
    encode(id, inst::PING, &[], out).unwrap_or(0)
}

/// A Read of `len` bytes at `addr` from `id`.
pub fn read(id: u8, addr: u8, len: u8, out: &mut [u8; MAX_PACKET]) -> usize {
    encode(id, inst::READ, &[addr, len], out).unwrap_or(0)
}

/// A Write of `data` at `addr` to `id`; `None` if `data` is longer than 252 bytes.
pub fn write(id: u8, addr: u8, data: &[u8], out: &mut [u8; MAX_PACKET]) -> Option<usize> {
    let n = data.len();
    if n + 1 > MAX_PARAMS {
        return None;
    }
    out[0] = 0xFF;
    out[1] = 0xFF;
    out[2] = id;
    // n ≤ 252: LEN ≤ 255.
    out[3] = (n + 3) as u8;
    out[4] = inst::WRITE;
    out[5] = addr;
    out[6..6 + n].copy_from_slice(data);
    out[6 + n] = checksum(&out[2..6 + n]);
    Some(7 + n)
}

/// A Sync Write (broadcast) of `len` bytes at `addr`, to each servo of `ids` the bytes
/// `data[k·len..(k+1)·len]`; `None` if it does not fit a packet or `data` is not `ids.len()·len`
/// bytes long. Params: address, L, then per servo its ID and L bytes.
pub fn sync_write(
    addr: u8,
    len: u8,
    ids: &[u8],
    data: &[u8],
    out: &mut [u8; MAX_PACKET],
) -> Option<usize> {
    let l = usize::from(len);
    let n = 2 + ids.len() * (1 + l);
    if n > MAX_PARAMS || data.len() != ids.len() * l {
        return None;
    }
    out[0] = 0xFF;
    out[1] = 0xFF;
    out[2] = BROADCAST;
    out[3] = (n + 2) as u8;
    out[4] = inst::SYNC_WRITE;
    out[5] = addr;
    out[6] = len;
    let mut i = 7;
    for (k, &id) in ids.iter().enumerate() {
        out[i] = id;
        out[i + 1..i + 1 + l].copy_from_slice(&data[k * l..(k + 1) * l]);
        i += 1 + l;
    }
    out[i] = checksum(&out[2..i]);
    Some(i + 1)
}

/// A Bulk Read (broadcast) of `len` bytes at `addr` from each servo of `ids`, in that order;
/// `None` if it does not fit. Params: 0x00, then per servo L, ID, address. Each listed servo
/// answers with its own status packet, in the order listed.
pub fn bulk_read(addr: u8, len: u8, ids: &[u8], out: &mut [u8; MAX_PACKET]) -> Option<usize> {
    let n = 1 + 3 * ids.len();
    if n > MAX_PARAMS {
        return None;
    }
    out[0] = 0xFF;
    out[1] = 0xFF;
    out[2] = BROADCAST;
    out[3] = (n + 2) as u8;
    out[4] = inst::BULK_READ;
    out[5] = 0x00;
    let mut i = 6;
    for &id in ids {
        out[i..i + 3].copy_from_slice(&[len, id, addr]);
        i += 3;
    }
    out[i] = checksum(&out[2..i]);
    Some(i + 1)
}

/// One entry of a Bulk Read request: the servo, and the `len` bytes at `addr` it is to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BulkEntry {
    pub id: u8,
    pub addr: u8,
    pub len: u8,
}

/// The entries of a Bulk Read's params (`0x00`, then L, ID, address per servo), or `None` when
/// they are not in that shape. Allocation-free: an iterator over the params.
pub fn bulk_entries(params: &[u8]) -> Option<impl Iterator<Item = BulkEntry> + '_> {
    let rest = params.strip_prefix(&[0x00])?;
    (rest.len() % 3 == 0).then(|| {
        rest.chunks_exact(3).map(|c| BulkEntry {
            len: c[0],
            id: c[1],
            addr: c[2],
        })
    })
}

/// The entries of a Sync Write's params (address, L, then ID and L bytes per servo): the
/// address, and an iterator over (ID, data); `None` when they are not in that shape.
pub fn sync_write_entries(params: &[u8]) -> Option<(u8, impl Iterator<Item = (u8, &[u8])>)> {
    let (&addr, rest) = params.split_first()?;
    let (&len, rest) = rest.split_first()?;
    let stride = 1 + usize::from(len);
    (len > 0 && rest.len() % stride == 0)
        .then(|| (addr, rest.chunks_exact(stride).map(|c| (c[0], &c[1..]))))
}

/// Decoder statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    pub packets: u64,
    pub checksum_errors: u64,
    pub format_errors: u64,
    /// Bytes skipped while looking for a header.
    pub skipped: u64,
}

/// One decoded packet: the ID, the instruction (in a status packet, the error byte), and the
/// params.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<'a> {
    pub id: u8,
    pub instruction: u8,
    pub params: &'a [u8],
}

impl Packet<'_> {
    /// Read as a status packet: the error bits.
    pub fn error(&self) -> StatusError {
        StatusError(self.instruction)
    }
}

/// A streaming decoder: finds `FF FF` and an ID, takes LEN bytes, checks the checksum.
#[derive(Debug, Clone)]
pub struct Decoder {
    raw: [u8; MAX_PACKET],
    len: usize,
    pub counters: Counters,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    pub fn new() -> Self {
        Self {
            raw: [0; MAX_PACKET],
            len: 0,
            counters: Counters::default(),
        }
    }

    /// Drops any partial packet (the counters stay). A request/reply bus calls this before each
    /// request, so a corrupted LEN cannot swallow the next replies.
    pub fn reset(&mut self) {
        self.len = 0;
    }

    /// Feeds one byte; returns a packet when one completes with a valid checksum.
    pub fn push(&mut self, b: u8) -> Option<Packet<'_>> {
        match self.len {
            0 | 1 => {
                if b == 0xFF {
                    self.raw[self.len] = b;
                    self.len += 1;
                } else {
                    self.counters.skipped += self.len as u64 + 1;
                    self.len = 0;
                }
                return None;
            }
            2 => {
                // FF FF FF: the last two may still begin a header (the SDK skips it alike).
                if b == 0xFF {
                    self.counters.skipped += 1;
                } else {
                    self.raw[2] = b;
                    self.len = 3;
                }
                return None;
            }
            3 => {
                // LEN counts the instruction (or error) and the checksum: at least 2.
                if b < 2 {
                    self.counters.format_errors += 1;
                    self.len = 0;
                    return None;
                }
                self.raw[3] = b;
                self.len = 4;
                return None;
            }
            _ => {}
        }
        self.raw[self.len] = b;
        self.len += 1;
        let total = 4 + usize::from(self.raw[3]);
        if self.len < total {
            return None;
        }
        self.len = 0;
        if checksum(&self.raw[2..total - 1]) != self.raw[total - 1] {
            self.counters.checksum_errors += 1;
            return None;
        }
        self.counters.packets += 1;
        Some(Packet {
            id: self.raw[2],
            instruction: self.raw[4],
            params: &self.raw[5..total - 1],
        })
    }
}

/// The error byte of a Protocol 1.0 status packet: one bit per error (CONVENTIONS §6.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatusError(pub u8);

impl StatusError {
    pub const INPUT_VOLTAGE: u8 = 0x01;
    pub const ANGLE_LIMIT: u8 = 0x02;
    pub const OVERHEATING: u8 = 0x04;
    pub const RANGE: u8 = 0x08;
    pub const CHECKSUM: u8 = 0x10;
    pub const OVERLOAD: u8 = 0x20;
    pub const INSTRUCTION: u8 = 0x40;

    const NAMES: [(u8, &'static str); 7] = [
        (Self::INPUT_VOLTAGE, "input voltage"),
        (Self::ANGLE_LIMIT, "angle limit"),
        (Self::OVERHEATING, "overheating"),
        (Self::RANGE, "range"),
        (Self::CHECKSUM, "checksum"),
        (Self::OVERLOAD, "overload"),
        (Self::INSTRUCTION, "instruction"),
    ];

    pub fn is_ok(&self) -> bool {
        self.0 == 0
    }

    /// The names of the bits set, in bit order; bit 7, undefined, is "unknown (bit 7)".
    ///
    /// ```
    /// # use pam_station::link::dxl1::StatusError;
    /// let names: Vec<_> = StatusError(0x24).names().collect();
    /// assert_eq!(names, ["overheating", "overload"]);
    /// ```
    pub fn names(&self) -> impl Iterator<Item = &'static str> {
        let b = self.0;
        Self::NAMES
            .into_iter()
            .filter(move |(bit, _)| b & bit != 0)
            .map(|(_, n)| n)
            .chain((b & 0x80 != 0).then_some("unknown (bit 7)"))
    }

    /// Writes the names joined by ", " into `out` (no allocation), or "none"; returns the text.
    pub fn describe<'a>(&self, out: &'a mut [u8; 96]) -> &'a str {
        let mut n = 0;
        let mut push = |s: &str, n: &mut usize| {
            let b = s.as_bytes();
            out[*n..*n + b.len()].copy_from_slice(b);
            *n += b.len();
        };
        if self.0 == 0 {
            push("none", &mut n);
        }
        for (i, name) in self.names().enumerate() {
            if i > 0 {
                push(", ", &mut n);
            }
            push(name, &mut n);
        }
        // Only ASCII was written; the longest text (all eight) is 89 bytes.
        std::str::from_utf8(&out[..n]).unwrap_or("")
    }
}

impl std::fmt::Display for StatusError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut buf = [0u8; 96];
        f.write_str(self.describe(&mut buf))
    }
}

/// The time one 250 Hz cycle of `servos` servos takes on the wire under 1.0 [s]: the Sync Write
/// of Moving Speed (8 + 3 n bytes), the Bulk Read of 4 bytes at 36 (7 + 3 n), and each servo's
/// reply (10 bytes), at 10 bits a byte, plus each reply's return delay `return_delay` [s].
///
/// ```
/// # use pam_station::link::dxl1::cycle_time;
/// // Two servos: 14 + 13 + 20 = 47 bytes; 8.2 ms at the shipped 57142 baud, 0.47 ms at 1 Mbps.
/// assert!((cycle_time(2, 57_142, 0.0) - 8.225e-3).abs() < 1e-5);
/// assert!((cycle_time(2, 1_000_000, 0.0) - 0.47e-3).abs() < 1e-9);
/// ```
pub fn cycle_time(servos: usize, baud: u32, return_delay: f64) -> f64 {
    let bytes = cycle_bytes(servos);
    bytes as f64 * 10.0 / f64::from(baud.max(1)) + servos as f64 * return_delay
}

/// The bytes on the wire of one 1.0 cycle of `servos` servos ([`cycle_time`]).
pub fn cycle_bytes(servos: usize) -> usize {
    let n = servos;
    // Sync Write: FF FF FE LEN 83 addr L (ID lo hi)×n CHK; Bulk Read: FF FF FE LEN 92 00
    // (L ID addr)×n CHK; each reply: FF FF ID 06 ERR 4 bytes CHK.
    (8 + 3 * n) + (7 + 3 * n) + 10 * n
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_all(d: &mut Decoder, bytes: &[u8]) -> Vec<(u8, u8, Vec<u8>)> {
        let mut v = Vec::new();
        for &b in bytes {
            if let Some(p) = d.push(b) {
                v.push((p.id, p.instruction, p.params.to_vec()));
            }
        }
        v
    }

    /// The e-manual's Protocol 1.0 examples, byte for byte.
    #[test]
    fn e_manual_examples() {
        let mut out = [0u8; MAX_PACKET];
        // Ping ID 1 and its status (no error, no params).
        let n = ping(1, &mut out);
        assert_eq!(out[..n], [0xFF, 0xFF, 0x01, 0x02, 0x01, 0xFB]);
        let n = encode(1, 0, &[], &mut out).unwrap();
        assert_eq!(out[..n], [0xFF, 0xFF, 0x01, 0x02, 0x00, 0xFC]);
        // Read the internal temperature (address 43, 1 byte) of ID 1, and its status: 32 °C.
        let n = read(1, 43, 1, &mut out);
        assert_eq!(out[..n], [0xFF, 0xFF, 0x01, 0x04, 0x02, 0x2B, 0x01, 0xCC]);
        let n = encode(1, 0, &[0x20], &mut out).unwrap();
        assert_eq!(out[..n], [0xFF, 0xFF, 0x01, 0x03, 0x00, 0x20, 0xDB]);
        // The e-manual's "set the ID to 1", by broadcast: 1 at address 3.
        let n = write(BROADCAST, reg::ID, &[1], &mut out).unwrap();
        assert_eq!(out[..n], [0xFF, 0xFF, 0xFE, 0x04, 0x03, 0x03, 0x01, 0xF6]);
        // Sync Write: Goal Position and Moving Speed (4 bytes at 30) of IDs 0–3.
        let data = [
            0x10, 0x00, 0x50, 0x01, // ID 0
            0x20, 0x02, 0x60, 0x03, // ID 1
            0x30, 0x00, 0x70, 0x01, // ID 2
            0x20, 0x02, 0x80, 0x03, // ID 3
        ];
        let n = sync_write(30, 4, &[0, 1, 2, 3], &data, &mut out).unwrap();
        assert_eq!(
            out[..n],
            [
                0xFF, 0xFF, 0xFE, 0x18, 0x83, 0x1E, 0x04, 0x00, 0x10, 0x00, 0x50, 0x01, 0x01, 0x20,
                0x02, 0x60, 0x03, 0x02, 0x30, 0x00, 0x70, 0x01, 0x03, 0x20, 0x02, 0x80, 0x03, 0x12
            ]
        );
        // Bulk Read (MX): 2 bytes at 30 from ID 1, 2 bytes at 36 from ID 2.
        let mut out2 = [0u8; MAX_PACKET];
        let p = [0x00, 0x02, 0x01, 0x1E, 0x02, 0x02, 0x24];
        let n = encode(BROADCAST, inst::BULK_READ, &p, &mut out2).unwrap();
        assert_eq!(
            out2[..n],
            [0xFF, 0xFF, 0xFE, 0x09, 0x92, 0x00, 0x02, 0x01, 0x1E, 0x02, 0x02, 0x24, 0x1D]
        );
    }

    /// The station's cycle, byte for byte as ROBOTIS's SDK (dynamixel-sdk 3.7.31,
    /// `syncWriteTxOnly` and `bulkReadTx` of its Protocol 1.0 handler) writes it.
    #[test]
    fn cycle_packets_match_robotis_sdk() {
        let mut out = [0u8; MAX_PACKET];
        let n = sync_write(
            reg::MOVING_SPEED,
            2,
            &[1, 2],
            &[0x54, 0, 0x54, 0x04],
            &mut out,
        )
        .unwrap();
        assert_eq!(
            out[..n],
            [0xFF, 0xFF, 0xFE, 0x0A, 0x83, 0x20, 0x02, 0x01, 0x54, 0x00, 0x02, 0x54, 0x04, 0xA3]
        );
        let n = bulk_read(reg::PRESENT_POSITION, 4, &[1, 2], &mut out).unwrap();
        assert_eq!(
            out[..n],
            [0xFF, 0xFF, 0xFE, 0x09, 0x92, 0x00, 0x04, 0x01, 0x24, 0x04, 0x02, 0x24, 0x13]
        );
    }

    #[test]
    fn bulk_read_builder_and_entries_agree() {
        let mut out = [0u8; MAX_PACKET];
        let n = bulk_read(reg::PRESENT_POSITION, 4, &[1, 2], &mut out).unwrap();
        let mut d = Decoder::new();
        let got = decode_all(&mut d, &out[..n]);
        assert_eq!(got.len(), 1);
        let (id, ins, params) = &got[0];
        assert_eq!((*id, *ins), (BROADCAST, inst::BULK_READ));
        let e: Vec<_> = bulk_entries(params).unwrap().collect();
        assert_eq!(
            e,
            [
                BulkEntry {
                    id: 1,
                    addr: 36,
                    len: 4
                },
                BulkEntry {
                    id: 2,
                    addr: 36,
                    len: 4
                }
            ]
        );
        assert!(bulk_entries(&[0x01, 4, 1, 36]).is_none(), "first byte 0");
        assert!(bulk_entries(&[0x00, 4, 1]).is_none(), "whole entries");
    }

    #[test]
    fn sync_write_builder_and_entries_agree() {
        let mut out = [0u8; MAX_PACKET];
        let n = sync_write(
            reg::MOVING_SPEED,
            2,
            &[1, 2],
            &[84, 0, 0x54, 0x04],
            &mut out,
        )
        .unwrap();
        let mut d = Decoder::new();
        let got = decode_all(&mut d, &out[..n]);
        let (addr, e) = sync_write_entries(&got[0].2).unwrap();
        assert_eq!(addr, reg::MOVING_SPEED);
        let e: Vec<_> = e.map(|(id, d)| (id, d.to_vec())).collect();
        assert_eq!(e, [(1, vec![84, 0]), (2, vec![0x54, 0x04])]);
        assert!(
            sync_write(32, 2, &[1, 2], &[0; 3], &mut out).is_none(),
            "data length"
        );
        assert!(
            sync_write(32, 2, &[0; 90], &[0; 180], &mut out).is_none(),
            "too long"
        );
        assert!(sync_write_entries(&[32, 2, 1, 0]).is_none());
        assert!(sync_write_entries(&[32, 0]).is_none(), "L = 0");
    }

    #[test]
    fn status_errors_by_name() {
        let all: Vec<_> = StatusError(0xFF).names().collect();
        assert_eq!(
            all,
            [
                "input voltage",
                "angle limit",
                "overheating",
                "range",
                "checksum",
                "overload",
                "instruction",
                "unknown (bit 7)"
            ]
        );
        assert_eq!(StatusError(0x20).to_string(), "overload");
        assert_eq!(StatusError(0).to_string(), "none");
        assert_eq!(StatusError(0x41).to_string(), "input voltage, instruction");
        assert!(StatusError(0).is_ok() && !StatusError(0x08).is_ok());
    }

    #[test]
    fn speeds_fit_the_register_or_are_refused() {
        let u = SPEED_UNIT;
        assert_eq!(speed_to_register(0.0), Some(0));
        assert_eq!(speed_to_register(-0.0), Some(0));
        assert_eq!(speed_to_register(-0.4 * u), Some(0), "rounds to no speed");
        assert_eq!(speed_to_register(-1023.0 * u), Some(2047));
        assert_eq!(speed_to_register(-1023.6 * u), None);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300] {
            assert_eq!(speed_to_register(bad), None, "{bad}");
        }
        // Round trips through the signed reading, every value.
        for r in 0..=2047u16 {
            let s = signed_speed(r);
            if r == SPEED_CW {
                assert_eq!(s, 0);
                continue;
            }
            assert_eq!(speed_to_register(f64::from(s) * u), Some(r), "{r}");
        }
        // 6.6 rad/s, the MX-64's no-load speed, is 553 units.
        assert_eq!(speed_to_register(6.6), Some(553));
    }

    #[test]
    fn positions_unwrap_across_turns() {
        // A joint turning forward for three turns at 17 ticks a cycle, then back.
        let mut cont = 4000i32;
        let mut truth = 4000i64;
        for step in [17i64, -17] {
            for _ in 0..800 {
                truth += step;
                let raw = truth.rem_euclid(4096) as u16;
                cont = unwrap_position(cont, raw).unwrap();
                assert_eq!(i64::from(cont), truth);
            }
        }
        // Half a turn less a tick either way is followed; the extremes do not overflow.
        assert_eq!(unwrap_position(0, 2047), Some(2047));
        assert_eq!(unwrap_position(0, 2049), Some(-2047));
        assert_eq!(unwrap_position(i32::MAX, 0), None);
        assert!(unwrap_position(i32::MIN, 0).is_some());
    }

    #[test]
    fn baud_register_round_trips() {
        for r in 0..=252u8 {
            let b = baud_from_register(r).unwrap();
            let back = register_for_baud(b).unwrap();
            assert_eq!(baud_from_register(back), Some(b), "{r}");
        }
        for (b, r) in STANDARD_BAUDS {
            assert!(bauds_match(b, baud_from_register(r).unwrap()), "{b}");
        }
        assert!(!bauds_match(57_600, 1_000_000));
        assert!(!bauds_match(9600, 0));
    }

    #[test]
    fn cycle_budget_of_two_servos() {
        // CONVENTIONS §6.2: about 48 bytes, 8.3 ms at 57142 baud, more than the 4 ms cycle.
        assert_eq!(cycle_bytes(2), 47);
        assert!(cycle_time(2, 57_142, 0.0) > 4e-3);
        assert!(cycle_time(2, 1_000_000, 0.0) < 1e-3);
        // The shipped 500 µs return delay costs 1 ms more.
        let d = cycle_time(2, 1_000_000, 500e-6) - cycle_time(2, 1_000_000, 0.0);
        assert!((d - 1e-3).abs() < 1e-12);
    }

    /// Random packets between random garbage: every packet whose header the garbage left whole
    /// decodes, exactly.
    #[test]
    fn seeded_random_round_trips_and_garbage() {
        let mut s = 11u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        let mut d = Decoder::new();
        let mut out = [0u8; MAX_PACKET];
        let mut sent = 0;
        for _ in 0..20_000 {
            for _ in 0..(next() % 6) {
                let g = [0xFF, 0x00, next() as u8][(next() % 3) as usize];
                let _ = d.push(g);
            }
            // A partial packet from the garbage is dropped as a request/reply bus does.
            d.reset();
            let len = (next() % 60) as usize;
            let params: Vec<u8> = (0..len)
                .map(|_| [0xFF, next() as u8][(next() % 2) as usize])
                .collect();
            let id = (next() % 254) as u8;
            let ins = next() as u8;
            let n = encode(id, ins, &params, &mut out).unwrap();
            sent += 1;
            let got = decode_all(&mut d, &out[..n]);
            assert_eq!(got, [(id, ins, params)]);
        }
        assert_eq!(d.counters.packets, sent);
    }

    #[test]
    fn decoder_never_panics_on_ten_million_random_bytes() {
        let mut d = Decoder::new();
        let mut s = 1234u64;
        let mut packets = 0u64;
        for _ in 0..10_000_000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let b = (s >> 56) as u8;
            // Biased toward header bytes and short lengths, so that every path is taken.
            let b = match (s >> 40) % 5 {
                0 => 0xFF,
                1 => b % 8,
                _ => b,
            };
            if let Some(p) = d.push(b) {
                packets += 1;
                assert!(p.params.len() <= MAX_PARAMS);
                // Parsing any decoded packet as a Bulk Read or Sync Write never panics either.
                let _ = bulk_entries(p.params).map(|e| e.count());
                let _ = sync_write_entries(p.params).map(|(_, e)| e.count());
                let _ = p.error().to_string();
            }
        }
        let c = d.counters;
        assert!(
            c.checksum_errors > 1000 && c.format_errors > 1000 && packets > 10,
            "{c:?}"
        );
        // After the garbage, the next valid packet decodes.
        d.reset();
        let mut out = [0u8; MAX_PACKET];
        let n = ping(1, &mut out);
        assert_eq!(decode_all(&mut d, &out[..n]).len(), 1);
    }
}
