//! Arming checks, run before the operator's Arm reaches the loop: each failure is reported as
//! "not ready because …". Not on the real-time path (it builds messages).

use super::{FlightConfig, LinkStatus};
use crate::flatness::{FeasibilityReport, Plan};
use crate::link::{BaseState, LinkMeasurement};
use crate::vehicle::Vehicle;

/// Largest distance between the plan's start and the measured pose [m] and angle [rad].
pub const START_POSITION_TOLERANCE: f64 = 0.05;
pub const START_ANGLE_TOLERANCE: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// Everything the checks look at.
pub struct ArmingInput<'a> {
    pub vehicle: &'a Vehicle,
    pub config: &'a FlightConfig,
    pub plan: &'a Plan,
    /// Feasibility of the whole plan (dynamic nominal).
    pub feasibility: &'a FeasibilityReport,
    /// First plan time at which P0 leaves the geofence, if it does [s].
    pub leaves_geofence_at: Option<f64>,
    pub status: LinkStatus,
    pub base: Option<&'a BaseState>,
    pub link: Option<&'a LinkMeasurement>,
    /// The loop's clock now [s].
    pub now: f64,
}

/// The reasons the vehicle may not arm; empty when it may.
pub fn not_ready(input: &ArmingInput) -> Vec<String> {
    let mut why = Vec::new();
    if !input.status.vtol_ok {
        why.push("the VTOL link is not healthy".to_string());
    }
    if !input.status.arm_ok {
        why.push("the arm link is not healthy".to_string());
    }
    if let Some(a) = input.status.vtol_alarm {
        why.push(a.to_string());
    }
    match input.base {
        None => why.push("there is no state estimate".to_string()),
        Some(b) if input.now - b.stamp > input.config.stale_state => why.push(format!(
            "the state is stale ({:.0} ms old)",
            (input.now - b.stamp) * 1e3
        )),
        Some(b) => {
            // The plan starts from the ground pose it was anchored at.
            let mut start = crate::flatness::FlatOutputs::new(input.vehicle.link_count());
            input.plan.eval(0.0, &mut start);
            let dx = b.p0_in_world.x - start.p[0].v();
            let dz = b.p0_in_world.z - start.p[1].v();
            let dist = (dx * dx + b.p0_in_world.y * b.p0_in_world.y + dz * dz).sqrt();
            if dist > START_POSITION_TOLERANCE {
                why.push(format!(
                    "the plan starts {:.0} mm from the measured position (at most {:.0} mm)",
                    dist * 1e3,
                    START_POSITION_TOLERANCE * 1e3
                ));
            }
            let (roll, pitch, _) = b.world_from_body.euler_angles();
            let tilt = roll.abs().max(pitch.abs());
            if tilt > START_ANGLE_TOLERANCE {
                why.push(format!(
                    "the vehicle is tilted {:.1}° (at most {:.0}°)",
                    tilt.to_degrees(),
                    START_ANGLE_TOLERANCE.to_degrees()
                ));
            }
            if let Some(l) = input.link {
                // Absolute link angles of the plan's start against the measured ones.
                let mut k = 0;
                for arm in &input.vehicle.arms {
                    let mut q = pitch;
                    for _ in &arm.links {
                        q += l.theta[k];
                        let e = (q - start.q[k].v()).abs();
                        if e > START_ANGLE_TOLERANCE {
                            why.push(format!(
                                "link {} is {:.1}° from the plan's start (at most {:.0}°)",
                                Vehicle::link_label(
                                    input.vehicle.link_indices().nth(k).map_or(0, |x| x.0),
                                    input.vehicle.link_indices().nth(k).map_or(0, |x| x.1)
                                ),
                                e.to_degrees(),
                                START_ANGLE_TOLERANCE.to_degrees()
                            ));
                        }
                        k += 1;
                    }
                }
            }
        }
    }
    match input.link {
        None => why.push("no reading from the vehicle yet".to_string()),
        Some(l) if l.battery_voltage < input.config.battery_low => why.push(format!(
            "the battery is at {:.1} V (at least {:.1} V)",
            l.battery_voltage, input.config.battery_low
        )),
        _ => {}
    }
    if !input.feasibility.is_feasible() {
        for c in input.feasibility.violations() {
            why.push(format!("the plan is infeasible: {}", c.plain()));
        }
    }
    if let Some(t) = input.leaves_geofence_at {
        why.push(format!("the plan leaves the geofence at t = {t:.2} s"));
    }
    why
}
