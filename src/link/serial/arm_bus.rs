//! The Dynamixel arm bus: the servos' setup, one 250 Hz cycle (Sync Write of Goal Velocity,
//! Sync Read of Present Velocity + Position), single reads, and the joint angles from the
//! readings (θ = T⁻¹ φ through each joint's calibration). Synchronous; the arm's I/O thread and
//! the calibration workflow drive it.

use super::port::{open, Port, PortGone};
use super::SerialError;
use crate::link::dxl::{self, inst, reg};
use crate::link::MAX_LINKS;
use crate::vehicle::{JointCalibration, Transmissions, Vehicle};
use serialport::TTYPort;
use std::time::{Duration, Instant};

/// Default arm-bus baud rate.
pub const ARM_BAUD: u32 = 1_000_000;
/// How long the arm thread waits for the servos' status packets [s].
const ARM_REPLY_TIMEOUT: Duration = Duration::from_millis(3);
/// Bus Watchdog setting: 100 ms (5 × 20 ms).
const BUS_WATCHDOG: u8 = 5;

/// Bus IDs (the vehicle file's, or 1, 2, … in order) and motor speed limits [rad/s] of the joints.
pub fn bus_ids_and_limits(vehicle: &Vehicle) -> (Vec<u8>, Vec<f64>) {
    vehicle
        .link_indices()
        .enumerate()
        .map(|(k, (i, j))| {
            let a = &vehicle.arms[i].links[j].actuator;
            (a.bus_id.unwrap_or(k as u8 + 1), a.velocity_limit)
        })
        .unzip()
}

/// The arm bus, synchronously: one 250 Hz cycle is a Sync Write of Goal Velocity and a Sync Read
/// of Present Velocity + Position (8 bytes at 128). Preallocated; used by the arm's I/O thread and
/// by the calibration workflow.
pub struct ArmBus<P: Port = TTYPort> {
    port: P,
    ids: Vec<u8>,
    rx: dxl::Decoder,
    out: [u8; dxl::MAX_PACKET],
    params: [u8; 128],
    buf: [u8; 256],
    got: [bool; MAX_LINKS],
}

/// What one cycle read.
#[derive(Debug, Clone, Copy, Default)]
pub struct ArmReading {
    /// Raw Present Position [ticks] and Present Velocity [0.229 rpm].
    pub position: [i32; MAX_LINKS],
    pub velocity: [i32; MAX_LINKS],
    /// Hardware Error Status bits | 0x80 of servos in alert.
    pub alerts: [u8; MAX_LINKS],
}

impl ArmBus<TTYPort> {
    /// Opens the bus and sets the servos up (ping, torque off, velocity mode, return delay 0,
    /// velocity limit, bus watchdog, torque on).
    pub fn open(port_name: &str, ids: &[u8], velocity_limits: &[f64]) -> Result<Self, SerialError> {
        Self::set_up(open(port_name, ARM_BAUD)?, port_name, ids, velocity_limits)
    }
}

impl<P: Port> ArmBus<P> {
    /// Sets the servos on `port` (named `port_name` in errors) up, as [`ArmBus::open`] does.
    pub fn set_up(
        mut port: P,
        port_name: &str,
        ids: &[u8],
        velocity_limits: &[f64],
    ) -> Result<Self, SerialError> {
        let limits: Vec<i32> = velocity_limits
            .iter()
            .map(|v| (v / dxl::VELOCITY_UNIT).round() as i32)
            .collect();
        setup_servos(&mut port, port_name, ids, &limits)?;
        Ok(Self::with_port(port, ids))
    }

    /// The bus on `port`, its servos `ids` already set up.
    pub fn with_port(port: P, ids: &[u8]) -> Self {
        Self {
            port,
            ids: ids.to_vec(),
            rx: dxl::Decoder::new(),
            out: [0; dxl::MAX_PACKET],
            params: [0; 128],
            buf: [0; 256],
            got: [false; MAX_LINKS],
        }
    }

    #[cfg(test)]
    pub(crate) fn port(&self) -> &P {
        &self.port
    }

    #[cfg(test)]
    pub(crate) fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    pub fn counters(&self) -> dxl::Counters {
        self.rx.counters
    }

    /// One cycle: Goal Velocity `goal` [raw units] out, positions and velocities in. `Ok(true)`
    /// when every servo answered, `Err` when the port is gone.
    pub fn cycle(&mut self, goal: &[i32], reading: &mut ArmReading) -> Result<bool, PortGone> {
        let n = self.ids.len();
        let addr = reg::GOAL_VELOCITY.to_le_bytes();
        self.params[..4].copy_from_slice(&[addr[0], addr[1], 4, 0]);
        let mut len = 4;
        for k in 0..n {
            self.params[len] = self.ids[k];
            self.params[len + 1..len + 5].copy_from_slice(&goal[k].to_le_bytes());
            len += 5;
        }
        if let Some(m) = dxl::encode(
            dxl::BROADCAST,
            inst::SYNC_WRITE,
            &self.params[..len],
            &mut self.out,
        ) {
            self.port.write_all(&self.out[..m]).map_err(|_| PortGone)?;
        }
        let p = dxl::addr_len(reg::PRESENT_VELOCITY, 8);
        self.params[..4].copy_from_slice(&p);
        self.params[4..4 + n].copy_from_slice(&self.ids);
        self.rx.reset();
        if let Some(m) = dxl::encode(
            dxl::BROADCAST,
            inst::SYNC_READ,
            &self.params[..4 + n],
            &mut self.out,
        ) {
            self.port.write_all(&self.out[..m]).map_err(|_| PortGone)?;
        }
        self.got[..n].iter_mut().for_each(|g| *g = false);
        reading.alerts[..n].iter_mut().for_each(|a| *a = 0);
        let deadline = Instant::now() + ARM_REPLY_TIMEOUT;
        while self.got[..n].iter().any(|g| !g) && Instant::now() < deadline {
            let k = match self.port.read(&mut self.buf) {
                Ok(k) => k,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
                Err(_) => return Err(PortGone),
            };
            for &b in &self.buf[..k] {
                let Some(pk) = self.rx.push(b) else { continue };
                let Some(j) = self.ids.iter().position(|id| *id == pk.id) else {
                    continue;
                };
                if pk.instruction != inst::STATUS || pk.params.len() != 9 {
                    continue;
                }
                if dxl::StatusError::from_byte(pk.params[0]).alert {
                    reading.alerts[j] = 0x80;
                }
                let d = &pk.params[1..];
                reading.velocity[j] = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                reading.position[j] = i32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                self.got[j] = true;
            }
        }
        // A hardware alert: read Hardware Error Status to say what it is.
        for j in 0..n {
            if reading.alerts[j] != 0 {
                reading.alerts[j] |=
                    self.read_u8(self.ids[j], reg::HARDWARE_ERROR).unwrap_or(0) & 0x7F;
            }
        }
        Ok(self.got[..n].iter().all(|g| *g))
    }

    /// Reads Present Load of servo `id` [0.1 % of stall torque, signed].
    pub fn read_load(&mut self, id: u8) -> Option<i16> {
        let mut d = [0u8; 2];
        self.read(id, reg::PRESENT_LOAD, &mut d)?;
        Some(i16::from_le_bytes(d))
    }

    /// Reads `out.len()` bytes of a servo's control table at `addr`.
    pub fn read(&mut self, id: u8, addr: u16, out: &mut [u8]) -> Option<()> {
        let p = dxl::addr_len(addr, out.len() as u16);
        let m = dxl::encode(id, inst::READ, &p, &mut self.out)?;
        self.rx.reset();
        self.port.write_all(&self.out[..m]).ok()?;
        let deadline = Instant::now() + ARM_REPLY_TIMEOUT;
        while Instant::now() < deadline {
            let k = self.port.read(&mut self.buf).unwrap_or_default();
            for &b in &self.buf[..k] {
                if let Some(pk) = self.rx.push(b) {
                    if pk.id == id
                        && pk.instruction == inst::STATUS
                        && pk.params.len() == 1 + out.len()
                    {
                        out.copy_from_slice(&pk.params[1..]);
                        return Some(());
                    }
                }
            }
        }
        None
    }

    /// Reads one byte of a servo's control table.
    pub fn read_u8(&mut self, id: u8, addr: u16) -> Option<u8> {
        let mut d = [0u8; 1];
        self.read(id, addr, &mut d)?;
        Some(d[0])
    }
}

/// Motor angles [rad] and rates [rad/s] from raw readings, through each joint's calibration,
/// then the relative joint angles and rates θ = T⁻¹ φ along each arm (CONVENTIONS §1).
pub fn joints_from_reading(
    reading: &ArmReading,
    transmissions: &Transmissions,
    cal: &[JointCalibration],
    theta: &mut [f64],
    dtheta: &mut [f64],
) {
    let n = theta.len().min(MAX_LINKS);
    let mut phi = [0.0; MAX_LINKS];
    let mut dphi = [0.0; MAX_LINKS];
    for k in 0..n {
        phi[k] = cal[k].direction
            * (reading.position[k] - cal[k].zero_ticks) as f64
            * dxl::POSITION_UNIT;
        dphi[k] = cal[k].direction * reading.velocity[k] as f64 * dxl::VELOCITY_UNIT;
    }
    transmissions.joint_from_motor(&phi[..n], theta);
    transmissions.joint_from_motor(&dphi[..n], dtheta);
}

fn setup_servos<P: Port>(
    arm: &mut P,
    port: &str,
    ids: &[u8],
    limits: &[i32],
) -> Result<(), SerialError> {
    let mut rx = dxl::Decoder::new();
    let mut out = [0u8; dxl::MAX_PACKET];
    let servo_err = |id: u8, what: String| SerialError::Servo {
        port: port.to_string(),
        id,
        what,
    };
    let mut request = |id: u8,
                       instruction: u8,
                       params: &[u8],
                       rx: &mut dxl::Decoder|
     -> Result<(u8, u8), String> {
        let n = dxl::encode(id, instruction, params, &mut out).ok_or("packet too long")?;
        // Three tries: a reply lost to line noise is not a missing servo.
        for _ in 0..3 {
            arm.clear_input();
            rx.reset();
            arm.write_all(&out[..n]).map_err(|e| e.to_string())?;
            let deadline = Instant::now() + Duration::from_millis(100);
            let mut buf = [0u8; 64];
            while Instant::now() < deadline {
                let k = arm.read(&mut buf).unwrap_or(0);
                for &b in &buf[..k] {
                    if let Some(p) = rx.push(b) {
                        if p.id == id && p.instruction == inst::STATUS && !p.params.is_empty() {
                            return Ok((p.params[0], p.params.get(1).copied().unwrap_or(0)));
                        }
                    }
                }
            }
        }
        Err("did not answer within 100 ms, three times".into())
    };
    for (&id, &limit) in ids.iter().zip(limits) {
        let steps: [(&str, u8, Vec<u8>); 7] = [
            ("ping", inst::PING, vec![]),
            (
                "torque off",
                inst::WRITE,
                [&reg::TORQUE_ENABLE.to_le_bytes()[..], &[0]].concat(),
            ),
            (
                "velocity mode",
                inst::WRITE,
                [
                    &reg::OPERATING_MODE.to_le_bytes()[..],
                    &[dxl::MODE_VELOCITY],
                ]
                .concat(),
            ),
            (
                "return delay 0",
                inst::WRITE,
                [&reg::RETURN_DELAY.to_le_bytes()[..], &[0]].concat(),
            ),
            (
                "velocity limit",
                inst::WRITE,
                [&reg::VELOCITY_LIMIT.to_le_bytes()[..], &limit.to_le_bytes()].concat(),
            ),
            (
                "bus watchdog",
                inst::WRITE,
                [&reg::BUS_WATCHDOG.to_le_bytes()[..], &[BUS_WATCHDOG]].concat(),
            ),
            (
                "torque on",
                inst::WRITE,
                [&reg::TORQUE_ENABLE.to_le_bytes()[..], &[1]].concat(),
            ),
        ];
        for (what, instruction, params) in steps.iter() {
            let (e, _) = request(id, *instruction, params, &mut rx)
                .map_err(|e| servo_err(id, format!("{what}: {e}")))?;
            let err = dxl::StatusError::from_byte(e);
            if err.alert {
                // Say what the alert is: Hardware Error Status (address 70), by name.
                let bits = request(
                    id,
                    inst::READ,
                    &dxl::addr_len(reg::HARDWARE_ERROR, 1),
                    &mut rx,
                )
                .map_or(0, |(_, b)| b);
                let names: Vec<&str> = dxl::hardware_error_names(bits).collect();
                return Err(servo_err(
                    id,
                    format!(
                        "{what}: hardware alert: {}",
                        if names.is_empty() {
                            "unknown".to_string()
                        } else {
                            names.join(", ")
                        }
                    ),
                ));
            }
            if !err.is_ok() {
                return Err(servo_err(id, format!("{what}: {}", err.name())));
            }
        }
    }
    Ok(())
}
