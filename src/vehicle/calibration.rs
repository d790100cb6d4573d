//! Joint calibration of a vehicle's servos: each motor's encoder zero and direction. Written by
//! `pam-station calibrate`, named by the vehicle file (`calibration = "…"`).

use super::error::{parse_toml, DescError};
use super::Vehicle;
use serde::{Deserialize, Serialize};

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
    joints: Vec<JointCalibration>,
}

/// Parses a calibration file and checks it has one entry per joint of `vehicle`.
pub fn calibration_from_toml(
    text: &str,
    vehicle: &Vehicle,
) -> Result<Vec<JointCalibration>, DescError> {
    let f: CalibrationFile = parse_toml(text)?;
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
    }
    Ok(f.joints)
}

/// The TOML text of a calibration, with a comment saying where it came from.
pub fn calibration_to_toml(vehicle: &Vehicle, joints: &[JointCalibration], how: &str) -> String {
    let mut s = format!(
        "# Joint calibration of `{}`: each motor's encoder zero [ticks] and direction (+1/-1).\n# {how}\n",
        vehicle.name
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
