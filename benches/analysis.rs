//! The closed-loop analysis (issue 13): linearise, lift, eigenvalues, modes and the delay
//! margin, what the tuning panel recomputes on every edit. Target: median < 5 ms for the paper
//! vehicle on the realistic loop.

use criterion::{criterion_group, criterion_main, Criterion};
use pam_station::analysis::{analyse, OperatingPoint};
use pam_station::flatness::FeedForwardMode;
use pam_station::link::StatePath;
use pam_station::sim::ModelKind;
use pam_station::station::stability;
use pam_station::vehicle::{Gains, Vehicle};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    for (name, vehicle, gains) in [
        (
            "paper-2dof",
            include_str!("../assets/vehicles/paper-2dof.toml"),
            include_str!("../assets/gains/paper-robust.toml"),
        ),
        (
            "dual-3dof",
            include_str!("../assets/vehicles/dual-3dof.toml"),
            include_str!("../assets/gains/dual-3dof.toml"),
        ),
    ] {
        let v = Vehicle::from_toml(vehicle).unwrap();
        let g = Gains::from_toml(gains, &v).unwrap();
        let cfg = stability::loop_config(&v, ModelKind::Realistic, StatePath::Sim);
        let op = OperatingPoint::hover(
            &v,
            -1.0,
            &vec![0.0; v.link_count()],
            FeedForwardMode::Dynamic,
        )
        .unwrap();
        c.bench_function(
            &format!("analysis: modes + delay margin, realistic ({name})"),
            |b| b.iter(|| black_box(analyse(&v, &g, &cfg, &op).unwrap())),
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
