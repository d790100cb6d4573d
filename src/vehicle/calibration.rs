//! Joint calibration of a vehicle's servos: each motor's encoder zero and direction. Written by
//! `pam-station calibrate`, named by the vehicle file (`calibration = "…"`).

use super::error::{parse_toml, DescError};
use super::{ArmProtocol, Vehicle};
use serde::{Deserialize, Serialize};

/// Encoder ticks per turn (both protocols): a Protocol 1.0 zero is taken modulo this.
pub const TICKS_PER_TURN: i32 = 4096;

/// A joint zero [ticks] taken modulo one turn, 0–4095: under wheel mode (Protocol 1.0)
/// positions wrap every turn, so only the zero's place in its turn means anything.
///
/// ```
/// # use pam_station::vehicle::zero_modulo_turn;
/// assert_eq!(zero_modulo_turn(5000), 904);
/// assert_eq!(zero_modulo_turn(-1), 4095);
/// ```
pub fn zero_modulo_turn(zero: i32) -> i32 {
    zero.rem_euclid(TICKS_PER_TURN)
}

/// Default encoder zero [ticks] (the middle of a turn), used when no calibration exists.
pub const DEFAULT_ZERO_TICKS: i32 = 2048;

/// One motor's calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointCalibration {
    /// Present Position reading [ticks] at motor angle 0.
    pub zero_ticks: i32,
    /// +1 if the motor's positive direction is the joint's, −1 if reversed.
    pub direction: f64,
}

impl Default for JointCalibration {
    fn default() -> Self {
        Self {
            zero_ticks: DEFAULT_ZERO_TICKS,
            direction: 1.0,
        }
    }
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFile {
    /// The arm bus's protocol when calibrated: `1.0` or `2.0` (absent: 2.0, the only one before).
    protocol: Option<String>,
    joints: Vec<JointCalibration>,
}

/// Parses a calibration file and checks it has one entry per joint of `vehicle`.
pub fn calibration_from_toml(
    text: &str,
    vehicle: &Vehicle,
) -> Result<Vec<JointCalibration>, DescError> {
    let f: CalibrationFile = parse_toml(text)?;
    let protocol = match f.protocol.as_deref() {
        None => ArmProtocol::V2,
        Some(p) => ArmProtocol::parse(p).ok_or_else(|| {
            DescError::new("protocol", format!("`{p}` is not \"1.0\" or \"2.0\""))
        })?,
    };
    // Zeros are positions read in one protocol's units and ranges: under 1.0 one turn, wrapped;
    // under 2.0 a multi-turn count. A calibration of the other protocol is no calibration.
    if protocol != vehicle.arm_bus.protocol {
        return Err(DescError::new(
            "protocol",
            format!(
                "the joints were calibrated under Protocol {protocol}, but `{}`'s arm bus speaks {}: recalibrate with `pam-station calibrate --arm PORT`",
                vehicle.name, vehicle.arm_bus.protocol
            ),
        ));
    }
    if f.joints.len() != vehicle.link_count() {
        return Err(DescError::new(
            "joints",
            format!(
                "{} joints calibrated, but vehicle `{}` has {}",
                f.joints.len(),
                vehicle.name,
                vehicle.link_count()
            ),
        ));
    }
    for (k, j) in f.joints.iter().enumerate() {
        if j.direction.abs() != 1.0 {
            return Err(DescError::new(
                format!("joints[{k}].direction"),
                format!("must be +1 or -1 (got {})", j.direction),
            ));
        }
        if protocol == ArmProtocol::V1 && !(0..TICKS_PER_TURN).contains(&j.zero_ticks) {
            return Err(DescError::new(
                format!("joints[{k}].zero_ticks"),
                format!(
                    "under Protocol 1.0 a zero is taken modulo one turn, 0 to {} (got {})",
                    TICKS_PER_TURN - 1,
                    j.zero_ticks
                ),
            ));
        }
    }
    Ok(f.joints)
}

/// The TOML text of a calibration, with a comment saying where it came from.
pub fn calibration_to_toml(vehicle: &Vehicle, joints: &[JointCalibration], how: &str) -> String {
    let mut s = format!(
        "# Joint calibration of `{}`: each motor's encoder zero [ticks] and direction (+1/-1).\n# {how}\nprotocol = \"{}\"                  # the arm bus's, when calibrated\n",
        vehicle.name, vehicle.arm_bus.protocol
    );
    for (k, j) in joints.iter().enumerate() {
        let (i, l) = vehicle.link_indices().nth(k).unwrap_or((0, k));
        s.push_str(&format!(
            "\n[[joints]]                          # joint {}\nzero_ticks = {}\ndirection = {}\n",
            Vehicle::link_label(i, l),
            j.zero_ticks,
            if j.direction < 0.0 { -1 } else { 1 }
        ));
    }
    s
}
