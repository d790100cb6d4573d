//! State estimation for hardware: an error-state Unscented Kalman Filter that fuses
//! motion-capture poses (120 Hz, delayed) with the IMU (1 kHz), as on the paper's testbed; and
//! the online thrust (effective mass) estimate of the loop ([`thrust`]).
//!
//! Pure: no clock, no threads, no I/O; time is each sample's stamp. Allocation-free after
//! construction.
//!
//! - **State**: position p and velocity v in the world (NED), attitude q (world from body),
//!   gyro and accelerometer biases. The filter's covariance is over the 15-dimensional *error*
//!   state (δp, δv, δθ, δb_g, δb_a), with δθ a rotation vector applied on the right,
//!   q = q̂ ⊗ exp(δθ): the attitude never leaves SO(3).
//! - **Prediction** at the IMU rate, through 2n + 1 sigma points (scaled unscented transform with
//!   α = 1, β = 0, κ = 0: the central point has weight 0, the others 1/2n).
//! - **Correction** with each mocap pose at its capture time: the filter keeps the last 250 ms of
//!   states, covariances and IMU samples, steps back to the capture time, corrects, and replays
//!   the IMU since (buffer and replay).
//! - **Gating**: a pose whose normalized innovation squared exceeds the χ² bound (6 degrees of
//!   freedom) is rejected and counted; the first [`WARM_UP`] poses (0.1 s) are not gated, while
//!   the velocity and the biases settle. After [`REANCHOR_AFTER`] rejections in a row the filter
//!   takes itself to be wrong (a stall, a bad transient) rather than the poses: it inflates its
//!   position, velocity and attitude covariance and re-anchors on the next pose, instead of
//!   rejecting everything until it times out.
//! - **Health**: `Valid` while corrections arrive; `Degraded` after 25 ms without one (riding on
//!   the IMU alone); `Invalid` after 100 ms, or at once when the covariance leaves its bounds or a
//!   number is not finite.

pub mod thrust;

use crate::vehicle::GRAVITY;
use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

/// Error-state dimension.
pub const N: usize = 15;
const SIGMAS: usize = 2 * N + 1;
/// History kept for buffer-and-replay, in IMU samples (250 ms at 1 kHz).
pub const HISTORY: usize = 250;

/// Poses accepted without gating after the start.
pub const WARM_UP: u64 = 12;
/// After this many poses rejected in a row (50 ms at 120 Hz) the filter, not the poses, is taken
/// to be wrong: it re-anchors on the next one.
pub const REANCHOR_AFTER: u32 = 6;

type Cov = SMatrix<f64, N, N>;
type ErrVec = SVector<f64, N>;
type Meas = SVector<f64, 6>;

/// The navigation state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavState {
    /// Position of the body origin in the world (NED) [m].
    pub p: Vector3<f64>,
    /// Velocity in the world [m/s].
    pub v: Vector3<f64>,
    /// World from body.
    pub q: UnitQuaternion<f64>,
    /// Gyro bias [rad/s] and accelerometer bias [m/s²], in the body frame.
    pub b_g: Vector3<f64>,
    pub b_a: Vector3<f64>,
}

impl NavState {
    fn zero() -> Self {
        Self {
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            q: UnitQuaternion::identity(),
            b_g: Vector3::zeros(),
            b_a: Vector3::zeros(),
        }
    }

    /// x ⊞ δ.
    fn plus(&self, d: &ErrVec) -> Self {
        Self {
            p: self.p + d.fixed_rows::<3>(0),
            v: self.v + d.fixed_rows::<3>(3),
            q: self.q * UnitQuaternion::from_scaled_axis(d.fixed_rows::<3>(6).into_owned()),
            b_g: self.b_g + d.fixed_rows::<3>(9),
            b_a: self.b_a + d.fixed_rows::<3>(12),
        }
    }

    /// x ⊟ reference: the error that takes `reference` to `self`.
    fn minus(&self, reference: &Self) -> ErrVec {
        let mut d = ErrVec::zeros();
        d.fixed_rows_mut::<3>(0).copy_from(&(self.p - reference.p));
        d.fixed_rows_mut::<3>(3).copy_from(&(self.v - reference.v));
        d.fixed_rows_mut::<3>(6)
            .copy_from(&(reference.q.inverse() * self.q).scaled_axis());
        d.fixed_rows_mut::<3>(9)
            .copy_from(&(self.b_g - reference.b_g));
        d.fixed_rows_mut::<3>(12)
            .copy_from(&(self.b_a - reference.b_a));
        d
    }

    /// Strapdown propagation over `dt` with the bias-corrected rates and specific force
    /// (accelerometer) in the body frame: a = R f + g (NED, g down).
    fn propagate(&self, gyro: &Vector3<f64>, accel: &Vector3<f64>, dt: f64) -> Self {
        let w = gyro - self.b_g;
        let f = accel - self.b_a;
        let a = self.q * f + Vector3::new(0.0, 0.0, GRAVITY);
        Self {
            p: self.p + self.v * dt + 0.5 * a * dt * dt,
            v: self.v + a * dt,
            q: self.q * UnitQuaternion::from_scaled_axis(w * dt),
            b_g: self.b_g,
            b_a: self.b_a,
        }
    }

    fn is_finite(&self) -> bool {
        self.p
            .iter()
            .chain(self.v.iter())
            .chain(self.b_g.iter())
            .chain(self.b_a.iter())
            .all(|v| v.is_finite())
            && self.q.coords.iter().all(|v| v.is_finite())
    }
}

/// One IMU sample: body rates [rad/s] and specific force [m/s²], at time `t` [s].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub t: f64,
    pub gyro: Vector3<f64>,
    pub accel: Vector3<f64>,
}

/// One motion-capture pose, stamped with its capture time [s] (arrival minus latency).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapPose {
    pub t: f64,
    pub p: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
}

/// Noise and thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UkfConfig {
    /// Gyro white noise per sample [rad/s] and accelerometer white noise per sample [m/s²].
    pub gyro_noise: f64,
    pub accel_noise: f64,
    /// Bias random walks [rad/s/√s], [m/s²/√s].
    pub gyro_bias_walk: f64,
    pub accel_bias_walk: f64,
    /// Mocap noise: position [m] and attitude [rad] standard deviations.
    pub mocap_position: f64,
    pub mocap_attitude: f64,
    /// Uncertainty of a pose's capture time relative to the IMU's clock [s]: it adds the motion
    /// over that time to the measurement noise (v σ_t, ω σ_t).
    pub timestamp_jitter: f64,
    /// χ² gate on the normalized innovation squared (6 dof; 22.46 is the 99.9 % point).
    pub gate: f64,
    /// Without an accepted pose for this long the state is degraded [s] …
    pub degraded_after: f64,
    /// … and for this long invalid [s].
    pub invalid_after: f64,
    /// Largest tolerated position and attitude standard deviations [m], [rad].
    pub max_position_sigma: f64,
    pub max_attitude_sigma: f64,
}

impl Default for UkfConfig {
    fn default() -> Self {
        Self {
            gyro_noise: 0.003,
            accel_noise: 0.05,
            gyro_bias_walk: 1e-4,
            accel_bias_walk: 1e-3,
            mocap_position: 1e-3,
            mocap_attitude: 0.3f64.to_radians(),
            timestamp_jitter: 1e-3,
            gate: 22.46,
            degraded_after: 0.025,
            invalid_after: 0.1,
            max_position_sigma: 0.5,
            max_attitude_sigma: 0.35,
        }
    }
}

/// Whether the output may be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    Valid,
    /// No pose for a while: the state runs on the IMU alone.
    Degraded,
    Invalid(InvalidReason),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InvalidReason {
    /// No pose has been received yet.
    NotStarted,
    /// No pose for longer than `invalid_after`.
    MocapTimeout,
    /// The covariance left its bounds, or a number was not finite. Sticky until `reset`.
    Diverged,
}

impl Health {
    pub fn as_str(&self) -> &'static str {
        match self {
            Health::Valid => "valid",
            Health::Degraded => "degraded",
            Health::Invalid(InvalidReason::NotStarted) => "not-started",
            Health::Invalid(InvalidReason::MocapTimeout) => "mocap-timeout",
            Health::Invalid(InvalidReason::Diverged) => "diverged",
        }
    }
}

/// Counters and the last innovation, for the health panel.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UkfStats {
    pub poses_accepted: u64,
    pub poses_rejected: u64,
    /// Poses older than the history, or not after the last one.
    pub poses_stale: u64,
    /// Last innovation: position [m] then attitude [rad], and its normalized square.
    pub innovation: [f64; 6],
    pub nis: f64,
    /// Times the filter re-anchored after a run of rejections.
    pub reanchored: u64,
}

impl UkfStats {
    /// The filter's health and pose counters, as one line of a flight's report.
    pub fn summary(&self, health: Health) -> String {
        format!(
            "estimator: {}; poses {} accepted, {} rejected, {} stale, {} re-anchorings",
            health.as_str(),
            self.poses_accepted,
            self.poses_rejected,
            self.poses_stale,
            self.reanchored
        )
    }
}

#[derive(Debug, Clone, Copy)]
struct Snapshot {
    /// State and covariance after the IMU sample `imu`.
    t: f64,
    x: NavState,
    p: Cov,
    imu: ImuSample,
}

/// The filter.
#[derive(Debug, Clone)]
pub struct Ukf {
    cfg: UkfConfig,
    x: NavState,
    p: Cov,
    t: f64,
    started: bool,
    diverged: bool,
    last_pose: f64,
    last_imu: Option<ImuSample>,
    history: Box<[Snapshot; HISTORY]>,
    /// Index of the newest snapshot and how many are valid.
    head: usize,
    len: usize,
    rejected_in_row: u32,
    pub stats: UkfStats,
}

fn sym(p: &mut Cov) {
    *p = (*p + p.transpose()) * 0.5;
}

impl Ukf {
    pub fn new(cfg: UkfConfig) -> Self {
        let blank = Snapshot {
            t: f64::NEG_INFINITY,
            x: NavState::zero(),
            p: Cov::zeros(),
            imu: ImuSample {
                t: f64::NEG_INFINITY,
                gyro: Vector3::zeros(),
                accel: Vector3::zeros(),
            },
        };
        Self {
            cfg,
            x: NavState::zero(),
            p: Cov::identity(),
            t: f64::NEG_INFINITY,
            started: false,
            diverged: false,
            last_pose: f64::NEG_INFINITY,
            last_imu: None,
            history: Box::new([blank; HISTORY]),
            head: 0,
            len: 0,
            rejected_in_row: 0,
            stats: UkfStats::default(),
        }
    }

    /// Forgets everything (after a divergence, or a new flight).
    pub fn reset(&mut self) {
        let cfg = self.cfg;
        *self = Self::new(cfg);
    }

    pub fn state(&self) -> &NavState {
        &self.x
    }
    /// Time of the state [s].
    pub fn time(&self) -> f64 {
        self.t
    }
    pub fn covariance(&self) -> &Cov {
        &self.p
    }
    /// The bias-corrected body rates of the latest IMU sample [rad/s].
    pub fn body_rates(&self) -> Vector3<f64> {
        self.last_imu
            .map_or(Vector3::zeros(), |s| s.gyro - self.x.b_g)
    }

    /// Whether the state at time `now` [s] may be used.
    pub fn health(&self, now: f64) -> Health {
        if self.diverged {
            return Health::Invalid(InvalidReason::Diverged);
        }
        if !self.started {
            return Health::Invalid(InvalidReason::NotStarted);
        }
        let gap = now - self.last_pose;
        if gap > self.cfg.invalid_after {
            Health::Invalid(InvalidReason::MocapTimeout)
        } else if gap > self.cfg.degraded_after {
            Health::Degraded
        } else {
            Health::Valid
        }
    }

    fn check(&mut self) {
        let sp = self.cfg.max_position_sigma.powi(2);
        let sa = self.cfg.max_attitude_sigma.powi(2);
        let bad = !self.x.is_finite()
            || self.p.iter().any(|v| !v.is_finite())
            || (0..3).any(|k| self.p[(k, k)] > sp || self.p[(6 + k, 6 + k)] > sa)
            || (0..N).any(|k| self.p[(k, k)] < 0.0);
        if bad {
            self.diverged = true;
        }
    }

    /// The 2n + 1 sigma offsets of covariance `p` (columns of √(n P), both signs, and zero).
    fn sigma_offsets(p: &Cov) -> Option<[ErrVec; SIGMAS]> {
        let l = nalgebra::Cholesky::new(*p * N as f64)?.l();
        let mut s = [ErrVec::zeros(); SIGMAS];
        for k in 0..N {
            let c = l.column(k).into_owned();
            s[1 + k] = c;
            s[1 + N + k] = -c;
        }
        Some(s)
    }

    fn predict_step(&mut self, imu: &ImuSample, dt: f64) {
        let Some(offsets) = Self::sigma_offsets(&self.p) else {
            self.diverged = true;
            return;
        };
        let w = 1.0 / (2 * N) as f64;
        let mut props = [NavState::zero(); SIGMAS];
        for (prop, d) in props.iter_mut().zip(&offsets) {
            *prop = self.x.plus(d).propagate(&imu.gyro, &imu.accel, dt);
        }
        // The mean about the propagated central point; the central point has weight 0.
        let reference = props[0];
        let mut devs = [ErrVec::zeros(); SIGMAS];
        let mut mean = ErrVec::zeros();
        for (dv, x) in devs.iter_mut().zip(&props).skip(1) {
            *dv = x.minus(&reference);
            mean += *dv * w;
        }
        let x = reference.plus(&mean);
        let mut p = Cov::zeros();
        for (dv, xi) in devs.iter_mut().zip(&props).skip(1) {
            *dv = xi.minus(&x);
            p += *dv * dv.transpose() * w;
        }
        // Additive process noise: the IMU's white noise and the biases' random walks.
        let (g, a) = (self.cfg.gyro_noise * dt, self.cfg.accel_noise * dt);
        for k in 0..3 {
            p[(k, k)] += (0.5 * a * dt).powi(2);
            p[(3 + k, 3 + k)] += a * a;
            p[(6 + k, 6 + k)] += g * g;
            p[(9 + k, 9 + k)] += self.cfg.gyro_bias_walk.powi(2) * dt;
            p[(12 + k, 12 + k)] += self.cfg.accel_bias_walk.powi(2) * dt;
        }
        sym(&mut p);
        self.x = x;
        self.p = p;
    }

    fn push_history(&mut self, imu: ImuSample) {
        self.head = (self.head + 1) % HISTORY;
        self.history[self.head] = Snapshot {
            t: self.t,
            x: self.x,
            p: self.p,
            imu,
        };
        self.len = (self.len + 1).min(HISTORY);
    }

    /// Predicts with one IMU sample (the rates and specific force held over the interval since
    /// the previous one). Samples not after the state's time are ignored.
    pub fn predict(&mut self, imu: &ImuSample) {
        if !self.started || self.diverged {
            self.last_imu = Some(*imu);
            self.t = self.t.max(imu.t);
            return;
        }
        let dt = imu.t - self.t;
        if !(dt > 0.0) || dt > 0.1 {
            // Out of order, repeated, or after a long silence: restart the clock, no step.
            if dt > 0.1 {
                self.t = imu.t;
            }
            self.last_imu = Some(*imu);
            return;
        }
        self.predict_step(imu, dt);
        self.t = imu.t;
        self.last_imu = Some(*imu);
        self.push_history(*imu);
        self.check();
    }

    /// The measurement update with a pose, at the state's own time.
    fn correct(&mut self, pose: &MocapPose) -> bool {
        let Some(offsets) = Self::sigma_offsets(&self.p) else {
            self.diverged = true;
            return false;
        };
        let w = 1.0 / (2 * N) as f64;
        // Predicted measurements: each sigma point's position and attitude, as deviations from
        // the mean (the measurement is the pose, so its deviation is the state's p and θ part).
        let mut zdev = [Meas::zeros(); SIGMAS];
        let mut zmean = Meas::zeros();
        for (z, d) in zdev.iter_mut().zip(&offsets).skip(1) {
            let xi = self.x.plus(d);
            let mut m = Meas::zeros();
            m.fixed_rows_mut::<3>(0).copy_from(&(xi.p - self.x.p));
            m.fixed_rows_mut::<3>(3)
                .copy_from(&(self.x.q.inverse() * xi.q).scaled_axis());
            *z = m;
            zmean += m * w;
        }
        let mut pzz = SMatrix::<f64, 6, 6>::zeros();
        let mut pxz = SMatrix::<f64, N, 6>::zeros();
        for (z, d) in zdev.iter().zip(&offsets).skip(1) {
            let dz = z - zmean;
            pzz += dz * dz.transpose() * w;
            pxz += d * dz.transpose() * w;
        }
        let w = self.body_rates();
        let j = self.cfg.timestamp_jitter;
        for k in 0..3 {
            pzz[(k, k)] += self.cfg.mocap_position.powi(2) + (self.x.v[k] * j).powi(2);
            pzz[(3 + k, 3 + k)] += self.cfg.mocap_attitude.powi(2) + (w[k] * j).powi(2);
        }
        let mut r = Meas::zeros();
        r.fixed_rows_mut::<3>(0).copy_from(&(pose.p - self.x.p));
        r.fixed_rows_mut::<3>(3)
            .copy_from(&(self.x.q.inverse() * pose.q).scaled_axis());
        let r = r - zmean;
        let Some(pzz_inv) = pzz.try_inverse() else {
            self.diverged = true;
            return false;
        };
        let nis = (r.transpose() * pzz_inv * r)[(0, 0)];
        self.stats.innovation = [r[0], r[1], r[2], r[3], r[4], r[5]];
        self.stats.nis = nis;
        // The first poses settle the velocity and the biases: they are not gated.
        let warming_up = self.stats.poses_accepted < WARM_UP;
        if !nis.is_finite() {
            self.stats.poses_rejected += 1;
            return false;
        }
        if nis > self.cfg.gate && !warming_up {
            self.rejected_in_row += 1;
            if self.rejected_in_row < REANCHOR_AFTER {
                self.stats.poses_rejected += 1;
                return false;
            }
            // Rejected in a row for 50 ms: re-anchor on this pose.
            self.rejected_in_row = 0;
            self.stats.reanchored += 1;
            for k in 0..3 {
                self.p[(k, k)] += 0.1f64.powi(2);
                self.p[(3 + k, 3 + k)] += 0.5f64.powi(2);
                self.p[(6 + k, 6 + k)] += 5f64.to_radians().powi(2);
            }
            self.stats.poses_accepted += 1;
            return self.correct(pose);
        }
        self.rejected_in_row = 0;
        let k = pxz * pzz_inv;
        self.x = self.x.plus(&(k * r));
        self.p -= k * pzz * k.transpose();
        sym(&mut self.p);
        self.stats.poses_accepted += 1;
        true
    }

    /// Corrects with a mocap pose taken at `pose.t`: steps back to that time in the history,
    /// corrects, and replays the IMU since. The first pose starts the filter.
    pub fn update(&mut self, pose: &MocapPose) {
        if self.diverged {
            return;
        }
        // A non-finite pose (the receiver refuses them; this is the filter's own guard) would
        // start the filter diverged, or poison it: refused and counted.
        if !(pose.t.is_finite()
            && pose.p.iter().all(|v| v.is_finite())
            && pose.q.coords.iter().all(|v| v.is_finite()))
        {
            self.stats.poses_rejected += 1;
            return;
        }
        if !self.started {
            self.x = NavState {
                p: pose.p,
                v: Vector3::zeros(),
                q: pose.q,
                b_g: Vector3::zeros(),
                b_a: Vector3::zeros(),
            };
            let mut p = Cov::zeros();
            for k in 0..3 {
                p[(k, k)] = self.cfg.mocap_position.powi(2);
                // The vehicle may already move: 1 m/s.
                p[(3 + k, 3 + k)] = 1.0;
                p[(6 + k, 6 + k)] = self.cfg.mocap_attitude.powi(2);
                p[(9 + k, 9 + k)] = 0.02f64.powi(2);
                p[(12 + k, 12 + k)] = 0.2f64.powi(2);
            }
            self.p = p;
            self.t = pose.t.max(self.t);
            self.started = true;
            self.last_pose = pose.t;
            self.len = 0;
            self.stats.poses_accepted += 1;
            return;
        }
        if pose.t <= self.last_pose {
            self.stats.poses_stale += 1;
            return;
        }
        // The newest snapshot at or before the capture time.
        let mut back = None;
        for i in 0..self.len {
            let idx = (self.head + HISTORY - i) % HISTORY;
            if self.history[idx].t <= pose.t {
                back = Some(i);
                break;
            }
        }
        let accepted = match back {
            Some(0) | None if pose.t >= self.t => self.correct(pose),
            Some(i) => {
                let idx = (self.head + HISTORY - i) % HISTORY;
                let snap = self.history[idx];
                self.x = snap.x;
                self.p = snap.p;
                self.t = snap.t;
                let ok = self.correct(pose);
                // Replay the IMU samples after the capture time, rewriting their snapshots.
                for j in (0..i).rev() {
                    let idx = (self.head + HISTORY - j) % HISTORY;
                    let imu = self.history[idx].imu;
                    let dt = imu.t - self.t;
                    if dt > 0.0 {
                        self.predict_step(&imu, dt);
                        self.t = imu.t;
                    }
                    self.history[idx].x = self.x;
                    self.history[idx].p = self.p;
                    self.history[idx].t = self.t;
                }
                ok
            }
            None => {
                self.stats.poses_stale += 1;
                false
            }
        };
        if accepted {
            self.last_pose = pose.t;
        }
        self.check();
    }
}

#[cfg(test)]
mod tests;
