//! Gain margins of each loop, the inertia margin, and the stable range of each gain.

use super::{spectral_radius, AnalysisError, LoopConfig, OperatingPoint};
use crate::vehicle::{Gains, Vehicle};

/// How far one loop's gains (P and D together) can be scaled before the loop goes unstable.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopMargin {
    /// "position x", "altitude z", "pitch", "joint 1.2".
    pub name: String,
    /// Largest factor below 1 that is unstable (0 when none in [1e−3, 1]).
    pub lower: f64,
    /// Smallest factor above 1 that is unstable (infinite when none up to 1e3).
    pub upper: f64,
}

/// Every margin of a gains set.
#[derive(Debug, Clone, PartialEq)]
pub struct Margins {
    pub loops: Vec<LoopMargin>,
    /// The base's pitch inertia can grow by this factor before the loop goes unstable
    /// (infinite when 100× still holds).
    pub inertia_factor: f64,
    /// The same as extra pitch inertia [kg m²].
    pub inertia_added: f64,
}

/// The stable interval of one scalar gain, the others held.
#[derive(Debug, Clone, PartialEq)]
pub struct GainBound {
    /// The gains file's field, e.g. `vtol.k_r0_d[1]`.
    pub field: String,
    pub value: f64,
    /// Smallest and largest stable value found (within [0, 1000 × value]).
    pub min: f64,
    pub max: f64,
}

const RANGE: f64 = 1e3;
const BISECTIONS: usize = 18;

fn stable(
    v: &Vehicle,
    g: &Gains,
    cfg: &LoopConfig,
    op: &OperatingPoint,
) -> Result<bool, AnalysisError> {
    Ok(spectral_radius(v, g, cfg, op)? < 1.0)
}

/// A scalar field of the gains, addressable for scaling.
#[derive(Debug, Clone, Copy)]
enum Field {
    Vtol { which: usize, axis: usize },
    Arm { arm: usize, d: bool, joint: usize },
}

fn get(g: &Gains, f: Field) -> f64 {
    match f {
        Field::Vtol { which, axis } => {
            let v = &g.vtol;
            [v.k_p0_p, v.k_p0_d, v.k_r0_p, v.k_r0_d][which][axis]
        }
        Field::Arm { arm, d, joint } => {
            let a = &g.arms[arm];
            if d {
                a.k_d[joint]
            } else {
                a.k_p[joint]
            }
        }
    }
}

fn set(g: &mut Gains, f: Field, x: f64) {
    match f {
        Field::Vtol { which, axis } => {
            let v = &mut g.vtol;
            let arr = match which {
                0 => &mut v.k_p0_p,
                1 => &mut v.k_p0_d,
                2 => &mut v.k_r0_p,
                _ => &mut v.k_r0_d,
            };
            arr[axis] = x;
        }
        Field::Arm { arm, d, joint } => {
            let a = &mut g.arms[arm];
            if d {
                a.k_d[joint] = x;
            } else {
                a.k_p[joint] = x;
            }
        }
    }
}

fn field_name(f: Field) -> String {
    match f {
        Field::Vtol { which, axis } => format!(
            "vtol.{}[{axis}]",
            ["k_p0_p", "k_p0_d", "k_r0_p", "k_r0_d"][which]
        ),
        Field::Arm { arm, d, joint } => {
            format!("arms[{arm}].{}[{joint}]", if d { "k_d" } else { "k_p" })
        }
    }
}

/// The planar loops and the fields each one scales.
fn loops(vehicle: &Vehicle) -> Vec<(String, Vec<Field>)> {
    let mut out = vec![
        (
            "position x".to_string(),
            vec![
                Field::Vtol { which: 0, axis: 0 },
                Field::Vtol { which: 1, axis: 0 },
            ],
        ),
        (
            "altitude z".to_string(),
            vec![
                Field::Vtol { which: 0, axis: 2 },
                Field::Vtol { which: 1, axis: 2 },
            ],
        ),
        (
            "pitch".to_string(),
            vec![
                Field::Vtol { which: 2, axis: 1 },
                Field::Vtol { which: 3, axis: 1 },
            ],
        ),
    ];
    for (a, arm) in vehicle.arms.iter().enumerate() {
        for j in 0..arm.links.len() {
            out.push((
                format!("joint {}.{}", a + 1, j + 1),
                vec![
                    Field::Arm {
                        arm: a,
                        d: false,
                        joint: j,
                    },
                    Field::Arm {
                        arm: a,
                        d: true,
                        joint: j,
                    },
                ],
            ));
        }
    }
    out
}

/// The planar scalar gains (the ones the analysis sees).
fn planar_fields(vehicle: &Vehicle) -> Vec<Field> {
    loops(vehicle).into_iter().flat_map(|(_, f)| f).collect()
}

/// Bisects the boundary between `good` (stable) and `bad` (unstable) on a log scale.
fn bisect(
    mut good: f64,
    mut bad: f64,
    mut is_stable: impl FnMut(f64) -> Result<bool, AnalysisError>,
) -> Result<f64, AnalysisError> {
    for _ in 0..BISECTIONS {
        let m = (0.5 * (good.ln() + bad.ln())).exp();
        if is_stable(m)? {
            good = m;
        } else {
            bad = m;
        }
    }
    Ok(bad)
}

/// Gain margins of every loop and the inertia margin (the loop must be stable now).
pub fn margins(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    op: &OperatingPoint,
) -> Result<Margins, AnalysisError> {
    let mut out = Vec::new();
    for (name, fields) in loops(vehicle) {
        let scaled = |k: f64| {
            let mut g = gains.clone();
            for f in &fields {
                set(&mut g, *f, get(gains, *f) * k);
            }
            stable(vehicle, &g, cfg, op)
        };
        let mut scaled = scaled;
        let upper = if scaled(RANGE)? {
            f64::INFINITY
        } else {
            bisect(1.0, RANGE, &mut scaled)?
        };
        let lower = if scaled(1.0 / RANGE)? {
            0.0
        } else {
            bisect(1.0, 1.0 / RANGE, &mut scaled)?
        };
        out.push(LoopMargin { name, lower, upper });
    }
    let inertia = |k: f64| {
        let mut c = *cfg;
        c.plant.base_inertia_scale = cfg.plant.base_inertia_scale * k;
        stable(vehicle, gains, &c, op)
    };
    let mut inertia = inertia;
    let limit = 100.0;
    let inertia_factor = if inertia(limit)? {
        f64::INFINITY
    } else {
        bisect(1.0, limit, &mut inertia)?
    };
    Ok(Margins {
        loops: out,
        inertia_factor,
        inertia_added: (inertia_factor - 1.0) * vehicle.j0() * cfg.plant.base_inertia_scale,
    })
}

/// The stable interval of every planar gain, the others held at `gains` (the GUI's edit bounds).
pub fn gain_bounds(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    op: &OperatingPoint,
) -> Result<Vec<GainBound>, AnalysisError> {
    let mut out = Vec::new();
    for f in planar_fields(vehicle) {
        let value = get(gains, f);
        // An unused gain (k_d of a velocity joint) has no bound that matters.
        let base = if value > 0.0 { value } else { 1.0 };
        let with = |x: f64| {
            let mut g = gains.clone();
            set(&mut g, f, x);
            stable(vehicle, &g, cfg, op)
        };
        let mut with = with;
        let max = if with(base * RANGE)? {
            base * RANGE
        } else if value > 0.0 && with(value)? {
            bisect(value, base * RANGE, &mut with)?
        } else {
            value
        };
        let min = if with(0.0)? {
            0.0
        } else if value > 0.0 && with(value)? {
            bisect(value, base / RANGE, &mut with)?
        } else {
            value
        };
        out.push(GainBound {
            field: field_name(f),
            value,
            min,
            max,
        });
    }
    Ok(out)
}
