//! Vehicle description: the multirotor base, its rotors, its arms, its rest pose.
//!
//! Parsed from TOML text (pure: the caller reads the file) and validated into an immutable
//! [`Vehicle`]. Every quantity is SI and radians inside; only fields whose name ends in `_deg`
//! are in degrees. Frames and signs follow CONVENTIONS §1: NED world, body x forward, y right,
//! z down, planar rotation `R(θ) = [[c, s], [−s, c]]` on `(x, z)`.
//!
//! The conventions' maths (the belt transmission, relative and absolute link angles, forward
//! kinematics) and the station's size limits ([`MAX_ARMS`], [`MAX_LINKS`], [`MAX_ROTORS`]) live
//! in `kinematics.rs`, as methods of [`Transmission`], [`Arm`], [`Vehicle`] and
//! [`Transmissions`].

mod allocation;
mod arm_bus;
mod calibration;
mod error;
mod file;
mod gains;
mod identified;
mod kinematics;
mod site;
mod vtol;

pub use allocation::Allocation;
pub use arm_bus::{describe_model_number, ArmBusSpec, ArmProtocol, ServoModel, DEFAULT_ARM_BAUD};
pub use calibration::{
    calibration_from_toml, calibration_to_toml, zero_modulo_turn, JointCalibration,
    DEFAULT_ZERO_TICKS, TICKS_PER_TURN,
};
pub(crate) use error::finite as finite_field;
pub use error::{parse_toml, DescError};
pub use gains::{ArmGains, Gains, VtolGains};
pub use identified::{
    IdentifiedArm, IdentifiedLink, IdentifiedParams, MASS_FACTOR, MAX_ATTACHMENT_M,
};
pub use kinematics::{rotate_xz, Transmissions, MAX_ARMS, MAX_LINKS, MAX_ROTORS};
pub use site::Site;
pub use vtol::{AxisCalibration, VtolConfig, VTOL_BAUDS, VTOL_DEVICES};

use nalgebra::{Matrix3, Vector3};

/// Gravity [m/s²], along +z_W (NED).
pub const GRAVITY: f64 = 9.81;

/// A validated vehicle. Immutable after [`Vehicle::from_toml`].
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    /// Short name, e.g. `paper-2dof`.
    pub name: String,
    /// The default gains file (the flying default), relative to the vehicle file's folder.
    pub gains_file: String,
    /// The published gains, if the vehicle comes from a paper (Table I): what `compare` flies
    /// by default. Relative to the vehicle file's folder.
    pub published_gains_file: Option<String>,
    /// The joint calibration file, relative to the vehicle file's folder, if any.
    pub calibration_file: Option<String>,
    pub base: Base,
    pub rotors: Rotors,
    pub arms: Vec<Arm>,
    pub rest: RestPose,
    /// Largest |θ0| a plan may ask for [rad] (feasibility).
    pub max_pitch: f64,
    /// The tk3 board that flies the rotors (`[vtol]`).
    pub vtol: VtolConfig,
    /// The arm bus's protocol and rate (`[arm_bus]`; default 2.0 at 1 Mbps).
    pub arm_bus: ArmBusSpec,
    allocation: Allocation,
}

/// The flying base (VTOL), without the arms.
#[derive(Debug, Clone, PartialEq)]
pub struct Base {
    /// Mass m0 [kg], including whatever is rigidly mounted on it (arm motors on the base).
    pub mass: f64,
    /// Inertia about P0 in F0 [kg m²]. `inertia[(1, 1)]` is the paper's J0.
    pub inertia: Matrix3<f64>,
    /// Centre of actuation P_G in F0 [m] (eq. 15 uses its x component).
    pub d_g: Vector3<f64>,
    /// Landing-gear feet in F0 [m] (ground contact points).
    pub feet: Vec<Vector3<f64>>,
}

/// The rotors and their common model.
#[derive(Debug, Clone, PartialEq)]
pub struct Rotors {
    /// Rotor centres relative to P_G, in F0 [m].
    pub positions: Vec<Vector3<f64>>,
    /// Spin direction of each rotor: +1 spins about +z0 (clockwise seen from above), −1 the other way.
    pub spins: Vec<f64>,
    /// Thrust coefficient k_f [N/(rad/s)²]: thrust = k_f ω².
    pub k_f: f64,
    /// Drag torque over thrust, k_m/k_f [m].
    pub drag_ratio: f64,
    /// Per-rotor thrust limits [N].
    pub thrust_min: f64,
    pub thrust_max: f64,
    /// First-order speed response time constant [s], default 0.02.
    pub time_constant: f64,
}

impl Rotors {
    pub fn count(&self) -> usize {
        self.positions.len()
    }
    /// Rotor speed [rad/s] that gives `thrust` [N] (0 for non-positive thrust).
    pub fn speed_for_thrust(&self, thrust: f64) -> f64 {
        (thrust.max(0.0) / self.k_f).sqrt()
    }
}

/// One arm: a chain of revolute joints about y0, attached to the base.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    pub name: String,
    /// First joint in F0, as (x, z) [m]. (0, 0) is protocentric.
    pub attachment: [f64; 2],
    pub links: Vec<Link>,
}

/// A link and the actuator of the joint at its proximal end.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// Link mass [kg].
    pub mass: f64,
    /// Inertia about its CoM, about the joint axis (y) [kg m²].
    pub inertia: f64,
    /// From the joint to the CoM, in the link frame (x, z) [m] (eq. 13).
    pub d: [f64; 2],
    /// From the CoM to the next joint (or the tip), in the link frame (x, z) [m] (eq. 12).
    pub d_tilde: [f64; 2],
    /// Mass of the motor sitting at this joint, moving with the previous body [kg] (eq. 11).
    pub motor_mass: f64,
    /// Relative joint angle limits θ_min < θ_max [rad].
    pub joint_min: f64,
    pub joint_max: f64,
    pub actuator: Actuator,
}

impl Link {
    /// d̄ = d + d̃: joint to next joint, in the link frame (eq. 12).
    pub fn d_bar(&self) -> [f64; 2] {
        [self.d[0] + self.d_tilde[0], self.d[1] + self.d_tilde[1]]
    }
}

/// How a joint is driven.
#[derive(Debug, Clone, PartialEq)]
pub struct Actuator {
    pub kind: ActuatorKind,
    pub transmission: Transmission,
    /// Motor speed limit [rad/s] (at the motor, after the transmission).
    pub velocity_limit: f64,
    /// Motor torque limit [N m] (at the motor).
    pub torque_limit: f64,
    /// Speed-response time constant [s] of a velocity servo (first order; 0: not known). The
    /// lag compensation leads the velocity command by it (`docs/control.md`).
    pub time_constant: f64,
    /// Servo bus ID, for hardware links.
    pub bus_id: Option<u8>,
    /// Free-text model name, e.g. `MX-64`.
    pub model: String,
    /// The servo model that name is, checked at connect; `None` when the file names none.
    pub servo: Option<ServoModel>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActuatorKind {
    /// Joint torque commands, eq. (7).
    Torque,
    /// Joint velocity commands, eq. (8).
    Velocity,
}

/// Map from relative joint angles to motor angles (CONVENTIONS §1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transmission {
    /// φ_k = sign · ratio · θ_k.
    Direct { ratio: f64, sign: f64 },
    /// The motor sits one body back (on the mount of the previous joint) and a belt runs along the
    /// previous link: φ_k = θ_{k−1} + sign · ratio · θ_k. With ratio 1 and sign +1 this is the paper's
    /// joint 2: φ2 = θ1 + θ2.
    Belt { ratio: f64, sign: f64 },
}

/// The pose the vehicle rests in on the ground.
#[derive(Debug, Clone, PartialEq)]
pub struct RestPose {
    /// P0 altitude on the ground [m] (NED, negative above ground).
    pub z0: f64,
    /// Absolute link angles of each arm [rad], from z_W.
    pub q: Vec<Vec<f64>>,
}

impl Vehicle {
    /// Parses and validates a vehicle description from TOML text.
    pub fn from_toml(text: &str) -> Result<Self, DescError> {
        let raw: file::VehicleFile = parse_toml(text)?;
        raw.validate()
    }

    /// Total mass m_s [kg] (eq. 11).
    pub fn total_mass(&self) -> f64 {
        self.base.mass
            + self
                .arms
                .iter()
                .flat_map(|a| a.links.iter())
                .map(|l| l.mass + l.motor_mass)
                .sum::<f64>()
    }

    /// Number of links over all arms (n).
    pub fn link_count(&self) -> usize {
        self.arms.iter().map(|a| a.links.len()).sum()
    }

    /// Pitch inertia J0 of the base [kg m²] (eq. 15).
    pub fn j0(&self) -> f64 {
        self.base.inertia[(1, 1)]
    }

    /// True when every arm is attached at P0.
    pub fn is_protocentric(&self) -> bool {
        self.arms.iter().all(|a| a.attachment == [0.0, 0.0])
    }

    /// The rotor allocation (wrench ↔ thrusts).
    pub fn allocation(&self) -> &Allocation {
        &self.allocation
    }

    /// `(arm, link)` of each flat link index, in the order arms then links.
    pub fn link_indices(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.arms
            .iter()
            .enumerate()
            .flat_map(|(i, a)| (0..a.links.len()).map(move |j| (i, j)))
    }

    /// Column suffix of a link, `i_j` 1-based (arm, link), as in the CSV columns.
    pub fn link_label(arm: usize, link: usize) -> String {
        format!("{}_{}", arm + 1, link + 1)
    }
}

#[cfg(test)]
mod tests;
