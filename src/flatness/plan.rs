//! A whole flight as one flat-output plan: take-off, unfold, the task, hover, fold, land; or,
//! for `goto`, take-off, unfold, the transfers to each target, hold, fold, land.
//!
//! Every segment but the task is a rest-to-rest transition `y = y_a + (y_b − y_a) s(τ)` with the
//! degree-9 smoothstep s, so the plan is C⁴ everywhere: take-off and landing get exact
//! feed-forward too.

use super::jet::JetN;
use super::trajectory::{
    smoothstep9, Envelope, FlatOutputs, Form, Sinusoid, Trajectory, SMOOTHSTEP9_PEAK_RATE,
};
use crate::vehicle::Vehicle;
use std::fmt;

/// A pose of the flat outputs at rest, in the base form: P0 (x, z) [m] and absolute link angles
/// [rad].
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub x0: f64,
    pub z0: f64,
    pub q: Vec<f64>,
}

impl Pose {
    /// The vehicle's rest pose on the ground at `x0` [m].
    pub fn rest(vehicle: &Vehicle, x0: f64) -> Self {
        Self {
            x0,
            z0: vehicle.rest.z0,
            q: vehicle.rest.q.iter().flatten().copied().collect(),
        }
    }
}

/// How fast the transitions may move. Defaults are gentle for a first flight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanParams {
    /// Peak vertical speed of take-off and landing [m/s], default 0.5.
    pub climb_speed: f64,
    /// Peak horizontal speed of transitions [m/s], default 0.5.
    pub speed: f64,
    /// Peak link angular rate of unfolding and folding [rad/s], default 1.0.
    pub arm_rate: f64,
    /// Hover between the task and folding [s], default 1.0.
    pub hover: f64,
    /// Shortest transition [s], default 1.0.
    pub min_segment: f64,
}

impl Default for PlanParams {
    fn default() -> Self {
        Self {
            climb_speed: 0.5,
            speed: 0.5,
            arm_rate: 1.0,
            hover: 1.0,
            min_segment: 1.0,
        }
    }
}

/// Flight phases of the plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentKind {
    Takeoff,
    Unfold,
    Task,
    /// A rest-to-rest transfer to a target (`goto`, [`super::transfer`]).
    Transfer,
    Hover,
    Fold,
    Land,
}

impl SegmentKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Takeoff => "takeoff",
            Self::Unfold => "unfold",
            Self::Task => "task",
            Self::Transfer => "transfer",
            Self::Hover => "hover",
            Self::Fold => "fold",
            Self::Land => "land",
        }
    }
}

impl fmt::Display for SegmentKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One segment on the plan's clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub kind: SegmentKind,
    /// Start [s] and length [s].
    pub t0: f64,
    pub duration: f64,
    motion: Motion,
}

#[derive(Debug, Clone, PartialEq)]
enum Motion {
    Transition { from: Pose, to: Pose },
    Task,
}

impl Segment {
    /// The poses a rest-to-rest segment goes from and to; `None` for the task.
    pub fn endpoints(&self) -> Option<(&Pose, &Pose)> {
        match &self.motion {
            Motion::Transition { from, to } => Some((from, to)),
            Motion::Task => None,
        }
    }
}

/// Why a flight plan cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("a flight plan needs the task to start at rest (ramp > 0): a pure sine (ramp = 0) starts moving and cannot be joined to the take-off")]
    TaskStartsMoving,
    #[error("a pose of the plan has {got} link angles, the vehicle has {expected} links")]
    PoseSize { got: usize, expected: usize },
    #[error("plan parameter `{0}` must be positive and finite")]
    BadParam(&'static str),
    #[error("a transfer plan needs at least one transfer")]
    NoTransfer,
    #[error("transfer {0}'s duration must be positive and finite")]
    BadTransfer(usize),
}

/// A sequence of segments covering [0, duration].
///
/// A plan built from transfers ([`Plan::transfers`], [`Plan::transfer_only`]) has no task
/// segment: its [`Plan::task`] is the stationary hold at the last transfer's pose (every
/// amplitude zero), and its [`Plan::task_start`] the start of the first transfer.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    segments: Vec<Segment>,
    task: Trajectory,
    /// Start of the task (or of the first transfer) on the plan's clock [s].
    task_start: f64,
}

impl Plan {
    /// The task alone, from t = 0 (what `nominal` prints without `--plan`).
    pub fn task_only(task: Trajectory) -> Self {
        let duration = task.total();
        Self {
            segments: vec![Segment {
                kind: SegmentKind::Task,
                t0: 0.0,
                duration,
                motion: Motion::Task,
            }],
            task,
            task_start: 0.0,
        }
    }

    /// A whole flight from the `ground` pose: take-off to the task's altitude, unfold to its start,
    /// the task, hover, fold and return above the take-off point, land.
    pub fn flight(
        vehicle: &Vehicle,
        task: Trajectory,
        ground: &Pose,
        params: &PlanParams,
    ) -> Result<Self, PlanError> {
        check_pose(vehicle, ground)?;
        params.check()?;
        if task.envelope.ramp <= 0.0 {
            return Err(PlanError::TaskStartsMoving);
        }
        let start = task_pose(vehicle, &task, 0.0);
        let end = task_pose(vehicle, &task, task.total());
        let middle = vec![(SegmentKind::Task, Motion::Task, task.total())];
        let parts = around(ground, &start, middle, &end, params.hover, params);
        Ok(Self::assemble(parts, task, SegmentKind::Task))
    }

    /// A whole `goto` flight from the `ground` pose: take-off to the altitude of `start`, unfold
    /// to `start` (a hover pose), then each transfer in turn, rest to rest, to `legs[i].0` in
    /// `legs[i].1` seconds, hold the last pose for `hold` [s], fold and return above the take-off
    /// point, land. Take-off, unfold, fold and landing are paced by `params` as in
    /// [`Plan::flight`]; the transfers keep the durations given (the planner's shortest,
    /// [`super::transfer`]).
    pub fn transfers(
        vehicle: &Vehicle,
        ground: &Pose,
        start: &Pose,
        legs: &[(Pose, f64)],
        hold: f64,
        params: &PlanParams,
    ) -> Result<Self, PlanError> {
        check_pose(vehicle, ground)?;
        check_pose(vehicle, start)?;
        params.check()?;
        if !(hold.is_finite() && hold >= 0.0) {
            return Err(PlanError::BadParam("hold"));
        }
        let Some((end, _)) = legs.last() else {
            return Err(PlanError::NoTransfer);
        };
        for (i, (pose, d)) in legs.iter().enumerate() {
            check_pose(vehicle, pose)?;
            if !(d.is_finite() && *d > 0.0) {
                return Err(PlanError::BadTransfer(i + 1));
            }
        }
        let mut middle = Vec::with_capacity(legs.len());
        let mut from = start;
        for (to, d) in legs {
            middle.push((SegmentKind::Transfer, go(from, to), *d));
            from = to;
        }
        let parts = around(ground, start, middle, end, hold, params);
        Ok(Self::assemble(
            parts,
            hold_task(end, hold),
            SegmentKind::Transfer,
        ))
    }

    /// One rest-to-rest transfer from `from` to `to` in `duration` [s], from t = 0 (what the
    /// planner checks, and what a preview draws). Before 0 and after the end it holds its poses.
    ///
    /// ```
    /// # use pam_station::flatness::{FlatOutputs, Plan, Pose};
    /// let a = Pose { x0: 0.0, z0: -1.0, q: vec![0.0, 0.0] };
    /// let b = Pose { x0: 0.5, z0: -1.0, q: vec![0.0, 0.0] };
    /// let plan = Plan::transfer_only(&a, &b, 2.0);
    /// let mut out = FlatOutputs::new(2);
    /// plan.eval(1.0, &mut out);
    /// assert!((out.p[0].v() - 0.25).abs() < 1e-12); // half-way at mid-time (smoothstep symmetry)
    /// ```
    pub fn transfer_only(from: &Pose, to: &Pose, duration: f64) -> Self {
        Self::assemble(
            vec![(SegmentKind::Transfer, go(from, to), duration)],
            hold_task(to, 0.0),
            SegmentKind::Transfer,
        )
    }

    /// Lays `parts` end to end from t = 0; the task starts at the first part of `first`.
    fn assemble(
        parts: Vec<(SegmentKind, Motion, f64)>,
        task: Trajectory,
        first: SegmentKind,
    ) -> Self {
        let mut t = 0.0;
        let mut task_start = None;
        let segments = parts
            .into_iter()
            .map(|(kind, motion, duration)| {
                if kind == first && task_start.is_none() {
                    task_start = Some(t);
                }
                let seg = Segment {
                    kind,
                    t0: t,
                    duration,
                    motion,
                };
                t += duration;
                seg
            })
            .collect();
        Self {
            segments,
            task,
            task_start: task_start.unwrap_or(0.0),
        }
    }

    /// Total length [s].
    pub fn duration(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.t0 + s.duration)
    }

    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn task(&self) -> &Trajectory {
        &self.task
    }

    /// Start of the task on the plan's clock [s].
    pub fn task_start(&self) -> f64 {
        self.task_start
    }

    /// P0's altitude at the end of the plan [m].
    pub fn eval_z_end(&self) -> f64 {
        match self.segments.last().map(|s| &s.motion) {
            Some(Motion::Transition { to, .. }) => to.z0,
            _ => self.task.z.offset,
        }
    }

    /// The segment active at `t` (clamped to the first and last).
    pub fn segment_at(&self, t: f64) -> &Segment {
        let i = self
            .segments
            .partition_point(|s| s.t0 <= t)
            .saturating_sub(1);
        &self.segments[i]
    }

    /// The flat outputs at plan time `t` (allocation-free). Before 0 and after the end, the plan
    /// holds its first and last pose.
    pub fn eval(&self, t: f64, out: &mut FlatOutputs) {
        let seg = self.segment_at(t);
        match &seg.motion {
            Motion::Task => self.task.eval(t - seg.t0, out),
            Motion::Transition { from, to } => {
                out.form = Form::Base;
                transition(seg, from, to, t, &mut out.p, &mut out.q);
                if let Some(h) = &mut out.high {
                    transition(seg, from, to, t, &mut h.p, &mut h.q);
                }
            }
        }
    }
}

/// A rest-to-rest transition from `from` to `to`.
fn go(from: &Pose, to: &Pose) -> Motion {
    Motion::Transition {
        from: from.clone(),
        to: to.clone(),
    }
}

/// The segments of a flight around its `middle` (the task, or the transfers): take-off from
/// `ground` to the altitude of `start`, unfold to `start`, the middle, hover `hover` [s] at
/// `end`, fold and return above the take-off point, land. The transitions are paced by
/// `params`.
fn around(
    ground: &Pose,
    start: &Pose,
    middle: Vec<(SegmentKind, Motion, f64)>,
    end: &Pose,
    hover: f64,
    params: &PlanParams,
) -> Vec<(SegmentKind, Motion, f64)> {
    let lifted = Pose {
        x0: ground.x0,
        z0: start.z0,
        q: ground.q.clone(),
    };
    let above_ground = Pose {
        x0: ground.x0,
        z0: end.z0,
        q: ground.q.clone(),
    };
    let dur = |a: &Pose, b: &Pose| transition_time(a, b, params);
    let mut parts = vec![
        (
            SegmentKind::Takeoff,
            go(ground, &lifted),
            dur(ground, &lifted),
        ),
        (SegmentKind::Unfold, go(&lifted, start), dur(&lifted, start)),
    ];
    parts.extend(middle);
    if hover > 0.0 {
        parts.push((SegmentKind::Hover, go(end, end), hover));
    }
    parts.push((
        SegmentKind::Fold,
        go(end, &above_ground),
        dur(end, &above_ground),
    ));
    parts.push((
        SegmentKind::Land,
        go(&above_ground, ground),
        dur(&above_ground, ground),
    ));
    parts
}

/// A rest-to-rest transition's flat outputs at plan time `t`, as jets of any order.
fn transition<const N: usize>(
    seg: &Segment,
    from: &Pose,
    to: &Pose,
    t: f64,
    p: &mut [JetN<N>; 2],
    q: &mut [JetN<N>],
) {
    let s = smoothstep9(JetN::affine(
        (t - seg.t0) / seg.duration,
        1.0 / seg.duration,
    ));
    let lerp = |a: f64, b: f64| JetN::constant(a) + s.scale(b - a);
    *p = [lerp(from.x0, to.x0), lerp(from.z0, to.z0)];
    for (o, (a, b)) in q.iter_mut().zip(from.q.iter().zip(&to.q)) {
        *o = lerp(*a, *b);
    }
}

impl PlanParams {
    /// Every pace positive and finite, the hover not negative.
    fn check(&self) -> Result<(), PlanError> {
        for (name, v) in [
            ("climb_speed", self.climb_speed),
            ("speed", self.speed),
            ("arm_rate", self.arm_rate),
            ("min_segment", self.min_segment),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PlanError::BadParam(name));
            }
        }
        if !(self.hover.is_finite() && self.hover >= 0.0) {
            return Err(PlanError::BadParam("hover"));
        }
        Ok(())
    }
}

/// A pose with one angle per link of `vehicle`.
fn check_pose(vehicle: &Vehicle, pose: &Pose) -> Result<(), PlanError> {
    let n = vehicle.link_count();
    if pose.q.len() != n {
        return Err(PlanError::PoseSize {
            got: pose.q.len(),
            expected: n,
        });
    }
    Ok(())
}

/// The stationary "task" of a plan without one: `pose` held for `duration` [s], every
/// amplitude zero.
fn hold_task(pose: &Pose, duration: f64) -> Trajectory {
    Trajectory::still(
        "hold",
        pose,
        Envelope {
            ramp: 0.0,
            duration,
        },
    )
}

impl Trajectory {
    /// A task that holds `pose` (every amplitude zero) over `envelope`: a goto's final hold, a
    /// step test's hover.
    pub fn still(name: &str, pose: &Pose, envelope: Envelope) -> Self {
        let still = |offset: f64| Sinusoid {
            offset,
            amplitude: 0.0,
            omega: 0.0,
            phase: 0.0,
        };
        Trajectory {
            name: name.into(),
            form: Form::Base,
            envelope,
            x: still(pose.x0),
            z: still(pose.z0),
            q: pose.q.iter().map(|q| still(*q)).collect(),
        }
    }
}

/// The task's pose at task time `t`, converted to the base form.
fn task_pose(vehicle: &Vehicle, task: &Trajectory, t: f64) -> Pose {
    let mut out = FlatOutputs::new(vehicle.link_count());
    task.eval(t, &mut out);
    let q: Vec<f64> = out.q.iter().map(|j| j.v()).collect();
    let sc: Vec<_> = out.q.iter().map(|j| j.sin_cos()).collect();
    let p0 = out.base_position(vehicle, &sc);
    Pose {
        x0: p0[0].v(),
        z0: p0[1].v(),
        q,
    }
}

/// Length of a rest-to-rest transition so that no output exceeds its peak rate.
fn transition_time(a: &Pose, b: &Pose, p: &PlanParams) -> f64 {
    let vertical = (b.z0 - a.z0).abs() / p.climb_speed;
    let horizontal = (b.x0 - a.x0).abs() / p.speed;
    let arm =
        a.q.iter()
            .zip(&b.q)
            .map(|(x, y)| (y - x).abs() / p.arm_rate)
            .fold(0.0, f64::max);
    let t = (SMOOTHSTEP9_PEAK_RATE * vertical.max(horizontal).max(arm)).max(p.min_segment);
    // Whole tenths of a second, so that samples at the usual rates land on segment joins.
    (t / SEGMENT_QUANTUM).ceil() * SEGMENT_QUANTUM
}

/// Transitions last a whole number of these [s].
const SEGMENT_QUANTUM: f64 = 0.1;
