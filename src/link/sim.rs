//! The in-process simulated vehicle behind [`Link`] and [`StateSource`].
//!
//! With the virtual clock the loop advances it in lock-step (`advance_to`), as fast as the CPU
//! allows; nothing is shared with another thread.

use super::{
    ActuatorCommand, BaseState, FaultKind, Link, LinkHealth, LinkMeasurement, Plant, StateSource,
    MAX_LINKS,
};
use crate::estimation::{Health, ImuSample, InvalidReason, MocapPose, Ukf, UkfConfig, UkfStats};
use crate::link::natnet::ReceiverStats;
use crate::link::serial::EstimatorStatus;
use crate::sim::{realistic, Commands, Faults, Rng, Sim, TrueState};
use crate::vehicle::Vehicle;
use nalgebra::{UnitQuaternion, Vector3};
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;

/// Faults of the link itself (the simulator's own faults are in [`crate::sim::Faults`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkFaults {
    /// The VTOL link goes silent both ways.
    pub vtol_lost: bool,
    /// The arm bus goes silent both ways.
    pub arm_lost: bool,
    /// The state source hands out NaN.
    pub nan_state: bool,
    /// The battery reads this voltage instead [V].
    pub battery_override: Option<f64>,
}

/// The VTOL's own watchdog stops the motors after this long without commands [s]
/// (CONVENTIONS §6).
pub const VTOL_WATCHDOG: f64 = 0.5;
/// The servos' bus watchdog stops them after this long without commands [s].
pub const ARM_WATCHDOG: f64 = 0.1;

/// The simulator as a vehicle link and a state source at once.
#[derive(Debug, Clone)]
pub struct SimLink {
    sim: Sim,
    cmd: Commands,
    n: usize,
    r: usize,
    feet: usize,
    frames: u64,
    faults: LinkFaults,
    last_vtol_rx: f64,
    last_arm_rx: f64,
    last_vtol_cmd: f64,
    last_arm_cmd: f64,
    sim_faults: Faults,
    /// The real chain, with [`SimState::Estimated`].
    chain: Option<Box<Chain>>,
}

impl SimLink {
    /// The simulator with its measured state ([`SimState::Measured`]).
    pub fn new(vehicle: &Vehicle, sim: Sim) -> Self {
        Self::with_state(vehicle, sim, SimState::Measured)
    }

    /// The simulator with the base state from `state`.
    pub fn with_state(vehicle: &Vehicle, sim: Sim, state: SimState) -> Self {
        let chain = (state == SimState::Estimated)
            .then(|| Box::new(Chain::new(sim.config().seed, sim.truth(), sim.time())));
        Self {
            chain,
            cmd: Commands::idle(vehicle),
            n: vehicle.link_count().min(MAX_LINKS),
            r: vehicle.rotors.count(),
            feet: vehicle.base.feet.len(),
            sim,
            frames: 0,
            faults: LinkFaults::default(),
            last_vtol_rx: 0.0,
            last_arm_rx: 0.0,
            last_vtol_cmd: 0.0,
            last_arm_cmd: 0.0,
            sim_faults: Faults::default(),
        }
    }

    pub fn set_faults(&mut self, faults: LinkFaults) {
        self.faults = faults;
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }
    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }
    /// Ground truth.
    pub fn truth(&self) -> &TrueState {
        self.sim.truth()
    }

    /// The in-process estimator's health, readable from another thread without waiting
    /// (with [`SimState::Estimated`]).
    pub fn estimator_status(&self) -> Option<Arc<ChainStatus>> {
        self.chain.as_ref().map(|c| c.status.clone())
    }
}

impl Link for SimLink {
    fn send(&mut self, cmd: &ActuatorCommand) {
        let now = self.sim.time();
        if !self.faults.vtol_lost {
            self.last_vtol_cmd = now;
        }
        if !self.faults.arm_lost {
            self.last_arm_cmd = now;
        }
        if self.faults.vtol_lost {
            // The vehicle's watchdog: no commands for 0.5 s, motors stop.
            if now - self.last_vtol_cmd >= VTOL_WATCHDOG {
                self.cmd.rotor_speed.iter_mut().for_each(|w| *w = 0.0);
            }
        } else if cmd.vtol_due || !cmd.armed {
            for i in 0..self.r {
                self.cmd.rotor_speed[i] = if cmd.armed { cmd.rotor_speed[i] } else { 0.0 };
            }
        }
        if self.faults.arm_lost {
            if now - self.last_arm_cmd >= ARM_WATCHDOG {
                self.cmd.joint.iter_mut().for_each(|w| *w = 0.0);
            }
        } else if cmd.arm_due || !cmd.armed {
            for k in 0..self.n {
                self.cmd.joint[k] = if cmd.armed { cmd.motor[k] } else { 0.0 };
            }
        }
        self.sim.set_commands(&self.cmd);
    }

    fn receive(&mut self, out: &mut LinkMeasurement) -> bool {
        let Some(m) = self.sim.measurement() else {
            return false;
        };
        if self.faults.vtol_lost && self.faults.arm_lost {
            return false;
        }
        if !self.faults.vtol_lost {
            self.last_vtol_rx = self.sim.time();
        }
        if !self.faults.arm_lost {
            self.last_arm_rx = self.sim.time();
        }
        out.stamp = m.stamp;
        out.theta[..self.n].copy_from_slice(&m.theta[..self.n]);
        out.dtheta[..self.n].copy_from_slice(&m.dtheta[..self.n]);
        out.rotor_speed[..self.r].copy_from_slice(&m.rotor_speed);
        out.battery_voltage = self.faults.battery_override.unwrap_or(m.battery_voltage);
        out.on_ground = m.contacts[..self.feet].iter().any(|c| *c);
        self.frames += 1;
        true
    }

    fn vtol_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.last_vtol_rx,
            frames: self.frames,
            errors: 0,
            lost: false,
        }
    }

    fn arm_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.last_arm_rx,
            frames: self.frames,
            errors: 0,
            lost: false,
        }
    }

    /// Steps the simulator until its clock reaches `t` [s].
    fn advance_to(&mut self, t: f64) {
        match &mut self.chain {
            Some(c) => c.advance(&mut self.sim, t),
            None => self.sim.run_until(t),
        }
    }
}

impl StateSource for SimLink {
    fn latest(&mut self, out: &mut BaseState) -> bool {
        if let Some(c) = &self.chain {
            let Some(x) = c.out else {
                return false;
            };
            *out = x;
            if self.faults.nan_state {
                out.p0_in_world.x = f64::NAN;
            }
            return true;
        }
        let Some(m) = self.sim.measurement() else {
            return false;
        };
        out.stamp = m.stamp;
        out.p0_in_world = m.p0_in_world;
        out.v0_in_world = m.v0_in_world;
        out.world_from_body = m.world_from_body;
        out.omega_in_body = m.omega_in_body;
        if self.faults.nan_state {
            out.p0_in_world.x = f64::NAN;
        }
        true
    }
}

impl Plant for SimLink {
    fn truth(&mut self) -> Option<&TrueState> {
        Some(self.sim.truth())
    }

    fn attachment(&self, arm: usize) -> [f64; 2] {
        self.sim.attachment(arm)
    }

    fn inject(&mut self, fault: FaultKind) -> bool {
        if let Some(c) = &mut self.chain {
            match fault {
                FaultKind::StateDrop => {
                    c.mocap_down = true;
                    return true;
                }
                FaultKind::StateFreeze => {
                    c.frozen = true;
                    return true;
                }
                _ => {}
            }
        }
        let f = &mut self.sim_faults;
        match fault {
            FaultKind::StateFreeze => f.state_freeze = true,
            FaultKind::StateDrop => f.state_drop = true,
            FaultKind::StuckRotor(i) => f.stuck_rotor = Some(i),
            FaultKind::StallJoint(k) => f.stalled_joint = Some(k),
            FaultKind::BatteryCut => f.battery_cut = true,
            FaultKind::BatteryLow => self.faults.battery_override = Some(13.0),
            FaultKind::VtolLinkLoss => self.faults.vtol_lost = true,
            FaultKind::ArmLinkLoss => self.faults.arm_lost = true,
            FaultKind::NanState => self.faults.nan_state = true,
            FaultKind::LoopPanic | FaultKind::Kill => return false,
        }
        let sf = self.sim_faults;
        self.sim.set_faults(sf);
        true
    }

    fn events(&self) -> Vec<String> {
        let mut out: Vec<String> = self.sim.events().map(|e| format!("{e:?}")).collect();
        if let Some(c) = &self.chain {
            out.push(c.summary());
        }
        out
    }
}

/// Where a simulated vehicle's base state comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SimState {
    /// The simulator's measured state: with `realistic`, the truth 5 ms late with noise
    /// (CONVENTIONS §5's stand-in for the UKF's output).
    #[default]
    Measured,
    /// The real chain (CONVENTIONS §5): simulated motion capture (120 Hz, 1 mm / 0.3°, 8 ms late)
    /// and IMU (1 kHz, white noise and constant biases drawn per seed) fused by the station's UKF,
    /// as `--link serial --state mocap` does on hardware.
    Estimated,
}

/// How long the chain's estimator has already run when the flight starts [s]: on hardware it
/// runs from the connection on, with the vehicle on the ground, long before arming.
pub const CHAIN_WARM_UP: f64 = 2.0;
/// Poses in flight between capture and delivery (8 ms latency at 120 Hz: one, at most two).
const IN_FLIGHT: usize = 4;

/// The estimator's health and counters, written by the loop's thread with plain atomic stores
/// and read by the GUI without a lock.
#[derive(Debug, Default)]
pub struct ChainStatus {
    /// 0 not started, 1 valid, 2 degraded, 3 mocap timeout, 4 diverged.
    health: AtomicU8,
    accepted: AtomicU64,
    rejected: AtomicU64,
    stale: AtomicU64,
    reanchored: AtomicU64,
    /// f64 bits: the last innovation (6), its NIS, the σ of position and attitude.
    values: [AtomicU64; 9],
    /// Poses captured, lost (state-drop fault), delivered.
    captured: AtomicU64,
    lost: AtomicU64,
}

impl ChainStatus {
    fn store(&self, health: Health, stats: &UkfStats, sigma: [f64; 2], captured: u64, lost: u64) {
        let h = match health {
            Health::Invalid(InvalidReason::NotStarted) => 0,
            Health::Valid => 1,
            Health::Degraded => 2,
            Health::Invalid(InvalidReason::MocapTimeout) => 3,
            Health::Invalid(InvalidReason::Diverged) => 4,
        };
        let r = Ordering::Relaxed;
        self.health.store(h, r);
        self.accepted.store(stats.poses_accepted, r);
        self.rejected.store(stats.poses_rejected, r);
        self.stale.store(stats.poses_stale, r);
        self.reanchored.store(stats.reanchored, r);
        let v = [
            stats.innovation[0],
            stats.innovation[1],
            stats.innovation[2],
            stats.innovation[3],
            stats.innovation[4],
            stats.innovation[5],
            stats.nis,
            sigma[0],
            sigma[1],
        ];
        for (a, x) in self.values.iter().zip(v) {
            a.store(x.to_bits(), r);
        }
        self.captured.store(captured, r);
        self.lost.store(lost, r);
    }

    /// The status as the vehicle panel shows it (the motion capture's counters are the
    /// simulated camera system's: no decoder, no network).
    pub fn load(&self) -> EstimatorStatus {
        let r = Ordering::Relaxed;
        let health = match self.health.load(r) {
            1 => Health::Valid,
            2 => Health::Degraded,
            3 => Health::Invalid(InvalidReason::MocapTimeout),
            4 => Health::Invalid(InvalidReason::Diverged),
            _ => Health::Invalid(InvalidReason::NotStarted),
        };
        let v: [f64; 9] = std::array::from_fn(|k| f64::from_bits(self.values[k].load(r)));
        let ukf = UkfStats {
            poses_accepted: self.accepted.load(r),
            poses_rejected: self.rejected.load(r),
            poses_stale: self.stale.load(r),
            innovation: [v[0], v[1], v[2], v[3], v[4], v[5]],
            nis: v[6],
            reanchored: self.reanchored.load(r),
        };
        let captured = self.captured.load(r);
        let lost = self.lost.load(r);
        let mut mocap = ReceiverStats {
            latency: realistic::MOCAP_LATENCY,
            poses: captured - lost.min(captured),
            ..ReceiverStats::default()
        };
        mocap.frames.received = mocap.poses;
        mocap.frames.dropped = lost;
        EstimatorStatus {
            health,
            ukf,
            sigma: [v[7], v[8]],
            mocap,
        }
    }
}

/// The real chain inside the in-process simulator: it samples the IMU and the motion capture
/// from the simulator's truth and runs the UKF on them, in the loop's thread (no allocation
/// after construction).
#[derive(Debug, Clone)]
struct Chain {
    ukf: Ukf,
    rng: Rng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    /// Time of the next IMU sample and of the next camera exposure [s].
    next_imu: f64,
    next_pose: f64,
    prev_v: Vector3<f64>,
    /// Poses captured but not yet delivered, oldest first: (arrival time, pose).
    in_flight: [(f64, MocapPose); IN_FLIGHT],
    in_flight_len: usize,
    captured: u64,
    lost: u64,
    /// The estimator's output, while valid or degraded.
    out: Option<BaseState>,
    status: Arc<ChainStatus>,
    /// Faults: the state-drop fault is a motion-capture outage here (the vehicle's own links
    /// go on); state-freeze freezes the estimator's output.
    mocap_down: bool,
    frozen: bool,
}

impl Chain {
    fn new(seed: u64, truth: &TrueState, t0: f64) -> Self {
        let (gyro_bias, accel_bias) = realistic::imu_biases(seed);
        let blank = MocapPose {
            t: f64::NEG_INFINITY,
            p: Vector3::zeros(),
            q: UnitQuaternion::identity(),
        };
        let mut c = Self {
            ukf: Ukf::new(UkfConfig::default()),
            rng: Rng::new(seed ^ 0x00C4_A125),
            gyro_bias,
            accel_bias,
            next_imu: t0 - CHAIN_WARM_UP,
            next_pose: t0 - CHAIN_WARM_UP,
            prev_v: truth.v0_in_world,
            in_flight: [(f64::INFINITY, blank); IN_FLIGHT],
            in_flight_len: 0,
            captured: 0,
            lost: 0,
            out: None,
            status: Arc::new(ChainStatus::default()),
            mocap_down: false,
            frozen: false,
        };
        // The estimator has run since the connection, with the vehicle as it is now (at rest on
        // the ground, or moving steadily if a test placed it so): replay that time.
        let dt = 1.0 / realistic::IMU_RATE;
        while c.next_imu < t0 - 0.5 * dt {
            let t = c.next_imu;
            let p = truth.p0_in_world + truth.v0_in_world * (t - t0);
            c.sample(
                t,
                &p,
                &truth.world_from_body,
                &truth.omega_in_body,
                &Vector3::zeros(),
                true,
                false,
            );
            c.next_imu += dt;
        }
        c
    }

    fn noise(&mut self, s: f64) -> Vector3<f64> {
        Vector3::new(self.rng.gauss(), self.rng.gauss(), self.rng.gauss()) * s
    }

    /// One IMU period at time `t`: a camera exposure if one is due, the poses that have
    /// arrived, then the IMU sample and the prediction.
    #[allow(clippy::too_many_arguments)]
    fn sample(
        &mut self,
        t: f64,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
        omega: &Vector3<f64>,
        accel: &Vector3<f64>,
        mocap_up: bool,
        frozen: bool,
    ) {
        if t + 1e-9 >= self.next_pose {
            self.next_pose += 1.0 / realistic::MOCAP_RATE;
            self.captured += 1;
            if mocap_up && self.in_flight_len < IN_FLIGHT {
                let pose = MocapPose {
                    t,
                    p: p + self.noise(realistic::MOCAP_NOISE_POSITION),
                    q: q * UnitQuaternion::from_scaled_axis(
                        self.noise(realistic::MOCAP_NOISE_ATTITUDE),
                    ),
                };
                self.in_flight[self.in_flight_len] = (t + realistic::MOCAP_LATENCY, pose);
                self.in_flight_len += 1;
            } else {
                self.lost += 1;
            }
        }
        while self.in_flight_len > 0 && self.in_flight[0].0 <= t + 1e-9 {
            let pose = self.in_flight[0].1;
            self.in_flight.copy_within(1..self.in_flight_len, 0);
            self.in_flight_len -= 1;
            self.ukf.update(&pose);
        }
        let gyro = omega + self.gyro_bias + self.noise(realistic::IMU_GYRO_NOISE);
        let accel = realistic::specific_force(q, accel)
            + self.accel_bias
            + self.noise(realistic::IMU_ACCEL_NOISE);
        self.ukf.predict(&ImuSample { t, gyro, accel });
        let health = self.ukf.health(t);
        if !frozen {
            self.out = match health {
                Health::Valid | Health::Degraded => {
                    let x = self.ukf.state();
                    Some(BaseState {
                        stamp: t,
                        p0_in_world: x.p,
                        v0_in_world: x.v,
                        world_from_body: x.q,
                        omega_in_body: self.ukf.body_rates(),
                        degraded: health == Health::Degraded,
                    })
                }
                Health::Invalid(_) => None,
            };
        }
        let cov = self.ukf.covariance();
        let sigma = [
            (0..3).map(|k| cov[(k, k)]).fold(0.0, f64::max).sqrt(),
            (6..9).map(|k| cov[(k, k)]).fold(0.0, f64::max).sqrt(),
        ];
        let stats = self.ukf.stats;
        self.status
            .store(health, &stats, sigma, self.captured, self.lost);
    }

    /// Steps `sim` to `t`, sampling the IMU (and the cameras) every millisecond on the way.
    fn advance(&mut self, sim: &mut Sim, t: f64) {
        let dt = 1.0 / realistic::IMU_RATE;
        while self.next_imu <= t + 1e-9 {
            let ti = self.next_imu;
            sim.run_until(ti);
            let tr = sim.truth();
            let (p, q, w, v) = (
                tr.p0_in_world,
                tr.world_from_body,
                tr.omega_in_body,
                tr.v0_in_world,
            );
            // The mean acceleration over the IMU period, from the true velocity.
            let a = (v - self.prev_v) / dt;
            self.prev_v = v;
            self.sample(ti, &p, &q, &w, &a, !self.mocap_down, self.frozen);
            self.next_imu += dt;
        }
        sim.run_until(t);
    }

    fn summary(&self) -> String {
        let st = self.status.load();
        format!(
            "{}; mocap frames {} captured, {} lost (simulated, in-process)",
            st.ukf.summary(st.health),
            self.captured,
            self.lost
        )
    }
}
