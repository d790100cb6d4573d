//! 30 s of nominal at 1 kHz with the feasibility check, as the GUI's preview computes it.
//! Target (issue 2): < 16 ms (one 60 fps frame) for the paper vehicle; the 2×3 vehicle < 3× that.
//! With the arm 6 cm below the CoM (issue 17) the pitch is a fixed point: its cost against d = 0.

use criterion::{criterion_group, criterion_main, Criterion};
use pam_station::flatness::{sweep, FeedForwardMode, Plan, Trajectory, Workspace};
use pam_station::vehicle::Vehicle;
use std::hint::black_box;

fn setup(vehicle: &str, trajectory: &str) -> (Vehicle, Plan) {
    let v = Vehicle::from_toml(vehicle).expect("vehicle");
    let t = Trajectory::from_toml(trajectory, &v)
        .expect("trajectory")
        .with_ramp(3.0)
        .and_then(|t| t.with_duration(24.0))
        .expect("30 s task");
    (v, Plan::task_only(t))
}

fn nominal_30s(c: &mut Criterion) {
    let cases = [
        (
            "paper-2dof, preset c",
            include_str!("../assets/vehicles/paper-2dof.toml"),
            include_str!("../assets/trajectories/c.toml"),
        ),
        (
            "paper-2dof with the arm 6 cm below the CoM, preset c",
            include_str!("../tests/data/paper-2dof-offset.toml"),
            include_str!("../assets/trajectories/c.toml"),
        ),
        (
            "dual-3dof, dual-wave",
            include_str!("../assets/vehicles/dual-3dof.toml"),
            include_str!("../tests/data/dual-wave.toml"),
        ),
    ];
    let mut group = c.benchmark_group("nominal 30 s at 1 kHz + feasibility");
    group.sample_size(30);
    for (name, vehicle, trajectory) in cases {
        let (v, plan) = setup(vehicle, trajectory);
        assert!((plan.duration() - 30.0).abs() < 1e-12);
        let mut ws = Workspace::new(&v);
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut acc = 0.0;
                let report = sweep(
                    &v,
                    &plan,
                    FeedForwardMode::Dynamic,
                    1000.0,
                    &mut ws,
                    |n, _| acc += n.u_t,
                )
                .expect("nominal");
                black_box((acc, report))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, nominal_30s);
criterion_main!(benches);
