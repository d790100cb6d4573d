//! Click to fly, planned (issue 30): the targets a front-end gives (a click, `goto --ee`, a
//! waypoint file), planned into transfers ([`crate::flatness::transfer`]) and one whole flight
//! (take-off, unfold, the transfers, hold, fold, land), checked as the arming checks check a
//! task, and how a flown goto arrived, read from its record.

use super::{read_source, StationError};
use crate::flatness::transfer::{
    self, plan_waypoints, Split, Target, Transfer, TransferOptions, HOLD_S,
};
use crate::flatness::{FeasibilityReport, Plan, PlanParams, Pose, SegmentKind};
use crate::vehicle::{parse_toml, DescError, Site, Vehicle};
use serde::Deserialize;
use std::path::Path;

/// Most waypoints a file may queue.
pub const MAX_WAYPOINTS: usize = 100;

/// The rate the whole `goto` flight is checked at [Hz], as the arming checks do.
const FLIGHT_CHECK_HZ: f64 = 100.0;

/// One queued target and its split (`base` for a base target).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    pub target: Target,
    pub split: Split,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WaypointFile {
    #[serde(default)]
    waypoint: Vec<WaypointEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WaypointEntry {
    ee: Option<[f64; 2]>,
    base: Option<[f64; 2]>,
    split: Option<String>,
}

/// The waypoint file of `waypoints` ([`parse_waypoints`] reads it back to the bit): what a
/// goto flight's record keeps, so that it can be planned and flown again.
pub fn waypoints_toml(waypoints: &[Waypoint]) -> String {
    let mut s = String::new();
    for w in waypoints {
        let [x, z] = w.target.point();
        s.push_str(&format!(
            "[[waypoint]]\n{} = [{x:?}, {z:?}]\n",
            w.target.key()
        ));
        if matches!(w.target, Target::EndEffector(_)) {
            s.push_str(&format!("split = \"{}\"\n", w.split.as_str()));
        }
    }
    s
}

/// Parses a waypoint file: `[[waypoint]]` tables, each with `ee = [x, z]` (arm 1's end
/// effector) or `base = [x, z]` (P0), in metres, world frame (NED: z negative above the
/// ground), and for `ee` an optional `split = "arm" | "base" | "both"` (default `both`). Each
/// error names its field, e.g. `waypoint[1].split`.
///
/// ```
/// # use pam_station::station::goto::parse_waypoints;
/// let w = parse_waypoints("[[waypoint]]\nee = [0.3, -0.7]\nsplit = \"arm\"\n[[waypoint]]\nbase = [0.0, -1.2]\n")
///     .unwrap();
/// assert_eq!(w.len(), 2);
/// assert_eq!(w[0].split.as_str(), "arm");
/// ```
pub fn parse_waypoints(text: &str) -> Result<Vec<Waypoint>, DescError> {
    let f: WaypointFile = parse_toml(text)?;
    if f.waypoint.is_empty() {
        return Err(DescError::new(
            "waypoint",
            "no waypoints: give one or more [[waypoint]] tables, each with `ee = [x, z]` or `base = [x, z]`",
        ));
    }
    if f.waypoint.len() > MAX_WAYPOINTS {
        return Err(DescError::new(
            "waypoint",
            format!("{} waypoints, at most {MAX_WAYPOINTS}", f.waypoint.len()),
        ));
    }
    f.waypoint
        .iter()
        .enumerate()
        .map(|(i, w)| {
            let field = |f: &str| format!("waypoint[{i}]{f}");
            let point = |name: &str, p: [f64; 2]| -> Result<[f64; 2], DescError> {
                for (k, v) in p.iter().enumerate() {
                    crate::vehicle::finite_field(&field(&format!(".{name}[{k}]")), *v)?;
                }
                Ok(p)
            };
            let target = match (w.ee, w.base) {
                (Some(p), None) => Target::EndEffector(point("ee", p)?),
                (None, Some(p)) => Target::Base(point("base", p)?),
                (Some(_), Some(_)) => {
                    return Err(DescError::new(
                        field(""),
                        "gives both `ee` and `base`: a waypoint is one or the other",
                    ))
                }
                (None, None) => {
                    return Err(DescError::new(
                        field(""),
                        "gives no target: `ee = [x, z]` (the end effector) or `base = [x, z]` (P0), in metres",
                    ))
                }
            };
            let split = match (&w.split, target) {
                (None, Target::Base(_)) => Split::Base,
                (None, Target::EndEffector(_)) => Split::Both,
                (Some(_), Target::Base(_)) => {
                    return Err(DescError::new(
                        field(".split"),
                        "applies to an end-effector target (`ee`) only: a base target moves the base",
                    ))
                }
                (Some(s), Target::EndEffector(_)) => s
                    .parse::<Split>()
                    .map_err(|e| DescError::new(field(".split"), e))?,
            };
            Ok(Waypoint { target, split })
        })
        .collect()
}

/// Reads and parses a waypoint file; an error names the file and the field.
pub fn load_waypoints(path: &Path) -> Result<Vec<Waypoint>, StationError> {
    let source = read_source(path)?;
    parse_waypoints(&source.text).map_err(|error| StationError::File {
        file: source.name,
        error,
    })
}

/// The hover a `goto` flight starts its transfers from: P0 at `p0` [m], every link hanging
/// straight down ([`transfer::hover_pose`]).
pub fn start_pose(vehicle: &Vehicle, p0: [f64; 2]) -> Pose {
    transfer::hover_pose(vehicle, p0)
}

/// A `goto` flight as the operator asks for it ([`super::TaskInput::Goto`]): the hover it
/// starts from and the queue of targets. [`super::prepare`] plans it on the station's model of
/// the vehicle (the identified values applied), so that the transfers, their durations and the
/// final pose are those of the vehicle the loop believes it flies.
#[derive(Debug, Clone)]
pub struct GotoRequest {
    /// P0 of the hover the transfers start from [m], every link hanging straight down.
    pub from: [f64; 2],
    pub waypoints: Vec<Waypoint>,
    pub options: TransferOptions,
    /// The waypoint file, named in a refusal (`None`: a single target from the command line or
    /// a click).
    pub file: Option<String>,
}

impl GotoRequest {
    /// Plans the request on `vehicle` in `site` ([`plan_goto`]).
    pub fn plan(&self, vehicle: &Vehicle, site: &Site) -> Result<GotoPlan, StationError> {
        plan_goto(
            vehicle,
            site,
            &start_pose(vehicle, self.from),
            &self.waypoints,
            &self.options,
            self.file.as_deref(),
        )
    }
}

/// A planned `goto`: the transfers, and the whole flight that flies them.
#[derive(Debug, Clone)]
pub struct GotoPlan {
    pub transfers: Vec<Transfer>,
    /// Take-off from the ground below the start, unfold to it, the transfers, hold
    /// [`HOLD_S`], fold, land.
    pub flight: Plan,
    /// The whole flight's feasibility at [`FLIGHT_CHECK_HZ`] (the transfers are feasible by
    /// construction; this checks the take-off, unfolding, folding and landing around them).
    pub feasibility: FeasibilityReport,
}

/// Plans `waypoints` from the hover `start`, each rest to rest in its shortest duration, and
/// the whole flight from the ground below `start`. A refused waypoint is bad input: its
/// message names the waypoint (`where_` prefixes it: `waypoints.toml: field `waypoint[1]``,
/// or nothing for a single target), the target, the split and the binding constraint.
pub fn plan_goto(
    vehicle: &Vehicle,
    site: &Site,
    start: &Pose,
    waypoints: &[Waypoint],
    opts: &TransferOptions,
    where_: Option<&str>,
) -> Result<GotoPlan, StationError> {
    let queue: Vec<(Target, Split)> = waypoints.iter().map(|w| (w.target, w.split)).collect();
    let transfers = plan_waypoints(vehicle, site, start, &queue, opts).map_err(|e| {
        StationError::BadInput(match where_ {
            Some(file) => format!(
                "{file}: field `waypoint[{}]`: {}",
                e.index.saturating_sub(1),
                e.refused
            ),
            None => e.refused.to_string(),
        })
    })?;
    let ground = Pose::rest(vehicle, start.x0);
    let flight = transfer::flight_plan(vehicle, &ground, start, &transfers, &PlanParams::default())
        .map_err(|e| StationError::BadInput(format!("the goto flight: {e}")))?;
    let (feasibility, outside) =
        super::readiness::check_in_site(vehicle, &flight, site, FLIGHT_CHECK_HZ)
            .map_err(|e| StationError::BadInput(format!("the goto flight: {e}")))?;
    if let Some(c) = feasibility.violations().next() {
        let when = c.first_violation_t.unwrap_or(c.worst_t);
        return Err(StationError::BadInput(format!(
            "the goto flight is infeasible during its {}: {}",
            flight.segment_at(when).kind,
            c.plain()
        )));
    }
    if let Some(t) = outside {
        return Err(StationError::BadInput(format!(
            "the goto flight leaves the site's geofence during its {} at t = {t:.2} s",
            flight.segment_at(t).kind
        )));
    }
    Ok(GotoPlan {
        transfers,
        flight,
        feasibility,
    })
}

/// One transfer as `goto --json` prints it: `{"target": {"ee": [x, z]}, "split", "duration_s",
/// "binding_limit": {"kind", "subject", "text"}}`. A flight adds `final_ee_error_m`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GotoRow {
    pub target: TargetRow,
    pub split: &'static str,
    pub duration_s: f64,
    pub binding_limit: BindingRow,
    /// The true end effector's distance to the target averaged over the hold [m], after a
    /// flight.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_ee_error_m: Option<f64>,
}

/// A target as JSON: `{"ee": [x, z]}` or `{"base": [x, z]}`, as the waypoint file writes it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetRow {
    Ee([f64; 2]),
    Base([f64; 2]),
}

/// The binding limit as JSON: its kind ([`transfer::Binding::kind`]), what it limits, and the
/// words.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BindingRow {
    pub kind: &'static str,
    pub subject: String,
    pub text: String,
}

impl GotoRow {
    pub fn new(t: &Transfer) -> Self {
        Self {
            target: match t.target {
                Target::EndEffector(p) => TargetRow::Ee(p),
                Target::Base(p) => TargetRow::Base(p),
            },
            split: t.split.as_str(),
            duration_s: t.duration,
            binding_limit: BindingRow {
                kind: t.binding.kind(),
                subject: t.binding.subject().to_string(),
                text: t.binding.plain(),
            },
            final_ee_error_m: None,
        }
    }
}

/// One transfer in words, with units: "end-effector target (0.300, -0.700) m, split both:
/// 0.585 s, bound by motor 1_2 speed at its ±5.80 rad/s limit (…)".
pub fn describe(t: &Transfer) -> String {
    let why = match &t.binding {
        transfer::Binding::Shortest(_) => "the planner's shortest transfer: no limit binds".into(),
        b => format!("bound by {}", b.plain()),
    };
    format!(
        "{}, split {}: {:.3} s, {why}",
        t.target, t.split, t.duration
    )
}

/// What moves in a transfer, in words: "P0 by (-0.039, -0.050) m; joint 1_1 +20.4°, joint 1_2
/// +51.2°; cost 1.33".
pub fn describe_motion(vehicle: &Vehicle, t: &Transfer) -> String {
    let n = vehicle.link_count().min(crate::vehicle::MAX_LINKS);
    let (mut a, mut b) = (
        [0.0; crate::vehicle::MAX_LINKS],
        [0.0; crate::vehicle::MAX_LINKS],
    );
    vehicle.relative_from_absolute(0.0, &t.from.q, &mut a[..n]);
    vehicle.relative_from_absolute(0.0, &t.to.q, &mut b[..n]);
    let joints: Vec<String> = vehicle
        .link_indices()
        .zip(a[..n].iter().zip(&b[..n]))
        .filter(|(_, (x, y))| (*y - *x).abs() > 1e-12)
        .map(|((i, j), (x, y))| {
            format!(
                "joint {} {:+.1}°",
                Vehicle::link_label(i, j),
                (y - x).to_degrees()
            )
        })
        .collect();
    let (dx, dz) = (t.to.x0 - t.from.x0, t.to.z0 - t.from.z0);
    let base = if dx.hypot(dz) > 1e-12 {
        format!("P0 by ({dx:.3}, {dz:.3}) m")
    } else {
        "P0 holds".into()
    };
    let arm = if joints.is_empty() {
        "the arms hold".into()
    } else {
        joints.join(", ")
    };
    format!("{base}; {arm}; cost {:.3}", t.cost)
}

/// The rotors that a transfer drives above 90 % of their maximum thrust, in words, if any:
/// "rotor 1 (5.02 N) and rotor 4 (5.02 N) above 90 % of their 5.26 N maximum: little headroom
/// for feedback".
pub fn describe_headroom(vehicle: &Vehicle, t: &Transfer) -> Option<String> {
    let rotors: Vec<String> = t
        .check
        .report
        .warnings()
        .map(|w| format!("{} ({:.2} N)", w.subject, w.worst_value))
        .collect();
    let (last, rest) = rotors.split_last()?;
    let list = if rest.is_empty() {
        last.clone()
    } else {
        format!("{} and {last}", rest.join(", "))
    };
    Some(format!(
        "{list} above {:.0} % of {} {:.2} N maximum: little headroom for feedback",
        crate::flatness::feasibility::THRUST_HEADROOM_WARNING * 100.0,
        if rest.is_empty() { "its" } else { "their" },
        vehicle.rotors.thrust_max
    ))
}

/// The whole flight in words: "take-off, unfold, 2 transfers, hold 2.0 s, fold, land: 14.3 s".
pub fn describe_flight(plan: &GotoPlan) -> String {
    let n = plan
        .flight
        .segments()
        .iter()
        .filter(|s| s.kind == SegmentKind::Transfer)
        .count();
    format!(
        "take-off, unfold, {n} transfer{}, hold {HOLD_S:.1} s, fold, land: {:.2} s, feasible",
        if n == 1 { "" } else { "s" },
        plan.flight.duration()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoint_file_errors_name_the_field() {
        let cases = [
            ("", "waypoint"),
            ("[[waypoint]]\n", "waypoint[0]"),
            ("[[waypoint]]\nee = [0.1, -0.7]\nbase = [0.0, -1.0]\n", "waypoint[0]"),
            ("[[waypoint]]\nee = [0.1, -0.7]\n[[waypoint]]\nbase = [0.0, -1.0]\nsplit = \"arm\"\n", "waypoint[1].split"),
            ("[[waypoint]]\nee = [0.1, -0.7]\nsplit = \"elbow\"\n", "waypoint[0].split"),
            ("[[waypoint]]\nee = [0.1, nan]\n", "waypoint[0].ee[1]"),
            ("[[waypoint]]\nee = [0.1]\n", "waypoint[0].ee"),
            ("[[waypoint]]\nee = [0.1, -0.7]\nspeed = 2\n", "waypoint[0]"),
        ];
        for (text, field) in cases {
            let e = parse_waypoints(text).expect_err(text);
            assert!(e.field.starts_with(field), "{text:?}: {e}");
        }
    }
}

/// A goto target is reached when the end effector stays within this distance of it [m]…
pub const REACHED_WITHIN_M: f64 = 0.02;
/// …moving slower than this [m/s] (its mean velocity over [`REACHED_FOR_S`])…
pub const REACHED_SLOWER_THAN_M_S: f64 = 0.01;
/// …for this long [s] (issue 30).
pub const REACHED_FOR_S: f64 = 0.5;

/// How a flown goto ended at its last target, read from the flight's record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// The end effector's distance to the target averaged over the final hold [m].
    pub mean_error_m: f64,
    /// Whether it was within [`REACHED_WITHIN_M`], slower than [`REACHED_SLOWER_THAN_M_S`],
    /// for [`REACHED_FOR_S`] during the hold.
    pub reached: bool,
    /// Whether the ground truth measured it (the simulator, the HIL's truth), or the station's
    /// estimate.
    pub from_truth: bool,
}

/// Where arm 1's end effector should be at the end of `plan`'s last transfer: the target
/// itself, or for a base target, where the held arm puts it.
pub fn final_ee_target(vehicle: &Vehicle, plan: &GotoPlan) -> Option<[f64; 2]> {
    let last = plan.transfers.last()?;
    Some(match last.target {
        Target::EndEffector(p) => p,
        Target::Base(_) => transfer::end_effector(vehicle, &last.to),
    })
}

/// How many of the `rows` of a record span `dt` [s] (at least 1), from their mean period.
fn rows_in(t: &[f64], rows: &[usize], dt: f64) -> usize {
    match (rows.first(), rows.last()) {
        (Some(&a), Some(&b)) if b > a && t[b] > t[a] => {
            let period = (t[b] - t[a]) / (b - a) as f64;
            ((dt / period).round() as usize).max(1)
        }
        _ => 1,
    }
}

/// The arrival at `target` (arm 1's end effector [m]) over the record's final hold: the
/// `hover` rows after the last `transfer` row. `None` when the record has no such hold (the
/// flight ended before it).
pub fn arrival(record: &crate::telemetry::Record, target: [f64; 2]) -> Option<Arrival> {
    let t = record.values("t")?;
    let phase = |k: usize| record.text("phase", k).unwrap_or("");
    let last_transfer = (0..record.len()).rev().find(|&k| phase(k) == "transfer")?;
    let hold: Vec<usize> = (last_transfer + 1..record.len())
        .take_while(|&k| phase(k) == "hover")
        .collect();
    let first = *hold.first()?;
    let truth = record
        .values("true_ee_x_1")
        .is_some_and(|v| v[first].is_finite());
    let (xs, zs) = if truth {
        (record.values("true_ee_x_1")?, record.values("true_ee_z_1")?)
    } else {
        (record.values("ee_x_1")?, record.values("ee_z_1")?)
    };
    let error = |k: usize| ((xs[k] - target[0]).powi(2) + (zs[k] - target[1]).powi(2)).sqrt();
    let errors: Vec<f64> = hold
        .iter()
        .map(|&k| error(k))
        .filter(|e| e.is_finite())
        .collect();
    if errors.is_empty() {
        return None;
    }
    let mean_error_m = errors.iter().sum::<f64>() / errors.len() as f64;
    // Speed as the mean velocity over [`REACHED_FOR_S`] (a central difference of the rows
    // in the hold, ±0.25 s), so that a millimetre's wobble (noise, the servos' settling) does
    // not pass for motion, while a drift of 1 cm/s moves it 5 mm.
    let half = rows_in(t, &hold, REACHED_FOR_S / 2.0);
    let speed = |i: usize| {
        let (a, b) = (
            hold[i.saturating_sub(half)],
            hold[(i + half).min(hold.len() - 1)],
        );
        let dt = t[b] - t[a];
        if dt > 0.0 {
            ((xs[b] - xs[a]).powi(2) + (zs[b] - zs[a]).powi(2)).sqrt() / dt
        } else {
            f64::INFINITY
        }
    };
    let mut since: Option<f64> = None;
    let mut reached = false;
    for (i, &k) in hold.iter().enumerate() {
        if error(k) <= REACHED_WITHIN_M && speed(i) <= REACHED_SLOWER_THAN_M_S {
            let t0 = *since.get_or_insert(t[k]);
            if t[k] - t0 >= REACHED_FOR_S {
                reached = true;
                break;
            }
        } else {
            since = None;
        }
    }
    Some(Arrival {
        mean_error_m,
        reached,
        from_truth: truth,
    })
}
