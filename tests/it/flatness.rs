//! Sec. IV: golden values, hover, symmetry, exact derivatives, envelope and plan continuity,
//! the three feed-forward modes, free fall, feasibility.

use crate::common::*;
use pam_station::flatness::*;
use pam_station::vehicle::{Vehicle, GRAVITY};

const OMEGA: f64 = 2.0 * std::f64::consts::PI / 3.0;

fn sine(offset: f64, amplitude: f64) -> Sinusoid {
    Sinusoid {
        offset,
        amplitude,
        omega: OMEGA,
        phase: 0.0,
    }
}

fn trajectory(x: Sinusoid, z: Sinusoid, q: Vec<Sinusoid>, ramp: f64) -> Trajectory {
    Trajectory {
        name: "test".into(),
        form: Form::Base,
        envelope: Envelope {
            ramp,
            duration: 6.0,
        },
        x,
        z,
        q,
    }
}

/// CONVENTIONS §3: preset (c), ramp = 0, dynamic mode, paper vehicle, from an independent
/// symbolic Lagrangian derivation.
#[test]
fn golden_values_preset_c() {
    let v = paper();
    let plan = task(&v, "c", Some(0.0));
    let mut ws = Workspace::new(&v);
    #[rustfmt::skip]
    let golden = [
        (0.5, [0.205052041, 0.221631825, -0.891618948, 15.598489067, 0.234726352, 0.261474921, 0.094423236, 0.399547747, 0.453449841]),
        (1.25, [0.122746295, -0.428844462, -0.692935919, 15.593351746, 0.131855935, 0.152644012, 0.060394967, 0.226319555, 0.261799388]),
    ];
    let names = [
        "theta0",
        "dtheta0",
        "ddtheta0",
        "u_t",
        "u_r",
        "tau_1_1",
        "tau_1_2",
        "theta_1_1",
        "theta_1_2",
    ];
    for (t, g) in golden {
        let n = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
        let l = &ws.links;
        let got = [
            n.theta0, n.dtheta0, n.ddtheta0, n.u_t, n.u_r, l[0].tau, l[1].tau, l[0].theta,
            l[1].theta,
        ];
        for ((name, want), have) in names.iter().zip(g).zip(got) {
            assert!(
                (want - have).abs() < 1e-6,
                "t = {t}: {name} = {have}, golden {want}"
            );
        }
    }
}

/// GIVEN a still arm at any pose and a still base WHEN the nominal is computed THEN θ0 = 0,
/// u_t = m_s g and τ are the static gravity torques, written out by hand.
#[test]
fn hover_is_level_with_gravity_torques() {
    let v = paper();
    let (q1, q2) = (0.4, -0.9);
    let traj = trajectory(
        sine(0.3, 0.0),
        sine(-1.2, 0.0),
        vec![sine(q1, 0.0), sine(q2, 0.0)],
        0.0,
    );
    let plan = Plan::task_only(traj);
    let mut ws = Workspace::new(&v);
    for mode in FeedForwardMode::ALL {
        let n = evaluate(&v, &plan, 1.0, mode, &mut ws).unwrap();
        assert_eq!(n.theta0, 0.0);
        assert!((n.u_t - v.total_mass() * GRAVITY).abs() < 1e-12);
        let (m1, m2) = (0.145, 0.123);
        let tau2 = m2 * GRAVITY * 0.125 * q2.sin();
        let tau1 = m1 * GRAVITY * 0.145 * q1.sin() + m2 * GRAVITY * 0.29 * q1.sin() + tau2;
        assert!((ws.links[1].tau - tau2).abs() < 1e-12);
        assert!((ws.links[0].tau - tau1).abs() < 1e-12);
        assert!((n.u_r - tau1).abs() < 1e-12, "u_r = Σ τ1 with d_G = 0");
        assert_eq!(n.dtheta0, 0.0);
        // The hover thrusts share the base torque between front and rear rotors.
        let w = v.allocation().wrench_from_thrusts(&ws.thrusts_dynamic);
        assert!((w[0] - n.u_t).abs() < 1e-12 && (w[2] - n.u_r).abs() < 1e-12);
    }
}

/// GIVEN two identical arms in mirror motion and a still base THEN θ0 ≡ 0 and u_r = 0.
#[test]
fn mirror_arms_cancel() {
    let v = dual();
    let arm1 = [sine(0.2, 0.5), sine(0.4, 0.8), sine(-0.3, 1.0)];
    let mut q: Vec<Sinusoid> = arm1.to_vec();
    q.extend(arm1.iter().map(|s| Sinusoid {
        offset: -s.offset,
        amplitude: -s.amplitude,
        ..*s
    }));
    let plan = Plan::task_only(trajectory(sine(0.0, 0.0), sine(-1.0, 0.0), q, 1.0));
    let mut ws = Workspace::new(&v);
    let mut worst: f64 = 0.0;
    for i in 0..=800 {
        let n = evaluate(
            &v,
            &plan,
            i as f64 * 0.01,
            FeedForwardMode::Dynamic,
            &mut ws,
        )
        .unwrap();
        worst = worst
            .max(n.theta0.abs())
            .max(n.dtheta0.abs())
            .max(n.ddtheta0.abs())
            .max(n.u_r.abs());
        // The arms' joint torques mirror each other.
        for k in 0..3 {
            assert!((ws.links[k].tau + ws.links[k + 3].tau).abs() < 1e-12);
        }
    }
    assert!(worst < 1e-12, "largest θ0-family or u_r value {worst}");
}

/// 8th-order central difference of `f` at `t` with step `h`.
fn fd(f: &mut dyn FnMut(f64) -> f64, t: f64, h: f64) -> f64 {
    const C: [f64; 4] = [4.0 / 5.0, -1.0 / 5.0, 4.0 / 105.0, -1.0 / 280.0];
    C.iter()
        .enumerate()
        .map(|(i, c)| {
            let k = (i + 1) as f64;
            c * (f(t + k * h) - f(t - k * h))
        })
        .sum::<f64>()
        / h
}

/// Picks a (value, derivative) pair from a nominal sample.
type Pick = Box<dyn Fn(&Nominal, &Workspace) -> (f64, f64)>;

/// The exact derivatives agree with high-order finite differences of the lower derivative. With
/// the arms off P0 this checks the fixed point's θ̇0 and θ̈0 against its own θ0 over time: the
/// pointwise equations alone (tests/it/lagrangian.rs) do not tie them together.
#[test]
fn derivatives_match_finite_differences() {
    let offset = || with_attachments(PAPER, &[[0.0, 0.06]]);
    let dual_offset = with_attachments(DUAL, &[[0.08, 0.05], [-0.06, 0.03]]);
    for (vehicle, name) in [
        (paper(), "c"),
        (paper(), "b"),
        (dual(), ""),
        (offset(), "c"),
        (offset(), "b"),
        (dual_offset, ""),
    ] {
        // Off P0, the pitch's series in ε is asymptotic on short ramps (docs/flatness.md): the
        // offset cases ramp over compare's 3 s.
        let ramp = if vehicle.is_protocentric() { 1.5 } else { 3.0 };
        let plan = if name.is_empty() {
            let q = (0..6).map(|k| sine(0.1 * k as f64, 0.6)).collect();
            Plan::task_only(trajectory(sine(0.2, 0.4), sine(-1.0, 0.2), q, ramp))
        } else {
            task(&vehicle, name, Some(ramp))
        };
        let mut ws = Workspace::new(&vehicle);
        let n_links = vehicle.link_count();
        // (value, derivative) pairs picked from the nominal.
        let picks: Vec<(&str, Pick)> = {
            let mut p: Vec<(&str, Pick)> = vec![
                ("x0", Box::new(|n, _| (n.p0[0], n.dp0[0]))),
                ("dx0", Box::new(|n, _| (n.dp0[0], n.ddp0[0]))),
                ("dz0", Box::new(|n, _| (n.dp0[1], n.ddp0[1]))),
                ("theta0", Box::new(|n, _| (n.theta0, n.dtheta0))),
                ("dtheta0", Box::new(|n, _| (n.dtheta0, n.ddtheta0))),
            ];
            for k in 0..n_links {
                p.push((
                    "theta",
                    Box::new(move |_, w| (w.links[k].theta, w.links[k].dtheta)),
                ));
                p.push((
                    "dtheta",
                    Box::new(move |_, w| (w.links[k].dtheta, w.links[k].ddtheta)),
                ));
                p.push(("q", Box::new(move |_, w| (w.links[k].q, w.links[k].dq))));
            }
            p
        };
        for t in [0.7, 2.3, 4.1, 7.9] {
            for (label, pick) in &picks {
                let n = evaluate(&vehicle, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
                let exact = pick(&n, &ws).1;
                let mut f = |s: f64| {
                    let n =
                        evaluate(&vehicle, &plan, s, FeedForwardMode::Dynamic, &mut ws).unwrap();
                    pick(&n, &ws).0
                };
                let approx = fd(&mut f, t, 1e-3);
                // Off P0 the solved pitch agrees with its own derivatives to a few 1e-6 in the
                // ramps, where its series in ε is asymptotic (docs/flatness.md).
                let tolerance = if vehicle.is_protocentric() {
                    1e-7
                } else {
                    1e-5
                };
                assert!(
                    (exact - approx).abs() < tolerance * (1.0 + exact.abs()),
                    "{} {name} {label} at t = {t}: exact {exact}, finite difference {approx}",
                    vehicle.name
                );
            }
        }
    }
}

/// Jets of the flat outputs just before and just after `t` agree in value and derivatives 1–4.
fn assert_c4_at(plan: &Plan, t: f64, n_links: usize, what: &str) {
    let (mut a, mut b) = (FlatOutputs::new(n_links), FlatOutputs::new(n_links));
    let eps = 1e-7;
    plan.eval(t - eps, &mut a);
    plan.eval(t + eps, &mut b);
    let pairs = a.p.iter().zip(&b.p).chain(a.q.iter().zip(&b.q));
    for (ja, jb) in pairs {
        for k in 0..5 {
            // A derivative k continuous at t differs by at most |f^(k+1)| · 2 eps across it.
            let tol = 1e-4;
            assert!(
                (ja.d(k) - jb.d(k)).abs() < tol,
                "{what} at t = {t}: derivative {k} jumps from {} to {}",
                ja.d(k),
                jb.d(k)
            );
        }
    }
}

#[test]
fn envelope_is_c4_at_its_joins() {
    let env = Envelope {
        ramp: 2.0,
        duration: 3.0,
    };
    for t in [0.0, 2.0, 5.0, 7.0] {
        let (a, b) = (env.eval(t - 1e-9), env.eval(t + 1e-9));
        for k in 0..5 {
            assert!((a.d(k) - b.d(k)).abs() < 1e-6, "e^({k}) jumps at t = {t}");
        }
        // Derivatives 1–4 vanish at the joins themselves.
        for k in 1..5 {
            assert!(env.eval(t).d(k).abs() < 1e-12, "e^({k})({t}) ≠ 0");
        }
    }
    let pure = Envelope {
        ramp: 0.0,
        duration: 3.0,
    };
    assert_eq!(pure.eval(-1.0).v(), 1.0, "ramp = 0 is the pure sine");
}

#[test]
fn flight_plan_is_c4_at_every_segment_join() {
    for (vehicle, name) in [(paper(), "a"), (paper(), "b"), (paper(), "c")] {
        let traj = Trajectory::from_toml(preset(name), &vehicle).unwrap();
        let ground = Pose::rest(&vehicle, 0.0);
        let plan = Plan::flight(&vehicle, traj, &ground, &PlanParams::default()).unwrap();
        let kinds: Vec<_> = plan.segments().iter().map(|s| s.kind).collect();
        assert_eq!(
            kinds,
            [
                SegmentKind::Takeoff,
                SegmentKind::Unfold,
                SegmentKind::Task,
                SegmentKind::Hover,
                SegmentKind::Fold,
                SegmentKind::Land
            ]
        );
        for s in &plan.segments()[1..] {
            assert_c4_at(&plan, s.t0, vehicle.link_count(), s.kind.as_str());
        }
        // Starts and ends at the ground pose, at rest.
        let mut out = FlatOutputs::new(vehicle.link_count());
        for t in [0.0, plan.duration()] {
            plan.eval(t, &mut out);
            assert!((out.p[1].v() - vehicle.rest.z0).abs() < 1e-12);
            for k in 1..5 {
                assert!(out.p[1].d(k).abs() < 1e-12);
            }
            assert!((out.q[1].v() - vehicle.rest.q[0][1]).abs() < 1e-12);
        }
        // The whole flight, take-off and landing included, has a nominal and is feasible.
        let mut ws = Workspace::new(&vehicle);
        let report = sweep(
            &vehicle,
            &plan,
            FeedForwardMode::Dynamic,
            200.0,
            &mut ws,
            |_, _| {},
        )
        .unwrap();
        assert!(report.is_feasible(), "{name}: {report}");
    }
}

#[test]
fn plan_refuses_a_pure_sine() {
    let v = paper();
    let traj = Trajectory::from_toml(preset("c"), &v)
        .unwrap()
        .with_ramp(0.0)
        .unwrap();
    let err = Plan::flight(&v, traj, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap_err();
    assert_eq!(err, PlanError::TaskStartsMoving);
}

/// Each feed-forward mode matches its column of the CONVENTIONS §3 table.
#[test]
fn feed_forward_modes_match_the_table() {
    let v = paper();
    let m_s = v.total_mass();
    let plan = task(&v, "c", Some(0.0));
    let t = 0.5;
    let mut ws = Workspace::new(&v);
    let dynamic = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
    let dyn_links = ws.links.clone();
    let lift = dynamic.lift(&v);
    // Dynamic: eq. (16)–(17).
    assert_eq!(lift.r0_d, rotation_y(dynamic.theta0));
    assert_eq!(lift.omega0_d, dynamic.dtheta0 * nalgebra::Vector3::y());
    let f0 = -dynamic.u_t * (rotation_y(dynamic.theta0) * nalgebra::Vector3::z());
    assert!((lift.f0_d - f0).norm() < 1e-12);
    assert_eq!(lift.u_r_d.y, dynamic.u_r);
    for l in &dyn_links {
        assert_eq!(l.tau_ff, l.tau);
    }
    let (mut th, mut dth) = ([0.0; 2], [0.0; 2]);
    joint_references(&v, &dynamic, &dyn_links, (9.0, 9.0), &mut th, &mut dth);
    assert_eq!(th, [dyn_links[0].theta, dyn_links[1].theta]);
    assert_eq!(dth, [dyn_links[0].dtheta, dyn_links[1].dtheta]);

    // Static: gravity torques at q^d, i.e. the dynamic torques of a still arm at the same pose.
    let stat = evaluate(&v, &plan, t, FeedForwardMode::Static, &mut ws).unwrap();
    let stat_links = ws.links.clone();
    assert_eq!(stat.u_t_ff, m_s * GRAVITY);
    let still = Plan::task_only(trajectory(
        sine(stat.p0[0], 0.0),
        sine(stat.p0[1], 0.0),
        vec![sine(stat_links[0].q, 0.0), sine(stat_links[1].q, 0.0)],
        0.0,
    ));
    let hover = evaluate(&v, &still, 0.0, FeedForwardMode::Dynamic, &mut ws).unwrap();
    for (s, h) in stat_links.iter().zip(&ws.links) {
        assert!((s.tau_ff - h.tau).abs() < 1e-12);
    }
    assert!((stat.u_r_ff - hover.u_r).abs() < 1e-12);
    let lift = stat.lift(&v);
    assert_eq!(lift.r0_d, nalgebra::Matrix3::identity());
    assert_eq!(lift.omega0_d, nalgebra::Vector3::zeros());
    assert_eq!(lift.f0_d, -m_s * GRAVITY * nalgebra::Vector3::z());
    assert_eq!(lift.u_r_d.y, stat.u_r_ff);
    joint_references(&v, &stat, &stat_links, (9.0, 9.0), &mut th, &mut dth);
    assert_eq!(th, [stat_links[0].q, stat_links[1].q - stat_links[0].q]);
    assert_eq!(dth, [stat_links[0].dq, stat_links[1].dq - stat_links[0].dq]);
    // The state is still the dynamic nominal in every mode.
    assert_eq!(stat.theta0, dynamic.theta0);
    assert_eq!(stat_links[0].theta, dyn_links[0].theta);

    // Minimal: mass only, joint references from the measured pitch.
    let min = evaluate(&v, &plan, t, FeedForwardMode::Minimal, &mut ws).unwrap();
    assert_eq!((min.u_t_ff, min.u_r_ff), (m_s * GRAVITY, 0.0));
    assert!(ws.links.iter().all(|l| l.tau_ff == 0.0));
    let lift = min.lift(&v);
    assert_eq!(lift.f0_d, -m_s * GRAVITY * nalgebra::Vector3::z());
    assert_eq!(lift.u_r_d, nalgebra::Vector3::zeros());
    let measured = (0.05, -0.2);
    let links = ws.links.clone();
    joint_references(&v, &min, &links, measured, &mut th, &mut dth);
    assert_eq!(th[0], links[0].q - measured.0);
    assert_eq!(dth[0], links[0].dq - measured.1);
    assert_eq!(th[1], links[1].q - links[0].q);
    // The mode's thrusts produce the mode's wrench.
    let w = v.allocation().wrench_from_thrusts(&ws.thrusts);
    assert!((w[0] - m_s * GRAVITY).abs() < 1e-12 && w[2].abs() < 1e-12);
}

#[test]
fn end_effector_form_puts_the_tip_on_the_path() {
    let v = paper();
    let mut traj = Trajectory::from_toml(preset("c"), &v).unwrap();
    traj.form = Form::EndEffector;
    traj.z.offset = -0.6;
    let plan = Plan::task_only(traj.clone());
    let mut ws = Workspace::new(&v);
    let mut out = FlatOutputs::new(2);
    for t in [0.0, 3.4, 10.0, 20.2] {
        let n = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
        traj.eval(t, &mut out);
        let mut tip = n.p0;
        for (l, link) in ws.links.iter().zip(&v.arms[0].links) {
            let d = pam_station::vehicle::rotate_xz(l.q, link.d_bar());
            tip = [tip[0] + d[0], tip[1] + d[1]];
        }
        assert!((tip[0] - out.p[0].v()).abs() < 1e-12);
        assert!((tip[1] - out.p[1].v()).abs() < 1e-12);
    }
}

#[test]
fn free_fall_is_an_error_naming_the_time() {
    let v = paper();
    // z0 = −2 + A sin(ωt) with A ω² = g: p̈c = g e_z at ωt = 3π/2, t = 2.25 s.
    let traj = trajectory(
        sine(0.0, 0.0),
        sine(-3.0, GRAVITY / (OMEGA * OMEGA)),
        vec![sine(0.0, 0.0), sine(0.0, 0.0)],
        0.0,
    );
    let plan = Plan::task_only(traj);
    let mut ws = Workspace::new(&v);
    let err = sweep(
        &v,
        &plan,
        FeedForwardMode::Dynamic,
        1000.0,
        &mut ws,
        |n, _| {
            assert!(n.theta0.is_finite());
        },
    )
    .unwrap_err();
    let FlatnessError::FreeFall { t, .. } = err else {
        panic!("expected free fall, got {err}");
    };
    assert!((t - 2.25).abs() < 0.05, "free fall reported at {t}");
    assert!(err.to_string().contains("free fall at t = 2.2"), "{err}");
}

#[test]
fn infeasible_thrust_is_named_with_time_and_margin() {
    let v = paper();
    let mut traj = Trajectory::from_toml(preset("b"), &v).unwrap();
    traj.x.amplitude = 1.5;
    let plan = Plan::task_only(traj);
    let mut ws = Workspace::new(&v);
    let report = sweep(
        &v,
        &plan,
        FeedForwardMode::Dynamic,
        500.0,
        &mut ws,
        |_, _| {},
    )
    .unwrap();
    assert!(!report.is_feasible());
    let high: Vec<_> = report
        .violations()
        .filter(|c| c.limit == Limit::ThrustHigh)
        .collect();
    assert!(!high.is_empty(), "{report}");
    for c in &high {
        assert!(c.margin < 0.0);
        assert!(c.worst_value > v.rotors.thrust_max);
        assert!(c.first_violation_t.unwrap() <= c.worst_t);
        assert!(c.subject.starts_with("rotor "));
    }
    assert!(report.to_string().contains("InfeasibleThrustHigh rotor"));
    // Pitch beyond 35° too, at 1.5 m amplitude.
    assert!(
        report.violations().any(|c| c.limit == Limit::Pitch),
        "{report}"
    );
}

#[test]
fn joint_speed_is_checked_at_the_motors_through_the_belt() {
    let v = paper();
    let links = [
        LinkNominal {
            dtheta: 4.0,
            tau: 1.0,
            ..Default::default()
        },
        LinkNominal {
            dtheta: 3.0,
            tau: 0.4,
            ..Default::default()
        },
    ];
    let (mut vel, mut tq) = ([0.0; 2], [0.0; 2]);
    feasibility::motor_rates_and_torques(&v, &links, &mut vel, &mut tq);
    // CONVENTIONS §1: φ̇2 = θ̇1 + θ̇2, m2 = τ2, m1 = τ1 − τ2.
    assert_eq!(vel, [4.0, 7.0]);
    assert_eq!(tq, [0.6, 0.4]);
    // 7 rad/s exceeds the MX-28's 5.8 rad/s although each joint alone is below it.
    let mut f = Feasibility::new(&v);
    let n = Nominal {
        t: 1.0,
        mode: FeedForwardMode::Dynamic,
        p0: [0.0; 2],
        dp0: [0.0; 2],
        ddp0: [0.0; 2],
        theta0: 0.0,
        dtheta0: 0.0,
        ddtheta0: 0.0,
        u_t: 15.0,
        u_r: 0.0,
        u_t_ff: 15.0,
        u_r_ff: 0.0,
    };
    f.sample(&v, &n, &links, &[3.9; 4]);
    let r = f.report();
    let bad: Vec<_> = r
        .violations()
        .map(|c| (c.limit, c.subject.clone()))
        .collect();
    assert_eq!(bad, [(Limit::JointVelocity, "motor 1_2".to_string())]);
}

#[test]
fn presets_are_feasible_and_b_warns_about_headroom() {
    let v = paper();
    let mut ws = Workspace::new(&v);
    for name in ["a", "b", "c"] {
        let plan = task(&v, name, None);
        let r = sweep(
            &v,
            &plan,
            FeedForwardMode::Dynamic,
            100.0,
            &mut ws,
            |_, _| {},
        )
        .unwrap();
        assert!(r.is_feasible(), "{name}: {r}");
        assert_eq!(r.warnings().next().is_some(), name == "b", "{name}: {r}");
    }
}

#[test]
fn trajectory_must_match_the_vehicle() {
    let d = dual();
    let e = Trajectory::from_toml(preset("a"), &d).unwrap_err();
    assert_eq!(e.field, "arms");
    let v: Vehicle = paper();
    let text = preset("a").replace(
        "  { offset_deg = 0.0, amplitude_deg = 60.0 },   # q_1_2\n",
        "",
    );
    let e = Trajectory::from_toml(&text, &v).unwrap_err();
    assert_eq!(e.field, "arms[0].links");
    assert!(e.reason.contains("1 link outputs"), "{e}");
}

/// A trajectory written by `to_toml` (the GUI's Save) reads back to the same values, for both
/// vehicles, with phases and per-output rates that differ from the file's default.
#[test]
fn trajectory_file_round_trip() {
    let dual_wave = include_str!("../data/dual-wave.toml");
    for (v, text) in [(paper(), preset("c")), (dual(), dual_wave)] {
        let mut t = Trajectory::from_toml(text, &v).expect("preset parses");
        t.x.phase = 0.3;
        t.z.omega = 1.7;
        t.q[0].phase = -1.1;
        t.q[1].amplitude = 0.123456789;
        t.form = Form::EndEffector;
        let text = t.to_toml(&v);
        let back = Trajectory::from_toml(&text, &v).expect("written file parses");
        assert_eq!(back.name, t.name);
        assert_eq!(back.form, t.form);
        assert_eq!(back.envelope, t.envelope);
        for (a, b) in [(&back.x, &t.x), (&back.z, &t.z)]
            .into_iter()
            .chain(back.q.iter().zip(&t.q))
        {
            for (p, q) in [
                (a.offset, b.offset),
                (a.amplitude, b.amplitude),
                (a.omega, b.omega),
                (a.phase, b.phase),
            ] {
                assert!(
                    (p - q).abs() <= 1e-12 * (1.0 + q.abs()),
                    "{p} vs {q}\n{text}"
                );
            }
        }
    }
}

/// With the arm 6 cm below the CoM, the pitch's fixed point contracts by about
/// (m_arm/m_s)|a|ω²/g per pass (docs/flatness.md) and converges in a few passes; the offset moves
/// θ0 by a small amount of that order and the base torque by the arm's reaction moment.
#[test]
fn offset_pitch_contracts_as_predicted() {
    let v = with_attachments(PAPER, &[[0.0, 0.06]]);
    let p = paper();
    let m_arm: f64 = v.arms[0].links.iter().map(|l| l.mass + l.motor_mass).sum();
    let eps = m_arm / v.total_mass() * 0.06 * OMEGA * OMEGA / GRAVITY;
    assert!((eps - 0.0045).abs() < 5e-4, "ε = {eps}");
    for name in ["a", "b", "c"] {
        let plan = task(&v, name, Some(0.0));
        let (mut ws, mut wp) = (Workspace::new(&v), Workspace::new(&p));
        let (mut ratios, mut most_passes, mut shift) = (Vec::new(), 0, 0.0f64);
        for i in 0..300 {
            let t = i as f64 * 0.01;
            let n = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
            let np = evaluate(&p, &plan, t, FeedForwardMode::Dynamic, &mut wp).unwrap();
            if ws.pitch_solve.contraction > 0.0 {
                ratios.push(ws.pitch_solve.contraction);
            }
            most_passes = most_passes.max(ws.pitch_solve.iterations);
            shift = shift.max((n.theta0 - np.theta0).abs());
            assert_eq!(
                wp.pitch_solve.iterations, 0,
                "protocentric: explicit eq. (10)"
            );
        }
        // The median: where the first correction crosses zero, one ratio means little.
        ratios.sort_by(f64::total_cmp);
        let median = ratios[ratios.len() / 2];
        eprintln!(
            "({name}): contraction median {median:.4} (ε = {eps:.4}), largest {:.3}, {most_passes} passes, θ0 moved {shift:.2e} rad",
            ratios[ratios.len() - 1]
        );
        // ε is the fundamental's; θ0's n-th harmonic contracts by n² ε, and the arm's motion
        // gives θ0 harmonics up to about the 3rd (observed medians 0.045–0.06).
        let bound = 25.0;
        assert!(
            median < bound * eps,
            "({name}): contraction {median} against ε = {eps}"
        );
        assert!(most_passes <= 12, "({name}): {most_passes} passes");
        if name != "a" {
            assert!(shift > 1e-5 && shift < 0.05, "({name}): θ0 moved {shift}");
        }
    }
}

/// An offset too large for the motion makes the fixed point diverge: a clear error naming the
/// time, never a NaN or a panic.
#[test]
fn offset_too_large_for_the_motion_is_an_error() {
    // 2 m above the CoM: ε = (M/m_s) |a| ω²/g ≈ 1.3 at 6 rad/s.
    let v = with_attachments(PAPER, &[[0.0, -2.0]]);
    let mut traj = Trajectory::from_toml(preset("b"), &v).unwrap();
    traj.x.omega = 6.0;
    let plan = Plan::task_only(traj);
    let mut ws = Workspace::new(&v);
    let err = evaluate(&v, &plan, 1.0, FeedForwardMode::Dynamic, &mut ws).unwrap_err();
    let FlatnessError::NoContraction { t, ratio } = err else {
        panic!("expected no contraction, got {err}");
    };
    assert_eq!(t, 1.0);
    assert!(ratio > MAX_PITCH_CONTRACTION, "ratio {ratio}");
    assert!(
        err.to_string()
            .contains("does not converge at t = 1.0000 s"),
        "{err}"
    );
}

/// A pose set by hand (no high-order outputs) is a rest pose: the offset nominal then holds the
/// arm's weight with the reaction moment of an arm in front of P0.
#[test]
fn offset_hover_balances_the_arm_weight() {
    let v = with_attachments(PAPER, &[[0.05, 0.06]]);
    let mut ws = Workspace::new(&v);
    ws.flat.p = [Jet::constant(0.0), Jet::constant(-1.0)];
    for q in ws.flat.q.iter_mut() {
        *q = Jet::constant(0.0);
    }
    assert!(!ws.flat.high_is_current());
    let n = from_flat_outputs(&v, 0.0, FeedForwardMode::Dynamic, &mut ws).unwrap();
    let m_arm: f64 = v.arms[0].links.iter().map(|l| l.mass + l.motor_mass).sum();
    assert!(n.theta0.abs() < 1e-15 && n.dtheta0.abs() < 1e-15);
    assert!((n.u_t - v.total_mass() * GRAVITY).abs() < 1e-12);
    // The hanging arm pulls down at x = 5 cm: the base must push back with u_r = a_x m_arm g.
    assert!(
        (n.u_r - 0.05 * m_arm * GRAVITY).abs() < 1e-12,
        "u_r {}",
        n.u_r
    );
    let s = from_flat_outputs(&v, 0.0, FeedForwardMode::Static, &mut ws).unwrap();
    assert!(
        (s.u_r_ff - n.u_r).abs() < 1e-12,
        "static {} dynamic {}",
        s.u_r_ff,
        n.u_r
    );
}
