use super::*;
use crate::flatness::{Plan, PlanParams, Pose, Trajectory};
use crate::link::sim::SimLink;
use crate::link::{Link, StateSource};
use crate::sim::{ModelKind, Sim, SimConfig};

const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
const GAINS: &str = include_str!("../../assets/gains/paper.toml");
const C: &str = include_str!("../../assets/trajectories/c.toml");

struct Rig {
    flight: Flight,
    link: SimLink,
    cmd: ActuatorCommand,
    meas: LinkMeasurement,
    base: BaseState,
    sample: Sample,
    tick: u64,
}

impl Rig {
    fn new(model: ModelKind) -> Self {
        let v = Vehicle::from_toml(PAPER).unwrap();
        let g = Gains::from_toml(GAINS, &v).unwrap();
        let task = Trajectory::from_toml(C, &v)
            .unwrap()
            .with_duration(6.0)
            .unwrap();
        let plan = Plan::flight(&v, task, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap();
        let sim = Sim::new(
            &v,
            SimConfig {
                model,
                ..Default::default()
            },
        );
        let link = SimLink::new(&v, sim);
        let flight = Flight::new(v, g, plan, FlightConfig::default()).unwrap();
        Self {
            flight,
            link,
            cmd: ActuatorCommand::default(),
            meas: LinkMeasurement::default(),
            base: BaseState::default(),
            sample: Sample::empty(),
            tick: 0,
        }
    }

    fn t(&self) -> f64 {
        self.tick as f64 / 500.0
    }

    /// Runs ticks until `until` [s].
    fn run(&mut self, until: f64) {
        while self.t() < until - 1e-9 {
            let t = self.t();
            self.link.advance_to(t);
            let l = self.link.receive(&mut self.meas);
            let b = self.link.latest(&mut self.base);
            self.flight.tick(
                t,
                l.then_some(&self.meas),
                b.then_some(&self.base),
                LinkStatus::OK,
                &mut self.cmd,
                &mut self.sample,
            );
            self.link.send(&self.cmd);
            self.tick += 1;
        }
    }

    fn command(&mut self, c: OperatorCommand) {
        let t = self.t();
        self.flight.command(c, t);
    }
}

#[test]
fn an_operator_flight_arm_takeoff_task_stop_land() {
    let mut r = Rig::new(ModelKind::Ideal);
    let z_ground = r.link.truth().p0_in_world.z;
    r.command(OperatorCommand::Arm);
    r.run(3.0);
    assert_eq!(r.flight.phase(), Phase::Armed);
    assert!(
        (r.link.truth().p0_in_world.z - z_ground).abs() < 1e-3,
        "stays on the ground"
    );
    r.command(OperatorCommand::TakeOff);
    r.run(25.0);
    // Holding at the task's start until StartTask.
    assert_eq!(r.flight.phase(), Phase::Plan(SegmentKind::Unfold));
    let p = r.link.truth().p0_in_world;
    assert!(
        (p.x - 0.0).abs() < 2e-3 && (p.z + 1.0).abs() < 2e-3,
        "{p:?}"
    );
    r.command(OperatorCommand::StartTask);
    r.run(30.0);
    assert_eq!(r.flight.phase(), Phase::Plan(SegmentKind::Task));
    // Stop mid-oscillation: no jump in the command, a C⁴ return, then hover.
    let before = r.sample;
    r.command(OperatorCommand::Stop);
    r.run(30.004);
    assert_eq!(r.flight.phase(), Phase::Stopping);
    assert!(
        (r.sample.u_t - before.u_t).abs() < 0.2,
        "u_t {} → {}",
        before.u_t,
        r.sample.u_t
    );
    assert!((r.sample.u_r[1] - before.u_r[1]).abs() < 0.05);
    r.run(40.0);
    assert_eq!(
        r.flight.phase(),
        Phase::Plan(SegmentKind::Hover),
        "holds before folding"
    );
    let t = r.link.truth();
    assert!((t.p0_in_world.x).abs() < 3e-3 && (t.p0_in_world.z + 1.0).abs() < 3e-3);
    assert!(
        t.v0_in_world.norm() < 1e-2,
        "{:?} {:?} plan_t {}",
        t.v0_in_world,
        t.dtheta,
        r.flight.plan_time()
    );
    r.command(OperatorCommand::Land);
    r.run(70.0);
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r.flight.failsafe().is_none());
    assert!((r.link.truth().p0_in_world.z - z_ground).abs() < 5e-3);
}

#[test]
fn land_while_holding_before_the_task_folds_and_lands() {
    let mut r = Rig::new(ModelKind::Ideal);
    r.command(OperatorCommand::Arm);
    r.run(1.5);
    r.command(OperatorCommand::TakeOff);
    r.run(20.0);
    r.command(OperatorCommand::Land);
    r.run(45.0);
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r.flight.failsafe().is_none());
}

#[test]
fn nan_in_the_state_cuts() {
    let mut r = Rig::new(ModelKind::Ideal);
    r.command(OperatorCommand::Fly);
    r.run(5.0);
    let t = r.t();
    let mut bad = r.base;
    bad.stamp = t;
    bad.p0_in_world.x = f64::NAN;
    r.flight.tick(
        t,
        Some(&r.meas),
        Some(&bad),
        LinkStatus::OK,
        &mut r.cmd,
        &mut r.sample,
    );
    assert_eq!(r.flight.phase(), Phase::Cut);
    assert!(!r.cmd.armed);
    assert_eq!(
        r.flight.failsafe().unwrap().reason,
        FailsafeReason::NotANumber
    );
    assert!(r.cmd.rotor_speed.iter().all(|w| *w == 0.0));
}

#[test]
fn geofence_breach_stops_the_task_and_lands() {
    let mut r = Rig::new(ModelKind::Ideal);
    // Preset (c) sways ±0.5 m in x: a fence at x = −0.3 m is crossed during the task.
    let mut config = *r.flight.config();
    config.geofence = Some(Geofence {
        min: [-0.3, -3.0, -3.0],
        max: [3.0, 3.0, 0.1],
    });
    let v = r.flight.vehicle().clone();
    let g = Gains::from_toml(GAINS, &v).unwrap();
    r.flight = Flight::new(v, g, r.flight.plan().clone(), config).unwrap();
    r.command(OperatorCommand::Fly);
    r.run(80.0);
    let f = r.flight.failsafe().expect("a breach");
    assert_eq!(f.reason, FailsafeReason::Geofence);
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r
        .link
        .sim()
        .events()
        .all(|e| !matches!(e, crate::sim::SimEvent::Crash { .. })));
}

#[test]
fn dropping_the_operator_handle_lands_and_disarms() {
    use super::runner::{Clock, LoopHandle, RunSpec};
    let r = Rig::new(ModelKind::Ideal);
    let (tx, rx) = crossbeam_channel::bounded(100_000);
    let spec = RunSpec {
        clock: Clock::Virtual,
        max_time: 300.0,
        faults: Vec::new(),
        autostart: false,
    };
    let handle = LoopHandle::start(r.flight, r.link, spec, tx).unwrap();
    assert!(handle.send(OperatorCommand::Arm));
    // Wait until it is armed, then take off; a manual flight then holds before the task.
    let mut last = Sample::empty();
    while last.phase != Phase::Armed {
        last = rx.recv().unwrap();
    }
    assert!(handle.send(OperatorCommand::TakeOff));
    while last.phase != Phase::Plan(SegmentKind::Unfold) {
        last = rx.recv().unwrap();
    }
    // The operator's side goes away (as when its thread panics and unwinds).
    drop(handle);
    let mut phases = Vec::new();
    while let Ok(s) = rx.try_recv() {
        if phases.last() != Some(&s.phase) {
            phases.push(s.phase);
        }
        last = s;
    }
    assert_eq!(last.phase, Phase::Disarmed, "{phases:?}");
    assert!(
        phases.contains(&Phase::Plan(SegmentKind::Land)),
        "{phases:?}"
    );
    assert!(last.failsafe.is_none());
}
