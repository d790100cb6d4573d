//! The NatNet packet codec, byte-exact in `docs/protocol-natnet.md`: the decoder of what a pose
//! client needs (frames of data, model definitions, server info) and an encoder of the same, for
//! the HIL's server and the tests. Pure.

use std::fmt;

/// Message IDs (the first u16 of every packet, little-endian).
pub mod msg {
    pub const CONNECT: u16 = 0;
    pub const SERVER_INFO: u16 = 1;
    /// A command string (`TimelinePlay`, `SetPlaybackTakeName,…`); answered by [`RESPONSE`].
    pub const REQUEST: u16 = 2;
    pub const RESPONSE: u16 = 3;
    pub const REQUEST_MODEL_DEF: u16 = 4;
    pub const MODEL_DEF: u16 = 5;
    pub const REQUEST_FRAME_OF_DATA: u16 = 6;
    pub const FRAME_OF_DATA: u16 = 7;
    pub const MESSAGE_STRING: u16 = 8;
    pub const DISCONNECT: u16 = 9;
    /// A unicast client's "still here": the server keeps streaming to it.
    pub const KEEPALIVE: u16 = 10;
    pub const UNRECOGNIZED_REQUEST: u16 = 100;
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

/// What the server says of itself (NatNet 3.x's `sSender_Server`): its name, versions, its
/// clock's frequency and, from NatNet 3.0 on, how it streams.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerInfo {
    pub name: String,
    pub app_version: [u8; 4],
    pub natnet_version: [u8; 4],
    pub clock_hz: u64,
    /// `sConnectionInfo`: absent in the 272-byte form of older servers.
    pub connection: Option<ConnectionInfo>,
}

/// How the server streams its frames (the tail of the 279-byte SERVER_INFO).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectionInfo {
    pub data_port: u16,
    pub multicast: bool,
    pub multicast_group: [u8; 4],
}

/// SERVER_INFO's payload with and without the connection info.
pub const SERVER_INFO_BYTES: usize = 279;
pub const SERVER_INFO_BYTES_OLD: usize = 272;

/// The range a server's high-resolution clock may tick at [Hz]: Windows' performance counter
/// runs at 10 MHz or at the CPU's clock (a few GHz); below 1 kHz a frame's latency could not be
/// measured, above 100 GHz no clock runs. A value outside it is a bad packet, never a latency
/// model (random bytes once turned the 8 ms latency into 0.0).
pub const CLOCK_HZ_RANGE: std::ops::RangeInclusive<u64> = 1_000..=100_000_000_000;

impl ServerInfo {
    /// The field that makes this server info implausible, if any.
    pub fn check(&self) -> Result<(), String> {
        if !CLOCK_HZ_RANGE.contains(&self.clock_hz) {
            return Err(format!(
                "clock frequency {} Hz is outside {}–{} Hz",
                self.clock_hz,
                CLOCK_HZ_RANGE.start(),
                CLOCK_HZ_RANGE.end()
            ));
        }
        if !(2..=4).contains(&self.natnet_version[0]) {
            return Err(format!(
                "NatNet version {}.{} is not 2.x to 4.x",
                self.natnet_version[0], self.natnet_version[1]
            ));
        }
        if let Some(c) = self.connection {
            if c.data_port == 0 {
                return Err("data port 0".into());
            }
            if c.multicast && !std::net::Ipv4Addr::from(c.multicast_group).is_multicast() {
                return Err(format!(
                    "multicast group {} is not a multicast address",
                    std::net::Ipv4Addr::from(c.multicast_group)
                ));
            }
        }
        Ok(())
    }
}

/// The field that makes a model definition unusable, if any: a rigid body name or ID given
/// twice would make "the body named X" ambiguous.
pub fn check_model_def(bodies: &[(String, i32)]) -> Result<(), String> {
    let mut names = std::collections::HashSet::new();
    let mut ids = std::collections::HashSet::new();
    for (name, id) in bodies {
        if !names.insert(name.as_str()) {
            return Err(format!("rigid body name `{name}` is given twice"));
        }
        if !ids.insert(*id) {
            return Err(format!("rigid body ID {id} is given twice"));
        }
    }
    Ok(())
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

/// Splits a datagram into its message ID and its payload (the stated size, which must fit);
/// every decoder of a datagram starts here.
pub fn split_header(bytes: &[u8]) -> Result<(u16, &[u8]), NatNetError> {
    if bytes.len() < 4 {
        return Err(NatNetError {
            offset: 0,
            what: format!(
                "a {}-byte datagram has no 4-byte message header",
                bytes.len()
            ),
        });
    }
    let id = u16::from_le_bytes([bytes[0], bytes[1]]);
    let size = u16::from_le_bytes([bytes[2], bytes[3]]) as usize;
    if bytes.len() - 4 < size {
        return Err(NatNetError {
            offset: 2,
            what: format!(
                "payload size {size}, but the datagram has {} bytes after the header",
                bytes.len() - 4
            ),
        });
    }
    Ok((id, &bytes[4..4 + size]))
}

/// Decodes one UDP datagram.
pub fn decode(bytes: &[u8]) -> Result<Packet, NatNetError> {
    let (id, payload) = split_header(bytes)?;
    let size = payload.len();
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
            let a = r.take(4, "application version")?;
            let v = r.take(4, "NatNet version")?;
            let clock_hz = r.u64("high-resolution clock frequency")?;
            // NatNet 3.x's connection info follows; a 272-byte payload is an older server's.
            let connection = if size >= SERVER_INFO_BYTES {
                let data_port = r.u16("data port")?;
                let multicast = r.take(1, "multicast flag")?[0] != 0;
                let g = r.take(4, "multicast group")?;
                Some(ConnectionInfo {
                    data_port,
                    multicast,
                    multicast_group: [g[0], g[1], g[2], g[3]],
                })
            } else {
                None
            };
            Ok(Packet::ServerInfo(ServerInfo {
                name,
                app_version: [a[0], a[1], a[2], a[3]],
                natnet_version: [v[0], v[1], v[2], v[3]],
                clock_hz,
                connection,
            }))
        }
        other => Ok(Packet::Other(other)),
    }
}

pub(super) fn header(id: u16, payload: &[u8]) -> Vec<u8> {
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

/// The server's description of itself: 279 bytes with the connection info, 272 without.
pub fn encode_server_info(info: &ServerInfo) -> Vec<u8> {
    let mut p = vec![0u8; 256];
    let n = info.name.len().min(255);
    p[..n].copy_from_slice(&info.name.as_bytes()[..n]);
    p.extend_from_slice(&info.app_version);
    p.extend_from_slice(&info.natnet_version);
    p.extend_from_slice(&info.clock_hz.to_le_bytes());
    if let Some(c) = info.connection {
        p.extend_from_slice(&c.data_port.to_le_bytes());
        p.push(u8::from(c.multicast));
        p.extend_from_slice(&c.multicast_group);
    }
    header(msg::SERVER_INFO, &p)
}

impl ServerInfo {
    /// A NatNet 3.1 server streaming unicast, its data sent from `data_port`.
    pub fn unicast(name: &str, clock_hz: u64, data_port: u16) -> Self {
        Self {
            name: name.into(),
            app_version: [3, 1, 0, 0],
            natnet_version: [3, 1, 0, 0],
            clock_hz,
            connection: Some(ConnectionInfo {
                data_port,
                multicast: false,
                multicast_group: [0; 4],
            }),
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
        let sent = ServerInfo::unicast("hil", 1_000_000_000, 1511);
        let s = encode_server_info(&sent);
        assert_eq!(
            s.len(),
            4 + SERVER_INFO_BYTES,
            "NatNet 3.x's sSender_Server"
        );
        assert_eq!(decode(&s), Ok(Packet::ServerInfo(sent.clone())));
        assert_eq!(sent.check(), Ok(()));
        // An older server's 272 bytes decode without the connection info.
        let old = ServerInfo {
            connection: None,
            ..sent
        };
        let s = encode_server_info(&old);
        assert_eq!(s.len(), 4 + SERVER_INFO_BYTES_OLD);
        assert_eq!(decode(&s), Ok(Packet::ServerInfo(old)));
    }

    /// Implausible server info and ambiguous model definitions name their field.
    #[test]
    fn server_info_and_model_defs_are_checked() {
        let ok = ServerInfo::unicast("m", 10_000_000, 1511);
        for (bad, what) in [
            (
                ServerInfo {
                    clock_hz: 0,
                    ..ok.clone()
                },
                "clock frequency 0 Hz",
            ),
            (
                ServerInfo {
                    clock_hz: u64::MAX,
                    ..ok.clone()
                },
                "clock frequency",
            ),
            (
                ServerInfo {
                    natnet_version: [9, 0, 0, 0],
                    ..ok.clone()
                },
                "NatNet version 9.0",
            ),
            (
                ServerInfo {
                    connection: Some(ConnectionInfo {
                        data_port: 0,
                        multicast: false,
                        multicast_group: [0; 4],
                    }),
                    ..ok.clone()
                },
                "data port 0",
            ),
            (
                ServerInfo {
                    connection: Some(ConnectionInfo {
                        data_port: 1511,
                        multicast: true,
                        multicast_group: [10, 0, 0, 1],
                    }),
                    ..ok.clone()
                },
                "10.0.0.1 is not a multicast",
            ),
        ] {
            let e = bad.check().unwrap_err();
            assert!(e.contains(what), "{e}");
        }
        let names = |v: &[(&str, i32)]| {
            v.iter()
                .map(|(n, i)| (n.to_string(), *i))
                .collect::<Vec<_>>()
        };
        assert_eq!(check_model_def(&names(&[("a", 1), ("b", 2)])), Ok(()));
        assert!(check_model_def(&names(&[("a", 1), ("a", 2)]))
            .unwrap_err()
            .contains("`a` is given twice"));
        assert!(check_model_def(&names(&[("a", 1), ("b", 1)]))
            .unwrap_err()
            .contains("ID 1 is given twice"));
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

    /// Structure-aware fuzzing: packets with valid headers and layouts but random counts, IDs,
    /// strings and float bits (NaN, infinities, subnormals), then truncated, bit-flipped or given a
    /// lying size. 10^7 of them decode or fail cleanly: no panic, no hang, no huge allocation (a
    /// count is checked against the bytes left before anything is reserved). Every decoded frame
    /// also goes through the receiver's frame counter and pose gate, every server info through
    /// its check.
    #[test]
    fn structure_aware_fuzz_never_panics() {
        use crate::link::natnet::gate::{Plausibility, PoseGate};
        use crate::link::natnet::receiver::FrameCounter;
        let mut rng = crate::sim::rng::Rng::new(0x4E41_544E);
        let mut p: Vec<u8> = Vec::with_capacity(4096);
        let mut counter = FrameCounter::default();
        let mut gate = PoseGate::new(Plausibility::default());
        let (mut frames, mut infos, mut defs, mut errors, mut others) =
            (0u64, 0u64, 0u64, 0u64, 0u64);
        const INPUTS: u64 = 10_000_000;
        for _ in 0..INPUTS {
            let r = rng.next_u64();
            // A count: mostly small, sometimes huge or negative.
            let count = |rng: &mut crate::sim::rng::Rng| -> i32 {
                match rng.next_u64() % 16 {
                    0 => rng.next_u64() as i32,
                    1 => -1,
                    _ => (rng.next_u64() % 4) as i32,
                }
            };
            let float = |rng: &mut crate::sim::rng::Rng| -> f32 {
                match rng.next_u64() % 8 {
                    0 => f32::from_bits(rng.next_u64() as u32),
                    1 => [
                        f32::NAN,
                        f32::INFINITY,
                        f32::NEG_INFINITY,
                        f32::MIN_POSITIVE / 2.0,
                    ][(rng.next_u64() % 4) as usize],
                    _ => rng.symmetric(3.0) as f32,
                }
            };
            p.clear();
            p.extend_from_slice(&[0, 0, 0, 0]);
            let id = match r % 3 {
                0 => {
                    p.extend_from_slice(&(rng.next_u64() as i32 % 1000).to_le_bytes());
                    let sets = count(&mut rng);
                    p.extend_from_slice(&sets.to_le_bytes());
                    for _ in 0..sets.clamp(0, 3) {
                        p.extend_from_slice(b"set\0");
                        let m = count(&mut rng);
                        p.extend_from_slice(&m.to_le_bytes());
                        for _ in 0..3 * m.clamp(0, 3) {
                            p.extend_from_slice(&float(&mut rng).to_le_bytes());
                        }
                    }
                    p.extend_from_slice(&0i32.to_le_bytes());
                    let bodies = count(&mut rng);
                    p.extend_from_slice(&bodies.to_le_bytes());
                    for _ in 0..bodies.clamp(0, 3) {
                        p.extend_from_slice(&((rng.next_u64() % 4) as i32).to_le_bytes());
                        for _ in 0..8 {
                            p.extend_from_slice(&float(&mut rng).to_le_bytes());
                        }
                        p.extend_from_slice(&((rng.next_u64() % 3) as i16).to_le_bytes());
                    }
                    // Skeletons, labeled markers, plates, devices: mostly none (their data is
                    // not generated), now and then a count with nothing behind it.
                    for _ in 0..4 {
                        let n = if rng.next_u64().is_multiple_of(8) {
                            count(&mut rng)
                        } else {
                            0
                        };
                        p.extend_from_slice(&n.to_le_bytes());
                    }
                    p.extend_from_slice(&[0u8; 8]);
                    p.extend_from_slice(&f64::from(float(&mut rng)).to_le_bytes());
                    for _ in 0..3 {
                        p.extend_from_slice(&rng.next_u64().to_le_bytes());
                    }
                    p.extend_from_slice(&[0u8; 6]);
                    msg::FRAME_OF_DATA
                }
                1 => {
                    let n = count(&mut rng);
                    p.extend_from_slice(&n.to_le_bytes());
                    for _ in 0..n.clamp(0, 3) {
                        p.extend_from_slice(&((rng.next_u64() % 3) as i32).to_le_bytes());
                        p.extend_from_slice(if rng.next_u64().is_multiple_of(2) {
                            b"pam\0"
                        } else {
                            b"wand\0"
                        });
                        p.extend_from_slice(&((rng.next_u64() % 4) as i32).to_le_bytes());
                        p.extend_from_slice(&(-1i32).to_le_bytes());
                        p.extend_from_slice(&[0u8; 12]);
                        p.extend_from_slice(&count(&mut rng).to_le_bytes());
                    }
                    msg::MODEL_DEF
                }
                _ => {
                    p.resize(4 + 256, b'm');
                    p.extend_from_slice(&[3, 1, 0, 0]);
                    p.extend_from_slice(&[(rng.next_u64() % 6) as u8, 1, 0, 0]);
                    p.extend_from_slice(&(rng.next_u64() >> (rng.next_u64() % 64)).to_le_bytes());
                    if rng.next_u64().is_multiple_of(2) {
                        p.extend_from_slice(&(rng.next_u64() as u16).to_le_bytes());
                        p.push(rng.next_u64() as u8);
                        p.extend_from_slice(&(rng.next_u64() as u32).to_le_bytes());
                    }
                    msg::SERVER_INFO
                }
            };
            let size = (p.len() - 4) as u16;
            p[0..2].copy_from_slice(&id.to_le_bytes());
            p[2..4].copy_from_slice(&size.to_le_bytes());
            // Then damage it, one way in four.
            match (r >> 8) % 8 {
                0 => {
                    let cut = (rng.next_u64() as usize) % (p.len() + 1);
                    p.truncate(cut);
                }
                1 => {
                    let at = (rng.next_u64() as usize) % p.len();
                    p[at] ^= 1 << (rng.next_u64() % 8);
                }
                2 => {
                    let lie = rng.next_u64() as u16;
                    p[2..4].copy_from_slice(&lie.to_le_bytes());
                }
                _ => {}
            }
            match decode(&p) {
                Ok(Packet::Frame(f)) => {
                    frames += 1;
                    if counter.note(f.number) {
                        for b in &f.bodies {
                            let q = nalgebra::Quaternion::new(
                                f64::from(b.orientation[3]),
                                f64::from(b.orientation[0]),
                                f64::from(b.orientation[1]),
                                f64::from(b.orientation[2]),
                            );
                            let pos = nalgebra::Vector3::new(
                                f64::from(b.position[0]),
                                f64::from(b.position[1]),
                                f64::from(b.position[2]),
                            );
                            if pos.iter().chain(q.coords.iter()).all(|v| v.is_finite())
                                && f.timestamp.is_finite()
                                && q.norm() > 0.0
                            {
                                let q = nalgebra::UnitQuaternion::from_quaternion(q);
                                gate.admit(f.timestamp, &pos, &q);
                            }
                        }
                    }
                }
                Ok(Packet::ServerInfo(info)) => {
                    infos += 1;
                    let _ = info.check();
                }
                Ok(Packet::ModelDef(bodies)) => {
                    defs += 1;
                    let _ = check_model_def(&bodies);
                }
                Ok(Packet::Other(_)) => others += 1,
                Err(_) => errors += 1,
            }
        }
        // The generator reaches every path: decoded frames, infos, definitions and errors.
        assert_eq!(
            frames + infos + defs + errors + others,
            INPUTS,
            "one outcome each"
        );
        for (what, n) in [
            ("frames", frames),
            ("infos", infos),
            ("defs", defs),
            ("errors", errors),
        ] {
            assert!(n > INPUTS / 50, "{what}: {n}");
        }
        assert!(gate.refused > 0 && counter.received > 0);
    }
}
