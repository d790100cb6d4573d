//! The TOML schema of a vehicle file and its validation into [`Vehicle`].

use super::error::{finite, non_negative, ordered, positive, DescError};
use super::{
    Actuator, ActuatorKind, Allocation, Arm, Base, Link, RestPose, Rotors, Transmission, Vehicle,
    MAX_ARMS, MAX_LINKS, MAX_ROTORS,
};
use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct VehicleFile {
    name: String,
    gains: String,
    published_gains: Option<String>,
    calibration: Option<String>,
    arm_bus: Option<super::arm_bus::ArmBusFile>,
    base: BaseFile,
    rotors: RotorsFile,
    rest: RestFile,
    #[serde(default)]
    arms: Vec<ArmFile>,
    /// The tk3 board (`[vtol]`); defaults when absent.
    vtol: Option<super::vtol::VtolFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BaseFile {
    mass: f64,
    /// Principal inertia [roll, pitch, yaw] [kg m²]; or `inertia_matrix`.
    inertia: Option<[f64; 3]>,
    inertia_matrix: Option<[[f64; 3]; 3]>,
    #[serde(default)]
    d_g: [f64; 3],
    feet: Vec<[f64; 3]>,
    max_pitch_deg: f64,
}

#[derive(Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
enum Layout {
    X,
    Plus,
    Custom,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RotorsFile {
    layout: Layout,
    /// For `x` and `plus`.
    count: Option<usize>,
    radius: Option<f64>,
    #[serde(default)]
    height: f64,
    #[serde(default = "one")]
    first_spin: f64,
    /// For `custom`.
    positions: Option<Vec<[f64; 3]>>,
    spins: Option<Vec<f64>>,
    k_f: f64,
    drag_ratio: f64,
    thrust_min: f64,
    thrust_max: f64,
    time_constant: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RestFile {
    z0: f64,
    q_deg: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmFile {
    name: String,
    #[serde(default)]
    attachment: [f64; 2],
    links: Vec<LinkFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LinkFile {
    mass: f64,
    inertia: f64,
    d: [f64; 2],
    d_tilde: [f64; 2],
    #[serde(default)]
    motor_mass: f64,
    joint_min_deg: f64,
    joint_max_deg: f64,
    actuator: ActuatorFile,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum KindFile {
    Torque,
    Velocity,
}

#[derive(Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "lowercase")]
enum TransmissionFile {
    Direct,
    Belt,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ActuatorFile {
    kind: KindFile,
    transmission: TransmissionFile,
    #[serde(default = "one")]
    ratio: f64,
    #[serde(default = "one")]
    sign: f64,
    velocity_limit: f64,
    torque_limit: f64,
    #[serde(default)]
    time_constant: f64,
    bus_id: Option<u8>,
    #[serde(default)]
    model: String,
}

/// Largest servo speed-response time constant a vehicle file may declare [s].
const MAX_SERVO_TIME_CONSTANT: f64 = 0.5;

/// Largest tolerated gap between the feet and the ground in the rest pose [m].
const REST_FOOT_TOLERANCE: f64 = 0.005;
/// Smallest clearance of every arm joint and tip above the ground in the rest pose [m].
const REST_ARM_CLEARANCE: f64 = 0.01;

impl VehicleFile {
    pub(super) fn validate(self) -> Result<Vehicle, DescError> {
        let VehicleFile {
            name,
            gains,
            published_gains,
            calibration,
            arm_bus,
            base,
            rotors,
            rest,
            arms,
            vtol,
        } = self;
        let arm_bus = arm_bus.map_or(Ok(Default::default()), |b| b.validate())?;
        if name.trim().is_empty() {
            return Err(DescError::new("name", "must not be empty"));
        }
        if gains.trim().is_empty() {
            return Err(DescError::new("gains", "must name the default gains file"));
        }
        let base = base.validate()?;
        let rotors = rotors.validate()?;
        let allocation = Allocation::new(&rotors)?;
        if arms.len() > MAX_ARMS {
            return Err(DescError::new(
                "arms",
                format!("{} arms, the station flies at most {MAX_ARMS}", arms.len()),
            ));
        }
        let mut arms_v = Vec::with_capacity(arms.len());
        let mut links = 0;
        for (i, arm) in arms.into_iter().enumerate() {
            let arm = arm.validate(i)?;
            links += arm.links.len();
            if links > MAX_LINKS {
                return Err(DescError::new(
                    format!("arms[{i}].links"),
                    format!(
                        "{links} links over the arms so far, the station flies at most {MAX_LINKS}"
                    ),
                ));
            }
            arms_v.push(arm);
        }
        unique_bus_ids(&arms_v)?;
        let max_pitch = base.1;
        let base = base.0;
        let rest = rest.validate(&base, &arms_v)?;
        let vtol = match vtol {
            Some(f) => f.validate(&rotors.spins)?,
            None => super::vtol::VtolConfig::default_for(&rotors.spins),
        };
        Ok(Vehicle {
            name,
            gains_file: gains,
            published_gains_file: published_gains,
            calibration_file: calibration,
            base,
            rotors,
            arms: arms_v,
            rest,
            max_pitch,
            vtol,
            arm_bus,
            allocation,
        })
    }
}

/// Two servos on one bus cannot share an ID: the second would never be addressed alone.
fn unique_bus_ids(arms: &[Arm]) -> Result<(), DescError> {
    let mut seen: Vec<(u8, usize, usize)> = Vec::new();
    for (i, arm) in arms.iter().enumerate() {
        for (j, link) in arm.links.iter().enumerate() {
            let Some(id) = link.actuator.bus_id else {
                continue;
            };
            if let Some((_, pi, pj)) = seen.iter().find(|(s, _, _)| *s == id) {
                return Err(DescError::new(
                    format!("arms[{i}].links[{j}].actuator.bus_id"),
                    format!("bus ID {id} is already used by arms[{pi}].links[{pj}]"),
                ));
            }
            seen.push((id, i, j));
        }
    }
    Ok(())
}

/// Rejects more rotors than the loop's buffers hold.
fn at_most_max_rotors(field: &str, count: usize) -> Result<(), DescError> {
    if count > MAX_ROTORS {
        return Err(DescError::new(
            field,
            format!("{count} rotors, the station flies at most {MAX_ROTORS}"),
        ));
    }
    Ok(())
}

impl BaseFile {
    fn validate(self) -> Result<(Base, f64), DescError> {
        positive("base.mass", self.mass)?;
        let inertia = match (self.inertia, self.inertia_matrix) {
            (Some(p), None) => {
                for (k, v) in p.iter().enumerate() {
                    positive(&format!("base.inertia[{k}]"), *v)?;
                }
                Matrix3::from_diagonal(&Vector3::from(p))
            }
            (None, Some(m)) => {
                let m = Matrix3::from_fn(|r, c| m[r][c]);
                for r in 0..3 {
                    for c in 0..3 {
                        finite(&format!("base.inertia_matrix[{r}][{c}]"), m[(r, c)])?;
                    }
                }
                if (m - m.transpose()).abs().max() > 1e-12 * m.abs().max() {
                    return Err(DescError::new("base.inertia_matrix", "must be symmetric"));
                }
                if m.cholesky().is_none() {
                    return Err(DescError::new(
                        "base.inertia_matrix",
                        "must be positive definite",
                    ));
                }
                m
            }
            (Some(_), Some(_)) => {
                return Err(DescError::new(
                    "base.inertia",
                    "give either `inertia` (principal) or `inertia_matrix`, not both",
                ))
            }
            (None, None) => {
                return Err(DescError::new(
                    "base.inertia",
                    "missing: give `inertia` = [roll, pitch, yaw] or `inertia_matrix`",
                ))
            }
        };
        for (k, v) in self.d_g.iter().enumerate() {
            finite(&format!("base.d_g[{k}]"), *v)?;
        }
        if self.feet.len() < 3 {
            return Err(DescError::new(
                "base.feet",
                format!(
                    "needs at least 3 landing-gear feet to stand (got {})",
                    self.feet.len()
                ),
            ));
        }
        let mut feet = Vec::with_capacity(self.feet.len());
        for (k, f) in self.feet.iter().enumerate() {
            for (c, v) in f.iter().enumerate() {
                finite(&format!("base.feet[{k}][{c}]"), *v)?;
            }
            feet.push(Vector3::from(*f));
        }
        let max_pitch_deg = positive("base.max_pitch_deg", self.max_pitch_deg)?;
        if max_pitch_deg >= 90.0 {
            return Err(DescError::new(
                "base.max_pitch_deg",
                format!("must be below 90 (got {max_pitch_deg})"),
            ));
        }
        Ok((
            Base {
                mass: self.mass,
                inertia,
                d_g: Vector3::from(self.d_g),
                feet,
            },
            max_pitch_deg.to_radians(),
        ))
    }
}

impl RotorsFile {
    fn validate(self) -> Result<Rotors, DescError> {
        let (positions, spins) = match self.layout {
            Layout::X | Layout::Plus => {
                if self.positions.is_some() || self.spins.is_some() {
                    return Err(DescError::new(
                        "rotors.positions",
                        "only for layout = \"custom\"; the x and plus layouts compute them",
                    ));
                }
                let count = self
                    .count
                    .ok_or_else(|| DescError::new("rotors.count", "missing"))?;
                if count < 4 || count % 2 != 0 {
                    return Err(DescError::new(
                        "rotors.count",
                        format!("must be an even number of at least 4 (got {count})"),
                    ));
                }
                at_most_max_rotors("rotors.count", count)?;
                let radius = positive(
                    "rotors.radius",
                    self.radius
                        .ok_or_else(|| DescError::new("rotors.radius", "missing"))?,
                )?;
                finite("rotors.height", self.height)?;
                if self.first_spin.abs() != 1.0 {
                    return Err(DescError::new(
                        "rotors.first_spin",
                        format!("must be +1 or -1 (got {})", self.first_spin),
                    ));
                }
                // Rotor i sits at angle a_i from x0 toward y0; × puts x0 between two rotors.
                let step = std::f64::consts::TAU / count as f64;
                let start = if self.layout == Layout::X {
                    step / 2.0
                } else {
                    0.0
                };
                let positions = (0..count)
                    .map(|i| {
                        let a = start + step * i as f64;
                        Vector3::new(radius * a.cos(), radius * a.sin(), self.height)
                    })
                    .collect::<Vec<_>>();
                // Neighbours spin in opposite directions so that yaw torques cancel at hover.
                let spins = (0..count)
                    .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 } * self.first_spin)
                    .collect();
                (positions, spins)
            }
            Layout::Custom => {
                let p = self.positions.ok_or_else(|| {
                    DescError::new("rotors.positions", "missing for layout = \"custom\"")
                })?;
                let s = self.spins.ok_or_else(|| {
                    DescError::new("rotors.spins", "missing for layout = \"custom\"")
                })?;
                if p.len() != s.len() {
                    return Err(DescError::new(
                        "rotors.spins",
                        format!("{} spins for {} rotor positions", s.len(), p.len()),
                    ));
                }
                if p.len() < 4 {
                    return Err(DescError::new(
                        "rotors.positions",
                        format!("needs at least 4 rotors (got {})", p.len()),
                    ));
                }
                at_most_max_rotors("rotors.positions", p.len())?;
                let mut positions = Vec::with_capacity(p.len());
                for (k, r) in p.iter().enumerate() {
                    for (c, v) in r.iter().enumerate() {
                        finite(&format!("rotors.positions[{k}][{c}]"), *v)?;
                    }
                    positions.push(Vector3::from(*r));
                }
                for (k, v) in s.iter().enumerate() {
                    if v.abs() != 1.0 {
                        return Err(DescError::new(
                            format!("rotors.spins[{k}]"),
                            format!("must be +1 or -1 (got {v})"),
                        ));
                    }
                }
                (positions, s)
            }
        };
        positive("rotors.k_f", self.k_f)?;
        positive("rotors.drag_ratio", self.drag_ratio)?;
        non_negative("rotors.thrust_min", self.thrust_min)?;
        ordered(
            "rotors.thrust_min",
            self.thrust_min,
            "rotors.thrust_max",
            self.thrust_max,
        )?;
        positive("rotors.time_constant", self.time_constant)?;
        Ok(Rotors {
            positions,
            spins,
            k_f: self.k_f,
            drag_ratio: self.drag_ratio,
            thrust_min: self.thrust_min,
            thrust_max: self.thrust_max,
            time_constant: self.time_constant,
        })
    }
}

impl ArmFile {
    fn validate(self, i: usize) -> Result<Arm, DescError> {
        let at = |f: &str| format!("arms[{i}].{f}");
        if self.links.is_empty() {
            return Err(DescError::new(
                at("links"),
                "an arm needs at least one link",
            ));
        }
        finite(&at("attachment[0]"), self.attachment[0])?;
        finite(&at("attachment[1]"), self.attachment[1])?;
        let mut links = Vec::with_capacity(self.links.len());
        for (j, l) in self.links.into_iter().enumerate() {
            let at = |f: &str| format!("arms[{i}].links[{j}].{f}");
            positive(&at("mass"), l.mass)?;
            positive(&at("inertia"), l.inertia)?;
            for k in 0..2 {
                finite(&at(&format!("d[{k}]")), l.d[k])?;
                finite(&at(&format!("d_tilde[{k}]")), l.d_tilde[k])?;
            }
            if l.d == [0.0; 2] && l.d_tilde == [0.0; 2] {
                return Err(DescError::new(
                    at("d"),
                    format!(
                        "link {}_{} has zero length (d = d_tilde = (0, 0)): its CoM and its far joint sit on its own joint, so its angle moves nothing; give the joint -> CoM offset d and the CoM -> next joint offset d_tilde",
                        i + 1,
                        j + 1
                    ),
                ));
            }
            non_negative(&at("motor_mass"), l.motor_mass)?;
            ordered(
                &at("joint_min_deg"),
                l.joint_min_deg,
                &at("joint_max_deg"),
                l.joint_max_deg,
            )?;
            let a = l.actuator;
            positive(&at("actuator.ratio"), a.ratio)?;
            if a.sign.abs() != 1.0 {
                return Err(DescError::new(
                    at("actuator.sign"),
                    format!("must be +1 or -1 (got {})", a.sign),
                ));
            }
            // A model the bus checks at connect: one it knows, or none named.
            let servo = if a.model.trim().is_empty() {
                None
            } else {
                Some(super::ServoModel::parse(&a.model).ok_or_else(|| {
                    DescError::new(
                        at("actuator.model"),
                        format!(
                            "`{}` is not a servo the arm bus drives (MX-28, MX-64 or MX-106; leave it out for any of them)",
                            a.model
                        ),
                    )
                })?)
            };
            let transmission =
                match a.transmission {
                    TransmissionFile::Direct => Transmission::Direct {
                        ratio: a.ratio,
                        sign: a.sign,
                    },
                    TransmissionFile::Belt if j == 0 => return Err(DescError::new(
                        at("actuator.transmission"),
                        "a belt needs a previous link to run along; the first joint must be direct",
                    )),
                    TransmissionFile::Belt => Transmission::Belt {
                        ratio: a.ratio,
                        sign: a.sign,
                    },
                };
            positive(&at("actuator.velocity_limit"), a.velocity_limit)?;
            positive(&at("actuator.torque_limit"), a.torque_limit)?;
            non_negative(&at("actuator.time_constant"), a.time_constant)?;
            if a.time_constant > MAX_SERVO_TIME_CONSTANT {
                return Err(DescError::new(
                    at("actuator.time_constant"),
                    format!(
                        "must be at most {MAX_SERVO_TIME_CONSTANT} s (got {}): a servo that slow cannot fly a 250 Hz loop",
                        a.time_constant
                    ),
                ));
            }
            links.push(Link {
                mass: l.mass,
                inertia: l.inertia,
                d: l.d,
                d_tilde: l.d_tilde,
                motor_mass: l.motor_mass,
                joint_min: l.joint_min_deg.to_radians(),
                joint_max: l.joint_max_deg.to_radians(),
                actuator: Actuator {
                    kind: match a.kind {
                        KindFile::Torque => ActuatorKind::Torque,
                        KindFile::Velocity => ActuatorKind::Velocity,
                    },
                    transmission,
                    velocity_limit: a.velocity_limit,
                    torque_limit: a.torque_limit,
                    time_constant: a.time_constant,
                    bus_id: a.bus_id,
                    servo,
                    model: a.model,
                },
            });
        }
        Ok(Arm {
            name: self.name,
            attachment: self.attachment,
            links,
        })
    }
}

impl RestFile {
    fn validate(self, base: &Base, arms: &[Arm]) -> Result<RestPose, DescError> {
        let z0 = finite("rest.z0", self.z0)?;
        // The base rests level on its lowest feet.
        let lowest_foot = base.feet.iter().map(|f| f.z).fold(f64::MIN, f64::max);
        if (z0 + lowest_foot).abs() > REST_FOOT_TOLERANCE {
            return Err(DescError::new(
                "rest.z0",
                format!(
                    "must put the feet on the ground: the lowest foot is {lowest_foot} m below P0, so z0 = {} (got {z0})",
                    -lowest_foot
                ),
            ));
        }
        if self.q_deg.len() != arms.len() {
            return Err(DescError::new(
                "rest.q_deg",
                format!(
                    "gives {} arm poses for {} arms",
                    self.q_deg.len(),
                    arms.len()
                ),
            ));
        }
        let mut q = Vec::with_capacity(arms.len());
        for (i, (pose, arm)) in self.q_deg.iter().zip(arms).enumerate() {
            if pose.len() != arm.links.len() {
                return Err(DescError::new(
                    format!("rest.q_deg[{i}]"),
                    format!("gives {} angles for {} links", pose.len(), arm.links.len()),
                ));
            }
            let mut qi = Vec::with_capacity(pose.len());
            let mut rel = vec![0.0; pose.len()];
            let mut points = vec![[0.0; 2]; pose.len() + 1];
            for (j, (deg, link)) in pose.iter().zip(&arm.links).enumerate() {
                let field = format!("rest.q_deg[{i}][{j}]");
                qi.push(finite(&field, *deg)?.to_radians());
                // Level base: θ0 = 0 at rest. Links 0..=j only: the later ones are not checked yet.
                arm.relative_from_absolute(0.0, &qi, &mut rel);
                let rel = rel[j];
                if rel < link.joint_min || rel > link.joint_max {
                    return Err(DescError::new(
                        field,
                        format!(
                            "relative joint angle {:.1} deg is outside [{:.1}, {:.1}] deg",
                            rel.to_degrees(),
                            link.joint_min.to_degrees(),
                            link.joint_max.to_degrees()
                        ),
                    ));
                }
                arm.joint_positions([0.0, z0], 0.0, arm.attachment, &qi, &mut points);
                let joint = points[j + 1];
                if joint[1] > -REST_ARM_CLEARANCE {
                    return Err(DescError::new(
                        field,
                        format!(
                            "the rest pose puts the end of link {} at {:.3} m above the ground; it must clear it by {REST_ARM_CLEARANCE} m",
                            j + 1,
                            -joint[1]
                        ),
                    ));
                }
            }
            q.push(qi);
        }
        Ok(RestPose { z0, q })
    }
}
