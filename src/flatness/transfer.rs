//! Click to fly's planner (issue 30): rest-to-rest transfers of the flat outputs to a target,
//! each as short as the vehicle's limits allow.
//!
//! Pure: no clock, no I/O, no threads. The vehicle, the site and the start pose are arguments.
//!
//! - A [`Target`] is a point of the world x–z plane (NED, z negative above the ground) for arm 1's
//!   end effector (the tip of its last link, as CONVENTIONS §3 measures the error), or for P0.
//! - A [`Split`] says what moves for an end-effector target: the arm alone (its inverse
//!   kinematics, the base holds), the base alone (it moves by the end effector's offset, the arm
//!   holds its angles), or both at the least [`effort`]. Other arms always hold their angles.
//! - The transfer is `y = y_a + (y_b − y_a) s(t/T)` on the flat outputs y = (P0, q) (Fact 1),
//!   with the degree-9 smoothstep s of [`super::smoothstep9`]: derivatives 1–4 vanish at both
//!   ends, so P0 and the link angles are C⁴, the nominal of eq. (9)–(17) (θ̈0 needs p_c⁽⁴⁾,
//!   eq. 10–11) is continuous, and the transfer starts and ends in exact hover.
//! - Its duration T is the shortest for which every hard limit of [`super::feasibility`] holds
//!   on the dynamic nominal (rotor thrusts, joint angles, motor speeds and torques through the
//!   transmissions, pitch), P0 stays inside the site's geofence and every point of the vehicle
//!   (feet, joints, tips) stays [`GROUND_CLEARANCE_M`] above the ground. It is found by halving
//!   or doubling from 1 s, then bisection; the limit violated just below T is the binding one.
//! - A target is refused at planning time, naming the split and the binding constraint:
//!   [`Refusal`] (reach, a joint limit, the geofence, the ground, or a limit that no duration
//!   satisfies).
//!
//! At rest the pitch is zero: w = −g e3 in eq. (9) gives θ0 = atan2(0, g) = 0 in eq. (10). So
//! the end effector of a pose at rest is `P0 + a + Σ_k R(q_k) d̄_k` (eq. 12 with θ0 = 0), and the
//! relative joint angles at rest are `θ_k = q_k − q_{k−1}`, `q_0 = 0`.

use super::feasibility::{Check, Feasibility, FeasibilityReport, Limit};
use super::nominal::{evaluate, FeedForwardMode, FlatnessError, Workspace};
use super::plan::{Plan, PlanError, PlanParams, Pose};
use crate::vehicle::{rotate_xz, Arm, Site, Vehicle, MAX_LINKS};
use nalgebra::{DMatrix, DVector};
use std::fmt;
use std::str::FromStr;

/// `both`'s cost scale of the base [m]: 0.1 m of P0 travel costs 1 (see [`effort`]).
pub const BASE_COST_SCALE_M: f64 = 0.1;
/// `both`'s cost scale of a joint [rad]: 1 rad of one joint's change costs 1 (see [`effort`]).
pub const JOINT_COST_SCALE_RAD: f64 = 1.0;
/// Every point of the vehicle (feet, arm joints, arm tips) stays this far above the ground
/// during a transfer and at its target [m], default 0.05.
pub const GROUND_CLEARANCE_M: f64 = 0.05;
/// How long a `goto` flight holds the last target before folding [s].
pub const HOLD_S: f64 = 2.0;
/// The hover P0 altitude a `goto` flight starts its transfers from, by default [m] (the paper's
/// task altitude, 1 m above the ground).
pub const DEFAULT_HOVER_Z0: f64 = -1.0;

/// The shortest transfer any options may ask for [s].
const MIN_DURATION_FLOOR_S: f64 = 1e-3;
/// Most bisection steps of [`shortest_duration`] (60 halve any bracket below f64 precision).
const MAX_BISECTIONS: usize = 60;

/// Where a transfer goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Arm 1's end effector (the tip of its last link) at (x, z) [m], world frame (NED).
    EndEffector([f64; 2]),
    /// P0 at (x, z) [m], world frame (NED). The arms hold their angles.
    Base([f64; 2]),
}

impl Target {
    /// The target point (x, z) [m].
    pub fn point(&self) -> [f64; 2] {
        match *self {
            Self::EndEffector(p) | Self::Base(p) => p,
        }
    }

    /// `ee` or `base`, as the waypoint file and `--json` name the kind.
    pub fn key(&self) -> &'static str {
        match self {
            Self::EndEffector(_) => "ee",
            Self::Base(_) => "base",
        }
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [x, z] = self.point();
        let what = match self {
            Self::EndEffector(_) => "end-effector",
            Self::Base(_) => "base",
        };
        write!(f, "{what} target ({x:.3}, {z:.3}) m")
    }
}

/// What moves for an end-effector target. A base target always moves the base alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Split {
    /// The base holds; the arm moves (its inverse kinematics for the target).
    Arm,
    /// The arm holds its angles; the base moves by the end effector's offset.
    Base,
    /// Both, at the least [`effort`].
    #[default]
    Both,
}

impl Split {
    pub const ALL: [Split; 3] = [Self::Arm, Self::Base, Self::Both];

    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Arm => "arm",
            Self::Base => "base",
            Self::Both => "both",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("`{s}` is not a split: arm, base or both"))
    }
}

/// How the planner searches. Defaults are what `goto` uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransferOptions {
    /// Intervals of each checked transfer: the nominal is evaluated at t = T i / samples,
    /// i = 0..=samples, the same instants of t/T at every T, default 1000.
    pub samples: usize,
    /// Shortest transfer [s], default 0.1: a tiny move takes this long (at least 1 ms).
    pub min_duration: f64,
    /// Longest transfer [s], default 30: a target that no duration up to it makes feasible is
    /// refused with the limit it violates.
    pub max_duration: f64,
    /// Bisection stops when the bracket is narrower than this fraction of T, default 1e-3.
    pub tolerance: f64,
    /// Ground clearance of every point of the vehicle [m], default [`GROUND_CLEARANCE_M`].
    pub ground_clearance: f64,
    /// Fraction of the vehicle's maximum rotor thrust, motor speeds, motor torques and pitch the
    /// transfer may use, in (0, 1], default 1 (the limits themselves, as the feasibility check);
    /// a value outside (0, 1) counts as 1.
    pub limit_fraction: f64,
}

impl Default for TransferOptions {
    fn default() -> Self {
        Self {
            samples: 1000,
            min_duration: 0.1,
            max_duration: 30.0,
            tolerance: 1e-3,
            ground_clearance: GROUND_CLEARANCE_M,
            limit_fraction: 1.0,
        }
    }
}

/// The smallest margin of a geometric constraint over a transfer: the ground clearance of the
/// vehicle's lowest point, or P0's distance inside the geofence.
#[derive(Debug, Clone, PartialEq)]
pub struct Clearance {
    /// What is limited: `foot 2`, `the tip of arm 1`, `P0 (x)`, …
    pub subject: String,
    /// The worst value: a world z [m] for the ground, P0's coordinate [m] for the geofence.
    pub value: f64,
    /// The allowed range of `value` [m].
    pub lo: f64,
    pub hi: f64,
    /// Smallest margin [m] (negative: violated) and when [s].
    pub margin: f64,
    pub t: f64,
}

impl Clearance {
    fn new() -> Self {
        Self {
            subject: String::new(),
            value: f64::NAN,
            lo: f64::NEG_INFINITY,
            hi: f64::INFINITY,
            margin: f64::INFINITY,
            t: f64::NAN,
        }
    }

    fn sample(&mut self, subject: impl FnOnce() -> String, v: f64, lo: f64, hi: f64, t: f64) {
        let m = if v.is_nan() {
            f64::NEG_INFINITY
        } else {
            (hi - v).min(v - lo)
        };
        if m < self.margin {
            *self = Self {
                subject: subject(),
                value: v,
                lo,
                hi,
                margin: m,
                t,
            };
        }
    }

    pub fn violated(&self) -> bool {
        self.margin < 0.0
    }
}

/// One transfer checked at one duration.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferCheck {
    /// The duration checked [s].
    pub duration: f64,
    /// The feasibility check's report over the transfer (dynamic nominal).
    pub report: FeasibilityReport,
    /// The vehicle's lowest point over the transfer: `value` is its world z [m], `hi` is minus
    /// the clearance.
    pub ground: Clearance,
    /// P0 against the site's geofence.
    pub geofence: Clearance,
    /// The first sample whose nominal cannot be computed (free fall), if any: that sample is
    /// left out of the checks, and the transfer is infeasible.
    pub nominal_error: Option<FlatnessError>,
}

impl TransferCheck {
    /// Every hard limit, the ground and the geofence hold (the 90 % thrust warning may not).
    pub fn is_feasible(&self) -> bool {
        self.nominal_error.is_none()
            && self.report.is_feasible()
            && !self.ground.violated()
            && !self.geofence.violated()
    }

    /// The violated constraint with the largest violation relative to its scale (the limit's
    /// largest finite bound; 1 m for the ground and the geofence), if any.
    pub fn worst_violation(&self) -> Option<Binding> {
        let mut out: Option<(f64, Binding)> = None;
        let mut offer = |rel: f64, b: Binding| {
            if out.as_ref().is_none_or(|(r, _)| rel > *r) {
                out = Some((rel, b));
            }
        };
        for c in self.report.violations() {
            let scale = [c.lo.abs(), c.hi.abs()]
                .into_iter()
                .filter(|v| v.is_finite() && *v > 0.0)
                .fold(0.0, f64::max);
            let rel = if scale > 0.0 {
                -c.margin / scale
            } else {
                -c.margin
            };
            offer(rel, Binding::Limit(c.clone()));
        }
        if self.ground.violated() {
            offer(-self.ground.margin, Binding::Ground(self.ground.clone()));
        }
        if self.geofence.violated() {
            offer(
                -self.geofence.margin,
                Binding::Geofence(self.geofence.clone()),
            );
        }
        // A nominal that cannot be computed binds only when nothing else is violated: the
        // limits, where they are, say more.
        match (out, &self.nominal_error) {
            (Some((_, b)), _) => Some(b),
            (None, Some(e)) => Some(Binding::Nominal(e.clone())),
            (None, None) => None,
        }
    }

    /// The constraint `b` names, as this check saw it (its values at this duration).
    pub fn same(&self, b: &Binding) -> Binding {
        match b {
            Binding::Limit(c) => self
                .report
                .checks
                .iter()
                .find(|d| d.limit == c.limit && d.subject == c.subject)
                .map_or_else(|| b.clone(), |d| Binding::Limit(d.clone())),
            Binding::Ground(_) => Binding::Ground(self.ground.clone()),
            Binding::Geofence(_) => Binding::Geofence(self.geofence.clone()),
            Binding::Shortest(_) | Binding::Nominal(_) => b.clone(),
        }
    }
}

/// The constraint that sets a transfer's shortest duration: the one violated just below it.
#[derive(Debug, Clone, PartialEq)]
pub enum Binding {
    /// A hard limit of the feasibility check (thrust, joint angle, motor speed or torque, pitch).
    Limit(Check),
    /// The ground clearance of a point of the vehicle.
    Ground(Clearance),
    /// The site's geofence, on P0.
    Geofence(Clearance),
    /// Nothing binds: the transfer takes the planner's shortest duration [s].
    Shortest(f64),
    /// The dynamic nominal cannot be computed any faster: with the arms attached off P0 the
    /// base pitch's fixed point (eq. 9–10) stops contracting, or the vehicle would fall freely.
    Nominal(FlatnessError),
}

impl Binding {
    /// A short machine name: `thrust_high`, `thrust_low`, `joint_angle`, `joint_velocity`,
    /// `joint_torque`, `pitch`, `ground`, `geofence`, `nominal` or `shortest`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Limit(c) => match c.limit {
                Limit::ThrustHigh => "thrust_high",
                Limit::ThrustLow => "thrust_low",
                Limit::JointAngle => "joint_angle",
                Limit::JointVelocity => "joint_velocity",
                Limit::JointTorque => "joint_torque",
                Limit::Pitch => "pitch",
                Limit::ThrustHeadroom => "thrust_headroom",
            },
            Self::Ground(_) => "ground",
            Self::Geofence(_) => "geofence",
            Self::Nominal(_) => "nominal",
            Self::Shortest(_) => "shortest",
        }
    }

    /// What is limited: `motor 1_2`, `rotor 3`, `foot 1`, `P0 (x)`, `base`; empty for
    /// [`Binding::Shortest`].
    pub fn subject(&self) -> &str {
        match self {
            Self::Limit(c) => &c.subject,
            Self::Ground(c) | Self::Geofence(c) => &c.subject,
            Self::Nominal(_) => "the base pitch",
            Self::Shortest(_) => "",
        }
    }

    /// The binding constraint in words, with units, e.g. "motor 1_2 speed at its ±5.80 rad/s
    /// limit (peak 5.80 rad/s at t = 0.41 s)".
    pub fn plain(&self) -> String {
        match self {
            Self::Limit(c) => {
                let (what, worst) = match c.limit {
                    Limit::ThrustHigh => (
                        format!("{} thrust at its {:.2} N maximum", c.subject, c.hi),
                        format!("peak {:.2} N", c.worst_value),
                    ),
                    Limit::ThrustLow | Limit::ThrustHeadroom => (
                        format!("{} thrust at its {:.2} N minimum", c.subject, c.lo),
                        format!("least {:.2} N", c.worst_value),
                    ),
                    Limit::JointAngle => (
                        format!(
                            "{} angle at the end of its {:.1}° to {:.1}° range",
                            c.subject,
                            c.lo.to_degrees(),
                            c.hi.to_degrees()
                        ),
                        format!("worst {:.1}°", c.worst_value.to_degrees()),
                    ),
                    Limit::JointVelocity => (
                        format!("{} speed at its ±{:.2} rad/s limit", c.subject, c.hi),
                        format!("peak {:.2} rad/s", c.worst_value),
                    ),
                    Limit::JointTorque => (
                        format!("{} torque at its ±{:.3} N m limit", c.subject, c.hi),
                        format!("peak {:.3} N m", c.worst_value),
                    ),
                    Limit::Pitch => (
                        format!("the pitch at its ±{:.1}° limit", c.hi.to_degrees()),
                        format!("peak {:.1}°", c.worst_value.to_degrees()),
                    ),
                };
                format!("{what} ({worst} at t = {:.2} s)", c.worst_t)
            }
            Self::Ground(c) => format!(
                "{} at its {:.2} m ground clearance (lowest {:.3} m above the ground at t = {:.2} s)",
                c.subject, -c.hi, -c.value, c.t
            ),
            Self::Geofence(c) => format!(
                "{} at the site's geofence, {:.2} to {:.2} m (worst {:.3} m at t = {:.2} s)",
                c.subject, c.lo, c.hi, c.value, c.t
            ),
            Self::Nominal(e) => format!(
                "the nominal, which a transfer {:.0} % shorter cannot have: {e}",
                (1.0 - 1.0 / NOMINAL_MARGIN) * 100.0
            ),
            Self::Shortest(t) => format!("none: the planner's shortest transfer, {t:.2} s"),
        }
    }
}

/// Why a target has no plan.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// The target is beyond what the arm reaches from its first joint (split `arm`).
    Reach {
        /// From arm 1's first joint to the target [m].
        distance: f64,
        /// The arm's reach: nearest and farthest [m].
        min: f64,
        max: f64,
    },
    /// The arm reaches the target only with a joint outside its range (split `arm`).
    JointLimit {
        joint: String,
        /// The joint angle it would need, and its range [rad].
        angle: f64,
        min: f64,
        max: f64,
    },
    /// A point of the vehicle, or the target itself, closer to the ground than the clearance.
    Ground(Box<Clearance>),
    /// P0 outside the site's geofence.
    Geofence(Box<Clearance>),
    /// A hard limit that no duration up to the longest satisfies, e.g. the thrust that holding
    /// the arm out at the target needs.
    Limit {
        check: Box<Check>,
        max_duration: f64,
    },
    /// The nominal cannot be computed (free fall, a pitch that does not converge).
    Nominal(FlatnessError),
}

impl Refusal {
    /// A short machine name: `reach`, `joint_limit`, `ground`, `geofence`, `limit`, `nominal`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Reach { .. } => "reach",
            Self::JointLimit { .. } => "joint_limit",
            Self::Ground(_) => "ground",
            Self::Geofence(_) => "geofence",
            Self::Limit { .. } => "limit",
            Self::Nominal(_) => "nominal",
        }
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Reach { distance, min, max } => write!(
                f,
                "out of reach: the target is {distance:.3} m from arm 1's first joint, and the arm reaches from {min:.3} to {max:.3} m"
            ),
            Self::JointLimit {
                joint,
                angle,
                min,
                max,
            } => write!(
                f,
                "a joint limit: {joint} would need {:.1}°, outside its {:.1}° to {:.1}° range",
                angle.to_degrees(),
                min.to_degrees(),
                max.to_degrees()
            ),
            Self::Ground(c) => {
                if c.value >= 0.0 {
                    write!(
                        f,
                        "the ground: {} would be {:.3} m below the ground (z = {:.3} m; NED, z is negative above the ground)",
                        c.subject, c.value, c.value
                    )
                } else {
                    write!(
                        f,
                        "the ground: {} would be {:.3} m above the ground, closer than the {:.2} m clearance",
                        c.subject, -c.value, -c.hi
                    )
                }
            }
            Self::Geofence(c) => write!(
                f,
                "the site's geofence: {} would be at {:.3} m, outside the site's {:.2} to {:.2} m",
                c.subject, c.value, c.lo, c.hi
            ),
            Self::Limit {
                check,
                max_duration,
            } => write!(
                f,
                "a limit that no transfer up to {max_duration:.0} s satisfies: {}",
                check.plain()
            ),
            Self::Nominal(e) => write!(f, "no nominal: {e}"),
        }
    }
}

/// A refused target: the target, the split and the binding constraint.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{target}, split `{split}`: refused: {reason}")]
pub struct Refused {
    pub target: Target,
    pub split: Split,
    pub reason: Refusal,
}

/// A refused waypoint of a queue (1-based `index`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("waypoint {index}: {refused}")]
pub struct WaypointRefused {
    pub index: usize,
    pub refused: Refused,
}

/// A planned transfer: from a pose at rest to the target's pose at rest, in the shortest
/// duration the limits allow.
#[derive(Debug, Clone, PartialEq)]
pub struct Transfer {
    pub target: Target,
    /// The split it was planned with (`base` for a base target).
    pub split: Split,
    pub from: Pose,
    pub to: Pose,
    /// The shortest duration [s].
    pub duration: f64,
    /// What sets it.
    pub binding: Binding,
    /// `both`'s cost of the move, [`effort`] (whatever the split).
    pub cost: f64,
    /// The check at `duration`: every margin, and the 90 % thrust warnings.
    pub check: TransferCheck,
}

impl Transfer {
    /// This transfer alone, from t = 0, as a plan (for previews and checks).
    pub fn plan(&self) -> Plan {
        Plan::transfer_only(&self.from, &self.to, self.duration)
    }
}

/// A hover pose: P0 at `p0` = (x, z) [m], every link hanging straight down (q = 0), as the
/// presets of CONVENTIONS §3 start.
///
/// ```
/// # use pam_station::{flatness::transfer, vehicle::Vehicle};
/// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
/// let ee = transfer::end_effector(&v, &transfer::hover_pose(&v, [0.0, -1.0]));
/// assert!((ee[1] - (-1.0 + 0.54)).abs() < 1e-12); // 0.29 m + 0.25 m below P0
/// ```
pub fn hover_pose(vehicle: &Vehicle, p0: [f64; 2]) -> Pose {
    Pose {
        x0: p0[0],
        z0: p0[1],
        q: vec![0.0; vehicle.link_count()],
    }
}

/// Arm 1's end effector of a pose at rest (θ0 = 0), world (x, z) [m] (eq. 12, the planner's
/// kinematics at rest; see the module doc).
///
/// ```
/// # use pam_station::{flatness::{transfer, Pose}, vehicle::Vehicle};
/// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
/// let half_pi = std::f64::consts::FRAC_PI_2;
/// let ee = transfer::end_effector(&v, &Pose { x0: 0.0, z0: -1.0, q: vec![half_pi, half_pi] });
/// assert!((ee[0] - 0.54).abs() < 1e-12 && (ee[1] + 1.0).abs() < 1e-12); // arm along +x
/// ```
pub fn end_effector(vehicle: &Vehicle, pose: &Pose) -> [f64; 2] {
    vehicle.arms.first().map_or([pose.x0, pose.z0], |arm| {
        arm.end_effector([pose.x0, pose.z0], 0.0, arm.attachment, &pose.q)
    })
}

/// `both`'s cost of moving from `from` to `to` at rest [dimensionless]:
///
/// `J = ‖ΔP0‖² / (0.1 m)² + Σ_k Δθ_k² / (1 rad)²`
///
/// over every joint's relative angle θ_k at rest ([`BASE_COST_SCALE_M`],
/// [`JOINT_COST_SCALE_RAD`]): 10 cm of base travel costs as much as one radian of one joint.
/// The arm is the cheap mover; the base takes the part of the move the arm does poorly (near
/// the edge of its reach).
///
/// ```
/// # use pam_station::{flatness::{transfer, Pose}, vehicle::Vehicle};
/// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
/// let a = transfer::hover_pose(&v, [0.0, -1.0]);
/// let b = Pose { x0: 0.1, z0: -1.0, q: vec![0.5, 0.5] }; // 10 cm, and joint 1 by 0.5 rad
/// assert!((transfer::effort(&v, &a, &b) - 1.25).abs() < 1e-12);
/// ```
pub fn effort(vehicle: &Vehicle, from: &Pose, to: &Pose) -> f64 {
    let n = vehicle.link_count().min(MAX_LINKS);
    let (mut a, mut b) = ([0.0; MAX_LINKS], [0.0; MAX_LINKS]);
    vehicle.relative_from_absolute(0.0, &from.q, &mut a[..n]);
    vehicle.relative_from_absolute(0.0, &to.q, &mut b[..n]);
    let dp = [(to.x0 - from.x0), (to.z0 - from.z0)];
    let joints: f64 = a[..n]
        .iter()
        .zip(&b[..n])
        .map(|(x, y)| ((y - x) / JOINT_COST_SCALE_RAD).powi(2))
        .sum();
    (dp[0] * dp[0] + dp[1] * dp[1]) / (BASE_COST_SCALE_M * BASE_COST_SCALE_M) + joints
}

/// Plans one transfer from `from` (a pose at rest: hovering, or the end of a plan) to
/// `target` with `split` (ignored for a base target), in the shortest duration.
///
/// For an end-effector target:
/// - `arm`: P0 holds; arm 1's inverse kinematics for the target (both elbow branches for two
///   links, the nearest solution otherwise), the branch of least joint change that is feasible;
/// - `base`: the arms hold; P0 moves by the end effector's offset;
/// - `both`: minimises [`effort`] over arm 1's joint angles, P0 taking the rest of the move
///   (P0 = target − a − Σ R(q_k) d̄_k, so the end effector lands on the target exactly). When the
///   minimiser has no feasible transfer (the arm held out needs more thrust than the rotors
///   have, say), the cheapest feasible pose among the minimisers for base weights 10⁻¹ … 10⁻⁴
///   of the stated one and the two pure splits.
pub fn plan_transfer(
    vehicle: &Vehicle,
    site: &Site,
    from: &Pose,
    target: Target,
    split: Split,
    opts: &TransferOptions,
) -> Result<Transfer, Refused> {
    let split = match target {
        Target::Base(_) => Split::Base,
        Target::EndEffector(_) => split,
    };
    let refuse = |reason| Refused {
        target,
        split,
        reason,
    };
    let candidates = solve_pose(vehicle, site, from, target, split, opts).map_err(refuse)?;
    let mut ws = Workspace::new(vehicle);
    let mut first_refusal = None;
    for to in candidates {
        match shortest_duration(vehicle, site, from, &to, opts, &mut ws) {
            Ok((duration, binding, check)) => {
                return Ok(Transfer {
                    target,
                    split,
                    cost: effort(vehicle, from, &to),
                    from: from.clone(),
                    to,
                    duration,
                    binding,
                    check,
                });
            }
            Err(r) => {
                first_refusal.get_or_insert(r);
            }
        }
    }
    // solve_pose gives at least one candidate or a refusal: this is the empty queue's answer.
    Err(refuse(first_refusal.unwrap_or_else(|| {
        reach_refusal(vehicle, from, target.point())
    })))
}

/// Arm 1's reach from its first joint against `ee`, as a refusal (P0 as in `from`).
fn reach_refusal(vehicle: &Vehicle, from: &Pose, ee: [f64; 2]) -> Refusal {
    let Some(arm) = vehicle.arms.first() else {
        return Refusal::Reach {
            distance: (ee[0] - from.x0).hypot(ee[1] - from.z0),
            min: 0.0,
            max: 0.0,
        };
    };
    let shoulder = [from.x0 + arm.attachment[0], from.z0 + arm.attachment[1]];
    let (min, max) = reach(arm);
    Refusal::Reach {
        distance: (ee[0] - shoulder[0]).hypot(ee[1] - shoulder[1]),
        min,
        max,
    }
}

/// Plans a queue of waypoints from `start`, each rest to rest from the end of the one before,
/// each in its own shortest duration.
pub fn plan_waypoints(
    vehicle: &Vehicle,
    site: &Site,
    start: &Pose,
    waypoints: &[(Target, Split)],
    opts: &TransferOptions,
) -> Result<Vec<Transfer>, WaypointRefused> {
    let mut out: Vec<Transfer> = Vec::with_capacity(waypoints.len());
    for (i, (target, split)) in waypoints.iter().enumerate() {
        let from = out.last().map_or(start, |t| &t.to);
        let t = plan_transfer(vehicle, site, from, *target, *split, opts).map_err(|refused| {
            WaypointRefused {
                index: i + 1,
                refused,
            }
        })?;
        out.push(t);
    }
    Ok(out)
}

/// The whole `goto` flight: take-off from `ground`, unfold to `start`, the transfers, hold
/// the last pose [`HOLD_S`], fold, land ([`Plan::transfers`]).
pub fn flight_plan(
    vehicle: &Vehicle,
    ground: &Pose,
    start: &Pose,
    transfers: &[Transfer],
    params: &PlanParams,
) -> Result<Plan, PlanError> {
    let legs: Vec<(Pose, f64)> = transfers
        .iter()
        .map(|t| (t.to.clone(), t.duration))
        .collect();
    Plan::transfers(vehicle, ground, start, &legs, HOLD_S, params)
}

/// The target poses of `split` for `target` from `from`, cheapest first, each within the
/// joint limits, above the ground and inside the geofence at rest.
pub fn solve_pose(
    vehicle: &Vehicle,
    site: &Site,
    from: &Pose,
    target: Target,
    split: Split,
    opts: &TransferOptions,
) -> Result<Vec<Pose>, Refusal> {
    let Some(arm) = vehicle.arms.first() else {
        // No arm: the end effector is P0.
        let p = target.point();
        let to = Pose {
            x0: p[0],
            z0: p[1],
            q: from.q.clone(),
        };
        return at_rest(vehicle, site, &to, opts).map(|()| vec![to]);
    };
    let p = target.point();
    if let Target::EndEffector(_) = target {
        let mut c = Clearance::new();
        c.sample(
            || "the target".into(),
            p[1],
            f64::NEG_INFINITY,
            -opts.ground_clearance,
            0.0,
        );
        if c.violated() {
            return Err(Refusal::Ground(Box::new(c)));
        }
    }
    let ee = end_effector(vehicle, from);
    let base = Pose {
        x0: from.x0 + p[0] - ee[0],
        z0: from.z0 + p[1] - ee[1],
        q: from.q.clone(),
    };
    let candidates = match (target, split) {
        (Target::Base(_), _) => vec![Pose {
            x0: p[0],
            z0: p[1],
            q: from.q.clone(),
        }],
        (Target::EndEffector(_), Split::Base) => vec![base],
        (Target::EndEffector(_), Split::Arm) => solve_arm(vehicle, arm, from, p)?,
        (Target::EndEffector(_), Split::Both) => solve_both(vehicle, arm, from, p, base),
    };
    let mut ok = Vec::with_capacity(candidates.len());
    let mut first_err = None;
    for c in candidates {
        match at_rest(vehicle, site, &c, opts) {
            Ok(()) => ok.push(c),
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    cheapest_first(vehicle, from, &mut ok);
    if ok.is_empty() {
        return Err(first_err.unwrap_or_else(|| reach_refusal(vehicle, from, p)));
    }
    Ok(ok)
}

/// How much longer than the shortest duration at which its nominal can be computed a transfer
/// takes when that is what binds ([`Binding::Nominal`]): at 1.278 s instead of 1.27 s the
/// paper's vehicle with a 6 cm attachment offset lost its nominal 0.57 s into a transfer,
/// at a tick between the check's samples.
pub const NOMINAL_MARGIN: f64 = 1.1;

/// The shortest duration [s] of the transfer `from` → `to` for which [`check_transfer`] is
/// feasible, what binds there, and the check at that duration ([`NOMINAL_MARGIN`] longer when
/// the nominal binds).
///
/// Halves (or doubles) from 1 s to bracket it, then bisects until the bracket is narrower than
/// `opts.tolerance` of it. The binding constraint is the one violated worst at the infeasible
/// end of the bracket, reported with its values at the duration returned.
pub fn shortest_duration(
    vehicle: &Vehicle,
    site: &Site,
    from: &Pose,
    to: &Pose,
    opts: &TransferOptions,
    ws: &mut Workspace,
) -> Result<(f64, Binding, TransferCheck), Refusal> {
    let limited = limited(vehicle, opts.limit_fraction);
    let vehicle = &limited;
    let mut check = |t: f64| check_transfer(vehicle, site, from, to, t, opts, ws);
    let t_min = opts.min_duration.max(MIN_DURATION_FLOOR_S);
    let t_max = opts.max_duration.max(t_min);
    let start = 1.0_f64.clamp(t_min, t_max);
    let first = check(start);
    // (infeasible duration and its check, feasible duration and its check)
    let (mut lo, mut hi) = if first.is_feasible() {
        let mut hi = (start, first);
        loop {
            let t = hi.0 / 2.0;
            if t < t_min {
                let at_min = check(t_min);
                if at_min.is_feasible() {
                    return Ok((t_min, Binding::Shortest(t_min), at_min));
                }
                break (Some((t_min, at_min)), hi);
            }
            let c = check(t);
            if c.is_feasible() {
                hi = (t, c);
            } else {
                break (Some((t, c)), hi);
            }
        }
    } else {
        let mut lo = (start, first);
        loop {
            if lo.0 >= t_max {
                return Err(refusal_of(&lo.1, t_max));
            }
            let t = (lo.0 * 2.0).min(t_max);
            let c = check(t);
            if c.is_feasible() {
                break (Some(lo), (t, c));
            }
            lo = (t, c);
        }
    };
    for _ in 0..MAX_BISECTIONS {
        let Some((t_lo, _)) = &lo else {
            break;
        };
        if hi.0 - t_lo <= opts.tolerance * hi.0 {
            break;
        }
        let mid = 0.5 * (t_lo + hi.0);
        let c = check(mid);
        if c.is_feasible() {
            hi = (mid, c);
        } else {
            lo = Some((mid, c));
        }
    }
    let binding = lo
        .as_ref()
        .and_then(|(_, c)| c.worst_violation())
        .map_or(Binding::Shortest(hi.0), |b| hi.1.same(&b));
    // Where the nominal binds, the instants whose pitch fails to converge form a band that
    // narrows to nothing at the bracket's edge, so the loop's ticks, which fall between the
    // check's samples, can still land in it there: take the margin.
    if let Binding::Nominal(_) = binding {
        let t = (hi.0 * NOMINAL_MARGIN).min(t_max);
        let c = check(t);
        if c.is_feasible() {
            return Ok((t, binding, c));
        }
    }
    Ok((hi.0, binding, hi.1))
}

/// Checks the transfer `from` → `to` in `duration` [s]: the feasibility check of the dynamic
/// nominal (eq. 9–17) at `opts.samples + 1` instants, the ground clearance of the feet (turned
/// by the nominal pitch θ0) and of every arm joint and tip (eq. 12), and P0 against the
/// geofence. A sample whose nominal cannot be computed is left out and recorded. Pass the
/// vehicle with the limits to check ([`TransferOptions::limit_fraction`] is applied by
/// [`shortest_duration`], not here).
pub fn check_transfer(
    vehicle: &Vehicle,
    site: &Site,
    from: &Pose,
    to: &Pose,
    duration: f64,
    opts: &TransferOptions,
    ws: &mut Workspace,
) -> TransferCheck {
    let plan = Plan::transfer_only(from, to, duration);
    let mut nominal_error = None;
    let mut feasibility = Feasibility::new(vehicle);
    let mut ground = Clearance::new();
    let mut geofence = Clearance::new();
    let n = opts.samples.max(1);
    let mut q = [0.0; MAX_LINKS];
    for i in 0..=n {
        // The same instants of t/T at every T, the last one exactly at the end.
        let t = if i == n {
            duration
        } else {
            duration * i as f64 / n as f64
        };
        let nominal = match evaluate(vehicle, &plan, t, FeedForwardMode::Dynamic, ws) {
            Ok(n) => n,
            Err(e) => {
                nominal_error.get_or_insert(e);
                continue;
            }
        };
        feasibility.sample(vehicle, &nominal, &ws.links, &ws.thrusts_dynamic);
        for (o, l) in q.iter_mut().zip(&ws.links) {
            *o = l.q;
        }
        let k = ws.links.len().min(MAX_LINKS);
        geometry(
            vehicle,
            site,
            nominal.p0,
            nominal.theta0,
            &q[..k],
            t,
            opts.ground_clearance,
            &mut ground,
            &mut geofence,
        );
    }
    TransferCheck {
        duration,
        report: feasibility.report(),
        ground,
        geofence,
        nominal_error,
    }
}

/// Tracks the ground clearance of every foot (in F0, turned by the pitch θ0:
/// `z = z0 + (R(θ0) (x_f, z_f))_z`, CONVENTIONS §1) and of every arm joint and tip (eq. 12), and
/// P0 against the geofence (the site's box at y = 0).
#[allow(clippy::too_many_arguments)]
fn geometry(
    vehicle: &Vehicle,
    site: &Site,
    p0: [f64; 2],
    theta0: f64,
    q: &[f64],
    t: f64,
    clearance: f64,
    ground: &mut Clearance,
    geofence: &mut Clearance,
) {
    let top = -clearance;
    for (i, f) in vehicle.base.feet.iter().enumerate() {
        let z = p0[1] + rotate_xz(theta0, [f.x, f.z])[1];
        ground.sample(|| format!("foot {}", i + 1), z, f64::NEG_INFINITY, top, t);
    }
    let mut points = [[0.0; 2]; MAX_LINKS + 1];
    let mut k = 0;
    for (a, arm) in vehicle.arms.iter().enumerate() {
        let m = arm.links.len();
        let q_arm = q.get(k..(k + m).min(q.len())).unwrap_or(&[]);
        arm.joint_positions(p0, theta0, arm.attachment, q_arm, &mut points);
        for (j, p) in points.iter().enumerate().take(m + 1).skip(1) {
            let name = || {
                if j == m {
                    format!("the tip of arm {}", a + 1)
                } else {
                    format!("the end of link {}", Vehicle::link_label(a, j - 1))
                }
            };
            ground.sample(name, p[1], f64::NEG_INFINITY, top, t);
        }
        k += m;
    }
    let (lo, hi) = (site.geofence_min, site.geofence_max);
    geofence.sample(|| "P0 (y)".into(), 0.0, lo[1], hi[1], t);
    geofence.sample(|| "P0 (x)".into(), p0[0], lo[0], hi[0], t);
    geofence.sample(|| "P0 (z)".into(), p0[1], lo[2], hi[2], t);
}

/// A pose at rest within its joint limits, above the ground and inside the geofence.
fn at_rest(
    vehicle: &Vehicle,
    site: &Site,
    pose: &Pose,
    opts: &TransferOptions,
) -> Result<(), Refusal> {
    if let Some(r) = joint_violation(vehicle, &pose.q) {
        return Err(r);
    }
    let (mut ground, mut fence) = (Clearance::new(), Clearance::new());
    geometry(
        vehicle,
        site,
        [pose.x0, pose.z0],
        0.0,
        &pose.q,
        0.0,
        opts.ground_clearance,
        &mut ground,
        &mut fence,
    );
    if fence.violated() {
        return Err(Refusal::Geofence(Box::new(fence)));
    }
    if ground.violated() {
        return Err(Refusal::Ground(Box::new(ground)));
    }
    Ok(())
}

/// The first joint outside its range at rest (θ0 = 0), if any.
fn joint_violation(vehicle: &Vehicle, q: &[f64]) -> Option<Refusal> {
    let n = vehicle.link_count().min(MAX_LINKS);
    let mut theta = [0.0; MAX_LINKS];
    vehicle.relative_from_absolute(0.0, q, &mut theta[..n]);
    vehicle
        .link_indices()
        .zip(&theta[..n])
        .find_map(|((i, j), th)| {
            let l = &vehicle.arms[i].links[j];
            (!(l.joint_min..=l.joint_max).contains(th)).then(|| Refusal::JointLimit {
                joint: format!("joint {}", Vehicle::link_label(i, j)),
                angle: *th,
                min: l.joint_min,
                max: l.joint_max,
            })
        })
}

/// The reachable vehicle: with its upper limits scaled by `fraction` (1: unchanged).
fn limited(vehicle: &Vehicle, fraction: f64) -> std::borrow::Cow<'_, Vehicle> {
    if fraction == 1.0 || !(fraction > 0.0 && fraction < 1.0) {
        return std::borrow::Cow::Borrowed(vehicle);
    }
    let mut v = vehicle.clone();
    v.rotors.thrust_max *= fraction;
    v.max_pitch *= fraction;
    for link in v.arms.iter_mut().flat_map(|a| a.links.iter_mut()) {
        link.actuator.velocity_limit *= fraction;
        link.actuator.torque_limit *= fraction;
    }
    std::borrow::Cow::Owned(v)
}

/// The refusal of a transfer infeasible at the longest duration: its worst violation.
fn refusal_of(c: &TransferCheck, t_max: f64) -> Refusal {
    match c.worst_violation() {
        Some(Binding::Ground(g)) => Refusal::Ground(Box::new(g)),
        Some(Binding::Geofence(g)) => Refusal::Geofence(Box::new(g)),
        Some(Binding::Limit(check)) => Refusal::Limit {
            check: Box::new(check),
            max_duration: t_max,
        },
        Some(Binding::Nominal(e)) => Refusal::Nominal(e),
        Some(Binding::Shortest(_)) | None => match &c.nominal_error {
            Some(e) => Refusal::Nominal(e.clone()),
            None => Refusal::Nominal(FlatnessError::FreeFall {
                t: f64::NAN,
                w_norm: f64::NAN,
            }),
        },
    }
}

// ---------------------------------------------------------------------------------------------
// Arm 1 at rest: its kinematics and the two solvers. θ are arm 1's relative joint angles; at
// rest q_k = Σ_{i≤k} θ_i (θ0 = 0).

/// Arm 1's tip relative to P0 at rest, `a + Σ_k R(q_k) d̄_k` (eq. 12), and its Jacobian in θ:
/// `∂tip/∂θ_j = Σ_{k≥j} R(q_k + π/2) d̄_k`, since `d/dq R(q) v = R(q + π/2) v` (the planner's
/// own kinematics).
fn arm_tip(arm: &Arm, theta: &[f64], jac: Option<&mut [[f64; 2]]>) -> [f64; 2] {
    let m = theta.len().min(MAX_LINKS);
    let mut q = [0.0; MAX_LINKS];
    arm.absolute_from_relative(0.0, &theta[..m], &mut q[..m]);
    let tip = arm.end_effector([0.0, 0.0], 0.0, arm.attachment, &q[..m]);
    if let Some(jac) = jac {
        let mut acc = [0.0; 2];
        for k in (0..m).rev() {
            let d = rotate_xz(q[k] + std::f64::consts::FRAC_PI_2, arm.links[k].d_bar());
            acc = [acc[0] + d[0], acc[1] + d[1]];
            if let Some(o) = jac.get_mut(k) {
                *o = acc;
            }
        }
    }
    tip
}

/// Arm 1's relative joint angles at rest of a flat pose.
fn arm_theta(arm: &Arm, q: &[f64]) -> Vec<f64> {
    let m = arm.links.len();
    let mut theta = vec![0.0; m];
    arm.relative_from_absolute(0.0, q.get(..m).unwrap_or(q), &mut theta);
    theta
}

/// `from` with arm 1 at the relative angles `theta` and P0 at `p0`.
fn with_arm(arm: &Arm, from: &Pose, p0: [f64; 2], theta: &[f64]) -> Pose {
    let mut q = from.q.clone();
    let m = theta.len().min(q.len());
    arm.absolute_from_relative(0.0, &theta[..m], &mut q[..m]);
    Pose {
        x0: p0[0],
        z0: p0[1],
        q,
    }
}

/// Arm 1's reach from its first joint: nearest and farthest [m].
fn reach(arm: &Arm) -> (f64, f64) {
    let lengths: Vec<f64> = arm
        .links
        .iter()
        .map(|l| {
            let d = l.d_bar();
            d[0].hypot(d[1])
        })
        .collect();
    let total: f64 = lengths.iter().sum();
    let longest = lengths.iter().copied().fold(0.0, f64::max);
    ((2.0 * longest - total).max(0.0), total)
}

/// Angle of the planar vector v = (x, z) from +z toward +x, so that `v = |v| (sin α, cos α)`
/// and `R(q) v` has angle `q + α` (CONVENTIONS §1).
fn angle_of(v: [f64; 2]) -> f64 {
    v[0].atan2(v[1])
}

/// `a` shifted by whole turns into [lo, hi], nearest `near`; `None` when no turn fits.
fn into_range(a: f64, lo: f64, hi: f64, near: f64) -> Option<f64> {
    use std::f64::consts::TAU;
    (-3..=3)
        .map(|k| a + TAU * f64::from(k))
        .filter(|v| (lo..=hi).contains(v))
        .min_by(|x, y| (x - near).abs().total_cmp(&(y - near).abs()))
}

/// Split `arm`: arm 1's poses that put its tip on `ee` with P0 held, least joint change first.
fn solve_arm(
    vehicle: &Vehicle,
    arm: &Arm,
    from: &Pose,
    ee: [f64; 2],
) -> Result<Vec<Pose>, Refusal> {
    let p0 = [from.x0, from.z0];
    let shoulder = [p0[0] + arm.attachment[0], p0[1] + arm.attachment[1]];
    let r = [ee[0] - shoulder[0], ee[1] - shoulder[1]];
    let distance = r[0].hypot(r[1]);
    let (min, max) = reach(arm);
    let reach_err = reach_refusal(vehicle, from, ee);
    let theta_s = arm_theta(arm, &from.q);
    let lims: Vec<(f64, f64)> = arm
        .links
        .iter()
        .map(|l| (l.joint_min, l.joint_max))
        .collect();
    let mut found = Vec::new();
    let mut limit_err = None;
    if arm.links.len() == 2 {
        // Two links: |r|² = A² + B² + 2AB cos δ with φ2 = φ1 + δ the absolute angles of the
        // links' d̄ (the law of cosines), φ1 = ∠r − atan2(B sin δ, A + B cos δ).
        let (a, b) = (arm.links[0].d_bar(), arm.links[1].d_bar());
        let (la, lb) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
        let c = (distance * distance - la * la - lb * lb) / (2.0 * la * lb);
        if !(-1.0 - 1e-12..=1.0 + 1e-12).contains(&c) || la == 0.0 || lb == 0.0 {
            return Err(reach_err);
        }
        let delta = c.clamp(-1.0, 1.0).acos();
        for d in [delta, -delta] {
            let phi1 = angle_of(r) - (lb * d.sin()).atan2(la + lb * d.cos());
            let q1 = phi1 - angle_of(a);
            let q2 = phi1 + d - angle_of(b);
            // Relative angles, each moved by whole turns into its range, nearest the start.
            let raw = [q1, q2 - q1];
            let mut theta = [0.0; 2];
            let mut ok = true;
            for k in 0..2 {
                match into_range(raw[k], lims[k].0, lims[k].1, theta_s[k]) {
                    Some(v) => theta[k] = v,
                    None => {
                        ok = false;
                        let near =
                            into_range(raw[k], -std::f64::consts::PI, std::f64::consts::PI, 0.0)
                                .unwrap_or(raw[k]);
                        limit_err.get_or_insert(joint_limit(k, near, lims[k]));
                    }
                }
            }
            if ok && !found.iter().any(|t: &Vec<f64>| close(t, &theta)) {
                found.push(theta.to_vec());
            }
        }
    } else {
        // Any other chain: the least-change solutions by a heavy penalty on the tip's error,
        // from several starts, then Newton steps on the tip alone (minimum norm), within the
        // joint ranges.
        let problem = Problem {
            arm,
            target: [ee[0] - p0[0], ee[1] - p0[1]],
            theta_s: theta_s.clone(),
            w_p: 1e8 / (BASE_COST_SCALE_M * BASE_COST_SCALE_M),
            w_q: 1.0 / (JOINT_COST_SCALE_RAD * JOINT_COST_SCALE_RAD),
            lims: lims.clone(),
        };
        let mut nearest: Option<(f64, Vec<f64>)> = None;
        for start in starts(&theta_s, &lims) {
            let theta = problem.polish(problem.minimise(&start));
            let tip = arm_tip(arm, &theta, None);
            let miss = (tip[0] - problem.target[0]).hypot(tip[1] - problem.target[1]);
            if miss < 1e-12 {
                if !found.iter().any(|t| close(t, &theta)) {
                    found.push(theta);
                }
            } else if nearest.as_ref().is_none_or(|(m, _)| miss < *m) {
                nearest = Some((miss, theta));
            }
        }
        if found.is_empty() && (min..=max).contains(&distance) {
            // Within reach but no solution inside the ranges: solve without them, and name the
            // first joint that solution puts outside its range (else the one the ranges stop).
            let free = Problem {
                lims: vec![(-10.0, 10.0); lims.len()],
                ..problem
            };
            let theta = free.polish(free.minimise(&theta_s));
            let tip = arm_tip(arm, &theta, None);
            let solved = (tip[0] - free.target[0]).hypot(tip[1] - free.target[1]) < 1e-12;
            let outside = |t: &[f64], tol: f64| {
                t.iter()
                    .zip(&lims)
                    .position(|(t, (lo, hi))| *t <= *lo + tol || *t >= *hi - tol)
            };
            limit_err = match (solved, nearest) {
                (true, _) => outside(&theta, 0.0).map(|k| joint_limit(k, theta[k], lims[k])),
                (false, Some((_, near))) => {
                    outside(&near, 1e-9).map(|k| joint_limit(k, near[k], lims[k]))
                }
                (false, None) => None,
            };
        }
    }
    if found.is_empty() {
        return Err(limit_err.unwrap_or(reach_err));
    }
    let mut poses: Vec<Pose> = found.iter().map(|t| with_arm(arm, from, p0, t)).collect();
    cheapest_first(vehicle, from, &mut poses);
    Ok(poses)
}

/// Arm 1's joint `k` (0-based) would need `angle` [rad], outside `range`.
fn joint_limit(k: usize, angle: f64, range: (f64, f64)) -> Refusal {
    Refusal::JointLimit {
        joint: format!("joint {}", Vehicle::link_label(0, k)),
        angle,
        min: range.0,
        max: range.1,
    }
}

/// Sorts poses by their [`effort`] from `from`, least first.
fn cheapest_first(vehicle: &Vehicle, from: &Pose, poses: &mut [Pose]) {
    poses.sort_by(|a, b| effort(vehicle, from, a).total_cmp(&effort(vehicle, from, b)));
}

/// Split `both`: the minimiser of [`effort`] over arm 1's angles (P0 takes the rest of the
/// move), from the start and from each arm solution; then the minimisers with the base made
/// cheaper (weights 10⁻¹ … 10⁻⁴ of the stated one), which lead toward the pure base split; and
/// the pure splits. The caller keeps the cheapest feasible one.
fn solve_both(vehicle: &Vehicle, arm: &Arm, from: &Pose, ee: [f64; 2], base: Pose) -> Vec<Pose> {
    let p0 = [from.x0, from.z0];
    let theta_s = arm_theta(arm, &from.q);
    let lims: Vec<(f64, f64)> = arm
        .links
        .iter()
        .map(|l| (l.joint_min, l.joint_max))
        .collect();
    let mut problem = Problem {
        arm,
        target: [ee[0] - p0[0], ee[1] - p0[1]],
        theta_s: theta_s.clone(),
        w_p: 1.0 / (BASE_COST_SCALE_M * BASE_COST_SCALE_M),
        w_q: 1.0 / (JOINT_COST_SCALE_RAD * JOINT_COST_SCALE_RAD),
        lims,
    };
    let arm_poses = solve_arm(vehicle, arm, from, ee).unwrap_or_default();
    let mut from_starts = starts(&theta_s, &problem.lims);
    from_starts.extend(arm_poses.iter().map(|p| arm_theta(arm, &p.q)));
    let mut thetas: Vec<Vec<f64>> = from_starts.iter().map(|s| problem.minimise(s)).collect();
    let optimum = thetas
        .iter()
        .min_by(|a, b| problem.cost(a).total_cmp(&problem.cost(b)))
        .cloned()
        .unwrap_or_else(|| theta_s.clone());
    let w = problem.w_p;
    let mut prev = optimum;
    for k in 1..=4 {
        problem.w_p = w * 10f64.powi(-k);
        prev = problem.minimise(&prev);
        thetas.push(prev.clone());
    }
    problem.w_p = w;
    let mut poses: Vec<Pose> = Vec::new();
    let mut seen: Vec<Vec<f64>> = Vec::new();
    for theta in thetas {
        if seen.iter().any(|t| close(t, &theta)) {
            continue;
        }
        // P0 takes what the arm does not: P0 = target − (a + Σ R(q_k) d̄_k) (eq. 12 at rest).
        let tip = arm_tip(arm, &theta, None);
        poses.push(with_arm(
            arm,
            from,
            [ee[0] - tip[0], ee[1] - tip[1]],
            &theta,
        ));
        seen.push(theta);
    }
    poses.extend(arm_poses);
    poses.push(base);
    poses
}

/// Where the solvers start: the start angles, each joint moved ±0.5 rad from them, and for
/// chains of up to three joints a grid of five angles per joint across its range. A straight
/// arm is a saddle of the cost for a target along it, so one start is not enough.
fn starts(theta_s: &[f64], lims: &[(f64, f64)]) -> Vec<Vec<f64>> {
    let m = theta_s.len();
    let mut out = vec![theta_s.to_vec()];
    for j in 0..m {
        for d in [-0.5, 0.5] {
            let mut t = theta_s.to_vec();
            t[j] += d;
            out.push(t);
        }
    }
    if m <= 3 {
        const PER_JOINT: usize = 5;
        let total = PER_JOINT.pow(m as u32);
        for mut code in 0..total {
            let mut t = vec![0.0; m];
            for (j, o) in t.iter_mut().enumerate() {
                let (lo, hi) = lims.get(j).copied().unwrap_or((-1.0, 1.0));
                let k = code % PER_JOINT;
                code /= PER_JOINT;
                *o = lo + (hi - lo) * (k as f64 + 0.5) / PER_JOINT as f64;
            }
            out.push(t);
        }
    }
    out
}

fn close(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
}

/// `min_θ w_p ‖target − tip(θ)‖² + w_q ‖θ − θ_s‖²` over arm 1's relative angles within their
/// ranges: `target − tip(θ)` is the base's displacement, so with the stated weights this is
/// [`effort`] (the planner's own least squares).
struct Problem<'a> {
    arm: &'a Arm,
    /// The tip's target relative to the start P0 [m].
    target: [f64; 2],
    theta_s: Vec<f64>,
    w_p: f64,
    w_q: f64,
    lims: Vec<(f64, f64)>,
}

impl Problem<'_> {
    fn cost(&self, theta: &[f64]) -> f64 {
        let tip = arm_tip(self.arm, theta, None);
        let e = [self.target[0] - tip[0], self.target[1] - tip[1]];
        let dq: f64 = theta
            .iter()
            .zip(&self.theta_s)
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        self.w_p * (e[0] * e[0] + e[1] * e[1]) + self.w_q * dq
    }

    fn project(&self, theta: &mut [f64]) {
        for (t, (lo, hi)) in theta.iter_mut().zip(&self.lims) {
            *t = t.clamp(*lo, *hi);
        }
    }

    /// Levenberg–Marquardt on the residual `[√w_p (target − tip); √w_q (θ − θ_s)]`, each step
    /// projected onto the joint ranges and kept only when it lowers the cost.
    fn minimise(&self, start: &[f64]) -> Vec<f64> {
        let m = start.len();
        let mut theta = start.to_vec();
        self.project(&mut theta);
        let mut cost = self.cost(&theta);
        let mut lambda = 1e-3;
        let mut jac = vec![[0.0; 2]; m];
        let (sp, sq) = (self.w_p.sqrt(), self.w_q.sqrt());
        for _ in 0..500 {
            let tip = arm_tip(self.arm, &theta, Some(&mut jac));
            let e = [self.target[0] - tip[0], self.target[1] - tip[1]];
            // Residual r and its Jacobian J (∂r/∂θ): the tip's rows are −√w_p ∂tip/∂θ.
            let mut jm = DMatrix::<f64>::zeros(2 + m, m);
            let mut r = DVector::<f64>::zeros(2 + m);
            for a in 0..2 {
                r[a] = sp * e[a];
                for j in 0..m {
                    jm[(a, j)] = -sp * jac[j][a];
                }
            }
            for j in 0..m {
                r[2 + j] = sq * (theta[j] - self.theta_s[j]);
                jm[(2 + j, j)] = sq;
            }
            let g = jm.transpose() * &r;
            let h = jm.transpose() * &jm;
            let mut improved = false;
            while lambda < 1e12 {
                let a = &h + DMatrix::<f64>::identity(m, m) * lambda;
                let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                    lambda *= 4.0;
                    continue;
                };
                let mut next: Vec<f64> =
                    theta.iter().zip(step.iter()).map(|(t, s)| t + s).collect();
                self.project(&mut next);
                let c = self.cost(&next);
                if c < cost {
                    let moved = next
                        .iter()
                        .zip(&theta)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max);
                    theta = next;
                    improved = moved > 1e-15 && (cost - c) > 1e-18 * cost.max(1e-300);
                    cost = c;
                    lambda = (lambda / 3.0).max(1e-12);
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
        }
        theta
    }

    /// Newton steps on the tip alone, minimum norm (`δ = Jᵀ (J Jᵀ)⁻¹ e`), projected onto the
    /// joint ranges: closes what the penalty leaves of the tip's error.
    fn polish(&self, mut theta: Vec<f64>) -> Vec<f64> {
        let m = theta.len();
        let mut jac = vec![[0.0; 2]; m];
        for _ in 0..50 {
            let tip = arm_tip(self.arm, &theta, Some(&mut jac));
            let e = [self.target[0] - tip[0], self.target[1] - tip[1]];
            if e[0].hypot(e[1]) < 1e-14 {
                break;
            }
            let j = DMatrix::<f64>::from_fn(2, m, |a, k| jac[k][a]);
            let jjt = &j * j.transpose();
            let Some(y) = jjt.lu().solve(&DVector::from_vec(e.to_vec())) else {
                break;
            };
            let step = j.transpose() * y;
            for (t, s) in theta.iter_mut().zip(step.iter()) {
                *t += s;
            }
            self.project(&mut theta);
        }
        theta
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flatness::FlatOutputs;

    const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
    const LAB: &str = include_str!("../../assets/sites/lab.toml");

    fn paper() -> Vehicle {
        Vehicle::from_toml(PAPER).expect("paper vehicle")
    }
    fn lab() -> Site {
        Site::from_toml(LAB).expect("lab site")
    }
    fn hover(v: &Vehicle) -> Pose {
        hover_pose(v, [0.0, DEFAULT_HOVER_Z0])
    }
    fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// Targets that every split reaches from the hover, within every limit.
    const REACHABLE: [[f64; 2]; 3] = [[0.3, -0.7], [-0.2, -0.6], [0.45, -0.95]];

    fn plan(v: &Vehicle, target: Target, split: Split) -> Transfer {
        plan_transfer(
            v,
            &lab(),
            &hover(v),
            target,
            split,
            &TransferOptions::default(),
        )
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn refusal(v: &Vehicle, site: &Site, target: Target, split: Split) -> Refused {
        match plan_transfer(
            v,
            site,
            &hover(v),
            target,
            split,
            &TransferOptions::default(),
        ) {
            Ok(t) => panic!("{target} {split} planned: {} s", t.duration),
            Err(e) => e,
        }
    }

    #[test]
    fn transfer_starts_and_ends_at_rest_to_the_fourth_derivative() {
        let v = paper();
        for split in Split::ALL {
            let t = plan(&v, Target::EndEffector(REACHABLE[0]), split);
            let plan = t.plan();
            let mut out = FlatOutputs::new(v.link_count());
            for (at, pose) in [(0.0, &t.from), (t.duration, &t.to)] {
                plan.eval(at, &mut out);
                let values = [out.p[0].v(), out.p[1].v()]
                    .into_iter()
                    .chain(out.q.iter().map(|q| q.v()));
                let want = [pose.x0, pose.z0].into_iter().chain(pose.q.iter().copied());
                for (got, want) in values.zip(want) {
                    assert!(
                        (got - want).abs() < 1e-12,
                        "{split} at t = {at}: {got} ≠ {want}"
                    );
                }
                for j in out.p.iter().chain(&out.q) {
                    for k in 1..5 {
                        assert!(
                            j.d(k).abs() < 1e-9,
                            "{split}: derivative {k} at t = {at} is {}",
                            j.d(k)
                        );
                    }
                }
            }
            // Continuous to the 4th derivative across each end: just inside, every derivative
            // 1–4 is as small as the 5th (about 6e4 here) times the distance.
            let eps = 1e-9;
            for at in [eps, t.duration - eps] {
                plan.eval(at, &mut out);
                for j in out.p.iter().chain(&out.q) {
                    for k in 1..5 {
                        assert!(
                            j.d(k).abs() < 1e-3,
                            "{split}: derivative {k} jumps near t = {at}: {}",
                            j.d(k)
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn the_final_end_effector_is_on_the_target_for_every_split() {
        for v in [
            paper(),
            Vehicle::from_toml(include_str!("../../assets/vehicles/dual-3dof.toml")).expect("dual"),
        ] {
            for target in [[0.25, -0.7], [-0.15, -0.55]] {
                for split in Split::ALL {
                    let t = plan(&v, Target::EndEffector(target), split);
                    let ee = end_effector(&v, &t.to);
                    assert!(
                        dist(ee, target) < 1e-9,
                        "{} {split}: {ee:?} ≠ {target:?}",
                        v.name
                    );
                    // The nominal at the end agrees: at rest, θ0 = 0 (eq. 10).
                    let mut ws = Workspace::new(&v);
                    let n = evaluate(&v, &t.plan(), t.duration, FeedForwardMode::Dynamic, &mut ws)
                        .expect("nominal");
                    assert!(n.theta0.abs() < 1e-12 && n.dtheta0.abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn each_split_moves_what_it_says() {
        let v = paper();
        for target in REACHABLE {
            let arm = plan(&v, Target::EndEffector(target), Split::Arm);
            let base = plan(&v, Target::EndEffector(target), Split::Base);
            let both = plan(&v, Target::EndEffector(target), Split::Both);
            let h = hover(&v);
            assert_eq!((arm.to.x0, arm.to.z0), (h.x0, h.z0), "arm: the base holds");
            assert_eq!(base.to.q, h.q, "base: the arm holds its angles");
            assert!(
                both.cost <= arm.cost + 1e-12 && both.cost <= base.cost + 1e-12,
                "both {} > arm {} or base {}",
                both.cost,
                arm.cost,
                base.cost
            );
            // The costs are the stated ones: base ‖ΔP0‖²/(0.1 m)², arm Σ Δθ²/(1 rad)².
            let dp = (base.to.x0 - h.x0).powi(2) + (base.to.z0 - h.z0).powi(2);
            assert!((base.cost - dp / 0.01).abs() < 1e-9);
        }
    }

    #[test]
    fn both_is_a_stationary_point_of_its_cost() {
        // Inside the joint ranges, the chosen pose minimises J over arm 1's angles (P0 takes
        // the rest of the move): its gradient vanishes, by central differences.
        let v = paper();
        let arm = &v.arms[0];
        let h = hover(&v);
        for target in REACHABLE {
            let t = plan(&v, Target::EndEffector(target), Split::Both);
            let theta = arm_theta(arm, &t.to.q);
            let j = |th: &[f64]| {
                let tip = arm_tip(arm, th, None);
                let to = with_arm(arm, &h, [target[0] - tip[0], target[1] - tip[1]], th);
                effort(&v, &h, &to)
            };
            assert!((j(&theta) - t.cost).abs() < 1e-12);
            for k in 0..theta.len() {
                let e = 1e-6;
                let (mut a, mut b) = (theta.clone(), theta.clone());
                a[k] += e;
                b[k] -= e;
                let g = (j(&a) - j(&b)) / (2.0 * e);
                assert!(g.abs() < 1e-5, "{target:?}: ∂J/∂θ_{k} = {g}");
            }
        }
    }

    #[test]
    fn the_duration_is_the_shortest_and_its_binding_limit_is_violated_just_below() {
        let v = paper();
        let site = lab();
        let o = TransferOptions::default();
        let mut ws = Workspace::new(&v);
        let mut kinds = Vec::new();
        for (target, split) in [
            (Target::EndEffector([0.3, -0.7]), Split::Both),
            (Target::EndEffector([0.3, -0.7]), Split::Arm),
            (Target::EndEffector([-0.2, -0.6]), Split::Base),
            (Target::Base([1.0, -1.5]), Split::Both),
        ] {
            let t = plan(&v, target, split);
            let at = check_transfer(&v, &site, &t.from, &t.to, t.duration, &o, &mut ws);
            assert!(
                at.is_feasible(),
                "{target} {split}: infeasible at its own duration"
            );
            let below = check_transfer(&v, &site, &t.from, &t.to, 0.98 * t.duration, &o, &mut ws);
            assert!(
                !below.is_feasible(),
                "{target} {split}: feasible at 0.98 T = {}",
                0.98 * t.duration
            );
            let violated: Vec<(&str, String)> = below
                .report
                .violations()
                .map(|c| (Binding::Limit(c.clone()).kind(), c.subject.clone()))
                .chain(
                    below
                        .ground
                        .violated()
                        .then(|| ("ground", below.ground.subject.clone())),
                )
                .chain(
                    below
                        .geofence
                        .violated()
                        .then(|| ("geofence", below.geofence.subject.clone())),
                )
                .collect();
            let named = (t.binding.kind(), t.binding.subject().to_string());
            assert!(
                violated.contains(&named),
                "{target} {split}: {named:?} not among {violated:?}"
            );
            // At T the binding limit is active: its margin is small against its range.
            if let Binding::Limit(c) = &t.binding {
                assert!(
                    c.margin >= 0.0 && c.margin < 0.02 * c.hi.abs().max(c.lo.abs()),
                    "{c}"
                );
            }
            kinds.push(named.0);
        }
        assert!(
            kinds.contains(&"thrust_high") && kinds.contains(&"joint_velocity"),
            "{kinds:?}"
        );
    }

    #[test]
    fn refusals_name_the_split_and_the_binding_constraint() {
        let v = paper();
        let site = lab();
        let ee = Target::EndEffector;
        // Reach: 0.71 m from the shoulder, the arm is 0.54 m long.
        let r = refusal(&v, &site, ee([0.5, -0.5]), Split::Arm);
        assert_eq!(r.reason.kind(), "reach");
        assert!(
            r.to_string().contains("split `arm`") && r.to_string().contains("out of reach"),
            "{r}"
        );
        // A joint limit: 0.1 m below the shoulder needs the elbow folded 160°, past its 150°.
        let r = refusal(&v, &site, ee([0.0, -0.9]), Split::Arm);
        assert!(
            matches!(&r.reason, Refusal::JointLimit { joint, .. } if joint == "joint 1_2"),
            "{r}"
        );
        // And straight above P0 needs the shoulder at 130°, past its 110°.
        let r = refusal(&v, &site, ee([0.0, -1.3]), Split::Arm);
        assert!(
            matches!(&r.reason, Refusal::JointLimit { joint, .. } if joint == "joint 1_1"),
            "{r}"
        );
        // The geofence: P0 would have to leave the 3 m box, whatever the split.
        for split in Split::ALL {
            let r = refusal(&v, &site, ee([3.6, -0.7]), split);
            let kind = r.reason.kind();
            assert!(
                kind == "geofence" || (split == Split::Arm && kind == "reach"),
                "{r}"
            );
        }
        let small = Site {
            geofence_max: [0.2, 3.0, 0.1],
            ..site.clone()
        };
        let r = refusal(&v, &small, Target::Base([0.5, -1.0]), Split::Both);
        assert_eq!((r.reason.kind(), r.split), ("geofence", Split::Base), "{r}");
        assert!(r.to_string().contains("P0 (x)"), "{r}");
        // The ground: a target under it, and a base target that puts the tip under it.
        for split in Split::ALL {
            let r = refusal(&v, &site, ee([0.3, 0.1]), split);
            assert_eq!(r.reason.kind(), "ground", "{r}");
            assert!(r.to_string().contains("below the ground"), "{r}");
        }
        let r = refusal(&v, &site, Target::Base([0.0, -0.5]), Split::Both);
        assert!(
            matches!(&r.reason, Refusal::Ground(c) if c.subject == "the tip of arm 1"),
            "{r}"
        );
        // A limit no duration satisfies: with 4.3 N rotors (hover needs 3.85 N each), holding
        // the arm straight out forward needs more base torque than the front rotors give.
        assert_eq!(PAPER.matches("thrust_max = 5.26").count(), 1);
        let weak = Vehicle::from_toml(&PAPER.replace("thrust_max = 5.26", "thrust_max = 4.3"))
            .expect("weak");
        let r = refusal(&weak, &site, ee([0.5, -1.0]), Split::Arm);
        assert!(
            matches!(&r.reason, Refusal::Limit { check, .. } if check.limit == Limit::ThrustHigh),
            "{r}"
        );
    }

    #[test]
    fn waypoints_chain_rest_to_rest_into_one_c4_flight() {
        let v = paper();
        let site = lab();
        let o = TransferOptions::default();
        let h = hover(&v);
        let queue = [
            (Target::EndEffector([0.3, -0.7]), Split::Both),
            (Target::Base([0.5, -1.2]), Split::Both),
            (Target::EndEffector([0.2, -0.8]), Split::Arm),
        ];
        let transfers = plan_waypoints(&v, &site, &h, &queue, &o).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(transfers.len(), 3);
        assert_eq!(transfers[0].from, h);
        for w in transfers.windows(2) {
            assert_eq!(w[1].from, w[0].to, "each starts where the last one rests");
        }
        // Each its own shortest: the same as planned alone from its start.
        for (t, (target, split)) in transfers.iter().zip(&queue) {
            let alone = plan_transfer(&v, &site, &t.from, *target, *split, &o).expect("alone");
            assert_eq!(alone.duration, t.duration);
        }
        let ground = Pose::rest(&v, 0.0);
        let flight =
            flight_plan(&v, &ground, &h, &transfers, &PlanParams::default()).expect("plan");
        use crate::flatness::SegmentKind as K;
        let kinds: Vec<K> = flight.segments().iter().map(|s| s.kind).collect();
        assert_eq!(
            kinds,
            [
                K::Takeoff,
                K::Unfold,
                K::Transfer,
                K::Transfer,
                K::Transfer,
                K::Hover,
                K::Fold,
                K::Land
            ]
        );
        let hold = &flight.segments()[5];
        assert_eq!(hold.duration, HOLD_S);
        assert_eq!(hold.endpoints().map(|(a, _)| a), Some(&transfers[2].to));
        assert_eq!(flight.task_start(), flight.segments()[2].t0);
        for (s, t) in flight.segments()[2..5].iter().zip(&transfers) {
            assert_eq!(s.duration, t.duration);
        }
        // C⁴ at every join: value and derivatives 1–4 agree on both sides.
        let (mut a, mut b) = (
            FlatOutputs::new(v.link_count()),
            FlatOutputs::new(v.link_count()),
        );
        for s in &flight.segments()[1..] {
            flight.eval(s.t0 - 1e-9, &mut a);
            flight.eval(s.t0, &mut b);
            for (ja, jb) in a.p.iter().zip(&b.p).chain(a.q.iter().zip(&b.q)) {
                for k in 0..5 {
                    assert!(
                        (ja.d(k) - jb.d(k)).abs() < 1e-3,
                        "{} at {}: derivative {k}",
                        s.kind,
                        s.t0
                    );
                }
            }
        }
        // The whole flight is feasible, and starts and ends on the ground.
        let mut ws = Workspace::new(&v);
        let report = crate::flatness::sweep(
            &v,
            &flight,
            FeedForwardMode::Dynamic,
            200.0,
            &mut ws,
            |_, _| {},
        )
        .expect("sweep");
        assert!(report.is_feasible(), "{report}");
        flight.eval(flight.duration(), &mut a);
        assert!((a.p[1].v() - v.rest.z0).abs() < 1e-12);
    }

    #[test]
    fn a_smaller_limit_fraction_takes_longer() {
        let v = paper();
        let full = plan(&v, Target::EndEffector([0.3, -0.7]), Split::Both);
        let o = TransferOptions {
            limit_fraction: 0.8,
            ..TransferOptions::default()
        };
        let slow = plan_transfer(
            &v,
            &lab(),
            &hover(&v),
            Target::EndEffector([0.3, -0.7]),
            Split::Both,
            &o,
        )
        .expect("plan");
        assert!(
            slow.duration > full.duration,
            "{} ≤ {}",
            slow.duration,
            full.duration
        );
        assert!(slow.check.report.is_feasible());
    }

    #[test]
    fn a_move_of_nothing_takes_the_shortest_transfer() {
        let v = paper();
        let h = hover(&v);
        let t = plan(&v, Target::EndEffector(end_effector(&v, &h)), Split::Both);
        assert_eq!(
            t.binding,
            Binding::Shortest(TransferOptions::default().min_duration)
        );
        assert_eq!(t.to, h);
    }

    #[test]
    fn splits_parse_and_print() {
        for s in Split::ALL {
            assert_eq!(s.as_str().parse::<Split>(), Ok(s));
        }
        assert!("elbow"
            .parse::<Split>()
            .unwrap_err()
            .contains("arm, base or both"));
        assert_eq!(Split::default(), Split::Both);
    }
}
