//! Bringing a stock arm up, as ROBOTIS's Dynamixel Wizard does: find every servo on every
//! standard baud rate under either protocol, renumber one, move them all to the bus's rate,
//! each change read back. Both front-ends call these (the command line's `arm-scan`, the
//! window's vehicle panel); they report progress through a callback and stop at a cancel token.

use crate::link::serial::{identify, latency_timer_ms, ServoIdentity};
use crate::link::{dxl, dxl1};
use crate::vehicle::{describe_model_number, ArmProtocol, ServoModel};
use serialport::{SerialPort, TTYPort};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A servo the scan found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FoundServo {
    pub id: u8,
    pub model_number: u16,
    pub firmware: u8,
    pub protocol: ArmProtocol,
    /// The rate it answered at [bps].
    pub baud: u32,
}

impl FoundServo {
    /// Its model, if it is an MX servo the station drives.
    pub fn model(&self) -> Option<ServoModel> {
        ServoModel::from_number(self.model_number).map(|(m, _)| m)
    }

    /// One line: `ID 1: MX-64 (stock 1.0 firmware, model 310), firmware 39, Protocol 1.0, 57600 bps`.
    pub fn describe(&self) -> String {
        format!(
            "ID {}: {}, firmware {}, Protocol {}, {} bps",
            self.id,
            describe_model_number(self.model_number),
            self.firmware,
            self.protocol,
            self.baud
        )
    }
}

/// What the scan is doing, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScanEvent {
    /// Starting on a protocol and rate.
    Trying { protocol: ArmProtocol, baud: u32 },
    /// A servo answered.
    Found(FoundServo),
    /// A change was made and read back.
    Changed(FoundServo),
}

/// Why a scan or a change failed.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    #[error("{port}: cannot open: {reason}")]
    Open { port: String, reason: String },
    #[error("cancelled")]
    Cancelled,
    /// The request cannot be done as asked (bad input): the reason, with the fix.
    #[error("{0}")]
    Refused(String),
    /// A change that did not read back.
    #[error("{port}: {what}")]
    Failed { port: String, what: String },
}

/// The standard rates of `protocol`'s Baud Rate register [bps], most likely first (the
/// shipped rate, then 1 Mbps).
pub fn standard_bauds(protocol: ArmProtocol) -> Vec<u32> {
    let mut v: Vec<u32> = match protocol {
        ArmProtocol::V1 => dxl1::STANDARD_BAUDS.iter().map(|(b, _)| *b).collect(),
        ArmProtocol::V2 => dxl::BAUD_RATES.to_vec(),
    };
    v.sort_by_key(|b| match *b {
        57_600 => 0,
        1_000_000 => 1,
        _ => 2,
    });
    v
}

/// What to scan.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanOptions {
    /// The protocols to try, in order.
    pub protocols: Vec<ArmProtocol>,
    /// The rates to try [bps]; empty: every standard rate of each protocol.
    pub bauds: Vec<u32>,
    /// The highest ID to ping (IDs 0 to this; 252 at most).
    pub max_id: u8,
}

impl Default for ScanOptions {
    fn default() -> Self {
        Self {
            protocols: vec![ArmProtocol::V1, ArmProtocol::V2],
            bauds: Vec::new(),
            max_id: 252,
        }
    }
}

fn open(port: &str, baud: u32) -> Result<TTYPort, ScanError> {
    serialport::new(port, baud)
        .timeout(Duration::from_millis(1))
        .open_native()
        .map_err(|e| ScanError::Open {
            port: port.to_string(),
            reason: e.to_string(),
        })
}

/// How long to wait for one servo's answer at `baud` through `port` [s]: the request and the
/// reply on the wire, the shipped 500 µs return delay, and the USB adapter's latency timer.
fn answer_timeout(port: &str, baud: u32) -> Duration {
    let wire = 30.0 * 10.0 / f64::from(baud.max(1));
    let latency = f64::from(latency_timer_ms(port).unwrap_or(1)) * 1e-3;
    Duration::from_secs_f64(wire + 0.5e-3 + 2.0 * latency + 2e-3)
}

/// Finds every servo on `port`: each protocol and rate of `options`, every ID up to
/// `options.max_id`, one ping each (under 1.0 followed by a read of the model number).
/// `progress` hears each step; `cancel` stops it between two pings.
pub fn scan(
    port: &str,
    options: &ScanOptions,
    cancel: &AtomicBool,
    mut progress: impl FnMut(ScanEvent),
) -> Result<Vec<FoundServo>, ScanError> {
    let mut tty = open(port, 57_600)?;
    let mut found = Vec::new();
    for &protocol in &options.protocols {
        let bauds = if options.bauds.is_empty() {
            standard_bauds(protocol)
        } else {
            options.bauds.clone()
        };
        for baud in bauds {
            progress(ScanEvent::Trying { protocol, baud });
            tty.set_baud_rate(baud).map_err(|e| ScanError::Open {
                port: port.to_string(),
                reason: format!("cannot set {baud} bps: {e}"),
            })?;
            let timeout = answer_timeout(port, baud);
            for id in 0..=options.max_id.min(252) {
                if cancel.load(Ordering::Relaxed) {
                    return Err(ScanError::Cancelled);
                }
                if let Ok(s) = identify(&mut tty, protocol, id, timeout, 1) {
                    let f = found_at(s, baud);
                    progress(ScanEvent::Found(f));
                    found.push(f);
                }
            }
        }
    }
    Ok(found)
}

fn found_at(s: ServoIdentity, baud: u32) -> FoundServo {
    FoundServo {
        id: s.id,
        model_number: s.model_number,
        firmware: s.firmware,
        protocol: s.protocol,
        baud,
    }
}

/// Writes `data` at `addr` of `servo` in its protocol and waits for the status. With
/// `answer_optional`, a write that gets no status is not a failure (an ID or rate change: the
/// read-back decides).
fn write_register(
    tty: &mut TTYPort,
    port: &str,
    servo: &FoundServo,
    addr: u16,
    data: &[u8],
    answer_optional: bool,
) -> Result<(), ScanError> {
    use crate::link::serial::write_register as w;
    match w(
        tty,
        servo.protocol,
        servo.id,
        addr,
        data,
        answer_timeout(port, servo.baud),
    ) {
        Ok(()) => Ok(()),
        Err(e) if answer_optional && !e.answered => Ok(()),
        Err(e) => Err(ScanError::Failed {
            port: port.to_string(),
            what: format!("servo {}: write at address {addr}: {e}", servo.id),
        }),
    }
}

/// Under 2.0 the ID and the rate are EEPROM, which the torque locks: torque off first.
fn unlock_eeprom(tty: &mut TTYPort, port: &str, servo: &FoundServo) -> Result<(), ScanError> {
    if servo.protocol == ArmProtocol::V2 {
        write_register(tty, port, servo, dxl::reg::TORQUE_ENABLE, &[0], false)?;
    }
    Ok(())
}

/// Renumbers `servo` (the only one on the bus: two servos with one ID would both take it) to
/// `new_id`, and reads it back at its new ID.
pub fn set_id(
    port: &str,
    servo: &FoundServo,
    new_id: u8,
    mut progress: impl FnMut(ScanEvent),
) -> Result<FoundServo, ScanError> {
    if new_id > 252 {
        return Err(ScanError::Refused(format!(
            "--set-id {new_id}: an ID is 0 to 252 (253 is reserved, 254 is broadcast)"
        )));
    }
    let mut tty = open(port, servo.baud)?;
    unlock_eeprom(&mut tty, port, servo)?;
    let addr = match servo.protocol {
        ArmProtocol::V1 => u16::from(dxl1::reg::ID),
        ArmProtocol::V2 => dxl::REG_ID,
    };
    write_register(&mut tty, port, servo, addr, &[new_id], true)?;
    let back = identify(
        &mut tty,
        servo.protocol,
        new_id,
        answer_timeout(port, servo.baud),
        3,
    )
    .map_err(|e| ScanError::Failed {
        port: port.to_string(),
        what: format!(
            "servo {} renumbered {new_id}, but ID {new_id} {e}",
            servo.id
        ),
    })?;
    let f = found_at(back, servo.baud);
    progress(ScanEvent::Changed(f));
    Ok(f)
}

/// Moves each of `servos` to `baud` [bps] (one of its protocol's register's rates), each read
/// back at the new rate.
pub fn set_baud(
    port: &str,
    servos: &[FoundServo],
    baud: u32,
    mut progress: impl FnMut(ScanEvent),
) -> Result<Vec<FoundServo>, ScanError> {
    let mut done = Vec::with_capacity(servos.len());
    for s in servos {
        let value = match s.protocol {
            ArmProtocol::V1 => dxl1::register_for_baud(baud),
            ArmProtocol::V2 => dxl::register_for_baud(baud),
        }
        .ok_or_else(|| {
            ScanError::Refused(format!(
                "--set-baud {baud}: not a rate of the Protocol {} Baud Rate register (standard: {})",
                s.protocol,
                standard_bauds(s.protocol)
                    .iter()
                    .map(|b| b.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        let mut tty = open(port, s.baud)?;
        unlock_eeprom(&mut tty, port, s)?;
        let addr = match s.protocol {
            ArmProtocol::V1 => u16::from(dxl1::reg::BAUD_RATE),
            ArmProtocol::V2 => dxl::REG_BAUD_RATE,
        };
        write_register(&mut tty, port, s, addr, &[value], true)?;
        drop(tty);
        let mut tty = open(port, baud)?;
        let back =
            identify(&mut tty, s.protocol, s.id, answer_timeout(port, baud), 3).map_err(|e| {
                ScanError::Failed {
                    port: port.to_string(),
                    what: format!("servo {} set to {baud} bps, but at {baud} bps it {e}", s.id),
                }
            })?;
        let f = found_at(back, baud);
        progress(ScanEvent::Changed(f));
        done.push(f);
    }
    Ok(done)
}
