//! A whole flight as one flat-output plan: take-off, unfold, the task, hover, fold, land.
//!
//! Every segment but the task is a rest-to-rest transition `y = y_a + (y_b − y_a) s(τ)` with the
//! degree-9 smoothstep s, so the plan is C⁴ everywhere: take-off and landing get exact
//! feed-forward too.

use super::jet::JetN;
use super::trajectory::{smoothstep9, FlatOutputs, Form, Trajectory, SMOOTHSTEP9_PEAK_RATE};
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

/// Why a flight plan cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("a flight plan needs the task to start at rest (ramp > 0): a pure sine (ramp = 0) starts moving and cannot be joined to the take-off")]
    TaskStartsMoving,
    #[error("the ground pose has {got} link angles, the vehicle has {expected} links")]
    PoseSize { got: usize, expected: usize },
    #[error("plan parameter `{0}` must be positive and finite")]
    BadParam(&'static str),
}

/// A sequence of segments covering [0, duration].
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    segments: Vec<Segment>,
    task: Trajectory,
    /// Start of the task on the plan's clock [s].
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
        let n = vehicle.link_count();
        if ground.q.len() != n {
            return Err(PlanError::PoseSize {
                got: ground.q.len(),
                expected: n,
            });
        }
        for (name, v) in [
            ("climb_speed", params.climb_speed),
            ("speed", params.speed),
            ("arm_rate", params.arm_rate),
            ("min_segment", params.min_segment),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(PlanError::BadParam(name));
            }
        }
        if !(params.hover.is_finite() && params.hover >= 0.0) {
            return Err(PlanError::BadParam("hover"));
        }
        if task.envelope.ramp <= 0.0 {
            return Err(PlanError::TaskStartsMoving);
        }
        let start = task_pose(vehicle, &task, 0.0);
        let end = task_pose(vehicle, &task, task.total());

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
        let go = |from: &Pose, to: &Pose| Motion::Transition {
            from: from.clone(),
            to: to.clone(),
        };
        let mut parts = vec![
            (
                SegmentKind::Takeoff,
                go(ground, &lifted),
                dur(ground, &lifted),
            ),
            (
                SegmentKind::Unfold,
                go(&lifted, &start),
                dur(&lifted, &start),
            ),
            (SegmentKind::Task, Motion::Task, task.total()),
        ];
        if params.hover > 0.0 {
            parts.push((SegmentKind::Hover, go(&end, &end), params.hover));
        }
        parts.push((
            SegmentKind::Fold,
            go(&end, &above_ground),
            dur(&end, &above_ground),
        ));
        parts.push((
            SegmentKind::Land,
            go(&above_ground, ground),
            dur(&above_ground, ground),
        ));
        let mut t = 0.0;
        let mut task_start = 0.0;
        let segments = parts
            .into_iter()
            .map(|(kind, motion, duration)| {
                if kind == SegmentKind::Task {
                    task_start = t;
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
        Ok(Self {
            segments,
            task,
            task_start,
        })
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
