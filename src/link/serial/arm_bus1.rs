//! The arm bus under Dynamixel Protocol 1.0 (the stock MX firmware; CONVENTIONS §6.2), and the
//! connect checks of both protocols: each servo's model number, and a servo that answers only
//! the other protocol, refused by name with the fix.
//!
//! 1.0's set-up, in this order: torque off, Moving Speed 0, wheel mode (both angle limits 0),
//! Return Delay 0, Torque Limit restored, torque on. A leftover Moving Speed would spin the
//! joint the moment wheel mode is set, so the speed is zeroed first. Each 250 Hz cycle is one
//! Sync Write of Moving Speed and one Bulk Read of Present Position + Present Speed (4 bytes at
//! 36), positions unwrapped across turns. 1.0 has no bus watchdog: [`ArmBus::stop`] sends speed
//! 0, then torque off.

use super::arm_bus::{collect_replies, ArmBus, ArmReading, ARM_REPLY_TIMEOUT};
use super::port::{Port, PortGone};
use super::SerialError;
use crate::link::dxl::{self, inst as inst2};
use crate::link::dxl1::{self, inst, reg, StatusError};
use crate::vehicle::{describe_model_number, ArmProtocol, ServoModel};
use std::time::{Duration, Instant};

/// How long a set-up request waits for its status [s], and how many times it is sent: a reply
/// lost to line noise is not a missing servo.
const SETUP_TIMEOUT: Duration = Duration::from_millis(100);
const SETUP_TRIES: usize = 3;

/// Status error bits that mean the request itself was refused: the set-up stops on them. The
/// others (input voltage, overheating, overload) are the servo's state, which an alarm shutdown
/// leaves behind and the set-up restores (Torque Limit).
const REQUEST_ERRORS: u8 = StatusError::INSTRUCTION | StatusError::CHECKSUM | StatusError::RANGE;

/// What a ping and a model read found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoIdentity {
    pub id: u8,
    pub protocol: ArmProtocol,
    pub model_number: u16,
    pub firmware: u8,
}

/// Writes `packet` and feeds every byte that comes back to `reply` until it returns a status,
/// for up to `timeout`, `tries` times (the input cleared before each; `reset` readies the
/// caller's decoder). Set-up and scan only, not the cycle.
fn exchange<P: Port, R>(
    port: &mut P,
    packet: &[u8],
    timeout: Duration,
    tries: usize,
    mut reset: impl FnMut(),
    mut reply: impl FnMut(u8) -> Option<R>,
) -> Result<R, String> {
    for _ in 0..tries {
        port.clear_input();
        reset();
        port.write_all(packet).map_err(|e| e.to_string())?;
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 64];
        while Instant::now() < deadline {
            let k = match port.read(&mut buf) {
                Ok(k) => k,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
                Err(e) => return Err(e.to_string()),
            };
            if let Some(r) = buf[..k].iter().find_map(|&b| reply(b)) {
                return Ok(r);
            }
        }
    }
    Err(format!(
        "did not answer within {} ms, {tries} times",
        timeout.as_millis()
    ))
}

/// The first 8 bytes of `params`, and their count.
fn first8(params: &[u8]) -> ([u8; 8], usize) {
    let mut d = [0u8; 8];
    let m = params.len().min(8);
    d[..m].copy_from_slice(&params[..m]);
    (d, params.len())
}

/// Sends one 1.0 request and waits for `id`'s status: its error bits and params (at most 8
/// bytes are kept, with their count). Set-up and scan only (not the cycle): it clears the input.
pub(super) fn request_v1<P: Port>(
    port: &mut P,
    id: u8,
    instruction: u8,
    params: &[u8],
    timeout: Duration,
    tries: usize,
) -> Result<(StatusError, [u8; 8], usize), String> {
    let mut out = [0u8; dxl1::MAX_PACKET];
    let n = dxl1::encode(id, instruction, params, &mut out).ok_or("packet too long")?;
    let rx = std::cell::RefCell::new(dxl1::Decoder::new());
    exchange(
        port,
        &out[..n],
        timeout,
        tries,
        || rx.borrow_mut().reset(),
        |b| {
            let mut rx = rx.borrow_mut();
            let p = rx.push(b)?;
            (p.id == id).then(|| {
                let (d, len) = first8(p.params);
                (p.error(), d, len)
            })
        },
    )
}

/// As [`request_v1`], under 2.0: the status's error byte and params after it.
pub(super) fn request_v2<P: Port>(
    port: &mut P,
    id: u8,
    instruction: u8,
    params: &[u8],
    timeout: Duration,
    tries: usize,
) -> Result<(u8, [u8; 8], usize), String> {
    let mut out = [0u8; dxl::MAX_PACKET];
    let n = dxl::encode(id, instruction, params, &mut out).ok_or("packet too long")?;
    let rx = std::cell::RefCell::new(dxl::Decoder::new());
    exchange(
        port,
        &out[..n],
        timeout,
        tries,
        || rx.borrow_mut().reset(),
        |b| {
            let mut rx = rx.borrow_mut();
            let p = rx.push(b)?;
            (p.id == id && p.instruction == inst2::STATUS && !p.params.is_empty()).then(|| {
                let (d, len) = first8(&p.params[1..]);
                (p.params[0], d, len)
            })
        },
    )
}

/// Pings `id` in `protocol` and reads its model number and firmware: under 2.0 the ping's
/// reply carries them; under 1.0 the ping carries nothing, and Read(0, 3) follows.
pub fn identify<P: Port>(
    port: &mut P,
    protocol: ArmProtocol,
    id: u8,
    timeout: Duration,
    tries: usize,
) -> Result<ServoIdentity, String> {
    match protocol {
        ArmProtocol::V2 => {
            let (_, d, n) = request_v2(port, id, inst2::PING, &[], timeout, tries)?;
            if n < 3 {
                return Err(format!("ping reply without a model number ({n} bytes)"));
            }
            Ok(ServoIdentity {
                id,
                protocol,
                model_number: u16::from_le_bytes([d[0], d[1]]),
                firmware: d[2],
            })
        }
        ArmProtocol::V1 => {
            request_v1(port, id, inst::PING, &[], timeout, tries)?;
            let (_, d, n) = request_v1(
                port,
                id,
                inst::READ,
                &[reg::MODEL_NUMBER, 3],
                timeout,
                tries,
            )?;
            if n != 3 {
                return Err(format!("Read(0, 3) answered {n} bytes"));
            }
            Ok(ServoIdentity {
                id,
                protocol,
                model_number: u16::from_le_bytes([d[0], d[1]]),
                firmware: d[2],
            })
        }
    }
}

/// The connect check of every servo of a bus in `protocol`: each must answer and report the
/// model the vehicle file names (`None`: any MX model) in that protocol's firmware. A servo
/// that does not answer is pinged in the other protocol, so that one on the wrong firmware is
/// named as such. Nothing is written.
pub fn identify_servos<P: Port>(
    port: &mut P,
    port_name: &str,
    protocol: ArmProtocol,
    ids: &[u8],
    models: &[Option<ServoModel>],
) -> Result<Vec<ServoIdentity>, SerialError> {
    let refuse = |id: u8, what: String| SerialError::Refused {
        port: port_name.to_string(),
        reason: format!("servo {id}: {what}"),
    };
    let mut found = Vec::with_capacity(ids.len());
    for (k, &id) in ids.iter().enumerate() {
        let want = models.get(k).copied().flatten();
        let got = match identify(port, protocol, id, SETUP_TIMEOUT, SETUP_TRIES) {
            Ok(s) => s,
            Err(e) => {
                let other = protocol.other();
                return Err(match identify(port, other, id, SETUP_TIMEOUT, 1) {
                    Ok(s) => refuse(
                        id,
                        format!(
                            "answers Protocol {other}, not the {protocol} that the vehicle file's `[arm_bus] protocol` names ({}); fix: set `protocol = \"{other}\"` there, or change the servo's firmware with ROBOTIS's Dynamixel Wizard 2.0",
                            describe_model_number(s.model_number)
                        ),
                    ),
                    Err(_) => SerialError::Servo {
                        port: port_name.to_string(),
                        id,
                        what: format!(
                            "ping under Protocol {protocol}: {e}, and no answer under {other} either; fix: check power, wiring, ID and baud with `pam-station arm-scan --arm {port_name}`"
                        ),
                    },
                });
            }
        };
        let fix = |m: &str| {
            format!(
                "fix: mount the {m} the file names on ID {id}, or correct `model` of that joint in the vehicle file"
            )
        };
        match (ServoModel::from_number(got.model_number), want) {
            (Some((m, p)), Some(w)) if m == w && p == protocol => {}
            (Some((_, p)), None) if p == protocol => {}
            (_, Some(w)) => {
                return Err(refuse(
                    id,
                    format!(
                        "is {}, but the vehicle file names an {} (model {} under Protocol {protocol}); {}",
                        describe_model_number(got.model_number),
                        w.name(),
                        w.model_number(protocol),
                        fix(w.name())
                    ),
                ))
            }
            (_, None) => {
                return Err(refuse(
                    id,
                    format!(
                        "is {}, not an MX servo under Protocol {protocol} (MX-28, MX-64, MX-106)",
                        describe_model_number(got.model_number)
                    ),
                ))
            }
        }
        found.push(got);
    }
    Ok(found)
}

impl<P: Port> ArmBus<P> {
    /// Writes `data` at `addr` of servo `id` and waits for its status (set-up only).
    fn write_v1(&mut self, id: u8, addr: u8, data: &[u8]) -> Result<StatusError, String> {
        let mut params = [0u8; 8];
        params[0] = addr;
        params[1..1 + data.len()].copy_from_slice(data);
        request_v1(
            &mut self.port,
            id,
            inst::WRITE,
            &params[..1 + data.len()],
            SETUP_TIMEOUT,
            SETUP_TRIES,
        )
        .map(|(e, _, _)| e)
    }

    /// The 1.0 set-up of every servo (module doc), after the connect check of their models.
    pub(super) fn set_up_v1(
        &mut self,
        port_name: &str,
        models: &[Option<ServoModel>],
    ) -> Result<(), SerialError> {
        let ids = self.ids.clone();
        identify_servos(&mut self.port, port_name, ArmProtocol::V1, &ids, models)?;
        let limit = dxl1::TORQUE_LIMIT_MAX.to_le_bytes();
        let steps: [(&str, u8, &[u8]); 6] = [
            ("torque off", reg::TORQUE_ENABLE, &[0]),
            ("Moving Speed 0", reg::MOVING_SPEED, &[0, 0]),
            // CW and CCW Angle Limit, both 0, in one write (addresses 6–9).
            ("wheel mode", reg::CW_ANGLE_LIMIT, &[0, 0, 0, 0]),
            ("Return Delay 0", reg::RETURN_DELAY, &[0]),
            ("Torque Limit restored", reg::TORQUE_LIMIT, &limit),
            ("torque on", reg::TORQUE_ENABLE, &[1]),
        ];
        for &id in &ids {
            for (what, addr, data) in steps {
                let e = self
                    .write_v1(id, addr, data)
                    .map_err(|e| SerialError::Servo {
                        port: port_name.to_string(),
                        id,
                        what: format!("{what}: {e}"),
                    })?;
                if e.0 & REQUEST_ERRORS != 0 {
                    return Err(SerialError::Servo {
                        port: port_name.to_string(),
                        id,
                        what: format!("{what}: status error: {e}"),
                    });
                }
            }
        }
        self.rx1.reset();
        Ok(())
    }

    /// One 1.0 cycle: a Sync Write of Moving Speed, a Bulk Read of 4 bytes at 36, each listed
    /// servo's status in turn. Allocation-free.
    pub(super) fn cycle_v1(
        &mut self,
        goal: &[i32],
        reading: &mut ArmReading,
    ) -> Result<bool, PortGone> {
        reading.velocity_unit = dxl1::SPEED_UNIT;
        let n = self.ids.len();
        for k in 0..n {
            // Signed units to the register: magnitude, bit 10 clockwise; clamped to the
            // register (the caller has already held it at the joint's speed limit).
            let g = goal.get(k).copied().unwrap_or(0);
            let m = g.unsigned_abs().min(u32::from(dxl1::SPEED_MAX)) as u16;
            let r = if g < 0 && m > 0 {
                m | dxl1::SPEED_CW
            } else {
                m
            };
            self.params[2 * k..2 * k + 2].copy_from_slice(&r.to_le_bytes());
        }
        if let Some(m) = dxl1::sync_write(
            reg::MOVING_SPEED,
            2,
            &self.ids,
            &self.params[..2 * n],
            &mut self.out1,
        ) {
            self.port.write_all(&self.out1[..m]).map_err(|_| PortGone)?;
        }
        self.rx1.reset();
        if let Some(m) = dxl1::bulk_read(reg::PRESENT_POSITION, 4, &self.ids, &mut self.out1) {
            self.port.write_all(&self.out1[..m]).map_err(|_| PortGone)?;
        }
        self.got[..n].iter_mut().for_each(|g| *g = false);
        reading.alerts[..n].iter_mut().for_each(|a| *a = 0);
        let deadline = Instant::now() + ARM_REPLY_TIMEOUT;
        let (rx, ids) = (&mut self.rx1, &self.ids);
        let (unwrapped, have_position) = (&mut self.unwrapped, &mut self.have_position);
        collect_replies(
            &mut self.port,
            &mut self.buf,
            &mut self.got[..n],
            deadline,
            |b, got| {
                let Some(pk) = rx.push(b) else { return };
                let Some(j) = ids.iter().position(|id| *id == pk.id) else {
                    return;
                };
                if pk.params.len() != 4 {
                    return;
                }
                let d = pk.params;
                let raw = u16::from_le_bytes([d[0], d[1]]);
                let pos = if have_position[j] {
                    dxl1::unwrap_position(unwrapped[j], raw)
                } else {
                    (raw < 4096).then_some(i32::from(raw))
                };
                // A position beyond one turn is no reading.
                let Some(pos) = pos else { return };
                unwrapped[j] = pos;
                have_position[j] = true;
                reading.alerts[j] = pk.instruction;
                reading.position[j] = pos;
                reading.velocity[j] = dxl1::signed_speed(u16::from_le_bytes([d[2], d[3]]));
                got[j] = true;
            },
        )?;
        Ok(self.got[..n].iter().all(|g| *g))
    }

    /// Reads `out.len()` bytes at `addr` of servo `id` under 1.0.
    pub(super) fn read_v1(&mut self, id: u8, addr: u8, out: &mut [u8]) -> Option<()> {
        let len = u8::try_from(out.len()).ok()?;
        let m = dxl1::read(id, addr, len, &mut self.out1);
        self.rx1.reset();
        self.port.write_all(&self.out1[..m]).ok()?;
        let deadline = Instant::now() + ARM_REPLY_TIMEOUT;
        while Instant::now() < deadline {
            let k = self.port.read(&mut self.buf).unwrap_or_default();
            for &b in &self.buf[..k] {
                if let Some(pk) = self.rx1.push(b) {
                    if pk.id == id && pk.params.len() == out.len() {
                        out.copy_from_slice(pk.params);
                        return Some(());
                    }
                }
            }
        }
        None
    }

    /// 1.0 has no bus watchdog: speed 0 to every servo, then torque off, each by Sync Write
    /// (no replies), the pair sent twice so that one corrupted packet does not leave a joint
    /// turning.
    pub(super) fn stop_v1(&mut self) -> Result<(), PortGone> {
        let n = self.ids.len();
        let zeros = [0u8; 2 * crate::link::MAX_LINKS];
        for _ in 0..2 {
            if let Some(m) = dxl1::sync_write(
                reg::MOVING_SPEED,
                2,
                &self.ids,
                &zeros[..2 * n],
                &mut self.out1,
            ) {
                self.port.write_all(&self.out1[..m]).map_err(|_| PortGone)?;
            }
            if let Some(m) = dxl1::sync_write(
                reg::TORQUE_ENABLE,
                1,
                &self.ids,
                &zeros[..n],
                &mut self.out1,
            ) {
                self.port.write_all(&self.out1[..m]).map_err(|_| PortGone)?;
            }
        }
        let _ = self.port.flush();
        Ok(())
    }
}

/// Why a single write failed: no status came back (`answered` false), or one with an error.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteError {
    pub answered: bool,
    pub what: String,
}

impl std::fmt::Display for WriteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.what)
    }
}

/// Writes `data` at `addr` of servo `id` in `protocol` and checks its status (set-up and
/// arm-scan only: it may wait `timeout` three times).
pub fn write_register<P: Port>(
    port: &mut P,
    protocol: ArmProtocol,
    id: u8,
    addr: u16,
    data: &[u8],
    timeout: Duration,
) -> Result<(), WriteError> {
    let no_answer = |what: String| WriteError {
        answered: false,
        what,
    };
    let refused = |what: String| WriteError {
        answered: true,
        what,
    };
    let mut params = [0u8; 16];
    match protocol {
        ArmProtocol::V1 => {
            let a = u8::try_from(addr)
                .map_err(|_| refused(format!("address {addr} beyond the 1.0 table")))?;
            if data.len() > 15 {
                return Err(refused("more than 15 bytes".into()));
            }
            params[0] = a;
            params[1..1 + data.len()].copy_from_slice(data);
            let (e, _, _) = request_v1(
                port,
                id,
                inst::WRITE,
                &params[..1 + data.len()],
                timeout,
                SETUP_TRIES,
            )
            .map_err(no_answer)?;
            if e.0 & REQUEST_ERRORS != 0 {
                return Err(refused(format!("status error: {e}")));
            }
        }
        ArmProtocol::V2 => {
            if data.len() > 14 {
                return Err(refused("more than 14 bytes".into()));
            }
            params[..2].copy_from_slice(&addr.to_le_bytes());
            params[2..2 + data.len()].copy_from_slice(data);
            let (e, _, _) = request_v2(
                port,
                id,
                inst2::WRITE,
                &params[..2 + data.len()],
                timeout,
                SETUP_TRIES,
            )
            .map_err(no_answer)?;
            let err = dxl::StatusError::from_byte(e);
            if err.number != 0 {
                return Err(refused(err.name().to_string()));
            }
        }
    }
    Ok(())
}
