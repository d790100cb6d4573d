//! The flight's phases along the plan, and moving between them (the plan, the stop
//! transition).

use super::plan_clock::PlanClock;
use super::stop::{self, Transition, OUTPUTS};
use crate::flatness::{Feasibility, FeedForwardMode, FlatOutputs, Plan, SegmentKind, Workspace};
use crate::vehicle::Vehicle;
use std::fmt;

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

/// The phase machine owns where the flight is: the phase and when it began, the plan's clock,
/// the operator's stop or step transition and its feasibility check, the touchdown, and where
/// an emergency or end-of-plan descent began.
pub(super) struct PhaseMachine {
    phase: Phase,
    /// When the phase began [s].
    since: f64,
    clock: PlanClock,
    /// The operator's stop (or step test) transition, and the check of its feasibility.
    stop: Transition,
    feasibility: Feasibility,
    /// When the feet touched down in a landing [s].
    touchdown: Option<f64>,
    /// Emergency landing start (x, z) [m].
    descent_from: [f64; 2],
    /// The stop is the operator's hold during a transfer: it ends at rest where it braked, and
    /// holds there until Land (or a failsafe) returns to the plan.
    holding: bool,
}

impl PhaseMachine {
    /// Disarmed at the start of `plan`.
    pub(super) fn new(vehicle: &Vehicle, plan: &Plan) -> Self {
        Self {
            phase: Phase::Disarmed,
            since: 0.0,
            clock: PlanClock::new(plan),
            stop: Transition::new(),
            feasibility: Feasibility::new(vehicle),
            touchdown: None,
            descent_from: [0.0; 2],
            holding: false,
        }
    }

    pub(super) fn phase(&self) -> Phase {
        self.phase
    }

    /// When the phase began [s].
    pub(super) fn since(&self) -> f64 {
        self.since
    }

    pub(super) fn clock(&self) -> &PlanClock {
        &self.clock
    }

    pub(super) fn clock_mut(&mut self) -> &mut PlanClock {
        &mut self.clock
    }

    /// Enters `phase` at `t` [s].
    pub(super) fn enter(&mut self, phase: Phase, t: f64) {
        self.phase = phase;
        self.since = t;
    }

    /// Moves within the plan to its segment `kind` (the phase keeps its start).
    pub(super) fn move_to(&mut self, kind: SegmentKind) {
        self.phase = Phase::Plan(kind);
    }

    /// The plan from its start again: the clock back at the take-off, no touchdown.
    pub(super) fn restart_plan(&mut self) {
        self.clock.restart();
        self.touchdown = None;
        self.holding = false;
    }

    /// The motors may spin.
    pub(super) fn flying(&self) -> bool {
        !matches!(self.phase, Phase::Disarmed | Phase::Cut)
    }

    /// The task or a step test runs: what the operator's Stop (and a landing) stops.
    pub(super) fn stoppable(&self) -> bool {
        matches!(self.phase, Phase::Plan(SegmentKind::Task) | Phase::StepTest)
    }

    /// A goto's transfer flies: what the operator's Stop (Esc, Hold) brakes and holds.
    pub(super) fn in_transfer(&self) -> bool {
        self.phase == Phase::Plan(SegmentKind::Transfer)
    }

    /// Braking or holding after a Stop during a transfer, until Land.
    pub(super) fn holding(&self) -> bool {
        self.holding && self.phase == Phase::Stopping
    }

    /// Unfolding, or holding at the task's start pose, before the task started.
    pub(super) fn before_task(&self) -> bool {
        self.phase == Phase::Plan(SegmentKind::Unfold) && !self.clock.task_started()
    }

    /// Holding in hover before folding, in a manual flight: where a step test may start.
    pub(super) fn holding_hover(&self) -> bool {
        self.phase == Phase::Plan(SegmentKind::Hover) && self.clock.holds_hover()
    }

    /// Whether the flight is free along the plan, where the thrust estimate learns: the
    /// unfold, the task, the hover, the fold, and the operator's transitions.
    pub(super) fn free_flight(&self) -> bool {
        matches!(
            self.phase,
            Phase::Plan(
                SegmentKind::Unfold | SegmentKind::Task | SegmentKind::Hover | SegmentKind::Fold
            ) | Phase::Stopping
                | Phase::StepTest
        )
    }

    /// The phases whose commands come from the controller and mixer (the divergence alarm
    /// watches them): the plan, the operator's transitions, the landings until the touchdown.
    pub(super) fn controlled(&self) -> bool {
        match self.phase {
            Phase::Plan(_) | Phase::Stopping | Phase::StepTest | Phase::EmergencyLand => true,
            Phase::Landed => self.touchdown.is_none(),
            _ => false,
        }
    }

    /// The feet are down after a landing.
    pub(super) fn touched_down(&self) -> bool {
        self.touchdown.is_some()
    }

    /// Whether the reference ramps in at `t` [s]: the task's first `ramp` [s], and the
    /// operator's transitions (Stop, a step test) while they move.
    pub(super) fn ramping(&self, t: f64, ramp: f64) -> bool {
        match self.phase {
            Phase::Plan(SegmentKind::Task) => self.clock.in_ramp(ramp),
            Phase::Stopping | Phase::StepTest => t <= self.stop.t0 + self.stop.duration,
            _ => false,
        }
    }

    /// Advances the plan's clock by `dt` [s] along `plan` and moves to its segment; true when
    /// it reached the plan's end (the caller lands).
    pub(super) fn advance_plan(&mut self, dt: f64, plan: &Plan) -> bool {
        match self.clock.advance(dt, plan) {
            Some(kind) => {
                self.move_to(kind);
                false
            }
            None => true,
        }
    }

    /// Whether the operator's transition has ended by `t` [s].
    pub(super) fn stop_done(&self, t: f64) -> bool {
        t >= self.stop.t0 + self.stop.duration
    }

    /// Back at the task's rest pose after a stop: on with the plan's hover.
    pub(super) fn resume_after_stop(&mut self, plan: &Plan) {
        self.clock.resume_hover();
        self.move_to(plan.segment_at(self.clock.t()).kind);
    }

    /// Watches a landing's touchdown at `t` [s] (a lift-off in an emergency landing forgets
    /// it); true when the feet have been down `auto_disarm` [s] (the caller disarms).
    pub(super) fn watch_touchdown(&mut self, t: f64, on_ground: bool, auto_disarm: f64) -> bool {
        if !matches!(self.phase, Phase::Landed | Phase::EmergencyLand) {
            return false;
        }
        match (on_ground, self.touchdown) {
            (true, None) => self.touchdown = Some(t),
            (false, _) if self.phase == Phase::EmergencyLand => self.touchdown = None,
            _ => {}
        }
        self.touchdown.is_some_and(|t0| t - t0 >= auto_disarm)
    }

    /// A descent begins from (x, z) [m].
    pub(super) fn land_from(&mut self, from: [f64; 2]) {
        self.descent_from = from;
    }

    /// The descent's reference at `t` [s]: (x, z) [m], down at `rate` [m/s] from where it
    /// began, since the phase began, to `floor` at the most.
    pub(super) fn descent(&self, t: f64, rate: f64, floor: f64) -> [f64; 2] {
        let z = (self.descent_from[1] + rate * (t - self.since)).min(floor);
        [self.descent_from[0], z]
    }

    /// The operator's transition's flat outputs at `t` [s] into `out`.
    pub(super) fn eval_stop(&self, t: f64, out: &mut FlatOutputs) {
        self.stop.eval(t, out);
    }

    /// Plans the C⁴ return at `t` [s] from the plan's reference to the task's rest pose;
    /// checks it for feasibility, lengthening it up to twice if needed (`ws` is scratch).
    pub(super) fn plan_stop(&mut self, t: f64, plan: &Plan, vehicle: &Vehicle, ws: &mut Workspace) {
        self.holding = false;
        plan.eval(self.clock.t(), &mut ws.flat);
        self.stop.set_start(&ws.flat);
        self.plan_return(t, plan, vehicle, ws);
    }

    /// From the remembered start at `t` [s], the return to the task's rest pose, checked for
    /// feasibility and lengthened up to twice if needed.
    fn plan_return(&mut self, t: f64, plan: &Plan, vehicle: &Vehicle, ws: &mut Workspace) {
        let mut duration = stop::DURATION;
        for _ in 0..3 {
            self.stop.plan(t, duration, plan.task());
            if self.stop_is_feasible(vehicle, ws) {
                break;
            }
            duration *= 1.5;
        }
    }

    /// Plans the operator's hold at `t` [s] during a transfer: a C⁴ braking transition from the
    /// plan's reference, at rest no further than the transfer's target, as short as is feasible
    /// ([`stop::BRAKE_DURATION`], lengthened up to three times); it holds there.
    pub(super) fn plan_hold(&mut self, t: f64, plan: &Plan, vehicle: &Vehicle, ws: &mut Workspace) {
        let segment = plan.segment_at(self.clock.t());
        plan.eval(segment.t0 + segment.duration, &mut ws.flat);
        let mut limit = [0.0; OUTPUTS];
        for (k, jet) in ws
            .flat
            .p
            .iter()
            .chain(ws.flat.q.iter())
            .take(OUTPUTS)
            .enumerate()
        {
            limit[k] = jet.d(0);
        }
        plan.eval(self.clock.t(), &mut ws.flat);
        self.stop.set_start(&ws.flat);
        let mut duration = stop::BRAKE_DURATION;
        for _ in 0..4 {
            self.stop.plan_brake(t, duration, &limit);
            if self.stop_is_feasible(vehicle, ws) {
                break;
            }
            duration *= 1.5;
        }
        self.holding = true;
    }

    /// From the hold at `t` [s], the C⁴ return to the task's rest pose (the goto's last
    /// target, where its fold starts) as a stop: the plan's hover follows.
    pub(super) fn plan_leave_hold(
        &mut self,
        t: f64,
        plan: &Plan,
        vehicle: &Vehicle,
        ws: &mut Workspace,
    ) {
        self.stop.eval(t, &mut ws.flat);
        self.stop.set_start(&ws.flat);
        self.plan_return(t, plan, vehicle, ws);
        self.holding = false;
    }

    /// Plans a step test at `t` [s]: a C⁴ transition of `duration` [s] from the plan's
    /// reference to `target`; whether it is feasible (`ws` is scratch).
    pub(super) fn plan_step(
        &mut self,
        t: f64,
        duration: f64,
        target: &[f64; OUTPUTS],
        plan: &Plan,
        vehicle: &Vehicle,
        ws: &mut Workspace,
    ) -> bool {
        plan.eval(self.clock.t(), &mut ws.flat);
        self.stop.set_start(&ws.flat);
        self.stop.plan_to(t, duration, target);
        self.stop_is_feasible(vehicle, ws)
    }

    /// Whether the planned transition is feasible for `vehicle` (dynamic nominal, 101 samples;
    /// `ws` is scratch).
    fn stop_is_feasible(&mut self, vehicle: &Vehicle, ws: &mut Workspace) -> bool {
        self.feasibility.reset();
        let steps = 100;
        let mut ok = true;
        for i in 0..=steps {
            let ts = self.stop.t0 + self.stop.duration * i as f64 / steps as f64;
            self.stop.eval(ts, &mut ws.flat);
            match crate::flatness::from_flat_outputs(vehicle, ts, FeedForwardMode::Dynamic, ws) {
                Ok(n) => self
                    .feasibility
                    .sample(vehicle, &n, &ws.links, &ws.thrusts_dynamic),
                Err(_) => ok = false,
            }
        }
        ok && self.feasibility.is_feasible()
    }
}
