//! The identification estimator's cost (`docs/identification.md`): 25 s of calibration data
//! at 500 Hz through the filtered least squares, one latency and the 16-latency search that
//! `pam-station identify` runs.

use criterion::{criterion_group, criterion_main, Criterion};
use pam_station::identification::{identify, identify_latency_search, FlightData, Options};
use pam_station::vehicle::Vehicle;
use std::hint::black_box;

fn data(v: &Vehicle) -> FlightData {
    let (rate, seconds) = (500.0, 25.0);
    let n = (rate * seconds) as usize;
    let s = |a: f64, w: f64, t: f64| a * (w * t).sin();
    let mut d = FlightData {
        dt: 1.0 / rate,
        theta: vec![Vec::with_capacity(n); v.link_count()],
        ..Default::default()
    };
    for k in 0..n {
        let t = k as f64 / rate;
        d.x0.push(s(0.1, 4.0, t));
        d.z0.push(-1.0 + s(0.05, 2.7, t));
        d.theta0.push(s(0.15, 4.0, t));
        for (j, th) in d.theta.iter_mut().enumerate() {
            th.push(s(0.8, 2.5 + 0.8 * j as f64, t));
        }
        d.u_t.push(v.total_mass() * 9.81 + s(0.5, 2.7, t));
    }
    d
}

fn bench(c: &mut Criterion) {
    let v = Vehicle::from_toml(include_str!("../assets/vehicles/paper-2dof.toml")).unwrap();
    let d = data(&v);
    let o = Options::default();
    c.bench_function("identify 25 s at 500 Hz (one latency)", |b| {
        b.iter(|| identify(black_box(&v), black_box(&d), &o))
    });
    let cands: Vec<f64> = (0..=15).map(|i| i as f64 * 1e-3).collect();
    c.bench_function("identify 25 s at 500 Hz (16-latency search)", |b| {
        b.iter(|| identify_latency_search(black_box(&v), black_box(&d), &o, &cands))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
