//! Joint calibration before the first flight, the maths of it: with the arm in a known pose (the
//! vehicle's rest pose, or one that motion capture measures), each servo's encoder zero follows
//! from its reading and the motor angle the pose implies through the transmission, and its
//! direction from the sign of the gravity load it holds. The bus and the cameras are read by
//! the caller; nothing here does I/O.

use crate::flatness::{from_flat_outputs, FeedForwardMode, Jet, Workspace};
use crate::link::dxl;
use crate::vehicle::{zero_modulo_turn, ArmProtocol, JointCalibration, Vehicle};
use nalgebra::UnitQuaternion;

/// The rigid bodies motion capture must follow to measure the arm: the base's `body`, then
/// each link's `<body>_link_<i>_<j>` (1-based), defined with its axes aligned with the base's
/// at zero joint angles.
pub fn mocap_body_names(vehicle: &Vehicle, body: &str) -> Vec<String> {
    let mut names = vec![body.to_string()];
    for (i, j) in vehicle.link_indices() {
        names.push(format!("{body}_link_{}_{}", i + 1, j + 1));
    }
    names
}

/// Relative joint angles θ [rad] from the orientations of the base and of every link, in the
/// order of [`mocap_body_names`]: each joint's angle is its link's pitch relative to the body
/// before it (the base for a first joint).
pub fn joint_angles_from_poses(vehicle: &Vehicle, poses: &[UnitQuaternion<f64>]) -> Vec<f64> {
    let mut theta = Vec::with_capacity(vehicle.link_count());
    let mut k = 1;
    for arm in &vehicle.arms {
        for j in 0..arm.links.len() {
            let (Some(before), Some(link)) =
                (poses.get(if j == 0 { 0 } else { k - 1 }), poses.get(k))
            else {
                return theta;
            };
            theta.push(crate::link::natnet::joint_angle(before, link));
            k += 1;
        }
    }
    theta
}

/// Relative joint angles θ [rad] of the rest pose on a level base (θ_k = q_k − q_{k−1}).
pub fn rest_joint_angles(vehicle: &Vehicle) -> Vec<f64> {
    let mut theta = vec![0.0; vehicle.link_count()];
    vehicle.rest_joint_angles(&mut theta);
    theta
}

/// Absolute link angles q [rad] on a level base from the relative joint angles θ.
pub fn absolute_on_level_base(vehicle: &Vehicle, theta: &[f64]) -> Vec<f64> {
    let mut q = vec![0.0; theta.len()];
    vehicle.absolute_from_relative(0.0, theta, &mut q);
    q
}

/// Motor angles φ = T θ [rad] of the relative joint angles (CONVENTIONS §1: through the belt).
pub fn motor_angles(vehicle: &Vehicle, theta: &[f64]) -> Vec<f64> {
    let mut phi = vec![0.0; theta.len()];
    vehicle.transmissions().motor_from_joint(theta, &mut phi);
    phi
}

/// Gravity torques at the motors [N m] with the absolute link angles `q` on a level base
/// (eq. 14 with the derivatives zero, then m = T⁻ᵀ τ).
pub fn motor_loads(vehicle: &Vehicle, q: &[f64]) -> Vec<f64> {
    let mut ws = Workspace::new(vehicle);
    ws.flat.p = [Jet::constant(0.0), Jet::constant(vehicle.rest.z0)];
    for (o, q) in ws.flat.q.iter_mut().zip(q) {
        *o = Jet::constant(*q);
    }
    let n = vehicle.link_count();
    let (mut vel, mut tq) = (vec![0.0; n], vec![0.0; n]);
    if from_flat_outputs(vehicle, 0.0, FeedForwardMode::Dynamic, &mut ws).is_ok() {
        crate::flatness::feasibility::motor_rates_and_torques(
            vehicle, &ws.links, &mut vel, &mut tq,
        );
    }
    tq
}

/// One joint's calibration, and how it was found.
#[derive(Debug, Clone, PartialEq)]
pub struct JointResult {
    pub calibration: JointCalibration,
    /// The mean raw reading [ticks].
    pub raw_ticks: i32,
    /// The motor angle the pose implies [rad].
    pub motor_angle: f64,
    /// How the direction was decided: the loads compared, or why it is unchecked.
    pub how: String,
}

/// The loads below which a direction cannot be told [0.1 % of the stall torque].
const MIN_EXPECTED_LOAD: f64 = 20.0;
const MIN_MEASURED_LOAD: f64 = 10.0;

/// Each joint's encoder zero and direction from the mean raw position readings [ticks], the
/// joint angles θ of the pose [rad], and each servo's present load [0.1 % of its stall torque]
/// (`None` if it could not be read).
///
/// The direction is +1 when the servo pushes the way gravity needs in this pose, −1 when it
/// pushes the other way, and +1 (unchecked) when the pose loads the joint too little to tell.
pub fn calibrate_joints(
    vehicle: &Vehicle,
    mean_ticks: &[f64],
    theta: &[f64],
    measured_load: &[Option<i32>],
) -> Vec<JointResult> {
    let expected = motor_angles(vehicle, theta);
    let loads = motor_loads(vehicle, &absolute_on_level_base(vehicle, theta));
    vehicle
        .link_indices()
        .enumerate()
        .map(|(k, (i, j))| {
            let raw = mean_ticks.get(k).copied().unwrap_or(0.0).round() as i32;
            let stall = vehicle.arms[i].links[j].actuator.torque_limit;
            let expected_load = loads[k] / stall * 1000.0; // 0.1 % units
            let measured = measured_load.get(k).copied().flatten().unwrap_or(0) as f64;
            let (direction, how) =
                if expected_load.abs() > MIN_EXPECTED_LOAD && measured.abs() > MIN_MEASURED_LOAD {
                    (
                        if measured.signum() == expected_load.signum() {
                            1.0
                        } else {
                            -1.0
                        },
                        format!(
                            "load {:+.1} % for {:+.1} % expected",
                            measured / 10.0,
                            expected_load / 10.0
                        ),
                    )
                } else {
                    (
                        1.0,
                        "direction unchecked: no gravity load in this pose".to_string(),
                    )
                };
            let zero = raw - (direction * expected[k] / dxl::POSITION_UNIT).round() as i32;
            // Under 1.0 (wheel mode) positions wrap every turn: only the zero's place in its
            // turn means anything, and the bus unwraps the readings around it.
            let zero = match vehicle.arm_bus.protocol {
                ArmProtocol::V1 => zero_modulo_turn(zero),
                ArmProtocol::V2 => zero,
            };
            JointResult {
                calibration: JointCalibration {
                    zero_ticks: zero,
                    direction,
                },
                raw_ticks: raw,
                motor_angle: expected[k],
                how,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Vehicle {
        super::super::load_vehicle(None).unwrap().0
    }

    #[test]
    fn the_belt_motor_reads_the_link_2_angle_relative_to_the_base() {
        let v = paper();
        // CONVENTIONS §1: φ1 = θ1, φ2 = θ1 + θ2.
        let phi = motor_angles(&v, &[0.3, -0.5]);
        assert!((phi[0] - 0.3).abs() < 1e-15 && (phi[1] - (-0.2)).abs() < 1e-15);
        let theta = rest_joint_angles(&v);
        let q = absolute_on_level_base(&v, &theta);
        assert_eq!(q.len(), 2);
        for (a, b) in q.iter().zip(v.rest.q.iter().flatten()) {
            assert!((a - b).abs() < 1e-15);
        }
    }

    #[test]
    fn zeros_recover_the_encoder_offsets_and_a_reversed_servo_is_found() {
        let v = paper();
        // An arm held at 60° and 30° relative: both joints carry gravity.
        let theta = [60f64.to_radians(), -30f64.to_radians()];
        let phi = motor_angles(&v, &theta);
        let loads = motor_loads(&v, &absolute_on_level_base(&v, &theta));
        assert!(loads.iter().all(|l| l.abs() > 0.01), "{loads:?}");
        let zeros = [1000.0, 3000.0];
        // Servo 1 mounted as the vehicle expects; servo 2 reversed (its load and its ticks
        // run the other way).
        let dirs = [1.0, -1.0];
        let ticks: Vec<f64> = (0..2)
            .map(|k| zeros[k] + dirs[k] * phi[k] / dxl::POSITION_UNIT)
            .collect();
        let measured: Vec<Option<i32>> = (0..2)
            .map(|k| {
                let stall = v.arms[0].links[k].actuator.torque_limit;
                Some((dirs[k] * loads[k] / stall * 1000.0).round() as i32)
            })
            .collect();
        let r = calibrate_joints(&v, &ticks, &theta, &measured);
        for k in 0..2 {
            assert_eq!(r[k].calibration.direction, dirs[k], "{}", r[k].how);
            assert!(
                (r[k].calibration.zero_ticks as f64 - zeros[k]).abs() <= 1.0,
                "joint {k}: zero {} for {}",
                r[k].calibration.zero_ticks,
                zeros[k]
            );
        }
        // Without a readable load the direction stays unchecked, and says so.
        let r = calibrate_joints(&v, &ticks, &theta, &[None, None]);
        assert!(r
            .iter()
            .all(|j| j.calibration.direction == 1.0 && j.how.contains("unchecked")));
    }
}
