//! A step test flown and predicted (`tune --step … --fly`, issue 30, "Tune by looking"): the
//! loops and their steps, the hover a step starts from, the operator's commands that fly it,
//! the response read back from the record, and the prediction of the same model
//! ([`crate::analysis::step`]).

use crate::analysis::step::{self as predict, StepMetrics, StepResponse, StepSpec};
use crate::analysis::{AnalysisError, LoopConfig};
use crate::flatness::{Envelope, Trajectory};
use crate::flight::OperatorCommand;
use crate::telemetry::Record;
use crate::vehicle::{Gains, Vehicle};

/// The loop a step test steps, as `tune --step` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepLoop {
    /// P0's x [m].
    X,
    /// P0's z [m] (NED: a positive step goes down).
    Z,
    /// Link k's absolute angle q_k (0-based; `q1` is link 0) [rad].
    Link(usize),
}

/// P0's altitude of the hover a step starts from [m] (NED), as the analysis's hover.
pub const HOVER_Z: f64 = -1.0;
/// Hovering before the step, after the take-off and the unfold [s].
pub const SETTLE_BEFORE_S: f64 = 2.0;
/// The response measured after the step, before the landing [s].
pub const WINDOW_S: f64 = 5.0;
/// When the step flight arms, after the loop starts [s]: a serial link's streams (the arm
/// bus's first readings, the board's IMU) are fresh by then, as the window's operator finds
/// them.
pub const ARM_AT_S: f64 = 1.0;

impl StepLoop {
    /// `x`, `z`, `q1`, `q2` …; `pitch` is named but not flown yet.
    pub fn parse(name: &str, vehicle: &Vehicle) -> Result<Self, String> {
        let n = vehicle.link_count();
        let links = || {
            if n == 1 {
                "q1".to_string()
            } else {
                format!("q1 … q{n}")
            }
        };
        match name {
            "x" => Ok(Self::X),
            "z" => Ok(Self::Z),
            "pitch" => Err(
                "a pitch step (the position loop's output held) is not flown yet; \
                 step x, z or a link angle"
                    .into(),
            ),
            _ => match name.strip_prefix('q').and_then(|k| k.parse::<usize>().ok()) {
                Some(k) if (1..=n).contains(&k) => Ok(Self::Link(k - 1)),
                _ => Err(format!(
                    "`{name}` is not a loop of this vehicle: x, z or {}",
                    links()
                )),
            },
        }
    }

    /// The flight's step-test output: 0 = x, 1 = z, 2 + k = link k's absolute angle.
    pub fn output(self) -> usize {
        match self {
            Self::X => 0,
            Self::Z => 1,
            Self::Link(k) => 2 + k,
        }
    }

    /// As `--step` names it.
    pub fn name(self) -> String {
        match self {
            Self::X => "x".into(),
            Self::Z => "z".into(),
            Self::Link(k) => format!("q{}", k + 1),
        }
    }

    /// The step the issue sets [m or rad]: 5 cm for x and z, 10° for a link angle.
    pub fn default_step(self) -> f64 {
        match self {
            Self::X | Self::Z => 0.05,
            Self::Link(_) => 10f64.to_radians(),
        }
    }

    /// Whether the step is an angle (shown in degrees, computed in radians).
    pub fn is_angle(self) -> bool {
        matches!(self, Self::Link(_))
    }
}

/// The hover a step starts from: P0 at (0, [`HOVER_Z`]), every link hanging straight down
/// (as [`super::stability::hover_point`]), held for [`SETTLE_BEFORE_S`] after its ramp.
pub fn hover_task(vehicle: &Vehicle) -> Trajectory {
    let pose = crate::flatness::Pose {
        x0: 0.0,
        z0: HOVER_Z,
        q: vec![0.0; vehicle.link_count()],
    };
    let envelope = Envelope {
        ramp: 0.5,
        duration: SETTLE_BEFORE_S,
    };
    Trajectory::still("step-hover", &pose, envelope)
}

/// The step the flight and the prediction share: from [`hover_task`]'s pose.
pub fn spec(vehicle: &Vehicle, which: StepLoop, delta: f64) -> StepSpec {
    StepSpec {
        z0: HOVER_Z,
        q: vec![0.0; vehicle.link_count()],
        output: which.output(),
        delta,
    }
}

/// The prediction over [`WINDOW_S`] on the loop configuration of the model flown.
pub fn prediction(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    which: StepLoop,
    delta: f64,
) -> Result<StepResponse, AnalysisError> {
    predict::predict(vehicle, gains, cfg, &spec(vehicle, which, delta), WINDOW_S)
}

/// The operator's commands of a manual step flight on `plan` (of [`hover_task`]), at the
/// loop's ticks (`rate` [Hz]): arm at [`ARM_AT_S`]; take off after the spool-up (`spool_up` [s]); start the
/// hover "task" once at its pose; step once in the plan's hover; land [`WINDOW_S`] later.
/// Each waits 0.5 s beyond the plan's time for it, so that a phase is never missed. Also the
/// loop time of the step [s].
pub fn schedule(
    plan: &crate::flatness::Plan,
    spool_up: f64,
    rate: f64,
    which: StepLoop,
    delta: f64,
) -> (Vec<(u64, OperatorCommand)>, f64) {
    let tick = |t: f64| (t * rate).round() as u64;
    let take_off = ARM_AT_S + spool_up + 0.5;
    let start_task = take_off + plan.task_start() + 0.5;
    let step = start_task + plan.task().total() + 1.0;
    let land = step + WINDOW_S;
    let commands = vec![
        (tick(ARM_AT_S), OperatorCommand::Arm),
        (tick(take_off), OperatorCommand::TakeOff),
        (tick(start_task), OperatorCommand::StartTask),
        (
            tick(step),
            OperatorCommand::Step {
                output: which.output(),
                delta,
                duration: 0.0,
            },
        ),
        (tick(land), OperatorCommand::Land),
    ];
    (commands, step)
}

/// The flown response in `record`: the stepped output over the step-test phase, timed from its
/// first row, as its change from the row before. The ground truth where the record has it (the
/// simulator, the HIL's truth), else the station's estimate. `None` when no step was flown.
pub fn measured(record: &Record, vehicle: &Vehicle, which: StepLoop) -> Option<StepResponse> {
    let t = record.values("t")?;
    let rows: Vec<usize> = (0..record.len())
        .filter(|&k| record.text("phase", k) == Some("step-test"))
        .collect();
    let first = *rows.first()?;
    let truth = record
        .values("true_x0")
        .is_some_and(|v| v[first].is_finite());
    let name = |c: &str| {
        if truth {
            format!("true_{c}")
        } else {
            c.to_string()
        }
    };
    let value = |k: usize| -> Option<f64> {
        match which {
            StepLoop::X => record.values(&name("x0")).map(|v| v[k]),
            StepLoop::Z => record.values(&name("z0")).map(|v| v[k]),
            StepLoop::Link(link) => {
                let theta0 = record.values(&name("theta0"))?[k];
                let mut theta = Vec::with_capacity(vehicle.link_count());
                for (a, arm) in vehicle.arms.iter().enumerate() {
                    for l in 0..arm.links.len() {
                        theta.push(record.values(&name(&format!("theta_{}_{}", a + 1, l + 1)))?[k]);
                    }
                }
                let mut q = vec![0.0; theta.len()];
                vehicle.absolute_from_relative(theta0, &theta, &mut q);
                q.get(link).copied()
            }
        }
    };
    let y0 = value(first.checked_sub(1)?)?;
    let mut out = StepResponse {
        t: Vec::with_capacity(rows.len()),
        y: Vec::with_capacity(rows.len()),
    };
    for k in rows {
        let v = value(k)?;
        if v.is_finite() {
            out.t.push(t[k] - t[first]);
            out.y.push(v - y0);
        }
    }
    Some(out)
}

/// A step test's outcome: predicted against measured.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    pub which: StepLoop,
    /// The step [m or rad].
    pub delta: f64,
    pub predicted: StepMetrics,
    pub measured: Option<StepMetrics>,
    /// The disagreement in words, when they disagree.
    pub disagreement: Option<String>,
}

impl StepReport {
    pub fn new(
        which: StepLoop,
        delta: f64,
        predicted: &StepResponse,
        measured: Option<&StepResponse>,
    ) -> Self {
        let p = predict::metrics(&predicted.t, &predicted.y, delta);
        let m = measured.map(|r| predict::metrics(&r.t, &r.y, delta));
        Self {
            which,
            delta,
            predicted: p,
            measured: m,
            disagreement: m.and_then(|m| predict::disagreement(&p, &m)),
        }
    }

    /// `tune --step --json`: `{"loop", "step", "predicted": {"rise_time_s", "overshoot",
    /// "settling_time_s"}, "measured": {…}}`, the overshoot as a fraction of the step, the step in
    /// the loop's unit (m, or degrees for an angle), times `null` when not reached.
    pub fn json(&self) -> serde_json::Value {
        let m = |m: &StepMetrics| {
            serde_json::json!({
                "rise_time_s": m.rise_time,
                "overshoot": m.overshoot,
                "settling_time_s": m.settling_time,
            })
        };
        let step = if self.which.is_angle() {
            self.delta.to_degrees()
        } else {
            self.delta
        };
        let mut v = serde_json::json!({
            "loop": self.which.name(),
            "step": step,
            "step_unit": if self.which.is_angle() { "deg" } else { "m" },
            "predicted": m(&self.predicted),
        });
        if let Some(measured) = &self.measured {
            v["measured"] = m(measured);
            v["agrees"] = serde_json::Value::Bool(self.disagreement.is_none());
        }
        v
    }
}
