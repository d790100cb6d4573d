//! The flight's tests: whole flights of a simulated vehicle, its failsafes, alarms, leads and
//! monitors.

use super::divergence;
use super::{
    CommandEcho, FailsafeReason, Flight, FlightConfig, Geofence, LagCompensation, LinkStatus,
    OperatorCommand, Phase, Sample,
};
use crate::flatness::{FeedForwardMode, Plan, PlanParams, Pose, SegmentKind, Trajectory};
use crate::link::sim::SimLink;
use crate::link::{ActuatorCommand, BaseState, Link, LinkMeasurement, StateSource};
use crate::sim::{ModelKind, Sim, SimConfig};
use crate::vehicle::{Gains, Vehicle};
use nalgebra::Vector3;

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
    /// What the links say, every tick.
    status: LinkStatus,
}

impl Rig {
    fn new(model: ModelKind) -> Self {
        Self::configured(model, FlightConfig::default())
    }

    /// The paper's vehicle with Table I's gains flying 6 s of (c) on `model` under `config`.
    fn configured(model: ModelKind, config: FlightConfig) -> Self {
        let v = Vehicle::from_toml(PAPER).unwrap();
        let g = Gains::from_toml(GAINS, &v).unwrap();
        let task = Trajectory::from_toml(C, &v)
            .unwrap()
            .with_duration(6.0)
            .unwrap();
        Self::with(v, g, task, model, 1, config)
    }

    /// A flight of `task` with `gains` on `model` (`seed`) under `config`.
    fn with(
        v: Vehicle,
        g: Gains,
        task: Trajectory,
        model: ModelKind,
        seed: u64,
        config: FlightConfig,
    ) -> Self {
        let plan = Plan::flight(&v, task, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap();
        Self::with_plan(v, g, plan, model, seed, config)
    }

    /// A flight of `plan` with `gains` on `model` (`seed`) under `config`.
    fn with_plan(
        v: Vehicle,
        g: Gains,
        plan: Plan,
        model: ModelKind,
        seed: u64,
        config: FlightConfig,
    ) -> Self {
        let sim = Sim::new(&v, SimConfig::seeded(model, seed));
        let link = SimLink::new(&v, sim);
        let flight = Flight::new(v, g, plan, config).unwrap();
        Self {
            flight,
            link,
            cmd: ActuatorCommand::default(),
            meas: LinkMeasurement::default(),
            base: BaseState::default(),
            sample: Sample::empty(),
            tick: 0,
            status: LinkStatus::OK,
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
                self.status,
                &mut self.cmd,
                &mut self.sample,
            );
            self.link.send(&self.cmd);
            self.tick += 1;
        }
    }

    /// Arms, takes off and holds at the task's start pose until `until` [s].
    fn hold_in_hover(&mut self, until: f64) {
        self.command(OperatorCommand::Arm);
        self.run(1.5);
        self.command(OperatorCommand::TakeOff);
        self.run(until);
        assert_eq!(
            self.flight.phase(),
            Phase::Plan(SegmentKind::Unfold),
            "holding"
        );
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

/// The hover a goto flight of the paper's vehicle starts from: P0 at (0, −1) m, the arm down.
fn hover_start() -> Pose {
    Pose {
        x0: 0.0,
        z0: -1.0,
        q: vec![0.0, 0.0],
    }
}

/// A goto flight of `v`: from the ground, one transfer of `duration` [s] from
/// [`hover_start`] to `to`, a 2 s hold, fold, land.
fn one_transfer(v: &Vehicle, to: Pose, duration: f64) -> Plan {
    Plan::transfers(
        v,
        &Pose::rest(v, 0.0),
        &hover_start(),
        &[(to, duration)],
        2.0,
        &PlanParams::default(),
    )
    .unwrap()
}

#[test]
fn land_during_a_transfer_lands_along_the_plan() {
    // A manual goto flight: take off, start the transfers, Land while one moves. It finishes
    // its rest-to-rest transfer, then folds and lands, as Land in the hover does; it used to be
    // ignored, and the manual clock then held in the hover for good.
    let v = Vehicle::from_toml(PAPER).unwrap();
    let g = Gains::from_toml(GAINS, &v).unwrap();
    let to = Pose {
        x0: 0.3,
        ..hover_start()
    };
    let plan = one_transfer(&v, to, 3.0);
    let transfer_at = plan.task_start();
    let mut r = Rig::with_plan(v, g, plan, ModelKind::Ideal, 1, FlightConfig::default());
    r.command(OperatorCommand::Arm);
    r.run(1.5);
    r.command(OperatorCommand::TakeOff);
    r.run(1.5 + transfer_at + 1.0);
    r.command(OperatorCommand::StartTask);
    r.run(r.t() + 1.0);
    assert_eq!(r.flight.phase(), Phase::Plan(SegmentKind::Transfer));
    r.command(OperatorCommand::Land);
    r.run(r.t() + 40.0);
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r.flight.failsafe().is_none());
}

#[test]
fn a_nominal_that_fails_between_the_checked_samples_falls_back_and_flies_on() {
    // The paper's vehicle with its arm attached 6 cm below P0 and a transfer planned too fast
    // for the offset (1.0 s, where 1.28 s is the shortest whose pitch converges at every
    // instant): the nominal fails at ticks of the transfer. Those ticks fly the protocentric
    // nominal of the same flat outputs, and the flight goes on to land. It used to cut: a fall.
    let mut v = Vehicle::from_toml(PAPER).unwrap();
    v.arms[0].attachment = [0.0, 0.06];
    let g = Gains::from_toml(GAINS, &v).unwrap();
    let to = Pose {
        x0: -0.048,
        z0: -1.049,
        q: vec![0.349, 1.5],
    };
    let plan = one_transfer(&v, to, 1.0);
    let end = plan.duration();
    let mut r = Rig::with_plan(v, g, plan, ModelKind::Ideal, 1, FlightConfig::default());
    r.command(OperatorCommand::Fly);
    r.run(end + 10.0);
    assert!(r.flight.failsafe().is_none(), "{:?}", r.flight.failsafe());
    // About a fifth of the 1 s transfer's 500 ticks (797 of 4000 instants fail offline).
    let n = r.flight.nominal_fallbacks();
    assert!((20..=200).contains(&n), "{n} ticks fell back");
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    let events: Vec<_> = r.link.sim().events().collect();
    assert!(
        !events.iter().any(|e| matches!(
            e,
            crate::sim::SimEvent::HardLanding { .. }
                | crate::sim::SimEvent::Crash { .. }
                | crate::sim::SimEvent::ArmStrike { .. }
        )),
        "{events:?}"
    );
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
        schedule: Vec::new(),
        unread: false,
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

/// Table I's gains with K^D_R0 = `k_r0_d` and K^P_R0 = `k_r0_p` [N m s/rad, N m/rad].
fn attitude_gains(v: &Vehicle, k_r0_p: f64, k_r0_d: f64) -> Gains {
    let mut g = Gains::from_toml(GAINS, v).unwrap();
    g.vtol.k_r0_p = [k_r0_p; 3];
    g.vtol.k_r0_d = [k_r0_d; 3];
    g
}

/// Flies the paper vehicle on the ideal model in hover with stable gains (K^D_R0 = 0.8), then
/// at 30 s sends K^P_R0 = 3, K^D_R0 = 0.05 through the loop's gain command, which makes the
/// pitch–x mode grow. Runs until `until` [s] or a failsafe.
fn unstable_gain_change(revert: bool, until: f64) -> Rig {
    let v = Vehicle::from_toml(PAPER).unwrap();
    let stable = attitude_gains(&v, 3.0, 0.8);
    let task = Trajectory::from_toml(C, &v).unwrap();
    let config = FlightConfig {
        revert_on_divergence: revert,
        ..FlightConfig::default()
    };
    let mut r = Rig::with(v.clone(), stable, task, ModelKind::Ideal, 1, config);
    r.hold_in_hover(30.0);
    r.command(OperatorCommand::Gains(Box::new(attitude_gains(
        &v, 3.0, 0.05,
    ))));
    while r.t() < until && r.flight.failsafe().is_none() {
        r.run(r.t() + 0.1);
    }
    r
}

#[test]
fn an_unstable_gain_change_alarms_before_the_tilt_failsafe_and_the_revert_saves_the_flight() {
    use divergence::{AlarmAction, Finding};
    // The closed-loop analysis calls the injected set unstable and the armed one stable: the
    // pitch–x mode at 1.24 Hz grows e^{Re s / f} ≈ 2.5× per period (the alarm measures ~150 %).
    {
        use crate::analysis::{analyse, LoopConfig, OperatingPoint};
        let v = Vehicle::from_toml(PAPER).unwrap();
        let op = OperatingPoint::hover(&v, -1.0, &[0.0, 0.0], FeedForwardMode::Dynamic).unwrap();
        let cfg = LoopConfig::ideal(500.0, 250.0);
        let bad = analyse(&v, &attitude_gains(&v, 3.0, 0.05), &cfg, &op).unwrap();
        let good = analyse(&v, &attitude_gains(&v, 3.0, 0.8), &cfg, &op).unwrap();
        assert!(!bad.stable && good.stable);
        let m = bad.dominant().unwrap();
        let growth = (m.s_re / m.frequency_hz).exp() - 1.0;
        assert!(
            m.name.contains("pitch") && growth > 1.0,
            "{} {growth}",
            m.name
        );
    }
    // Alarm only: the oscillation grows until the tilt failsafe cuts the motors.
    let off = unstable_gain_change(false, 120.0);
    let tilt = off
        .flight
        .failsafe()
        .expect("the unstable gains end in a failsafe");
    assert_eq!(tilt.reason, FailsafeReason::Tilt);
    let first = off.flight.alarms()[0];
    assert_eq!(first.action, AlarmAction::RevertOff);
    let Finding::Oscillation {
        channel,
        growth_per_period,
        frequency_hz,
        amplitude,
    } = first.finding
    else {
        panic!("{first:?}")
    };
    eprintln!(
        "alarm at {:.2} s, tilt failsafe at {:.2} s: {}",
        first.t,
        tilt.t,
        first.detail()
    );
    assert_eq!(channel, divergence::Channel::Pitch);
    assert!(growth_per_period > divergence::MIN_GROWTH_PER_PERIOD);
    // The coupled pitch–x mode, near 1 Hz (issue 13), well under the tilt limit.
    assert!((0.7..1.8).contains(&frequency_hz), "{frequency_hz} Hz");
    assert!(amplitude < 0.25 * off.flight.config().max_tilt);
    assert!(tilt.t - first.t >= 2.0, "lead {:.2} s", tilt.t - first.t);

    // With the revert: the same alarm, the gains go back to the set that flew calm, and the
    // flight lands with no failsafe.
    let mut on = unstable_gain_change(true, first.t + 20.0);
    assert!(on.flight.failsafe().is_none());
    let alarm = on.flight.alarms()[0];
    assert_eq!(alarm.action, AlarmAction::RevertedGains);
    assert!(
        (alarm.t - first.t).abs() < 1e-9,
        "the flights agree until the alarm"
    );
    assert_eq!(on.flight.gains().vtol.k_r0_d, [0.8; 3]);
    assert!(
        on.sample.theta0.abs() < 0.01,
        "calm again: {} rad",
        on.sample.theta0
    );
    on.command(OperatorCommand::Land);
    let end = on.t() + 60.0;
    while on.t() < end && on.flight.phase() != Phase::Disarmed {
        on.run(on.t() + 0.1);
    }
    assert_eq!(on.flight.phase(), Phase::Disarmed);
    assert!(on.flight.failsafe().is_none());
    assert_eq!(on.flight.alarms().len(), 1, "{:?}", on.flight.alarms());
}

#[test]
fn stable_gains_on_the_realistic_model_raise_no_alarm() {
    const B: &str = include_str!("../../assets/trajectories/b.toml");
    let v = Vehicle::from_toml(PAPER).unwrap();
    let g = attitude_gains(&v, 3.0, 0.8);
    // 60 s of hover at the task's start pose, then land.
    let task = Trajectory::from_toml(C, &v).unwrap();
    let mut r = Rig::with(
        v.clone(),
        g.clone(),
        task,
        ModelKind::Realistic,
        1,
        FlightConfig::default(),
    );
    r.hold_in_hover(20.0);
    r.run(80.0);
    r.command(OperatorCommand::Land);
    r.run(110.0);
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r.flight.failsafe().is_none());
    assert!(r.flight.alarms().is_empty(), "{:?}", r.flight.alarms());
    // Preset (b), the whole plan.
    let task = Trajectory::from_toml(B, &v).unwrap();
    let mut r = Rig::with(v, g, task, ModelKind::Realistic, 1, FlightConfig::default());
    r.command(OperatorCommand::Fly);
    let end = r.flight.plan().duration() + 10.0;
    while r.t() < end && !(r.t() > 5.0 && r.flight.phase() == Phase::Disarmed) {
        r.run(r.t() + 0.5);
    }
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r.flight.failsafe().is_none());
    assert!(r.flight.alarms().is_empty(), "{:?}", r.flight.alarms());
}

/// The online thrust estimate in hover on the realistic model (seed 2: the plant is 53.6 g
/// heavier than the file): it finds the plant's mass, the feed-forward follows at its bounded
/// rate, and the operator's switch takes the correction back to 0 at the same rate, no jump.
#[test]
fn the_thrust_estimate_finds_the_plants_mass_and_its_switch_ramps() {
    let v = Vehicle::from_toml(PAPER).unwrap();
    let g = Gains::from_toml(GAINS, &v).unwrap();
    let task = Trajectory::from_toml(C, &v).unwrap();
    let mut r = Rig::with(v, g, task, ModelKind::Realistic, 2, FlightConfig::default());
    r.hold_in_hover(20.0);
    let m_true = r.link.sim().total_mass();
    let file = r.flight.vehicle().total_mass();
    assert!((m_true - file - 0.0536).abs() < 5e-4, "seed 2's mismatch");
    let s = r.sample;
    assert!(s.thrust_on);
    assert!(
        (s.thrust_mass - m_true).abs() < 0.005 * m_true && s.thrust_mass_std < 0.005,
        "m̂ = {} ± {} kg, true {m_true} kg",
        s.thrust_mass,
        s.thrust_mass_std
    );
    assert!(
        (s.thrust_correction - (s.thrust_mass / file - 1.0)).abs() < 2e-3,
        "correction {} for m̂/m_file = {}",
        s.thrust_correction,
        s.thrust_mass / file
    );
    // Off in flight: the correction returns to 0 at 10 %/s at most.
    r.command(OperatorCommand::ThrustEstimator(false));
    let mut last = r.sample.thrust_correction;
    let end = r.t() + 1.0;
    while r.t() < end {
        let t = r.t() + 0.002;
        r.run(t);
        let c = r.sample.thrust_correction;
        assert!(
            last - c <= 0.1 * 0.002 + 1e-12 && c <= last + 1e-12,
            "{last} → {c}"
        );
        last = c;
    }
    assert_eq!(r.sample.thrust_correction, 0.0);
    assert!(!r.sample.thrust_on);
    // Still estimated, not applied.
    assert!((r.sample.thrust_mass - m_true).abs() < 0.005 * m_true);
    let echo = CommandEcho::of(&OperatorCommand::ThrustEstimator(false)).unwrap();
    assert_eq!(CommandEcho::parse(&echo.name()), Some(echo));
}

/// The servo lead (`FlightConfig::lag_compensation`): each velocity servo's command gets τ_s φ̈^d
/// at its motor, carried back through the belt. With the belt motor at 0.035 s and the direct
/// one at 0.02 s: motor leads τ1 θ̈1 and τ2 (θ̈1 + θ̈2), so joint 1 leads τ1 θ̈1 and joint 2
/// τ2 (θ̈1 + θ̈2) − τ1 θ̈1 (the belt motor's command is θ̇1 + θ̇2), θ̈^d the relative
/// accelerations of the dynamic references.
#[test]
fn the_servo_lead_is_the_time_constant_times_the_reference_acceleration() {
    let lag = LagCompensation {
        servo: true,
        ..LagCompensation::NONE
    };
    let config = FlightConfig {
        lag_compensation: lag,
        ..FlightConfig::default()
    };
    let mut rig = Rig::configured(ModelKind::Ideal, config);
    let f = &mut rig.flight;
    let tau_s: Vec<f64> = f
        .vehicle
        .arms
        .iter()
        .flat_map(|a| a.links.iter().map(|l| l.actuator.time_constant))
        .collect();
    assert_eq!(tau_s, [0.02, 0.02]);
    f.vehicle.arms[0].links[1].actuator.time_constant = 0.035;
    let (tau1, tau2) = (0.02, 0.035);
    let mut largest: f64 = 0.0;
    for dt in [1.3, 2.2, 4.7] {
        let at = f.phases.clock().task_t0() + dt;
        f.plan.eval(at, &mut f.ws.flat);
        let nominal =
            crate::flatness::from_flat_outputs(&f.vehicle, at, FeedForwardMode::Dynamic, &mut f.ws)
                .unwrap();
        f.reference
            .lead_servos(&nominal, &f.ws.links, &f.config, &f.vehicle);
        let l = &f.ws.links;
        let ddtheta = [l[0].ddq - nominal.ddtheta0, l[1].ddq - l[0].ddq];
        let lead = [
            tau1 * ddtheta[0],
            tau2 * (ddtheta[0] + ddtheta[1]) - tau1 * ddtheta[0],
        ];
        for k in 0..2 {
            let want = lead[k];
            let got = f.reference.joints().velocity_lead[k];
            assert!(
                (got - want).abs() < 1e-12,
                "joint {k} at {at}: {got} vs {want}"
            );
            largest = largest.max(got.abs());
        }
    }
    assert!(
        largest > 0.01,
        "the task accelerates the joints: lead {largest} rad/s"
    );
    // Off, no lead.
    f.config.lag_compensation = LagCompensation::NONE;
    let at = f.phases.clock().task_t0() + 1.3;
    f.plan.eval(at, &mut f.ws.flat);
    let nominal =
        crate::flatness::from_flat_outputs(&f.vehicle, at, FeedForwardMode::Dynamic, &mut f.ws)
            .unwrap();
    f.reference
        .lead_servos(&nominal, &f.ws.links, &f.config, &f.vehicle);
    assert_eq!(f.reference.joints().velocity_lead, [0.0, 0.0]);
}

#[test]
fn lag_compensation_lists_read_back_what_they_print() {
    for text in [
        "none",
        "all",
        "servo",
        "rotor",
        "latency",
        "servo,rotor",
        "rotor,latency",
    ] {
        let c = LagCompensation::parse(text).unwrap();
        assert_eq!(c.to_string(), text);
    }
    assert_eq!(
        LagCompensation::parse(" latency , servo ")
            .unwrap()
            .to_string(),
        "servo,latency"
    );
    assert_eq!(
        LagCompensation::parse("servo,rotor,latency").unwrap(),
        LagCompensation::ALL
    );
    assert!(LagCompensation::parse("servo,").is_err());
    let e = LagCompensation::parse("warp").unwrap_err();
    assert!(
        e.contains("`warp`") && e.contains("servo, rotor, latency"),
        "{e}"
    );
}

/// The rotor lead (`FlightConfig::lag_compensation`): τ_r times the backward difference of two
/// consecutive ticks' feed-forward on the same reference clock, for the thrust's magnitude (its
/// direction kept) and the base torque; none on a reference's first tick, on a held clock, across
/// a jump of more than two ticks, from one clock to another, or after a phase change.
#[test]
fn the_rotor_lead_differentiates_one_reference_only() {
    let lag = LagCompensation {
        rotor: true,
        ..LagCompensation::NONE
    };
    let config = FlightConfig {
        lag_compensation: lag,
        ..FlightConfig::default()
    };
    let mut rig = Rig::configured(ModelKind::Ideal, config);
    let f = &mut rig.flight;
    let tau_r = f.vehicle.rotors.time_constant;
    let ff = |f0: Vector3<f64>, u_r: f64| crate::flatness::FeedForward3d {
        p0_d: Vector3::zeros(),
        dp0_d: Vector3::zeros(),
        f0_d: f0,
        r0_d: nalgebra::Matrix3::identity(),
        omega0_d: Vector3::zeros(),
        u_r_d: u_r * Vector3::y(),
    };
    let dt = 0.002;
    let dir = Vector3::new(0.6, 0.0, -0.8);
    let mut a = ff(15.0 * dir, 0.1);
    f.reference
        .lead_rotors(&mut a, (10.0, true), &f.config, &f.vehicle);
    assert_eq!(a.f0_d, 15.0 * dir, "the first tick leads nothing");
    let mut b = ff(15.2 * dir, 0.12);
    f.reference
        .lead_rotors(&mut b, (10.0 + dt, true), &f.config, &f.vehicle);
    let want = (15.2 + tau_r * 0.2 / dt) * dir;
    assert!((b.f0_d - want).norm() < 1e-9, "{} vs {want}", b.f0_d);
    assert!((b.u_r_d.y - (0.12 + tau_r * 0.02 / dt)).abs() < 1e-12);
    // A held clock: the reference is still.
    let mut c = ff(15.4 * dir, 0.2);
    f.reference
        .lead_rotors(&mut c, (10.0 + dt, true), &f.config, &f.vehicle);
    assert_eq!((c.f0_d, c.u_r_d.y), (15.4 * dir, 0.2));
    // A jump of three ticks, then another clock: no lead.
    let mut d = ff(15.6 * dir, 0.3);
    f.reference
        .lead_rotors(&mut d, (10.0 + 4.0 * dt, true), &f.config, &f.vehicle);
    assert_eq!(d.f0_d, 15.6 * dir);
    let mut e = ff(15.8 * dir, 0.4);
    f.reference
        .lead_rotors(&mut e, (10.0 + 5.0 * dt, false), &f.config, &f.vehicle);
    assert_eq!(e.f0_d, 15.8 * dir);
    // A phase change forgets the last tick.
    f.enter(Phase::Stopping, 10.0);
    let mut g = ff(16.0 * dir, 0.5);
    f.reference
        .lead_rotors(&mut g, (10.0 + 6.0 * dt, false), &f.config, &f.vehicle);
    assert_eq!(g.f0_d, 16.0 * dir);
}

/// Issue 27: a board's stream below 80 % of its rate, raised in flight, lands at once from
/// where the vehicle is (`imu-rate`), down to the ground and disarmed; a motor in emergency cuts
/// at once (`motor-emergency:3`). Neither is raised again by a second alarm.
#[test]
fn a_slow_board_stream_lands_and_a_failing_motor_cuts() {
    use crate::link::{VtolAlarm, WatchedStream};
    let mut r = Rig::new(ModelKind::Ideal);
    r.command(OperatorCommand::Fly);
    r.run(5.0);
    assert!(r.flight.phase().airborne_control(), "{}", r.flight.phase());
    r.status.vtol_alarm = Some(VtolAlarm::Rate {
        stream: WatchedStream::Imu,
        measured: 700.0,
        requested: 1000.0,
    });
    r.run(5.01);
    assert_eq!(r.flight.phase(), Phase::EmergencyLand);
    let f = r.flight.failsafe().unwrap();
    assert_eq!(f.reason.as_str(), "imu-rate");
    assert!((f.t - 5.0).abs() < 0.005, "{}", f.t);
    r.run(40.0);
    assert_eq!(r.flight.phase(), Phase::Disarmed);
    assert!(r
        .link
        .sim()
        .events()
        .all(|e| !matches!(e, crate::sim::SimEvent::Crash { .. })));
    assert_eq!(r.flight.failsafe().unwrap().t, f.t, "fired once");

    let mut r = Rig::new(ModelKind::Ideal);
    r.command(OperatorCommand::Fly);
    r.run(5.0);
    r.status.vtol_alarm = Some(VtolAlarm::MotorEmergency { rotor: 3, id: 3 });
    r.run(5.004);
    assert_eq!(r.flight.phase(), Phase::Cut);
    assert!(!r.cmd.armed);
    assert_eq!(
        r.flight.failsafe().unwrap().reason.as_str(),
        "motor-emergency:3"
    );
    assert_eq!(
        FailsafeReason::from(VtolAlarm::MotorStopped { rotor: 2, id: 4 }).as_str(),
        "motor-stopped:2"
    );
}

/// Issue 29: the monitors are a table asked in a fixed order of priority (docs/safety.md). With
/// every condition failing at once the first decides; clearing each in turn hands the decision
/// to the next, in the documented order.
#[test]
fn the_monitors_decide_in_their_documented_order() {
    use super::failsafe::{Watch, MONITORS};
    use crate::link::VtolAlarm;
    let cfg = FlightConfig::default();
    let mut w = Watch {
        finite: false,
        roll: 2.0 * cfg.max_tilt,
        pitch: 0.0,
        links: LinkStatus {
            vtol_ok: false,
            arm_ok: false,
            vtol_alarm: None,
        },
        fresh: false,
        phase: Phase::Plan(crate::flatness::SegmentKind::Task),
        fired: false,
        inside: false,
        battery: cfg.battery_low - 1.0,
        alarm: Some(VtolAlarm::MotorEmergency { rotor: 2, id: 2 }),
    };
    let decide = |w: &Watch| {
        MONITORS
            .iter()
            .find_map(|m| (m.check)(w, &cfg))
            .map(|r| r.as_str())
    };
    let mut order = Vec::new();
    let clears: [&dyn Fn(&mut Watch); 8] = [
        &|w| w.finite = true,
        &|w| w.roll = 0.0,
        &|w| w.links.vtol_ok = true,
        &|w| w.alarm = None,
        &|w| w.fresh = true,
        &|w| w.links.arm_ok = true,
        &|w| w.inside = true,
        &|w| w.battery = cfg.battery_low + 1.0,
    ];
    for clear in clears {
        order.push(decide(&w).unwrap_or("none"));
        clear(&mut w);
    }
    assert_eq!(decide(&w), None, "all clear");
    assert_eq!(
        order,
        [
            "nan",
            "tilt",
            "vtol-link-lost",
            "motor-emergency:2",
            "state-stale",
            "arm-link-lost",
            "geofence",
            "low-battery"
        ]
    );
    assert_eq!(MONITORS.len(), order.len());
    // The docs' table names each monitor in this order.
    let safety = include_str!("../../docs/safety.md");
    let mut at = 0;
    for m in &MONITORS {
        let found = safety[at..]
            .find(&format!("| {} |", m.watches))
            .unwrap_or_else(|| panic!("docs/safety.md lacks `{}` after byte {at}", m.watches));
        at += found + 1;
    }
}
