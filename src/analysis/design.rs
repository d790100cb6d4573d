//! Gain design: a direct search on the exact discrete closed loop.
//!
//! The free parameters are the planar gains: K^P_p0 and K^D_p0 for x and z, K^P_R0 and K^D_R0
//! for pitch (eq. 3, 6), and k^P, k^D of every torque joint (eq. 7); the velocity joints keep
//! their k^P (eq. 8: each is a first-order loop, a real mode at −k^P). The search (Nelder–Mead
//! on the logarithms of the gains) minimises, over every loop configuration given (e.g. the
//! ideal model and the realistic lags with the state latency):
//!
//!   Σ 10·max(0, ζ_min − ζ) + 10·max(0, 1 − margin/target) + 0.1·Σ ln²(k/k_start)
//!
//! where ζ is the least damping ratio of all modes and margin the delay margin. The last term
//! keeps the gains near the starting set, so that the design changes only what it must. The
//! position gains K^P_p0 never go below the starting set's, so the position loop stays at least
//! as stiff as Table I's; the torque joints' k^P stay above half the starting set's. Roll and y take the pitch and x gains (the arm hangs below the CoM in
//! both planes, so the loaded inertias are alike); yaw keeps the starting gains.

use super::{analyse, AnalysisError, LoopConfig, OperatingPoint};
use crate::vehicle::{ActuatorKind, Gains, Vehicle};

/// Weight of `Σ ln²(k/k_start)`: how much the design prefers the starting set.
pub const REGULARISATION: f64 = 0.1;

/// The torque joints' k^P stay above this fraction of the starting set's.
pub const JOINT_STIFFNESS_FLOOR: f64 = 0.5;

/// How far past the damping target the search aims [ζ].
pub const DAMPING_ALLOWANCE: f64 = 0.02;

/// What the design aims for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignTargets {
    /// Least damping ratio of every mode.
    pub min_damping: f64,
    /// Delay margin [s] required on each configuration with `delay_margin` set.
    pub delay_margin: f64,
}

impl Default for DesignTargets {
    fn default() -> Self {
        Self {
            min_damping: 0.3,
            delay_margin: 0.030,
        }
    }
}

/// One configuration the design must hold on, and whether the delay target applies to it.
#[derive(Debug, Clone, Copy)]
pub struct Scenario {
    pub name: &'static str,
    pub config: LoopConfig,
    pub needs_delay_margin: bool,
}

/// The designed gains and how they score.
#[derive(Debug, Clone)]
pub struct DesignReport {
    pub gains: Gains,
    /// Per scenario: least damping ratio and delay margin [s].
    pub scores: Vec<(&'static str, f64, f64)>,
    /// All targets met.
    pub met: bool,
    pub evaluations: usize,
}

struct Param {
    get: fn(&Gains, usize) -> f64,
    set: fn(&mut Gains, usize, f64),
    index: usize,
    /// Never below this value.
    floor: f64,
}

fn vtol_params(start: &Gains) -> Vec<Param> {
    let mut out = Vec::new();
    // K^P_p0 x, z (floored at the start), K^D_p0 x, z, K^R0 pitch P and D.
    for axis in [0, 2] {
        out.push(Param {
            get: |g, a| g.vtol.k_p0_p[a],
            set: |g, a, v| g.vtol.k_p0_p[a] = v,
            index: axis,
            floor: start.vtol.k_p0_p[axis],
        });
        out.push(Param {
            get: |g, a| g.vtol.k_p0_d[a],
            set: |g, a, v| g.vtol.k_p0_d[a] = v,
            index: axis,
            floor: 0.0,
        });
    }
    out.push(Param {
        get: |g, a| g.vtol.k_r0_p[a],
        set: |g, a, v| g.vtol.k_r0_p[a] = v,
        index: 1,
        floor: 0.0,
    });
    out.push(Param {
        get: |g, a| g.vtol.k_r0_d[a],
        set: |g, a, v| g.vtol.k_r0_d[a] = v,
        index: 1,
        floor: 0.0,
    });
    out
}

/// Flat joint index → (arm, joint) for the get/set closures.
fn arm_of(g: &Gains, k: usize) -> (usize, usize) {
    let mut k = k;
    for (a, arm) in g.arms.iter().enumerate() {
        if k < arm.k_p.len() {
            return (a, k);
        }
        k -= arm.k_p.len();
    }
    (0, 0)
}

/// For each arm, the earlier arm with the same links (masses, inertias, geometry, actuators),
/// if any: such arms get the same joint gains (a mirrored pair moves alike).
fn arm_twins(vehicle: &Vehicle) -> Vec<Option<usize>> {
    let same = |a: &crate::vehicle::Arm, b: &crate::vehicle::Arm| {
        a.links.len() == b.links.len()
            && a.links.iter().zip(&b.links).all(|(x, y)| {
                x.mass == y.mass
                    && x.inertia == y.inertia
                    && x.d == y.d
                    && x.d_tilde == y.d_tilde
                    && x.motor_mass == y.motor_mass
                    && x.actuator.kind == y.actuator.kind
            })
    };
    (0..vehicle.arms.len())
        .map(|i| (0..i).find(|&j| same(&vehicle.arms[j], &vehicle.arms[i])))
        .collect()
}

fn joint_params(vehicle: &Vehicle, start: &Gains) -> Vec<Param> {
    let mut out = Vec::new();
    let mut k = 0;
    let twins = arm_twins(vehicle);
    for (i, arm) in vehicle.arms.iter().enumerate() {
        let first = k;
        for link in &arm.links {
            if link.actuator.kind == ActuatorKind::Torque && twins[i].is_none() {
                out.push(Param {
                    get: |g, k| {
                        let (a, j) = arm_of(g, k);
                        g.arms[a].k_p[j]
                    },
                    set: |g, k, v| {
                        let (a, j) = arm_of(g, k);
                        g.arms[a].k_p[j] = v
                    },
                    index: k,
                    // At least half as stiff as the starting set: a much softer joint sags
                    // onto the ground when it holds the arm at landing.
                    floor: JOINT_STIFFNESS_FLOOR * start.arms[i].k_p[k - first],
                });
                out.push(Param {
                    get: |g, k| {
                        let (a, j) = arm_of(g, k);
                        g.arms[a].k_d[j]
                    },
                    set: |g, k, v| {
                        let (a, j) = arm_of(g, k);
                        g.arms[a].k_d[j] = v
                    },
                    index: k,
                    floor: 0.0,
                });
            }
            k += 1;
        }
    }
    out
}

/// Designs gains for `vehicle` from `start`, holding on every scenario at the operating point.
pub fn design(
    vehicle: &Vehicle,
    start: &Gains,
    scenarios: &[Scenario],
    op: &OperatingPoint,
    targets: &DesignTargets,
    max_evaluations: usize,
) -> Result<DesignReport, AnalysisError> {
    super::check_gains(vehicle, start)?;
    let mut params = vtol_params(start);
    params.extend(joint_params(vehicle, start));
    let twins = arm_twins(vehicle);
    // A zero gain has no logarithm: start unused ones at a small positive value.
    let x0: Vec<f64> = params
        .iter()
        .map(|p| (p.get)(start, p.index).max(1e-3).ln())
        .collect();
    let build = |x: &[f64]| -> Gains {
        let mut g = start.clone();
        for (p, v) in params.iter().zip(x) {
            (p.set)(&mut g, p.index, v.exp().max(p.floor));
        }
        // A twin arm takes its twin's joint gains.
        for (i, t) in twins.iter().enumerate() {
            if let Some(t) = t {
                g.arms[i] = g.arms[*t].clone();
            }
        }
        // Roll and y follow pitch and x.
        g.vtol.k_r0_p[0] = g.vtol.k_r0_p[1];
        g.vtol.k_r0_d[0] = g.vtol.k_r0_d[1];
        g.vtol.k_p0_p[1] = g.vtol.k_p0_p[0];
        g.vtol.k_p0_d[1] = g.vtol.k_p0_d[0];
        g
    };
    let mut evaluations = 0;
    let score = |g: &Gains| -> Vec<(&'static str, f64, f64)> {
        scenarios
            .iter()
            .map(|s| match analyse(vehicle, g, &s.config, op) {
                Ok(a) => {
                    let z = a.modes.iter().map(|m| m.damping).fold(1.0, f64::min);
                    (s.name, z, a.delay_margin)
                }
                Err(_) => (s.name, -1.0, 0.0),
            })
            .collect()
    };
    let mut cost = |x: &[f64]| -> f64 {
        evaluations += 1;
        let g = build(x);
        let mut c = 0.0;
        for ((_, z, dm), s) in score(&g).iter().zip(scenarios) {
            // Aim a little past the target, so that rounding the gains keeps it.
            c += 10.0 * (targets.min_damping + DAMPING_ALLOWANCE - z).max(0.0);
            if s.needs_delay_margin {
                let ratio = if dm.is_finite() {
                    dm / targets.delay_margin
                } else {
                    2.0
                };
                c += 10.0 * (1.0 - ratio).max(0.0);
            }
        }
        c + REGULARISATION * x.iter().zip(&x0).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
    };
    let best = nelder_mead(&x0, 0.5, max_evaluations, &mut cost);
    let gains = build(&best);
    let scores = score(&gains);
    let met = scores.iter().zip(scenarios).all(|((_, z, dm), s)| {
        *z >= targets.min_damping - 1e-9 && (!s.needs_delay_margin || *dm >= targets.delay_margin)
    });
    Ok(DesignReport {
        gains,
        scores,
        met,
        evaluations,
    })
}

/// Nelder–Mead simplex minimisation from `x0` with initial step `step`.
fn nelder_mead(
    x0: &[f64],
    step: f64,
    max_eval: usize,
    f: &mut impl FnMut(&[f64]) -> f64,
) -> Vec<f64> {
    let n = x0.len();
    let mut simplex: Vec<(Vec<f64>, f64)> = Vec::with_capacity(n + 1);
    simplex.push((x0.to_vec(), f(x0)));
    for i in 0..n {
        let mut x = x0.to_vec();
        x[i] += step;
        let v = f(&x);
        simplex.push((x, v));
    }
    let mut evals = n + 1;
    while evals < max_eval {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let spread = simplex[n].1 - simplex[0].1;
        if spread.abs() < 1e-9 {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| simplex[..n].iter().map(|(x, _)| x[j]).sum::<f64>() / n as f64)
            .collect();
        let worst = simplex[n].clone();
        let along = |t: f64| -> Vec<f64> {
            centroid
                .iter()
                .zip(&worst.0)
                .map(|(c, w)| c + t * (c - w))
                .collect()
        };
        let xr = along(1.0);
        let fr = f(&xr);
        evals += 1;
        if fr < simplex[0].1 {
            let xe = along(2.0);
            let fe = f(&xe);
            evals += 1;
            simplex[n] = if fe < fr { (xe, fe) } else { (xr, fr) };
        } else if fr < simplex[n - 1].1 {
            simplex[n] = (xr, fr);
        } else {
            let xc = along(if fr < worst.1 { 0.5 } else { -0.5 });
            let fc = f(&xc);
            evals += 1;
            if fc < worst.1.min(fr) {
                simplex[n] = (xc, fc);
            } else {
                // Shrink toward the best.
                let best = simplex[0].0.clone();
                for item in simplex.iter_mut().skip(1) {
                    let x: Vec<f64> = item
                        .0
                        .iter()
                        .zip(&best)
                        .map(|(a, b)| b + 0.5 * (a - b))
                        .collect();
                    let v = f(&x);
                    *item = (x, v);
                }
                evals += n;
            }
        }
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    simplex.swap_remove(0).0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nelder_mead_finds_a_quadratic_minimum() {
        let mut f = |x: &[f64]| (x[0] - 1.0).powi(2) + 3.0 * (x[1] + 2.0).powi(2);
        let x = nelder_mead(&[0.0, 0.0], 0.5, 2000, &mut f);
        assert!(
            (x[0] - 1.0).abs() < 1e-3 && (x[1] + 2.0).abs() < 1e-3,
            "{x:?}"
        );
    }
}
