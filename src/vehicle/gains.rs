//! Controller gains (Table I), kept in their own file so that tuning never rewrites a vehicle.

use super::error::{non_negative, parse_toml, DescError};
use super::Vehicle;
use serde::{Deserialize, Serialize};

/// Gains of the decentralized controller, eq. (3), (6), (7), (8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    pub vtol: VtolGains,
    /// One entry per arm, in the vehicle's order.
    pub arms: Vec<ArmGains>,
}

/// Diagonal gains of the VTOL (x, y, z components).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VtolGains {
    /// K^P_p0, eq. (3) [N/m].
    pub k_p0_p: [f64; 3],
    /// K^D_p0, eq. (3) [N s/m].
    pub k_p0_d: [f64; 3],
    /// K^P_R0, eq. (6) [N m/rad].
    pub k_r0_p: [f64; 3],
    /// K^D_R0, eq. (6) [N m s/rad].
    pub k_r0_d: [f64; 3],
}

/// Per-joint gains of one arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmGains {
    /// k^P of each joint: [N m/rad] in eq. (7), [1/s] in eq. (8).
    pub k_p: Vec<f64>,
    /// k^D of each joint, eq. (7) [N m s/rad]; unused by velocity joints (eq. 8). Defaults to 0.
    #[serde(default)]
    pub k_d: Vec<f64>,
}

impl Gains {
    /// Makes `self` a copy of `other`. Allocation-free when both have the same shape (gains for
    /// the same vehicle), as the real-time loop needs; otherwise a plain clone.
    pub fn copy_from(&mut self, other: &Gains) {
        let same_shape = self.arms.len() == other.arms.len()
            && self
                .arms
                .iter()
                .zip(&other.arms)
                .all(|(a, b)| a.k_p.len() == b.k_p.len() && a.k_d.len() == b.k_d.len());
        if !same_shape {
            *self = other.clone();
            return;
        }
        self.vtol = other.vtol;
        for (a, b) in self.arms.iter_mut().zip(&other.arms) {
            a.k_p.copy_from_slice(&b.k_p);
            a.k_d.copy_from_slice(&b.k_d);
        }
    }

    /// The gains as a gains file, the one [`Gains::from_toml`] reads back to the bit: each
    /// `header` line as a comment, then `[vtol]` and one `[[arms]]` per arm (named after the
    /// vehicle's), each gain with its equation and unit. The only gains writer: the tuning
    /// panel's Save and `tune --design` both write through it.
    pub fn to_toml(&self, vehicle: &Vehicle, header: &[String]) -> String {
        let mut s = String::new();
        for line in header {
            s.push_str("# ");
            s.push_str(line);
            s.push('\n');
        }
        if !header.is_empty() {
            s.push('\n');
        }
        let list = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        s.push_str("[vtol]\n");
        for (key, v, what) in [
            ("k_p0_p", &self.vtol.k_p0_p, "K^P_p0, eq. (3) [N/m]"),
            ("k_p0_d", &self.vtol.k_p0_d, "K^D_p0, eq. (3) [N s/m]"),
            ("k_r0_p", &self.vtol.k_r0_p, "K^P_R0, eq. (6) [N m/rad]"),
            ("k_r0_d", &self.vtol.k_r0_d, "K^D_R0, eq. (6) [N m s/rad]"),
        ] {
            s.push_str(&format!("{key} = [{}]   # {what}\n", list(v)));
        }
        for (k, a) in self.arms.iter().enumerate() {
            let name = vehicle.arms.get(k).map_or("", |arm| arm.name.as_str());
            s.push_str(&format!("\n[[arms]]                            # {name}\n"));
            s.push_str(&format!(
                "k_p = [{}]   # eq. (7) [N m/rad] or eq. (8) [1/s], per joint\n",
                list(&a.k_p)
            ));
            s.push_str(&format!(
                "k_d = [{}]   # eq. (7) [N m s/rad]; unused by velocity joints\n",
                list(&a.k_d)
            ));
        }
        s
    }

    /// Parses gains from TOML text and checks them against the vehicle they are for.
    pub fn from_toml(text: &str, vehicle: &Vehicle) -> Result<Self, DescError> {
        let mut g: Gains = parse_toml(text)?;
        g.validate(vehicle)?;
        Ok(g)
    }

    /// Checks signs, finiteness and joint counts; fills an omitted `k_d` with zeros.
    pub fn validate(&mut self, vehicle: &Vehicle) -> Result<(), DescError> {
        let v = &self.vtol;
        for (name, arr) in [
            ("vtol.k_p0_p", v.k_p0_p),
            ("vtol.k_p0_d", v.k_p0_d),
            ("vtol.k_r0_p", v.k_r0_p),
            ("vtol.k_r0_d", v.k_r0_d),
        ] {
            for (k, x) in arr.iter().enumerate() {
                non_negative(&format!("{name}[{k}]"), *x)?;
            }
        }
        if self.arms.len() != vehicle.arms.len() {
            return Err(DescError::new(
                "arms",
                format!(
                    "gains for {} arms, but vehicle `{}` has {}",
                    self.arms.len(),
                    vehicle.name,
                    vehicle.arms.len()
                ),
            ));
        }
        for (i, (g, arm)) in self.arms.iter_mut().zip(&vehicle.arms).enumerate() {
            let n = arm.links.len();
            if g.k_d.is_empty() {
                g.k_d = vec![0.0; n];
            }
            for (name, list) in [("k_p", &g.k_p), ("k_d", &g.k_d)] {
                if list.len() != n {
                    return Err(DescError::new(
                        format!("arms[{i}].{name}"),
                        format!(
                            "{} joint gains, but arm {} of vehicle `{}` has {n} joints",
                            list.len(),
                            i + 1,
                            vehicle.name
                        ),
                    ));
                }
                for (j, x) in list.iter().enumerate() {
                    non_negative(&format!("arms[{i}].{name}[{j}]"), *x)?;
                }
            }
        }
        Ok(())
    }
}
