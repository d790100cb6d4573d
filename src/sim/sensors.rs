//! The real chain's sensors on the simulated vehicle (CONVENTIONS §5): an IMU at 1 kHz (white
//! noise and constant biases drawn per seed) and motion capture at 120 Hz (1 mm / 0.3° noise,
//! 8 ms latency), sampled from the simulator's truth.
//!
//! Pure: the caller hands in the time and the true state; nothing reads a clock. The station's
//! in-process chain feeds what these models deliver to its estimator.

use super::{realistic, Rng, TrueState};
use nalgebra::{UnitQuaternion, Vector3};

/// Poses in flight between capture and delivery (8 ms latency at 120 Hz: one, at most two).
pub const IN_FLIGHT: usize = 4;

/// One IMU reading: body rates [rad/s] and specific force [m/s²] at time `t` [s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    pub t: f64,
    pub gyro: Vector3<f64>,
    pub accel: Vector3<f64>,
}

/// One motion-capture pose, stamped with its capture time `t` [s]: position [m] and attitude
/// (world from body), in NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapReading {
    pub t: f64,
    pub p: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
}

/// What one IMU period delivers: the poses that arrived (oldest first), then the IMU reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFrame {
    poses: [MocapReading; IN_FLIGHT],
    poses_len: usize,
    pub imu: ImuReading,
}

impl SensorFrame {
    /// The poses delivered in this period, oldest first.
    pub fn poses(&self) -> &[MocapReading] {
        &self.poses[..self.poses_len]
    }
}

/// The IMU and the motion capture of the realistic model, with one random stream for both (no
/// allocation after construction).
#[derive(Debug, Clone)]
pub struct ChainSensors {
    rng: Rng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    /// Time of the next IMU sample and of the next camera exposure [s].
    next_imu: f64,
    next_pose: f64,
    /// The true velocity at the previous IMU sample, for the mean acceleration over a period.
    prev_v: Vector3<f64>,
    /// Poses captured but not yet delivered, oldest first: (arrival time, pose).
    in_flight: [(f64, MocapReading); IN_FLIGHT],
    in_flight_len: usize,
    captured: u64,
    lost: u64,
}

const BLANK: MocapReading = MocapReading {
    t: f64::NEG_INFINITY,
    p: Vector3::new(0.0, 0.0, 0.0),
    q: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(1.0, 0.0, 0.0, 0.0)),
};

impl ChainSensors {
    /// IMU period [s].
    pub const IMU_PERIOD: f64 = 1.0 / realistic::IMU_RATE;

    /// The sensors of seed `seed`, the first IMU sample and camera exposure at `t_first` [s],
    /// the vehicle moving at `v0_in_world` [m/s] before it.
    ///
    /// ```
    /// use pam_station::sim::sensors::ChainSensors;
    /// let s = ChainSensors::new(1, -2.0, &nalgebra::Vector3::zeros());
    /// assert_eq!((s.next_imu(), s.counters()), (-2.0, (0, 0)));
    /// ```
    pub fn new(seed: u64, t_first: f64, v0_in_world: &Vector3<f64>) -> Self {
        let (gyro_bias, accel_bias) = realistic::imu_biases(seed);
        Self {
            rng: Rng::new(seed ^ 0x00C4_A125),
            gyro_bias,
            accel_bias,
            next_imu: t_first,
            next_pose: t_first,
            prev_v: *v0_in_world,
            in_flight: [(f64::INFINITY, BLANK); IN_FLIGHT],
            in_flight_len: 0,
            captured: 0,
            lost: 0,
        }
    }

    /// Time of the next IMU sample [s].
    pub fn next_imu(&self) -> f64 {
        self.next_imu
    }

    /// Camera exposures so far, and those lost (motion capture down, or too many in flight).
    pub fn counters(&self) -> (u64, u64) {
        (self.captured, self.lost)
    }

    fn noise(&mut self, s: f64) -> Vector3<f64> {
        Vector3::new(self.rng.gauss(), self.rng.gauss(), self.rng.gauss()) * s
    }

    /// The IMU sample due now ([`Self::next_imu`]) from the simulator's truth at that instant:
    /// the acceleration is the mean over the IMU period, from the true velocity.
    pub fn sample_truth(&mut self, truth: &TrueState, mocap_up: bool) -> SensorFrame {
        let a = (truth.v0_in_world - self.prev_v) / Self::IMU_PERIOD;
        self.prev_v = truth.v0_in_world;
        self.sample(
            &truth.p0_in_world,
            &truth.world_from_body,
            &truth.omega_in_body,
            &a,
            mocap_up,
        )
    }

    /// The IMU sample due now ([`Self::next_imu`]) of a vehicle at `p`, `q`, turning at `omega`
    /// [rad/s] and accelerating at `accel` [m/s², world]: first a camera exposure if one is due
    /// (with `mocap_up`), the poses that have arrived, then the IMU reading.
    pub fn sample(
        &mut self,
        p: &Vector3<f64>,
        q: &UnitQuaternion<f64>,
        omega: &Vector3<f64>,
        accel: &Vector3<f64>,
        mocap_up: bool,
    ) -> SensorFrame {
        let t = self.next_imu;
        if t + 1e-9 >= self.next_pose {
            self.next_pose += 1.0 / realistic::MOCAP_RATE;
            self.captured += 1;
            if mocap_up && self.in_flight_len < IN_FLIGHT {
                let pose = MocapReading {
                    t,
                    p: p + self.noise(realistic::MOCAP_NOISE_POSITION),
                    q: q * UnitQuaternion::from_scaled_axis(
                        self.noise(realistic::MOCAP_NOISE_ATTITUDE),
                    ),
                };
                self.in_flight[self.in_flight_len] = (t + realistic::MOCAP_LATENCY, pose);
                self.in_flight_len += 1;
            } else {
                self.lost += 1;
            }
        }
        let mut poses = [BLANK; IN_FLIGHT];
        let mut poses_len = 0;
        while self.in_flight_len > 0 && self.in_flight[0].0 <= t + 1e-9 {
            poses[poses_len] = self.in_flight[0].1;
            poses_len += 1;
            self.in_flight.copy_within(1..self.in_flight_len, 0);
            self.in_flight_len -= 1;
        }
        let gyro = omega + self.gyro_bias + self.noise(realistic::IMU_GYRO_NOISE);
        let accel = realistic::specific_force(q, accel)
            + self.accel_bias
            + self.noise(realistic::IMU_ACCEL_NOISE);
        self.next_imu += Self::IMU_PERIOD;
        SensorFrame {
            poses,
            poses_len,
            imu: ImuReading { t, gyro, accel },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_rest(s: &mut ChainSensors, up: bool) -> SensorFrame {
        let z = Vector3::zeros();
        s.sample(&z, &UnitQuaternion::identity(), &z, &z, up)
    }

    /// 120 Hz exposures delivered 8 ms later, on the IMU's 1 kHz grid.
    #[test]
    fn poses_arrive_one_latency_after_capture() {
        let mut s = ChainSensors::new(3, 0.0, &Vector3::zeros());
        let mut delivered = Vec::new();
        for _ in 0..1000 {
            let f = at_rest(&mut s, true);
            for p in f.poses() {
                delivered.push((p.t, f.imu.t));
            }
        }
        assert_eq!(s.counters(), (120, 0));
        // The last exposures (at ≥ 0.992 s) are still in flight.
        assert_eq!(delivered.len(), 119);
        for (captured, arrived) in delivered {
            let late = arrived - captured;
            assert!((0.008 - 1e-9..0.009 + 1e-9).contains(&late), "{late}");
        }
    }

    #[test]
    fn mocap_down_loses_exposures_and_delivers_none() {
        let mut s = ChainSensors::new(3, 0.0, &Vector3::zeros());
        let n: usize = (0..100).map(|_| at_rest(&mut s, false).poses().len()).sum();
        assert_eq!((n, s.counters()), (0, (12, 12)));
    }

    /// At rest and level the IMU reads its bias plus noise: −g on z and no rotation.
    #[test]
    fn imu_at_rest_reads_minus_g_plus_bias() {
        let mut s = ChainSensors::new(5, 0.0, &Vector3::zeros());
        let (bg, ba) = realistic::imu_biases(5);
        let (mut g, mut a) = (Vector3::zeros(), Vector3::zeros());
        let n = 4000;
        for _ in 0..n {
            let f = at_rest(&mut s, true);
            g += f.imu.gyro / n as f64;
            a += f.imu.accel / n as f64;
        }
        assert!((g - bg).norm() < 3e-4, "{g} {bg}");
        let expect = ba + Vector3::new(0.0, 0.0, -crate::vehicle::GRAVITY);
        assert!((a - expect).norm() < 5e-3, "{a} {expect}");
    }
}
