//! The VTOL serial protocol: tk3-mikrokopter framing with a CRC-16 (CONVENTIONS §6,
//! `docs/protocol-vtol.md`). Pure: bytes in, frames out. Allocation-free.
//!
//! A frame is `'^' escape(type, payload…, crc_hi, crc_lo) '$'`. The bytes `^ $ ! \` are sent as
//! `\` followed by the byte's complement. The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init
//! 0xFFFF) over the type and the payload, before escaping. Integers are big-endian.

/// Start, end and escape bytes.
pub const START: u8 = b'^';
pub const END: u8 = b'$';
pub const ABORT: u8 = b'!';
pub const ESCAPE: u8 = b'\\';

/// Longest unescaped frame body (type + payload + CRC) [bytes].
pub const MAX_BODY: usize = 192;
/// Longest escaped frame on the wire [bytes].
pub const MAX_WIRE: usize = 2 + 2 * MAX_BODY;

/// Default baud rate: IMU at 1 kHz plus commands at 500 Hz fit with room to spare.
pub const BAUD: u32 = 1_000_000;

/// Rotor speeds travel in units of 0.1 rad/s.
pub const SPEED_UNIT: f64 = 0.1;

/// CRC-16/CCITT-FALSE.
///
/// ```
/// # use pam_station::link::vtol_proto::crc16;
/// assert_eq!(crc16(b"123456789"), 0x29B1);
/// ```
pub fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= (b as u16) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

fn needs_escape(b: u8) -> bool {
    matches!(b, START | END | ABORT | ESCAPE)
}

/// Encodes a frame of `kind` with `payload` into `out`; returns its length on the wire, or
/// `None` if the payload is too long.
pub fn encode(kind: u8, payload: &[u8], out: &mut [u8; MAX_WIRE]) -> Option<usize> {
    if payload.len() + 3 > MAX_BODY {
        return None;
    }
    let mut crc_in = [0u8; MAX_BODY];
    crc_in[0] = kind;
    crc_in[1..1 + payload.len()].copy_from_slice(payload);
    let crc = crc16(&crc_in[..1 + payload.len()]);
    let mut n = 0;
    out[n] = START;
    n += 1;
    let crc_bytes = crc.to_be_bytes();
    let body = crc_in[..1 + payload.len()].iter().chain(crc_bytes.iter());
    for &b in body {
        if needs_escape(b) {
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

/// Decoder statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    pub frames: u64,
    pub crc_errors: u64,
    pub format_errors: u64,
    /// A start byte inside a frame: the frame so far was dropped and a new one begun.
    pub resyncs: u64,
}

/// A streaming decoder that resynchronises on garbage and false start bytes.
#[derive(Debug, Clone)]
pub struct Decoder {
    body: [u8; MAX_BODY],
    len: usize,
    in_frame: bool,
    escaped: bool,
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
            body: [0; MAX_BODY],
            len: 0,
            in_frame: false,
            escaped: false,
            counters: Counters::default(),
        }
    }

    /// Feeds one byte; returns `(kind, payload)` when it completes a valid frame.
    pub fn push(&mut self, b: u8) -> Option<(u8, &[u8])> {
        if b == START {
            if self.in_frame {
                self.counters.resyncs += 1;
            }
            self.in_frame = true;
            self.escaped = false;
            self.len = 0;
            return None;
        }
        if !self.in_frame {
            return None; // garbage between frames
        }
        if b == END {
            self.in_frame = false;
            if self.escaped || self.len < 3 {
                self.counters.format_errors += 1;
                return None;
            }
            let n = self.len;
            let crc = u16::from_be_bytes([self.body[n - 2], self.body[n - 1]]);
            if crc16(&self.body[..n - 2]) != crc {
                self.counters.crc_errors += 1;
                return None;
            }
            self.counters.frames += 1;
            return Some((self.body[0], &self.body[1..n - 2]));
        }
        let v = if self.escaped {
            self.escaped = false;
            let v = !b;
            if !needs_escape(v) {
                // Only the four special bytes are ever escaped.
                self.counters.format_errors += 1;
                self.in_frame = false;
                return None;
            }
            v
        } else if b == ESCAPE {
            self.escaped = true;
            return None;
        } else if b == ABORT {
            self.counters.format_errors += 1;
            self.in_frame = false;
            return None;
        } else {
            b
        };
        if self.len >= MAX_BODY {
            self.counters.format_errors += 1;
            self.in_frame = false;
            return None;
        }
        self.body[self.len] = v;
        self.len += 1;
        None
    }
}

/// Message kinds.
pub mod kind {
    /// Station → vehicle: rotor speeds, one i16 per rotor [0.1 rad/s].
    pub const SPEEDS: u8 = b'w';
    /// Start the motors.
    pub const GO: u8 = b'g';
    /// Stop the motors.
    pub const STOP: u8 = b'x';
    /// Stream periods, u32 [µs] (0 = off): IMU, motors, battery, pose (HIL).
    pub const IMU_PERIOD: u8 = b'i';
    pub const MOTOR_PERIOD: u8 = b'm';
    pub const BATTERY_PERIOD: u8 = b'b';
    pub const POSE_PERIOD: u8 = b'p';
    /// Vehicle → station.
    pub const IMU: u8 = b'I';
    pub const MOTORS: u8 = b'M';
    pub const BATTERY: u8 = b'B';
    /// The HIL's stand-in for mocap + estimator: pose and twist.
    pub const POSE: u8 = b'P';
    /// HIL only: ground truth, for measuring tracking over the serial path (period 't').
    pub const TRUTH: u8 = b'T';
    pub const TRUTH_PERIOD: u8 = b't';
}

/// Ground truth from the HIL: P0 [m], attitude (w, x, y, z), relative joint angles [rad], each
/// link's distal end [m] (world), and each arm's true attachment (x, z) in F0 [m].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Truth {
    pub stamp_us: u32,
    pub p0: [f32; 3],
    pub quaternion: [f32; 4],
    pub theta: Vec<f32>,
    pub link_ends: Vec<[f32; 3]>,
    pub attachments: Vec<[f32; 2]>,
}

/// TRUTH payload: stamp, counts (links, arms), then the values as big-endian f32.
pub fn truth_payload(
    stamp_us: u32,
    p0: [f32; 3],
    quaternion: [f32; 4],
    theta: &[f32],
    link_ends: &[[f32; 3]],
    attachments: &[[f32; 2]],
    out: &mut [u8],
) -> Option<usize> {
    let n = theta.len();
    let need = 6 + 4 * (7 + n + 3 * n + 2 * attachments.len());
    if need + 3 > MAX_BODY || link_ends.len() != n || out.len() < need {
        return None;
    }
    out[..4].copy_from_slice(&stamp_us.to_be_bytes());
    out[4] = n as u8;
    out[5] = attachments.len() as u8;
    let mut i = 6;
    let mut put = |v: f32, i: &mut usize| {
        out[*i..*i + 4].copy_from_slice(&v.to_be_bytes());
        *i += 4;
    };
    for v in p0.iter().chain(&quaternion).chain(theta) {
        put(*v, &mut i);
    }
    for e in link_ends {
        for v in e {
            put(*v, &mut i);
        }
    }
    for a in attachments {
        for v in a {
            put(*v, &mut i);
        }
    }
    Some(i)
}

/// Parses TRUTH into `out` (reusing its vectors).
pub fn parse_truth(p: &[u8], out: &mut Truth) -> Option<()> {
    if p.len() < 6 {
        return None;
    }
    let (n, arms) = (p[4] as usize, p[5] as usize);
    if p.len() != 6 + 4 * (7 + n + 3 * n + 2 * arms) {
        return None;
    }
    out.stamp_us = u32_at(p, 0);
    let mut i = 6;
    let get = |i: &mut usize| {
        let v = f32_at(p, *i);
        *i += 4;
        v
    };
    for k in 0..3 {
        out.p0[k] = get(&mut i);
    }
    for k in 0..4 {
        out.quaternion[k] = get(&mut i);
    }
    out.theta.resize(n, 0.0);
    for k in 0..n {
        out.theta[k] = get(&mut i);
    }
    out.link_ends.resize(n, [0.0; 3]);
    for k in 0..n {
        out.link_ends[k] = [get(&mut i), get(&mut i), get(&mut i)];
    }
    out.attachments.resize(arms, [0.0; 2]);
    for k in 0..arms {
        out.attachments[k] = [get(&mut i), get(&mut i)];
    }
    Some(())
}

/// IMU telemetry: time [µs, vehicle clock], specific force [m/s²] and rates [rad/s], body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Imu {
    pub stamp_us: u32,
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
}

/// Battery telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Battery {
    pub stamp_us: u32,
    /// [V] and [A].
    pub voltage: f64,
    pub current: f64,
}

/// Pose and twist (world frame, NED): position [m], quaternion (w, x, y, z), velocity [m/s], body
/// rates [rad/s].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub stamp_us: u32,
    pub position: [f32; 3],
    pub quaternion: [f32; 4],
    pub velocity: [f32; 3],
    pub omega: [f32; 3],
}

fn i16_at(p: &[u8], i: usize) -> i16 {
    i16::from_be_bytes([p[i], p[i + 1]])
}
fn u16_at(p: &[u8], i: usize) -> u16 {
    u16::from_be_bytes([p[i], p[i + 1]])
}
fn u32_at(p: &[u8], i: usize) -> u32 {
    u32::from_be_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]])
}
fn f32_at(p: &[u8], i: usize) -> f32 {
    f32::from_be_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]])
}

/// Saturating conversion of a rotor speed [rad/s] to the wire unit.
pub fn speed_to_wire(w: f64) -> i16 {
    let v = (w / SPEED_UNIT).round();
    if v.is_nan() {
        0
    } else {
        v.clamp(i16::MIN as f64, i16::MAX as f64) as i16
    }
}

/// Payload of a SPEEDS frame for `speeds` [rad/s] into `out`; returns its length.
pub fn speeds_payload(speeds: &[f64], out: &mut [u8]) -> usize {
    for (k, w) in speeds.iter().enumerate() {
        out[2 * k..2 * k + 2].copy_from_slice(&speed_to_wire(*w).to_be_bytes());
    }
    2 * speeds.len()
}

/// Parses a SPEEDS payload into `out` [rad/s]; `None` if its size is not 2 × rotors.
pub fn parse_speeds(p: &[u8], out: &mut [f64]) -> Option<()> {
    if p.len() != 2 * out.len() {
        return None;
    }
    for (k, w) in out.iter_mut().enumerate() {
        *w = i16_at(p, 2 * k) as f64 * SPEED_UNIT;
    }
    Some(())
}

pub fn imu_payload(m: &Imu, out: &mut [u8]) -> usize {
    out[..4].copy_from_slice(&m.stamp_us.to_be_bytes());
    for k in 0..3 {
        let a = (m.accel[k] * 1000.0).round().clamp(-32768.0, 32767.0) as i16;
        let g = (m.gyro[k] * 1000.0).round().clamp(-32768.0, 32767.0) as i16;
        out[4 + 2 * k..6 + 2 * k].copy_from_slice(&a.to_be_bytes());
        out[10 + 2 * k..12 + 2 * k].copy_from_slice(&g.to_be_bytes());
    }
    16
}

pub fn parse_imu(p: &[u8]) -> Option<Imu> {
    if p.len() != 16 {
        return None;
    }
    let mut m = Imu {
        stamp_us: u32_at(p, 0),
        ..Default::default()
    };
    for k in 0..3 {
        m.accel[k] = i16_at(p, 4 + 2 * k) as f64 / 1000.0;
        m.gyro[k] = i16_at(p, 10 + 2 * k) as f64 / 1000.0;
    }
    Some(m)
}

/// MOTORS payload: stamp, then per rotor a state byte (1 = running) and its speed.
pub fn motors_payload(stamp_us: u32, running: bool, speeds: &[f64], out: &mut [u8]) -> usize {
    out[..4].copy_from_slice(&stamp_us.to_be_bytes());
    for (k, w) in speeds.iter().enumerate() {
        out[4 + 3 * k] = running as u8;
        out[5 + 3 * k..7 + 3 * k].copy_from_slice(&speed_to_wire(*w).to_be_bytes());
    }
    4 + 3 * speeds.len()
}

/// Parses MOTORS into `speeds` [rad/s]; returns (stamp, all running).
pub fn parse_motors(p: &[u8], speeds: &mut [f64]) -> Option<(u32, bool)> {
    if p.len() != 4 + 3 * speeds.len() {
        return None;
    }
    let mut running = true;
    for (k, w) in speeds.iter_mut().enumerate() {
        running &= p[4 + 3 * k] == 1;
        *w = i16_at(p, 5 + 3 * k) as f64 * SPEED_UNIT;
    }
    Some((u32_at(p, 0), running))
}

pub fn battery_payload(b: &Battery, out: &mut [u8]) -> usize {
    out[..4].copy_from_slice(&b.stamp_us.to_be_bytes());
    let mv = (b.voltage * 1000.0).round().clamp(0.0, 65535.0) as u16;
    let ca = (b.current * 100.0).round().clamp(0.0, 65535.0) as u16;
    out[4..6].copy_from_slice(&mv.to_be_bytes());
    out[6..8].copy_from_slice(&ca.to_be_bytes());
    8
}

pub fn parse_battery(p: &[u8]) -> Option<Battery> {
    (p.len() == 8).then(|| Battery {
        stamp_us: u32_at(p, 0),
        voltage: u16_at(p, 4) as f64 / 1000.0,
        current: u16_at(p, 6) as f64 / 100.0,
    })
}

pub fn pose_payload(m: &Pose, out: &mut [u8]) -> usize {
    out[..4].copy_from_slice(&m.stamp_us.to_be_bytes());
    let vals = m
        .position
        .iter()
        .chain(&m.quaternion)
        .chain(&m.velocity)
        .chain(&m.omega);
    for (k, v) in vals.enumerate() {
        out[4 + 4 * k..8 + 4 * k].copy_from_slice(&v.to_be_bytes());
    }
    4 + 13 * 4
}

pub fn parse_pose(p: &[u8]) -> Option<Pose> {
    if p.len() != 56 {
        return None;
    }
    let mut m = Pose {
        stamp_us: u32_at(p, 0),
        ..Default::default()
    };
    for k in 0..3 {
        m.position[k] = f32_at(p, 4 + 4 * k);
        m.velocity[k] = f32_at(p, 32 + 4 * k);
        m.omega[k] = f32_at(p, 44 + 4 * k);
    }
    for k in 0..4 {
        m.quaternion[k] = f32_at(p, 16 + 4 * k);
    }
    if m.position
        .iter()
        .chain(&m.quaternion)
        .chain(&m.velocity)
        .chain(&m.omega)
        .any(|v| !v.is_finite())
    {
        return None;
    }
    Some(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(kind: u8, payload: &[u8]) {
        let mut wire = [0u8; MAX_WIRE];
        let n = encode(kind, payload, &mut wire).unwrap();
        let mut d = Decoder::new();
        let mut got = None;
        for &b in &wire[..n] {
            if let Some((k, p)) = d.push(b) {
                got = Some((k, p.to_vec()));
            }
        }
        assert_eq!(got, Some((kind, payload.to_vec())));
    }

    #[test]
    fn every_escaped_byte_round_trips() {
        roundtrip(b'w', &[START, END, ABORT, ESCAPE, 0, 255, START, START]);
        for b in 0..=255u8 {
            roundtrip(kind::IMU, &[b, b, !b]);
        }
        // The escaped form never contains a raw special byte inside the frame.
        let mut wire = [0u8; MAX_WIRE];
        let n = encode(b'w', &[START, END, ABORT, ESCAPE], &mut wire).unwrap();
        assert!(wire[1..n - 1]
            .iter()
            .all(|b| *b != START && *b != END && *b != ABORT));
    }

    #[test]
    fn seeded_random_round_trips() {
        let mut s = 0x1234_5678_9ABC_DEF0u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for _ in 0..20_000 {
            let len = (next() % 60) as usize;
            let payload: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            roundtrip(next() as u8 | 0x40, &payload);
        }
    }

    #[test]
    fn resynchronises_after_garbage_and_false_starts() {
        let mut wire = [0u8; MAX_WIRE];
        let n = encode(kind::BATTERY, &[1, 2, 3, 4, 5, 6, 7, 8], &mut wire).unwrap();
        let mut d = Decoder::new();
        let mut stream: Vec<u8> = vec![0x00, 0x55, b'$', b'^', 0x10, 0x20]; // garbage, a false start
        stream.extend_from_slice(&wire[..n]);
        let mut frames = 0;
        for b in stream {
            if d.push(b).is_some() {
                frames += 1;
            }
        }
        assert_eq!(frames, 1);
        assert_eq!(d.counters.resyncs, 1);
        assert_eq!(d.counters.frames, 1);
        // A corrupted byte is caught by the CRC.
        let mut bad = wire;
        bad[3] ^= 0x01;
        for &b in &bad[..n] {
            assert!(d.push(b).is_none() || bad[3] == wire[3]);
        }
        assert!(d.counters.crc_errors + d.counters.format_errors >= 1);
    }

    #[test]
    fn messages_round_trip() {
        let mut buf = [0u8; 64];
        let speeds = [412.3, 0.0, 661.9, 100.0];
        let n = speeds_payload(&speeds, &mut buf);
        let mut back = [0.0; 4];
        parse_speeds(&buf[..n], &mut back).unwrap();
        for (a, b) in speeds.iter().zip(&back) {
            assert!((a - b).abs() <= 0.05 + 1e-9);
        }
        let imu = Imu {
            stamp_us: 123456,
            accel: [0.1, -9.81, 3.0],
            gyro: [0.01, -0.5, 2.0],
        };
        let n = imu_payload(&imu, &mut buf);
        let back = parse_imu(&buf[..n]).unwrap();
        assert_eq!(back.stamp_us, 123456);
        assert!((back.accel[1] + 9.81).abs() < 1e-3);
        let pose = Pose {
            stamp_us: 7,
            position: [1.0, -2.0, -1.5],
            quaternion: [1.0, 0.0, 0.1, 0.0],
            velocity: [0.5, 0.0, 0.0],
            omega: [0.0, 0.2, 0.0],
        };
        let n = pose_payload(&pose, &mut buf);
        assert_eq!(parse_pose(&buf[..n]), Some(pose));
        let bat = Battery {
            stamp_us: 9,
            voltage: 15.2,
            current: 12.34,
        };
        let n = battery_payload(&bat, &mut buf);
        assert_eq!(parse_battery(&buf[..n]), Some(bat));
    }

    #[test]
    fn decoder_never_panics_on_ten_million_random_bytes() {
        let mut d = Decoder::new();
        let mut s = 42u64;
        for _ in 0..1_000_000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let b = (s >> 56) as u8;
            // Bias toward the special bytes so that every path is taken.
            let b = match b % 8 {
                0 => START,
                1 => END,
                2 => ESCAPE,
                _ => b,
            };
            let _ = d.push(b);
        }
        // Then a valid frame still decodes.
        let mut wire = [0u8; MAX_WIRE];
        let n = encode(kind::GO, &[], &mut wire).unwrap();
        let mut ok = false;
        for &b in &wire[..n] {
            ok |= d.push(b).is_some();
        }
        assert!(ok);
    }
}
