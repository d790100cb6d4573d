//! The HIL's servos: MX servos on the arm's pseudo-terminal, in Protocol 1.0 (the stock
//! firmware) or 2.0 (MX(2.0)), each with its control table, answering as the real ones do
//! (CONVENTIONS §6.2). They start from their stock settings except the ID, which the vehicle
//! file gives: the Baud Rate register at the stock rate (1.0: 34 = 57142 bps; 2.0: 1 = 57600),
//! a 500 µs return delay, joint (1.0) or position (2.0) mode, and each its own encoder zero.
//!
//! **Baud rate.** A pseudo-terminal carries bytes at any rate, but the station's side sets one,
//! which the master end reads back (termios). A servo hears and answers only when that rate
//! is within 3 % of its Baud Rate register's, as a UART would: a servo at 57142 bps ignores a
//! station at 1 Mbps. Its return delay is kept in its register only: the emulator answers
//! within one step (0.5 ms), and a pseudo-terminal has no wire timing to honour.
//!
//! **Protocol 1.0** ([`crate::link::dxl1`]): ping, read, write, sync write, bulk read (each
//! listed servo answers in turn; a listed ID that is absent or deaf stalls the rest of the
//! chain, as on a real bus). The EEPROM stays writable with the torque on (unlike 2.0). Wheel
//! mode is both angle limits 0; in joint mode the servo holds still here. An overload (fault
//! `overload_id`) raises the overload bit in every status, turns the torque off and drops
//! Torque Limit to 0, as the real alarm shutdown does: the torque stays off until Torque Limit
//! is written again. There is no bus watchdog: a servo keeps its last Moving Speed.
//!
//! **Protocol 2.0** ([`crate::link::dxl`]): ping, read, write, sync read/write, status, the
//! bus watchdog, EEPROM locked while the torque is on.

use crate::link::dxl::{self, inst, reg};
use crate::link::dxl1;
use crate::vehicle::{ArmProtocol, ServoModel, Vehicle};
use serialport::{SerialPort, TTYPort};
use std::io::Write;
use std::time::Instant;

/// Encoder zero of emulated servo k [ticks]: each is assembled at its own angle, as real ones
/// are, so that the station must calibrate (`pam-station calibrate`).
pub fn zero_offset_ticks(k: usize) -> i32 {
    crate::vehicle::DEFAULT_ZERO_TICKS + 371 * k as i32
}

/// Firmware versions the emulated servos report.
const FIRMWARE_V1: u8 = 0x27;
const FIRMWARE_V2: u8 = 0x2C;

/// How the emulated servos start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoSetup {
    /// Their firmware's protocol.
    pub protocol: ArmProtocol,
    /// The rate their Baud Rate register gives [bps]: stock, or what a lab has set.
    pub baud: u32,
}

impl ServoSetup {
    /// As shipped: 1.0 at register 34 (57142 bps), 2.0 at register 1 (57600 bps).
    pub fn stock(protocol: ArmProtocol) -> Self {
        Self {
            protocol,
            baud: match protocol {
                ArmProtocol::V1 => 57_142,
                ArmProtocol::V2 => 57_600,
            },
        }
    }

    /// In the vehicle file's protocol, at its bus's rate (set up already, as for a flight).
    pub fn for_flight(vehicle: &Vehicle) -> Self {
        Self {
            protocol: vehicle.arm_bus.protocol,
            baud: vehicle.arm_bus.baud,
        }
    }
}

/// The Baud Rate register value for `bps` in `protocol`, if there is one.
pub fn baud_register(protocol: ArmProtocol, bps: u32) -> Option<u8> {
    match protocol {
        ArmProtocol::V1 => dxl1::register_for_baud(bps),
        ArmProtocol::V2 => dxl::register_for_baud(bps),
    }
}

/// The rate of a Baud Rate register value in `protocol` [bps].
pub fn baud_of_register(protocol: ArmProtocol, value: u8) -> Option<u32> {
    match protocol {
        ArmProtocol::V1 => dxl1::baud_from_register(value),
        ArmProtocol::V2 => dxl::baud_from_register(value),
    }
}

/// What the station has left a servo at (for tests and the HIL's report).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoRegisters {
    pub id: u8,
    pub torque_enable: bool,
    /// The commanded speed [the protocol's units, signed]: Goal Velocity (2.0) or Moving
    /// Speed (1.0).
    pub goal_speed: i32,
    /// 1.0: Torque Limit; 2.0: 1023 unless in alert (0).
    pub torque_limit: u16,
    /// Velocity mode (2.0) or wheel mode (1.0).
    pub velocity_mode: bool,
    /// Return Delay Time register [2 µs].
    pub return_delay: u8,
    /// The rate the Baud Rate register gives [bps].
    pub baud: u32,
}

/// Table size: the larger of the two control tables.
const TABLE: usize = reg::TABLE_SIZE;

/// One emulated servo.
struct Servo {
    id: u8,
    table: [u8; TABLE],
    last_rx: Instant,
    /// 1.0: the overload alarm has tripped (its bit stays in every status).
    tripped: bool,
}

impl Servo {
    fn u8_at(&self, a: usize) -> u8 {
        self.table[a]
    }
    fn u16_at(&self, a: usize) -> u16 {
        u16::from_le_bytes([self.table[a], self.table[a + 1]])
    }
    fn i32_at(&self, a: usize) -> i32 {
        i32::from_le_bytes([
            self.table[a],
            self.table[a + 1],
            self.table[a + 2],
            self.table[a + 3],
        ])
    }
    fn set_u16(&mut self, a: usize, v: u16) {
        self.table[a..a + 2].copy_from_slice(&v.to_le_bytes());
    }
    fn set_i32(&mut self, a: usize, v: i32) {
        self.table[a..a + 4].copy_from_slice(&v.to_le_bytes());
    }
}

/// The servos on the arm's pseudo-terminal (its master end).
pub struct ServoBus {
    port: TTYPort,
    protocol: ArmProtocol,
    servos: Vec<Servo>,
    rx2: dxl::Decoder,
    rx1: dxl1::Decoder,
    packet2: [u8; dxl::MAX_PACKET],
    packet1: [u8; dxl1::MAX_PACKET],
    buf: [u8; 512],
    /// Stall torque of each servo [N m].
    stall: Vec<f64>,
    rng: crate::sim::Rng,
    /// The station's rate [bps] while its end was last open (`None`: never, or unreadable).
    host: Option<u32>,
}

/// One request decoded this step (copied out of the decoder).
#[derive(Clone, Copy)]
struct Request {
    id: u8,
    instruction: u8,
    params: [u8; 64],
    len: usize,
}

impl ServoBus {
    /// The vehicle's servos (one per link, the file's IDs or 1, 2, …, its models, MX-64 where
    /// it names none) on `port`, set up as `setup` says.
    pub fn new(vehicle: &Vehicle, port: TTYPort, setup: ServoSetup) -> Self {
        let protocol = setup.protocol;
        let mut servos = Vec::new();
        for (k, (i, j)) in vehicle.link_indices().enumerate() {
            let a = &vehicle.arms[i].links[j].actuator;
            let id = a.bus_id.unwrap_or(k as u8 + 1);
            let model = a.servo.unwrap_or(ServoModel::Mx64);
            let mut s = Servo {
                id,
                table: [0; TABLE],
                last_rx: Instant::now(),
                tripped: false,
            };
            s.set_u16(0, model.model_number(protocol));
            let baud = baud_register(protocol, setup.baud).unwrap_or(match protocol {
                ArmProtocol::V1 => dxl1::STOCK_BAUD_REGISTER,
                ArmProtocol::V2 => 1,
            });
            match protocol {
                ArmProtocol::V1 => {
                    use dxl1::reg as r;
                    s.table[r::FIRMWARE_VERSION as usize] = FIRMWARE_V1;
                    s.table[r::ID as usize] = id;
                    s.table[r::BAUD_RATE as usize] = baud;
                    s.table[r::RETURN_DELAY as usize] = dxl1::STOCK_RETURN_DELAY;
                    // Joint mode, as shipped: CW 0, CCW 4095.
                    s.set_u16(r::CCW_ANGLE_LIMIT as usize, 4095);
                    s.table[11] = 80; // highest limit temperature [°C]
                    s.table[12] = 60; // lowest limit voltage [0.1 V]
                    s.table[13] = 160; // highest limit voltage
                    s.set_u16(14, dxl1::TORQUE_LIMIT_MAX); // Max Torque
                    s.table[r::STATUS_RETURN_LEVEL as usize] = 2;
                    s.table[r::ALARM_LED as usize] = dxl1::STOCK_SHUTDOWN;
                    s.table[r::SHUTDOWN as usize] = dxl1::STOCK_SHUTDOWN;
                    s.set_u16(r::TORQUE_LIMIT as usize, dxl1::TORQUE_LIMIT_MAX);
                    s.table[r::PRESENT_VOLTAGE as usize] = 120;
                    s.table[r::PRESENT_TEMPERATURE as usize] = 32;
                }
                ArmProtocol::V2 => {
                    s.table[dxl::REG_FIRMWARE as usize] = FIRMWARE_V2;
                    s.table[dxl::REG_ID as usize] = id;
                    s.table[dxl::REG_BAUD_RATE as usize] = baud;
                    s.table[reg::RETURN_DELAY as usize] = 250;
                    s.table[reg::OPERATING_MODE as usize] = 3; // position mode, as shipped
                    let limit = (a.velocity_limit / dxl::VELOCITY_UNIT).round() as i32;
                    s.set_i32(reg::VELOCITY_LIMIT as usize, limit);
                }
            }
            servos.push(s);
        }
        let stall = vehicle
            .link_indices()
            .map(|(i, j)| vehicle.arms[i].links[j].actuator.torque_limit)
            .collect();
        Self {
            port,
            protocol,
            servos,
            rx2: dxl::Decoder::new(),
            rx1: dxl1::Decoder::new(),
            packet2: [0; dxl::MAX_PACKET],
            packet1: [0; dxl1::MAX_PACKET],
            buf: [0; 512],
            stall,
            rng: crate::sim::Rng::new(0xD15E1),
            host: None,
        }
    }

    /// The servos' protocol.
    pub fn protocol(&self) -> ArmProtocol {
        self.protocol
    }

    /// Makes the port non-blocking (the HIL's thread polls it each step).
    pub fn set_nonblocking(&mut self) {
        let _ = self.port.set_timeout(std::time::Duration::ZERO);
    }

    /// The station's rate [bps], as its end of the pseudo-terminal is set, while that end is
    /// open. Once it closes, its settings reset, but the bytes it sent before are still to be
    /// read at the rate they were sent at: the last rate seen open stands.
    fn update_host_baud(&mut self) {
        let mut p = libc::pollfd {
            fd: std::os::fd::AsRawFd::as_raw_fd(&self.port),
            events: 0,
            revents: 0,
        };
        // SAFETY: one valid pollfd, no wait.
        let n = unsafe { libc::poll(&mut p, 1, 0) };
        let closed = n > 0 && p.revents & libc::POLLHUP != 0;
        if !closed {
            self.host = self.port.baud_rate().ok();
        }
    }

    /// Reads what is waiting on the master end, without waiting. Not `TTYPort::read`: that
    /// fails as soon as the station's end has closed (a hang-up), even with its last bytes still
    /// waiting, and those bytes (a stop: speed 0, torque off) reach a real servo.
    fn read_available(&mut self) -> usize {
        let fd = std::os::fd::AsRawFd::as_raw_fd(&self.port);
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, no wait; then a read into our own buffer, at most its size.
        unsafe {
            if libc::poll(&mut p, 1, 0) <= 0 || p.revents & libc::POLLIN == 0 {
                return 0;
            }
            let n = libc::read(fd, self.buf.as_mut_ptr().cast(), self.buf.len());
            usize::try_from(n).unwrap_or(0)
        }
    }

    /// Whether servo `k` hears the station's rate.
    fn hears(&self, k: usize, host: Option<u32>) -> bool {
        let reg_addr = match self.protocol {
            ArmProtocol::V1 => dxl1::reg::BAUD_RATE as usize,
            ArmProtocol::V2 => dxl::REG_BAUD_RATE as usize,
        };
        let servo = baud_of_register(self.protocol, self.servos[k].u8_at(reg_addr));
        match (host, servo) {
            (Some(h), Some(s)) => dxl1::bauds_match(h, s),
            // A port whose rate cannot be read: every servo hears it.
            (None, _) => true,
            (Some(_), None) => false,
        }
    }

    /// One step: reads what the station sent and answers it. `ppm` corrupts outgoing bytes,
    /// `stalled` servos answer nothing, `overload_id` (0: none) is in overload.
    pub fn service(&mut self, ppm: u64, stalled: bool, overload_id: u8) {
        self.overload(overload_id);
        self.update_host_baud();
        let n = self.read_available();
        let mut requests = [Request {
            id: 0,
            instruction: 0,
            params: [0; 64],
            len: 0,
        }; 16];
        let mut count = 0;
        for i in 0..n {
            let b = self.buf[i];
            let p = match self.protocol {
                ArmProtocol::V1 => self.rx1.push(b).map(|p| (p.id, p.instruction, p.params)),
                ArmProtocol::V2 => self.rx2.push(b).map(|p| (p.id, p.instruction, p.params)),
            };
            if let Some((id, instruction, params)) = p {
                if count < requests.len() && params.len() <= 64 {
                    let r = &mut requests[count];
                    r.id = id;
                    r.instruction = instruction;
                    r.params[..params.len()].copy_from_slice(params);
                    r.len = params.len();
                    count += 1;
                }
            }
        }
        let host = self.host;
        for r in requests.iter().take(count) {
            let params = &r.params[..r.len];
            match self.protocol {
                ArmProtocol::V1 => self.handle_v1(r.id, r.instruction, params, ppm, stalled, host),
                ArmProtocol::V2 => self.handle_v2(r.id, r.instruction, params, ppm, stalled, host),
            }
        }
        if self.protocol == ArmProtocol::V2 {
            // Bus watchdog: no instruction for its period stops the motor.
            for s in &mut self.servos {
                let wd = s.u8_at(reg::BUS_WATCHDOG as usize);
                if wd > 0
                    && wd != 0xFF
                    && s.last_rx.elapsed().as_secs_f64() > wd as f64 * dxl::WATCHDOG_UNIT
                {
                    s.set_i32(reg::GOAL_VELOCITY as usize, 0);
                    s.table[reg::BUS_WATCHDOG as usize] = 0xFF; // tripped: Goal Velocity ignored
                }
            }
        }
    }

    fn overload(&mut self, id: u8) {
        if id == 0 {
            return;
        }
        let protocol = self.protocol;
        let Some(s) = self.servos.iter_mut().find(|s| s.id == id) else {
            return;
        };
        match protocol {
            ArmProtocol::V2 => {
                s.table[reg::HARDWARE_ERROR as usize] = 0x20;
                s.table[reg::TORQUE_ENABLE as usize] = 0;
            }
            ArmProtocol::V1 => {
                // The alarm shutdown, once: torque off, Torque Limit 0, the bit from now on.
                if !s.tripped {
                    s.tripped = true;
                    s.table[dxl1::reg::TORQUE_ENABLE as usize] = 0;
                    s.set_u16(dxl1::reg::TORQUE_LIMIT as usize, 0);
                }
            }
        }
    }

    fn send(&mut self, n: usize, v1: bool, ppm: u64) {
        let out = if v1 {
            &mut self.packet1[..n]
        } else {
            &mut self.packet2[..n]
        };
        if ppm > 0 {
            for b in out.iter_mut() {
                if self.rng.uniform() * 1e6 < ppm as f64 {
                    *b ^= 1 << (self.rng.next_u64() % 8);
                }
            }
        }
        let _ = self.port.write_all(out);
    }

    // ---- Protocol 1.0 ----

    fn status_v1(&mut self, k: usize, error: u8, data: &[u8], ppm: u64) {
        let s = &self.servos[k];
        let e = error
            | if s.tripped {
                dxl1::StatusError::OVERLOAD
            } else {
                0
            };
        let id = s.id;
        if let Some(n) = dxl1::encode(id, e, data, &mut self.packet1) {
            self.send(n, true, ppm);
        }
    }

    /// Whether a 1.0 write of `data` at `addr` is one the servo takes: inside the table, not
    /// over the read-only model number or present values, each value in its range.
    fn write_ok_v1(addr: usize, data: &[u8]) -> bool {
        use dxl1::reg as r;
        let end = addr + data.len();
        if data.is_empty() || end > dxl1::reg::TABLE_SIZE {
            return false;
        }
        let read_only = |a: usize| a < 3 || (36..=46).contains(&a);
        if (addr..end).any(read_only) {
            return false;
        }
        let byte = |a: u8| {
            (addr..end)
                .contains(&usize::from(a))
                .then(|| data[usize::from(a) - addr])
        };
        let word = |a: u8| {
            let a = usize::from(a);
            (addr <= a && a + 1 < end)
                .then(|| u16::from_le_bytes([data[a - addr], data[a + 1 - addr]]))
        };
        byte(r::ID).is_none_or(|v| v < dxl1::BROADCAST)
            && byte(r::BAUD_RATE).is_none_or(|v| v <= 252)
            && byte(r::TORQUE_ENABLE).is_none_or(|v| v <= 1)
            && word(r::MOVING_SPEED).is_none_or(|v| v <= 2047)
            && word(r::TORQUE_LIMIT).is_none_or(|v| v <= 1023)
            && word(r::CW_ANGLE_LIMIT).is_none_or(|v| v <= 4095)
            && word(r::CCW_ANGLE_LIMIT).is_none_or(|v| v <= 4095)
    }

    fn handle_v1(
        &mut self,
        id: u8,
        instr: u8,
        params: &[u8],
        ppm: u64,
        stalled: bool,
        host: Option<u32>,
    ) {
        use dxl1::{inst as i1, reg as r};
        let now = Instant::now();
        match instr {
            i1::SYNC_WRITE if id == dxl1::BROADCAST => {
                let Some((addr, entries)) = dxl1::sync_write_entries(params) else {
                    return;
                };
                let addr = usize::from(addr);
                for (sid, data) in entries {
                    let Some(k) = self.servos.iter().position(|s| s.id == sid) else {
                        continue;
                    };
                    if !self.hears(k, host) {
                        continue;
                    }
                    self.servos[k].last_rx = now;
                    if Self::write_ok_v1(addr, data) {
                        self.write_v1(k, addr, data);
                    }
                }
            }
            i1::BULK_READ if id == dxl1::BROADCAST => {
                let Some(entries) = dxl1::bulk_entries(params) else {
                    return;
                };
                let mut list = [(0u8, 0u8, 0u8); 32];
                let mut m = 0;
                for e in entries.take(list.len()) {
                    list[m] = (e.id, e.addr, e.len);
                    m += 1;
                }
                // Each listed servo answers once the one before it has: an absent or deaf one
                // stalls the rest of the chain.
                for &(sid, addr, len) in &list[..m] {
                    let Some(k) = self.servos.iter().position(|s| s.id == sid) else {
                        return;
                    };
                    if stalled || !self.hears(k, host) {
                        return;
                    }
                    self.servos[k].last_rx = now;
                    let (a, l) = (usize::from(addr), usize::from(len));
                    if a + l <= r::TABLE_SIZE && l <= 64 {
                        let mut d = [0u8; 64];
                        d[..l].copy_from_slice(&self.servos[k].table[a..a + l]);
                        self.status_v1(k, 0, &d[..l], ppm);
                    } else {
                        self.status_v1(k, dxl1::StatusError::RANGE, &[], ppm);
                    }
                }
            }
            _ => {
                // Broadcast writes are taken by every servo that hears them, unanswered.
                for k in 0..self.servos.len() {
                    if !(self.servos[k].id == id || id == dxl1::BROADCAST) || !self.hears(k, host) {
                        continue;
                    }
                    self.servos[k].last_rx = now;
                    let answer = id != dxl1::BROADCAST
                        && !stalled
                        && self.servos[k].u8_at(r::STATUS_RETURN_LEVEL as usize) > 0;
                    match instr {
                        i1::PING => {
                            if answer {
                                self.status_v1(k, 0, &[], ppm);
                            }
                        }
                        i1::READ if params.len() == 2 => {
                            let (a, l) = (usize::from(params[0]), usize::from(params[1]));
                            if !answer {
                                continue;
                            }
                            if l > 0 && a + l <= r::TABLE_SIZE && l <= 64 {
                                let mut d = [0u8; 64];
                                d[..l].copy_from_slice(&self.servos[k].table[a..a + l]);
                                self.status_v1(k, 0, &d[..l], ppm);
                            } else {
                                self.status_v1(k, dxl1::StatusError::RANGE, &[], ppm);
                            }
                        }
                        i1::WRITE if params.len() >= 2 => {
                            let addr = usize::from(params[0]);
                            let data = &params[1..];
                            let locked = self.servos[k].u8_at(r::LOCK as usize) == 1
                                && addr < usize::from(r::RAM_START);
                            if !locked && Self::write_ok_v1(addr, data) {
                                // The reply comes from the ID that was asked, at the old rate:
                                // it is sent before the new values take effect.
                                if answer
                                    && self.servos[k].u8_at(r::STATUS_RETURN_LEVEL as usize) == 2
                                {
                                    self.status_v1(k, 0, &[], ppm);
                                }
                                self.write_v1(k, addr, data);
                            } else if answer
                                && self.servos[k].u8_at(r::STATUS_RETURN_LEVEL as usize) == 2
                            {
                                self.status_v1(k, dxl1::StatusError::RANGE, &[], ppm);
                            }
                        }
                        _ => {
                            if answer {
                                self.status_v1(k, dxl1::StatusError::INSTRUCTION, &[], ppm);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Writes `data` at `addr` of servo `k` (checked already).
    fn write_v1(&mut self, k: usize, addr: usize, data: &[u8]) {
        let s = &mut self.servos[k];
        s.table[addr..addr + data.len()].copy_from_slice(data);
        s.id = s.table[dxl1::reg::ID as usize];
    }

    // ---- Protocol 2.0 ----

    fn status_v2(&mut self, k: usize, error: u8, data: &[u8], ppm: u64) {
        let mut params = [0u8; 65];
        let s = &self.servos[k];
        let alert = s.table[reg::HARDWARE_ERROR as usize] != 0;
        params[0] = error | if alert { 0x80 } else { 0 };
        params[1..1 + data.len()].copy_from_slice(data);
        let id = s.id;
        if let Some(n) = dxl::encode(
            id,
            inst::STATUS,
            &params[..1 + data.len()],
            &mut self.packet2,
        ) {
            self.send(n, false, ppm);
        }
    }

    fn handle_v2(
        &mut self,
        id: u8,
        instr: u8,
        params: &[u8],
        ppm: u64,
        stalled: bool,
        host: Option<u32>,
    ) {
        let now = Instant::now();
        match instr {
            inst::SYNC_WRITE if params.len() >= 4 => {
                let addr = u16::from_le_bytes([params[0], params[1]]) as usize;
                let len = u16::from_le_bytes([params[2], params[3]]) as usize;
                let mut i = 4;
                while i + 1 + len <= params.len() {
                    let sid = params[i];
                    if let Some(k) = self.servos.iter().position(|s| s.id == sid) {
                        if self.hears(k, host) {
                            let s = &mut self.servos[k];
                            s.last_rx = now;
                            if addr + len <= TABLE && s.u8_at(reg::BUS_WATCHDOG as usize) != 0xFF {
                                s.table[addr..addr + len]
                                    .copy_from_slice(&params[i + 1..i + 1 + len]);
                            }
                        }
                    }
                    i += 1 + len;
                }
            }
            inst::SYNC_READ if params.len() >= 4 => {
                if stalled {
                    return;
                }
                let addr = u16::from_le_bytes([params[0], params[1]]) as usize;
                let len = u16::from_le_bytes([params[2], params[3]]) as usize;
                for &sid in &params[4..] {
                    if let Some(k) = self.servos.iter().position(|s| s.id == sid) {
                        if !self.hears(k, host) {
                            continue;
                        }
                        self.servos[k].last_rx = now;
                        if addr + len <= TABLE {
                            let mut d = [0u8; 64];
                            let l = len.min(64);
                            d[..l].copy_from_slice(&self.servos[k].table[addr..addr + l]);
                            self.status_v2(k, 0, &d[..l], ppm);
                        }
                    }
                }
            }
            _ => {
                let Some(k) = self.servos.iter().position(|s| s.id == id) else {
                    return;
                };
                if stalled || !self.hears(k, host) {
                    return;
                }
                self.servos[k].last_rx = now;
                match instr {
                    inst::PING => {
                        let t = &self.servos[k].table;
                        let m = [t[0], t[1], t[dxl::REG_FIRMWARE as usize]];
                        self.status_v2(k, 0, &m, ppm);
                    }
                    inst::READ if params.len() == 4 => {
                        let addr = u16::from_le_bytes([params[0], params[1]]) as usize;
                        let len = u16::from_le_bytes([params[2], params[3]]) as usize;
                        if addr + len <= TABLE && len <= 32 {
                            let mut d = [0u8; 32];
                            d[..len].copy_from_slice(&self.servos[k].table[addr..addr + len]);
                            self.status_v2(k, 0, &d[..len], ppm);
                        } else {
                            self.status_v2(k, 7, &[], ppm); // access error
                        }
                    }
                    inst::WRITE if params.len() >= 3 => {
                        let addr = u16::from_le_bytes([params[0], params[1]]) as usize;
                        let data = &params[2..];
                        let torque_on = self.servos[k].u8_at(reg::TORQUE_ENABLE as usize) == 1;
                        let eeprom = addr < reg::TORQUE_ENABLE as usize;
                        if addr + data.len() > TABLE || (eeprom && torque_on) {
                            // Beyond the table, or EEPROM (mode, limits) while the torque is on.
                            self.status_v2(k, 7, &[], ppm);
                        } else {
                            self.status_v2(k, 0, &[], ppm);
                            let s = &mut self.servos[k];
                            s.table[addr..addr + data.len()].copy_from_slice(data);
                            s.id = s.table[dxl::REG_ID as usize];
                            if addr == reg::BUS_WATCHDOG as usize {
                                s.last_rx = now;
                            }
                        }
                    }
                    _ => self.status_v2(k, 2, &[], ppm), // instruction error
                }
            }
        }
    }

    // ---- The plant's side ----

    /// Each servo's commanded motor speed [rad/s]: its goal while it drives (torque on, in
    /// velocity/wheel mode, with torque to give), else 0 (it holds still here).
    pub fn joint_commands(&self, out: &mut [f64]) {
        for (o, s) in out.iter_mut().zip(&self.servos) {
            *o = match self.protocol {
                ArmProtocol::V2 => {
                    let on = s.u8_at(reg::TORQUE_ENABLE as usize) == 1
                        && s.u8_at(reg::OPERATING_MODE as usize) == dxl::MODE_VELOCITY;
                    let limit = s.i32_at(reg::VELOCITY_LIMIT as usize).saturating_abs();
                    let goal = s.i32_at(reg::GOAL_VELOCITY as usize).clamp(-limit, limit);
                    if on {
                        goal as f64 * dxl::VELOCITY_UNIT
                    } else {
                        0.0
                    }
                }
                ArmProtocol::V1 => {
                    use dxl1::reg as r;
                    let wheel = s.u16_at(r::CW_ANGLE_LIMIT as usize) == 0
                        && s.u16_at(r::CCW_ANGLE_LIMIT as usize) == 0;
                    let on = s.u8_at(r::TORQUE_ENABLE as usize) == 1
                        && s.u16_at(r::TORQUE_LIMIT as usize) > 0
                        && wheel;
                    if on {
                        f64::from(dxl1::signed_speed(s.u16_at(r::MOVING_SPEED as usize)))
                            * dxl1::SPEED_UNIT
                    } else {
                        0.0
                    }
                }
            };
        }
    }

    /// The present values from the encoders: motor angles [rad], rates [rad/s] and torques
    /// [N m] of each servo.
    pub fn set_present(&mut self, angle: &[f64], rate: &[f64], torque: &[f64]) {
        let protocol = self.protocol;
        for (k, s) in self.servos.iter_mut().enumerate() {
            let (Some(&a), Some(&w), Some(&t)) = (angle.get(k), rate.get(k), torque.get(k)) else {
                continue;
            };
            let load = (t / self.stall[k] * 1000.0).round().clamp(-1000.0, 1000.0);
            match protocol {
                ArmProtocol::V2 => {
                    let pos = (a / dxl::POSITION_UNIT).round() as i32 + zero_offset_ticks(k);
                    s.set_i32(reg::PRESENT_POSITION as usize, pos);
                    s.set_i32(
                        reg::PRESENT_VELOCITY as usize,
                        (w / dxl::VELOCITY_UNIT).round() as i32,
                    );
                    // Present Load: 0.1 % of the stall torque per unit, signed.
                    s.set_u16(reg::PRESENT_LOAD as usize, (load as i16) as u16);
                }
                ArmProtocol::V1 => {
                    use dxl1::reg as r;
                    // One turn, 0–4095: the encoder wraps.
                    let ticks =
                        (a / dxl1::POSITION_UNIT).round() as i64 + i64::from(zero_offset_ticks(k));
                    s.set_u16(r::PRESENT_POSITION as usize, ticks.rem_euclid(4096) as u16);
                    let speed = (w.abs() / dxl1::SPEED_UNIT).round().min(1023.0) as u16;
                    let speed = if w < 0.0 && speed > 0 {
                        speed | dxl1::SPEED_CW
                    } else {
                        speed
                    };
                    s.set_u16(r::PRESENT_SPEED as usize, speed);
                    // Present Load: 0.1 % of the maximum, bit 10 clockwise.
                    let l = (load.abs() as u16).min(1023);
                    let l = if load < 0.0 && l > 0 {
                        l | dxl1::SPEED_CW
                    } else {
                        l
                    };
                    s.set_u16(r::PRESENT_LOAD as usize, l);
                }
            }
        }
    }

    /// Each servo's [`ServoRegisters`] into `out` (reusing its storage).
    pub fn registers(&self, out: &mut Vec<ServoRegisters>) {
        out.clear();
        for s in &self.servos {
            out.push(match self.protocol {
                ArmProtocol::V1 => {
                    use dxl1::reg as r;
                    ServoRegisters {
                        id: s.id,
                        torque_enable: s.u8_at(r::TORQUE_ENABLE as usize) == 1,
                        goal_speed: dxl1::signed_speed(s.u16_at(r::MOVING_SPEED as usize)),
                        torque_limit: s.u16_at(r::TORQUE_LIMIT as usize),
                        velocity_mode: s.u16_at(r::CW_ANGLE_LIMIT as usize) == 0
                            && s.u16_at(r::CCW_ANGLE_LIMIT as usize) == 0,
                        return_delay: s.u8_at(r::RETURN_DELAY as usize),
                        baud: baud_of_register(self.protocol, s.u8_at(r::BAUD_RATE as usize))
                            .unwrap_or(0),
                    }
                }
                ArmProtocol::V2 => ServoRegisters {
                    id: s.id,
                    torque_enable: s.u8_at(reg::TORQUE_ENABLE as usize) == 1,
                    goal_speed: s.i32_at(reg::GOAL_VELOCITY as usize),
                    torque_limit: if s.u8_at(reg::HARDWARE_ERROR as usize) != 0 {
                        0
                    } else {
                        1023
                    },
                    velocity_mode: s.u8_at(reg::OPERATING_MODE as usize) == dxl::MODE_VELOCITY,
                    return_delay: s.u8_at(reg::RETURN_DELAY as usize),
                    baud: baud_of_register(self.protocol, s.u8_at(dxl::REG_BAUD_RATE as usize))
                        .unwrap_or(0),
                },
            });
        }
    }

    /// A register of the servo with bus ID `id` (for tests: what the station left it at), or
    /// `None` without such a servo. `len` is 1 or 2 bytes.
    pub fn register(&self, id: u8, addr: usize, len: usize) -> Option<u16> {
        let s = self.servos.iter().find(|s| s.id == id)?;
        match len {
            1 => Some(u16::from(s.u8_at(addr))),
            2 => Some(s.u16_at(addr)),
            _ => None,
        }
    }
}
