//! The flight's phases along the plan, and moving between them (the plan, the stop
//! transition).

use super::{stop, Flight};
use crate::flatness::{FeedForwardMode, SegmentKind};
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

impl Flight {
    pub(super) fn enter(&mut self, phase: Phase, t: f64) {
        self.phase = phase;
        self.phase_start = t;
        // A hold in the new phase keeps the pose the arm has when it begins (hold.rs), and the
        // rotor lead never differentiates across a change of reference.
        self.reference.new_phase();
    }

    pub(super) fn start_plan(&mut self, t: f64) {
        self.plan_t = 0.0;
        self.touchdown = None;
        self.enter(Phase::Plan(SegmentKind::Takeoff), t);
    }

    /// Starts the C⁴ return from the current reference to the task's rest pose; checks it for
    /// feasibility, lengthening it up to twice if needed.
    pub(super) fn begin_stop(&mut self, t: f64) {
        // The stop's reference starts afresh (from the plan's pose, not a step test's target):
        // no rotor lead across it.
        self.reference.drop_lead();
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

    pub(super) fn stop_is_feasible(&mut self) -> bool {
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
}
