//! `pam-station tk3`: the station's own tk3 codec on the command line, for whoever brings up a
//! rig with a logic analyser or a byte dump. Opens no port. Standard output carries only hex;
//! texts and counters go to standard error.

use super::Fail;
use pam_station::link::tk3::codec::{
    frame, parse_board, parse_host, Deframer, Framed, Message, Stream, MAX_MOTORS, MAX_WIRE,
};
use std::io::Write;

#[derive(clap::Args, Debug)]
pub struct Tk3Args {
    #[command(subcommand)]
    pub command: Tk3Command,
}

#[derive(clap::Subcommand, Debug)]
pub enum Tk3Command {
    /// Prints the frame the station writes for one message, as one line of lowercase hex.
    ///
    /// TYPE and its VALUES: `w` speeds [Hz], one per motor, signed by the direction (`nan` is
    /// +0, `-0` the slowest speed reversed); `q` raw throttle words; `g` and `x` an optional
    /// motor id; `i`, `c`, `m`, `b` a period [µs]; `~` a frequency [Hz]; `?` none; `%` a motor
    /// id and four PID words. Put `--` before TYPE for negative values
    /// (`tk3 encode -- w 60 -75.5 0 100`), and quote `?` and `~` from the shell.
    Encode {
        /// The message type.
        #[arg(value_name = "TYPE", allow_hyphen_values = true)]
        kind: String,
        /// The message's values.
        #[arg(value_name = "VALUES", allow_hyphen_values = true, num_args = 0..)]
        values: Vec<String>,
    },
    /// Prints each message the framing completes from HEX (a byte dump), one per line, as
    /// lowercase hex of its type byte and payload, unescaped. Texts (`N`, `A`, `E`) go to
    /// standard error (`info: hello`), and so do the framing's counters.
    Decode {
        /// The bytes, in hex (white space ignored).
        #[arg(value_name = "HEX", allow_hyphen_values = true, num_args = 1..)]
        hex: Vec<String>,
    },
}

pub fn run(args: Tk3Args) -> Result<(), Fail> {
    match args.command {
        Tk3Command::Encode { kind, values } => {
            let m = encode(&kind, &values)?;
            let mut out = [0u8; MAX_WIRE];
            let n = frame(m.as_bytes(), &mut out).ok_or_else(|| {
                Fail::BadInput("tk3 encode: the message is longer than 64 bytes".into())
            })?;
            eprintln!("tk3: {} ({} bytes on the wire)", describe(m.as_bytes()), n);
            print_line(&hex(&out[..n]))
        }
        Tk3Command::Decode { hex } => decode(&hex.concat()),
    }
}

fn print_line(s: &str) -> Result<(), Fail> {
    let mut o = std::io::stdout().lock();
    match writeln!(o, "{s}").and_then(|()| o.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(Fail::Runtime(format!("writing standard output: {e}")))
        }
        _ => Ok(()),
    }
}

fn hex(b: &[u8]) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(2 * b.len());
    for x in b {
        let _ = write!(s, "{x:02x}");
    }
    s
}

fn bad(msg: String) -> Fail {
    Fail::BadInput(format!("tk3 encode: {msg}"))
}

fn number<T: std::str::FromStr>(kind: char, what: &str, v: &str) -> Result<T, Fail> {
    v.trim()
        .parse()
        .map_err(|_| bad(format!("{kind}: {what} `{v}' is not a valid value")))
}

fn count(
    kind: char,
    values: &[String],
    range: std::ops::RangeInclusive<usize>,
) -> Result<(), Fail> {
    if range.contains(&values.len()) {
        return Ok(());
    }
    let (lo, hi) = (*range.start(), *range.end());
    let want = if lo == hi {
        format!("{lo}")
    } else {
        format!("{lo} to {hi}")
    };
    Err(bad(format!(
        "{kind} takes {want} values (got {})",
        values.len()
    )))
}

/// The message TYPE and VALUES name.
fn encode(kind: &str, values: &[String]) -> Result<Message, Fail> {
    let mut chars = kind.chars();
    let (Some(k), None) = (chars.next(), chars.next()) else {
        return Err(bad(format!(
            "TYPE `{kind}' is not one character (one of ? w q g x i c m b ~ %)"
        )));
    };
    Ok(match k {
        '?' => {
            count(k, values, 0..=0)?;
            Message::identify()
        }
        'w' => {
            count(k, values, 1..=MAX_MOTORS)?;
            let mut hz = [0.0f64; MAX_MOTORS];
            for (d, v) in hz.iter_mut().zip(values) {
                // Rust reads `nan`, `inf` and `-0` (a negative zero) as C's strtod does.
                *d = number(k, "speed [Hz]", v)?;
            }
            Message::velocity(&hz[..values.len()]).ok_or_else(|| bad("w: too many".into()))?
        }
        'q' => {
            count(k, values, 1..=MAX_MOTORS)?;
            let mut w = [0i16; MAX_MOTORS];
            for (d, v) in w.iter_mut().zip(values) {
                *d = number(k, "throttle word (an i16)", v)?;
            }
            Message::words(b'q', &w[..values.len()]).ok_or_else(|| bad("q: too many".into()))?
        }
        'g' | 'x' => {
            count(k, values, 0..=1)?;
            let id = match values.first() {
                Some(v) => Some(number::<u8>(k, "motor id (0 to 255)", v)?),
                None => None,
            };
            if k == 'g' {
                Message::start(id)
            } else {
                Message::stop(id)
            }
        }
        'i' | 'c' | 'm' | 'b' => {
            count(k, values, 1..=1)?;
            let us: u32 = number(k, "period [µs] (a u32)", &values[0])?;
            // The period types are these four; the match above admits no other.
            let s = Stream::from_period_type(k as u8).unwrap_or(Stream::Imu);
            Message::period(s, us)
        }
        '~' => {
            count(k, values, 1..=1)?;
            Message::beep(number(k, "frequency [Hz] (a u16)", &values[0])?)
        }
        '%' => {
            count(k, values, 5..=5)?;
            let id: u8 = number(k, "motor id (0 to 255)", &values[0])?;
            let mut g = [0u16; 4];
            for (d, v) in g.iter_mut().zip(&values[1..]) {
                *d = number(k, "PID word (a u16)", v)?;
            }
            Message::esc_pid(id, g)
        }
        _ => {
            return Err(bad(format!(
                "unknown TYPE `{kind}' (one of ? w q g x i c m b ~ %)"
            )))
        }
    })
}

/// What the message layer makes of a message, for standard error.
fn describe(m: &[u8]) -> String {
    let t = m.first().map_or('?', |&b| b as char);
    if let Ok(h) = parse_host(m) {
        use pam_station::link::tk3::codec::HostMsg;
        return match h {
            HostMsg::Velocity(w) => {
                let words: Vec<String> = w.iter().map(|x| x.to_string()).collect();
                format!("w, words [{}]", words.join(", "))
            }
            HostMsg::Throttle(w) => {
                let words: Vec<String> = w.iter().map(|x| x.to_string()).collect();
                format!("q, words [{}]", words.join(", "))
            }
            other => format!("{t}: {other:?}"),
        };
    }
    match parse_board(m) {
        Ok(b) => format!("{t}: {b:?}"),
        Err(e) => format!(
            "{t}: {} bytes, dropped by the message layer: {e:?}",
            m.len()
        ),
    }
}

fn decode(text: &str) -> Result<(), Fail> {
    let digits: Vec<u8> = text.bytes().filter(|b| !b.is_ascii_whitespace()).collect();
    if !digits.len().is_multiple_of(2) {
        return Err(Fail::BadInput(format!(
            "tk3 decode: HEX has an odd number of digits ({})",
            digits.len()
        )));
    }
    let mut bytes = Vec::with_capacity(digits.len() / 2);
    for (k, pair) in digits.chunks_exact(2).enumerate() {
        let s = std::str::from_utf8(pair).unwrap_or("");
        let b = u8::from_str_radix(s, 16).map_err(|_| {
            Fail::BadInput(format!(
                "tk3 decode: HEX byte {} (`{}') is not hexadecimal",
                k + 1,
                String::from_utf8_lossy(pair)
            ))
        })?;
        bytes.push(b);
    }
    let mut d = Deframer::new();
    let mut lines = String::new();
    for b in bytes {
        match d.push(b) {
            Some(Framed::Message(m)) => {
                eprintln!("tk3: {}", describe(m));
                lines.push_str(&hex(m));
                lines.push('\n');
            }
            Some(Framed::Text(k, t)) => eprintln!("{}: {}", k.as_str(), String::from_utf8_lossy(t)),
            None => {}
        }
    }
    let c = d.counters;
    eprintln!(
        "tk3: {} messages, {} texts, {} empty, {} aborted, {} restarted, {} over-long, {} bytes outside frames",
        c.messages, c.texts, c.empty, c.aborted, c.restarted, c.overlong, c.outside
    );
    if lines.is_empty() {
        return Ok(());
    }
    print_line(lines.trim_end_matches('\n'))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pam_station::link::tk3::codec::velocity_word;

    fn enc(kind: &str, v: &[&str]) -> String {
        let values: Vec<String> = v.iter().map(|s| s.to_string()).collect();
        let m = encode(kind, &values).unwrap();
        let mut out = [0u8; MAX_WIRE];
        let n = frame(m.as_bytes(), &mut out).unwrap();
        hex(&out[..n])
    }

    #[test]
    fn values_read_as_the_contract_means_them() {
        assert_eq!(
            enc("w", &["-0", "0", "nan", "-1e-9"]),
            "5e7780017fff7fff800124"
        );
        assert_eq!(velocity_word("-0".parse().unwrap()), -32767);
        assert_eq!(enc("g", &["4"]), "5e670424");
        assert_eq!(enc("x", &[]), "5e7824");
        assert_eq!(enc("~", &["440"]), "5e7e01b824");
        for (k, v) in [
            ("w", &[][..]),
            ("w", &["fast"][..]),
            ("g", &["1", "2"][..]),
            ("i", &["-1"][..]),
            ("zz", &[][..]),
            ("z", &[][..]),
            ("?", &["1"][..]),
        ] {
            let values: Vec<String> = v.iter().map(|s| s.to_string()).collect();
            assert!(encode(k, &values).is_err(), "{k} {v:?}");
        }
    }
}
