//! The hardware-in-the-loop simulator: the simulated vehicle behind two pseudo-terminals that
//! answer exactly as the hardware would. The VTOL side is a tk3 board ([`tk3_board`]: mkfl,
//! flymu or chimera, and nothing else on that line); the arm side, [`servos`], emulates each
//! Dynamixel MX servo in Protocol 1.0 or 2.0 (control table, instructions, status packets). The
//! ground truth and the stand-in pose (the model's measured state, `--state sim`) go out on a
//! loopback side channel ([`crate::link::truth`]), and [`mocap`] serves NatNet on loopback for
//! the station's own estimator (`--state mocap`).
//!
//! It runs the simulator in real time, driven only by the bytes it receives.

pub mod mocap;
pub mod servos;
pub mod tk3_board;

pub use servos::{zero_offset_ticks, ServoRegisters, ServoSetup};

use crate::link::realtime::HIL_PRIORITY;
use crate::link::truth::{TruthFrame, TruthServer};
use crate::sim::{Commands, ModelKind, Sim, SimConfig, TrueState};
use crate::vehicle::Vehicle;
use serialport::{SerialPort, TTYPort};
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tk3_board::{BoardFaults, BoardIdentity, BoardSensors, Tk3Board};

/// What to break, for fault tests. Settable while running.
#[derive(Debug, Default)]
pub struct HilFaults {
    /// Corrupt this fraction of outgoing bytes, in parts per million.
    pub corrupt_ppm: AtomicU64,
    /// The servos stop answering.
    pub stall_servos: AtomicBool,
    /// This servo (bus ID) reports an overload: alert bit in its status, Hardware Error Status
    /// bit 5, torque off. 0 = none.
    pub overload_id: AtomicU64,
    /// This rotor (1-based) is wired backwards: its ESC reports a negative speed. 0 = none.
    pub reversed_rotor: AtomicU64,
    /// Start a motion-capture gap of this many milliseconds now (read and cleared by the HIL).
    pub mocap_gap_ms: AtomicU64,
    /// The NatNet server restarts its frame numbering now (read and cleared by the HIL).
    pub mocap_restart: AtomicBool,
    /// A second socket starts sending forged NatNet traffic now, to the end (read and cleared
    /// by the HIL; [`mocap::MocapServer::forge`]).
    pub mocap_forge: AtomicBool,
    /// The NatNet server's own socket starts sending random datagrams now, to the end (read and
    /// cleared by the HIL; [`mocap::MocapServer::garbage`]).
    pub mocap_garbage: AtomicBool,
}

/// A running HIL simulator.
pub struct Hil {
    pub vtol_path: String,
    pub arm_path: String,
    stop: Arc<AtomicBool>,
    pub faults: Arc<HilFaults>,
    /// The latest ground truth, for tests that measure tracking over the serial path.
    pub truth: Arc<Mutex<TrueState>>,
    /// The NatNet server's address on loopback (`fly --state mocap --natnet ADDR`).
    pub natnet: std::net::SocketAddr,
    /// The truth side channel's address on loopback (`fly --truth ADDR`).
    pub truth_addr: std::net::SocketAddr,
    /// The ICRA-era board's second port (motors, battery), with `--vtol-device mkfl1.7`.
    pub vtol_aux_path: Option<String>,
    /// The servos' registers the station drives, as of the last step.
    pub servos: Arc<Mutex<Vec<ServoRegisters>>>,
    /// Whether its thread runs at real-time priority (SCHED_FIFO [`HIL_PRIORITY`]), or why not.
    pub realtime: Result<(), String>,
    join: Option<std::thread::JoinHandle<()>>,
}

/// How the HIL's VTOL board answers, and what breaks on it.
#[derive(Debug, Clone, PartialEq)]
pub struct HilOptions {
    pub board: BoardIdentity,
    pub board_faults: BoardFaults,
    /// The emulated servos' protocol and settings.
    pub servos: ServoSetup,
}

impl HilOptions {
    /// The board the vehicle file names (`[vtol] device`; the ICRA-era mkfl with an `aux_port`).
    pub fn for_vehicle(vehicle: &Vehicle) -> Self {
        let name = match vehicle.vtol.device.as_str() {
            "mkfl" if vehicle.vtol.aux_port.is_some() => "mkfl1.7",
            d @ ("flymu" | "chimera") => d,
            _ => "mkfl",
        };
        Self {
            board: BoardIdentity::from_name(name).unwrap_or(BoardIdentity {
                device: crate::link::tk3::device::Device::Mkfl,
                ident: "mkfl1.8".into(),
                icra: false,
            }),
            board_faults: BoardFaults {
                imu_rate_factor: 1.0,
                ..Default::default()
            },
            servos: ServoSetup::for_flight(vehicle),
        }
    }
}

/// Sub-steps of the VTOL board per simulator step: 0.5 ms at the 500 Hz physics, so that a
/// 1 kHz IMU (up to 2 kHz) streams evenly spaced.
const VTOL_SUBSTEPS: u32 = 4;
/// The Earth's field in the world frame (NED) [T], for the magnetometer.
const EARTH_FIELD: [f64; 3] = [2.0e-5, 0.0, 4.4e-5];

impl Hil {
    /// Opens the pseudo-terminals and starts the simulator thread, with the board the vehicle
    /// file names and its servos in the file's protocol, already at its bus's rate
    /// ([`ServoSetup::for_flight`]).
    pub fn start(vehicle: &Vehicle, model: ModelKind, seed: u64) -> std::io::Result<Self> {
        Self::start_with(vehicle, model, seed, HilOptions::for_vehicle(vehicle))
    }

    /// As [`Hil::start`], with this board and these servos (e.g. [`ServoSetup::stock`]).
    pub fn start_with(
        vehicle: &Vehicle,
        model: ModelKind,
        seed: u64,
        options: HilOptions,
    ) -> std::io::Result<Self> {
        let (vtol_master, vtol_slave) = TTYPort::pair().map_err(io_err)?;
        let aux = if options.board.icra {
            let (m, s) = TTYPort::pair().map_err(io_err)?;
            let p = s.name().unwrap_or_default();
            drop(s);
            Some((m, p))
        } else {
            None
        };
        let (arm_master, arm_slave) = TTYPort::pair().map_err(io_err)?;
        let vtol_path = vtol_slave.name().unwrap_or_default();
        let arm_path = arm_slave.name().unwrap_or_default();
        // Close our side of the slaves: the station opens them exclusively. Until it does, the
        // masters read nothing (a hang-up), which the emulators tolerate.
        drop(vtol_slave);
        drop(arm_slave);
        let sim = Sim::new(vehicle, SimConfig::seeded(model, seed));
        let truth = Arc::new(Mutex::new(sim.truth().clone()));
        let stop = Arc::new(AtomicBool::new(false));
        let faults = Arc::new(HilFaults::default());
        let server = mocap::MocapServer::bind(seed, vehicle)?;
        let natnet = server.addr;
        let truth_server = TruthServer::bind()?;
        let truth_addr = truth_server.addr;
        let mut state = State::new(vehicle, sim, vtol_master, arm_master, options.servos);
        state.mocap = Some(server);
        state.truth_server = Some(truth_server);
        state.board = Tk3Board::new(options.board, vehicle.rotors.count(), options.board_faults);
        let vtol_aux_path = aux.as_ref().map(|a| a.1.clone());
        state.vtol_aux = aux.map(|a| a.0);
        let registers = Arc::new(Mutex::new(Vec::new()));
        if model == ModelKind::Realistic {
            // The real chain's IMU: white noise and a constant bias per axis, drawn per seed.
            state.imu_bias = crate::sim::realistic::imu_biases(seed);
            state.imu_noise = (
                crate::sim::realistic::IMU_GYRO_NOISE,
                crate::sim::realistic::IMU_ACCEL_NOISE,
            );
        }
        let (stop2, faults2, truth2) = (stop.clone(), faults.clone(), truth.clone());
        let registers2 = registers.clone();
        let join = std::thread::Builder::new()
            .name("pam-hil".into())
            .spawn(move || state.run(&stop2, &faults2, &truth2, &registers2))?;
        let realtime = crate::link::realtime::make_realtime(&join, HIL_PRIORITY);
        Ok(Self {
            vtol_path,
            arm_path,
            stop,
            faults,
            truth,
            natnet,
            truth_addr,
            vtol_aux_path,
            servos: registers,
            realtime,
            join: Some(join),
        })
    }

    /// Stops the simulator: the ports go silent (as when the HIL is killed).
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

impl Drop for Hil {
    fn drop(&mut self) {
        self.stop();
    }
}

/// How far the simulated vehicle fell behind real time: a process on a loaded machine can be
/// descheduled, and then the vehicle is late or silent, which no real vehicle is. Each episode
/// of at least [`Lateness::REPORT`] is reported on standard error when it ends, with its wall
/// times, so that a test can tell a slow vehicle from a slow station.
#[derive(Default)]
struct Lateness {
    /// Since when [Unix s], and the worst so far [s], while behind.
    episode: Option<(f64, f64)>,
}

impl Lateness {
    const REPORT: Duration = Duration::from_millis(2);

    fn step(&mut self, late: Duration) {
        let unix = || {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64())
        };
        let l = late.as_secs_f64();
        match (self.episode, late >= Self::REPORT) {
            (None, true) => self.episode = Some((unix() - l, l)),
            (Some((from, worst)), true) => self.episode = Some((from, worst.max(l))),
            (Some((from, worst)), false) => {
                eprintln!(
                    "hil: behind real time by up to {:.1} ms from unix {from:.3} to {:.3}",
                    worst * 1e3,
                    unix()
                );
                self.episode = None;
            }
            (None, false) => {}
        }
    }
}

fn io_err(e: serialport::Error) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

struct State {
    sim: Sim,
    cmd: Commands,
    vtol: TTYPort,
    servos: servos::ServoBus,
    joint_speed: Vec<f64>,
    /// The VTOL terminal's tk3 board, its second port (ICRA-era), its clock's start.
    board: Tk3Board,
    vtol_aux: Option<TTYPort>,
    board_epoch: Instant,
    /// The board's clock [s]: simulator time, plus the sub-steps between simulator steps.
    board_clock: f64,
    /// The true acceleration of the last simulator step (world) [m/s²], for the IMU.
    accel: nalgebra::Vector3<f64>,
    truth_server: Option<TruthServer>,
    arms: usize,
    rx: [u8; 512],
    rng: crate::sim::Rng,
    rotors: usize,
    reversed_rotor: usize,
    mocap: Option<mocap::MocapServer>,
    /// IMU biases (gyro, accelerometer) and white-noise levels per sample (realistic model).
    imu_bias: (nalgebra::Vector3<f64>, nalgebra::Vector3<f64>),
    imu_noise: (f64, f64),
}

impl State {
    fn new(vehicle: &Vehicle, sim: Sim, vtol: TTYPort, arm: TTYPort, setup: ServoSetup) -> Self {
        Self {
            reversed_rotor: 0,
            cmd: Commands::idle(vehicle),
            rotors: vehicle.rotors.count(),
            sim,
            vtol,
            servos: servos::ServoBus::new(vehicle, arm, setup),
            joint_speed: vec![0.0; vehicle.link_count()],
            board: Tk3Board::new(
                HilOptions::for_vehicle(vehicle).board,
                vehicle.rotors.count(),
                BoardFaults {
                    imu_rate_factor: 1.0,
                    ..Default::default()
                },
            ),
            vtol_aux: None,
            board_epoch: Instant::now(),
            board_clock: 0.0,
            accel: nalgebra::Vector3::zeros(),
            truth_server: None,
            arms: vehicle.arms.len(),
            rx: [0; 512],
            rng: crate::sim::Rng::new(0xC0FFEE),
            mocap: None,
            imu_bias: (nalgebra::Vector3::zeros(), nalgebra::Vector3::zeros()),
            imu_noise: (0.0, 0.0),
        }
    }

    fn run(
        &mut self,
        stop: &AtomicBool,
        faults: &HilFaults,
        truth: &Mutex<TrueState>,
        registers: &Mutex<Vec<ServoRegisters>>,
    ) {
        let _ = self.vtol.set_timeout(Duration::ZERO);
        self.servos.set_nonblocking();
        if let Some(a) = self.vtol_aux.as_mut() {
            let _ = a.set_timeout(Duration::ZERO);
        }
        let start = Instant::now();
        self.board_epoch = start;
        let h = self.sim.step_size();
        let mut k: u64 = 0;
        let mut behind = Lateness::default();
        while !stop.load(Ordering::Relaxed) {
            let deadline = start + Duration::from_secs_f64(k as f64 * h);
            let now = Instant::now();
            if deadline > now {
                std::thread::sleep(deadline - now);
            }
            behind.step(now.saturating_duration_since(deadline));
            let corrupt = faults.corrupt_ppm.load(Ordering::Relaxed);
            self.reversed_rotor = faults.reversed_rotor.load(Ordering::Relaxed) as usize;
            self.board.faults.reversed_motor = self.reversed_rotor;
            self.board_clock = self.sim.time();
            self.service_vtol(corrupt);
            let overload = faults.overload_id.load(Ordering::Relaxed) as u8;
            self.servos.service(
                corrupt,
                faults.stall_servos.load(Ordering::Relaxed),
                overload,
            );
            self.apply_commands();
            if let Ok(mut r) = registers.try_lock() {
                self.servos.registers(&mut r);
            }
            let v_before = self.sim.truth().v0_in_world;
            self.sim.step();
            self.accel = (self.sim.truth().v0_in_world - v_before) / h;
            self.board_clock = self.sim.time();
            self.stream_vtol(corrupt);
            let gap = faults.mocap_gap_ms.swap(0, Ordering::Relaxed);
            if let Some(m) = self.mocap.as_mut() {
                let t = self.sim.time();
                if gap > 0 {
                    m.gap(t, gap as f64 * 1e-3);
                }
                if faults.mocap_restart.swap(false, Ordering::Relaxed) {
                    m.restart();
                    eprintln!("hil: motion capture restarted at {t:.3} s: frames from 0 again");
                }
                if faults.mocap_forge.swap(false, Ordering::Relaxed) {
                    match m.forge(t) {
                        Ok(a) => eprintln!("hil: forged motion capture from {a} at {t:.3} s"),
                        Err(e) => eprintln!("hil: cannot bind the forger's socket: {e}"),
                    }
                }
                if faults.mocap_garbage.swap(false, Ordering::Relaxed) {
                    m.garbage(t);
                    eprintln!("hil: random datagrams from the motion capture at {t:.3} s");
                }
                m.step(self.sim.time(), self.sim.truth());
            }
            if let Ok(mut t) = truth.try_lock() {
                t.clone_from(self.sim.truth());
            }
            self.send_truth();
            // The board between simulator steps: its streams stay evenly spaced.
            for sub in 1..VTOL_SUBSTEPS {
                let at = start
                    + Duration::from_secs_f64((k as f64 + sub as f64 / VTOL_SUBSTEPS as f64) * h);
                let now = Instant::now();
                if at > now {
                    std::thread::sleep(at - now);
                }
                self.board_clock = self.sim.time() + sub as f64 / VTOL_SUBSTEPS as f64 * h;
                self.service_vtol(corrupt);
                self.stream_vtol(corrupt);
            }
            k += 1;
        }
    }

    /// Writes `bytes` to a port, corrupting each with probability `ppm`/1e6.
    fn send(port: &mut TTYPort, bytes: &mut [u8], ppm: u64, rng: &mut crate::sim::Rng) {
        if ppm > 0 {
            for b in bytes.iter_mut() {
                if rng.uniform() * 1e6 < ppm as f64 {
                    *b ^= 1 << (rng.next_u64() % 8);
                }
            }
        }
        let _ = port.write_all(bytes);
    }

    /// The board's clock [s]: the simulator's, so that a sample's sequence number says when
    /// the simulated vehicle took it even when the HIL runs late (as a real board's does).
    fn board_now(&self) -> f64 {
        self.board_clock
    }

    /// The VTOL terminal: what the station sent, through the board; the ESCs' targets into the
    /// simulator's commands.
    fn service_vtol(&mut self, ppm: u64) {
        let now = self.board_now();
        let n = self.vtol.read(&mut self.rx).unwrap_or_default();
        self.board.receive(&self.rx[..n], now);
        if let Some(a) = self.vtol_aux.as_mut() {
            // The second port: `?` and the motor and battery periods.
            let n = a.read(&mut self.rx).unwrap_or_default();
            self.board.receive_aux(&self.rx[..n], now);
        }
        self.board.update(now);
        for k in 0..self.rotors.min(crate::link::MAX_ROTORS) {
            let hz = self.board.rotor_target_hz(k, now);
            // An infinite speed (word 0) is the rotor's top: the simulator clamps it.
            self.cmd.rotor_speed[k] = (hz * std::f64::consts::TAU).min(1e6);
        }
        self.flush_vtol(ppm);
    }

    /// Writes what the board has to send (corrupting as asked).
    fn flush_vtol(&mut self, ppm: u64) {
        if !self.board.out.main.is_empty() {
            Self::send(&mut self.vtol, &mut self.board.out.main, ppm, &mut self.rng);
            self.board.out.main.clear();
        }
        if !self.board.out.aux.is_empty() {
            if let Some(a) = self.vtol_aux.as_mut() {
                Self::send(a, &mut self.board.out.aux, ppm, &mut self.rng);
            }
            self.board.out.aux.clear();
        }
    }

    fn apply_commands(&mut self) {
        // A servo without torque, or not in velocity (wheel) mode, holds still here.
        self.servos.joint_commands(&mut self.joint_speed);
        let n = self.joint_speed.len().min(self.cmd.joint.len());
        self.cmd.joint[..n].copy_from_slice(&self.joint_speed[..n]);
        self.sim.set_commands(&self.cmd);
        // Present values from the encoders.
        let torques = self.sim.motor_torques();
        if let Some(m) = self.sim.measurement() {
            self.servos
                .set_present(&m.motor_angle, &m.motor_velocity, torques);
        }
    }

    /// What the board's sensors read now: the IMU from the truth (with the realistic model's
    /// bias and noise), the rotors' measured speeds, the battery.
    fn board_sensors(&mut self) -> BoardSensors {
        let tr = self.sim.truth();
        let (bg, ba) = self.imu_bias;
        let (ng, na) = self.imu_noise;
        let rng = &mut self.rng;
        let mut noise = |s: f64| {
            if s > 0.0 {
                nalgebra::Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * s
            } else {
                nalgebra::Vector3::zeros()
            }
        };
        let f = crate::sim::realistic::specific_force(&tr.world_from_body, &self.accel)
            + ba
            + noise(na);
        let w = tr.omega_in_body + bg + noise(ng);
        let m = tr.world_from_body.inverse()
            * nalgebra::Vector3::new(EARTH_FIELD[0], EARTH_FIELD[1], EARTH_FIELD[2]);
        let mut rotor_hz = [0.0; crate::link::tk3::codec::MAX_MOTORS];
        let meas = self.sim.measurement();
        let speeds: &[f64] = match meas {
            Some(m) => &m.rotor_speed,
            None => &tr.rotor_speed,
        };
        for (d, w) in rotor_hz.iter_mut().zip(speeds) {
            *d = w.abs() / std::f64::consts::TAU;
        }
        BoardSensors {
            gyro: [w.x, w.y, w.z],
            acc: [f.x, f.y, f.z],
            mag: [m.x, m.y, m.z],
            rotor_hz,
            battery_v: meas.map_or(0.0, |m| m.battery_voltage),
        }
    }

    /// The board's streams that are due.
    fn stream_vtol(&mut self, ppm: u64) {
        let now = self.board_now();
        let sensors = self.board_sensors();
        self.board.stream(now, &sensors);
        self.flush_vtol(ppm);
    }

    /// The truth side channel: the simulator's truth and the stand-in pose, every step.
    fn send_truth(&mut self) {
        let Some(server) = self.truth_server.as_mut() else {
            return;
        };
        let tr = self.sim.truth();
        let q = tr.world_from_body.quaternion();
        let mut f = TruthFrame {
            t: self.sim.time(),
            p0: [tr.p0_in_world.x, tr.p0_in_world.y, tr.p0_in_world.z],
            q: [q.w, q.i, q.j, q.k],
            links: tr.theta.len().min(crate::link::MAX_LINKS),
            arms: self.arms.min(crate::vehicle::MAX_ARMS),
            ..TruthFrame::default()
        };
        for k in 0..f.links {
            f.theta[k] = tr.theta[k];
            let e = tr.link_ends[k];
            f.link_ends[k] = [e.x, e.y, e.z];
        }
        for i in 0..f.arms {
            f.attachments[i] = self.sim.attachment(i);
        }
        if let Some(m) = self.sim.measurement() {
            let q = m.world_from_body.quaternion();
            f.pose_valid = true;
            f.pose_p0 = [m.p0_in_world.x, m.p0_in_world.y, m.p0_in_world.z];
            f.pose_q = [q.w, q.i, q.j, q.k];
            f.pose_v0 = [m.v0_in_world.x, m.v0_in_world.y, m.v0_in_world.z];
            f.pose_omega = [m.omega_in_body.x, m.omega_in_body.y, m.omega_in_body.z];
        }
        server.step(self.board_epoch.elapsed().as_secs_f64(), &f);
    }
}
