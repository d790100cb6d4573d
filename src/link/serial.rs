//! The hardware links over serial ports: the VTOL (rotor speeds out; IMU, motors, battery and,
//! from the HIL, pose in) and the Dynamixel arm bus (velocity commands out; positions and
//! velocities in).
//!
//! Each link runs its own I/O thread. The loop only copies latest-value slots under `try_lock`,
//! so a slow port can never delay a tick: if a slot is busy, the loop keeps its previous copy.

use super::dxl::{self, inst, reg};
use super::vtol_proto::{self as vp, kind};
use super::{
    ActuatorCommand, BaseState, Link, LinkHealth, LinkMeasurement, Plant, StateSource, MAX_LINKS,
    MAX_ROTORS,
};
use crate::vehicle::{Transmission, Vehicle};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serialport::{SerialPort, TTYPort};
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Default arm-bus baud rate.
pub const ARM_BAUD: u32 = 1_000_000;
/// How long the arm thread waits for the servos' status packets [s].
const ARM_REPLY_TIMEOUT: Duration = Duration::from_millis(3);
/// Longest time between arm-bus cycles without a new command.
const ARM_IDLE_PERIOD: Duration = Duration::from_millis(4);
/// Bus Watchdog setting: 100 ms (5 × 20 ms).
const BUS_WATCHDOG: u8 = 5;

/// Why a serial link cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    #[error("{port}: cannot open: {reason}")]
    Open { port: String, reason: String },
    #[error("{port}: servo {id} {what}")]
    Servo { port: String, id: u8, what: String },
}

pub use crate::vehicle::JointCalibration;

/// What the I/O threads publish.
#[derive(Debug, Clone, Copy)]
struct Shared {
    meas: LinkMeasurement,
    base: BaseState,
    have_base: bool,
    /// Instants of the last good frame on each link, and of the last base state.
    vtol_rx: Option<Instant>,
    arm_rx: Option<Instant>,
    base_rx: Option<Instant>,
    vtol_counters: vp::Counters,
    arm_counters: dxl::Counters,
    vtol_lost: bool,
    arm_lost: bool,
    /// When each I/O thread last ran: a station that was not scheduled cannot have heard the
    /// vehicle, so silence is measured from here, not from the loop's clock.
    vtol_poll: Option<Instant>,
    arm_poll: Option<Instant>,
    /// Servo alerts seen (hardware error status bits), by joint.
    arm_alerts: [u8; MAX_LINKS],
    /// Arm round-trip time of the last cycle [s].
    arm_rtt: f64,
    /// Ground truth, when the vehicle is the HIL.
    truth: Option<TruthFixed>,
    /// The estimator's health and counters, with `--state mocap`.
    estimator: Option<(crate::estimation::Health, crate::estimation::UkfStats)>,
    /// The estimator's standard deviations: position [m], attitude [rad].
    estimator_sigma: [f64; 2],
}

/// The estimator's health as a panel shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorStatus {
    pub health: crate::estimation::Health,
    pub ukf: crate::estimation::UkfStats,
    /// Position [m] and attitude [rad] standard deviations (largest axis).
    pub sigma: [f64; 2],
    pub mocap: crate::link::natnet::ReceiverStats,
}

/// Reads the estimator's status from another thread (the GUI) without ever waiting: it lasts
/// while the link is flown by the loop.
#[derive(Clone)]
pub struct EstimatorMonitor(Monitored);

#[derive(Clone)]
enum Monitored {
    Serial {
        shared: Arc<Mutex<Shared>>,
        mocap: crate::link::natnet::ReceiverMonitor,
    },
    /// The in-process simulator's chain ([`crate::link::sim::SimState::Estimated`]).
    InProcess(Arc<crate::link::sim::ChainStatus>),
}

impl EstimatorMonitor {
    /// A monitor of the in-process simulator's estimator.
    pub fn in_process(status: Arc<crate::link::sim::ChainStatus>) -> Self {
        Self(Monitored::InProcess(status))
    }

    pub fn try_status(&self) -> Option<EstimatorStatus> {
        let (shared, mocap) = match &self.0 {
            Monitored::Serial { shared, mocap } => (shared, mocap),
            Monitored::InProcess(s) => return Some(s.load()),
        };
        let s = shared.try_lock().ok()?;
        let (health, ukf) = s.estimator?;
        let sigma = s.estimator_sigma;
        drop(s);
        Some(EstimatorStatus {
            health,
            ukf,
            sigma,
            mocap: mocap.try_stats()?,
        })
    }
}

/// Where the base's state comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum StateMode {
    /// The pose and twist the vehicle streams (the HIL's stand-in for mocap + estimator).
    Vehicle,
    /// Motion capture (NatNet) fused with the VTOL's IMU by the UKF, on the station.
    Mocap(crate::link::natnet::ReceiverConfig),
}

/// One IMU sample as the VTOL thread hands it to the estimator: its arrival, the vehicle's
/// stamp [µs], rates, specific force.
type ImuMsg = (Instant, u32, [f64; 3], [f64; 3]);

/// The HIL's ground truth in fixed-size form.
#[derive(Debug, Clone, Copy)]
struct TruthFixed {
    p0: Vector3<f64>,
    q: UnitQuaternion<f64>,
    theta: [f64; MAX_LINKS],
    ends: [Vector3<f64>; MAX_LINKS],
    attachments: [[f64; 2]; 4],
}

/// Commands for the I/O threads, with a sequence number per link.
#[derive(Debug, Clone, Copy, Default)]
struct Outbox {
    cmd: ActuatorCommand,
    vtol_seq: u64,
    arm_seq: u64,
}

/// The serial vehicle.
pub struct SerialLink {
    shared: Arc<Mutex<Shared>>,
    outbox: Arc<Mutex<Outbox>>,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    cache: Shared,
    pending: Option<ActuatorCommand>,
    /// Loop time 0 on the wall clock.
    epoch: Option<Instant>,
    n: usize,
    /// Ground truth rebuilt from the HIL's stream (preallocated).
    truth: crate::sim::TrueState,
    /// P0's altitude resting on the ground [m] (touchdown detection from the state).
    rest_z0: f64,
    /// Warnings found while opening (FTDI latency timer).
    pub warnings: Vec<String>,
    /// The motion-capture receiver, with `--state mocap`.
    mocap: Option<crate::link::natnet::Receiver>,
}

/// On Linux, the FTDI latency timer of a USB serial port [ms], if it has one.
pub fn latency_timer_ms(port: &str) -> Option<u32> {
    let name = std::path::Path::new(port).file_name()?.to_str()?;
    let path = format!("/sys/bus/usb-serial/devices/{name}/latency_timer");
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

fn latency_warning(port: &str) -> Option<String> {
    let ms = latency_timer_ms(port)?;
    (ms > 1).then(|| {
        let name = std::path::Path::new(port)
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("ttyUSB0");
        format!(
            "{port}: FTDI latency timer is {ms} ms, which makes 250 Hz impossible; fix: echo 1 | sudo tee /sys/bus/usb-serial/devices/{name}/latency_timer"
        )
    })
}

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

/// Each joint's (first of its arm, transmission), for θ = T⁻¹ φ.
pub fn transmissions(vehicle: &Vehicle) -> Vec<(bool, Transmission)> {
    vehicle
        .arms
        .iter()
        .flat_map(|a| {
            a.links
                .iter()
                .enumerate()
                .map(|(j, l)| (j == 0, l.actuator.transmission))
        })
        .collect()
}

/// The serial ports of this machine, for the GUI.
pub fn available_ports() -> Vec<String> {
    serialport::available_ports()
        .map(|v| v.into_iter().map(|p| p.port_name).collect())
        .unwrap_or_default()
}

fn open(port: &str, baud: u32) -> Result<TTYPort, SerialError> {
    // Exclusive by default: a second station cannot open a vehicle that is being flown.
    serialport::new(port, baud)
        .timeout(Duration::from_millis(1))
        .open_native()
        .map_err(|e| SerialError::Open {
            port: port.to_string(),
            reason: match e.kind() {
                serialport::ErrorKind::NoDevice => {
                    format!("{e} (unplugged, or already in use by another program)")
                }
                _ => e.to_string(),
            },
        })
}

impl SerialLink {
    /// Opens both ports, sets the servos up (ping, torque off, velocity mode, return delay 0,
    /// velocity limit, bus watchdog, torque on) and starts the I/O threads.
    pub fn open(
        vehicle: &Vehicle,
        vtol_port: &str,
        arm_port: &str,
        calibration: &[JointCalibration],
    ) -> Result<Self, SerialError> {
        Self::open_with_state(
            vehicle,
            vtol_port,
            arm_port,
            calibration,
            StateMode::Vehicle,
        )
    }

    /// As [`SerialLink::open`], with the base's state from `state`: with motion capture, a
    /// NatNet receiver and an estimator thread (the UKF over the VTOL's IMU) are started too.
    pub fn open_with_state(
        vehicle: &Vehicle,
        vtol_port: &str,
        arm_port: &str,
        calibration: &[JointCalibration],
        state: StateMode,
    ) -> Result<Self, SerialError> {
        let mut warnings = Vec::new();
        warnings.extend(latency_warning(vtol_port));
        warnings.extend(latency_warning(arm_port));
        let vtol = open(vtol_port, vp::BAUD)?;
        let n = vehicle.link_count();
        let (ids, limits) = bus_ids_and_limits(vehicle);
        let bus = ArmBus::open(arm_port, &ids, &limits)?;
        let shared = Arc::new(Mutex::new(Shared {
            meas: LinkMeasurement::default(),
            base: BaseState::default(),
            have_base: false,
            vtol_rx: None,
            arm_rx: None,
            base_rx: None,
            vtol_counters: vp::Counters::default(),
            arm_counters: dxl::Counters::default(),
            vtol_lost: false,
            arm_lost: false,
            vtol_poll: None,
            arm_poll: None,
            arm_alerts: [0; MAX_LINKS],
            arm_rtt: 0.0,
            truth: None,
            estimator: None,
            estimator_sigma: [f64::NAN; 2],
        }));
        let outbox = Arc::new(Mutex::new(Outbox::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        let mut mocap = None;
        let mut imu_tx = None;
        if let StateMode::Mocap(cfg) = state {
            let epoch = Instant::now();
            let (itx, irx) = crossbeam_channel::bounded::<ImuMsg>(256);
            let (ptx, prx) = crossbeam_channel::bounded(64);
            let server = cfg.server;
            let receiver = crate::link::natnet::Receiver::start(cfg, Some(ptx)).map_err(|e| {
                SerialError::Open {
                    port: server.map_or("natnet".into(), |a| format!("natnet {a}")),
                    reason: e.to_string(),
                }
            })?;
            let (shared, stop) = (shared.clone(), stop.clone());
            threads.push(
                std::thread::Builder::new()
                    .name("pam-estimator".into())
                    .spawn(move || estimator_thread(epoch, irx, prx, &shared, &stop))
                    .map_err(|e| SerialError::Open {
                        port: "estimator".into(),
                        reason: e.to_string(),
                    })?,
            );
            mocap = Some(receiver);
            imu_tx = Some(itx);
        }
        {
            let (shared, outbox, stop) = (shared.clone(), outbox.clone(), stop.clone());
            let rotors = vehicle.rotors.count();
            threads.push(
                std::thread::Builder::new()
                    .name("pam-vtol-io".into())
                    .spawn(move || vtol_thread(vtol, rotors, &shared, &outbox, &stop, imu_tx))
                    .map_err(|e| SerialError::Open {
                        port: vtol_port.to_string(),
                        reason: e.to_string(),
                    })?,
            );
        }
        {
            let (shared, outbox, stop) = (shared.clone(), outbox.clone(), stop.clone());
            let transmissions = transmissions(vehicle);
            let cal: Vec<JointCalibration> = (0..n)
                .map(|k| calibration.get(k).copied().unwrap_or_default())
                .collect();
            threads.push(
                std::thread::Builder::new()
                    .name("pam-arm-io".into())
                    .spawn(move || arm_thread(bus, transmissions, cal, &shared, &outbox, &stop))
                    .map_err(|e| SerialError::Open {
                        port: arm_port.to_string(),
                        reason: e.to_string(),
                    })?,
            );
        }
        let cache = shared
            .lock()
            .map(|g| *g)
            .unwrap_or_else(|p| *p.into_inner());
        Ok(Self {
            shared,
            outbox,
            stop,
            threads,
            cache,
            pending: None,
            epoch: None,
            n,
            truth: crate::sim::TrueState::zeros(n, vehicle.rotors.count()),
            rest_z0: vehicle.rest.z0,
            warnings,
            mocap,
        })
    }

    /// A monitor of the estimator, with `--state mocap`.
    pub fn estimator_monitor(&self) -> Option<EstimatorMonitor> {
        Some(EstimatorMonitor(Monitored::Serial {
            shared: self.shared.clone(),
            mocap: self.mocap.as_ref()?.monitor(),
        }))
    }

    /// The estimator's health and counters and the motion capture's, with `--state mocap`
    /// (for reports and the GUI; not for the real-time loop: it may wait for the I/O threads).
    pub fn estimator_status(
        &self,
    ) -> Option<(
        crate::estimation::Health,
        crate::estimation::UkfStats,
        crate::link::natnet::ReceiverStats,
    )> {
        let m = self.mocap.as_ref()?;
        let (h, u) = self.shared.lock().ok()?.estimator?;
        Some((h, u, m.stats()))
    }

    /// Decoder counters of both links.
    pub fn counters(&self) -> (vp::Counters, dxl::Counters) {
        (self.cache.vtol_counters, self.cache.arm_counters)
    }

    fn refresh(&mut self) {
        if let Ok(g) = self.shared.try_lock() {
            self.cache = *g;
        }
    }

    /// How long an I/O thread has not run [s]: time the station, not the vehicle, was silent.
    fn stall(poll: Option<Instant>) -> f64 {
        poll.map_or(0.0, |p| p.elapsed().as_secs_f64())
    }

    fn loop_time(&self, at: Option<Instant>) -> f64 {
        match (at, self.epoch) {
            (Some(a), Some(e)) => {
                if a >= e {
                    (a - e).as_secs_f64()
                } else {
                    -(e - a).as_secs_f64()
                }
            }
            _ => f64::NEG_INFINITY,
        }
    }
}

impl Drop for SerialLink {
    fn drop(&mut self) {
        // Stop the motors first, then the threads.
        if let Ok(mut o) = self.outbox.lock() {
            o.cmd.armed = false;
            o.vtol_seq += 1;
            o.arm_seq += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn setup_servos(
    arm: &mut TTYPort,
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
            let _ = arm.clear(serialport::ClearBuffer::Input);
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

#[allow(clippy::collapsible_match)]
fn vtol_thread(
    mut port: TTYPort,
    rotors: usize,
    shared: &Mutex<Shared>,
    outbox: &Mutex<Outbox>,
    stop: &AtomicBool,
    imu_tx: Option<crossbeam_channel::Sender<ImuMsg>>,
) {
    let mut rx = vp::Decoder::new();
    let mut wire = [0u8; vp::MAX_WIRE];
    let mut payload = [0u8; 64];
    let mut buf = [0u8; 512];
    // Streams: IMU at 1 kHz, motors at 500 Hz, battery at 10 Hz, pose at 1 kHz.
    // Ground truth at 500 Hz: only the HIL answers it.
    for (k, p) in [
        (kind::IMU_PERIOD, 1000u32),
        (kind::MOTOR_PERIOD, 2000),
        (kind::BATTERY_PERIOD, 100_000),
        // With motion capture the station estimates the state itself.
        (kind::POSE_PERIOD, if imu_tx.is_some() { 0 } else { 1000 }),
        (kind::TRUTH_PERIOD, 2000),
    ] {
        if let Some(n) = vp::encode(k, &p.to_be_bytes(), &mut wire) {
            let _ = port.write_all(&wire[..n]);
        }
    }
    let mut seq = 0;
    let mut started = false;
    let mut speeds = [0.0f64; MAX_ROTORS];
    let mut truth = vp::Truth::default();
    while !stop.load(Ordering::Relaxed) {
        // Outgoing: the newest command, if any.
        let cmd = outbox
            .lock()
            .ok()
            .and_then(|o| (o.vtol_seq != seq).then(|| (o.vtol_seq, o.cmd)));
        if let Some((s, c)) = cmd {
            seq = s;
            if c.armed != started {
                started = c.armed;
                let k = if started { kind::GO } else { kind::STOP };
                if let Some(n) = vp::encode(k, &[], &mut wire) {
                    let _ = port.write_all(&wire[..n]);
                }
            }
            if started && c.vtol_due {
                let len = vp::speeds_payload(&c.rotor_speed[..rotors], &mut payload);
                if let Some(n) = vp::encode(kind::SPEEDS, &payload[..len], &mut wire) {
                    let _ = port.write_all(&wire[..n]);
                }
            }
        }
        // Incoming.
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => {
                // The port is gone (unplugged, or the HIL died).
                if let Ok(mut s) = shared.lock() {
                    s.vtol_lost = true;
                    s.vtol_poll = Some(Instant::now());
                }
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
        };
        let now = Instant::now();
        let update = |f: &mut dyn FnMut(&mut Shared)| {
            if let Ok(mut s) = shared.lock() {
                f(&mut s);
            }
        };
        for &b in &buf[..n] {
            let Some((k, p)) = rx.push(b) else { continue };
            match k {
                kind::MOTORS => {
                    if vp::parse_motors(p, &mut speeds[..rotors]).is_some() {
                        update(&mut |s| {
                            s.meas.rotor_speed[..rotors].copy_from_slice(&speeds[..rotors]);
                            s.vtol_rx = Some(now);
                        });
                    }
                }
                kind::BATTERY => {
                    if let Some(bat) = vp::parse_battery(p) {
                        update(&mut |s| {
                            s.meas.battery_voltage = bat.voltage;
                            s.vtol_rx = Some(now);
                        });
                    }
                }
                kind::IMU => {
                    if let Some(imu) = vp::parse_imu(p) {
                        update(&mut |s| s.vtol_rx = Some(now));
                        if let Some(tx) = &imu_tx {
                            let _ = tx.try_send((now, imu.stamp_us, imu.gyro, imu.accel));
                        }
                    }
                }
                kind::TRUTH => {
                    if vp::parse_truth(p, &mut truth).is_some() {
                        let t = &truth;
                        let mut f = TruthFixed {
                            p0: Vector3::new(t.p0[0] as f64, t.p0[1] as f64, t.p0[2] as f64),
                            q: UnitQuaternion::from_quaternion(Quaternion::new(
                                t.quaternion[0] as f64,
                                t.quaternion[1] as f64,
                                t.quaternion[2] as f64,
                                t.quaternion[3] as f64,
                            )),
                            theta: [0.0; MAX_LINKS],
                            ends: [Vector3::zeros(); MAX_LINKS],
                            attachments: [[0.0; 2]; 4],
                        };
                        for (k, v) in t.theta.iter().enumerate().take(MAX_LINKS) {
                            f.theta[k] = *v as f64;
                            let e = t.link_ends[k];
                            f.ends[k] = Vector3::new(e[0] as f64, e[1] as f64, e[2] as f64);
                        }
                        for (k, a) in t.attachments.iter().enumerate().take(4) {
                            f.attachments[k] = [a[0] as f64, a[1] as f64];
                        }
                        update(&mut |s| s.truth = Some(f));
                    }
                }
                kind::POSE => {
                    if let Some(m) = vp::parse_pose(p) {
                        update(&mut |s| {
                            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                                m.quaternion[0] as f64,
                                m.quaternion[1] as f64,
                                m.quaternion[2] as f64,
                                m.quaternion[3] as f64,
                            ));
                            s.base.p0_in_world = Vector3::new(
                                m.position[0] as f64,
                                m.position[1] as f64,
                                m.position[2] as f64,
                            );
                            s.base.v0_in_world = Vector3::new(
                                m.velocity[0] as f64,
                                m.velocity[1] as f64,
                                m.velocity[2] as f64,
                            );
                            s.base.world_from_body = q;
                            s.base.omega_in_body = Vector3::new(
                                m.omega[0] as f64,
                                m.omega[1] as f64,
                                m.omega[2] as f64,
                            );
                            s.have_base = true;
                            s.base_rx = Some(now);
                            s.vtol_rx = Some(now);
                        });
                    }
                }
                _ => {}
            }
        }
        let c = rx.counters;
        update(&mut |s| {
            s.vtol_counters = c;
            s.vtol_poll = Some(now);
        });
    }
    // Leaving: stop the motors.
    if let Some(n) = vp::encode(kind::STOP, &[], &mut wire) {
        let _ = port.write_all(&wire[..n]);
    }
}

/// The arm bus, synchronously: one 250 Hz cycle is a Sync Write of Goal Velocity and a Sync Read
/// of Present Velocity + Position (8 bytes at 128). Preallocated; used by the arm's I/O thread and
/// by the calibration workflow.
pub struct ArmBus {
    port: TTYPort,
    ids: Vec<u8>,
    rx: dxl::Decoder,
    out: [u8; dxl::MAX_PACKET],
    params: [u8; 128],
    buf: [u8; 256],
    got: [bool; MAX_LINKS],
}

/// The port went away (unplugged, or the other end closed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortGone;

/// What one cycle read.
#[derive(Debug, Clone, Copy, Default)]
pub struct ArmReading {
    /// Raw Present Position [ticks] and Present Velocity [0.229 rpm].
    pub position: [i32; MAX_LINKS],
    pub velocity: [i32; MAX_LINKS],
    /// Hardware Error Status bits | 0x80 of servos in alert.
    pub alerts: [u8; MAX_LINKS],
}

impl ArmBus {
    /// Opens the bus and sets the servos up (ping, torque off, velocity mode, return delay 0,
    /// velocity limit, bus watchdog, torque on).
    pub fn open(port_name: &str, ids: &[u8], velocity_limits: &[f64]) -> Result<Self, SerialError> {
        let mut port = open(port_name, ARM_BAUD)?;
        let limits: Vec<i32> = velocity_limits
            .iter()
            .map(|v| (v / dxl::VELOCITY_UNIT).round() as i32)
            .collect();
        setup_servos(&mut port, port_name, ids, &limits)?;
        Ok(Self {
            port,
            ids: ids.to_vec(),
            rx: dxl::Decoder::new(),
            out: [0; dxl::MAX_PACKET],
            params: [0; 128],
            buf: [0; 256],
            got: [false; MAX_LINKS],
        })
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

/// Motor angles and rates [rad] from raw readings, through each joint's calibration, then
/// θ = T⁻¹ φ along each arm (CONVENTIONS §1).
pub fn joints_from_reading(
    reading: &ArmReading,
    transmissions: &[(bool, Transmission)],
    cal: &[JointCalibration],
    theta: &mut [f64],
    dtheta: &mut [f64],
) {
    for k in 0..theta.len() {
        let phi = cal[k].direction
            * (reading.position[k] - cal[k].zero_ticks) as f64
            * dxl::POSITION_UNIT;
        let dphi = cal[k].direction * reading.velocity[k] as f64 * dxl::VELOCITY_UNIT;
        let (first, tr) = transmissions[k];
        let (a, b) = tr.coefficients();
        let a = if first { 0.0 } else { a };
        let (pt, pd) = if k > 0 {
            (theta[k - 1], dtheta[k - 1])
        } else {
            (0.0, 0.0)
        };
        theta[k] = (phi - a * pt) / b;
        dtheta[k] = (dphi - a * pd) / b;
    }
}

fn arm_thread(
    mut bus: ArmBus,
    transmissions: Vec<(bool, Transmission)>,
    cal: Vec<JointCalibration>,
    shared: &Mutex<Shared>,
    outbox: &Mutex<Outbox>,
    stop: &AtomicBool,
) {
    let n = transmissions.len();
    let mut seq = 0;
    let mut last_cycle = Instant::now() - ARM_IDLE_PERIOD;
    let mut current = ActuatorCommand::default();
    let mut goal = [0i32; MAX_LINKS];
    let mut reading = ArmReading::default();
    let mut theta = [0.0; MAX_LINKS];
    let mut dtheta = [0.0; MAX_LINKS];
    while !stop.load(Ordering::Relaxed) {
        // A cycle per new arm command (250 Hz from the loop), and at least every 4 ms without
        // one, so that the readings stay fresh and the bus watchdog stays fed while disarmed.
        let cmd = outbox
            .lock()
            .ok()
            .and_then(|o| (o.arm_seq != seq).then(|| (o.arm_seq, o.cmd)));
        match cmd {
            Some((s, c)) => {
                seq = s;
                current = c;
            }
            None if last_cycle.elapsed() < ARM_IDLE_PERIOD => {
                std::thread::sleep(Duration::from_micros(200));
                continue;
            }
            None => {}
        }
        last_cycle = Instant::now();
        if let Ok(mut s) = shared.lock() {
            s.arm_poll = Some(last_cycle);
        }
        // Goal Velocity in the motor frame, through each joint's calibration.
        for k in 0..n {
            let v = if current.armed {
                current.motor[k] * cal[k].direction
            } else {
                0.0
            };
            goal[k] = (v / dxl::VELOCITY_UNIT)
                .round()
                .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
        }
        let t_sent = Instant::now();
        match bus.cycle(&goal[..n], &mut reading) {
            Err(PortGone) => {
                if let Ok(mut s) = shared.lock() {
                    s.arm_lost = true;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Ok(complete) => {
                let now = Instant::now();
                let c = bus.counters();
                if complete {
                    joints_from_reading(
                        &reading,
                        &transmissions,
                        &cal,
                        &mut theta[..n],
                        &mut dtheta[..n],
                    );
                }
                if let Ok(mut s) = shared.lock() {
                    s.arm_counters = c;
                    for k in 0..n {
                        s.arm_alerts[k] |= reading.alerts[k];
                    }
                    if complete {
                        s.meas.theta[..n].copy_from_slice(&theta[..n]);
                        s.meas.dtheta[..n].copy_from_slice(&dtheta[..n]);
                        s.arm_rx = Some(now);
                        s.arm_rtt = (now - t_sent).as_secs_f64();
                    }
                }
            }
        }
    }
}

impl Link for SerialLink {
    fn send(&mut self, cmd: &ActuatorCommand) {
        let c = self.pending.take().map_or(*cmd, |_| *cmd);
        match self.outbox.try_lock() {
            Ok(mut o) => {
                o.cmd = c;
                o.vtol_seq += 1;
                if c.arm_due || !c.armed {
                    o.arm_seq += 1;
                }
            }
            // An I/O thread holds it for a copy: keep the command for the next tick.
            Err(_) => self.pending = Some(c),
        }
    }

    fn receive(&mut self, out: &mut LinkMeasurement) -> bool {
        self.refresh();
        if self.cache.arm_rx.is_none() && self.cache.vtol_rx.is_none() {
            return false;
        }
        let n = self.n;
        out.theta[..n].copy_from_slice(&self.cache.meas.theta[..n]);
        out.dtheta[..n].copy_from_slice(&self.cache.meas.dtheta[..n]);
        out.rotor_speed = self.cache.meas.rotor_speed;
        out.battery_voltage = self.cache.meas.battery_voltage;
        // No contact sensor on the wire: down when resting at the ground altitude.
        let b = &self.cache.base;
        out.on_ground = self.cache.have_base
            && b.p0_in_world.z > self.rest_z0 - 0.02
            && b.v0_in_world.norm() < 0.05;
        out.stamp = self.loop_time(self.cache.arm_rx) + Self::stall(self.cache.arm_poll);
        true
    }

    fn vtol_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.loop_time(self.cache.vtol_rx) + Self::stall(self.cache.vtol_poll),
            frames: self.cache.vtol_counters.frames,
            errors: self.cache.vtol_counters.crc_errors + self.cache.vtol_counters.format_errors,
            lost: self.cache.vtol_lost,
        }
    }

    fn arm_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.loop_time(self.cache.arm_rx) + Self::stall(self.cache.arm_poll),
            frames: self.cache.arm_counters.packets,
            errors: self.cache.arm_counters.crc_errors + self.cache.arm_counters.format_errors,
            lost: self.cache.arm_lost,
        }
    }

    fn advance_to(&mut self, t: f64) {
        // The loop's clock starts now (t = 0): align the I/O threads' instants to it.
        if self.epoch.is_none() || t == 0.0 {
            self.epoch = Some(Instant::now() - Duration::from_secs_f64(t.max(0.0)));
        }
    }
}

impl StateSource for SerialLink {
    fn latest(&mut self, out: &mut BaseState) -> bool {
        self.refresh();
        if !self.cache.have_base {
            return false;
        }
        *out = self.cache.base;
        out.stamp = self.loop_time(self.cache.base_rx) + Self::stall(self.cache.vtol_poll);
        true
    }
}

impl Plant for SerialLink {
    /// Ground truth, when the vehicle is the HIL (it streams it); real hardware has none.
    fn truth(&mut self) -> Option<&crate::sim::TrueState> {
        let f = self.cache.truth?;
        let tr = &mut self.truth;
        tr.p0_in_world = f.p0;
        tr.world_from_body = f.q;
        tr.theta.copy_from_slice(&f.theta[..self.n]);
        tr.link_ends.copy_from_slice(&f.ends[..self.n]);
        Some(tr)
    }

    fn attachment(&self, arm: usize) -> [f64; 2] {
        self.cache
            .truth
            .map_or([0.0, 0.0], |t| t.attachments[arm.min(3)])
    }

    /// Servo hardware alerts, by name.
    fn events(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (k, a) in self.cache.arm_alerts.iter().enumerate().take(self.n) {
            if *a != 0 {
                let names: Vec<&str> = dxl::hardware_error_names(*a & 0x7F).collect();
                out.push(format!(
                    "servo of joint {}: hardware alert: {}",
                    k + 1,
                    if names.is_empty() {
                        "unknown".to_string()
                    } else {
                        names.join(", ")
                    }
                ));
            }
        }
        out.push(format!(
            "arm bus round trip (last cycle): {:.2} ms",
            self.cache.arm_rtt * 1e3
        ));
        if let Some((h, u, m)) = self.estimator_status() {
            out.push(format!(
                "{}; mocap frames {} received, {} dropped, {} out of order, {} undecodable, latency {:.1} ms",
                u.summary(h),
                m.frames.received,
                m.frames.dropped,
                m.frames.out_of_order,
                m.decode_errors,
                m.latency * 1e3
            ));
        }
        out
    }
}

/// The estimator's thread: every IMU sample from the VTOL thread is a prediction; the poses the
/// NatNet receiver delivers are corrections at their capture instants. The state is published
/// while it is valid or degraded; once invalid it is not, so the loop's stale-state failsafe
/// fires 50 ms later.
fn estimator_thread(
    epoch: Instant,
    imu: crossbeam_channel::Receiver<ImuMsg>,
    poses: crossbeam_channel::Receiver<crate::link::natnet::MocapSample>,
    shared: &Mutex<Shared>,
    stop: &AtomicBool,
) {
    use crate::estimation::{Health, ImuSample, MocapPose, Ukf, UkfConfig};
    let secs = |i: Instant| {
        if i >= epoch {
            (i - epoch).as_secs_f64()
        } else {
            -(epoch - i).as_secs_f64()
        }
    };
    let mut ukf = Ukf::new(UkfConfig::default());
    // Samples arrive in bursts (one read holds several frames): their times come from the
    // vehicle's stamps, unwrapped, and mapped to the station's clock by the smallest observed
    // transport delay, which may relax by 1 µs per sample to follow a clock drift.
    let mut wraps = 0u64;
    let mut last_stamp: Option<u32> = None;
    let mut offset: Option<f64> = None;
    while !stop.load(Ordering::Relaxed) {
        let sample = imu.recv_timeout(Duration::from_millis(20));
        while let Ok(p) = poses.try_recv() {
            ukf.update(&MocapPose {
                t: secs(p.captured),
                p: p.p,
                q: p.q,
            });
        }
        let Ok((at, stamp, gyro, accel)) = sample else {
            if let Ok(mut s) = shared.lock() {
                s.estimator = Some((ukf.health(secs(Instant::now())), ukf.stats));
            }
            continue;
        };
        if last_stamp.is_some_and(|l| stamp < l) {
            wraps += 1;
        }
        last_stamp = Some(stamp);
        let tv = (wraps * (1u64 << 32) + stamp as u64) as f64 * 1e-6;
        let seen = secs(at) - tv;
        let off = match offset {
            Some(o) => (o + 1e-6).min(seen),
            None => seen,
        };
        offset = Some(off);
        let t = tv + off;
        ukf.predict(&ImuSample {
            t,
            gyro: Vector3::from(gyro),
            accel: Vector3::from(accel),
        });
        let health = ukf.health(t);
        let x = *ukf.state();
        let omega = ukf.body_rates();
        let state_at = epoch + Duration::from_secs_f64(t.max(0.0));
        let p = ukf.covariance();
        let sigma = [
            (0..3).map(|k| p[(k, k)]).fold(0.0, f64::max).sqrt(),
            (6..9).map(|k| p[(k, k)]).fold(0.0, f64::max).sqrt(),
        ];
        if let Ok(mut s) = shared.lock() {
            s.estimator = Some((health, ukf.stats));
            s.estimator_sigma = sigma;
            if matches!(health, Health::Valid | Health::Degraded) {
                s.base.p0_in_world = x.p;
                s.base.v0_in_world = x.v;
                s.base.world_from_body = x.q;
                s.base.omega_in_body = omega;
                s.base.degraded = health == Health::Degraded;
                s.have_base = true;
                s.base_rx = Some(state_at);
            }
        }
    }
}
