//! The simulator allocates nothing per step, and neither does the nominal, counted per thread
//! by a counting global allocator (parallel tests do not disturb each other's tally).

use pam_station::flatness::{evaluate, FeedForwardMode, Plan, Trajectory, Workspace};
use pam_station::sim::{Commands, ModelKind, Sim, SimConfig};
use pam_station::vehicle::Vehicle;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
const DUAL: &str = include_str!("../../assets/vehicles/dual-3dof.toml");

#[test]
fn sim_step_allocates_nothing() {
    // At 1 kHz and at a flight's 500 Hz (the measured state from RK4's dense output).
    let rates = [1000.0, SimConfig::FLIGHT_PHYSICS_RATE];
    for (text, rate) in [PAPER, DUAL]
        .into_iter()
        .flat_map(|t| rates.map(|r| (t, r)))
    {
        for model in [ModelKind::Ideal, ModelKind::Realistic] {
            let v = Vehicle::from_toml(text).unwrap();
            let mut sim = Sim::new(
                &v,
                SimConfig {
                    model,
                    physics_rate: rate,
                    ..Default::default()
                },
            );
            let mut cmd = Commands::idle(&v);
            cmd.rotor_speed.iter_mut().for_each(|w| *w = 600.0);
            cmd.joint.iter_mut().for_each(|j| *j = 0.5);
            sim.step();
            let before = allocations();
            for i in 0..2000 {
                if i % 2 == 0 {
                    cmd.joint[0] = -cmd.joint[0]; // command changes, with ideal velocity jumps
                    sim.set_commands(&cmd);
                }
                sim.step();
                std::hint::black_box(sim.measurement());
            }
            assert_eq!(allocations() - before, 0, "{} {model} {rate} Hz", v.name);
            // Open loop it tumbles, but it ran: the state is finite and stays above ground.
            let t = sim.truth();
            assert!(t.p0_in_world.iter().all(|x| x.is_finite()));
            assert!(t.p0_in_world.z < 0.0, "{} {model}", v.name);
        }
    }
}

/// Also with the arm off P0, where the pitch is a fixed point on long jets (issue 17).
#[test]
fn nominal_allocates_nothing() {
    for text in [PAPER, include_str!("../data/paper-2dof-offset.toml")] {
        let v = Vehicle::from_toml(text).unwrap();
        let t =
            Trajectory::from_toml(include_str!("../../assets/trajectories/c.toml"), &v).unwrap();
        let plan = Plan::task_only(t);
        let mut ws = Workspace::new(&v);
        let before = allocations();
        for i in 0..3000 {
            for mode in FeedForwardMode::ALL {
                std::hint::black_box(evaluate(&v, &plan, i as f64 * 0.013, mode, &mut ws).unwrap());
            }
        }
        assert_eq!(allocations() - before, 0, "{}", v.name);
        assert_eq!(v.is_protocentric(), ws.pitch_solve.iterations == 0);
    }
}

/// The loop's tick allocates nothing, also when the divergence alarm fires and reverts the
/// gains: hover on stable gains, an unstable gain change, the alarm, the revert.
#[test]
fn a_tick_with_a_divergence_alarm_and_its_revert_allocates_nothing() {
    use pam_station::flatness::{PlanParams, Pose};
    use pam_station::flight::{Flight, FlightConfig, LinkStatus, OperatorCommand, Sample};
    use pam_station::link::sim::SimLink;
    use pam_station::link::{ActuatorCommand, BaseState, Link, LinkMeasurement, StateSource};
    use pam_station::vehicle::Gains;
    let v = Vehicle::from_toml(PAPER).unwrap();
    let mut stable = Gains::from_toml(include_str!("../../assets/gains/paper.toml"), &v).unwrap();
    stable.vtol.k_r0_d = [0.8; 3];
    let mut unstable = stable.clone();
    unstable.vtol.k_r0_d = [0.05; 3];
    let task = Trajectory::from_toml(include_str!("../../assets/trajectories/c.toml"), &v).unwrap();
    let plan = Plan::flight(&v, task, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap();
    let mut link = SimLink::new(&v, Sim::new(&v, SimConfig::seeded(ModelKind::Ideal, 1)));
    let mut flight = Flight::new(v, stable, plan, FlightConfig::default()).unwrap();
    let (mut cmd, mut meas, mut base) = (
        ActuatorCommand::default(),
        LinkMeasurement::default(),
        BaseState::default(),
    );
    let mut sample = Sample::empty();
    let mut unstable = Some(Box::new(unstable));
    let mut during = 0;
    for k in 0..40_000u64 {
        let t = k as f64 / 500.0;
        let before = allocations();
        match k {
            0 => flight.command(OperatorCommand::Arm, t),
            750 => flight.command(OperatorCommand::TakeOff, t),
            15_000 => {
                if let Some(g) = unstable.take() {
                    flight.command(OperatorCommand::Gains(g), t)
                }
            }
            _ => {}
        }
        link.advance_to(t);
        let l = link.receive(&mut meas);
        let b = link.latest(&mut base);
        flight.tick(
            t,
            l.then_some(&meas),
            b.then_some(&base),
            LinkStatus::OK,
            &mut cmd,
            &mut sample,
        );
        link.send(&cmd);
        if k > 0 {
            during += allocations() - before;
        }
    }
    let alarm = flight.alarms().first().expect("the alarm fired");
    assert_eq!(
        alarm.action,
        pam_station::flight::AlarmAction::RevertedGains
    );
    assert!(flight.failsafe().is_none());
    assert_eq!(during, 0);
}
