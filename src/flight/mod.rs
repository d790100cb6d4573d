//! The flight: phases along the flight plan, safety, and one control tick.
//!
//! [`Flight::tick`] is what the real-time thread calls at the VTOL rate: it reads the latest
//! measurements, decides the phase and any failsafe, runs the nominal (flatness), the controller
//! and the mixer, and returns the commands and a fixed-size telemetry sample. It allocates
//! nothing, does no I/O and never panics on bad data: an error becomes a safe command and a flag.

pub mod arming;
pub mod runner;
pub mod stats;
mod stop;

use crate::control::{ControlOutput, ControlState, Controller, JointReference, Mixer, Saturation};
use crate::flatness::{joint_references, FeedForwardMode, Nominal, Plan, SegmentKind, Workspace};
use crate::link::{ActuatorCommand, BaseState, LinkMeasurement};
use crate::vehicle::{ActuatorKind, Gains, Vehicle, GRAVITY};
use crate::vehicle::{MAX_ARMS, MAX_LINKS, MAX_ROTORS};
use nalgebra::Vector3;
use std::fmt;

/// Loop and safety settings. Defaults are CONVENTIONS §2 and the failsafe table of
/// `docs/safety.md`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightConfig {
    pub mode: FeedForwardMode,
    /// Propeller command rate [Hz], default 500; the loop ticks at this rate.
    pub vtol_rate: f64,
    /// Arm command rate [Hz], default 250 (every other tick).
    pub arm_rate: f64,
    /// Rotors idle after arming before take-off [s], default 1.
    pub spool_up: f64,
    /// Disarm this long after touchdown [s], default 2.
    pub auto_disarm: f64,
    /// The state is stale after [s], default 0.05.
    pub stale_state: f64,
    /// Largest tolerated |roll| or |pitch| [rad], default 60°.
    pub max_tilt: f64,
    /// Blind descent: fraction of hover thrust [-] and longest duration [s], defaults 0.9 and 2.
    pub blind_thrust: f64,
    pub blind_time: f64,
    /// Emergency descent rate once the state is back [m/s], default 0.3.
    pub descent_rate: f64,
    /// Battery below this is low [V], default 13.6 (4S at 3.4 V per cell).
    pub battery_low: f64,
    /// A link is lost after this much silence [s], default 0.1.
    pub link_timeout: f64,
    /// The box P0 must stay in (the site's), if any.
    pub geofence: Option<Geofence>,
}

/// An axis-aligned box in the world frame [m] (NED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geofence {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Geofence {
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }
}

/// Whether each link is alive, as the runner sees it from the links' health.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkStatus {
    pub vtol_ok: bool,
    pub arm_ok: bool,
}

impl LinkStatus {
    pub const OK: LinkStatus = LinkStatus {
        vtol_ok: true,
        arm_ok: true,
    };
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            mode: FeedForwardMode::Dynamic,
            vtol_rate: 500.0,
            arm_rate: 250.0,
            spool_up: 1.0,
            auto_disarm: 2.0,
            stale_state: 0.05,
            max_tilt: 60f64.to_radians(),
            blind_thrust: 0.9,
            blind_time: 2.0,
            descent_rate: 0.3,
            battery_low: 13.6,
            link_timeout: 0.1,
            geofence: None,
        }
    }
}

/// Where the flight is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Disarmed,
    SpoolUp,
    /// Armed on the ground, rotors idle, waiting for take-off.
    Armed,
    /// The operator stopped the task: a C⁴ transition from the current reference back to the
    /// task's rest pose, then the plan's hover.
    Stopping,
    /// The operator's step test in hover: a C⁴ transition from the hover pose to it plus a
    /// small step in one output, then holding there.
    StepTest,
    /// Following the plan: take-off, unfold, task, hover, fold, land.
    Plan(SegmentKind),
    /// On the ground after the plan, waiting to disarm.
    Landed,
    /// Failsafe: equal rotor speeds, arm held, waiting for state.
    BlindDescent,
    /// Failsafe: controlled vertical descent to the ground, arm held.
    EmergencyLand,
    /// Motors off.
    Cut,
}

impl Phase {
    pub fn as_str(&self) -> &'static str {
        match self {
            Phase::Disarmed => "disarmed",
            Phase::SpoolUp => "spool-up",
            Phase::Armed => "armed",
            Phase::Stopping => "stopping",
            Phase::StepTest => "step-test",
            Phase::Plan(k) => k.as_str(),
            Phase::Landed => "landed",
            Phase::BlindDescent => "blind-descent",
            Phase::EmergencyLand => "emergency-land",
            Phase::Cut => "cut",
        }
    }
    pub fn airborne_control(&self) -> bool {
        matches!(
            self,
            Phase::Plan(_)
                | Phase::Stopping
                | Phase::StepTest
                | Phase::Landed
                | Phase::EmergencyLand
        )
    }
}

impl fmt::Display for Phase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Why a failsafe fired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FailsafeReason {
    StateStale,
    VtolLinkLost,
    ArmLinkLost,
    Tilt,
    NotANumber,
    Kill,
    Geofence,
    LowBattery,
    /// The real-time code panicked: the motors were cut.
    Panic,
}

impl FailsafeReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::StateStale => "state-stale",
            Self::VtolLinkLost => "vtol-link-lost",
            Self::ArmLinkLost => "arm-link-lost",
            Self::Tilt => "tilt",
            Self::NotANumber => "nan",
            Self::Kill => "kill",
            Self::Geofence => "geofence",
            Self::LowBattery => "low-battery",
            Self::Panic => "panic",
        }
    }
}

/// A failsafe and when it fired [s since the start of the flight].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeEvent {
    pub reason: FailsafeReason,
    pub t: f64,
}

/// Commands from the operator to the loop.
#[derive(Debug, Clone, PartialEq)]
pub enum OperatorCommand {
    /// Arm and fly the whole plan without pauses: spool up, take off, the task, land, disarm.
    Fly,
    /// Arm on the ground: the rotors spool up to idle.
    Arm,
    /// Take off and unfold, then hold at the task's start pose.
    TakeOff,
    /// Start the task from its start pose.
    StartTask,
    /// Stop the task: return to its rest pose through a C⁴ transition, then hover.
    Stop,
    /// Fold and land (stopping the task first if it runs).
    Land,
    Disarm,
    Kill,
    Gains(Box<Gains>),
    FeedForward(FeedForwardMode),
    /// A step test while holding in hover: move flat output `output` (0 = x, 1 = z, 2 + k =
    /// link k's absolute angle) by `delta` [m or rad] through a C⁴ transition of `duration` [s],
    /// then hold. Refused unless holding in hover and feasible (see [`check_step`]). `Stop`
    /// returns to the hover pose.
    Step {
        output: usize,
        delta: f64,
        duration: f64,
    },
}

/// Checks a step test before it is sent: the output exists, the numbers are finite, and the
/// C⁴ transition from `task`'s rest pose (the hover) to the stepped pose is feasible for
/// `vehicle` (dynamic nominal). Pure; allocates.
pub fn check_step(
    vehicle: &Vehicle,
    task: &crate::flatness::Trajectory,
    output: usize,
    delta: f64,
    duration: f64,
) -> Result<(), String> {
    let n = vehicle.link_count();
    if output >= 2 + n || output >= stop::OUTPUTS {
        return Err(format!(
            "output {output} does not exist (x, z and {n} link angles)"
        ));
    }
    if !(delta.is_finite() && duration.is_finite() && duration > 0.0) {
        return Err("the step and its duration must be finite, the duration positive".into());
    }
    let rest = stop::rest_targets(task);
    let mut target = rest;
    target[output] += delta;
    let mut tr = stop::Transition::new();
    tr.set_start_at_rest(task.form, &rest, n);
    tr.plan_to(0.0, duration, &target);
    let mut ws = Workspace::new(vehicle);
    let mut f = crate::flatness::Feasibility::new(vehicle);
    for i in 0..=200 {
        let t = duration * i as f64 / 200.0;
        tr.eval(t, &mut ws.flat);
        let nom = crate::flatness::from_flat_outputs(vehicle, t, FeedForwardMode::Dynamic, &mut ws)
            .map_err(|e| e.to_string())?;
        f.sample(vehicle, &nom, &ws.links, &ws.thrusts_dynamic);
    }
    let report = f.report();
    if report.is_feasible() {
        Ok(())
    } else {
        Err(report
            .violations()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join("; "))
    }
}

/// One tick's telemetry: fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub tick: u64,
    pub phase: Phase,
    pub mode: FeedForwardMode,
    /// Plan time [s] (NaN outside the plan).
    pub plan_t: f64,
    /// Desired and measured P0 [m], world.
    pub p0_d: [f64; 3],
    pub p0: [f64; 3],
    /// Desired (eq. 10) and measured pitch [rad].
    pub theta0_d: f64,
    pub theta0: f64,
    pub roll: f64,
    /// Desired absolute link angles q^d, desired and measured relative joint angles [rad].
    pub q_d: [f64; MAX_LINKS],
    pub theta_d: [f64; MAX_LINKS],
    pub theta: [f64; MAX_LINKS],
    /// Nominal (mode's feed-forward) and commanded inputs.
    pub u_t_d: f64,
    pub u_r_d: f64,
    pub u_t: f64,
    pub u_r: [f64; 3],
    pub tau_d: [f64; MAX_LINKS],
    pub motor_cmd: [f64; MAX_LINKS],
    pub thrust: [f64; MAX_ROTORS],
    pub rotor_speed: [f64; MAX_ROTORS],
    pub saturation: Saturation,
    pub failsafe: Option<FailsafeEvent>,
    /// This tick's compute time [µs] and period error [µs], filled by the runner.
    pub compute_us: f64,
    pub period_error_us: f64,
    /// Ground-truth tracking errors of this tick, when it counts (the task's steady oscillation
    /// of a simulated or HIL vehicle), filled by the runner: end effector per arm (up to
    /// [`MAX_ARMS`]), P0, mean joint error [m, m, rad].
    pub tracked: bool,
    pub ee_error: [f64; MAX_ARMS],
    pub com_error: f64,
    pub joint_error: f64,
    /// The gains the controller used this tick (the GUI's tuning reads them back).
    pub gains: GainsEcho,
    /// Loop overruns so far (compute plus wake-up beyond the period), filled by the runner.
    pub overruns: u64,
    /// The links' health, filled by the runner: time since each link's last frame [s] and its
    /// error count.
    pub vtol_age: f64,
    pub arm_age: f64,
    pub vtol_errors: u64,
    pub arm_errors: u64,
    /// End effectors of up to [`MAX_ARMS`] arms in the x–z plane [m]: the reference's (forward kinematics of
    /// p0^d, θ0^d and q^d) and the measured state's, with the vehicle file's geometry; NaN when
    /// absent.
    pub ee_d: [[f64; 2]; MAX_ARMS],
    pub ee: [[f64; 2]; MAX_ARMS],
    /// Ground truth of a simulated vehicle, filled by the runner (NaN otherwise): P0 [m], pitch
    /// [rad], relative joint angles [rad], the end effectors (x, z) [m].
    pub true_p0: [f64; 3],
    pub true_theta0: f64,
    pub true_theta: [f64; MAX_LINKS],
    pub true_ee: [[f64; 2]; MAX_ARMS],
    /// Age of the state estimate [s], and whether the estimator runs on the IMU alone.
    pub state_age: f64,
    pub state_degraded: bool,
}

/// The controller's gains as a sample carries them: the VTOL's, and each joint's in the
/// vehicle's link order (arms, then links).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainsEcho {
    pub vtol: crate::vehicle::VtolGains,
    pub k_p: [f64; MAX_LINKS],
    pub k_d: [f64; MAX_LINKS],
}

impl GainsEcho {
    pub fn zeros() -> Self {
        Self {
            vtol: crate::vehicle::VtolGains {
                k_p0_p: [0.0; 3],
                k_p0_d: [0.0; 3],
                k_r0_p: [0.0; 3],
                k_r0_d: [0.0; 3],
            },
            k_p: [0.0; MAX_LINKS],
            k_d: [0.0; MAX_LINKS],
        }
    }
}

/// The flight: constant vehicle and plan, preallocated workspaces.
pub struct Flight {
    vehicle: Vehicle,
    plan: Plan,
    config: FlightConfig,
    ws: Workspace,
    controller: Controller,
    mixer: Mixer,
    out: ControlOutput,
    state: ControlState,
    joints: JointReference,
    thrusts: Vec<f64>,
    speeds: Vec<f64>,
    phase: Phase,
    phase_start: f64,
    /// Plan time [s]: advances with the loop's clock, except while holding.
    plan_t: f64,
    /// Fly the plan without pauses (OperatorCommand::Fly).
    auto: bool,
    task_started: bool,
    land_requested: bool,
    /// Plan times of the task's start, the hover after it and the fold.
    task_t0: f64,
    hover_t0: f64,
    fold_t0: f64,
    stop: stop::Transition,
    feasibility: crate::flatness::Feasibility,
    touchdown: Option<f64>,
    failsafe: Option<FailsafeEvent>,
    /// Emergency landing start (x, z) [m].
    descent_from: [f64; 2],
    tick: u64,
    arm_every: u64,
    last_t: f64,
    /// The last nominal, for telemetry.
    nominal: Option<Nominal>,
    idle_speed: f64,
    /// Stamp of the last base state received [s].
    last_state: f64,
}

/// Why a flight cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlightError {
    #[error("the loop supports at most {MAX_ROTORS} rotors and {MAX_LINKS} links (vehicle has {0} and {1})")]
    TooLarge(usize, usize),
    #[error("the arm rate must divide the VTOL rate (got {0} Hz and {1} Hz)")]
    Rates(f64, f64),
}

impl Flight {
    pub fn new(
        vehicle: Vehicle,
        gains: Gains,
        plan: Plan,
        config: FlightConfig,
    ) -> Result<Self, FlightError> {
        let (r, n) = (vehicle.rotors.count(), vehicle.link_count());
        if r > MAX_ROTORS || n > MAX_LINKS {
            return Err(FlightError::TooLarge(r, n));
        }
        let ratio = config.vtol_rate / config.arm_rate;
        if !(ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9) {
            return Err(FlightError::Rates(config.vtol_rate, config.arm_rate));
        }
        let idle_speed = vehicle.rotors.speed_for_thrust(vehicle.rotors.thrust_min);
        Ok(Self {
            ws: Workspace::new(&vehicle),
            controller: Controller::new(&vehicle, gains),
            mixer: Mixer::new(&vehicle),
            out: ControlOutput::new(&vehicle),
            state: ControlState {
                p0: Vector3::zeros(),
                v0: Vector3::zeros(),
                r0: nalgebra::Matrix3::identity(),
                omega0: Vector3::zeros(),
                theta: vec![0.0; n],
                dtheta: vec![0.0; n],
            },
            joints: JointReference {
                theta_d: vec![0.0; n],
                dtheta_d: vec![0.0; n],
                tau_d: vec![0.0; n],
            },
            thrusts: vec![0.0; r],
            speeds: vec![0.0; r],
            phase: Phase::Disarmed,
            phase_start: 0.0,
            plan_t: 0.0,
            auto: false,
            task_started: false,
            land_requested: false,
            task_t0: plan.task_start(),
            hover_t0: segment_start(&plan, SegmentKind::Hover)
                .unwrap_or(plan.task_start() + plan.task().total()),
            fold_t0: segment_start(&plan, SegmentKind::Fold).unwrap_or(plan.duration()),
            stop: stop::Transition::new(),
            feasibility: crate::flatness::Feasibility::new(&vehicle),
            touchdown: None,
            failsafe: None,
            descent_from: [0.0; 2],
            tick: 0,
            arm_every: ratio.round() as u64,
            last_t: 0.0,
            nominal: None,
            idle_speed,
            last_state: f64::NEG_INFINITY,
            vehicle,
            plan,
            config,
        })
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }
    pub fn failsafe(&self) -> Option<FailsafeEvent> {
        self.failsafe
    }
    pub fn plan(&self) -> &Plan {
        &self.plan
    }
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }
    pub fn config(&self) -> &FlightConfig {
        &self.config
    }
    /// Plan time [s] (where along the flight plan the reference is).
    pub fn plan_time(&self) -> f64 {
        self.plan_t
    }
    /// The last nominal evaluated (dynamic state, mode's inputs) and its links.
    pub fn nominal(&self) -> Option<(&Nominal, &Workspace)> {
        self.nominal.as_ref().map(|n| (n, &self.ws))
    }

    fn enter(&mut self, phase: Phase, t: f64) {
        self.phase = phase;
        self.phase_start = t;
    }

    fn fire(&mut self, reason: FailsafeReason, t: f64) {
        if self.failsafe.is_none() {
            self.failsafe = Some(FailsafeEvent { reason, t });
        }
        let next = match reason {
            FailsafeReason::Kill
            | FailsafeReason::Tilt
            | FailsafeReason::NotANumber
            | FailsafeReason::Panic => Phase::Cut,
            FailsafeReason::StateStale => Phase::BlindDescent,
            // Nothing can be commanded: the vehicle's own watchdog stops it; we record it and
            // stop the arm.
            FailsafeReason::VtolLinkLost => Phase::Cut,
            // Land without folding: the arm cannot be commanded.
            FailsafeReason::ArmLinkLost => Phase::EmergencyLand,
            // Stop the task, hover back at its rest pose (inside the fence: the whole plan was
            // checked against it), fold and land, along the plan.
            FailsafeReason::Geofence | FailsafeReason::LowBattery => {
                self.land_requested = true;
                self.auto = true;
                if matches!(self.phase, Phase::Plan(SegmentKind::Task) | Phase::StepTest) {
                    self.begin_stop(t);
                } else if self.phase == Phase::Plan(SegmentKind::Unfold) && !self.task_started {
                    self.plan_t = self.fold_t0;
                }
                return;
            }
        };
        if next == Phase::EmergencyLand {
            self.descent_from = [self.state.p0.x, self.state.p0.z];
        }
        self.enter(next, t);
    }

    fn start_plan(&mut self, t: f64) {
        self.plan_t = 0.0;
        self.touchdown = None;
        self.enter(Phase::Plan(SegmentKind::Takeoff), t);
    }

    /// Starts the C⁴ return from the current reference to the task's rest pose; checks it for
    /// feasibility, lengthening it up to twice if needed.
    fn begin_stop(&mut self, t: f64) {
        self.plan.eval(self.plan_t, &mut self.ws.flat);
        self.stop.set_start(&self.ws.flat);
        let mut duration = stop::DURATION;
        for _ in 0..3 {
            self.stop.plan(t, duration, self.plan.task());
            if self.stop_is_feasible() {
                break;
            }
            duration *= 1.5;
        }
        self.enter(Phase::Stopping, t);
    }

    fn stop_is_feasible(&mut self) -> bool {
        self.feasibility.reset();
        let steps = 100;
        let mut ok = true;
        for i in 0..=steps {
            let ts = self.stop.t0 + self.stop.duration * i as f64 / steps as f64;
            self.stop.eval(ts, &mut self.ws.flat);
            match crate::flatness::from_flat_outputs(
                &self.vehicle,
                ts,
                FeedForwardMode::Dynamic,
                &mut self.ws,
            ) {
                Ok(n) => self.feasibility.sample(
                    &self.vehicle,
                    &n,
                    &self.ws.links,
                    &self.ws.thrusts_dynamic,
                ),
                Err(_) => ok = false,
            }
        }
        ok && self.feasibility.is_feasible()
    }

    /// Records that the real-time code panicked: the motors are cut (the caller sends the cut).
    pub fn panicked(&mut self, t: f64) {
        self.fire(FailsafeReason::Panic, t);
    }

    /// An operator command, between ticks.
    pub fn command(&mut self, cmd: OperatorCommand, t: f64) {
        match cmd {
            OperatorCommand::Fly | OperatorCommand::Arm => {
                if self.phase == Phase::Disarmed {
                    self.controller.reset();
                    self.auto = cmd == OperatorCommand::Fly;
                    self.task_started = false;
                    self.land_requested = false;
                    self.failsafe = None;
                    self.enter(Phase::SpoolUp, t);
                }
            }
            OperatorCommand::TakeOff => {
                if self.phase == Phase::Armed {
                    self.start_plan(t);
                }
            }
            OperatorCommand::StartTask => {
                if self.phase == Phase::Plan(SegmentKind::Unfold) && !self.task_started {
                    self.task_started = true;
                }
            }
            OperatorCommand::Stop => {
                if matches!(self.phase, Phase::Plan(SegmentKind::Task) | Phase::StepTest) {
                    self.begin_stop(t);
                }
            }
            OperatorCommand::Step {
                output,
                delta,
                duration,
            } => {
                let holding_hover = self.phase == Phase::Plan(SegmentKind::Hover)
                    && !self.auto
                    && !self.land_requested;
                let n = self.vehicle.link_count();
                if holding_hover
                    && output < 2 + n
                    && delta.is_finite()
                    && duration.is_finite()
                    && duration > 0.0
                {
                    let mut target = stop::rest_targets(self.plan.task());
                    target[output] += delta;
                    self.plan.eval(self.plan_t, &mut self.ws.flat);
                    self.stop.set_start(&self.ws.flat);
                    self.stop.plan_to(t, duration, &target);
                    if self.stop_is_feasible() {
                        self.enter(Phase::StepTest, t);
                    }
                }
            }
            OperatorCommand::Land => match self.phase {
                Phase::Plan(SegmentKind::Task) | Phase::StepTest => {
                    self.land_requested = true;
                    self.begin_stop(t);
                }
                Phase::Plan(SegmentKind::Unfold) if !self.task_started => {
                    // Holding at the task's start pose, which is also its end pose: fold.
                    self.land_requested = true;
                    self.plan_t = self.fold_t0;
                }
                Phase::Plan(SegmentKind::Takeoff)
                | Phase::Plan(SegmentKind::Unfold)
                | Phase::Stopping
                | Phase::Plan(SegmentKind::Hover) => {
                    self.land_requested = true;
                }
                Phase::Armed | Phase::SpoolUp => self.enter(Phase::Disarmed, t),
                _ => {}
            },
            OperatorCommand::Disarm => {
                if matches!(
                    self.phase,
                    Phase::Landed | Phase::SpoolUp | Phase::Armed | Phase::Cut
                ) {
                    self.enter(Phase::Disarmed, t);
                }
            }
            OperatorCommand::Kill => self.fire(FailsafeReason::Kill, t),
            OperatorCommand::Gains(g) => self.controller.set_gains(*g),
            OperatorCommand::FeedForward(m) => {
                if m != self.config.mode {
                    self.config.mode = m;
                    self.controller.mode_changed();
                }
            }
        }
    }

    /// One tick at time `t` [s] with the latest measurements (`None` when absent).
    /// Allocation-free.
    pub fn tick(
        &mut self,
        t: f64,
        link: Option<&LinkMeasurement>,
        base: Option<&BaseState>,
        links: LinkStatus,
        cmd: &mut ActuatorCommand,
        sample: &mut Sample,
    ) {
        let dt = (t - self.last_t).max(0.0);
        self.last_t = t;
        let n = self.vehicle.link_count();
        let r = self.vehicle.rotors.count();
        let arm_due = self.tick.is_multiple_of(self.arm_every);
        self.tick += 1;

        // Measurements into the controller's state; note freshness and NaN.
        if let Some(b) = base {
            self.last_state = self.last_state.max(b.stamp);
        }
        let fresh = t - self.last_state <= self.config.stale_state;
        sample.state_age = t - self.last_state;
        sample.state_degraded = base.is_some_and(|b| b.degraded);
        let mut finite = true;
        if let Some(b) = base {
            self.state.p0 = b.p0_in_world;
            self.state.v0 = b.v0_in_world;
            self.state.r0 = b.world_from_body.to_rotation_matrix().into_inner();
            self.state.omega0 = b.omega_in_body;
            finite &= b
                .p0_in_world
                .iter()
                .chain(b.v0_in_world.iter())
                .all(|v| v.is_finite())
                && b.omega_in_body.iter().all(|v| v.is_finite())
                && b.world_from_body.coords.iter().all(|v| v.is_finite());
        }
        let mut on_ground = false;
        let mut battery = f64::INFINITY;
        if let Some(l) = link {
            self.state.theta.copy_from_slice(&l.theta[..n]);
            self.state.dtheta.copy_from_slice(&l.dtheta[..n]);
            finite &= l.theta[..n]
                .iter()
                .chain(&l.dtheta[..n])
                .all(|v| v.is_finite());
            on_ground = l.on_ground;
            battery = l.battery_voltage;
        }
        let (roll, pitch, _) =
            nalgebra::Rotation3::from_matrix_unchecked(self.state.r0).euler_angles();

        // Safety decides; the controller only computes.
        let flying = !matches!(self.phase, Phase::Disarmed | Phase::Cut);
        if flying {
            if !finite {
                self.fire(FailsafeReason::NotANumber, t);
            } else if roll.abs() > self.config.max_tilt || pitch.abs() > self.config.max_tilt {
                self.fire(FailsafeReason::Tilt, t);
            } else if !links.vtol_ok {
                self.fire(FailsafeReason::VtolLinkLost, t);
            } else if !fresh
                && !matches!(
                    self.phase,
                    Phase::BlindDescent | Phase::SpoolUp | Phase::Armed
                )
            {
                self.fire(FailsafeReason::StateStale, t);
            } else if !links.arm_ok && self.phase != Phase::EmergencyLand {
                self.fire(FailsafeReason::ArmLinkLost, t);
            } else if self.failsafe.is_none() && self.phase.airborne_control() {
                if self
                    .config
                    .geofence
                    .is_some_and(|g| !g.contains(&self.state.p0))
                {
                    self.fire(FailsafeReason::Geofence, t);
                } else if battery < self.config.battery_low {
                    self.fire(FailsafeReason::LowBattery, t);
                }
            }
        }

        // Phase transitions.
        match self.phase {
            Phase::SpoolUp if t - self.phase_start >= self.config.spool_up => {
                if self.auto {
                    self.start_plan(t);
                } else {
                    self.enter(Phase::Armed, t);
                }
            }
            Phase::Plan(_) => {
                let mut next = self.plan_t + dt;
                // Manual flights hold at the task's start until StartTask, and before folding
                // until Land.
                if !self.auto && !self.task_started && !self.land_requested {
                    next = next.min(self.task_t0);
                }
                if !self.auto && !self.land_requested && self.plan_t <= self.fold_t0 {
                    next = next.min(self.fold_t0);
                }
                self.plan_t = next;
                if self.plan_t >= self.plan.duration() {
                    self.plan_t = self.plan.duration();
                    // Keep descending gently from the plan's end until the feet are down: the
                    // model's ground pose is never exact.
                    self.descent_from = [self.state.p0.x, self.plan.eval_z_end()];
                    self.enter(Phase::Landed, t);
                } else if !self.auto
                    && !self.task_started
                    && !self.land_requested
                    && self.plan_t >= self.task_t0
                {
                    // Holding at the end of the unfold, at the task's start pose.
                    self.phase = Phase::Plan(SegmentKind::Unfold);
                } else if !self.auto && !self.land_requested && self.plan_t >= self.fold_t0 {
                    // Holding in hover before folding.
                    self.phase = Phase::Plan(SegmentKind::Hover);
                } else {
                    self.phase = Phase::Plan(self.plan.segment_at(self.plan_t).kind);
                }
            }
            Phase::Stopping if t >= self.stop.t0 + self.stop.duration => {
                // Back at the task's rest pose: go on with the plan's hover.
                self.plan_t = self.hover_t0;
                self.phase = Phase::Plan(self.plan.segment_at(self.plan_t).kind);
            }
            Phase::Cut if t - self.phase_start >= self.config.auto_disarm => {
                // The motors have been off for a while: the vehicle is down; disarm.
                self.enter(Phase::Disarmed, t);
            }
            Phase::BlindDescent => {
                if fresh && finite {
                    self.descent_from = [self.state.p0.x, self.state.p0.z];
                    self.enter(Phase::EmergencyLand, t);
                } else if t - self.phase_start > self.config.blind_time {
                    self.enter(Phase::Cut, t);
                }
            }
            _ => {}
        }
        if matches!(self.phase, Phase::Landed | Phase::EmergencyLand) {
            match (on_ground, self.touchdown) {
                (true, None) => self.touchdown = Some(t),
                (false, _) if self.phase == Phase::EmergencyLand => self.touchdown = None,
                _ => {}
            }
            if self
                .touchdown
                .is_some_and(|t0| t - t0 >= self.config.auto_disarm)
            {
                self.enter(Phase::Disarmed, t);
            }
        }

        // Commands for the phase.
        cmd.vtol_due = true;
        cmd.arm_due = arm_due;
        cmd.rotor_speed = [0.0; MAX_ROTORS];
        cmd.motor = [0.0; MAX_LINKS];
        let mut saturation = Saturation::default();
        let mut plan_t = f64::NAN;
        self.nominal = None;
        match self.phase {
            Phase::Disarmed | Phase::Cut => {
                cmd.armed = false;
            }
            // On the ground: rotors at idle, servos holding still (after a touchdown too, until
            // the disarm).
            Phase::SpoolUp | Phase::Armed => self.equal_speeds(self.idle_speed, cmd),
            Phase::Landed if self.touchdown.is_some() => self.equal_speeds(self.idle_speed, cmd),
            Phase::Stopping | Phase::StepTest => {
                cmd.armed = true;
                saturation = self.track(t, None, dt, arm_due, cmd);
            }
            Phase::BlindDescent => {
                let f = self.config.blind_thrust * self.vehicle.total_mass() * GRAVITY / r as f64;
                self.equal_speeds(self.vehicle.rotors.speed_for_thrust(f), cmd);
            }
            Phase::Landed => {
                cmd.armed = true;
                saturation = self.descend(t, LANDING_SETTLE_RATE, dt, arm_due, cmd);
            }
            Phase::Plan(_) => {
                cmd.armed = true;
                let tau = self.plan_t.min(self.plan.duration());
                plan_t = tau;
                saturation = self.track(t, Some(tau), dt, arm_due, cmd);
            }
            Phase::EmergencyLand => {
                cmd.armed = true;
                saturation = self.descend(t, self.config.descent_rate, dt, arm_due, cmd);
            }
        }
        if cmd
            .rotor_speed
            .iter()
            .chain(cmd.motor.iter())
            .any(|v| !v.is_finite())
        {
            self.fire(FailsafeReason::NotANumber, t);
            cmd.armed = false;
            cmd.rotor_speed = [0.0; MAX_ROTORS];
            cmd.motor = [0.0; MAX_LINKS];
        }
        self.fill_sample(t, plan_t, roll, pitch, saturation, cmd, sample);
    }

    /// Armed, every rotor at `speed` [rad/s], servos holding still (zero velocity or torque).
    fn equal_speeds(&self, speed: f64, cmd: &mut ActuatorCommand) {
        let r = self.vehicle.rotors.count();
        cmd.armed = true;
        cmd.rotor_speed[..r].iter_mut().for_each(|w| *w = speed);
        cmd.motor = [0.0; MAX_LINKS];
    }

    fn control(
        &mut self,
        nominal: &Nominal,
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        let ff = nominal.lift(&self.vehicle);
        // Minimal mode turns the absolute link references into relative ones with the measured
        // base pitch (CONVENTIONS §3).
        let measured = (
            nalgebra::Rotation3::from_matrix_unchecked(self.state.r0)
                .euler_angles()
                .1,
            self.state.omega0.y,
        );
        joint_references(
            &self.vehicle,
            nominal,
            &self.ws.links,
            measured,
            &mut self.joints.theta_d,
            &mut self.joints.dtheta_d,
        );
        for (t, l) in self.joints.tau_d.iter_mut().zip(&self.ws.links) {
            *t = l.tau_ff;
        }
        self.controller.update(
            &self.vehicle,
            &self.state,
            &ff,
            &self.joints,
            dt,
            &mut self.out,
        );
        self.actuate(arm_due, cmd)
    }

    /// Mixes the controller's output into rotor speeds, and passes the motor commands.
    fn actuate(&mut self, arm_due: bool, cmd: &mut ActuatorCommand) -> Saturation {
        let o = &self.out;
        let sat = self.mixer.mix(
            &self.vehicle,
            [o.u_t.max(0.0), o.u_r.x, o.u_r.y, o.u_r.z],
            &mut self.thrusts,
            &mut self.speeds,
        );
        let r = self.thrusts.len();
        cmd.rotor_speed[..r].copy_from_slice(&self.speeds);
        if arm_due {
            let n = o.motor.len();
            cmd.motor[..n].copy_from_slice(&o.motor);
        }
        sat
    }

    /// Follows the flight plan at plan time `tau`, or the operator's stop transition (`None`):
    /// flat outputs, nominal, controller, mixer.
    fn track(
        &mut self,
        t: f64,
        tau: Option<f64>,
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        let at = match tau {
            Some(tau) => {
                self.plan.eval(tau, &mut self.ws.flat);
                tau
            }
            None => {
                self.stop.eval(t, &mut self.ws.flat);
                t
            }
        };
        match crate::flatness::from_flat_outputs(&self.vehicle, at, self.config.mode, &mut self.ws)
        {
            Ok(nominal) => {
                let saturation = self.control(&nominal, dt, arm_due, cmd);
                self.nominal = Some(nominal);
                saturation
            }
            // A plan that passed its checks cannot fail here; if it does, cut rather than guess.
            Err(_) => {
                self.fire(FailsafeReason::NotANumber, t);
                Saturation::default()
            }
        }
    }

    /// Vertical descent at `rate` [m/s] from `descent_from`, arm held.
    fn descend(
        &mut self,
        t: f64,
        rate: f64,
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        let m_s = self.vehicle.total_mass();
        let z =
            (self.descent_from[1] + rate * (t - self.phase_start)).min(self.vehicle.rest.z0 + 0.05);
        let ff = crate::flatness::FeedForward3d {
            p0_d: Vector3::new(self.descent_from[0], 0.0, z),
            dp0_d: Vector3::new(0.0, 0.0, rate),
            f0_d: -m_s * GRAVITY * Vector3::z(),
            r0_d: nalgebra::Matrix3::identity(),
            omega0_d: Vector3::zeros(),
            u_r_d: Vector3::zeros(),
        };
        // Hold the arm where it is.
        self.joints.theta_d.copy_from_slice(&self.state.theta);
        self.joints.dtheta_d.iter_mut().for_each(|v| *v = 0.0);
        self.joints.tau_d.iter_mut().for_each(|v| *v = 0.0);
        self.controller.update(
            &self.vehicle,
            &self.state,
            &ff,
            &self.joints,
            dt,
            &mut self.out,
        );
        let sat = self.actuate(arm_due, cmd);
        // Servos in velocity mode hold still; torque joints keep their PD output.
        for (k, link) in self
            .vehicle
            .arms
            .iter()
            .flat_map(|a| a.links.iter())
            .enumerate()
        {
            if link.actuator.kind == ActuatorKind::Velocity {
                cmd.motor[k] = 0.0;
            }
        }
        sat
    }

    #[allow(clippy::too_many_arguments)]
    fn fill_sample(
        &self,
        t: f64,
        plan_t: f64,
        roll: f64,
        pitch: f64,
        saturation: Saturation,
        cmd: &ActuatorCommand,
        s: &mut Sample,
    ) {
        let n = self.vehicle.link_count();
        let r = self.vehicle.rotors.count();
        s.t = t;
        s.tick = self.tick - 1;
        s.phase = self.phase;
        s.mode = self.config.mode;
        s.plan_t = plan_t;
        s.p0 = [self.state.p0.x, self.state.p0.y, self.state.p0.z];
        s.theta0 = pitch;
        s.roll = roll;
        s.theta[..n].copy_from_slice(&self.state.theta);
        if let Some(nom) = &self.nominal {
            s.p0_d = [nom.p0[0], 0.0, nom.p0[1]];
            s.theta0_d = nom.theta0;
            for (k, l) in self.ws.links.iter().enumerate() {
                s.q_d[k] = l.q;
                s.tau_d[k] = l.tau_ff;
            }
            s.theta_d[..n].copy_from_slice(&self.joints.theta_d);
            s.u_t_d = nom.u_t_ff;
            s.u_r_d = nom.u_r_ff;
        } else {
            s.p0_d = [f64::NAN; 3];
            s.theta0_d = f64::NAN;
            s.u_t_d = f64::NAN;
            s.u_r_d = f64::NAN;
        }
        s.u_t = self.out.u_t;
        s.u_r = [self.out.u_r.x, self.out.u_r.y, self.out.u_r.z];
        s.motor_cmd = cmd.motor;
        s.thrust[..r].copy_from_slice(&self.thrusts);
        s.rotor_speed = cmd.rotor_speed;
        s.saturation = saturation;
        s.failsafe = self.failsafe;
        // End effectors by forward kinematics in the x–z plane: the measured state's (pitch and
        // relative joint angles) and the reference's (θ0^d and the absolute angles q^d).
        let v = &self.vehicle;
        let attachments = v.attachments();
        let mut q = [0.0; MAX_LINKS];
        v.absolute_from_relative(pitch, &self.state.theta[..n], &mut q[..n]);
        v.end_effectors([s.p0[0], s.p0[2]], pitch, &attachments, &q[..n], &mut s.ee);
        if self.nominal.is_some() {
            let q = crate::flatness::LinkNominal::gather(&self.ws.links, |l| l.q);
            let p0_d = [s.p0_d[0], s.p0_d[2]];
            v.end_effectors(p0_d, s.theta0_d, &attachments, &q[..n], &mut s.ee_d);
        } else {
            for (ee, _) in s.ee_d.iter_mut().zip(&v.arms) {
                *ee = [f64::NAN; 2];
            }
        }
        let g = self.controller.gains();
        s.gains.vtol = g.vtol;
        let mut k = 0;
        for arm in &g.arms {
            for (p, d) in arm.k_p.iter().zip(&arm.k_d) {
                if k < MAX_LINKS {
                    s.gains.k_p[k] = *p;
                    s.gains.k_d[k] = *d;
                }
                k += 1;
            }
        }
    }
}

impl Sample {
    pub fn empty() -> Self {
        Self {
            t: 0.0,
            tick: 0,
            phase: Phase::Disarmed,
            mode: FeedForwardMode::Dynamic,
            plan_t: f64::NAN,
            p0_d: [0.0; 3],
            p0: [0.0; 3],
            theta0_d: 0.0,
            theta0: 0.0,
            roll: 0.0,
            q_d: [0.0; MAX_LINKS],
            theta_d: [0.0; MAX_LINKS],
            theta: [0.0; MAX_LINKS],
            u_t_d: 0.0,
            u_r_d: 0.0,
            u_t: 0.0,
            u_r: [0.0; 3],
            tau_d: [0.0; MAX_LINKS],
            motor_cmd: [0.0; MAX_LINKS],
            thrust: [0.0; MAX_ROTORS],
            rotor_speed: [0.0; MAX_ROTORS],
            saturation: Saturation::default(),
            failsafe: None,
            compute_us: 0.0,
            period_error_us: 0.0,
            tracked: false,
            ee_error: [f64::NAN; MAX_ARMS],
            com_error: f64::NAN,
            joint_error: f64::NAN,
            gains: GainsEcho::zeros(),
            overruns: 0,
            vtol_age: f64::NAN,
            arm_age: f64::NAN,
            vtol_errors: 0,
            arm_errors: 0,
            ee_d: [[f64::NAN; 2]; MAX_ARMS],
            ee: [[f64::NAN; 2]; MAX_ARMS],
            true_p0: [f64::NAN; 3],
            true_theta0: f64::NAN,
            true_theta: [f64::NAN; MAX_LINKS],
            true_ee: [[f64::NAN; 2]; MAX_ARMS],
            state_age: f64::NAN,
            state_degraded: false,
        }
    }
}

/// Descent rate after the plan's end until touchdown [m/s].
const LANDING_SETTLE_RATE: f64 = 0.1;

/// Start of the first segment of `kind` on the plan's clock.
fn segment_start(plan: &Plan, kind: SegmentKind) -> Option<f64> {
    plan.segments()
        .iter()
        .find(|s| s.kind == kind)
        .map(|s| s.t0)
}

#[cfg(test)]
mod tests;
