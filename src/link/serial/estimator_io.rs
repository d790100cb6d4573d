//! The serial chain's estimator thread: every IMU sample from the VTOL thread is a prediction;
//! the poses the NatNet receiver delivers are corrections at their capture instants (through
//! the shared [`Estimator`] adapter).

use super::slots::{ImuMsg, IoSlots};
use crate::estimation::{ImuSample, MocapPose};
use crate::link::estimator::{Estimator, EstimatorCell};
use crate::link::natnet::MocapSample;
use nalgebra::Vector3;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The vehicle's IMU stamps [µs, u32] on the station's clock. Samples arrive in bursts (one read
/// holds several frames): their times come from the vehicle's stamps, unwrapped, and mapped to
/// the station's clock by the smallest observed transport delay, which may relax by 1 µs per
/// sample to follow a clock drift.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ImuClock {
    wraps: u64,
    last_stamp: Option<u32>,
    offset: Option<f64>,
}

impl ImuClock {
    /// The station time [s] of a sample stamped `stamp` [µs] that arrived at `arrived` [s].
    pub fn time(&mut self, stamp: u32, arrived: f64) -> f64 {
        if self.last_stamp.is_some_and(|l| stamp < l) {
            self.wraps += 1;
        }
        self.last_stamp = Some(stamp);
        let tv = (self.wraps * (1u64 << 32) + stamp as u64) as f64 * 1e-6;
        let seen = arrived - tv;
        let off = match self.offset {
            Some(o) => (o + 1e-6).min(seen),
            None => seen,
        };
        self.offset = Some(off);
        tv + off
    }
}

/// The estimator's thread. The state is published into `slots` while it is valid or degraded;
/// once invalid it is not, so the loop's stale-state failsafe fires 50 ms later. The health and
/// counters go to `cell`.
pub(super) fn estimator_thread(
    epoch: Instant,
    imu: crossbeam_channel::Receiver<ImuMsg>,
    poses: crossbeam_channel::Receiver<MocapSample>,
    slots: &Mutex<IoSlots>,
    cell: &EstimatorCell,
    stop: &AtomicBool,
) {
    let secs = |i: Instant| {
        if i >= epoch {
            (i - epoch).as_secs_f64()
        } else {
            -(epoch - i).as_secs_f64()
        }
    };
    let mut est = Estimator::new();
    let mut clock = ImuClock::default();
    while !stop.load(Ordering::Relaxed) {
        let sample = imu.recv_timeout(Duration::from_millis(20));
        while let Ok(p) = poses.try_recv() {
            est.update(&MocapPose {
                t: secs(p.captured),
                p: p.p,
                q: p.q,
            });
        }
        let Ok((at, stamp, gyro, accel)) = sample else {
            cell.store_health(est.health(secs(Instant::now())), &est.stats());
            continue;
        };
        let t = clock.time(stamp, secs(at));
        let health = est.predict(&ImuSample {
            t,
            gyro: Vector3::from(gyro),
            accel: Vector3::from(accel),
        });
        let state_at = epoch + Duration::from_secs_f64(t.max(0.0));
        est.publish(health, cell);
        if let Some(x) = est.output(t, health) {
            if let Ok(mut s) = slots.lock() {
                s.base = x;
                s.have_base = true;
                s.base_rx = Some(state_at);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Stamps in a burst keep their own spacing once the smallest delay is known; the u32 µs
    /// counter's wrap continues the time; a faster transport later pulls the offset down.
    #[test]
    fn imu_clock_unwraps_and_follows_the_smallest_delay() {
        let mut c = ImuClock::default();
        assert!((c.time(1_000_000, 1.0005) - 1.0005).abs() < 1e-12);
        // Three samples 1 ms apart arriving together, the last 0.5 ms after its stamp.
        let t0 = c.time(1_010_000, 1.0125);
        let t1 = c.time(1_011_000, 1.0125);
        let t2 = c.time(1_012_000, 1.0125);
        assert!((t1 - t0 - 0.001).abs() < 2e-6 && (t2 - t1 - 0.001).abs() < 2e-6);
        assert!((t2 - 1.0125).abs() < 1e-12);
        // A sample that arrives with less delay lowers the offset at once.
        assert!((c.time(1_020_000, 1.0202) - 1.0202).abs() < 1e-12);
        // The counter wraps: 2^32 µs after a stamp near its end.
        let mut w = ImuClock::default();
        let a = w.time(u32::MAX - 999, 10.0);
        let b = w.time(0, 10.001);
        assert!((b - a - 0.001).abs() < 1e-6, "{}", b - a);
    }
}
