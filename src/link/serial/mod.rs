//! The hardware links over serial ports: the VTOL's tk3 board (rotor speeds out; IMU, motors
//! and battery in) and the Dynamixel arm bus (velocity commands out; positions and velocities
//! in), and, with motion capture, the station's estimator. With the HIL, its truth side channel
//! ([`super::truth`]) gives the ground truth and, for `--state sim`, the stand-in pose.
//!
//! Each link runs its own I/O thread ([`vtol_io`], [`arm_io`], [`estimator_io`]). The loop only
//! copies latest-value slots ([`slots`]) under `try_lock`, so a slow port can never delay a tick:
//! if a slot is busy, the loop keeps its previous copy. The protocols are [`super::tk3`] and
//! [`super::dxl`]; [`port`] opens the ports.

pub mod arm_bus;
mod arm_bus1;
mod arm_io;
mod arm_stop;
mod estimator_io;
pub mod port;
mod slots;
mod vtol_io;

#[cfg(test)]
mod tests;

pub use crate::vehicle::JointCalibration;
pub use arm_bus::{
    alert_names, bus_config, bus_ids_and_limits, check_budget, cycle_bytes, joints_from_reading,
    servo_bounds, ArmBus, ArmChecks, ArmReading, BusConfig, ServoBounds, ARM_BAUD,
};
pub use arm_bus1::{identify, identify_servos, write_register, ServoIdentity, WriteError};
pub use port::{available_ports, latency_timer_ms, resolve_port, PortGone};

use super::dxl;
use super::estimator::{EstimatorCell, EstimatorMonitor};
use super::natnet::{Receiver, ReceiverConfig, ReceiverStats};
use super::tk3::connect::{ConnectError, Host, MotorsState, Tk3Setup, Tk3Status};
use super::truth::{TruthClient, TruthFrame};
use super::{
    ActuatorCommand, BaseState, GroundTruth, Link, LinkHealth, LinkMeasurement, Plant, StateSource,
    MAX_LINKS,
};
use crate::estimation::{Health, UkfStats};
use crate::vehicle::Vehicle;
use serialport::TTYPort;
use slots::{ImuMsg, IoSlots, Outbox};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Why a serial link cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// A port (or the NatNet socket) that cannot be opened: bad input, the path is named.
    #[error("{port}: cannot open: {reason}")]
    Open { port: String, reason: String },
    /// An I/O thread that could not start: a runtime failure.
    #[error("{port}: cannot start its I/O thread: {reason}")]
    Start { port: String, reason: String },
    #[error("{port}: servo {id} {what}")]
    Servo { port: String, id: u8, what: String },
    /// A port, board or bus the station refuses (latency timer, device, line budget, gravity;
    /// the servos' protocol or model, too slow a baud rate): bad input, with the fix.
    #[error("{port}: {reason}")]
    Refused { port: String, reason: String },
    #[error(transparent)]
    Vtol(#[from] ConnectError),
    /// The truth side channel cannot be reached.
    #[error("--truth {addr}: {reason}")]
    Truth { addr: String, reason: String },
}

/// The serial vehicle.
pub struct SerialLink {
    slots: Arc<Mutex<IoSlots>>,
    outbox: Arc<Mutex<Outbox>>,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    cache: IoSlots,
    pending: Option<ActuatorCommand>,
    /// Loop time 0 on the wall clock.
    epoch: Option<Instant>,
    n: usize,
    /// Ground truth rebuilt from the HIL's stream (preallocated).
    truth: GroundTruth,
    /// P0's altitude resting on the ground [m] (touchdown detection from the state).
    rest_z0: f64,
    /// Warnings found while opening (FTDI latency timer).
    pub warnings: Vec<String>,
    /// The motion-capture receiver and the estimator's health, with `--state mocap`.
    mocap: Option<Receiver>,
    estimator: Arc<EstimatorCell>,
    /// The HIL's truth side channel (`--truth`), and whether the base's state is its stand-in
    /// pose (`--state sim`).
    truth_client: Option<TruthClient>,
    truth_frame: Option<(Instant, TruthFrame)>,
    state_from_truth: bool,
    /// The arm bus's protocol (how its alerts are named).
    arm_protocol: crate::vehicle::ArmProtocol,
    /// The spin-up ramp [s] that the start includes.
    ramp_s: f64,
}

/// What arming says of a Protocol 1.0 arm.
pub fn no_watchdog_warning(arm_port: &str) -> String {
    format!(
        "{arm_port}: the arm's servos (Dynamixel Protocol 1.0) have no bus watchdog: a servo that stops hearing the station keeps turning; the station sends speed 0 then torque off on every way out, but keep the servos' power on a kill switch"
    )
}

/// Connects the tk3 host on the opened main port; the ICRA-era board's second port
/// (`[vtol] aux_port`, a path or `usb:SERIAL`) is opened and checked as the main one is.
pub fn connect_vtol(
    vehicle: &Vehicle,
    main: TTYPort,
    main_path: &str,
    setup: Tk3Setup,
) -> Result<Host<TTYPort>, SerialError> {
    let aux = match vehicle.vtol.aux_port.as_deref() {
        Some(name) => {
            let path = port::resolve_port(name)?;
            let p = port::open(&path, port::open_baud(setup.baud))?;
            port::low_latency(&p, &path)?;
            Some((p, path))
        }
        None => None,
    };
    let host = match aux {
        Some((p, path)) => Host::connect_with_aux(main, main_path, Some((p, &path)), setup)?,
        None => Host::connect_with_aux(main, main_path, None, setup)?,
    };
    Ok(host)
}

/// How long opening waits for the truth side channel's first frame.
pub const TRUTH_FIRST_FRAME: Duration = Duration::from_secs(2);

/// The `w` rate the line budget assumes [Hz]: the paper's 500 Hz VTOL loop.
pub const COMMAND_HZ: f64 = 500.0;

impl SerialLink {
    /// Opens both ports: the tk3 board connected (`?`, device, periods, gravity), the servos
    /// set up (ping, torque off, velocity mode, return delay 0, velocity limit, bus watchdog,
    /// torque on), then the I/O threads. The base's state is the HIL's stand-in pose from its
    /// truth side channel at `truth`.
    pub fn open(
        vehicle: &Vehicle,
        vtol_port: &str,
        arm_port: &str,
        calibration: &[JointCalibration],
        truth: Option<std::net::SocketAddr>,
    ) -> Result<Self, SerialError> {
        Self::open_with_state(vehicle, vtol_port, arm_port, calibration, None, truth)
    }

    /// As [`SerialLink::open`], with the base's state from motion capture when `mocap` is given
    /// ([`super::StatePath::Mocap`]): a NatNet receiver and an estimator thread (the UKF over the
    /// VTOL's IMU) are started too. `None` is the HIL's stand-in pose ([`super::StatePath::Sim`]),
    /// which needs `truth`. With `truth`, the ground truth is read from the HIL's side channel.
    pub fn open_with_state(
        vehicle: &Vehicle,
        vtol_port: &str,
        arm_port: &str,
        calibration: &[JointCalibration],
        mocap: Option<ReceiverConfig>,
        truth: Option<std::net::SocketAddr>,
    ) -> Result<Self, SerialError> {
        let mut warnings = Vec::new();
        let vtol_path = port::resolve_port(vtol_port)?;
        let setup = Tk3Setup::from_vehicle(vehicle, COMMAND_HZ);
        if mocap.is_some() && setup.device.info().gyro_scale.is_none() {
            return Err(SerialError::Refused {
                port: vtol_port.to_string(),
                reason: format!(
                    "the `{}` board has no IMU, and --state mocap fuses the board's IMU with the motion capture in the station's UKF; fix: a board with an IMU (mkfl, flymu, chimera) in [vtol] device",
                    setup.device
                ),
            });
        }
        let vtol = port::open(&vtol_path, port::open_baud(setup.baud))?;
        port::low_latency(&vtol, &vtol_path)?;
        if mocap.is_none() && truth.is_none() {
            return Err(SerialError::Refused {
                port: vtol_port.to_string(),
                reason: "--state sim over serial flies the HIL's stand-in pose: give its side channel with --truth ADDR (a real board streams no pose: use --state mocap)".into(),
            });
        }
        let host = connect_vtol(vehicle, vtol, &vtol_path, setup)?;
        let n = vehicle.link_count().min(MAX_LINKS);
        let arm_path = port::resolve_port(arm_port)?;
        port::check_latency(
            &arm_path,
            latency_timer_ms(&arm_path),
            "the arm bus",
            "the 250 Hz cycle",
        )?;
        let bus = ArmBus::open(&arm_path, &bus_config(vehicle))?;
        if bus.protocol() == crate::vehicle::ArmProtocol::V1 {
            warnings.push(no_watchdog_warning(arm_port));
        }
        let slots = Arc::new(Mutex::new(IoSlots::default()));
        let outbox = Arc::new(Mutex::new(Outbox::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let estimator = Arc::new(EstimatorCell::default());
        let mut threads = Vec::new();
        let mut receiver = None;
        let mut imu_tx = None;
        let truth_client = match truth {
            Some(a) => Some(TruthClient::start(a).map_err(|e| SerialError::Truth {
                addr: a.to_string(),
                reason: e.to_string(),
            })?),
            None => None,
        };
        let state_from_truth = mocap.is_none();
        if let Some(cfg) = mocap {
            // Poses are judged against this vehicle's reach, whatever the caller assumed.
            let cfg = crate::link::natnet::ReceiverConfig {
                plausibility: crate::link::natnet::Plausibility::for_vehicle(vehicle),
                ..cfg
            };
            let epoch = Instant::now();
            let (itx, irx) = crossbeam_channel::bounded::<ImuMsg>(256);
            let (ptx, prx) = crossbeam_channel::bounded(64);
            let server = cfg.server;
            let r = Receiver::start(cfg, Some(ptx)).map_err(|e| SerialError::Open {
                port: server.map_or("natnet".into(), |a| format!("natnet {a}")),
                reason: e.to_string(),
            })?;
            let (slots, cell, stop) = (slots.clone(), estimator.clone(), stop.clone());
            let est = std::thread::Builder::new()
                .name("pam-estimator".into())
                .spawn(move || {
                    estimator_io::estimator_thread(epoch, irx, prx, &slots, &cell, &stop)
                })
                .map_err(|e| SerialError::Start {
                    port: "estimator".into(),
                    reason: e.to_string(),
                })?;
            // The loop's state comes from these two threads: they run real-time too, just
            // below it (at normal priority a loaded machine made the estimator fail safe).
            use crate::link::realtime::{make_realtime, ESTIMATOR_PRIORITY, RECEIVER_PRIORITY};
            for (what, granted) in [
                ("estimator", make_realtime(&est, ESTIMATOR_PRIORITY)),
                ("NatNet receiver", r.make_realtime(RECEIVER_PRIORITY)),
            ] {
                if let Err(e) = granted {
                    warnings.push(format!("the {what} thread runs at normal priority: {e}"));
                }
            }
            threads.push(est);
            receiver = Some(r);
            imu_tx = Some(itx);
        }
        {
            let (slots, outbox, stop) = (slots.clone(), outbox.clone(), stop.clone());
            let io = vtol_io::VtolIo::new(host, imu_tx);
            let t = std::thread::Builder::new()
                .name("pam-vtol-io".into())
                .spawn(move || vtol_io::vtol_thread(io, &slots, &outbox, &stop))
                .map_err(|e| SerialError::Start {
                    port: vtol_port.to_string(),
                    reason: e.to_string(),
                })?;
            if let Err(e) =
                crate::link::realtime::make_realtime(&t, crate::link::realtime::VTOL_IO_PRIORITY)
            {
                warnings.push(format!("the VTOL I/O thread runs at normal priority: {e}"));
            }
            threads.push(t);
        }
        {
            let (slots, outbox, stop) = (slots.clone(), outbox.clone(), stop.clone());
            let cal: Vec<JointCalibration> = (0..n)
                .map(|k| calibration.get(k).copied().unwrap_or_default())
                .collect();
            let io = arm_io::ArmIo::new(bus, vehicle.transmissions(), cal, &servo_bounds(vehicle));
            let t = std::thread::Builder::new()
                .name("pam-arm-io".into())
                .spawn(move || arm_io::arm_thread(io, &slots, &outbox, &stop))
                .map_err(|e| SerialError::Start {
                    port: arm_port.to_string(),
                    reason: e.to_string(),
                })?;
            if let Err(e) =
                crate::link::realtime::make_realtime(&t, crate::link::realtime::ARM_IO_PRIORITY)
            {
                warnings.push(format!(
                    "the arm bus's I/O thread runs at normal priority: {e}"
                ));
            }
            threads.push(t);
        }
        let mut link = Self::from_slots(vehicle, slots, outbox, stop, estimator);
        link.threads = threads;
        link.warnings = warnings;
        link.mocap = receiver;
        link.truth_client = truth_client;
        link.state_from_truth = state_from_truth;
        if let Some(addr) = truth {
            // The flight reads the true attachments once, before its first tick (the desired
            // end effector's geometry, CONVENTIONS §3): the side channel's first frame must be
            // in by then, or every error would be measured against a zero attachment.
            let until = Instant::now() + TRUTH_FIRST_FRAME;
            while link.truth_frame.is_none() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(5));
                link.refresh_truth();
            }
            if link.truth_frame.is_none() {
                return Err(SerialError::Truth {
                    addr: addr.to_string(),
                    reason: format!(
                        "no truth frame within {:.0} s: is `pam-station hil` running, and is this the address it printed as `truth:`?",
                        TRUTH_FIRST_FRAME.as_secs_f64()
                    ),
                });
            }
        }
        Ok(link)
    }

    /// The link's loop side over slots that the I/O threads (or a test) fill.
    fn from_slots(
        vehicle: &Vehicle,
        slots: Arc<Mutex<IoSlots>>,
        outbox: Arc<Mutex<Outbox>>,
        stop: Arc<AtomicBool>,
        estimator: Arc<EstimatorCell>,
    ) -> Self {
        let cache = slots.lock().map(|g| *g).unwrap_or_else(|p| *p.into_inner());
        // Every per-joint buffer is MAX_LINKS long; a loaded vehicle has no more links.
        let n = vehicle.link_count().min(MAX_LINKS);
        Self {
            slots,
            outbox,
            stop,
            threads: Vec::new(),
            cache,
            pending: None,
            epoch: None,
            n,
            truth: GroundTruth::new(n),
            rest_z0: vehicle.rest.z0,
            warnings: Vec::new(),
            mocap: None,
            estimator,
            truth_client: None,
            truth_frame: None,
            state_from_truth: false,
            arm_protocol: vehicle.arm_bus.protocol,
            ramp_s: vehicle.vtol.ramp_s,
        }
    }

    /// A monitor of the estimator, with `--state mocap`.
    pub fn estimator_monitor(&self) -> Option<EstimatorMonitor> {
        let m = self.mocap.as_ref()?.monitor();
        Some(EstimatorMonitor::with_receiver(self.estimator.clone(), m))
    }

    /// The estimator's health and counters and the motion capture's, with `--state mocap`
    /// (for reports and the GUI; not for the real-time loop: it may wait for the I/O threads).
    pub fn estimator_status(&self) -> Option<(Health, UkfStats, ReceiverStats)> {
        let m = self.mocap.as_ref()?;
        let (h, u, _) = self.estimator.load()?;
        Some((h, u, m.stats()))
    }

    /// What the VTOL link measures (rates, motor flags, counts), and the arm bus's counters.
    pub fn counters(&self) -> (Tk3Status, dxl::Counters) {
        (self.cache.vtol, self.cache.arm_counters)
    }

    /// Starts the motors (tk3's start step, on the VTOL thread): `g<id>` to each, re-sent every
    /// 100 ms to a motor not yet starting, until every motor spins and the IMU, magnetometer
    /// and motor streams reach 80 % of their rates, within 30 s; then the spin-up ramp to ground
    /// idle over `[vtol] ramp_s`, so that the flight's t = 0 is after it. On failure every motor
    /// is sent `x` and the reason is returned. Blocks (not for the real-time loop).
    pub fn start_motors(&mut self) -> Result<(), String> {
        match self.outbox.lock() {
            Ok(mut o) => o.start_seq += 1,
            Err(_) => return Err("the VTOL thread is gone".into()),
        }
        let t0 = Instant::now();
        let limit =
            Duration::from_secs_f64(super::tk3::connect::START_TIMEOUT_S + 2.0 + self.ramp_s);
        let mut seen_starting = false;
        while t0.elapsed() < limit {
            std::thread::sleep(Duration::from_millis(5));
            let state = match self.slots.lock() {
                Ok(s) => s.vtol.state,
                Err(_) => return Err("the VTOL thread is gone".into()),
            };
            match state {
                MotorsState::Starting | MotorsState::Ramping => seen_starting = true,
                MotorsState::Running => return Ok(()),
                MotorsState::Failed(f)
                    if seen_starting || t0.elapsed() > Duration::from_millis(200) =>
                {
                    return Err(f.to_string())
                }
                _ => {}
            }
        }
        Err("the VTOL thread did not finish the start".into())
    }

    /// The latest truth frame from the side channel (copied under `try_lock`).
    fn refresh_truth(&mut self) {
        if let Some(c) = &self.truth_client {
            if let Ok(g) = c.slot.try_lock() {
                if g.is_some() {
                    self.truth_frame = *g;
                }
            }
        }
    }

    /// The base's state: the estimator's, or the HIL's stand-in pose.
    fn base(&mut self) -> Option<BaseState> {
        if !self.state_from_truth {
            return self.cache.have_base.then_some(self.cache.base);
        }
        self.refresh_truth();
        let (at, f) = self.truth_frame?;
        if !f.pose_valid {
            return None;
        }
        let v = |a: &[f64; 3]| nalgebra::Vector3::new(a[0], a[1], a[2]);
        let q = f.pose_q;
        Some(BaseState {
            stamp: self.loop_time(Some(at)),
            p0_in_world: v(&f.pose_p0),
            v0_in_world: v(&f.pose_v0),
            world_from_body: nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q[0], q[1], q[2], q[3],
            )),
            omega_in_body: v(&f.pose_omega),
            degraded: false,
        })
    }

    /// Arm readings and goals the checks refused, so far.
    pub fn arm_checks(&self) -> ArmChecks {
        self.cache.arm_checks
    }

    fn refresh(&mut self) {
        if let Ok(g) = self.slots.try_lock() {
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
        if self.threads.is_empty() {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Whether a tick's command carries a new command for the servos: an arm tick's, or a disarm.
fn new_arm_command(c: &ActuatorCommand) -> bool {
    c.arm_due || !c.armed
}

impl Link for SerialLink {
    fn send(&mut self, cmd: &ActuatorCommand) {
        let mut c = *cmd;
        // A command held back last tick (the outbox was busy): its arm part stands unless this
        // tick brings a new one, so an arm tick's command is never lost behind a VTOL tick's.
        if let Some(p) = self.pending.take() {
            if new_arm_command(&p) && !new_arm_command(&c) {
                c.motor = p.motor;
                c.arm_due = true;
            }
        }
        match self.outbox.try_lock() {
            Ok(mut o) => {
                // Only an arm tick (or a disarm) replaces the servos' command: between arm
                // ticks the loop's command carries no arm part (zeros), and the arm thread, if it
                // reads the outbox a tick late, must still find the arm tick's.
                let motor = if new_arm_command(&c) {
                    o.arm_seq += 1;
                    c.motor
                } else {
                    o.cmd.motor
                };
                o.cmd = c;
                o.cmd.motor = motor;
                o.vtol_seq += 1;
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
        out.on_ground = self
            .base()
            .is_some_and(|b| b.p0_in_world.z > self.rest_z0 - 0.02 && b.v0_in_world.norm() < 0.05);
        out.stamp = self.loop_time(self.cache.arm_rx) + Self::stall(self.cache.arm_poll);
        true
    }

    fn vtol_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.loop_time(self.cache.vtol_rx) + Self::stall(self.cache.vtol_poll),
            frames: self.cache.vtol.frames.messages,
            errors: {
                let (f, c) = (self.cache.vtol.frames, self.cache.vtol.counts);
                f.aborted + f.overlong + c.unknown_type + c.wrong_length + c.implausible
            },
            lost: self.cache.vtol_lost,
        }
    }

    fn vtol_alarm(&self) -> Option<crate::link::VtolAlarm> {
        self.cache.vtol_alarm
    }

    fn link_counts(&self) -> Option<crate::link::LinkCounts> {
        let v = &self.cache.vtol;
        let (f, c) = (v.frames, v.counts);
        let mut streams = [crate::link::StreamCounts::default(); 4];
        for (k, s) in streams.iter_mut().enumerate() {
            *s = crate::link::StreamCounts {
                requested_hz: v.rates[k].requested,
                measured_hz: v.rates[k].measured,
                lost: c.lost[k],
            };
        }
        Some(crate::link::LinkCounts {
            device: v.device.name(),
            revision: v.revision,
            arm_protocol: self.arm_protocol.as_str(),
            streams,
            duplicates: c.duplicate,
            dropped: crate::link::DropCounts {
                unknown_type: c.unknown_type,
                wrong_length: c.wrong_length,
                implausible: c.implausible,
                unexpected: c.unexpected,
                aborted: f.aborted,
                restarted: f.restarted,
                overlong: f.overlong,
                outside_bytes: f.outside,
            },
        })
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
        let Some(b) = self.base() else {
            return false;
        };
        *out = b;
        if !self.state_from_truth {
            out.stamp = self.loop_time(self.cache.base_rx) + Self::stall(self.cache.vtol_poll);
        }
        true
    }
}

impl Plant for SerialLink {
    /// Ground truth, when the vehicle is the HIL (its side channel, `--truth`); real hardware
    /// has none.
    fn truth(&mut self) -> Option<&GroundTruth> {
        self.refresh_truth();
        let f = slots::HilTruth::from_frame(&self.truth_frame?.1);
        let n = self.n;
        let tr = &mut self.truth;
        tr.p0_in_world = f.p0;
        tr.world_from_body = f.q;
        tr.theta[..n].copy_from_slice(&f.theta[..n]);
        tr.link_ends[..n].copy_from_slice(&f.ends[..n]);
        Some(tr)
    }

    fn attachment(&self, arm: usize) -> [f64; 2] {
        // Beyond the arms the HIL streams (at most MAX_ARMS): unknown, as on real hardware.
        self.truth_frame
            .and_then(|(_, t)| (arm < t.arms).then(|| t.attachments[arm]))
            .unwrap_or([0.0, 0.0])
    }

    fn start_motors(&mut self) -> Result<(), String> {
        SerialLink::start_motors(self)
    }

    /// Servo hardware alerts, by name; the VTOL link's counters.
    fn events(&self) -> Vec<String> {
        let mut out = Vec::new();
        for (k, a) in self.cache.arm_alerts.iter().enumerate().take(self.n) {
            if *a != 0 {
                out.push(format!(
                    "servo of joint {}: {}: {}",
                    k + 1,
                    match self.arm_protocol {
                        crate::vehicle::ArmProtocol::V2 => "hardware alert",
                        crate::vehicle::ArmProtocol::V1 => "status error",
                    },
                    alert_names(self.arm_protocol, *a)
                ));
            }
        }
        out.push(format!(
            "arm bus round trip (last cycle): {:.2} ms",
            self.cache.arm_rtt * 1e3
        ));
        let c = &self.cache.arm_checks;
        out.push(format!(
            "arm reads rejected: {} out of range, {} impossible jumps; arm goals: {} refused (not a number or beyond the register), {} held at the velocity limit",
            c.out_of_range, c.impossible_jumps, c.goals_refused, c.goals_limited
        ));
        let v = &self.cache.vtol;
        out.push(format!(
            "vtol: {} {}; rates imu {:.0}/{} Hz, mag {:.0}/{} Hz, motor {:.0}/{} Hz; {} messages, dropped {} unknown, {} wrong length, {} duplicate, {} implausible; lost imu {}, motor {}; frames aborted {}, over-long {}, bytes outside {}; texts {} info, {} warnings, {} errors; {} non-finite commands held",
            v.device, v.revision,
            v.rates[0].measured, v.rates[0].requested,
            v.rates[1].measured, v.rates[1].requested,
            v.rates[2].measured, v.rates[2].requested,
            v.counts.taken, v.counts.unknown_type, v.counts.wrong_length, v.counts.duplicate, v.counts.implausible,
            v.counts.lost[0], v.counts.lost[2],
            v.frames.aborted, v.frames.overlong, v.frames.outside,
            v.texts[0], v.texts[1], v.texts[2], v.nonfinite_commands
        ));
        if let Some((h, u, m)) = self.estimator_status() {
            out.push(format!(
                "{}; mocap frames {} received, {} dropped, {} out of order, {} implausible, {} resyncs, {} undecodable, latency {:.1} ms; rejected: {} from other senders, {} implausible poses, {} bad server info, {} model changes, {} non-finite poses; {} pose re-anchorings, {} data source changes",
                u.summary(h),
                m.frames.received,
                m.frames.dropped,
                m.frames.out_of_order,
                m.frames.implausible,
                m.frames.resyncs,
                m.decode_errors,
                m.latency * 1e3,
                m.foreign,
                m.implausible_poses,
                m.bad_server_info,
                m.model_changes,
                m.nonfinite,
                m.pose_reanchors,
                m.source_changes
            ));
        }
        out
    }
}
