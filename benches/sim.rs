//! One RK4 physics step of the simulated vehicle (issue 3). Target for the paper vehicle:
//! ≤ 2 µs per step (≥ 500× real time at 1 kHz).

use criterion::{criterion_group, criterion_main, Criterion};
use pam_station::sim::{Commands, ModelKind, Sim, SimConfig};
use pam_station::vehicle::Vehicle;
use std::hint::black_box;

fn step(c: &mut Criterion) {
    let cases = [
        (
            "paper-2dof",
            include_str!("../assets/vehicles/paper-2dof.toml"),
        ),
        (
            "dual-3dof",
            include_str!("../assets/vehicles/dual-3dof.toml"),
        ),
    ];
    let mut group = c.benchmark_group("sim step (RK4)");
    for (name, text) in cases {
        let v = Vehicle::from_toml(text).expect("vehicle");
        for model in [ModelKind::Ideal, ModelKind::Realistic] {
            let mut sim = Sim::new(
                &v,
                SimConfig {
                    model,
                    ..Default::default()
                },
            );
            let mut cmd = Commands::idle(&v);
            // Hover-ish thrust so that the vehicle stays near its start for the whole run.
            let hover = v
                .rotors
                .speed_for_thrust(v.total_mass() * 9.81 / v.rotors.count() as f64);
            cmd.rotor_speed.iter_mut().for_each(|w| *w = hover);
            sim.set_commands(&cmd);
            sim.run_until(1.0); // in the air
            group.bench_function(format!("{name}, {model}"), |b| {
                b.iter(|| {
                    sim.step();
                    black_box(sim.truth().p0_in_world.z)
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
