//! Sec. IV of the paper: from flat-output trajectories to the exact nominal states and inputs.
//!
//! Pure: no clock, no I/O, no threads. Time is an argument.
//!
//! - [`trajectory`]: sinusoidal flat outputs with the C⁴ envelope (CONVENTIONS §3);
//! - [`plan`]: a whole flight as one C⁴ flat-output plan;
//! - [`nominal`]: eq. (9)–(17) and the three feed-forward modes;
//! - [`feasibility`]: the nominal against the vehicle's limits.

pub mod feasibility;
mod jet;
pub mod nominal;
pub mod plan;
pub mod trajectory;

pub use feasibility::{Check, Feasibility, FeasibilityReport, Limit};
pub use jet::{Jet, Jet2};
pub use nominal::{
    evaluate, from_flat_outputs, joint_references, rotation_y, FeedForward3d, FeedForwardMode,
    FlatnessError, LinkNominal, Nominal, Workspace,
};
pub use plan::{Plan, PlanError, PlanParams, Pose, Segment, SegmentKind};
pub use trajectory::{smoothstep9, Envelope, FlatOutputs, Form, Sinusoid, Trajectory};

use crate::vehicle::Vehicle;

/// Number of samples at `rate` [Hz] covering [0, duration] inclusive.
pub fn sample_count(duration: f64, rate: f64) -> usize {
    (duration * rate + 1e-9).floor() as usize + 1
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
