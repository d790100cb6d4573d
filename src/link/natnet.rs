//! OptiTrack NatNet over UDP: our own decoder (and an encoder, for the HIL and the tests) of the
//! packets a motion-capture client needs, byte-exact in `docs/protocol-natnet.md`.
//!
//! The codec is pure; [`Receiver`] is the I/O thread that listens, selects one rigid body by ID
//! or name, maps it to NED, counts dropped and out-of-order frames, and measures the latency.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::fmt;

/// Message IDs (the first u16 of every packet, little-endian).
pub mod msg {
    pub const CONNECT: u16 = 0;
    pub const SERVER_INFO: u16 = 1;
    pub const REQUEST_MODEL_DEF: u16 = 4;
    pub const MODEL_DEF: u16 = 5;
    pub const FRAME_OF_DATA: u16 = 7;
}

/// Largest packet we accept (NatNet's own limit).
pub const MAX_PACKET: usize = 65_503;

/// Why a packet cannot be decoded: where, and what was being read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NatNetError {
    pub offset: usize,
    pub what: String,
}

impl fmt::Display for NatNetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "NatNet packet: byte {}: {}", self.offset, self.what)
    }
}

impl std::error::Error for NatNetError {}

/// One rigid body of a frame, in the server's coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBody {
    pub id: i32,
    pub position: [f32; 3],
    /// (qx, qy, qz, qw).
    pub orientation: [f32; 4],
    pub mean_error: f32,
    /// Bit 0: tracked in this frame.
    pub params: i16,
}

impl RigidBody {
    pub fn tracked(&self) -> bool {
        self.params & 1 != 0
    }
}

/// A frame of data, as far as a pose client needs it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    pub number: i32,
    pub bodies: Vec<RigidBody>,
    /// Seconds since the server started.
    pub timestamp: f64,
    /// High-resolution clock ticks: mid-exposure of the cameras, data received, transmitted.
    pub mid_exposure: u64,
    pub received: u64,
    pub transmit: u64,
}

impl Frame {
    /// Server-side latency (mid-exposure to transmit) [s], given the clock's frequency [Hz].
    pub fn latency(&self, clock_hz: u64) -> Option<f64> {
        (clock_hz > 0 && self.transmit >= self.mid_exposure)
            .then(|| (self.transmit - self.mid_exposure) as f64 / clock_hz as f64)
    }
}

/// What the server says of itself: its name, NatNet version and its clock's frequency.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerInfo {
    pub name: String,
    pub natnet_version: [u8; 4],
    pub clock_hz: u64,
}

/// A decoded packet.
#[derive(Debug, Clone, PartialEq)]
pub enum Packet {
    Frame(Frame),
    /// Rigid body names and IDs of a model definition.
    ModelDef(Vec<(String, i32)>),
    ServerInfo(ServerInfo),
    /// Any other message ID: ignored by a pose client.
    Other(u16),
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], NatNetError> {
        if self.b.len() - self.at < n {
            return Err(NatNetError {
                offset: self.at,
                what: format!(
                    "truncated reading {what} ({n} bytes, {} left)",
                    self.b.len() - self.at
                ),
            });
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u16(&mut self, what: &str) -> Result<u16, NatNetError> {
        let s = self.take(2, what)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn i16(&mut self, what: &str) -> Result<i16, NatNetError> {
        Ok(self.u16(what)? as i16)
    }
    fn i32(&mut self, what: &str) -> Result<i32, NatNetError> {
        let s = self.take(4, what)?;
        Ok(i32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u32(&mut self, what: &str) -> Result<u32, NatNetError> {
        Ok(self.i32(what)? as u32)
    }
    fn f32(&mut self, what: &str) -> Result<f32, NatNetError> {
        Ok(f32::from_bits(self.u32(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64, NatNetError> {
        let s = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }
    fn f64(&mut self, what: &str) -> Result<f64, NatNetError> {
        Ok(f64::from_bits(self.u64(what)?))
    }
    /// A count that must be non-negative and fit in what is left at `min_size` bytes per item.
    fn count(&mut self, what: &str, min_size: usize) -> Result<usize, NatNetError> {
        let at = self.at;
        let n = self.i32(what)?;
        let left = self.b.len() - self.at;
        if n < 0 || (n as usize).saturating_mul(min_size) > left {
            return Err(NatNetError {
                offset: at,
                what: format!("{what}: {n} does not fit in the {left} bytes left"),
            });
        }
        Ok(n as usize)
    }
    fn cstr(&mut self, what: &str) -> Result<String, NatNetError> {
        let rest = &self.b[self.at..];
        let Some(end) = rest.iter().position(|&c| c == 0) else {
            return Err(NatNetError {
                offset: self.at,
                what: format!("{what}: no terminating NUL"),
            });
        };
        let s = String::from_utf8_lossy(&rest[..end]).into_owned();
        self.at += end + 1;
        Ok(s)
    }
    fn rigid_body(&mut self) -> Result<RigidBody, NatNetError> {
        let id = self.i32("rigid body id")?;
        let mut position = [0.0; 3];
        for p in &mut position {
            *p = self.f32("rigid body position")?;
        }
        let mut orientation = [0.0; 4];
        for q in &mut orientation {
            *q = self.f32("rigid body orientation")?;
        }
        let mean_error = self.f32("rigid body mean error")?;
        let params = self.i16("rigid body params")?;
        Ok(RigidBody {
            id,
            position,
            orientation,
            mean_error,
            params,
        })
    }
}

/// Rigid body size in a frame: id, 7 floats, error, params.
const BODY_BYTES: usize = 4 + 28 + 4 + 2;

/// Decodes one UDP datagram.
pub fn decode(bytes: &[u8]) -> Result<Packet, NatNetError> {
    let mut r = Reader { b: bytes, at: 0 };
    let id = r.u16("message id")?;
    let size = r.u16("payload size")? as usize;
    if bytes.len() - 4 < size {
        return Err(NatNetError {
            offset: 2,
            what: format!(
                "payload size {size}, but the datagram has {} bytes after the header",
                bytes.len() - 4
            ),
        });
    }
    let mut r = Reader {
        b: &bytes[..4 + size],
        at: 4,
    };
    match id {
        msg::FRAME_OF_DATA => {
            let mut f = Frame {
                number: r.i32("frame number")?,
                ..Frame::default()
            };
            for _ in 0..r.count("marker set count", 8)? {
                r.cstr("marker set name")?;
                let n = r.count("marker count", 12)?;
                r.take(12 * n, "marker set positions")?;
            }
            let n = r.count("unlabeled marker count", 12)?;
            r.take(12 * n, "unlabeled markers")?;
            let n = r.count("rigid body count", BODY_BYTES)?;
            f.bodies.reserve(n);
            for _ in 0..n {
                f.bodies.push(r.rigid_body()?);
            }
            for _ in 0..r.count("skeleton count", 8)? {
                r.i32("skeleton id")?;
                for _ in 0..r.count("skeleton rigid body count", BODY_BYTES)? {
                    r.rigid_body()?;
                }
            }
            let n = r.count("labeled marker count", 26)?;
            r.take(26 * n, "labeled markers")?;
            for what in ["force plate", "device"] {
                for _ in 0..r.count(&format!("{what} count"), 8)? {
                    r.i32(&format!("{what} id"))?;
                    for _ in 0..r.count(&format!("{what} channel count"), 4)? {
                        let frames = r.count(&format!("{what} frame count"), 4)?;
                        r.take(4 * frames, &format!("{what} data"))?;
                    }
                }
            }
            r.u32("timecode")?;
            r.u32("timecode subframe")?;
            f.timestamp = r.f64("timestamp")?;
            f.mid_exposure = r.u64("mid-exposure timestamp")?;
            f.received = r.u64("data received timestamp")?;
            f.transmit = r.u64("transmit timestamp")?;
            r.i16("frame params")?;
            r.i32("end of data tag")?;
            Ok(Packet::Frame(f))
        }
        msg::MODEL_DEF => {
            let mut bodies = Vec::new();
            for _ in 0..r.count("dataset count", 4)? {
                match r.i32("dataset type")? {
                    0 => {
                        r.cstr("marker set name")?;
                        for _ in 0..r.count("marker name count", 1)? {
                            r.cstr("marker name")?;
                        }
                    }
                    1 => {
                        let name = r.cstr("rigid body name")?;
                        let id = r.i32("rigid body id")?;
                        r.i32("parent id")?;
                        r.take(12, "rigid body offset")?;
                        let n = r.count("rigid body marker count", 16)?;
                        r.take(16 * n, "rigid body markers")?;
                        bodies.push((name, id));
                    }
                    t => {
                        return Err(NatNetError {
                            offset: r.at - 4,
                            what: format!("description type {t} is not supported (only marker sets 0 and rigid bodies 1)"),
                        })
                    }
                }
            }
            Ok(Packet::ModelDef(bodies))
        }
        msg::SERVER_INFO => {
            let name_bytes = r.take(256, "server name")?;
            let end = name_bytes.iter().position(|&c| c == 0).unwrap_or(256);
            let name = String::from_utf8_lossy(&name_bytes[..end]).into_owned();
            r.take(4, "application version")?;
            let v = r.take(4, "NatNet version")?;
            let clock_hz = r.u64("high-resolution clock frequency")?;
            Ok(Packet::ServerInfo(ServerInfo {
                name,
                natnet_version: [v[0], v[1], v[2], v[3]],
                clock_hz,
            }))
        }
        other => Ok(Packet::Other(other)),
    }
}

fn header(id: u16, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 + payload.len());
    out.extend_from_slice(&id.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// A frame of data with rigid bodies only (no markers, skeletons, plates or devices).
pub fn encode_frame(f: &Frame) -> Vec<u8> {
    let mut p = Vec::with_capacity(64 + BODY_BYTES * f.bodies.len());
    p.extend_from_slice(&f.number.to_le_bytes());
    p.extend_from_slice(&0i32.to_le_bytes()); // marker sets
    p.extend_from_slice(&0i32.to_le_bytes()); // unlabeled markers
    p.extend_from_slice(&(f.bodies.len() as i32).to_le_bytes());
    for b in &f.bodies {
        p.extend_from_slice(&b.id.to_le_bytes());
        for v in b.position.iter().chain(&b.orientation) {
            p.extend_from_slice(&v.to_le_bytes());
        }
        p.extend_from_slice(&b.mean_error.to_le_bytes());
        p.extend_from_slice(&b.params.to_le_bytes());
    }
    for _ in 0..4 {
        p.extend_from_slice(&0i32.to_le_bytes()); // skeletons, labeled markers, plates, devices
    }
    p.extend_from_slice(&0u32.to_le_bytes());
    p.extend_from_slice(&0u32.to_le_bytes());
    p.extend_from_slice(&f.timestamp.to_le_bytes());
    for t in [f.mid_exposure, f.received, f.transmit] {
        p.extend_from_slice(&t.to_le_bytes());
    }
    p.extend_from_slice(&0i16.to_le_bytes());
    p.extend_from_slice(&0i32.to_le_bytes());
    header(msg::FRAME_OF_DATA, &p)
}

/// A model definition naming rigid bodies (no markers).
pub fn encode_model_def(bodies: &[(&str, i32)]) -> Vec<u8> {
    let mut p = Vec::new();
    p.extend_from_slice(&(bodies.len() as i32).to_le_bytes());
    for (name, id) in bodies {
        p.extend_from_slice(&1i32.to_le_bytes());
        p.extend_from_slice(name.as_bytes());
        p.push(0);
        p.extend_from_slice(&id.to_le_bytes());
        p.extend_from_slice(&(-1i32).to_le_bytes());
        p.extend_from_slice(&[0u8; 12]);
        p.extend_from_slice(&0i32.to_le_bytes());
    }
    header(msg::MODEL_DEF, &p)
}

/// The server's description of itself.
pub fn encode_server_info(name: &str, clock_hz: u64) -> Vec<u8> {
    let mut p = vec![0u8; 256];
    let n = name.len().min(255);
    p[..n].copy_from_slice(&name.as_bytes()[..n]);
    p.extend_from_slice(&[1, 0, 0, 0]);
    p.extend_from_slice(&[3, 1, 0, 0]);
    p.extend_from_slice(&clock_hz.to_le_bytes());
    header(msg::SERVER_INFO, &p)
}

/// How the server's axes map to NED (and the rigid body's to the body's FRD).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axes {
    /// Motive's default, Y up: NED = (x, z, −y).
    YUp,
    /// Z up (x forward, y left): NED = (x, −y, −z).
    ZUp,
    /// Already NED.
    Ned,
}

impl Axes {
    /// The rotation taking server coordinates to NED.
    pub fn matrix(&self) -> Matrix3<f64> {
        match self {
            Axes::YUp => Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0),
            Axes::ZUp => Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
            Axes::Ned => Matrix3::identity(),
        }
    }

    /// A rigid body's pose in NED: p_ned = C p, R_ned = C R Cᵀ (the body's axes were aligned with
    /// the server's when the rigid body was defined, so its FRD axes map the same way).
    pub fn to_ned(&self, b: &RigidBody) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let c = self.matrix();
        let p = Vector3::new(
            b.position[0] as f64,
            b.position[1] as f64,
            b.position[2] as f64,
        );
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            b.orientation[3] as f64,
            b.orientation[0] as f64,
            b.orientation[1] as f64,
            b.orientation[2] as f64,
        ));
        let r = c * q.to_rotation_matrix().into_inner() * c.transpose();
        (
            c * p,
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    /// The inverse mapping, for the HIL: a NED pose as the server would send it.
    pub fn from_ned(&self, p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> ([f32; 3], [f32; 4]) {
        let c = self.matrix();
        let ps = c.transpose() * p;
        let r = c.transpose() * q.to_rotation_matrix().into_inner() * c;
        let qs = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let v = qs.coords;
        (
            [ps.x as f32, ps.y as f32, ps.z as f32],
            [v.x as f32, v.y as f32, v.z as f32, v.w as f32],
        )
    }
}

/// Counts frame numbers as they arrive: gaps (dropped frames) and frames not after the last one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounter {
    last: Option<i32>,
    pub received: u64,
    pub dropped: u64,
    pub out_of_order: u64,
}

impl FrameCounter {
    /// Notes a frame number; false if it is not after the last one (discard it).
    pub fn note(&mut self, number: i32) -> bool {
        self.received += 1;
        match self.last {
            Some(last) if number <= last => {
                self.out_of_order += 1;
                false
            }
            Some(last) => {
                self.dropped += (number - last - 1) as u64;
                self.last = Some(number);
                true
            }
            None => {
                self.last = Some(number);
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(n: i32) -> Frame {
        Frame {
            number: n,
            bodies: vec![
                RigidBody {
                    id: 3,
                    position: [0.1, 1.2, -0.3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    mean_error: 0.0002,
                    params: 1,
                },
                RigidBody {
                    id: 7,
                    position: [1.0, 2.0, 3.0],
                    orientation: [0.5, 0.5, 0.5, 0.5],
                    mean_error: 0.0,
                    params: 0,
                },
            ],
            timestamp: 12.5,
            mid_exposure: 1_000_000,
            received: 1_004_000,
            transmit: 1_008_000,
        }
    }

    #[test]
    fn frames_model_defs_and_server_info_round_trip() {
        let f = frame(41);
        assert_eq!(decode(&encode_frame(&f)), Ok(Packet::Frame(f.clone())));
        assert_eq!(f.latency(1_000_000), Some(0.008)); // 8000 ticks of a 1 MHz clock
        let m = encode_model_def(&[("pam", 3), ("wand", 7)]);
        assert_eq!(
            decode(&m),
            Ok(Packet::ModelDef(vec![
                ("pam".into(), 3),
                ("wand".into(), 7)
            ]))
        );
        let s = encode_server_info("hil", 1_000_000_000);
        let Ok(Packet::ServerInfo(info)) = decode(&s) else {
            panic!("server info");
        };
        assert_eq!((info.name.as_str(), info.clock_hz), ("hil", 1_000_000_000));
    }

    /// A frame with every section populated, laid out by hand as the format says.
    #[test]
    fn skips_markers_skeletons_plates_and_devices() {
        let mut p = Vec::new();
        let i = |p: &mut Vec<u8>, v: i32| p.extend_from_slice(&v.to_le_bytes());
        let fl = |p: &mut Vec<u8>, v: f32| p.extend_from_slice(&v.to_le_bytes());
        i(&mut p, 9); // frame
        i(&mut p, 1); // marker sets
        p.extend_from_slice(b"set\0");
        i(&mut p, 2);
        for _ in 0..6 {
            fl(&mut p, 1.0);
        }
        i(&mut p, 1); // unlabeled
        for _ in 0..3 {
            fl(&mut p, 2.0);
        }
        i(&mut p, 1); // rigid bodies
        i(&mut p, 5);
        for v in [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.001] {
            fl(&mut p, v);
        }
        p.extend_from_slice(&1i16.to_le_bytes());
        i(&mut p, 1); // skeletons
        i(&mut p, 11);
        i(&mut p, 1);
        i(&mut p, 12);
        for v in [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            fl(&mut p, v);
        }
        p.extend_from_slice(&0i16.to_le_bytes());
        i(&mut p, 1); // labeled markers
        p.extend_from_slice(&[0u8; 26]);
        for _ in 0..2 {
            i(&mut p, 1); // one plate / device
            i(&mut p, 0);
            i(&mut p, 1); // one channel
            i(&mut p, 2); // two frames
            fl(&mut p, 0.5);
            fl(&mut p, 0.5);
        }
        p.extend_from_slice(&[0u8; 8]); // timecode
        p.extend_from_slice(&3.25f64.to_le_bytes());
        for t in [10u64, 20, 30] {
            p.extend_from_slice(&t.to_le_bytes());
        }
        p.extend_from_slice(&[0u8; 6]);
        let Ok(Packet::Frame(f)) = decode(&header(msg::FRAME_OF_DATA, &p)) else {
            panic!("decodes");
        };
        assert_eq!((f.number, f.bodies.len(), f.bodies[0].id), (9, 1, 5));
        assert_eq!((f.timestamp, f.mid_exposure, f.transmit), (3.25, 10, 30));
    }

    #[test]
    fn truncated_and_lying_packets_are_refused_by_position() {
        let bytes = encode_frame(&frame(1));
        for cut in 0..bytes.len() {
            assert!(decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        // A rigid body count that cannot fit.
        let mut bad = bytes.clone();
        bad[16..20].copy_from_slice(&1_000_000i32.to_le_bytes());
        let e = decode(&bad).unwrap_err();
        assert!(e.what.contains("rigid body count") && e.offset == 16, "{e}");
        // Random bytes never panic.
        let mut rng = crate::sim::rng::Rng::new(3);
        for _ in 0..20_000 {
            let n = (rng.uniform() * 200.0) as usize;
            let mut b: Vec<u8> = (0..n).map(|_| (rng.next_u64() & 0xff) as u8).collect();
            if b.len() >= 4 {
                b[0] = 7;
                b[1] = 0;
            }
            let _ = decode(&b);
        }
    }

    #[test]
    fn axes_map_to_ned_and_back() {
        // Y up: a body 1 m above the origin (y = 1) is at z = −1 in NED; a yaw about Motive's y
        // axis is a yaw about NED's z (down) axis, in the opposite sense.
        let b = RigidBody {
            id: 1,
            position: [0.5, 1.0, 0.25],
            orientation: {
                let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
                [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
            },
            mean_error: 0.0,
            params: 1,
        };
        let (p, q) = Axes::YUp.to_ned(&b);
        assert!((p - Vector3::new(0.5, 0.25, -1.0)).norm() < 1e-6);
        let yaw = q.euler_angles().2;
        assert!(
            (yaw + 0.3).abs() < 1e-6 && q.euler_angles().0.abs() < 1e-6,
            "{yaw}"
        );
        for axes in [Axes::YUp, Axes::ZUp, Axes::Ned] {
            let q0 = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
            let p0 = Vector3::new(0.3, -0.4, -1.1);
            let (ps, qs) = axes.from_ned(&p0, &q0);
            let (p1, q1) = axes.to_ned(&RigidBody {
                id: 1,
                position: ps,
                orientation: qs,
                mean_error: 0.0,
                params: 1,
            });
            assert!(
                (p1 - p0).norm() < 1e-6 && q1.angle_to(&q0) < 1e-6,
                "{axes:?}"
            );
        }
    }

    #[test]
    fn frame_counter_counts_gaps_and_reordering() {
        let mut c = FrameCounter::default();
        for n in [1, 2, 5, 4, 6, 6, 7] {
            c.note(n);
        }
        assert_eq!((c.received, c.dropped, c.out_of_order), (7, 2, 2));
    }
}

/// Which rigid body to follow.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BodySelector {
    Id(i32),
    /// Resolved through the server's model definition (asked for at start and every second until
    /// it answers).
    Name(String),
}

/// Where to listen and what to follow.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceiverConfig {
    /// Local address to bind, e.g. `0.0.0.0:1511` (NatNet's data port) or `127.0.0.1:0`.
    pub local: std::net::SocketAddr,
    /// Multicast group to join (NatNet's default is 239.255.42.99), or unicast when `None`.
    pub multicast: Option<std::net::Ipv4Addr>,
    /// The server's command address (port 1510), for the model definition and its clock.
    pub server: Option<std::net::SocketAddr>,
    pub body: BodySelector,
    pub axes: Axes,
    /// Latency assumed until the server's clock frequency is known [s].
    pub default_latency: f64,
}

/// A pose as the receiver delivers it: NED, stamped with its capture instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapSample {
    pub frame: i32,
    /// Arrival minus the frame's latency.
    pub captured: std::time::Instant,
    pub latency: f64,
    pub p: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
}

/// The receiver's counters.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReceiverStats {
    pub frames: FrameCounter,
    pub decode_errors: u64,
    /// Frames in which the selected body was absent or not tracked.
    pub untracked: u64,
    /// The latest frame's latency [s].
    pub latency: f64,
    /// Poses delivered.
    pub poses: u64,
}

#[derive(Default)]
pub struct Shared {
    latest: Option<MocapSample>,
    stats: ReceiverStats,
    last_error: Option<String>,
}

/// The NatNet client's I/O thread. Poses go to a latest-value slot (read with `try_lock`, so a
/// reader never waits on the thread) and, when asked, to a bounded queue for an estimator.
pub struct Receiver {
    shared: std::sync::Arc<std::sync::Mutex<Shared>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    join: Option<std::thread::JoinHandle<()>>,
    pub local: std::net::SocketAddr,
}

impl Receiver {
    /// Binds, joins the multicast group if any, and starts the thread. `poses`, when given,
    /// receives every delivered pose (a full queue drops it).
    pub fn start(
        cfg: ReceiverConfig,
        poses: Option<crossbeam_channel::Sender<MocapSample>>,
    ) -> std::io::Result<Self> {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::{Arc, Mutex};
        let socket = std::net::UdpSocket::bind(cfg.local)?;
        if let Some(group) = cfg.multicast {
            let iface = match cfg.local.ip() {
                std::net::IpAddr::V4(v4) => v4,
                std::net::IpAddr::V6(_) => std::net::Ipv4Addr::UNSPECIFIED,
            };
            socket.join_multicast_v4(&group, &iface)?;
        }
        socket.set_read_timeout(Some(std::time::Duration::from_millis(100)))?;
        let local = socket.local_addr()?;
        let shared = Arc::new(Mutex::new(Shared::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (sh, st) = (shared.clone(), stop.clone());
        let join = std::thread::Builder::new()
            .name("pam-natnet".into())
            .spawn(move || {
                let mut buf = vec![0u8; MAX_PACKET + 4];
                let mut counter = FrameCounter::default();
                let mut stats = ReceiverStats::default();
                let mut clock_hz = 0u64;
                let mut wanted_id = match &cfg.body {
                    BodySelector::Id(id) => Some(*id),
                    BodySelector::Name(_) => None,
                };
                let mut last_request: Option<std::time::Instant> = None;
                let request = |socket: &std::net::UdpSocket, id: u16| {
                    if let Some(server) = cfg.server {
                        let _ = socket.send_to(&header(id, &[]), server);
                    }
                };
                while !st.load(Ordering::Relaxed) {
                    let needs_def = wanted_id.is_none() || clock_hz == 0;
                    if needs_def && last_request.is_none_or(|t| t.elapsed().as_secs_f64() > 1.0) {
                        request(&socket, msg::CONNECT);
                        request(&socket, msg::REQUEST_MODEL_DEF);
                        last_request = Some(std::time::Instant::now());
                    }
                    let n = match socket.recv_from(&mut buf) {
                        Ok((n, _)) => n,
                        Err(_) => continue,
                    };
                    let arrived = std::time::Instant::now();
                    let mut error = None;
                    let mut pose = None;
                    match decode(&buf[..n]) {
                        Err(e) => {
                            stats.decode_errors += 1;
                            error = Some(e.to_string());
                        }
                        Ok(Packet::ServerInfo(info)) => clock_hz = info.clock_hz,
                        Ok(Packet::ModelDef(bodies)) => {
                            if let BodySelector::Name(name) = &cfg.body {
                                match bodies.iter().find(|(n, _)| n == name) {
                                    Some((_, id)) => wanted_id = Some(*id),
                                    None => {
                                        error = Some(format!(
                                            "no rigid body named `{name}` (the server has: {})",
                                            bodies
                                                .iter()
                                                .map(|b| b.0.as_str())
                                                .collect::<Vec<_>>()
                                                .join(", ")
                                        ))
                                    }
                                }
                            }
                        }
                        Ok(Packet::Frame(f)) => {
                            if counter.note(f.number) {
                                let latency = f.latency(clock_hz).unwrap_or(cfg.default_latency);
                                stats.latency = latency;
                                match f
                                    .bodies
                                    .iter()
                                    .find(|b| Some(b.id) == wanted_id && b.tracked())
                                {
                                    Some(b) => {
                                        let (p, q) = cfg.axes.to_ned(b);
                                        let captured = arrived
                                            .checked_sub(std::time::Duration::from_secs_f64(
                                                latency.clamp(0.0, 1.0),
                                            ))
                                            .unwrap_or(arrived);
                                        pose = Some(MocapSample {
                                            frame: f.number,
                                            captured,
                                            latency,
                                            p,
                                            q,
                                        });
                                        stats.poses += 1;
                                    }
                                    None => stats.untracked += 1,
                                }
                            }
                        }
                        Ok(Packet::Other(_)) => {}
                    }
                    stats.frames = counter;
                    if let (Some(p), Some(tx)) = (pose, &poses) {
                        let _ = tx.try_send(p);
                    }
                    if let Ok(mut s) = sh.lock() {
                        if pose.is_some() {
                            s.latest = pose;
                        }
                        s.stats = stats;
                        if error.is_some() {
                            s.last_error = error;
                        }
                    }
                }
            })?;
        Ok(Self {
            shared,
            stop,
            join: Some(join),
            local,
        })
    }

    /// The latest pose; `None` if none yet, or while the I/O thread holds the slot.
    pub fn latest(&self) -> Option<MocapSample> {
        self.shared.try_lock().ok().and_then(|s| s.latest)
    }

    pub fn stats(&self) -> ReceiverStats {
        self.shared.lock().map(|s| s.stats).unwrap_or_default()
    }

    /// A handle on the counters that outlives nothing but can be read from another thread
    /// (`try_stats` never waits).
    pub fn monitor(&self) -> ReceiverMonitor {
        ReceiverMonitor(self.shared.clone())
    }

    /// The last problem (a bad packet, an unknown body name).
    pub fn last_error(&self) -> Option<String> {
        self.shared.lock().ok().and_then(|s| s.last_error.clone())
    }
}

/// Reads a receiver's counters from another thread without waiting.
#[derive(Clone)]
pub struct ReceiverMonitor(std::sync::Arc<std::sync::Mutex<Shared>>);

impl ReceiverMonitor {
    pub fn try_stats(&self) -> Option<ReceiverStats> {
        self.0.try_lock().ok().map(|s| s.stats)
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

#[cfg(test)]
mod receiver_tests {
    use super::*;
    use std::net::UdpSocket;
    use std::time::{Duration, Instant};

    /// A server on loopback answers the model definition and the server info, then streams
    /// frames with a gap and a reordering; the receiver follows the body named `pam`.
    #[test]
    fn follows_a_body_by_name_over_loopback_and_counts() {
        let server = UdpSocket::bind("127.0.0.1:0").unwrap();
        server
            .set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let rx = Receiver::start(
            ReceiverConfig {
                local: "127.0.0.1:0".parse().unwrap(),
                multicast: None,
                server: Some(server.local_addr().unwrap()),
                body: BodySelector::Name("pam".into()),
                axes: Axes::YUp,
                default_latency: 0.0,
            },
            None,
        )
        .unwrap();
        // Answer the client's requests.
        let deadline = Instant::now() + Duration::from_secs(3);
        let mut answered = false;
        let mut buf = [0u8; 64];
        while !answered && Instant::now() < deadline {
            if let Ok((n, from)) = server.recv_from(&mut buf) {
                if n >= 2 && u16::from_le_bytes([buf[0], buf[1]]) == msg::REQUEST_MODEL_DEF {
                    server
                        .send_to(&encode_server_info("test", 1_000_000), from)
                        .unwrap();
                    server
                        .send_to(&encode_model_def(&[("wand", 1), ("pam", 3)]), from)
                        .unwrap();
                    answered = true;
                }
            }
        }
        assert!(answered, "the client asked for the model definition");
        let to = rx.local;
        for n in [10, 11, 14, 13, 15] {
            let f = Frame {
                number: n,
                bodies: vec![RigidBody {
                    id: 3,
                    position: [0.5, 1.0, 0.25],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    mean_error: 0.0,
                    params: 1,
                }],
                timestamp: n as f64 / 120.0,
                mid_exposure: 0,
                received: 0,
                transmit: 8_000, // 8 ms at 1 MHz
            };
            server.send_to(&encode_frame(&f), to).unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
        server.send_to(&[7, 0, 200, 0, 1], to).unwrap(); // a lying size
        let deadline = Instant::now() + Duration::from_secs(2);
        while rx.stats().decode_errors == 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        let s = rx.stats();
        assert_eq!(s.frames.received, 5);
        assert_eq!(s.frames.dropped, 2, "12 and 13 were missing when 14 came");
        assert_eq!(s.frames.out_of_order, 1, "13 after 14");
        assert_eq!(s.poses, 4);
        assert_eq!(s.decode_errors, 1);
        assert!((s.latency - 0.008).abs() < 1e-12);
        let p = rx.latest().expect("a pose");
        assert_eq!(p.frame, 15);
        assert!(
            (p.p - Vector3::new(0.5, 0.25, -1.0)).norm() < 1e-6,
            "Y up to NED"
        );
        assert!(rx.last_error().is_some_and(|e| e.contains("payload size")));
    }
}

/// A pose in NED: position [m] and attitude (world from body).
pub type Pose = (Vector3<f64>, UnitQuaternion<f64>);

/// Listens to the server at `server` until `frames` frames have had every rigid body of `names`
/// tracked, and returns each body's mean pose in NED (the joint calibration's snapshot). Asks for
/// the model definition to resolve the names.
pub fn capture(
    server: std::net::SocketAddr,
    names: &[String],
    axes: Axes,
    frames: usize,
    timeout: std::time::Duration,
) -> Result<Vec<Pose>, String> {
    let local = if server.ip().is_loopback() {
        "127.0.0.1:0"
    } else {
        "0.0.0.0:0"
    };
    let socket = std::net::UdpSocket::bind(local).map_err(|e| format!("bind {local}: {e}"))?;
    socket
        .set_read_timeout(Some(std::time::Duration::from_millis(100)))
        .map_err(|e| e.to_string())?;
    let start = std::time::Instant::now();
    let mut ids: Option<Vec<i32>> = None;
    let mut asked: Option<std::time::Instant> = None;
    // Per body: the sum of positions, the sum of rotation vectors about the first sample, the
    // first sample.
    type Sum = (Vector3<f64>, Vector3<f64>, Option<UnitQuaternion<f64>>);
    let mut sums: Vec<Sum> = vec![(Vector3::zeros(), Vector3::zeros(), None); names.len()];
    let mut got = 0;
    let mut buf = vec![0u8; MAX_PACKET + 4];
    while got < frames {
        if start.elapsed() > timeout {
            return Err(format!(
                "{server}: {} within {:.0} s",
                if ids.is_none() {
                    "no model definition".to_string()
                } else {
                    format!("{got} of {frames} frames with every body tracked")
                },
                timeout.as_secs_f64()
            ));
        }
        if ids.is_none() && asked.is_none_or(|t| t.elapsed().as_secs_f64() > 1.0) {
            let _ = socket.send_to(&header(msg::CONNECT, &[]), server);
            let _ = socket.send_to(&header(msg::REQUEST_MODEL_DEF, &[]), server);
            asked = Some(std::time::Instant::now());
        }
        let Ok((n, _)) = socket.recv_from(&mut buf) else {
            continue;
        };
        match decode(&buf[..n]) {
            Ok(Packet::ModelDef(bodies)) if ids.is_none() => {
                let mut v = Vec::new();
                for name in names {
                    match bodies.iter().find(|(n, _)| n == name) {
                        Some((_, id)) => v.push(*id),
                        None => {
                            return Err(format!(
                                "{server}: no rigid body named `{name}` (it has: {})",
                                bodies
                                    .iter()
                                    .map(|b| b.0.as_str())
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            ))
                        }
                    }
                }
                ids = Some(v);
            }
            Ok(Packet::Frame(f)) => {
                let Some(ids) = &ids else { continue };
                let found: Option<Vec<&RigidBody>> = ids
                    .iter()
                    .map(|id| f.bodies.iter().find(|b| b.id == *id && b.tracked()))
                    .collect();
                let Some(found) = found else { continue };
                for (s, b) in sums.iter_mut().zip(found) {
                    let (p, q) = axes.to_ned(b);
                    let reference = *s.2.get_or_insert(q);
                    s.0 += p;
                    s.1 += (reference.inverse() * q).scaled_axis();
                }
                got += 1;
            }
            _ => {}
        }
    }
    Ok(sums
        .into_iter()
        .map(|(p, r, q0)| {
            let q0 = q0.unwrap_or_else(UnitQuaternion::identity);
            (
                p / frames as f64,
                q0 * UnitQuaternion::from_scaled_axis(r / frames as f64),
            )
        })
        .collect())
}

/// A link's joint angle about the body's y axis from the orientations of the part before it
/// (the base, or the previous link) and of the link itself [rad].
pub fn joint_angle(before: &UnitQuaternion<f64>, link: &UnitQuaternion<f64>) -> f64 {
    let m = (before.inverse() * link).to_rotation_matrix().into_inner();
    m[(0, 2)].atan2(m[(0, 0)])
}
