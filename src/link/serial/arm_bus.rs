//! The Dynamixel arm bus: the servos' setup, one 250 Hz cycle, single reads, and the joint
//! angles from the readings (θ = T⁻¹ φ through each joint's calibration). Synchronous; the arm's
//! I/O thread and the calibration workflow drive it. The bus speaks the protocol the vehicle
//! file names (CONVENTIONS §6.2): this file has what is shared and Protocol 2.0 (Sync Write of
//! Goal Velocity, Sync Read of Present Velocity + Position); [`super::arm_bus1`] has 1.0.

use super::port::{open, Port, PortGone};
use super::SerialError;
use crate::link::dxl::{self, inst, reg};
use crate::link::{dxl1, MAX_LINKS};
use crate::vehicle::{ArmProtocol, JointCalibration, ServoModel, Transmissions, Vehicle};
use serialport::TTYPort;
use std::time::{Duration, Instant};

/// Default arm-bus baud rate.
pub const ARM_BAUD: u32 = crate::vehicle::DEFAULT_ARM_BAUD;
/// The arm's cycle period [s]: 250 Hz (CONVENTIONS §2).
pub const ARM_PERIOD: f64 = 0.004;
/// How long the arm thread waits for the servos' status packets [s].
pub(super) const ARM_REPLY_TIMEOUT: Duration = Duration::from_millis(3);
/// Bus Watchdog setting: 100 ms (5 × 20 ms).
const BUS_WATCHDOG: u8 = 5;

/// Bus IDs (the vehicle file's, or 1, 2, … in order) and motor speed limits [rad/s] of the joints
/// (at most [`MAX_LINKS`], the bus's size; a loaded vehicle has no more).
pub fn bus_ids_and_limits(vehicle: &Vehicle) -> (Vec<u8>, Vec<f64>) {
    vehicle
        .link_indices()
        .take(MAX_LINKS)
        .enumerate()
        .map(|(k, (i, j))| {
            let a = &vehicle.arms[i].links[j].actuator;
            // k < MAX_LINKS = 12: k + 1 fits an ID.
            let default = u8::try_from(k + 1).unwrap_or(u8::MAX);
            (a.bus_id.unwrap_or(default), a.velocity_limit)
        })
        .unzip()
}

/// What the station needs to bring an arm bus up: the vehicle file's protocol and rate, each
/// servo's ID, the model the file names (`None`: any MX) and its speed limit [rad/s].
#[derive(Debug, Clone, PartialEq)]
pub struct BusConfig {
    pub protocol: ArmProtocol,
    pub baud: u32,
    pub ids: Vec<u8>,
    pub models: Vec<Option<ServoModel>>,
    pub velocity_limits: Vec<f64>,
}

impl BusConfig {
    /// A Protocol 2.0 bus at 1 Mbps of any MX servos with these IDs and speed limits.
    pub fn v2(ids: &[u8], velocity_limits: &[f64]) -> Self {
        Self {
            protocol: ArmProtocol::V2,
            baud: ARM_BAUD,
            ids: ids.to_vec(),
            models: vec![None; ids.len()],
            velocity_limits: velocity_limits.to_vec(),
        }
    }
}

/// The vehicle's arm bus ([`BusConfig`]): `[arm_bus]`, and each joint's bus ID (the file's, or
/// 1, 2, … in order), model and motor speed limit.
pub fn bus_config(vehicle: &Vehicle) -> BusConfig {
    let (ids, velocity_limits) = bus_ids_and_limits(vehicle);
    let models = vehicle
        .link_indices()
        .take(MAX_LINKS)
        .map(|(i, j)| vehicle.arms[i].links[j].actuator.servo)
        .collect();
    BusConfig {
        protocol: vehicle.arm_bus.protocol,
        baud: vehicle.arm_bus.baud,
        ids,
        models,
        velocity_limits,
    }
}

/// The bytes on the wire of one 250 Hz cycle of `servos` servos under `protocol`: requests and
/// replies together. 2.0: a Sync Write of 4 bytes (14 + 5 n), a Sync Read (14 + n) and each reply
/// (19). 1.0: [`dxl1::cycle_bytes`].
pub fn cycle_bytes(protocol: ArmProtocol, servos: usize) -> usize {
    match protocol {
        ArmProtocol::V1 => dxl1::cycle_bytes(servos),
        ArmProtocol::V2 => 28 + 25 * servos,
    }
}

/// Checks at connect that one cycle of `servos` servos at `baud` fits in half the 4 ms arm
/// period (the other half is the USB adapter's latency, at least 1 ms each way at its best
/// setting); returns the cycle's wire time [s], or the refusal with the numbers and the
/// command that fixes it. 10 bits a byte.
pub fn check_budget(
    protocol: ArmProtocol,
    servos: usize,
    baud: u32,
    port: &str,
) -> Result<f64, SerialError> {
    let bytes = cycle_bytes(protocol, servos);
    let t = bytes as f64 * 10.0 / f64::from(baud.max(1));
    if t <= ARM_PERIOD / 2.0 {
        return Ok(t);
    }
    Err(SerialError::Refused {
        port: port.to_string(),
        reason: format!(
            "one arm cycle ({servos} servos under Protocol {protocol}: {bytes} bytes, 10 bits each) takes {:.1} ms at {baud} baud, more than half the {:.0} ms cycle at 250 Hz; the bus must run at 1000000 baud: set the servos with `pam-station arm-scan --arm {port} --set-baud 1000000` and `[arm_bus] baud = 1000000` in the vehicle file",
            t * 1e3,
            ARM_PERIOD * 1e3
        ),
    })
}

/// How far a motor may read beyond the angles its joint limits allow [rad]: one turn, so that a
/// calibration zero off by up to a turn (an uncalibrated servo, whose zero is somewhere in its
/// first turn) or a joint pushed past its limit still reads, while garbage does not.
pub const RANGE_MARGIN: f64 = std::f64::consts::TAU;

/// What one servo's readings may be: its motor angle range [rad] (the joint limits through the
/// transmission, widened by [`RANGE_MARGIN`]) and its speed limit [rad/s]. Present Velocity may
/// read up to [`dxl::JUMP_SPEED_FACTOR`] times the limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoBounds {
    pub phi_min: f64,
    pub phi_max: f64,
    pub velocity_limit: f64,
    /// The joint's own limits [rad] (the vehicle file's), which the station enforces under
    /// Protocol 1.0's wheel mode.
    pub joint_min: f64,
    pub joint_max: f64,
}

impl Default for ServoBounds {
    /// No bounds at all: every finite reading is in range, no move is impossible.
    fn default() -> Self {
        Self {
            phi_min: f64::NEG_INFINITY,
            phi_max: f64::INFINITY,
            velocity_limit: f64::INFINITY,
            joint_min: f64::NEG_INFINITY,
            joint_max: f64::INFINITY,
        }
    }
}

impl ServoBounds {
    /// Whether a calibrated reading (motor angle [rad], motor rate [rad/s]) is one the servo can
    /// give.
    pub fn in_range(&self, phi: f64, dphi: f64) -> bool {
        phi >= self.phi_min
            && phi <= self.phi_max
            && dphi.abs() <= dxl::JUMP_SPEED_FACTOR * self.velocity_limit + dxl::VELOCITY_UNIT
    }

    /// The middle of the motor's range [rad]: where an unwrapped 1.0 position starts.
    pub fn middle(&self) -> f64 {
        if self.phi_min.is_finite() && self.phi_max.is_finite() {
            0.5 * (self.phi_min + self.phi_max)
        } else {
            0.0
        }
    }
}

/// Each joint's [`ServoBounds`], flat (arms then links, at most [`MAX_LINKS`]): motor k's angle
/// `φ_k = a θ_{k−1} + b θ_k` is linear in the two joint angles, so its extremes over the joint
/// limits are at their corners.
pub fn servo_bounds(vehicle: &Vehicle) -> Vec<ServoBounds> {
    let t = vehicle.transmissions();
    let links: Vec<_> = vehicle
        .link_indices()
        .take(MAX_LINKS)
        .map(|(i, j)| &vehicle.arms[i].links[j])
        .collect();
    (0..links.len())
        .map(|k| {
            let (first, tr) = t.get(k).unwrap_or((
                true,
                crate::vehicle::Transmission::Direct {
                    ratio: 1.0,
                    sign: 1.0,
                },
            ));
            let prev = if first || k == 0 {
                [0.0, 0.0]
            } else {
                [links[k - 1].joint_min, links[k - 1].joint_max]
            };
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for p in prev {
                for q in [links[k].joint_min, links[k].joint_max] {
                    let phi = tr.motor_from_joint(p, q);
                    lo = lo.min(phi);
                    hi = hi.max(phi);
                }
            }
            ServoBounds {
                phi_min: lo - RANGE_MARGIN,
                phi_max: hi + RANGE_MARGIN,
                velocity_limit: links[k].actuator.velocity_limit,
                joint_min: links[k].joint_min,
                joint_max: links[k].joint_max,
            }
        })
        .collect()
}

/// Why a reading was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Outside the servo's range ([`ServoBounds::in_range`]).
    OutOfRange,
    /// A move from the last accepted reading that no servo can make ([`dxl::possible_move`]).
    ImpossibleJump,
}

/// Rejections of arm readings and goals, totals over the joints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ArmChecks {
    /// Joint readings outside the servo's range.
    pub out_of_range: u64,
    /// Joint readings that moved further than the servo can since the last accepted one.
    pub impossible_jumps: u64,
    /// Goals that do not fit the Goal Velocity register (not finite, or beyond 4 bytes): that
    /// servo is sent 0.
    pub goals_refused: u64,
    /// Goals beyond the servo's Velocity Limit, sent as the limit (the servo refuses a larger
    /// one with a data limit error, which a Sync Write never reports, and keeps its old goal).
    pub goals_limited: u64,
}

/// Checks each cycle's readings before they become joint angles: every joint in range, and no
/// joint further from its last accepted reading than its speed allows in the time between them.
/// A cycle with any refused joint is refused whole (the previous angles stay, as after an
/// unanswered read). Preallocated.
#[derive(Debug, Clone)]
pub struct ReadCheck {
    bounds: [ServoBounds; MAX_LINKS],
    /// The last accepted raw positions [ticks], and when their request went out.
    last: Option<([i32; MAX_LINKS], Instant)>,
    pub counts: ArmChecks,
}

impl ReadCheck {
    /// Checks for the joints of `bounds` (at most [`MAX_LINKS`]; a joint without bounds has none).
    pub fn new(bounds: &[ServoBounds]) -> Self {
        let mut b = [ServoBounds::default(); MAX_LINKS];
        for (d, s) in b.iter_mut().zip(bounds) {
            *d = *s;
        }
        Self {
            bounds: b,
            last: None,
            counts: ArmChecks::default(),
        }
    }

    /// Checks a complete reading of the first `n` joints, requested at `sent` and answered by
    /// `now`. The time between two samples is at most `now` − the earlier request's `sent`, so
    /// that is the time the move is allowed. Accepted: it becomes the reference for the next.
    pub fn check(
        &mut self,
        reading: &ArmReading,
        cal: &[JointCalibration],
        n: usize,
        sent: Instant,
        now: Instant,
    ) -> Result<(), Refusal> {
        let n = n.min(MAX_LINKS);
        let mut refusal = None;
        for k in 0..n {
            let c = cal.get(k).copied().unwrap_or_default();
            let phi = dxl::motor_angle(reading.position[k], c.zero_ticks, c.direction);
            let dphi = c.direction * f64::from(reading.velocity[k]) * reading.velocity_unit;
            let b = &self.bounds[k];
            if !b.in_range(phi, dphi) {
                self.counts.out_of_range += 1;
                refusal = refusal.or(Some(Refusal::OutOfRange));
                continue;
            }
            if let Some((prev, at)) = &self.last {
                let dt = now.saturating_duration_since(*at).as_secs_f64();
                if !dxl::possible_move(prev[k], reading.position[k], b.velocity_limit, dt) {
                    self.counts.impossible_jumps += 1;
                    refusal = refusal.or(Some(Refusal::ImpossibleJump));
                }
            }
        }
        match refusal {
            Some(r) => Err(r),
            None => {
                let mut p = [0; MAX_LINKS];
                p[..n].copy_from_slice(&reading.position[..n]);
                self.last = Some((p, sent));
                Ok(())
            }
        }
    }
}

/// The arm bus, synchronously. Under 2.0 one 250 Hz cycle is a Sync Write of Goal Velocity and
/// a Sync Read of Present Velocity + Position (8 bytes at 128); under 1.0 a Sync Write of Moving
/// Speed and a Bulk Read of Present Position + Speed (4 bytes at 36). Preallocated; used by the
/// arm's I/O thread and by the calibration workflow.
/// One cycle's replies, under either protocol: reads until every `got` is set or `deadline`,
/// each byte to `take`, which sets `got[j]` once servo j's reply is complete. `Err` when the
/// port is gone. Allocation-free (the arm's I/O thread runs it every cycle).
pub(super) fn collect_replies<P: Port>(
    port: &mut P,
    buf: &mut [u8],
    got: &mut [bool],
    deadline: Instant,
    mut take: impl FnMut(u8, &mut [bool]),
) -> Result<(), PortGone> {
    while got.iter().any(|g| !g) && Instant::now() < deadline {
        let k = match port.read(buf) {
            Ok(k) => k,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => return Err(PortGone),
        };
        for &b in &buf[..k] {
            take(b, got);
        }
    }
    Ok(())
}

pub struct ArmBus<P: Port = TTYPort> {
    pub(super) port: P,
    pub(super) protocol: ArmProtocol,
    pub(super) ids: Vec<u8>,
    rx: dxl::Decoder,
    pub(super) rx1: dxl1::Decoder,
    out: [u8; dxl::MAX_PACKET],
    pub(super) out1: [u8; dxl1::MAX_PACKET],
    pub(super) params: [u8; 128],
    pub(super) buf: [u8; 256],
    pub(super) got: [bool; MAX_LINKS],
    /// 1.0: each servo's unwrapped position [ticks] (the last one read, or where the first
    /// reading is unwrapped to: [`ArmBus::set_unwrap_reference`]).
    pub(super) unwrapped: [i32; MAX_LINKS],
    pub(super) have_position: [bool; MAX_LINKS],
}

/// What one cycle read.
#[derive(Debug, Clone, Copy)]
pub struct ArmReading {
    /// Present Position [ticks] (under 1.0 unwrapped across turns) and Present Velocity/Speed
    /// [`velocity_unit`](Self::velocity_unit), signed.
    pub position: [i32; MAX_LINKS],
    pub velocity: [i32; MAX_LINKS],
    /// One unit of `velocity` [rad/s]: 0.229 rpm under 2.0, 0.114 rpm under 1.0.
    pub velocity_unit: f64,
    /// 2.0: Hardware Error Status bits | 0x80 of servos in alert. 1.0: the status error bits.
    pub alerts: [u8; MAX_LINKS],
}

impl Default for ArmReading {
    fn default() -> Self {
        Self {
            position: [0; MAX_LINKS],
            velocity: [0; MAX_LINKS],
            velocity_unit: dxl::VELOCITY_UNIT,
            alerts: [0; MAX_LINKS],
        }
    }
}

/// A servo's alert bits as named text: under 2.0 the Hardware Error Status bits, under 1.0 the
/// status error bits (CONVENTIONS §6.2).
pub fn alert_names(protocol: ArmProtocol, bits: u8) -> String {
    let names: Vec<&str> = match protocol {
        ArmProtocol::V2 => dxl::hardware_error_names(bits & 0x7F).collect(),
        ArmProtocol::V1 => dxl1::StatusError(bits).names().collect(),
    };
    if names.is_empty() {
        "unknown".to_string()
    } else {
        names.join(", ")
    }
}

impl ArmBus<TTYPort> {
    /// Checks the bus budget, opens the bus at its rate and sets the servos up in their
    /// protocol, each checked for its model first ([`ArmBus::set_up_with`]).
    pub fn open(port_name: &str, config: &BusConfig) -> Result<Self, SerialError> {
        check_budget(config.protocol, config.ids.len(), config.baud, port_name)?;
        Self::set_up_with(open(port_name, config.baud)?, port_name, config)
    }
}

impl<P: Port> ArmBus<P> {
    /// Sets up Protocol 2.0 servos of any MX model on `port` (named `port_name` in errors).
    pub fn set_up(
        port: P,
        port_name: &str,
        ids: &[u8],
        velocity_limits: &[f64],
    ) -> Result<Self, SerialError> {
        Self::set_up_with(port, port_name, &BusConfig::v2(ids, velocity_limits))
    }

    /// Sets the servos of `config` on `port` up in its protocol. Every servo is first checked
    /// for its model number: one that answers only the other protocol, or is of another model
    /// than the file names, is refused by name with the fix, before anything is written.
    /// 2.0: ping, torque off, velocity mode, return delay 0, velocity limit, bus watchdog,
    /// torque on. 1.0: [`super::arm_bus1`].
    pub fn set_up_with(
        mut port: P,
        port_name: &str,
        config: &BusConfig,
    ) -> Result<Self, SerialError> {
        let ids = &config.ids[..];
        let velocity_limits = &config.velocity_limits[..];
        if ids.len() > MAX_LINKS {
            return Err(SerialError::Open {
                port: port_name.to_string(),
                reason: format!(
                    "{} servos, the arm bus drives at most {MAX_LINKS}",
                    ids.len()
                ),
            });
        }
        // Velocity Limit is a 4-byte register: a limit that does not fit is refused, never
        // wrapped or saturated.
        let mut limits = Vec::with_capacity(ids.len());
        for (k, &id) in ids.iter().enumerate() {
            let v = velocity_limits.get(k).copied().unwrap_or(f64::NAN);
            match dxl::velocity_to_register(v) {
                Some(raw) if raw > 0 => limits.push(raw),
                _ => {
                    return Err(SerialError::Servo {
                        port: port_name.to_string(),
                        id,
                        what: format!(
                            "velocity limit: {v} rad/s does not fit the register (1 to {} units of 0.229 rpm)",
                            i32::MAX
                        ),
                    })
                }
            }
        }
        match config.protocol {
            ArmProtocol::V2 => {
                setup_servos(&mut port, port_name, ids, &config.models, &limits)?;
                Ok(Self::with_port(port, ids))
            }
            ArmProtocol::V1 => {
                let mut bus = Self::with_protocol(port, ids, ArmProtocol::V1);
                bus.set_up_v1(port_name, &config.models)?;
                Ok(bus)
            }
        }
    }

    /// The Protocol 2.0 bus on `port`, its servos `ids` already set up (the first
    /// [`MAX_LINKS`] of them: [`ArmBus::set_up`] refuses more).
    pub fn with_port(port: P, ids: &[u8]) -> Self {
        Self::with_protocol(port, ids, ArmProtocol::V2)
    }

    /// The bus on `port` in `protocol`, its servos `ids` already set up.
    pub fn with_protocol(port: P, ids: &[u8], protocol: ArmProtocol) -> Self {
        Self {
            port,
            protocol,
            ids: ids[..ids.len().min(MAX_LINKS)].to_vec(),
            rx: dxl::Decoder::new(),
            rx1: dxl1::Decoder::new(),
            out: [0; dxl::MAX_PACKET],
            out1: [0; dxl1::MAX_PACKET],
            params: [0; 128],
            buf: [0; 256],
            got: [false; MAX_LINKS],
            unwrapped: [0; MAX_LINKS],
            have_position: [false; MAX_LINKS],
        }
    }

    /// The bus's protocol.
    pub fn protocol(&self) -> ArmProtocol {
        self.protocol
    }

    /// The bus's servo IDs.
    pub fn ids(&self) -> &[u8] {
        &self.ids
    }

    /// Under 1.0, where each servo's first reading is unwrapped to [ticks]: the turn whose
    /// position is nearest (normally the calibration zero plus the middle of the motor's range).
    /// Without it the first reading is taken in its own turn, 0–4095.
    pub fn set_unwrap_reference(&mut self, reference: &[i32]) {
        for (k, r) in reference.iter().enumerate().take(MAX_LINKS) {
            self.unwrapped[k] = *r;
            self.have_position[k] = true;
        }
    }

    /// One unit of the speed registers [rad/s].
    pub fn velocity_unit(&self) -> f64 {
        match self.protocol {
            ArmProtocol::V1 => dxl1::SPEED_UNIT,
            ArmProtocol::V2 => dxl::VELOCITY_UNIT,
        }
    }

    /// A speed [rad/s] in the bus's speed units, signed; `None` when it does not fit the
    /// register (2.0: 4 signed bytes; 1.0: 1023 units either way).
    pub fn speed_units(&self, v: f64) -> Option<i32> {
        match self.protocol {
            ArmProtocol::V1 => dxl1::speed_to_register(v).map(dxl1::signed_speed),
            ArmProtocol::V2 => dxl::velocity_to_register(v),
        }
    }

    /// The end of a flight: every servo speed 0, then (1.0, which has no bus watchdog) torque
    /// off. 2.0 stops at speed 0 and its watchdog does the rest. Errors are the port's.
    pub fn stop(&mut self) -> Result<(), PortGone> {
        match self.protocol {
            ArmProtocol::V1 => self.stop_v1(),
            ArmProtocol::V2 => {
                let zeros = [0i32; MAX_LINKS];
                let n = self.ids.len();
                let mut r = ArmReading::default();
                self.cycle_v2(&zeros[..n], &mut r).map(|_| ())
            }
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

    /// Decoder counters (under 1.0 a checksum error counts as a CRC error).
    pub fn counters(&self) -> dxl::Counters {
        match self.protocol {
            ArmProtocol::V2 => self.rx.counters,
            ArmProtocol::V1 => {
                let c = self.rx1.counters;
                dxl::Counters {
                    packets: c.packets,
                    crc_errors: c.checksum_errors,
                    format_errors: c.format_errors,
                    skipped: c.skipped,
                }
            }
        }
    }

    /// One cycle: speeds `goal` [the bus's units, signed] out, positions and velocities in.
    /// `Ok(true)` when every servo answered, `Err` when the port is gone.
    pub fn cycle(&mut self, goal: &[i32], reading: &mut ArmReading) -> Result<bool, PortGone> {
        match self.protocol {
            ArmProtocol::V1 => self.cycle_v1(goal, reading),
            ArmProtocol::V2 => self.cycle_v2(goal, reading),
        }
    }

    fn cycle_v2(&mut self, goal: &[i32], reading: &mut ArmReading) -> Result<bool, PortGone> {
        reading.velocity_unit = dxl::VELOCITY_UNIT;
        let n = self.ids.len();
        let addr = reg::GOAL_VELOCITY.to_le_bytes();
        self.params[..4].copy_from_slice(&[addr[0], addr[1], 4, 0]);
        let mut len = 4;
        // n ≤ MAX_LINKS = 12: 4 + 5 n ≤ 64 bytes of params. A servo without a goal gets 0.
        for k in 0..n {
            let g = goal.get(k).copied().unwrap_or(0);
            self.params[len] = self.ids[k];
            self.params[len + 1..len + 5].copy_from_slice(&g.to_le_bytes());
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
        let (rx, ids) = (&mut self.rx, &self.ids);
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
                if pk.instruction != inst::STATUS || pk.params.len() != 9 {
                    return;
                }
                if dxl::StatusError::from_byte(pk.params[0]).alert {
                    reading.alerts[j] = 0x80;
                }
                let d = &pk.params[1..];
                reading.velocity[j] = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
                reading.position[j] = i32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                got[j] = true;
            },
        )?;
        // A hardware alert: read Hardware Error Status to say what it is.
        for j in 0..n {
            if reading.alerts[j] != 0 {
                reading.alerts[j] |=
                    self.read_u8(self.ids[j], reg::HARDWARE_ERROR).unwrap_or(0) & 0x7F;
            }
        }
        Ok(self.got[..n].iter().all(|g| *g))
    }

    /// Reads Present Load of servo `id` [0.1 % of stall torque, signed; under 1.0 positive
    /// counter-clockwise, as its speeds].
    pub fn read_load(&mut self, id: u8) -> Option<i16> {
        let mut d = [0u8; 2];
        match self.protocol {
            ArmProtocol::V2 => {
                self.read(id, reg::PRESENT_LOAD, &mut d)?;
                Some(i16::from_le_bytes(d))
            }
            ArmProtocol::V1 => {
                self.read_v1(id, dxl1::reg::PRESENT_LOAD, &mut d)?;
                // Bits 0–9 the load, bit 10 clockwise: as a speed. |load| ≤ 1023 fits i16.
                Some(dxl1::signed_speed(u16::from_le_bytes(d)) as i16)
            }
        }
    }

    /// Reads `out.len()` bytes of a servo's control table at `addr` (in the bus's protocol;
    /// a 1.0 address is below 256).
    pub fn read(&mut self, id: u8, addr: u16, out: &mut [u8]) -> Option<()> {
        if self.protocol == ArmProtocol::V1 {
            return self.read_v1(id, u8::try_from(addr).ok()?, out);
        }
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
    let n = theta.len().min(dtheta.len()).min(MAX_LINKS);
    let mut phi = [0.0; MAX_LINKS];
    let mut dphi = [0.0; MAX_LINKS];
    for k in 0..n {
        // A joint without a calibration entry reads through the default one.
        let c = cal.get(k).copied().unwrap_or_default();
        phi[k] = dxl::motor_angle(reading.position[k], c.zero_ticks, c.direction);
        dphi[k] = c.direction * f64::from(reading.velocity[k]) * reading.velocity_unit;
    }
    transmissions.joint_from_motor(&phi[..n], &mut theta[..n]);
    transmissions.joint_from_motor(&dphi[..n], &mut dtheta[..n]);
}

fn setup_servos<P: Port>(
    arm: &mut P,
    port: &str,
    ids: &[u8],
    models: &[Option<ServoModel>],
    limits: &[i32],
) -> Result<(), SerialError> {
    super::arm_bus1::identify_servos(arm, port, ArmProtocol::V2, ids, models)?;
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
