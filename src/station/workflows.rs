//! The workflows before the first flight, as library functions that both front-ends call (the
//! command line's `arm-scan`, `calibrate` and `motor-test`; the window's vehicle panel, on a
//! worker thread). Each reports its progress through a callback of events and stops at a
//! cancel token.
//!
//! - Bringing a stock arm up, as ROBOTIS's Dynamixel Wizard does: find every servo on every
//!   standard baud rate under either protocol, renumber one, move them all to the bus's rate,
//!   each change read back ([`scan`], [`set_id`], [`set_baud`]).
//! - The joint calibration ([`calibrate_joints`]): each joint's zero and direction.
//! - The motor test ([`motor_test`]): each rotor alone, its order and direction read back.

use crate::link::serial::{identify, latency_timer_ms, ServoIdentity};
use crate::link::{dxl, dxl1};
use crate::vehicle::{describe_model_number, ArmProtocol, ServoModel, Vehicle};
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

/// What a motor test or a joint calibration says as it goes: one line of progress each.
#[derive(Debug, Clone, PartialEq)]
pub enum WorkflowEvent {
    /// A step, in words.
    Line(String),
    /// One rotor's verdict in the motor test.
    Rotor(RotorCheck),
}

/// Why a motor test or a joint calibration failed, by kind.
#[derive(Debug, thiserror::Error)]
pub enum WorkflowError {
    /// Refused as asked (a port that does not open, a speed too fast): the reason, with the fix.
    #[error("{0}")]
    BadInput(String),
    /// The hardware did not do what it was asked.
    #[error("{0}")]
    Runtime(String),
    #[error("cancelled")]
    Cancelled,
}

/// One rotor's verdict in the motor test.
#[derive(Debug, Clone, PartialEq)]
pub struct RotorCheck {
    /// The rotor (1-based, the vehicle file's order) and its tk3 motor id.
    pub rotor: usize,
    pub id: u8,
    /// Its speed as the motor telemetry measured it, signed by its own direction [rad/s]
    /// (NaN: no telemetry).
    pub measured: f64,
    pub ok: bool,
    /// The whole line: position, direction, verdict.
    pub text: String,
}

/// The motor test's speed unless asked otherwise [rad/s]: well below hover, enough for the
/// motor telemetry to read.
pub const MOTOR_TEST_SPEED: f64 = 150.0;

/// The fastest speed a motor test may ask for [rad/s]: half the hover thrust of one rotor.
pub fn motor_test_speed_limit(vehicle: &Vehicle) -> f64 {
    vehicle.rotors.speed_for_thrust(
        vehicle.total_mass() * crate::vehicle::GRAVITY / vehicle.rotors.count() as f64 / 2.0,
    )
}

/// How long the motor test spins each rotor before it reads it, and then while it reads it.
const MOTOR_SETTLE: Duration = Duration::from_millis(500);
const MOTOR_READ: Duration = Duration::from_millis(500);
/// How long a motor may take from `g` to spinning (the ESC's open-loop spin-up).
const MOTOR_START: Duration = Duration::from_secs(3);
/// How often the motor test repeats its velocity command: well inside the board's watchdog.
const MOTOR_COMMAND_EVERY: Duration = Duration::from_millis(20);

/// The motor test: each rotor alone at `speed` [rad/s] for a second, its order and direction
/// read back from the motor telemetry (a motor wired backwards reads negative). `cancel`
/// stops every motor at the next poll. The caller confirmed that the propellers are off or the
/// vehicle tied down.
pub fn motor_test(
    vehicle: &Vehicle,
    vtol: &str,
    speed: f64,
    cancel: &AtomicBool,
    mut progress: impl FnMut(WorkflowEvent),
) -> Result<Vec<RotorCheck>, WorkflowError> {
    use crate::link::serial::{connect_vtol, port, resolve_port, SerialError, COMMAND_HZ};
    use crate::link::tk3::codec::Message;
    use crate::link::tk3::connect::{Host, Tk3Setup};
    use std::time::Instant;
    let limit = motor_test_speed_limit(vehicle);
    if !(speed.is_finite() && speed >= 0.0) || speed > limit {
        return Err(WorkflowError::BadInput(format!(
            "speed: {speed} rad/s is not a motor test's (from 0 to {limit:.0} rad/s, half the hover thrust)"
        )));
    }
    let path = resolve_port(vtol).map_err(|e| WorkflowError::BadInput(e.to_string()))?;
    let setup = Tk3Setup::from_vehicle(vehicle, COMMAND_HZ);
    let tty = port::open(&path, port::open_baud(setup.baud))
        .map_err(|e| WorkflowError::BadInput(e.to_string()))?;
    port::low_latency(&tty, &path).map_err(|e| WorkflowError::BadInput(e.to_string()))?;
    let mut host = connect_vtol(vehicle, tty, &path, setup).map_err(|e| match &e {
        SerialError::Vtol(c) if !c.is_bad_input() => WorkflowError::Runtime(e.to_string()),
        _ => WorkflowError::BadInput(e.to_string()),
    })?;
    let r = host.setup.rotors;
    progress(WorkflowEvent::Line(format!(
        "motor test at {speed} rad/s, 1 s each (rotor order and spin direction from the motor telemetry)"
    )));
    // Polls the board for `d`, keeping the latest measured speed of every rotor [rad/s],
    // signed by its own direction. False if no motor telemetry came; Err if cancelled.
    let run = |host: &mut Host<_>, d: Duration, hz: &[f64], last: &mut [f64]| {
        let t0 = Instant::now();
        let mut seen = false;
        let mut sent: Option<Instant> = None;
        while t0.elapsed() < d {
            if cancel.load(Ordering::Relaxed) {
                return Err(WorkflowError::Cancelled);
            }
            if !hz.is_empty() && sent.is_none_or(|s| s.elapsed() >= MOTOR_COMMAND_EVERY) {
                host.velocity(hz);
                sent = Some(Instant::now());
            }
            if host.poll(|_, _, _| {}).is_err() {
                return Ok(seen);
            }
            for (k, l) in last.iter_mut().enumerate() {
                let m = host.motor(k);
                if m.reports > 0 {
                    *l = m.velocity_hz * std::f64::consts::TAU * host.setup.sign[k];
                    seen = true;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(seen)
    };
    let mut checks = Vec::with_capacity(r);
    let result = (|| {
        for i in 0..r {
            let id = host.setup.ids[i];
            let mut last = vec![0.0; r];
            // The ESC's own start: open-loop spin-up, then spinning.
            host.send(&Message::start(Some(id)));
            let t0 = Instant::now();
            while t0.elapsed() < MOTOR_START && !host.motor(i).spinning {
                if cancel.load(Ordering::Relaxed) {
                    return Err(WorkflowError::Cancelled);
                }
                if host.poll(|_, _, _| {}).is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let started = host.motor(i).spinning;
            let mut cmd = vec![0.0; r];
            cmd[i] = speed / std::f64::consts::TAU;
            let mut seen = false;
            if started {
                run(&mut host, MOTOR_SETTLE, &cmd, &mut last)?;
                seen = run(&mut host, MOTOR_READ, &cmd, &mut last)?;
            }
            host.send(&Message::stop(Some(id)));
            let mut rest = vec![0.0; r];
            run(&mut host, Duration::from_millis(300), &[], &mut rest)?;
            let spinning: Vec<usize> = (0..r).filter(|&j| last[j].abs() > 0.3 * speed).collect();
            let order_ok = seen && spinning == [i];
            let direction_ok = seen && last[i] > 0.0;
            let verdict = match (started, seen, order_ok, direction_ok) {
                (false, _, _, _) => format!("FAIL: motor {id} did not start"),
                (_, false, _, _) => "FAIL: no motor telemetry".to_string(),
                (_, _, false, _) => format!(
                    "FAIL: commanded rotor {} but rotors {:?} spin",
                    i + 1,
                    spinning.iter().map(|j| j + 1).collect::<Vec<_>>()
                ),
                (_, _, _, false) => format!(
                    "FAIL: rotor {} spins backwards ({:.0} rad/s)",
                    i + 1,
                    last[i]
                ),
                _ => format!("ok ({:.0} rad/s)", last[i]),
            };
            let spin = if vehicle.rotors.spins[i] > 0.0 {
                "clockwise"
            } else {
                "counter-clockwise"
            };
            let p = vehicle.rotors.positions[i];
            let check = RotorCheck {
                rotor: i + 1,
                id,
                measured: if seen { last[i] } else { f64::NAN },
                ok: order_ok && direction_ok,
                text: format!(
                    "rotor {} at ({:+.2}, {:+.2}) m, spins {spin} seen from above: {verdict}",
                    i + 1,
                    p.x,
                    p.y
                ),
            };
            progress(WorkflowEvent::Rotor(check.clone()));
            checks.push(check);
        }
        Ok(())
    })();
    // Every motor stops, whatever happened.
    host.begin_stop();
    result.map(|()| checks)
}

/// Where the joints' angles come from during a calibration: the vehicle's rest pose, or motion
/// capture markers on the links.
#[derive(Debug, Clone, PartialEq)]
pub enum JointReference {
    RestPose,
    Mocap {
        server: std::net::SocketAddr,
        body: String,
        axes: crate::link::natnet::Axes,
    },
}

/// A joint calibration's result: the calibration of each joint, and where its angles came
/// from (each servo's reading, zero and direction went out as progress lines).
#[derive(Debug, Clone)]
pub struct CalibratedJoints {
    pub joints: Vec<crate::vehicle::JointCalibration>,
    pub reference: JointReference,
}

/// How long the servos hold still before the reading, and the reading's count and pace.
const JOINT_SETTLE: Duration = Duration::from_millis(500);
const JOINT_READINGS: usize = 25;
const JOINT_CYCLE: Duration = Duration::from_millis(4);

/// The joint calibration: the servos hold still, 25 readings are averaged, and each joint's
/// zero and direction come from the reference's angles (and the loads the gravity explains).
/// The servos end at speed 0 (torque off under Protocol 1.0).
pub fn calibrate_joints(
    vehicle: &Vehicle,
    arm: &str,
    reference: &JointReference,
    cancel: &AtomicBool,
    mut progress: impl FnMut(WorkflowEvent),
) -> Result<CalibratedJoints, WorkflowError> {
    use crate::link::serial::{bus_config, ArmBus, ArmReading, SerialError};
    use crate::link::MAX_LINKS;
    use crate::station::calibration as cal;
    use std::time::Instant;
    let config = bus_config(vehicle);
    let ids = config.ids.clone();
    let n = ids.len();
    let mut bus = ArmBus::open(arm, &config).map_err(|e| match e {
        SerialError::Open { .. } | SerialError::Refused { .. } => {
            WorkflowError::BadInput(e.to_string())
        }
        _ => WorkflowError::Runtime(e.to_string()),
    })?;
    progress(WorkflowEvent::Line(match reference {
        JointReference::RestPose => format!(
            "calibrating `{}` with the arm held in its rest pose ({}), servos holding still",
            vehicle.name,
            vehicle
                .rest
                .q
                .iter()
                .flatten()
                .map(|q| format!("{:.0}°", q.to_degrees()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        JointReference::Mocap { .. } => format!(
            "calibrating `{}` from motion capture, servos holding still",
            vehicle.name
        ),
    }));
    let goal = [0i32; MAX_LINKS];
    let mut reading = ArmReading::default();
    let stopped = |bus: &mut ArmBus| {
        let _ = bus.stop();
        Err(WorkflowError::Cancelled)
    };
    let settle = Instant::now();
    while settle.elapsed() < JOINT_SETTLE {
        if cancel.load(Ordering::Relaxed) {
            return stopped(&mut bus);
        }
        let _ = bus.cycle(&goal[..n], &mut reading);
        std::thread::sleep(JOINT_CYCLE);
    }
    let mut sum = vec![0i64; n];
    let mut count = 0;
    for _ in 0..JOINT_READINGS {
        if cancel.load(Ordering::Relaxed) {
            return stopped(&mut bus);
        }
        if bus.cycle(&goal[..n], &mut reading) == Ok(true) {
            for (s, p) in sum.iter_mut().zip(&reading.position) {
                *s += i64::from(*p);
            }
            count += 1;
        }
        std::thread::sleep(JOINT_CYCLE);
    }
    if count == 0 {
        let _ = bus.stop();
        return Err(WorkflowError::Runtime(format!(
            "{arm}: the servos gave no readings"
        )));
    }
    let (theta, source) = match reference {
        JointReference::RestPose => (cal::rest_joint_angles(vehicle), "the vehicle's rest pose"),
        JointReference::Mocap { server, body, axes } => {
            let names = cal::mocap_body_names(vehicle, body);
            let poses =
                crate::link::natnet::capture(*server, &names, *axes, 60, Duration::from_secs(5))
                    .map_err(|e| {
                        let _ = bus.stop();
                        WorkflowError::Runtime(format!("motion capture: {e}"))
                    })?;
            let attitudes: Vec<_> = poses.iter().map(|p| p.1).collect();
            (
                cal::joint_angles_from_poses(vehicle, &attitudes),
                "motion capture (60 frames)",
            )
        }
    };
    progress(WorkflowEvent::Line(format!(
        "joint angles from {source}: {}",
        theta
            .iter()
            .map(|t| format!("{:.2}°", t.to_degrees()))
            .collect::<Vec<_>>()
            .join(", ")
    )));
    let mean_ticks: Vec<f64> = sum.iter().map(|s| *s as f64 / f64::from(count)).collect();
    let loads: Vec<Option<i32>> = ids
        .iter()
        .map(|id| bus.read_load(*id).map(i32::from))
        .collect();
    // Speed 0, and under 1.0 (no bus watchdog) torque off: the arm rests in its pose.
    let _ = bus.stop();
    let results = cal::calibrate_joints(vehicle, &mean_ticks, &theta, &loads);
    for (k, r) in results.iter().enumerate() {
        progress(WorkflowEvent::Line(format!(
            "servo {} (joint {}): reads {} ticks at {:.1}°, zero {} ticks, direction {:+} ({})",
            ids[k],
            k + 1,
            r.raw_ticks,
            r.motor_angle.to_degrees(),
            r.calibration.zero_ticks,
            r.calibration.direction as i32,
            r.how
        )));
    }
    Ok(CalibratedJoints {
        joints: results.iter().map(|r| r.calibration).collect(),
        reference: reference.clone(),
    })
}

impl CalibratedJoints {
    /// Writes the calibration file (`vehicle::calibration_to_toml`) at `out`, its folder made.
    pub fn write(&self, vehicle: &Vehicle, out: &std::path::Path) -> Result<(), WorkflowError> {
        let text = crate::vehicle::calibration_to_toml(
            vehicle,
            &self.joints,
            match self.reference {
                JointReference::Mocap { .. } => {
                    "Measured by `pam-station calibrate --mocap`: joint angles from motion capture."
                }
                JointReference::RestPose => {
                    "Measured by `pam-station calibrate` in the vehicle's rest pose."
                }
            },
        );
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| WorkflowError::Runtime(format!("{}: {e}", dir.display())))?;
        }
        std::fs::write(out, text)
            .map_err(|e| WorkflowError::Runtime(format!("{}: {e}", out.display())))
    }
}

/// Where a joint calibration goes by default: the file the vehicle names, beside the vehicle
/// file, else `assets/calibration/<vehicle>.toml`.
pub fn default_calibration_path(
    vehicle: &Vehicle,
    vehicle_dir: Option<&std::path::Path>,
) -> std::path::PathBuf {
    match &vehicle.calibration_file {
        Some(f) => vehicle_dir.unwrap_or(std::path::Path::new("")).join(f),
        None => std::path::PathBuf::from(format!("assets/calibration/{}.toml", vehicle.name)),
    }
}
