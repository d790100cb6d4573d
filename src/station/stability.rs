//! The closed-loop analysis as the station uses it: which loop configuration a simulation model
//! (or the hardware) means, which operating point, the arming check, and the gain design.

use crate::analysis::{
    self, analyse, design::Scenario, Analysis, AnalysisError, DesignReport, DesignTargets,
    LoopConfig, OperatingPoint,
};
use crate::flatness::{FeedForwardMode, Plan, Trajectory};
use crate::link::StatePath;
use crate::sim::{realistic, ModelKind};
use crate::vehicle::{Gains, Vehicle};

use super::setup::DEFAULT_RATES;

/// The loop configuration a model means (CONVENTIONS §2, §5): the ideal model's exact
/// actuators, or the realistic lags (rotors from the vehicle file, the servos' response and
/// inner loop), the +6 cm offset and the state path's latency. The hardware is analysed as the
/// realistic model.
pub fn loop_config(vehicle: &Vehicle, model: ModelKind, state: StatePath) -> LoopConfig {
    let mut c = LoopConfig::ideal(DEFAULT_RATES.0, DEFAULT_RATES.1);
    if model == ModelKind::Realistic {
        c.plant.rotor_lag = vehicle.rotors.time_constant;
        c.plant.servo_lag = realistic::SERVO_TIME_CONSTANT;
        c.plant.servo_inner_lag = realistic::SERVO_INNER_TIME_CONSTANT;
        c.plant.servo_integral_rate = realistic::SERVO_INTEGRAL_RATE;
        c.plant.attachment_offset_z = realistic::ATTACHMENT_OFFSET_Z;
        c.latency = match state {
            StatePath::Sim => realistic::STATE_LATENCY,
            // The camera's latency; the UKF's IMU propagation shortens the effective one.
            StatePath::Mocap => realistic::MOCAP_LATENCY,
        };
    }
    c
}

/// One line describing a configuration, for reports.
pub fn describe_config(c: &LoopConfig) -> String {
    if c.plant.rotor_lag == 0.0 && c.latency == 0.0 {
        format!(
            "ideal actuators, no latency, {:.0}/{:.0} Hz",
            c.prop_rate, c.arm_rate
        )
    } else {
        format!(
            "rotor lag {:.0} ms, servo lag {:.0} ms, state latency {:.0} ms, offset {:+.0} cm, {:.0}/{:.0} Hz",
            c.plant.rotor_lag * 1e3,
            c.plant.servo_lag * 1e3,
            c.latency * 1e3,
            c.plant.attachment_offset_z * 100.0,
            c.prop_rate,
            c.arm_rate
        )
    }
}

/// Hover at 1 m with the task's start pose (its offsets), or the arm hanging straight down.
pub fn hover_point(
    vehicle: &Vehicle,
    task: Option<&Trajectory>,
    mode: FeedForwardMode,
) -> Result<OperatingPoint, AnalysisError> {
    match task {
        Some(t) => {
            let plan = Plan::task_only(t.clone());
            OperatingPoint::on_plan(vehicle, &plan, 0.0, mode)
        }
        None => OperatingPoint::hover(vehicle, -1.0, &vec![0.0; vehicle.link_count()], mode),
    }
}

/// The analysis of `gains` in hover on `model`.
pub fn analyse_hover(
    vehicle: &Vehicle,
    gains: &Gains,
    model: ModelKind,
    state: StatePath,
    task: Option<&Trajectory>,
) -> Result<(Analysis, LoopConfig, OperatingPoint), AnalysisError> {
    let cfg = loop_config(vehicle, model, state);
    let op = hover_point(vehicle, task, FeedForwardMode::Dynamic)?;
    let a = analyse(vehicle, gains, &cfg, &op)?;
    Ok((a, cfg, op))
}

/// Instants of a plan worth checking: the task's start and every eighth of its period over one
/// period of the oscillation (frozen-time linearisation).
pub fn task_instants(plan: &Plan) -> Vec<f64> {
    let task = plan.task();
    let omega = task
        .q
        .iter()
        .map(|s| s.omega)
        .chain([task.x.omega, task.z.omega])
        .fold(0.0, f64::max);
    let period = if omega > 0.0 {
        std::f64::consts::TAU / omega
    } else {
        1.0
    };
    let t0 = plan.task_start() + task.envelope.ramp;
    (0..8).map(|i| t0 + period * i as f64 / 8.0).collect()
}

/// The task's worst instant: the analysis with the least damping over [`task_instants`].
pub fn worst_instant(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    plan: &Plan,
    mode: FeedForwardMode,
) -> Result<(f64, Analysis), AnalysisError> {
    let mut worst: Option<(f64, Analysis)> = None;
    for t in task_instants(plan) {
        let op = OperatingPoint::on_plan(vehicle, plan, t, mode)?;
        let a = analyse(vehicle, gains, cfg, &op)?;
        let z = a.least_damped().map(|m| m.damping).unwrap_or(1.0);
        let worse = match &worst {
            Some((_, w)) => z < w.least_damped().map(|m| m.damping).unwrap_or(1.0),
            None => true,
        };
        if worse {
            worst = Some((t, a));
        }
    }
    worst.ok_or_else(|| AnalysisError::Nominal("the plan has no task".into()))
}

/// Least damping a flight may arm with, and below which an edit in flight asks first.
pub const MIN_SAFE_DAMPING: f64 = 0.05;

/// Why a flight may not arm: readiness's findings, then the closed loop's stability refusal
/// of `setup`'s gains on `plant` (the vehicle as built; `None`: the setup's) when `check`
/// names the model and state path. The one place both front-ends compose them.
pub fn arming_findings(
    mut not_ready: Vec<String>,
    setup: &super::FlightSetup,
    plant: Option<&Vehicle>,
    check: Option<(ModelKind, StatePath)>,
) -> Vec<String> {
    if let Some((model, state)) = check {
        not_ready.extend(arming_refusal(
            plant.unwrap_or(&setup.vehicle),
            &setup.gains,
            model,
            state,
        ));
    }
    not_ready
}

/// The arming check: `Some(reason)` when the gains leave a mode unstable in hover on `model`.
pub fn arming_refusal(
    vehicle: &Vehicle,
    gains: &Gains,
    model: ModelKind,
    state: StatePath,
) -> Option<String> {
    match analyse_hover(vehicle, gains, model, state, None) {
        Ok((a, _, _)) => a.verdict(),
        Err(e) => Some(format!("the closed loop cannot be analysed: {e}")),
    }
}

/// The scenarios a design must hold on: the ideal model, and the realistic lags with each state
/// path's latency (the delay-margin target applies there).
pub fn design_scenarios(vehicle: &Vehicle) -> Vec<Scenario> {
    vec![
        Scenario {
            name: "ideal",
            config: loop_config(vehicle, ModelKind::Ideal, StatePath::Sim),
            needs_delay_margin: false,
        },
        Scenario {
            name: "realistic, measured state (5 ms)",
            config: loop_config(vehicle, ModelKind::Realistic, StatePath::Sim),
            needs_delay_margin: true,
        },
        Scenario {
            name: "realistic, mocap + UKF (8 ms)",
            config: loop_config(vehicle, ModelKind::Realistic, StatePath::Mocap),
            needs_delay_margin: true,
        },
    ]
}

/// Designs gains from `start` for `vehicle` (hover at the task's start pose, or straight down).
pub fn design(
    vehicle: &Vehicle,
    start: &Gains,
    task: Option<&Trajectory>,
) -> Result<DesignReport, AnalysisError> {
    let op = hover_point(vehicle, task, FeedForwardMode::Dynamic)?;
    analysis::design(
        vehicle,
        start,
        &design_scenarios(vehicle),
        &op,
        &DesignTargets::default(),
        1500,
    )
}
