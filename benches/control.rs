//! The control tick (issue 4): nominal (flatness) + controller + mixer, as the real-time loop
//! runs it at 500 Hz. Target: median ≤ 2 µs. Also with the arm 6 cm below the CoM (issue 17),
//! where the nominal solves its pitch as a fixed point.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Vector3};
use pam_station::control::{ControlOutput, ControlState, Controller, JointReference, Mixer};
use pam_station::flatness::{
    evaluate, joint_references, FeedForwardMode, Plan, Trajectory, Workspace,
};
use pam_station::vehicle::{Gains, Vehicle};
use std::hint::black_box;

fn tick(c: &mut Criterion) {
    for (name, vehicle) in [
        (
            "control tick: nominal + controller + mixer (paper-2dof)",
            include_str!("../assets/vehicles/paper-2dof.toml"),
        ),
        (
            "control tick: nominal + controller + mixer (paper-2dof, arm 6 cm below the CoM)",
            include_str!("../tests/data/paper-2dof-offset.toml"),
        ),
    ] {
        tick_of(c, name, vehicle);
    }
}

fn tick_of(c: &mut Criterion, name: &str, vehicle: &str) {
    let v = Vehicle::from_toml(vehicle).unwrap();
    let g = Gains::from_toml(include_str!("../assets/gains/paper.toml"), &v).unwrap();
    let t = Trajectory::from_toml(include_str!("../assets/trajectories/c.toml"), &v).unwrap();
    let plan = Plan::task_only(t);
    let mut ws = Workspace::new(&v);
    let mut ctrl = Controller::new(&v, g);
    let mut mixer = Mixer::new(&v);
    let mut out = ControlOutput::new(&v);
    let state = ControlState {
        p0: Vector3::new(0.01, 0.0, -1.0),
        v0: Vector3::zeros(),
        r0: Matrix3::identity(),
        omega0: Vector3::zeros(),
        theta: vec![0.1, 0.2],
        dtheta: vec![0.0, 0.0],
    };
    let mut j = JointReference {
        theta_d: vec![0.0; 2],
        dtheta_d: vec![0.0; 2],
        tau_d: vec![0.0; 2],
        velocity_lead: vec![0.0; 2],
    };
    let (mut f, mut w) = ([0.0; 4], [0.0; 4]);
    let mut time = 3.0;
    c.bench_function(name, |b| {
        b.iter(|| {
            time += 0.002;
            let n = evaluate(
                &v,
                &plan,
                time % 30.0 + 3.0,
                FeedForwardMode::Dynamic,
                &mut ws,
            )
            .unwrap();
            let ff = n.lift(&v);
            joint_references(
                &v,
                &n,
                &ws.links,
                (0.0, 0.0),
                &mut j.theta_d,
                &mut j.dtheta_d,
            );
            for (t, l) in j.tau_d.iter_mut().zip(&ws.links) {
                *t = l.tau_ff;
            }
            ctrl.update(&v, &state, &ff, &j, 0.002, &mut out);
            let s = mixer.mix(
                &v,
                [out.u_t, out.u_r.x, out.u_r.y, out.u_r.z],
                &mut f,
                &mut w,
            );
            black_box((w, s))
        })
    });
}

criterion_group!(benches, tick);
criterion_main!(benches);
