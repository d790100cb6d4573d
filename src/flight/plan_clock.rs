//! The plan's clock: where along the flight plan the reference is, and the operator's gates on
//! it (a manual flight holds at the task's start and before folding).

use crate::flatness::{Plan, SegmentKind};

/// The plan clock owns the plan time, the plan times it holds at (the task's start, the hover
/// after it, the fold), and what the operator has asked of it: the whole plan without pauses
/// (`auto`), the task started, the landing requested.
pub(super) struct PlanClock {
    /// Plan time [s]: advances with the loop's clock, except while holding.
    t: f64,
    /// Plan times of the task's start, the hover after it and the fold [s].
    task_t0: f64,
    hover_t0: f64,
    fold_t0: f64,
    /// Fly the plan without pauses (OperatorCommand::Fly).
    auto: bool,
    task_started: bool,
    land_requested: bool,
}

impl PlanClock {
    /// At the plan's start, its hold times from its segments.
    pub(super) fn new(plan: &Plan) -> Self {
        Self {
            t: 0.0,
            task_t0: plan.task_start(),
            hover_t0: segment_start(plan, SegmentKind::Hover)
                .unwrap_or(plan.task_start() + plan.task().total()),
            fold_t0: segment_start(plan, SegmentKind::Fold).unwrap_or(plan.duration()),
            auto: false,
            task_started: false,
            land_requested: false,
        }
    }

    /// Plan time [s].
    pub(super) fn t(&self) -> f64 {
        self.t
    }

    /// Plan time of the task's start [s].
    #[cfg(test)]
    pub(super) fn task_t0(&self) -> f64 {
        self.task_t0
    }

    /// Whether the plan flies without pauses.
    pub(super) fn auto(&self) -> bool {
        self.auto
    }

    /// Whether the task has started.
    pub(super) fn task_started(&self) -> bool {
        self.task_started
    }

    /// Arming: a flight of the whole plan without pauses (`auto`), or a manual one; nothing
    /// started or requested yet.
    pub(super) fn arm(&mut self, auto: bool) {
        self.auto = auto;
        self.task_started = false;
        self.land_requested = false;
    }

    /// Back to the plan's start (the take-off).
    pub(super) fn restart(&mut self) {
        self.t = 0.0;
    }

    /// The operator's StartTask: the clock goes on past the task's start.
    pub(super) fn start_task(&mut self) {
        self.task_started = true;
    }

    /// The operator's Land: the clock goes on past the fold.
    pub(super) fn request_land(&mut self) {
        self.land_requested = true;
    }

    /// A failsafe's landing along the plan: no more pauses, on to the fold.
    pub(super) fn land_along_plan(&mut self) {
        self.land_requested = true;
        self.auto = true;
    }

    /// Straight to the fold (from the task's start pose, which is also its end pose).
    pub(super) fn fold_now(&mut self) {
        self.t = self.fold_t0;
    }

    /// Back at the task's rest pose after a stop: on to the plan's hover.
    pub(super) fn resume_hover(&mut self) {
        self.t = self.hover_t0;
    }

    /// Whether the clock would hold in the hover before folding (a manual flight, no landing
    /// requested yet): where a step test may start.
    pub(super) fn holds_hover(&self) -> bool {
        !self.auto && !self.land_requested
    }

    /// Whether the task's reference is still ramping in (`ramp` [s] after its start).
    pub(super) fn in_ramp(&self, ramp: f64) -> bool {
        self.t <= self.task_t0 + ramp
    }

    /// Advances by `dt` [s] along `plan`, holding where a manual flight waits: at the task's
    /// start until StartTask, and before folding until Land. The segment the clock is in then
    /// (the unfold while holding at the task's start, the hover while holding before folding);
    /// `None` when it reached the plan's end (where it stays).
    pub(super) fn advance(&mut self, dt: f64, plan: &Plan) -> Option<SegmentKind> {
        let mut next = self.t + dt;
        // Manual flights hold at the task's start until StartTask, and before folding until
        // Land.
        if !self.auto && !self.task_started && !self.land_requested {
            next = next.min(self.task_t0);
        }
        if !self.auto && !self.land_requested && self.t <= self.fold_t0 {
            next = next.min(self.fold_t0);
        }
        self.t = next;
        if self.t >= plan.duration() {
            self.t = plan.duration();
            None
        } else if !self.auto && !self.task_started && !self.land_requested && self.t >= self.task_t0
        {
            // Holding at the end of the unfold, at the task's start pose.
            Some(SegmentKind::Unfold)
        } else if !self.auto && !self.land_requested && self.t >= self.fold_t0 {
            // Holding in hover before folding.
            Some(SegmentKind::Hover)
        } else {
            Some(plan.segment_at(self.t).kind)
        }
    }
}

/// Start of the first segment of `kind` on the plan's clock.
fn segment_start(plan: &Plan, kind: SegmentKind) -> Option<f64> {
    plan.segments()
        .iter()
        .find(|s| s.kind == kind)
        .map(|s| s.t0)
}
