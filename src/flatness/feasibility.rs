//! Feasibility of a nominal against the vehicle's limits, with named results in the spirit of
//! mav_trajectory_generation (Feasible / InfeasibleThrustHigh / …).
//!
//! Limits are checked on the *dynamic* nominal, whatever the feed-forward mode: it is what the
//! vehicle must physically produce to fly the trajectory. Joint speeds and torques are checked at
//! the motors, through each transmission (a belt moves two motors).

use super::nominal::{LinkNominal, Nominal};
use crate::vehicle::Vehicle;
use std::fmt;

/// Fraction of the maximum rotor thrust above which a warning is raised: feedback needs headroom.
pub const THRUST_HEADROOM_WARNING: f64 = 0.9;

/// Which limit a check is about; its name is the result when violated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    ThrustHigh,
    ThrustLow,
    JointAngle,
    JointVelocity,
    JointTorque,
    Pitch,
    /// Not a violation: a rotor above 90 % of its maximum.
    ThrustHeadroom,
}

impl Limit {
    /// The named result when this limit is violated.
    pub fn infeasible_name(&self) -> &'static str {
        match self {
            Self::ThrustHigh => "InfeasibleThrustHigh",
            Self::ThrustLow => "InfeasibleThrustLow",
            Self::JointAngle => "InfeasibleJointAngle",
            Self::JointVelocity => "InfeasibleJointVelocity",
            Self::JointTorque => "InfeasibleJointTorque",
            Self::Pitch => "InfeasiblePitch",
            Self::ThrustHeadroom => "WarningThrustHeadroom",
        }
    }
    fn unit(&self) -> &'static str {
        match self {
            Self::ThrustHigh | Self::ThrustLow | Self::ThrustHeadroom => "N",
            Self::JointAngle | Self::Pitch => "rad",
            Self::JointVelocity => "rad/s",
            Self::JointTorque => "N m",
        }
    }
}

/// One limit on one subject (a rotor, a joint, a motor, the base), tracked over the samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub limit: Limit,
    /// What is limited, e.g. `rotor 2`, `joint 1_2`, `motor 1_2`, `base`.
    pub subject: String,
    /// Allowed range [lo, hi] in the limit's unit.
    pub lo: f64,
    pub hi: f64,
    /// The sample with the smallest margin: its value, time, and the margin (negative = violated).
    pub worst_value: f64,
    pub worst_t: f64,
    pub margin: f64,
    /// First time the limit was exceeded [s].
    pub first_violation_t: Option<f64>,
}

impl Check {
    fn new(limit: Limit, subject: String, lo: f64, hi: f64) -> Self {
        Self {
            limit,
            subject,
            lo,
            hi,
            worst_value: f64::NAN,
            worst_t: f64::NAN,
            margin: f64::INFINITY,
            first_violation_t: None,
        }
    }

    #[inline]
    fn sample(&mut self, t: f64, v: f64) {
        // A NaN is the worst possible sample.
        let m = if v.is_nan() {
            f64::NEG_INFINITY
        } else {
            (self.hi - v).min(v - self.lo)
        };
        if m < self.margin {
            self.margin = m;
            self.worst_value = v;
            self.worst_t = t;
        }
        if m < 0.0 && self.first_violation_t.is_none() {
            self.first_violation_t = Some(t);
        }
    }

    pub fn violated(&self) -> bool {
        self.first_violation_t.is_some()
    }
}

/// Degrees for an angle limit, the check's own unit otherwise.
fn shown(c: &Check, v: f64) -> String {
    match c.limit {
        Limit::JointAngle | Limit::Pitch => format!("{:.1}°", v.to_degrees()),
        Limit::JointVelocity => format!("{v:.2} rad/s"),
        Limit::JointTorque => format!("{v:.3} N m"),
        _ => format!("{v:.2} N"),
    }
}

impl Check {
    /// A violated limit in plain words: "rotor 2 thrust above its 5.26 N maximum from t = 12.30 s
    /// (worst 6.10 N at t = 13.00 s)". Angles in degrees; no internal names, no infinities.
    pub fn plain(&self) -> String {
        let c = self;
        let what = match c.limit {
            Limit::ThrustHigh => {
                format!("{} thrust above its {} maximum", c.subject, shown(c, c.hi))
            }
            Limit::ThrustLow => {
                format!("{} thrust below its {} minimum", c.subject, shown(c, c.lo))
            }
            Limit::ThrustHeadroom => format!(
                "{} thrust above {} (90 % of its maximum)",
                c.subject,
                shown(c, c.hi)
            ),
            Limit::JointAngle => format!(
                "{} angle outside its {} to {} range",
                c.subject,
                shown(c, c.lo),
                shown(c, c.hi)
            ),
            Limit::JointVelocity => {
                format!("{} speed beyond its ±{} limit", c.subject, shown(c, c.hi))
            }
            Limit::JointTorque => {
                format!("{} torque beyond its ±{} limit", c.subject, shown(c, c.hi))
            }
            Limit::Pitch => format!("pitch beyond its ±{} limit", shown(c, c.hi)),
        };
        let from = c
            .first_violation_t
            .map_or(String::new(), |t| format!(" from t = {t:.2} s"));
        format!(
            "{what}{from} (worst {} at t = {:.2} s)",
            shown(c, c.worst_value),
            c.worst_t
        )
    }
}

impl fmt::Display for Check {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let u = self.limit.unit();
        write!(
            f,
            "{} {}: worst {:.4} {u} at t = {:.3} s, allowed [{:.4}, {:.4}] {u}, margin {:.4} {u}",
            self.limit.infeasible_name(),
            self.subject,
            self.worst_value,
            self.worst_t,
            self.lo,
            self.hi,
            self.margin
        )?;
        if let Some(t) = self.first_violation_t {
            write!(f, ", first exceeded at t = {t:.3} s")?;
        }
        Ok(())
    }
}

/// Accumulates checks over the samples of a nominal. Allocation-free per sample.
#[derive(Debug, Clone)]
pub struct Feasibility {
    checks: Vec<Check>,
    rotor_high: usize,
    rotor_low: usize,
    headroom: usize,
    angle: usize,
    velocity: usize,
    torque: usize,
    pitch: usize,
    motor_velocity: Vec<f64>,
    motor_torque: Vec<f64>,
    samples: usize,
}

impl Feasibility {
    pub fn new(vehicle: &Vehicle) -> Self {
        let r = vehicle.rotors.count();
        let n = vehicle.link_count();
        let rot = &vehicle.rotors;
        let mut checks = Vec::with_capacity(4 * r + 3 * n + 1);
        let rotor_high = checks.len();
        for i in 0..r {
            checks.push(Check::new(
                Limit::ThrustHigh,
                format!("rotor {}", i + 1),
                f64::NEG_INFINITY,
                rot.thrust_max,
            ));
        }
        let rotor_low = checks.len();
        for i in 0..r {
            checks.push(Check::new(
                Limit::ThrustLow,
                format!("rotor {}", i + 1),
                rot.thrust_min,
                f64::INFINITY,
            ));
        }
        let headroom = checks.len();
        for i in 0..r {
            checks.push(Check::new(
                Limit::ThrustHeadroom,
                format!("rotor {}", i + 1),
                f64::NEG_INFINITY,
                THRUST_HEADROOM_WARNING * rot.thrust_max,
            ));
        }
        let labels: Vec<(String, &crate::vehicle::Link)> = vehicle
            .link_indices()
            .map(|(i, j)| (Vehicle::link_label(i, j), &vehicle.arms[i].links[j]))
            .collect();
        let angle = checks.len();
        for (l, link) in &labels {
            checks.push(Check::new(
                Limit::JointAngle,
                format!("joint {l}"),
                link.joint_min,
                link.joint_max,
            ));
        }
        let velocity = checks.len();
        for (l, link) in &labels {
            let v = link.actuator.velocity_limit;
            checks.push(Check::new(
                Limit::JointVelocity,
                format!("motor {l}"),
                -v,
                v,
            ));
        }
        let torque = checks.len();
        for (l, link) in &labels {
            let m = link.actuator.torque_limit;
            checks.push(Check::new(Limit::JointTorque, format!("motor {l}"), -m, m));
        }
        let pitch = checks.len();
        checks.push(Check::new(
            Limit::Pitch,
            "base".into(),
            -vehicle.max_pitch,
            vehicle.max_pitch,
        ));
        Self {
            checks,
            rotor_high,
            rotor_low,
            headroom,
            angle,
            velocity,
            torque,
            pitch,
            motor_velocity: vec![0.0; n],
            motor_torque: vec![0.0; n],
            samples: 0,
        }
    }

    /// Adds one sample: the nominal, its links and the dynamic rotor thrusts.
    pub fn sample(
        &mut self,
        vehicle: &Vehicle,
        nominal: &Nominal,
        links: &[LinkNominal],
        thrusts_dynamic: &[f64],
    ) {
        let t = nominal.t;
        self.samples += 1;
        for (i, f) in thrusts_dynamic.iter().enumerate() {
            self.checks[self.rotor_high + i].sample(t, *f);
            self.checks[self.rotor_low + i].sample(t, *f);
            self.checks[self.headroom + i].sample(t, *f);
        }
        motor_rates_and_torques(
            vehicle,
            links,
            &mut self.motor_velocity,
            &mut self.motor_torque,
        );
        for (k, l) in links.iter().enumerate() {
            self.checks[self.angle + k].sample(t, l.theta);
            self.checks[self.velocity + k].sample(t, self.motor_velocity[k]);
            self.checks[self.torque + k].sample(t, self.motor_torque[k]);
        }
        self.checks[self.pitch].sample(t, nominal.theta0);
    }

    /// Forgets every sample (allocation-free), to check another trajectory.
    pub fn reset(&mut self) {
        for c in &mut self.checks {
            c.worst_value = f64::NAN;
            c.worst_t = f64::NAN;
            c.margin = f64::INFINITY;
            c.first_violation_t = None;
        }
        self.samples = 0;
    }

    /// True when no hard limit has been exceeded so far.
    pub fn is_feasible(&self) -> bool {
        self.checks
            .iter()
            .all(|c| c.limit == Limit::ThrustHeadroom || !c.violated())
    }

    /// The report over all samples so far.
    pub fn report(&self) -> FeasibilityReport {
        FeasibilityReport {
            checks: self.checks.clone(),
            samples: self.samples,
        }
    }
}

/// Motor speeds φ̇ = T θ̇ [rad/s] and torques m = T⁻ᵀ τ [N m] of each arm, where
/// φ_k = a_k θ_{k−1} + b_k θ_k (CONVENTIONS §1; the paper's belt gives m2 = τ2, m1 = τ1 − τ2).
pub fn motor_rates_and_torques(
    vehicle: &Vehicle,
    links: &[LinkNominal],
    motor_velocity: &mut [f64],
    motor_torque: &mut [f64],
) {
    let n = links.len().min(crate::vehicle::MAX_LINKS);
    let dtheta = LinkNominal::gather(links, |l| l.dtheta);
    let tau = LinkNominal::gather(links, |l| l.tau);
    let t = vehicle.transmissions();
    t.motor_from_joint(&dtheta[..n], motor_velocity);
    t.motor_torque_from_joint(&tau[..n], motor_torque);
}

/// The outcome of a feasibility check.
#[derive(Debug, Clone, PartialEq)]
pub struct FeasibilityReport {
    /// Every check, violated or not, with its margin.
    pub checks: Vec<Check>,
    pub samples: usize,
}

impl FeasibilityReport {
    /// True when no hard limit is exceeded (warnings allowed).
    pub fn is_feasible(&self) -> bool {
        self.violations().next().is_none()
    }

    /// The violated hard limits.
    pub fn violations(&self) -> impl Iterator<Item = &Check> {
        self.checks
            .iter()
            .filter(|c| c.limit != Limit::ThrustHeadroom && c.violated())
    }

    /// Rotors above 90 % of their maximum thrust.
    pub fn warnings(&self) -> impl Iterator<Item = &Check> {
        self.checks
            .iter()
            .filter(|c| c.limit == Limit::ThrustHeadroom && c.violated())
    }

    /// `Feasible`, or the name of the first violated limit (by time).
    pub fn outcome(&self) -> &'static str {
        self.violations()
            .min_by(|a, b| {
                a.first_violation_t
                    .partial_cmp(&b.first_violation_t)
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .map_or("Feasible", |c| c.limit.infeasible_name())
    }

    /// The smallest margin of each limit kind, as a fraction of its allowed half-range: how close
    /// the plan comes to each limit (for previews).
    pub fn tightest(&self, limit: Limit) -> Option<&Check> {
        self.checks
            .iter()
            .filter(|c| c.limit == limit)
            .min_by(|a, b| {
                a.margin
                    .partial_cmp(&b.margin)
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
    }
}

impl fmt::Display for FeasibilityReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "feasibility: {} ({} samples)",
            self.outcome(),
            self.samples
        )?;
        for c in self.violations() {
            writeln!(f, "  violated: {c}")?;
        }
        for c in self.warnings() {
            writeln!(
                f,
                "  warning: rotor above {:.0} % of its maximum thrust leaves little headroom for feedback: {c}",
                THRUST_HEADROOM_WARNING * 100.0
            )?;
        }
        for limit in [
            Limit::ThrustHigh,
            Limit::ThrustLow,
            Limit::JointAngle,
            Limit::JointVelocity,
            Limit::JointTorque,
            Limit::Pitch,
        ] {
            if let Some(c) = self.tightest(limit) {
                if !c.violated() {
                    writeln!(
                        f,
                        "  tightest {}: {} margin {:.4} {} (worst {:.4} at t = {:.3} s)",
                        match limit {
                            Limit::ThrustHigh => "max thrust",
                            Limit::ThrustLow => "min thrust",
                            Limit::JointAngle => "joint angle",
                            Limit::JointVelocity => "motor speed",
                            Limit::JointTorque => "motor torque",
                            Limit::Pitch => "pitch",
                            Limit::ThrustHeadroom => "headroom",
                        },
                        c.subject,
                        c.margin,
                        limit.unit(),
                        c.worst_value,
                        c.worst_t
                    )?;
                }
            }
        }
        Ok(())
    }
}
