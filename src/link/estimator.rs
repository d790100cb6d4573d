//! The estimator adapter: the station's UKF ([`crate::estimation`]) behind the seam, shared by
//! the in-process chain ([`super::sim`]) and the serial chain ([`super::serial`]).
//!
//! It turns the filter's state into a [`BaseState`] while the filter is valid or degraded (once
//! invalid nothing is published, so the loop's stale-state failsafe fires), and publishes the
//! filter's health and counters in an [`EstimatorCell`] that another thread (the GUI) reads
//! without a lock.

use super::natnet::{ReceiverMonitor, ReceiverStats};
use super::BaseState;
use crate::estimation::{Health, ImuSample, InvalidReason, MocapPose, Ukf, UkfConfig, UkfStats};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;

/// The UKF with what the station publishes of it (no allocation after construction).
#[derive(Debug, Clone)]
pub struct Estimator {
    ukf: Ukf,
}

impl Default for Estimator {
    fn default() -> Self {
        Self::new()
    }
}

impl Estimator {
    pub fn new() -> Self {
        Self {
            ukf: Ukf::new(UkfConfig::default()),
        }
    }

    /// A motion-capture pose: a correction at its capture instant.
    pub fn update(&mut self, pose: &MocapPose) {
        self.ukf.update(pose);
    }

    /// An IMU sample: the prediction, then the filter's health at the sample's time.
    pub fn predict(&mut self, imu: &ImuSample) -> Health {
        self.ukf.predict(imu);
        self.ukf.health(imu.t)
    }

    /// The filter's health at `now` [s].
    pub fn health(&self, now: f64) -> Health {
        self.ukf.health(now)
    }

    pub fn stats(&self) -> UkfStats {
        self.ukf.stats
    }

    /// The base state stamped `t` [s] while `health` allows it to be flown on (valid or
    /// degraded), `None` once invalid.
    pub fn output(&self, t: f64, health: Health) -> Option<BaseState> {
        match health {
            Health::Valid | Health::Degraded => {
                let x = self.ukf.state();
                Some(BaseState {
                    stamp: t,
                    p0_in_world: x.p,
                    v0_in_world: x.v,
                    world_from_body: x.q,
                    omega_in_body: self.ukf.body_rates(),
                    degraded: health == Health::Degraded,
                })
            }
            Health::Invalid(_) => None,
        }
    }

    /// Standard deviations, largest axis: position [m] and attitude [rad].
    pub fn sigma(&self) -> [f64; 2] {
        let p = self.ukf.covariance();
        [
            (0..3).map(|k| p[(k, k)]).fold(0.0, f64::max).sqrt(),
            (6..9).map(|k| p[(k, k)]).fold(0.0, f64::max).sqrt(),
        ]
    }

    /// Publishes the health `health` and the counters into `cell`.
    pub fn publish(&self, health: Health, cell: &EstimatorCell) {
        cell.store(health, &self.ukf.stats, self.sigma());
    }
}

/// The estimator's health as a panel shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorStatus {
    pub health: Health,
    pub ukf: UkfStats,
    /// Position [m] and attitude [rad] standard deviations (largest axis).
    pub sigma: [f64; 2],
    pub mocap: ReceiverStats,
}

/// The estimator's health and counters, written by its thread with plain atomic stores and read
/// by another without a lock. Empty until the first store; the σ are NaN until the first
/// [`EstimatorCell::store`].
#[derive(Debug)]
pub struct EstimatorCell {
    written: AtomicBool,
    health: AtomicU8,
    accepted: AtomicU64,
    rejected: AtomicU64,
    stale: AtomicU64,
    reanchored: AtomicU64,
    /// f64 bits: the last innovation (6), its NIS, the σ of position and attitude.
    values: [AtomicU64; 9],
    /// The in-process chain's simulated cameras: poses captured, and lost.
    captured: AtomicU64,
    lost: AtomicU64,
}

fn health_code(h: Health) -> u8 {
    match h {
        Health::Invalid(InvalidReason::NotStarted) => 0,
        Health::Valid => 1,
        Health::Degraded => 2,
        Health::Invalid(InvalidReason::MocapTimeout) => 3,
        Health::Invalid(InvalidReason::Diverged) => 4,
    }
}

fn health_from_code(c: u8) -> Health {
    match c {
        1 => Health::Valid,
        2 => Health::Degraded,
        3 => Health::Invalid(InvalidReason::MocapTimeout),
        4 => Health::Invalid(InvalidReason::Diverged),
        _ => Health::Invalid(InvalidReason::NotStarted),
    }
}

impl Default for EstimatorCell {
    fn default() -> Self {
        let nan = f64::NAN.to_bits();
        Self {
            written: AtomicBool::new(false),
            health: AtomicU8::new(0),
            accepted: AtomicU64::new(0),
            rejected: AtomicU64::new(0),
            stale: AtomicU64::new(0),
            reanchored: AtomicU64::new(0),
            values: std::array::from_fn(|k| AtomicU64::new(if k < 7 { 0 } else { nan })),
            captured: AtomicU64::new(0),
            lost: AtomicU64::new(0),
        }
    }
}

impl EstimatorCell {
    /// The health, the counters and the σ (position [m], attitude [rad]).
    pub fn store(&self, health: Health, stats: &UkfStats, sigma: [f64; 2]) {
        let r = Ordering::Relaxed;
        for (a, x) in self.values[7..].iter().zip(sigma) {
            a.store(x.to_bits(), r);
        }
        self.store_health(health, stats);
    }

    /// The health and the counters only (no new IMU sample, so no new σ).
    pub fn store_health(&self, health: Health, stats: &UkfStats) {
        let r = Ordering::Relaxed;
        self.health.store(health_code(health), r);
        self.accepted.store(stats.poses_accepted, r);
        self.rejected.store(stats.poses_rejected, r);
        self.stale.store(stats.poses_stale, r);
        self.reanchored.store(stats.reanchored, r);
        let i = &stats.innovation;
        let v = [i[0], i[1], i[2], i[3], i[4], i[5], stats.nis];
        for (a, x) in self.values.iter().zip(v) {
            a.store(x.to_bits(), r);
        }
        self.written.store(true, r);
    }

    /// The health, the counters and the σ (position [m], attitude [rad]); `None` before the
    /// first store.
    pub fn load(&self) -> Option<(Health, UkfStats, [f64; 2])> {
        let r = Ordering::Relaxed;
        if !self.written.load(r) {
            return None;
        }
        let v: [f64; 9] = std::array::from_fn(|k| f64::from_bits(self.values[k].load(r)));
        let ukf = UkfStats {
            poses_accepted: self.accepted.load(r),
            poses_rejected: self.rejected.load(r),
            poses_stale: self.stale.load(r),
            innovation: [v[0], v[1], v[2], v[3], v[4], v[5]],
            nis: v[6],
            reanchored: self.reanchored.load(r),
        };
        Some((health_from_code(self.health.load(r)), ukf, [v[7], v[8]]))
    }

    /// The in-process chain's simulated cameras: exposures captured and lost so far.
    pub fn store_simulated_mocap(&self, captured: u64, lost: u64) {
        self.captured.store(captured, Ordering::Relaxed);
        self.lost.store(lost, Ordering::Relaxed);
    }

    /// The simulated cameras' counters as a receiver's (no decoder, no network).
    fn simulated_mocap(&self) -> ReceiverStats {
        let captured = self.captured.load(Ordering::Relaxed);
        let lost = self.lost.load(Ordering::Relaxed);
        let mut mocap = ReceiverStats {
            latency: crate::sim::realistic::MOCAP_LATENCY,
            poses: captured - lost.min(captured),
            ..ReceiverStats::default()
        };
        mocap.frames.received = mocap.poses;
        mocap.frames.dropped = lost;
        mocap
    }
}

/// Reads the estimator's status from another thread (the GUI) without ever waiting: it lasts
/// while the link is flown by the loop.
#[derive(Clone)]
pub struct EstimatorMonitor {
    cell: Arc<EstimatorCell>,
    /// The NatNet receiver's counters; `None` for the in-process chain's simulated cameras.
    mocap: Option<ReceiverMonitor>,
}

impl EstimatorMonitor {
    /// A monitor of the in-process simulator's chain.
    pub fn in_process(cell: Arc<EstimatorCell>) -> Self {
        Self { cell, mocap: None }
    }

    /// A monitor of the serial chain, with its NatNet receiver.
    pub fn with_receiver(cell: Arc<EstimatorCell>, mocap: ReceiverMonitor) -> Self {
        Self {
            cell,
            mocap: Some(mocap),
        }
    }

    /// The status, or `None` before the estimator's first sample or while the receiver's
    /// counters are being written.
    pub fn try_status(&self) -> Option<EstimatorStatus> {
        let (health, ukf, sigma) = self.cell.load()?;
        let mocap = match &self.mocap {
            Some(m) => m.try_stats()?,
            None => self.cell.simulated_mocap(),
        };
        Some(EstimatorStatus {
            health,
            ukf,
            sigma,
            mocap,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn at_rest(t: f64) -> ImuSample {
        ImuSample {
            t,
            gyro: Vector3::zeros(),
            accel: Vector3::new(0.0, 0.0, -crate::vehicle::GRAVITY),
        }
    }

    /// Nothing is flown on before the first pose; with poses the state is published, valid;
    /// without them for a while it is degraded, then withdrawn.
    #[test]
    fn output_follows_the_filters_health() {
        let mut e = Estimator::new();
        let h = e.predict(&at_rest(0.0));
        assert_eq!(e.output(0.0, h), None);
        let p = Vector3::new(0.1, 0.2, -1.0);
        for k in 1..=500 {
            let t = k as f64 * 1e-3;
            if k % 8 == 0 {
                e.update(&MocapPose {
                    t,
                    p,
                    q: UnitQuaternion::identity(),
                });
            }
            e.predict(&at_rest(t));
        }
        let h = e.health(0.5);
        let x = e.output(0.5, h).expect("valid");
        assert_eq!((h, x.stamp, x.degraded), (Health::Valid, 0.5, false));
        assert!((x.p0_in_world - p).norm() < 1e-3, "{}", x.p0_in_world);
        assert!(
            e.sigma()[0] < 0.01 && e.sigma()[1] < 0.05,
            "{:?}",
            e.sigma()
        );
        // Degraded after 25 ms without a pose, invalid after 100 ms.
        let mut h = e.predict(&at_rest(0.55));
        assert!(e.output(0.55, h).is_some_and(|x| x.degraded), "{h:?}");
        for k in 551..=2000 {
            h = e.predict(&at_rest(k as f64 * 1e-3));
        }
        assert!(matches!(h, Health::Invalid(_)) && e.output(2.0, h).is_none());
    }

    /// What the filter's thread stores is what another thread loads; the in-process monitor
    /// reports the simulated cameras' counters as a receiver's.
    #[test]
    fn cell_round_trips_and_the_monitor_reads_it() {
        let cell = Arc::new(EstimatorCell::default());
        assert!(cell.load().is_none());
        let stats = UkfStats {
            poses_accepted: 7,
            poses_rejected: 1,
            poses_stale: 2,
            innovation: [1e-3, -2e-3, 0.0, 1e-4, 0.0, -1e-4],
            nis: 3.5,
            reanchored: 1,
        };
        cell.store_health(Health::Degraded, &stats);
        let (h, u, sigma) = cell.load().unwrap();
        assert_eq!((h, u), (Health::Degraded, stats));
        assert!(sigma[0].is_nan(), "no σ before a sample");
        cell.store(
            Health::Invalid(InvalidReason::Diverged),
            &stats,
            [0.002, 0.01],
        );
        cell.store_simulated_mocap(10, 3);
        let s = EstimatorMonitor::in_process(cell).try_status().unwrap();
        assert_eq!(s.health, Health::Invalid(InvalidReason::Diverged));
        assert_eq!(s.sigma, [0.002, 0.01]);
        assert_eq!((s.mocap.poses, s.mocap.frames.dropped), (7, 3));
        assert_eq!(s.mocap.latency, crate::sim::realistic::MOCAP_LATENCY);
    }
}
