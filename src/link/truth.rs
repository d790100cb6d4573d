//! The HIL's truth side channel: the simulator's ground truth and its stand-in pose (the
//! realistic model's measured state, what `--state sim` flies on), on loopback UDP, in the
//! project's own format (`docs/hardware.md`, "The truth side channel"). A real board sends no
//! truth, so none of it crosses the VTOL line.
//!
//! - A client sends [`SUBSCRIBE`] to the HIL's `truth: 127.0.0.1:Q` address, and again at least
//!   every [`RESUBSCRIBE_S`]; the HIL sends each simulator step's [`TruthFrame`] to every
//!   client heard from within [`SUBSCRIBER_TIMEOUT_S`] (at most [`MAX_SUBSCRIBERS`]).
//! - A datagram is little-endian: `PAMT`, version u8 (1), links n u8, arms a u8, flags u8 (bit 0:
//!   the stand-in pose is valid), then f64s: t [s], P0 3 [m, NED], world-from-body quaternion
//!   4 (w, x, y, z), θ n [rad], each link's distal end n × 3 [m], each arm's attachment a × 2
//!   (x, z in F0) [m], then the stand-in pose: P0 3, quaternion 4, velocity 3 [m/s, world],
//!   body rates 3 [rad/s].
//!
//! [`encode`] and [`decode`] are pure; [`TruthServer`] and [`TruthClient`] own the sockets.

use super::{MAX_ARMS, MAX_LINKS};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub const MAGIC: [u8; 4] = *b"PAMT";
pub const VERSION: u8 = 1;
/// What a client sends to subscribe.
pub const SUBSCRIBE: &[u8] = b"PAMS";
/// A client re-subscribes this often [s].
pub const RESUBSCRIBE_S: f64 = 0.5;
/// A subscriber not heard from for this long is dropped [s].
pub const SUBSCRIBER_TIMEOUT_S: f64 = 3.0;
pub const MAX_SUBSCRIBERS: usize = 4;
/// Longest datagram [bytes].
pub const MAX_DATAGRAM: usize = 8 + 8 * (1 + 7 + 4 * MAX_LINKS + 2 * MAX_ARMS + 13);

/// One instant of the HIL's simulator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthFrame {
    /// Simulator time [s].
    pub t: f64,
    pub p0: [f64; 3],
    /// World from body, (w, x, y, z).
    pub q: [f64; 4],
    pub links: usize,
    pub theta: [f64; MAX_LINKS],
    pub link_ends: [[f64; 3]; MAX_LINKS],
    pub arms: usize,
    pub attachments: [[f64; 2]; MAX_ARMS],
    /// The stand-in pose (the model's measured state), when the model has produced one.
    pub pose_valid: bool,
    pub pose_p0: [f64; 3],
    pub pose_q: [f64; 4],
    pub pose_v0: [f64; 3],
    pub pose_omega: [f64; 3],
}

impl Default for TruthFrame {
    fn default() -> Self {
        Self {
            t: 0.0,
            p0: [0.0; 3],
            q: [1.0, 0.0, 0.0, 0.0],
            links: 0,
            theta: [0.0; MAX_LINKS],
            link_ends: [[0.0; 3]; MAX_LINKS],
            arms: 0,
            attachments: [[0.0; 2]; MAX_ARMS],
            pose_valid: false,
            pose_p0: [0.0; 3],
            pose_q: [1.0, 0.0, 0.0, 0.0],
            pose_v0: [0.0; 3],
            pose_omega: [0.0; 3],
        }
    }
}

/// Why a datagram is not a truth frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TruthError {
    #[error("not a truth frame (magic)")]
    Magic,
    #[error("truth frame version {0}, this station reads {VERSION}")]
    Version(u8),
    #[error("truth frame of {0} bytes does not match its counts")]
    Length(usize),
    #[error("truth frame with more links or arms than the station holds")]
    TooMany,
    #[error("truth frame with a value that is not finite")]
    NotFinite,
}

/// Writes `f` into `out`; returns the datagram's length.
pub fn encode(f: &TruthFrame, out: &mut [u8; MAX_DATAGRAM]) -> usize {
    let n = f.links.min(MAX_LINKS);
    let a = f.arms.min(MAX_ARMS);
    out[..4].copy_from_slice(&MAGIC);
    out[4] = VERSION;
    out[5] = n as u8;
    out[6] = a as u8;
    out[7] = u8::from(f.pose_valid);
    let mut i = 8;
    let mut put = |v: f64| {
        out[i..i + 8].copy_from_slice(&v.to_le_bytes());
        i += 8;
    };
    put(f.t);
    f.p0.iter().for_each(|&v| put(v));
    f.q.iter().for_each(|&v| put(v));
    f.theta[..n].iter().for_each(|&v| put(v));
    f.link_ends[..n].iter().flatten().for_each(|&v| put(v));
    f.attachments[..a].iter().flatten().for_each(|&v| put(v));
    f.pose_p0.iter().for_each(|&v| put(v));
    f.pose_q.iter().for_each(|&v| put(v));
    f.pose_v0.iter().for_each(|&v| put(v));
    f.pose_omega.iter().for_each(|&v| put(v));
    i
}

/// Reads a datagram.
pub fn decode(b: &[u8]) -> Result<TruthFrame, TruthError> {
    if b.len() < 8 || b[..4] != MAGIC {
        return Err(TruthError::Magic);
    }
    if b[4] != VERSION {
        return Err(TruthError::Version(b[4]));
    }
    let (n, a) = (b[5] as usize, b[6] as usize);
    if n > MAX_LINKS || a > MAX_ARMS {
        return Err(TruthError::TooMany);
    }
    let want = 8 + 8 * (1 + 7 + 4 * n + 2 * a + 13);
    if b.len() != want {
        return Err(TruthError::Length(b.len()));
    }
    let mut i = 8;
    let mut get = || {
        let mut x = [0u8; 8];
        x.copy_from_slice(&b[i..i + 8]);
        i += 8;
        f64::from_le_bytes(x)
    };
    let mut f = TruthFrame {
        links: n,
        arms: a,
        pose_valid: b[7] & 1 != 0,
        ..Default::default()
    };
    f.t = get();
    f.p0.iter_mut().for_each(|v| *v = get());
    f.q.iter_mut().for_each(|v| *v = get());
    f.theta[..n].iter_mut().for_each(|v| *v = get());
    f.link_ends[..n]
        .iter_mut()
        .flatten()
        .for_each(|v| *v = get());
    f.attachments[..a]
        .iter_mut()
        .flatten()
        .for_each(|v| *v = get());
    f.pose_p0.iter_mut().for_each(|v| *v = get());
    f.pose_q.iter_mut().for_each(|v| *v = get());
    f.pose_v0.iter_mut().for_each(|v| *v = get());
    f.pose_omega.iter_mut().for_each(|v| *v = get());
    let finite = [f.t]
        .iter()
        .chain(&f.p0)
        .chain(&f.q)
        .chain(&f.theta[..n])
        .chain(f.link_ends[..n].iter().flatten())
        .chain(f.attachments[..a].iter().flatten())
        .chain(&f.pose_p0)
        .chain(&f.pose_q)
        .chain(&f.pose_v0)
        .chain(&f.pose_omega)
        .all(|v| v.is_finite());
    if !finite {
        return Err(TruthError::NotFinite);
    }
    Ok(f)
}

/// The HIL's end: a non-blocking socket on 127.0.0.1.
pub struct TruthServer {
    socket: UdpSocket,
    pub addr: SocketAddr,
    subscribers: [(Option<SocketAddr>, f64); MAX_SUBSCRIBERS],
    buf: [u8; MAX_DATAGRAM],
}

impl TruthServer {
    pub fn bind() -> std::io::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.set_nonblocking(true)?;
        let addr = socket.local_addr()?;
        Ok(Self {
            socket,
            addr,
            subscribers: [(None, 0.0); MAX_SUBSCRIBERS],
            buf: [0; MAX_DATAGRAM],
        })
    }

    /// Takes new subscriptions (at `now` [s]) and sends `f` to every live subscriber.
    pub fn step(&mut self, now: f64, f: &TruthFrame) {
        let mut rx = [0u8; 16];
        while let Ok((n, from)) = self.socket.recv_from(&mut rx) {
            if &rx[..n] != SUBSCRIBE {
                continue;
            }
            let slot = self
                .subscribers
                .iter()
                .position(|s| s.0 == Some(from))
                .or_else(|| {
                    self.subscribers
                        .iter()
                        .position(|s| s.0.is_none() || now - s.1 > SUBSCRIBER_TIMEOUT_S)
                });
            if let Some(k) = slot {
                self.subscribers[k] = (Some(from), now);
            }
        }
        let n = encode(f, &mut self.buf);
        for s in &self.subscribers {
            if let (Some(a), t) = *s {
                if now - t <= SUBSCRIBER_TIMEOUT_S {
                    let _ = self.socket.send_to(&self.buf[..n], a);
                }
            }
        }
    }
}

/// The latest frame and its arrival.
pub type TruthSlot = Arc<Mutex<Option<(Instant, TruthFrame)>>>;

/// The station's end: a thread that subscribes and keeps the latest frame.
pub struct TruthClient {
    pub slot: TruthSlot,
    stop: Arc<AtomicBool>,
    join: Option<std::thread::JoinHandle<()>>,
    /// Datagrams that were not truth frames.
    pub rejected: Arc<std::sync::atomic::AtomicU64>,
}

impl TruthClient {
    /// Subscribes to the HIL's side channel at `server`.
    pub fn start(server: SocketAddr) -> std::io::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        socket.set_read_timeout(Some(Duration::from_millis(50)))?;
        socket.send_to(SUBSCRIBE, server)?;
        let slot: TruthSlot = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let rejected = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let (s2, st2, r2) = (slot.clone(), stop.clone(), rejected.clone());
        let join = std::thread::Builder::new()
            .name("pam-truth".into())
            .spawn(move || {
                let mut buf = [0u8; MAX_DATAGRAM + 1];
                let mut last_sub = Instant::now();
                while !st2.load(Ordering::Relaxed) {
                    if last_sub.elapsed().as_secs_f64() >= RESUBSCRIBE_S {
                        let _ = socket.send_to(SUBSCRIBE, server);
                        last_sub = Instant::now();
                    }
                    let Ok((n, from)) = socket.recv_from(&mut buf) else {
                        continue;
                    };
                    if from != server {
                        r2.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    match decode(&buf[..n]) {
                        Ok(f) => {
                            if let Ok(mut g) = s2.lock() {
                                *g = Some((Instant::now(), f));
                            }
                        }
                        Err(_) => {
                            r2.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            })?;
        Ok(Self {
            slot,
            stop,
            join: Some(join),
            rejected,
        })
    }
}

impl Drop for TruthClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_garbage_is_refused() {
        let mut f = TruthFrame {
            t: 1.25,
            p0: [0.1, -0.2, -1.0],
            links: 2,
            arms: 1,
            pose_valid: true,
            ..Default::default()
        };
        f.theta[1] = -0.5;
        f.link_ends[1] = [0.3, 0.0, 0.2];
        f.attachments[0] = [0.01, 0.02];
        f.pose_omega = [0.0, 0.3, 0.0];
        let mut b = [0u8; MAX_DATAGRAM];
        let n = encode(&f, &mut b);
        assert_eq!(decode(&b[..n]), Ok(f));
        assert_eq!(decode(&b[..n - 1]), Err(TruthError::Length(n - 1)));
        assert_eq!(decode(b"PAMX1234"), Err(TruthError::Magic));
        b[4] = 9;
        assert_eq!(decode(&b[..n]), Err(TruthError::Version(9)));
        b[4] = VERSION;
        b[16..24].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(decode(&b[..n]), Err(TruthError::NotFinite));
    }

    #[test]
    fn a_subscriber_receives_the_frames() {
        let mut s = TruthServer::bind().unwrap();
        let c = TruthClient::start(s.addr).unwrap();
        let f = TruthFrame {
            t: 3.0,
            ..Default::default()
        };
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            s.step(t0.elapsed().as_secs_f64(), &f);
            if c.slot.lock().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        assert_eq!(c.slot.lock().unwrap().map(|x| x.1.t), Some(3.0));
    }
}
