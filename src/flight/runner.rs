//! The real-time thread: the same loop under a virtual clock (lock-step with the simulator, as
//! fast as the CPU allows) or the wall clock (absolute deadlines).
//!
//! The loop talks to the vehicle only through [`Link`] and [`StateSource`]; operator commands
//! come in and telemetry goes out through crossbeam channels. The telemetry queue is bounded and
//! never blocks: a full queue drops the sample and counts it.

use super::stats::{Histogram, Running};
use super::{Alarm, FailsafeEvent, Flight, OperatorCommand, Phase, Sample};
use crate::flatness::SegmentKind;
use crate::link::{ActuatorCommand, BaseState, LinkMeasurement, Plant};
use crate::vehicle::{MAX_ARMS, MAX_LINKS, MAX_ROTORS};
use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Rounding slack between the loop's clock and a link's [s].
const CLOCK_SLACK: f64 = 1e-9;

/// Which clock drives the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Lock-step with the simulator, as fast as the CPU allows (tests, `compare`).
    Virtual,
    /// Real time with absolute deadlines (the GUI, `fly --clock wall`).
    Wall,
}

pub use crate::link::FaultKind;

/// How to run.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub clock: Clock,
    /// Stop after this much time whatever happens [s].
    pub max_time: f64,
    pub faults: Vec<(f64, FaultKind)>,
    /// Fly the plan as soon as the loop starts.
    pub autostart: bool,
    /// Operator commands given at ticks (a replay's): each at the start of its tick, before
    /// the operator's queue. With a schedule the loop does not start the plan itself.
    pub schedule: Vec<(u64, OperatorCommand)>,
    /// Nobody reads the telemetry (the receiver is gone: a headless flight): the loop fills no
    /// sample and sends none. The report is the same either way.
    pub unread: bool,
}

/// Tracking errors against ground truth over the task's steady oscillation (CONVENTIONS §3).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tracking {
    /// End-effector position error in the x–z plane [m], per arm.
    pub ee: Vec<Running>,
    /// P0 position error in the x–z plane [m].
    pub com: Running,
    /// Mean absolute relative-joint-angle error [rad].
    pub joint: Running,
}

/// What a run reports (the fields of `fly --json`).
#[derive(Debug, Clone)]
pub struct RunReport {
    pub ticks: u64,
    pub period_error: Histogram,
    pub compute: Histogram,
    pub overruns: u64,
    /// Allocations by the real-time thread after start-up; `None` when the counting allocator is
    /// not installed.
    pub allocations: Option<u64>,
    pub telemetry_sent: u64,
    pub telemetry_dropped: u64,
    pub failsafe: Option<FailsafeEvent>,
    /// The divergence alarms raised, in order (`docs/safety.md`).
    pub alarms: Vec<Alarm>,
    pub tracking: Tracking,
    pub end_phase: Phase,
    /// Whether SCHED_FIFO and memory locking were granted (wall clock only).
    pub realtime: String,
    /// Flight time [s].
    pub duration: f64,
    /// Simulator events (touchdowns, strikes…), as text.
    pub events: Vec<String>,
    /// The links' health at the end: frames and errors.
    pub vtol_health: crate::link::LinkHealth,
    pub arm_health: crate::link::LinkHealth,
    /// What the loop flew with at the start (`FlightConfig`): the online thrust estimate's
    /// correction, and the lag compensation (the operator may switch the estimate in flight;
    /// the record has each switch).
    pub thrust_estimator: bool,
    pub lag_compensation: super::LagCompensation,
    /// What the tracking errors were measured against: `truth` (a simulator's, or the HIL's
    /// side channel), or `estimate`, the station's own state where no truth exists (a real rig:
    /// the figure its operator has).
    pub error_source: &'static str,
    /// What a hardware link measured of its board and bus, at the end (none in simulation).
    pub link: Option<crate::link::LinkCounts>,
}

/// Starts the loop on its own thread. The returned handle joins it.
pub fn spawn<P: Plant + 'static>(
    flight: Flight,
    link: P,
    spec: RunSpec,
    commands: Receiver<OperatorCommand>,
    kill: Arc<AtomicBool>,
    telemetry: Sender<Sample>,
) -> std::io::Result<std::thread::JoinHandle<RunReport>> {
    std::thread::Builder::new()
        .name("pam-rt".into())
        .spawn(move || run(flight, link, spec, commands, &kill, telemetry))
}

/// The operator's side of a running loop, which nothing can block: commands go through a
/// bounded queue without waiting, and the kill switch is a flag the loop reads at every tick,
/// so a kill arrives within one period even when the queue is full.
#[derive(Debug, Clone)]
pub struct LoopControl {
    commands: Sender<OperatorCommand>,
    kill: Arc<AtomicBool>,
}

impl LoopControl {
    /// Sends a command; false if the loop has ended or its queue is full.
    pub fn send(&self, cmd: OperatorCommand) -> bool {
        self.commands.try_send(cmd).is_ok()
    }

    /// Cuts the motors at the loop's next tick (the kill failsafe); never waits.
    pub fn kill(&self) {
        self.kill.store(true, Ordering::Relaxed);
    }
}

/// The operator's handle on a running loop. Dropping it, also while the owner's thread unwinds
/// from a panic, closes the command channel, so the loop lands and disarms, and waits for it
/// for up to [`SHUTDOWN_WAIT`].
pub struct LoopHandle {
    commands: Option<Sender<OperatorCommand>>,
    kill: Arc<AtomicBool>,
    join: Option<std::thread::JoinHandle<RunReport>>,
}

/// How long a dropped [`LoopHandle`] waits for the loop to land and disarm.
pub const SHUTDOWN_WAIT: Duration = Duration::from_secs(10);

impl LoopHandle {
    /// Spawns the loop with a command channel of its own.
    pub fn start<P: Plant + 'static>(
        flight: Flight,
        link: P,
        spec: RunSpec,
        telemetry: Sender<Sample>,
    ) -> std::io::Result<Self> {
        let (tx, rx) = crossbeam_channel::bounded(64);
        let kill = Arc::new(AtomicBool::new(false));
        let join = spawn(flight, link, spec, rx, kill.clone(), telemetry)?;
        Ok(Self {
            commands: Some(tx),
            kill,
            join: Some(join),
        })
    }

    /// Splits the handle into the operator's control, which never blocks, and the loop's
    /// thread, for a supervisor to join. Dropping the control tells the loop its operator is
    /// gone (it lands); nothing waits for the thread.
    pub fn into_parts(mut self) -> Option<(LoopControl, std::thread::JoinHandle<RunReport>)> {
        let commands = self.commands.take()?;
        let join = self.join.take()?;
        let control = LoopControl {
            commands,
            kill: self.kill.clone(),
        };
        Some((control, join))
    }

    /// Sends a command; false if the loop has ended or its queue is full.
    pub fn send(&self, cmd: OperatorCommand) -> bool {
        self.commands
            .as_ref()
            .is_some_and(|c| c.try_send(cmd).is_ok())
    }

    pub fn is_finished(&self) -> bool {
        self.join.as_ref().is_none_or(|j| j.is_finished())
    }

    /// Waits for the loop to end and returns its report; `None` if it panicked outside the
    /// tick's own guard.
    pub fn finish(mut self) -> Option<RunReport> {
        self.join.take().and_then(|j| j.join().ok())
    }
}

impl Drop for LoopHandle {
    fn drop(&mut self) {
        // Closing the channel tells the loop the operator is gone: it lands.
        self.commands.take();
        if let Some(j) = self.join.take() {
            let deadline = Instant::now() + SHUTDOWN_WAIT;
            while !j.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(10));
            }
            if j.is_finished() {
                let _ = j.join();
            }
        }
    }
}

/// Asks for SCHED_FIFO and locked memory; says what was granted.
fn request_realtime() -> String {
    #[cfg(target_os = "linux")]
    {
        use crate::link::realtime::{make_current_realtime, LOOP_PRIORITY};
        let fifo = match make_current_realtime(LOOP_PRIORITY) {
            Ok(()) => format!("SCHED_FIFO {LOOP_PRIORITY}"),
            Err(e) => e,
        };
        // SAFETY: a plain syscall with valid flags.
        let lock = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        let lock = if lock == 0 {
            "memory locked".to_string()
        } else {
            format!("mlockall refused ({})", std::io::Error::last_os_error())
        };
        format!("{fifo}, {lock}")
    }
    #[cfg(not(target_os = "linux"))]
    {
        "no real-time scheduling on this platform".to_string()
    }
}

/// The loop itself.
pub fn run<P: Plant>(
    mut flight: Flight,
    mut link: P,
    spec: RunSpec,
    commands: Receiver<OperatorCommand>,
    kill: &AtomicBool,
    telemetry: Sender<Sample>,
) -> RunReport {
    let realtime = match spec.clock {
        Clock::Wall => request_realtime(),
        Clock::Virtual => "virtual clock".to_string(),
    };
    let vehicle = flight.vehicle().clone();
    let period = 1.0 / flight.config().vtol_rate;
    let n_arms = vehicle.arms.len();
    let mut report = RunReport {
        ticks: 0,
        period_error: Histogram::new(),
        compute: Histogram::new(),
        overruns: 0,
        allocations: None,
        telemetry_sent: 0,
        telemetry_dropped: 0,
        failsafe: None,
        alarms: Vec::new(),
        tracking: Tracking {
            ee: vec![Running::default(); n_arms],
            ..Default::default()
        },
        end_phase: Phase::Disarmed,
        realtime,
        duration: 0.0,
        events: Vec::new(),
        vtol_health: Default::default(),
        arm_health: Default::default(),
        thrust_estimator: flight.config().thrust_estimator,
        lag_compensation: flight.config().lag_compensation,
        error_source: "truth",
        link: None,
    };
    // The station's own state as a stand-in truth, for a vehicle that has none (preallocated).
    let mut estimated = crate::link::GroundTruth::new(vehicle.link_count());
    // Attachments of the true geometry, for the desired end effector (CONVENTIONS §3).
    let attachments: Vec<[f64; 2]> = (0..n_arms).map(|i| link.attachment(i)).collect();
    let task_start = flight.plan().task_start();
    let env = flight.plan().task().envelope;
    let (steady_from, steady_to) = if env.ramp > 0.0 {
        (task_start + env.ramp, task_start + env.ramp + env.duration)
    } else {
        (task_start, task_start + env.total())
    };
    let mut faults = spec.faults.clone();
    faults.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut next_fault = 0;
    let mut cmd = ActuatorCommand::default();
    let mut meas = LinkMeasurement::default();
    let mut base = BaseState::default();
    let mut sample = Sample::empty();
    flight.set_sampling(!spec.unread);
    // The schedule, in tick order, each command taken out as it is given (no allocation in
    // the loop: the commands are built before it starts).
    let mut schedule: Vec<(u64, Option<OperatorCommand>)> = spec
        .schedule
        .into_iter()
        .map(|(k, c)| (k, Some(c)))
        .collect();
    schedule.sort_by_key(|(k, _)| *k);
    let mut next_scheduled = 0;
    let mut started = !spec.autostart || !schedule.is_empty();
    let mut operator_gone = false;
    let mut panic_armed = false;
    let mut flew = false;
    let mut alloc_base = 0u64;
    let wall_start = Instant::now();
    let mut tick: u64 = 0;
    loop {
        let t = tick as f64 * period;
        // Pace: virtual time advances the simulator; wall time waits for the deadline.
        let mut period_error = 0.0;
        if spec.clock == Clock::Wall {
            let deadline = wall_start + Duration::from_secs_f64(t);
            sleep_until(deadline);
            period_error = Instant::now()
                .saturating_duration_since(deadline)
                .as_secs_f64()
                * 1e6;
        }
        let t_compute = Instant::now();
        link.advance_to(t);
        while next_fault < faults.len() && faults[next_fault].0 <= t {
            match faults[next_fault].1 {
                FaultKind::Kill => flight.command(OperatorCommand::Kill, t),
                FaultKind::LoopPanic => panic_armed = true,
                other => {
                    let _ = link.inject(other);
                }
            }
            next_fault += 1;
        }
        while next_scheduled < schedule.len() && schedule[next_scheduled].0 <= tick {
            if let Some(c) = schedule[next_scheduled].1.take() {
                flight.command(c, t);
            }
            next_scheduled += 1;
        }
        // The kill switch first: it needs no queue, so nothing can hold it up.
        if kill.swap(false, Ordering::Relaxed) {
            flight.command(OperatorCommand::Kill, t);
        }
        loop {
            match commands.try_recv() {
                Ok(c) => flight.command(c, t),
                Err(crossbeam_channel::TryRecvError::Empty) => break,
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    // The operator's side is gone (its thread ended or panicked): land.
                    if !operator_gone {
                        operator_gone = true;
                        flight.command(OperatorCommand::Land, t);
                    }
                    break;
                }
            }
        }
        if !started {
            flight.command(OperatorCommand::Fly, t);
            started = true;
        }
        let have_link = link.receive(&mut meas);
        let have_state = link.latest(&mut base);
        // A link is lost after `link_timeout` without a frame. The link's clock (the
        // simulator's, summed step by step; a serial link's) and the loop's differ by rounding,
        // so a frame exactly one timeout old is not lost on the last bit's say.
        let timeout = flight.config().link_timeout + CLOCK_SLACK;
        let status = super::LinkStatus {
            vtol_ok: {
                let h = link.vtol_health();
                !h.lost && t - h.last_rx <= timeout
            },
            arm_ok: {
                let h = link.arm_health();
                !h.lost && t - h.last_rx <= timeout
            },
            vtol_alarm: link.vtol_alarm(),
        };
        // A panic in the flight code must not leave the motors running: cut them.
        let ticked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            if std::mem::take(&mut panic_armed) {
                panic!("injected fault: loop-panic");
            }
            flight.tick(
                t,
                have_link.then_some(&meas),
                have_state.then_some(&base),
                status,
                &mut cmd,
                &mut sample,
            )
        }));
        if ticked.is_err() {
            flight.panicked(t);
            cmd.armed = false;
            cmd.rotor_speed = [0.0; MAX_ROTORS];
            cmd.motor = [0.0; MAX_LINKS];
        }
        link.send(&cmd);

        // Ground-truth tracking over the steady oscillation.
        sample.tracked = false;
        if let Phase::Plan(SegmentKind::Task) = flight.phase() {
            let tau = flight.plan_time();
            if tau >= steady_from - 1e-9 && tau <= steady_to + 1e-9 {
                if link.truth().is_none() {
                    estimate_as_truth(&vehicle, &attachments, flight.state(), &mut estimated);
                    report.error_source = "estimate";
                }
                let truth = match link.truth() {
                    Some(t) => Some(t),
                    None => Some(&estimated),
                };
                if let (Some((nom, ws)), Some(truth)) = (flight.nominal(), truth) {
                    let e =
                        accumulate(&vehicle, &attachments, nom, ws, truth, &mut report.tracking);
                    sample.tracked = true;
                    sample.ee_error = e.0;
                    sample.com_error = e.1;
                    sample.joint_error = e.2;
                }
            }
        }
        if !spec.unread {
            // Ground truth and the links' health, for the telemetry.
            let n = vehicle.link_count();
            match link.truth() {
                Some(truth) => {
                    let p = truth.p0_in_world;
                    sample.true_p0 = [p.x, p.y, p.z];
                    sample.true_theta0 = truth.world_from_body.euler_angles().1;
                    sample.true_theta[..n].copy_from_slice(&truth.theta[..n]);
                    let mut k = 0;
                    for (ee, arm) in sample.true_ee.iter_mut().zip(&vehicle.arms) {
                        k += arm.links.len();
                        let e = truth.link_ends[k - 1];
                        *ee = [e.x, e.z];
                    }
                }
                None => {
                    sample.true_p0 = [f64::NAN; 3];
                    sample.true_theta0 = f64::NAN;
                    sample.true_theta = [f64::NAN; MAX_LINKS];
                    sample.true_ee = [[f64::NAN; 2]; MAX_ARMS];
                }
            }
            let (vh, ah) = (link.vtol_health(), link.arm_health());
            sample.vtol_age = t - vh.last_rx;
            sample.arm_age = t - ah.last_rx;
            sample.vtol_errors = vh.errors;
            sample.arm_errors = ah.errors;
            sample.link = link.link_counts();
        }
        let compute_us = t_compute.elapsed().as_secs_f64() * 1e6;
        if tick > 0 && spec.clock == Clock::Wall && compute_us + period_error > period * 1e6 {
            report.overruns += 1;
        }
        if !spec.unread {
            sample.compute_us = compute_us;
            sample.period_error_us = period_error;
            sample.overruns = report.overruns;
            if spec.clock == Clock::Virtual {
                // Virtual time waits for nobody but itself: it may as well wait for the record, which
                // then loses nothing however fast the loop runs.
                // (Yield rather than block: crossbeam's blocking send allocates its waker.)
                loop {
                    match telemetry.try_send(sample) {
                        Ok(()) => {
                            report.telemetry_sent += 1;
                            break;
                        }
                        Err(TrySendError::Full(_)) => std::thread::yield_now(),
                        Err(TrySendError::Disconnected(_)) => break,
                    }
                }
            } else {
                // Real time never waits: a full queue drops the sample and counts it.
                match telemetry.try_send(sample) {
                    Ok(()) => report.telemetry_sent += 1,
                    Err(TrySendError::Full(_)) => report.telemetry_dropped += 1,
                    Err(TrySendError::Disconnected(_)) => {}
                }
            }
        }
        if tick == 0 {
            alloc_base = crate::alloc_count::thread_allocations();
        } else {
            report.period_error.record(period_error);
            report.compute.record(compute_us);
        }
        tick += 1;
        report.ticks = tick;
        flew |= flight.phase() != Phase::Disarmed;
        let done = flew && matches!(flight.phase(), Phase::Disarmed);
        if done || t >= spec.max_time {
            break;
        }
    }
    let allocs = crate::alloc_count::thread_allocations() - alloc_base;
    report.allocations = crate::alloc_count::installed().then_some(allocs);
    report.failsafe = flight.failsafe();
    report.alarms = flight.alarms().to_vec();
    report.end_phase = flight.phase();
    report.duration = report.ticks as f64 * period;
    report.events = link.events();
    report.vtol_health = link.vtol_health();
    report.arm_health = link.arm_health();
    report.link = link.link_counts();
    report
}

/// Sleeps to just before `deadline`, then spins: sub-100 µs wake-ups without a busy core.
fn sleep_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(200);
    let now = Instant::now();
    if deadline > now + SPIN {
        std::thread::sleep(deadline - now - SPIN);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

/// The station's own state written as a [`crate::link::GroundTruth`]: P0, R0, the joints and
/// each arm's end effector from the forward kinematics of eq. (1) with the absolute angles
/// q = θ0 + Σθ (CONVENTIONS §1). Only the arms' last links' ends are filled: the end effectors
/// are what the tracking reads. No allocation.
fn estimate_as_truth(
    vehicle: &crate::vehicle::Vehicle,
    attachments: &[[f64; 2]],
    s: &crate::control::ControlState,
    out: &mut crate::link::GroundTruth,
) {
    let n = vehicle.link_count().min(MAX_LINKS);
    out.p0_in_world = s.p0;
    let r = nalgebra::Rotation3::from_matrix_unchecked(s.r0);
    out.world_from_body = nalgebra::UnitQuaternion::from_rotation_matrix(&r);
    out.theta[..n].copy_from_slice(&s.theta[..n]);
    let theta0 = r.euler_angles().1;
    let mut q = [0.0; MAX_LINKS];
    let mut k = 0;
    for arm in &vehicle.arms {
        let mut a = theta0;
        for _ in &arm.links {
            if k < n {
                a += s.theta[k];
                q[k] = a;
            }
            k += 1;
        }
    }
    let mut ee = [[f64::NAN; 2]; MAX_ARMS];
    vehicle.end_effectors([s.p0.x, s.p0.z], theta0, attachments, &q[..n], &mut ee);
    let mut k = 0;
    for (i, arm) in vehicle.arms.iter().enumerate().take(MAX_ARMS) {
        k += arm.links.len();
        if (1..=n).contains(&k) {
            out.link_ends[k - 1] = nalgebra::Vector3::new(ee[i][0], 0.0, ee[i][1]);
        }
    }
}

/// Adds one tick's errors: the desired end effector is the forward kinematics of p0^d, θ0^d of
/// eq. (10) and q^d with the true geometry, the same for every mode.
fn accumulate(
    vehicle: &crate::vehicle::Vehicle,
    attachments: &[[f64; 2]],
    nom: &crate::flatness::Nominal,
    ws: &crate::flatness::Workspace,
    truth: &crate::link::GroundTruth,
    tracking: &mut Tracking,
) -> ([f64; MAX_ARMS], f64, f64) {
    let n = vehicle.link_count().min(MAX_LINKS);
    let q = crate::flatness::LinkNominal::gather(&ws.links, |l| l.q);
    let mut ee_d = [[f64::NAN; 2]; MAX_ARMS];
    vehicle.end_effectors(nom.p0, nom.theta0, attachments, &q[..n], &mut ee_d);
    let mut ee = [f64::NAN; MAX_ARMS];
    let mut k = 0;
    for (i, arm) in vehicle.arms.iter().enumerate().take(MAX_ARMS) {
        k += arm.links.len();
        let (end, p) = (truth.link_ends[k - 1], ee_d[i]);
        let e = ((end.x - p[0]).powi(2) + (end.z - p[1]).powi(2)).sqrt();
        tracking.ee[i].push(e);
        ee[i] = e;
    }
    let p0 = truth.p0_in_world;
    let com = ((p0.x - nom.p0[0]).powi(2) + (p0.z - nom.p0[1]).powi(2)).sqrt();
    tracking.com.push(com);
    let n = ws.links.len();
    let mut e = 0.0;
    for (l, th) in ws.links.iter().zip(&truth.theta) {
        e += (th - l.theta).abs();
    }
    tracking.joint.push(e / n as f64);
    (ee, com, e / n as f64)
}

#[cfg(test)]
mod tests {
    use super::{run, Clock, RunReport, RunSpec};
    use crate::flatness::{Plan, PlanParams, Pose, Trajectory};
    use crate::flight::{Flight, Phase, Sample};
    use crate::link::sim::SimLink;
    use crate::link::{ActuatorCommand, BaseState, LinkMeasurement, Plant};
    use crate::link::{GroundTruth, Link, LinkHealth, StateSource};
    use crate::sim::{ModelKind, Sim, SimConfig};
    use crate::vehicle::{Gains, Vehicle};
    use crossbeam_channel::Sender;
    use std::sync::atomic::AtomicBool;

    /// A simulated vehicle that behaves as a real rig in one way or two: it has no ground truth
    /// to give (`truth: false`), and it reports its board as a tk3 link does (`board: true`):
    /// the IMU's measured rate and the messages it received so far (as duplicates, to watch them
    /// grow).
    struct RigLike {
        sim: SimLink,
        truth: bool,
        board: bool,
        received: u64,
    }

    impl RigLike {
        fn new(v: &Vehicle, truth: bool, board: bool) -> Self {
            let sim = SimLink::new(v, Sim::new(v, SimConfig::seeded(ModelKind::Ideal, 1)));
            Self {
                sim,
                truth,
                board,
                received: 0,
            }
        }
    }

    impl Link for RigLike {
        fn send(&mut self, cmd: &ActuatorCommand) {
            self.sim.send(cmd)
        }
        fn receive(&mut self, out: &mut LinkMeasurement) -> bool {
            self.received += 1;
            self.sim.receive(out)
        }
        fn vtol_health(&self) -> LinkHealth {
            self.sim.vtol_health()
        }
        fn arm_health(&self) -> LinkHealth {
            self.sim.arm_health()
        }
        fn advance_to(&mut self, t: f64) {
            self.sim.advance_to(t)
        }
        fn link_counts(&self) -> Option<crate::link::LinkCounts> {
            let mut c = crate::link::LinkCounts {
                device: "mkfl",
                revision: 1.8,
                arm_protocol: "1.0",
                duplicates: self.received,
                ..Default::default()
            };
            c.streams[0].requested_hz = 1000.0;
            c.streams[0].measured_hz = 990.0;
            self.board.then_some(c)
        }
    }
    impl StateSource for RigLike {
        fn latest(&mut self, out: &mut BaseState) -> bool {
            self.sim.latest(out)
        }
    }
    impl Plant for RigLike {
        fn truth(&mut self) -> Option<&GroundTruth> {
            if self.truth {
                Plant::truth(&mut self.sim)
            } else {
                None
            }
        }
    }

    fn fly<P: Plant>(link: impl FnOnce(&Vehicle) -> P) -> RunReport {
        let (ttx, _trx) = crossbeam_channel::bounded(1);
        fly_into(link, ttx, true)
    }

    /// Flies (c) for 6 s on `link`, its telemetry into `telemetry` unless `unread`.
    fn fly_into<P: Plant>(
        link: impl FnOnce(&Vehicle) -> P,
        telemetry: Sender<Sample>,
        unread: bool,
    ) -> RunReport {
        let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
        let g = Gains::from_toml(include_str!("../../assets/gains/paper.toml"), &v).unwrap();
        let task = Trajectory::from_toml(include_str!("../../assets/trajectories/c.toml"), &v)
            .unwrap()
            .with_duration(6.0)
            .unwrap();
        let plan = Plan::flight(&v, task, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap();
        let l = link(&v);
        let flight = Flight::new(v, g, plan, super::super::FlightConfig::default()).unwrap();
        let (_ctx, crx) = crossbeam_channel::bounded(1);
        let spec = RunSpec {
            clock: Clock::Virtual,
            max_time: 120.0,
            faults: Vec::new(),
            autostart: true,
            schedule: Vec::new(),
            unread,
        };
        run(flight, l, spec, crx, &AtomicBool::new(false), telemetry)
    }

    /// Issue 27: a hardware link's board, streams and drops ride on every telemetry sample, as
    /// they stand at that tick, so the window shows them live in flight (not only at the end).
    #[test]
    fn a_boards_counts_ride_on_every_sample_as_they_stand() {
        let (ttx, trx) = crossbeam_channel::bounded(256);
        let drain = std::thread::spawn(move || {
            trx.iter()
                .map(|s: Sample| s.link.map(|c| (c.duplicates, c.streams[0].measured_hz)))
                .collect::<Vec<_>>()
        });
        let report = fly_into(|v| RigLike::new(v, true, true), ttx, false);
        let seen = drain.join().expect("the drain");
        assert_eq!(report.end_phase, Phase::Disarmed);
        assert!(seen.len() > 1000, "{} samples", seen.len());
        let counts: Vec<u64> = seen
            .iter()
            .map(|s| {
                let (n, hz) = s.expect("every sample carries the board's counts");
                assert_eq!(hz, 990.0);
                n
            })
            .collect();
        // Live: each sample has what the link had received by its tick, so the count grows
        // along the flight, and the end-of-flight report has at least the last sample's.
        assert!(counts.windows(2).all(|w| w[1] > w[0]), "{counts:?}");
        assert!(report.link.map(|c| c.duplicates) >= counts.last().copied());
    }

    /// Issue 27: where no truth exists the errors are measured against the station's own state
    /// and say so. On the ideal model the measured state is the truth, so both figures agree to
    /// a small fraction of the error itself: the estimate's kinematics are the truth's.
    #[test]
    fn without_truth_the_errors_are_the_estimates_and_say_so() {
        let truth = fly(|v| RigLike::new(v, true, false));
        let est = fly(|v| RigLike::new(v, false, false));
        assert_eq!(
            (truth.error_source, est.error_source),
            ("truth", "estimate")
        );
        assert_eq!(truth.end_phase, Phase::Disarmed);
        assert_eq!(est.end_phase, Phase::Disarmed);
        let (a, b) = (truth.tracking.ee[0].mean(), est.tracking.ee[0].mean());
        assert!(a > 1e-5 && b > 1e-5, "truth {a} m, estimate {b} m");
        assert!((a - b).abs() < 0.05 * a, "truth {a} m, estimate {b} m");
        assert_eq!(truth.tracking.ee[0].count(), est.tracking.ee[0].count());
        let (c, d) = (truth.tracking.com.mean(), est.tracking.com.mean());
        assert!(
            (c - d).abs() < 0.05 * c + 1e-6,
            "P0: truth {c} m, estimate {d} m"
        );
    }
}
