//! The contract (`../shared/protocol/tk3-vectors.json`, which LAAS's own codec produced) and
//! seeded properties over the whole codec.

use super::codec::*;
use super::device::Device;
use super::inbound::{Calibration, Inbound, InboundConfig};

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len() / 2)
        .map(|k| u8::from_str_radix(&s[2 * k..2 * k + 2], 16).unwrap())
        .collect()
}

fn vectors() -> Vec<serde_json::Value> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/protocol/tk3-vectors.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (shared/ beside the checkout)", path.display()));
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["vectors"].as_array().unwrap().clone()
}

/// The message an `encode` vector describes, built by the codec.
fn message_of(v: &serde_json::Value) -> Message {
    let kind = v["message"].as_str().unwrap().as_bytes()[0];
    let motor = v.get("motor").and_then(|m| m.as_u64()).map(|m| m as u8);
    match kind {
        b'w' => {
            // null is NaN; -0 is a negative zero (serde_json reads it as a float).
            let hz: Vec<f64> = v["velocity_hz"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap_or(f64::NAN))
                .collect();
            let words: Vec<i16> = hz.iter().map(|&f| velocity_word(f)).collect();
            let want: Vec<i16> = v["words"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_i64().unwrap() as i16)
                .collect();
            assert_eq!(words, want, "{}", v["name"]);
            Message::velocity(&hz).unwrap()
        }
        b'q' => {
            let w: Vec<i16> = v["throttle"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_i64().unwrap() as i16)
                .collect();
            Message::words(b'q', &w).unwrap()
        }
        b'?' => Message::identify(),
        b'g' => Message::start(motor),
        b'x' => Message::stop(motor),
        b'~' => Message::beep(v["frequency_hz"].as_u64().unwrap() as u16),
        k => Message::period(
            Stream::from_period_type(k).unwrap(),
            v["period_us"].as_u64().unwrap() as u32,
        ),
    }
}

#[test]
fn every_contract_vector_is_reproduced() {
    let (mut enc, mut dec) = (0, 0);
    for v in vectors() {
        let name = v["name"].as_str().unwrap();
        let bytes = v["bytes"].as_str().unwrap();
        match v["kind"].as_str().unwrap() {
            "encode" => {
                let mut out = [0u8; MAX_WIRE];
                let n = message_of(&v).frame(&mut out);
                assert_eq!(hex(&out[..n]), bytes, "{name}");
                enc += 1;
            }
            "decode" => {
                let mut d = Deframer::new();
                let mut got = Vec::new();
                for b in unhex(bytes) {
                    if let Some(Framed::Message(m)) = d.push(b) {
                        got.push(hex(m));
                    }
                }
                let want: Vec<String> = v["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|m| m.as_str().unwrap().to_string())
                    .collect();
                assert_eq!(got, want, "{name}");
                dec += 1;
            }
            k => panic!("unknown vector kind {k}"),
        }
    }
    assert!(enc >= 20 && dec >= 10, "{enc} encode, {dec} decode vectors");
}

/// xorshift64*: seeded, so a failure reproduces.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn byte(&mut self) -> u8 {
        (self.next() >> 56) as u8
    }
}

fn host() -> Inbound {
    Inbound::new(InboundConfig {
        device: Device::Mkfl.info(),
        motors: 4,
        gyro: Calibration::default(),
        acc: Calibration::default(),
        mag: Calibration::default(),
        rates: [1000.0, 100.0, 100.0, 1.0],
    })
}

#[test]
fn no_bytes_make_either_layer_panic() {
    for seed in 1..=20u64 {
        let mut r = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut d = Deframer::new();
        let mut h = host();
        let mut t = 0.0;
        for _ in 0..20_000 {
            // Biased towards the special bytes and the known types, to reach every branch.
            let b = match r.next() % 8 {
                0 => [START, END, ESCAPE, ABORT][r.next() as usize % 4],
                1 => *b"ICMBT?NAEwgxicmbq~%"
                    .get(r.next() as usize % 19)
                    .unwrap_or(&0),
                _ => r.byte(),
            };
            t += 1e-4;
            if let Some(Framed::Message(m)) = d.push(b) {
                assert!(!m.is_empty() && m.len() <= MAX_MESSAGE);
                let _ = parse_host(m);
                let _ = h.receive(m, t);
            }
            h.check_rates(t);
        }
        let c = h.counts;
        let taken_or_dropped =
            c.taken + c.unknown_type + c.wrong_length + c.duplicate + c.implausible + c.unexpected;
        assert_eq!(taken_or_dropped, d.counters.messages, "seed {seed}");
    }
}

#[test]
fn messages_survive_junk_between_frames() {
    let mut r = Rng(0xDEAD_BEEF);
    let mut out = [0u8; MAX_WIRE];
    for _ in 0..2000 {
        let len = 1 + (r.next() as usize % MAX_MESSAGE);
        let mut msg: Vec<u8> = (0..len).map(|_| r.byte()).collect();
        // Not a text, which the framing logs instead.
        if TextKind::from_type(msg[0]).is_some() {
            msg[0] = b'I';
        }
        let mut stream = Vec::new();
        // Junk outside frames: anything but a start byte.
        for _ in 0..r.next() % 6 {
            let b = r.byte();
            stream.push(if b == START { 0 } else { b });
        }
        // An aborted frame, an unterminated one restarted by the next `^`.
        stream.extend_from_slice(b"^I\x01\x02!^Mxyz");
        let n = frame(&msg, &mut out).unwrap();
        stream.extend_from_slice(&out[..n]);
        let mut d = Deframer::new();
        let mut got = Vec::new();
        for b in stream {
            if let Some(Framed::Message(m)) = d.push(b) {
                got.push(m.to_vec());
            }
        }
        assert_eq!(got, vec![msg]);
    }
}
