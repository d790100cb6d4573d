//! Sec. IV of the paper: from flat-output trajectories to the exact nominal states and inputs.
//!
//! Pure: no clock, no I/O, no threads. Time is an argument.
//!
//! - [`trajectory`]: sinusoidal flat outputs with the C⁴ envelope (CONVENTIONS §3);
//! - [`plan`]: a whole flight as one C⁴ flat-output plan;
//! - [`nominal`]: eq. (9)–(17) and the three feed-forward modes;
//! - [`feasibility`]: the nominal against the vehicle's limits;
//! - [`transfer`]: rest-to-rest transfers to a target in the shortest feasible time (`goto`).

pub mod feasibility;
mod jet;
pub mod nominal;
pub mod plan;
pub mod trajectory;
pub mod transfer;

pub use feasibility::{Check, Feasibility, FeasibilityReport, Limit};
pub use jet::{Jet, Jet2, JetN, HIGH_ORDER};
pub use nominal::{
    evaluate, from_flat_outputs, holding_torques, joint_accelerations, joint_references,
    rotation_y, FeedForward3d, FeedForwardMode, FlatnessError, LinkNominal, Nominal, PitchSolve,
    Workspace, MAX_PITCH_CONTRACTION, MAX_PITCH_ITERATIONS, PITCH_TOLERANCE,
};
pub use plan::{Plan, PlanError, PlanParams, Pose, Segment, SegmentKind};
pub use trajectory::{
    smoothstep9, Envelope, FlatOutputs, Form, HighFlat, Sinusoid, Trajectory, MAX_OMEGA_RAD_S,
    MAX_RAMP_S, MAX_TASK_S,
};

use crate::vehicle::Vehicle;

/// Number of samples at `rate` [Hz] covering [0, duration] inclusive, saturating at
/// `usize::MAX` (never wrapping to 0); [`checked_sample_count`] says when it would.
///
/// ```
/// assert_eq!(pam_station::flatness::sample_count(1.0, 10.0), 11);
/// assert_eq!(pam_station::flatness::sample_count(1e300, 500.0), usize::MAX);
/// ```
pub fn sample_count(duration: f64, rate: f64) -> usize {
    checked_sample_count(duration, rate).unwrap_or(usize::MAX)
}

/// Number of samples at `rate` [Hz] covering [0, duration] inclusive, or `None` when the
/// product is not finite, negative or beyond `usize`.
///
/// ```
/// assert_eq!(pam_station::flatness::checked_sample_count(2.0, 500.0), Some(1001));
/// assert_eq!(pam_station::flatness::checked_sample_count(1e300, 500.0), None);
/// ```
pub fn checked_sample_count(duration: f64, rate: f64) -> Option<usize> {
    let steps = (duration * rate + 1e-9).floor();
    // 2^53: every whole number below it is exact in f64, and it fits usize on 64 bits.
    if !(0.0..9_007_199_254_740_992.0).contains(&steps) {
        return None;
    }
    usize::try_from(steps as u64).ok()?.checked_add(1)
}

/// Evaluates `plan` at `rate` [Hz] from 0 to its end, checking feasibility, and hands each sample
/// to `on_sample`. Stops at the first sample that cannot be computed.
pub fn sweep(
    vehicle: &Vehicle,
    plan: &Plan,
    mode: FeedForwardMode,
    rate: f64,
    ws: &mut Workspace,
    mut on_sample: impl FnMut(&Nominal, &Workspace),
) -> Result<FeasibilityReport, FlatnessError> {
    let mut feasibility = Feasibility::new(vehicle);
    let n = sample_count(plan.duration(), rate);
    for i in 0..n {
        let t = i as f64 / rate;
        let nominal = evaluate(vehicle, plan, t, mode, ws)?;
        feasibility.sample(vehicle, &nominal, &ws.links, &ws.thrusts_dynamic);
        on_sample(&nominal, ws);
    }
    Ok(feasibility.report())
}
