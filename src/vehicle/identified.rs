//! The identified-parameters file: the mass properties `pam-station identify` found from a
//! identification flight, written beside the joint calibration and named for its vehicle. The
//! vehicle file is never changed: a flight applies these values to a copy of the vehicle
//! ([`IdentifiedParams::apply`]).

use super::error::{parse_toml, DescError};
use super::Vehicle;
use serde::{Deserialize, Serialize};

/// One link's identified values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedLink {
    /// The link's mass [kg].
    pub mass_kg: f64,
    /// Its first moment about its joint, m·d in the link frame (x, z) [kg m], and its σ.
    pub first_moment_kg_m: [f64; 2],
    pub first_moment_std_kg_m: [f64; 2],
}

/// One arm's identified values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedArm {
    /// The first joint's position in F0 (x, z) [m], and its σ.
    pub attachment_m: [f64; 2],
    pub attachment_std_m: [f64; 2],
    pub links: Vec<IdentifiedLink>,
}

/// The identified mass properties of one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedParams {
    /// The vehicle's name, as in its file: values for another vehicle are refused.
    pub vehicle: String,
    /// What flew the calibration: `sim <model> seed <N>`, or `serial`.
    pub source: String,
    /// When (UTC, ISO 8601).
    pub date: String,
    /// Total mass m_s [kg], and its σ.
    pub total_mass_kg: f64,
    pub total_mass_std_kg: f64,
    /// Condition number of the calibration's regressor.
    pub condition_number: f64,
    pub arms: Vec<IdentifiedArm>,
}

/// Largest factor between an identified mass (total or link) and the vehicle file's.
pub const MASS_FACTOR: f64 = 2.0;
/// Largest attachment offset from P0 [m].
pub const MAX_ATTACHMENT_M: f64 = 0.5;

fn finite(field: &str, v: f64) -> Result<f64, DescError> {
    super::finite_field(field, v)
}

fn ratio(field: &str, got: f64, file: f64) -> Result<(), DescError> {
    if !(got > file / MASS_FACTOR && got < file * MASS_FACTOR) {
        return Err(DescError::new(
            field,
            format!(
                "{got:?} is out of range: within a factor {MASS_FACTOR} of the vehicle file's {file:?}"
            ),
        ));
    }
    Ok(())
}

fn std_field(field: &str, v: f64) -> Result<(), DescError> {
    if !(finite(field, v)? >= 0.0) {
        return Err(DescError::new(field, format!("must be ≥ 0 (got {v:?})")));
    }
    Ok(())
}

impl IdentifiedParams {
    /// Parses and validates an identified-parameters file for `vehicle`: its name, its arms and
    /// links, every value finite and in range (each error names the field).
    pub fn from_toml(text: &str, vehicle: &Vehicle) -> Result<Self, DescError> {
        let p: IdentifiedParams = parse_toml(text)?;
        if p.vehicle != vehicle.name {
            return Err(DescError::new(
                "vehicle",
                format!(
                    "identified for vehicle `{}`, not `{}`",
                    p.vehicle, vehicle.name
                ),
            ));
        }
        finite("total_mass_kg", p.total_mass_kg)?;
        ratio("total_mass_kg", p.total_mass_kg, vehicle.total_mass())?;
        std_field("total_mass_std_kg", p.total_mass_std_kg)?;
        if !(finite("condition_number", p.condition_number)? >= 1.0) {
            return Err(DescError::new(
                "condition_number",
                format!("must be ≥ 1 (got {:?})", p.condition_number),
            ));
        }
        if p.arms.len() != vehicle.arms.len() {
            return Err(DescError::new(
                "arms",
                format!(
                    "{} arms identified, but vehicle `{}` has {}",
                    p.arms.len(),
                    vehicle.name,
                    vehicle.arms.len()
                ),
            ));
        }
        let mut arms_mass = 0.0;
        for (i, (a, va)) in p.arms.iter().zip(&vehicle.arms).enumerate() {
            for c in 0..2 {
                let f = format!("arms[{i}].attachment_m[{c}]");
                if !(finite(&f, a.attachment_m[c])?.abs() <= MAX_ATTACHMENT_M) {
                    return Err(DescError::new(
                        f,
                        format!(
                            "{:?} m is out of range: at most {MAX_ATTACHMENT_M} m from P0",
                            a.attachment_m[c]
                        ),
                    ));
                }
                std_field(
                    &format!("arms[{i}].attachment_std_m[{c}]"),
                    a.attachment_std_m[c],
                )?;
            }
            if a.links.len() != va.links.len() {
                return Err(DescError::new(
                    format!("arms[{i}].links"),
                    format!(
                        "{} links identified, but arm {} of vehicle `{}` has {}",
                        a.links.len(),
                        i + 1,
                        vehicle.name,
                        va.links.len()
                    ),
                ));
            }
            for (j, (l, vl)) in a.links.iter().zip(&va.links).enumerate() {
                let at = |k: &str| format!("arms[{i}].links[{j}].{k}");
                finite(&at("mass_kg"), l.mass_kg)?;
                ratio(&at("mass_kg"), l.mass_kg, vl.mass)?;
                let nominal = vl.mass * (vl.d[0].hypot(vl.d[1]));
                for c in 0..2 {
                    let f = format!("{}[{c}]", at("first_moment_kg_m"));
                    let v = finite(&f, l.first_moment_kg_m[c])?;
                    if nominal > 0.0 && !(v.abs() < MASS_FACTOR * 2.0 * nominal) {
                        return Err(DescError::new(
                            f,
                            format!(
                                "{v:?} kg m is out of range: the vehicle file's is {nominal:?} in norm"
                            ),
                        ));
                    }
                    std_field(
                        &format!("{}[{c}]", at("first_moment_std_kg_m")),
                        l.first_moment_std_kg_m[c],
                    )?;
                }
                arms_mass += l.mass_kg + vl.motor_mass;
            }
        }
        let base = p.total_mass_kg - arms_mass;
        ratio("total_mass_kg", base, vehicle.base.mass).map_err(|_| {
            DescError::new(
                "total_mass_kg",
                format!(
                    "{:?} kg leaves the base {base:?} kg once the arms are taken off: not within a factor {MASS_FACTOR} of the vehicle file's {:?}",
                    p.total_mass_kg, vehicle.base.mass
                ),
            )
        })?;
        Ok(p)
    }

    /// The file's text, with a comment saying what it is.
    pub fn to_toml(&self) -> Result<String, String> {
        let body = toml::to_string(self).map_err(|e| e.to_string())?;
        Ok(format!(
            "# Identified mass properties of `{}` (pam-station identify, {}). The vehicle file\n# keeps its nominal values; a flight applies these unless told not to (--no-identified).\n{body}",
            self.vehicle, self.source
        ))
    }

    /// A copy of `vehicle` with these values: the base's mass set so that the total matches,
    /// each arm's attachment, each link's mass and CoM d = (m d)/m, the joint-to-joint
    /// geometry d̄ = d + d̃ kept as the file gives it.
    pub fn apply(&self, vehicle: &Vehicle) -> Vehicle {
        let mut v = vehicle.clone();
        let mut arms_mass = 0.0;
        for (arm, a) in v.arms.iter_mut().zip(&self.arms) {
            arm.attachment = a.attachment_m;
            for (link, l) in arm.links.iter_mut().zip(&a.links) {
                let db = link.d_bar();
                link.mass = l.mass_kg;
                link.d = [
                    l.first_moment_kg_m[0] / l.mass_kg,
                    l.first_moment_kg_m[1] / l.mass_kg,
                ];
                link.d_tilde = [db[0] - link.d[0], db[1] - link.d[1]];
                arms_mass += link.mass + link.motor_mass;
            }
        }
        v.base.mass = self.total_mass_kg - arms_mass;
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Vehicle {
        Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap()
    }

    fn sample(v: &Vehicle) -> IdentifiedParams {
        IdentifiedParams {
            vehicle: v.name.clone(),
            source: "sim realistic seed 2".into(),
            date: "2026-12-18T21:00:00Z".into(),
            total_mass_kg: 1.6216,
            total_mass_std_kg: 4e-4,
            condition_number: 14.5,
            arms: vec![IdentifiedArm {
                attachment_m: [0.001, 0.0598],
                attachment_std_m: [4e-4, 5e-4],
                links: vec![
                    IdentifiedLink {
                        mass_kg: 0.15,
                        first_moment_kg_m: [0.0, 0.15 * 0.145],
                        first_moment_std_kg_m: [1e-5, 1e-5],
                    },
                    IdentifiedLink {
                        mass_kg: 0.12,
                        first_moment_kg_m: [0.0006, 0.12 * 0.125],
                        first_moment_std_kg_m: [1e-5, 1e-5],
                    },
                ],
            }],
        }
    }

    #[test]
    fn the_file_reads_back_what_was_written() {
        let v = paper();
        let p = sample(&v);
        let text = p.to_toml().unwrap();
        assert!(text.starts_with("# Identified mass properties of `paper-2dof`"));
        assert_eq!(IdentifiedParams::from_toml(&text, &v).unwrap(), p);
    }

    #[test]
    fn applying_keeps_the_total_mass_and_the_joint_to_joint_geometry() {
        let v = paper();
        let p = sample(&v);
        let a = p.apply(&v);
        assert!((a.total_mass() - 1.6216).abs() < 1e-12);
        assert_eq!(a.arms[0].attachment, [0.001, 0.0598]);
        for (l, fl) in a.arms[0].links.iter().zip(&v.arms[0].links) {
            assert_eq!(l.d_bar(), fl.d_bar());
        }
        let l2 = &a.arms[0].links[1];
        assert!((l2.mass * l2.d[0] - 0.0006).abs() < 1e-15);
        assert!((l2.d[1] - 0.125).abs() < 1e-12);
        // The file's vehicle is untouched.
        assert_eq!(v.arms[0].attachment, [0.0, 0.0]);
    }

    #[test]
    fn bad_files_are_refused_naming_the_field() {
        let v = paper();
        let good = sample(&v).to_toml().unwrap();
        for (from, to, field) in [
            (
                "vehicle = \"paper-2dof\"",
                "vehicle = \"dual-3dof\"",
                "vehicle",
            ),
            (
                "total_mass_kg = 1.6216",
                "total_mass_kg = nan",
                "total_mass_kg",
            ),
            (
                "total_mass_kg = 1.6216",
                "total_mass_kg = 9.0",
                "total_mass_kg",
            ),
            (
                "mass_kg = 0.12\n",
                "mass_kg = -0.12\n",
                "arms[0].links[1].mass_kg",
            ),
            (
                "condition_number = 14.5",
                "condition_number = inf",
                "condition_number",
            ),
        ] {
            assert!(good.contains(from), "{from} in {good}");
            let e = IdentifiedParams::from_toml(&good.replacen(from, to, 1), &v).unwrap_err();
            assert_eq!(e.field, field, "{to}: {e}");
        }
        let e = IdentifiedParams::from_toml(&good.replace("[[arms.links]]", "[[arms.linkz]]"), &v)
            .unwrap_err();
        assert!(e.to_string().contains("linkz"), "{e}");
    }
}
