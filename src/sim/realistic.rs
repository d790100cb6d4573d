//! The realistic model's fixed imperfections (CONVENTIONS §5). Not to be tuned.

use nalgebra::{UnitQuaternion, Vector3};

/// Mass and inertia mismatch: each body's mass and inertia scaled by 1 + U(−a, a).
pub const MASS_MISMATCH: f64 = 0.05;
/// The testbed's first joint sits this far below the VTOL CoM, along +z0 [m].
pub const ATTACHMENT_OFFSET_Z: f64 = 0.06;
/// Servo speed-response time constant [s]: the command is followed through a first-order
/// filter with this time constant.
pub const SERVO_TIME_CONSTANT: f64 = 0.02;
/// Time constant of the servo's inner PI velocity loop on its load [s]: stiff, as a geared
/// servo whose reflected rotor inertia dwarfs the link's.
pub const SERVO_INNER_TIME_CONSTANT: f64 = 0.002;
/// Integral corner of the servo's PI velocity loop [1/s].
pub const SERVO_INTEGRAL_RATE: f64 = 5.0;
/// Encoder resolution [ticks/rev].
pub const ENCODER_TICKS: f64 = 4096.0;
/// Dynamixel velocity unit: 0.229 rpm [rad/s].
pub const VELOCITY_UNIT: f64 = 0.229 * std::f64::consts::TAU / 60.0;
/// Measured-state latency [s].
pub const STATE_LATENCY: f64 = 0.005;
/// Measured-state rate [Hz].
pub const MEASUREMENT_RATE: f64 = 1000.0;
/// Measured-state noise σ: position [m], velocity [m/s], attitude [rad], rate [rad/s].
pub const NOISE_POSITION: f64 = 0.001;
pub const NOISE_VELOCITY: f64 = 0.01;
pub const NOISE_ATTITUDE: f64 = 0.3 * std::f64::consts::PI / 180.0;
pub const NOISE_RATE: f64 = 0.01;

/// The real chain (CONVENTIONS §5, after the estimator issue): motion capture at 120 Hz with
/// 1 mm / 0.3° noise and 8 ms latency, and an IMU at 1 kHz, into the UKF.
pub const MOCAP_RATE: f64 = 120.0;
pub const MOCAP_LATENCY: f64 = 0.008;
pub const MOCAP_NOISE_POSITION: f64 = 0.001;
pub const MOCAP_NOISE_ATTITUDE: f64 = 0.3 * std::f64::consts::PI / 180.0;
pub const IMU_RATE: f64 = 1000.0;
/// IMU white noise per sample: gyro [rad/s], accelerometer [m/s²]. §5 gives none; these are
/// a hobby-grade MEMS IMU's (the estimator issue's note).
pub const IMU_GYRO_NOISE: f64 = 0.003;
pub const IMU_ACCEL_NOISE: f64 = 0.05;
/// Constant IMU biases, each axis drawn per seed from U(−b, b): gyro [rad/s], accel [m/s²].
pub const IMU_GYRO_BIAS: f64 = 0.02;
pub const IMU_ACCEL_BIAS: f64 = 0.15;

/// The IMU's constant biases for a seed: gyro [rad/s] and accelerometer [m/s²] (the same
/// for the HIL's IMU and the in-process chain's).
pub fn imu_biases(seed: u64) -> (Vector3<f64>, Vector3<f64>) {
    let mut r = super::Rng::new(seed ^ 0x1A2B);
    let mut v = |a: f64| Vector3::new(r.symmetric(a), r.symmetric(a), r.symmetric(a));
    let g = v(IMU_GYRO_BIAS);
    (g, v(IMU_ACCEL_BIAS))
}

/// What an ideal accelerometer on the base reads: the specific force in the body frame,
/// f = R⁻¹ (a − g), with g = (0, 0, +9.81) in NED [m/s²].
pub fn specific_force(
    world_from_body: &UnitQuaternion<f64>,
    accel_in_world: &Vector3<f64>,
) -> Vector3<f64> {
    let g = Vector3::new(0.0, 0.0, crate::vehicle::GRAVITY);
    world_from_body.inverse() * (accel_in_world - g)
}
