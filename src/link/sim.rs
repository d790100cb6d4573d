//! The in-process simulated vehicle behind [`Link`] and [`StateSource`]: the adapter of the
//! simulator ([`crate::sim`]) to the seam.
//!
//! With the virtual clock the loop advances it in lock-step (`advance_to`), as fast as the CPU
//! allows; nothing is shared with another thread. The base state follows the [`StatePath`]: the
//! simulator's measured state, or the real chain (the simulator's cameras and IMU,
//! [`crate::sim::sensors`], through the station's estimator, [`super::estimator`]).

use super::estimator::{Estimator, EstimatorCell};
use super::{
    ActuatorCommand, BaseState, FaultKind, GroundTruth, Link, LinkHealth, LinkMeasurement, Plant,
    StatePath, StateSource, MAX_LINKS,
};
use crate::estimation::{ImuSample, MocapPose};
use crate::sim::sensors::{ChainSensors, SensorFrame};
use crate::sim::{Commands, Faults, Sim, TrueState};
use crate::vehicle::Vehicle;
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
    /// The base state stops arriving after this time [s] (the state-drop fault; the state of
    /// the fault's own tick is still read): the vehicle's own links, its encoders and rotor
    /// speeds, go on, as they do when motion capture drops on a rig.
    pub state_lost_after: Option<f64>,
    /// The battery reads this voltage instead [V].
    pub battery_override: Option<f64>,
}

/// The VTOL board's own command watchdog [s]: after this long without a velocity command,
/// each ESC falls back to its slowest closed-loop speed, [`VTOL_SLOWEST_SPEED`], and keeps
/// spinning; it does not stop the motor (CONVENTIONS §6.1, "The board's own watchdog"). On a
/// real board it is a firmware setting (`settings.wdog`); the simulated link and the HIL use
/// 0.5 s.
pub const VTOL_WATCHDOG: f64 = 0.5;
/// The slowest closed-loop speed of a tk3 ESC [rad/s]: the velocity word 32767, a half-period of
/// 32767 µs, i.e. 1e6 / (2 · 32767) ≈ 15.26 Hz (CONVENTIONS §6.1), about 95.9 rad/s: some
/// 0.11 N a rotor on the paper's vehicle, far below its weight.
pub const VTOL_SLOWEST_SPEED: f64 = std::f64::consts::TAU * 1e6 / (2.0 * 32767.0);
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
    /// The real chain, with [`StatePath::Mocap`].
    chain: Option<Box<Chain>>,
    /// Ground truth for the loop, refilled from the simulator on each [`Plant::truth`].
    ground: GroundTruth,
}

impl SimLink {
    /// The simulator with its measured state ([`StatePath::Sim`]).
    pub fn new(vehicle: &Vehicle, sim: Sim) -> Self {
        Self::with_state(vehicle, sim, StatePath::Sim)
    }

    /// The simulator with the base state from `state`. With [`StatePath::Mocap`] the
    /// simulator must step at 1 kHz or finer: the chain's IMU samples its truth every
    /// millisecond (`station::connect::flight_physics_rate` gives it that; a replay checks
    /// its record's rate).
    pub fn with_state(vehicle: &Vehicle, sim: Sim, state: StatePath) -> Self {
        let chain = (state == StatePath::Mocap)
            .then(|| Box::new(Chain::new(sim.config().seed, sim.truth(), sim.time())));
        let n = vehicle.link_count().min(MAX_LINKS);
        Self {
            chain,
            cmd: Commands::idle(vehicle),
            n,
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
            ground: GroundTruth::new(n),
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
    /// The simulator's full true state.
    pub fn truth(&self) -> &TrueState {
        self.sim.truth()
    }

    /// The in-process estimator's health, readable from another thread without waiting
    /// (with [`StatePath::Mocap`]).
    pub fn estimator_status(&self) -> Option<Arc<EstimatorCell>> {
        self.chain.as_ref().map(|c| c.cell.clone())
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
            // The board's watchdog: no command for VTOL_WATCHDOG, and every motor that spins
            // falls back to the slowest speed and keeps spinning (a stopped one stays stopped).
            if now - self.last_vtol_cmd >= VTOL_WATCHDOG {
                self.cmd
                    .rotor_speed
                    .iter_mut()
                    .filter(|w| **w > 0.0)
                    .for_each(|w| *w = VTOL_SLOWEST_SPEED);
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
        if self
            .faults
            .state_lost_after
            .is_some_and(|t| self.sim.time() > t)
        {
            return false;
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

/// Copies the simulator's true state into the seam's fixed-size ground truth (its joints).
fn fill_ground_truth(out: &mut GroundTruth, truth: &TrueState) {
    let n = out.links.min(truth.theta.len());
    out.p0_in_world = truth.p0_in_world;
    out.world_from_body = truth.world_from_body;
    out.theta[..n].copy_from_slice(&truth.theta[..n]);
    out.link_ends[..n].copy_from_slice(&truth.link_ends[..n]);
}

impl Plant for SimLink {
    fn truth(&mut self) -> Option<&GroundTruth> {
        fill_ground_truth(&mut self.ground, self.sim.truth());
        Some(&self.ground)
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
            // The state drops, not the vehicle's own links (the simulator's own `state_drop`
            // would silence its encoders too, and the VTOL link with them).
            FaultKind::StateDrop => self.faults.state_lost_after = Some(self.sim.time()),
            FaultKind::StuckRotor(i) => f.stuck_rotor = Some(i),
            FaultKind::StallJoint(k) => f.stalled_joint = Some(k),
            FaultKind::BatteryCut => f.battery_cut = true,
            FaultKind::BatteryLow => self.faults.battery_override = Some(13.0),
            FaultKind::VtolLinkLoss => self.faults.vtol_lost = true,
            FaultKind::ArmLinkLoss => self.faults.arm_lost = true,
            FaultKind::NanState => self.faults.nan_state = true,
            FaultKind::Payload(kg) => f.payload_kg += kg,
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

/// How long the chain's estimator has already run when the flight starts [s]: on hardware it
/// runs from the connection on, with the vehicle on the ground, long before arming.
pub const CHAIN_WARM_UP: f64 = 2.0;

/// The real chain inside the in-process simulator: the simulator's IMU and motion capture
/// ([`ChainSensors`]) through the station's estimator, in the loop's thread (no allocation after
/// construction).
#[derive(Debug, Clone)]
struct Chain {
    sensors: ChainSensors,
    estimator: Estimator,
    /// The estimator's output, while valid or degraded.
    out: Option<BaseState>,
    cell: Arc<EstimatorCell>,
    /// Faults: the state-drop fault is a motion-capture outage here (the vehicle's own links
    /// go on); state-freeze freezes the estimator's output.
    mocap_down: bool,
    frozen: bool,
}

impl Chain {
    fn new(seed: u64, truth: &TrueState, t0: f64) -> Self {
        let mut c = Self {
            sensors: ChainSensors::new(seed, t0 - CHAIN_WARM_UP, &truth.v0_in_world),
            estimator: Estimator::new(),
            out: None,
            cell: Arc::new(EstimatorCell::default()),
            mocap_down: false,
            frozen: false,
        };
        // The estimator has run since the connection, with the vehicle as it is now (at rest on
        // the ground, or moving steadily if a test placed it so): replay that time.
        let dt = ChainSensors::IMU_PERIOD;
        while c.sensors.next_imu() < t0 - 0.5 * dt {
            let t = c.sensors.next_imu();
            let p = truth.p0_in_world + truth.v0_in_world * (t - t0);
            let f = c.sensors.sample(
                &p,
                &truth.world_from_body,
                &truth.omega_in_body,
                &nalgebra::Vector3::zeros(),
                true,
            );
            c.feed(&f, false);
        }
        c
    }

    /// One IMU period's readings into the estimator: the poses that arrived, then the IMU
    /// sample's prediction; the output (unless `frozen`) and the status published.
    fn feed(&mut self, f: &SensorFrame, frozen: bool) {
        for p in f.poses() {
            self.estimator.update(&MocapPose {
                t: p.t,
                p: p.p,
                q: p.q,
            });
        }
        let imu = ImuSample {
            t: f.imu.t,
            gyro: f.imu.gyro,
            accel: f.imu.accel,
        };
        let health = self.estimator.predict(&imu);
        if !frozen {
            self.out = self.estimator.output(imu.t, health);
        }
        self.estimator.publish(health, &self.cell);
        let (captured, lost) = self.sensors.counters();
        self.cell.store_simulated_mocap(captured, lost);
    }

    /// Steps `sim` to `t`, sampling the IMU (and the cameras) every millisecond on the way.
    fn advance(&mut self, sim: &mut Sim, t: f64) {
        while self.sensors.next_imu() <= t + 1e-9 {
            sim.run_until(self.sensors.next_imu());
            let f = self.sensors.sample_truth(sim.truth(), !self.mocap_down);
            let frozen = self.frozen;
            self.feed(&f, frozen);
        }
        sim.run_until(t);
    }

    fn summary(&self) -> String {
        let (captured, lost) = self.sensors.counters();
        // The cell holds the health of the last sample (the warm-up wrote it).
        let (health, stats) = self.cell.load().map_or(
            (
                self.estimator.health(self.sensors.next_imu()),
                self.estimator.stats(),
            ),
            |(h, u, _)| (h, u),
        );
        format!(
            "{}; mocap frames {} captured, {} lost (simulated, in-process)",
            stats.summary(health),
            captured,
            lost
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::Health;
    use crate::sim::{ModelKind, SimConfig};

    const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");

    fn link(state: StatePath) -> (Vehicle, SimLink) {
        let v = Vehicle::from_toml(PAPER).unwrap();
        let sim = Sim::new(
            &v,
            SimConfig {
                model: ModelKind::Realistic,
                seed: 2,
                ..SimConfig::default()
            },
        );
        let l = SimLink::with_state(&v, sim, state);
        (v, l)
    }

    /// `Sim` hands out the simulator's measured state as it is; no estimator runs.
    #[test]
    fn sim_path_is_the_simulators_measured_state() {
        let (_, mut l) = link(StatePath::Sim);
        assert!(l.estimator_status().is_none());
        l.advance_to(0.1);
        let m = l.sim().measurement().expect("measured").clone();
        let mut b = BaseState::default();
        assert!(l.latest(&mut b));
        assert_eq!((b.stamp, b.p0_in_world), (m.stamp, m.p0_in_world));
        assert_eq!(b.world_from_body, m.world_from_body);
        assert!(!b.degraded);
    }

    /// `Mocap` runs the chain: warmed up at connection, the estimate is valid on the IMU's 1 ms
    /// grid, within a few mm of the truth at rest, and the cameras' counters are kept.
    #[test]
    fn mocap_path_is_the_estimate_of_the_simulated_cameras_and_imu() {
        let (_, mut l) = link(StatePath::Mocap);
        let cell = l.estimator_status().expect("an estimator");
        let (h, _, sigma) = cell.load().expect("warmed up");
        assert_eq!(h, Health::Valid);
        assert!(sigma[0] < 0.01, "{sigma:?}");
        l.advance_to(0.05);
        let mut b = BaseState::default();
        assert!(l.latest(&mut b));
        assert!(
            (b.stamp - 0.05).abs() < 1e-9,
            "the last IMU sample: {}",
            b.stamp
        );
        let p = l.truth().p0_in_world;
        assert!(
            (b.p0_in_world - p).norm() < 0.01,
            "{} vs {p}",
            b.p0_in_world
        );
        let m = l.sim().measurement().map(|m| m.p0_in_world);
        assert_ne!(Some(b.p0_in_world), m, "not the measured state");
        let s = crate::link::estimator::EstimatorMonitor::in_process(cell)
            .try_status()
            .unwrap();
        // 2.05 s at 120 Hz, none lost.
        assert_eq!((s.mocap.poses, s.mocap.frames.dropped), (247, 0));
        assert!(l
            .events()
            .last()
            .unwrap()
            .ends_with("(simulated, in-process)"));
    }

    /// Under `Mocap`, the state-drop fault is a camera outage (the estimate degrades, then is
    /// withdrawn) and the freeze holds the estimate; neither reaches the simulator.
    #[test]
    fn mocap_faults_act_on_the_chain() {
        let (_, mut l) = link(StatePath::Mocap);
        assert!(l.inject(FaultKind::StateDrop));
        l.advance_to(0.05);
        let mut b = BaseState::default();
        assert!(l.latest(&mut b) && b.degraded, "IMU only");
        l.advance_to(0.5);
        assert!(!l.latest(&mut b), "withdrawn after the mocap timeout");
        let (_, mut f) = link(StatePath::Mocap);
        f.advance_to(0.01);
        assert!(f.inject(FaultKind::StateFreeze));
        let mut x = BaseState::default();
        f.latest(&mut x);
        f.advance_to(0.1);
        let mut y = BaseState::default();
        f.latest(&mut y);
        assert_eq!(x, y);
    }

    /// Issue 27: a tk3 board that hears no velocity command for its watchdog's timeout falls
    /// back to its slowest speed and keeps spinning; it never stops a motor by itself. Before
    /// the timeout the last command holds.
    #[test]
    fn vtol_watchdog_falls_back_to_the_slowest_speed_and_keeps_spinning() {
        let (v, mut l) = link(StatePath::Sim);
        let r = v.rotors.count();
        let hover = v
            .rotors
            .speed_for_thrust(v.total_mass() * crate::vehicle::GRAVITY / r as f64);
        let mut cmd = ActuatorCommand {
            armed: true,
            ..ActuatorCommand::default()
        };
        cmd.rotor_speed[..r].iter_mut().for_each(|w| *w = hover);
        let dt = 0.002;
        let mut t = 0.0;
        let mut fly_until = |l: &mut SimLink, until: f64, cmd: &ActuatorCommand| {
            while t < until - 1e-9 {
                l.send(cmd);
                t += dt;
                l.advance_to(t);
            }
        };
        fly_until(&mut l, 0.3, &cmd);
        assert!(l.inject(FaultKind::VtolLinkLoss));
        // The station, having lost the line, cuts: the board hears none of it.
        let cut = ActuatorCommand::default();
        fly_until(&mut l, 0.3 + VTOL_WATCHDOG - 0.05, &cut);
        for w in &l.truth().rotor_speed {
            assert!((w - hover).abs() < 1e-4 * hover, "held: {w} for {hover}");
        }
        fly_until(&mut l, 0.3 + VTOL_WATCHDOG + 0.5, &cut);
        for w in &l.truth().rotor_speed {
            // 25 rotor time constants after the fallback: at the slowest speed, not stopped.
            assert!(
                (w - VTOL_SLOWEST_SPEED).abs() < 1e-3,
                "{w} rad/s, slowest {VTOL_SLOWEST_SPEED}"
            );
        }
        assert!((VTOL_SLOWEST_SPEED / std::f64::consts::TAU - 15.259).abs() < 1e-3);
    }

    /// The seam's ground truth is the simulator's, joint by joint.
    #[test]
    fn ground_truth_is_filled_from_the_simulator() {
        let (v, mut l) = link(StatePath::Sim);
        l.advance_to(0.3);
        let full = l.sim().truth().clone();
        let g = *Plant::truth(&mut l).expect("simulated");
        assert_eq!(g.links, v.link_count());
        assert_eq!(g.p0_in_world, full.p0_in_world);
        assert_eq!(g.world_from_body, full.world_from_body);
        assert_eq!(&g.theta[..2], &full.theta[..]);
        assert_eq!(&g.link_ends[..2], &full.link_ends[..]);
    }
}
