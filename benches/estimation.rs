//! One UKF predict (an IMU sample) + one update (a mocap pose at the state's time), and a delayed
//! pose that replays 8 ms of IMU (issue 8). Target: median ≤ 20 µs for predict + update.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{UnitQuaternion, Vector3};
use pam_station::estimation::{ImuSample, MocapPose, Ukf, UkfConfig};
use std::hint::black_box;

fn started() -> Ukf {
    let mut ukf = Ukf::new(UkfConfig::default());
    ukf.update(&MocapPose {
        t: 0.0,
        p: Vector3::new(0.0, 0.0, -1.0),
        q: UnitQuaternion::identity(),
    });
    ukf
}

fn imu(t: f64) -> ImuSample {
    ImuSample {
        t,
        gyro: Vector3::new(0.01, -0.02, 0.005),
        accel: Vector3::new(0.05, 0.0, -9.8),
    }
}

fn bench(c: &mut Criterion) {
    let mut ukf = started();
    let mut t = 0.0;
    c.bench_function("ukf predict + update (pose at the state's time)", |b| {
        b.iter(|| {
            t += 1e-3;
            ukf.predict(black_box(&imu(t)));
            ukf.update(black_box(&MocapPose {
                t,
                p: Vector3::new(0.0, 0.0, -1.0),
                q: UnitQuaternion::identity(),
            }));
        })
    });
    // A predict alone, on a filter corrected a millisecond before (left alone for long, its
    // covariance would grow out of bounds and it would stop, as it should).
    let mut base = started();
    for k in 1..=20 {
        base.predict(&imu(k as f64 * 1e-3));
    }
    c.bench_function("ukf predict", |b| {
        b.iter_batched_ref(
            || base.clone(),
            |u| u.predict(black_box(&imu(0.021))),
            criterion::BatchSize::SmallInput,
        )
    });
    let mut ukf = started();
    let mut t = 0.0;
    for _ in 0..20 {
        t += 1e-3;
        ukf.predict(&imu(t));
    }
    c.bench_function(
        "ukf delayed pose: update 8 ms back + replay 8 IMU samples",
        |b| {
            b.iter(|| {
                for _ in 0..8 {
                    t += 1e-3;
                    ukf.predict(&imu(t));
                }
                ukf.update(black_box(&MocapPose {
                    t: t - 0.008,
                    p: Vector3::new(0.0, 0.0, -1.0),
                    q: UnitQuaternion::identity(),
                }));
            })
        },
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
