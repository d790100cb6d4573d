//! An independent observer on the VTOL line: a relay between the station and the HIL's tk3
//! board that decodes every frame in both directions with its own decoder, written from the
//! published protocol (CONVENTIONS §6.1, after LAAS's `mk_recv_msg`), not the station's codec.
//!
//! It checks what crosses towards the board: every station byte inside a frame, every message a
//! host type at its length, `w` with one word per motor (or LAAS's stop: the slowest word in all
//! 8 slots), `?` first, `g` to every motor before the first `w`, and `x` after the last `w`.
//! Towards the station it injects, every 100 ms at a frame boundary, junk that a tk3 host must
//! ignore: bytes outside frames, `$$`, an aborted `I`, an `N` text, an unterminated over-long
//! frame.

use serialport::{SerialPort, TTYPort};
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const START: u8 = b'^';
const END: u8 = b'$';
const ABORT: u8 = b'!';
const ESCAPE: u8 = b'\\';
/// The longest message the framing completes, type byte included.
const MAX_LEN: usize = 64;
/// The slowest velocity word (`w`), either sign.
const SLOWEST: i16 = 32767;
/// How often junk goes to the station [s].
const JUNK_EVERY: f64 = 0.1;

/// One direction's framing, from the protocol's text: `^` starts (dropping an unfinished
/// frame), `$` ends, `!` aborts, and `\` complements the next other byte.
#[derive(Default)]
struct Deframer {
    frame: Option<Vec<u8>>,
    complement: bool,
    /// Bytes seen outside any frame.
    outside: usize,
    /// Frames dropped unfinished by a new `^`, or aborted.
    dropped: usize,
    /// Frames longer than [`MAX_LEN`].
    overlong: usize,
}

impl Deframer {
    /// Feeds one byte; returns a completed message.
    fn push(&mut self, b: u8) -> Option<Vec<u8>> {
        match b {
            START => {
                if self.frame.replace(Vec::new()).is_some() {
                    self.dropped += 1;
                }
                self.complement = false;
                None
            }
            END => {
                self.complement = false;
                let f = self.frame.take()?;
                if f.len() > MAX_LEN {
                    self.overlong += 1;
                    None
                } else {
                    (!f.is_empty()).then_some(f)
                }
            }
            ABORT => {
                if self.frame.take().is_some() {
                    self.dropped += 1;
                }
                self.complement = false;
                None
            }
            ESCAPE => {
                if self.frame.is_none() {
                    self.outside += 1;
                }
                self.complement = true;
                None
            }
            _ => {
                match &mut self.frame {
                    Some(f) => f.push(if self.complement { !b } else { b }),
                    None => self.outside += 1,
                }
                self.complement = false;
                None
            }
        }
    }

    /// Between frames: where junk may go without splitting a real one.
    fn at_boundary(&self) -> bool {
        self.frame.is_none()
    }
}

/// What the observer saw.
#[derive(Default, Debug)]
pub struct Seen {
    /// The station's messages, in order, each with its time from the observer's start [s].
    pub station: Vec<(f64, Vec<u8>)>,
    /// Every way the station's side broke the protocol, in words.
    pub violations: Vec<String>,
    /// The board's complete messages relayed.
    pub board_messages: usize,
    /// Junk injections, by kind: outside bytes, `$$`, aborted `I`, `N` text, over-long.
    pub junk: [usize; 5],
}

impl Seen {
    /// The checks on the station's whole session, after it ended.
    pub fn session_violations(&self, motors: usize) -> Vec<String> {
        let mut v = self.violations.clone();
        let types: Vec<u8> = self.station.iter().map(|(_, m)| m[0]).collect();
        if types.first() != Some(&b'?') {
            v.push(format!(
                "the station's first message is {:?}, not `?`",
                types.first().map(|t| *t as char)
            ));
        }
        let first_w = types.iter().position(|t| *t == b'w');
        match first_w {
            None => v.push("no `w` was ever sent".into()),
            Some(i) => {
                for id in 1..=motors as u8 {
                    let started = self.station[..i]
                        .iter()
                        .any(|(_, m)| m.as_slice() == [b'g', id]);
                    if !started {
                        v.push(format!("motor {id} got no `g` before the first `w`"));
                    }
                }
            }
        }
        if let Some(last_w) = types.iter().rposition(|t| *t == b'w') {
            let after = &types[last_w + 1..];
            if after.is_empty() || after.iter().any(|t| *t != b'x') {
                v.push(format!(
                    "after the last `w`, the station sent {:?}: the flight must end in `x`",
                    after.iter().map(|t| *t as char).collect::<String>()
                ));
            }
            let stop = &self.station[last_w].1;
            if words(stop)
                .iter()
                .any(|w| w.unsigned_abs() != SLOWEST.unsigned_abs())
            {
                v.push(format!(
                    "the last `w` is not the stop (the slowest word in every slot): {:?}",
                    words(stop)
                ));
            }
        }
        v
    }

    /// The station's messages of type `t`.
    pub fn count(&self, t: u8) -> usize {
        self.station.iter().filter(|(_, m)| m[0] == t).count()
    }
}

/// The big-endian i16 words of a `w`/`q` payload.
fn words(m: &[u8]) -> Vec<i16> {
    m[1..]
        .chunks_exact(2)
        .map(|c| i16::from_be_bytes([c[0], c[1]]))
        .collect()
}

/// A station message against the host table (CONVENTIONS §6.1): `None` if it is one.
fn host_violation(m: &[u8], motors: usize) -> Option<String> {
    let (t, len) = (m[0], m.len());
    let ok = match t {
        b'?' => len == 1,
        b'w' => {
            len == 1 + 2 * motors
                || (len == 1 + 2 * 8
                    && words(m)
                        .iter()
                        .all(|w| w.unsigned_abs() == SLOWEST.unsigned_abs()))
        }
        b'g' => len == 2 && (1..=motors as u8).contains(&m[1]),
        b'x' => len == 1 || (len == 2 && (1..=motors as u8).contains(&m[1])),
        b'i' | b'c' | b'm' | b'b' => {
            len == 5 && {
                let us = u32::from_be_bytes([m[1], m[2], m[3], m[4]]);
                // 0 (off) or a period of a rate from 0.5 to 2000 Hz.
                us == 0 || (500..=2_000_000).contains(&us)
            }
        }
        b'~' => len == 3,
        // `q` (open-loop throttle) is for motor tests, `%` for a teensy's ESC: not a flight's.
        _ => false,
    };
    (!ok).then(|| {
        format!(
            "station message {:?} of {len} bytes is not a host message at its length",
            t as char
        )
    })
}

/// The relay. The station opens [`Observer::path`]; the observer holds the board's port.
pub struct Observer {
    pub path: String,
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<Seen>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

/// Reads what is there (up to `buf`), or nothing: a pty's master reads EIO while its slave is
/// closed, which is the station not connected yet (or gone).
fn read_some(port: &mut TTYPort, buf: &mut [u8]) -> usize {
    match port.read(buf) {
        Ok(n) => n,
        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
        Err(_) => {
            std::thread::sleep(Duration::from_millis(1));
            0
        }
    }
}

impl Observer {
    /// Starts relaying between a new pseudo-terminal and the board at `board` (`motors` rotors).
    pub fn start(board: &str, motors: usize) -> Self {
        let (master, slave) = TTYPort::pair().expect("a pseudo-terminal for the station");
        let path = slave.name().expect("its name");
        drop(slave);
        let board = serialport::new(board, 115_200)
            .timeout(Duration::from_millis(5))
            .open_native()
            .expect("the board's terminal");
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(Mutex::new(Seen::default()));
        let t0 = Instant::now();

        // Station → board: decoded and checked, relayed as it came.
        let (mut from_station, mut to_board) = (
            master.try_clone_native().expect("clone"),
            board.try_clone_native().expect("clone"),
        );
        let (stop1, seen1) = (stop.clone(), seen.clone());
        let up = std::thread::spawn(move || {
            let mut d = Deframer::default();
            let mut buf = [0u8; 512];
            while !stop1.load(Ordering::Relaxed) {
                let n = read_some(&mut from_station, &mut buf);
                if n == 0 {
                    continue;
                }
                let _ = to_board.write_all(&buf[..n]);
                let mut s = seen1.lock().unwrap();
                for &b in &buf[..n] {
                    let (outside, dropped, overlong) = (d.outside, d.dropped, d.overlong);
                    let msg = d.push(b);
                    if d.outside > outside {
                        s.violations
                            .push(format!("station byte {b:#04x} outside a frame"));
                    }
                    if d.dropped > dropped {
                        s.violations
                            .push("a station frame restarted or aborted".into());
                    }
                    if d.overlong > overlong {
                        s.violations.push("a station frame over 64 bytes".into());
                    }
                    if let Some(m) = msg {
                        if let Some(v) = host_violation(&m, motors) {
                            s.violations.push(v);
                        }
                        s.station.push((t0.elapsed().as_secs_f64(), m));
                    }
                }
            }
        });

        // Board → station: relayed, with junk at frame boundaries every 100 ms.
        let (mut from_board, mut to_station) = (board, master);
        let (stop2, seen2) = (stop.clone(), seen.clone());
        let down = std::thread::spawn(move || {
            let mut d = Deframer::default();
            let mut buf = [0u8; 512];
            let mut out = Vec::with_capacity(1024);
            let (mut next_junk, mut kind) = (JUNK_EVERY, 0usize);
            while !stop2.load(Ordering::Relaxed) {
                let n = read_some(&mut from_board, &mut buf);
                out.clear();
                let mut messages = 0;
                for &b in &buf[..n] {
                    out.push(b);
                    if d.push(b).is_some() {
                        messages += 1;
                    }
                    let now = t0.elapsed().as_secs_f64();
                    if d.at_boundary() && now >= next_junk {
                        out.extend_from_slice(&junk(kind));
                        seen2.lock().unwrap().junk[kind] += 1;
                        kind = (kind + 1) % 5;
                        next_junk = now + JUNK_EVERY;
                    }
                }
                if !out.is_empty() && to_station.write_all(&out).is_err() {
                    // No station on the line yet: what the board said is lost, as on a wire.
                    std::thread::sleep(Duration::from_millis(1));
                }
                seen2.lock().unwrap().board_messages += messages;
            }
        });
        Self {
            path,
            stop,
            seen,
            threads: vec![up, down],
        }
    }

    /// Stops relaying and returns what was seen.
    pub fn finish(mut self) -> Seen {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        std::mem::take(&mut *self.seen.lock().unwrap())
    }
}

/// The junk of each kind, as a tk3 board's line could carry it.
fn junk(kind: usize) -> Vec<u8> {
    match kind {
        // Bytes outside any frame (none of the four framing bytes).
        0 => b"noise\r\n\x00\xff\x7f".to_vec(),
        // Two stray ends.
        1 => b"$$".to_vec(),
        // An IMU frame aborted halfway.
        2 => [&b"^I\x07\x00\x01\x00"[..], &[ABORT]].concat(),
        // An info text: logged by the framing layer, not a message.
        3 => b"^Nobserver: a text the host logs$".to_vec(),
        // A frame that never ends and runs past 64 bytes; the board's next `^` restarts.
        _ => [&b"^I"[..], &[0x41; 90]].concat(),
    }
}
