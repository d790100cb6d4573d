//! The serial chain's estimator thread: every IMU sample from the VTOL thread is a prediction;
//! the poses the NatNet receiver delivers are corrections at their capture instants (through
//! the shared [`Estimator`] adapter). IMU samples carry their tk3 stamps (sequence numbers by
//! passive synchronisation, `link::tk3::sync`).

use super::slots::{ImuMsg, IoSlots};
use crate::estimation::{ImuSample, MocapPose};
use crate::link::estimator::{Estimator, EstimatorCell};
use crate::link::natnet::MocapSample;
use nalgebra::Vector3;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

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
        // Stamped from the sequence numbers (passive synchronisation), never after arrival.
        let t = secs(stamp).min(secs(at));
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
