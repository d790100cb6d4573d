//! An independent check of dynamic consistency: the planar PAM's Lagrange equations
//! `M(q) q̈ + c(q, q̇) + g(q) = Q(u)`, built here from link Jacobians, must hold along the
//! dynamic nominal to 1e-9 of the input scale for protocentric vehicles, and to 1e-6 with the
//! arms attached off P0 (where θ0 is the nominal's fixed point, docs/flatness.md).
//!
//! Nothing here calls the flatness code's kinematics or its Newton–Euler pass: the generalized
//! coordinates are `[x0, z0, θ0, θ_1 … θ_n]` (relative joint angles), the bodies are the base, the
//! links and the motors (point masses at their joints), and the inputs enter through virtual work.
//! Each arm's chain starts at its attachment a, a vector of the base: p0 + R(θ0) a.

use crate::common::*;
use nalgebra::{DMatrix, DVector};
use pam_station::flatness::*;
use pam_station::vehicle::{Vehicle, GRAVITY};

/// R(φ) v and its derivative with respect to φ (CONVENTIONS §1: R = [[c, s], [−s, c]]).
fn rot(phi: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = phi.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}
fn drot(phi: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = phi.sin_cos();
    [-s * v[0] + c * v[1], -c * v[0] - s * v[1]]
}

/// A point `p = p0 + Σ_i R(φ_i) v_i` where φ_i is the absolute angle of body i (base = 0).
/// Returns its Jacobian (2 × dof) and the bias acceleration J̇ q̇ = −Σ R(φ_i) v_i φ̇_i².
struct Point {
    jac: DMatrix<f64>,
    bias: [f64; 2],
}

/// `chain`: (generalized coordinates whose sum is φ_i, vector v_i) for each term.
fn point(q: &DVector<f64>, dq: &DVector<f64>, chain: &[(Vec<usize>, [f64; 2])]) -> Point {
    let dof = q.len();
    let mut jac = DMatrix::zeros(2, dof);
    jac[(0, 0)] = 1.0;
    jac[(1, 1)] = 1.0;
    let mut bias = [0.0; 2];
    for (coords, v) in chain {
        let phi: f64 = coords.iter().map(|&i| q[i]).sum();
        let dphi: f64 = coords.iter().map(|&i| dq[i]).sum();
        let d = drot(phi, *v);
        for &i in coords {
            jac[(0, i)] += d[0];
            jac[(1, i)] += d[1];
        }
        let r = rot(phi, *v);
        bias[0] -= r[0] * dphi * dphi;
        bias[1] -= r[1] * dphi * dphi;
    }
    Point { jac, bias }
}

/// Residual `M q̈ + c + g − Q` of the Lagrange equations for one nominal sample.
fn residual(v: &Vehicle, n: &Nominal, links: &[LinkNominal]) -> DVector<f64> {
    let nl = v.link_count();
    let dof = 3 + nl;
    let mut q = DVector::zeros(dof);
    let mut dq = DVector::zeros(dof);
    let mut ddq = DVector::zeros(dof);
    (q[0], q[1], q[2]) = (n.p0[0], n.p0[1], n.theta0);
    (dq[0], dq[1], dq[2]) = (n.dp0[0], n.dp0[1], n.dtheta0);
    (ddq[0], ddq[1], ddq[2]) = (n.ddp0[0], n.ddp0[1], n.ddtheta0);
    for (k, l) in links.iter().enumerate() {
        (q[3 + k], dq[3 + k], ddq[3 + k]) = (l.theta, l.dtheta, l.ddtheta);
    }

    let mut lhs = DVector::zeros(dof);
    let mut add_mass = |m: f64, p: &Point| {
        // Jᵀ m (J q̈ + J̇ q̇ − g e_z)
        let a = &p.jac * &ddq;
        let f = [m * (a[0] + p.bias[0]), m * (a[1] + p.bias[1] - GRAVITY)];
        lhs += p.jac.transpose() * DVector::from_row_slice(&f);
    };
    let add_inertia = |lhs: &mut DVector<f64>, j: f64, coords: &[usize]| {
        let ddphi: f64 = coords.iter().map(|&i| ddq[i]).sum();
        for &i in coords {
            lhs[i] += j * ddphi;
        }
    };

    // The base.
    add_mass(v.base.mass, &point(&q, &dq, &[]));
    let mut inertia_terms = vec![(v.j0(), vec![2usize])];
    // The arms.
    let mut k = 0;
    for arm in &v.arms {
        // The first joint rides on the base at R(θ0) a.
        let mut chain: Vec<(Vec<usize>, [f64; 2])> = vec![(vec![2usize], arm.attachment)];
        let mut coords = vec![2usize];
        for link in &arm.links {
            coords.push(3 + k);
            // The motor at this joint rides on the previous body: a point mass at the joint.
            add_mass(link.motor_mass, &point(&q, &dq, &chain));
            let mut to_com = chain.clone();
            to_com.push((coords.clone(), link.d));
            add_mass(link.mass, &point(&q, &dq, &to_com));
            inertia_terms.push((link.inertia, coords.clone()));
            chain.push((
                coords.clone(),
                [link.d[0] + link.d_tilde[0], link.d[1] + link.d_tilde[1]],
            ));
            k += 1;
        }
    }
    for (j, coords) in &inertia_terms {
        add_inertia(&mut lhs, *j, coords);
    }

    // Generalized forces by virtual work: the thrust f0 = −u_t (sin θ0, cos θ0) at
    // P_G = p0 + R(θ0) d_G, the base torque u_r on θ0, each τ_k on its θ_k.
    let mut gen = DVector::zeros(dof);
    let pg = point(&q, &dq, &[(vec![2], [v.base.d_g.x, v.base.d_g.z])]);
    let f0 = [-n.u_t * n.theta0.sin(), -n.u_t * n.theta0.cos()];
    gen += pg.jac.transpose() * DVector::from_row_slice(&f0);
    gen[2] += n.u_r;
    for (k, l) in links.iter().enumerate() {
        gen[3 + k] += l.tau;
    }
    lhs - gen
}

fn check(v: &Vehicle, plan: &Plan, what: &str) {
    check_to(v, plan, what, 1e-9);
}

/// The worst residual over the input scale along `plan`, sampled every 10 ms, must stay below
/// `tolerance`.
fn check_to(v: &Vehicle, plan: &Plan, what: &str, tolerance: f64) -> f64 {
    let mut ws = Workspace::new(v);
    let mut worst: f64 = 0.0;
    let mut scale: f64 = 0.0;
    let mut t = 0.0;
    while t <= plan.duration() {
        let n = evaluate(v, plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
        let r = residual(v, &n, &ws.links);
        scale = ws
            .links
            .iter()
            .map(|l| l.tau.abs())
            .fold(scale.max(n.u_t).max(n.u_r.abs()), f64::max);
        worst = worst.max(r.amax());
        t += 0.01;
    }
    assert!(
        worst < tolerance * scale,
        "{what}: Euler–Lagrange residual {worst:e} over input scale {scale}"
    );
    worst / scale
}

/// The realistic testbed's geometry (CONVENTIONS §2): the arm 6 cm below the CoM.
#[test]
fn offset_arm_nominal_satisfies_lagrange_equations() {
    let v = with_attachments(PAPER, &[[0.0, 0.06]]);
    for name in ["a", "b", "c"] {
        for ramp in [0.0, 3.0] {
            let r = check_to(&v, &task(&v, name, Some(ramp)), name, 1e-6);
            eprintln!("({name}) ramp {ramp}: residual {r:.1e} of the input scale");
        }
    }
    // Off both axes, and with the centre of actuation off P0 too.
    let text = PAPER.replace("d_g = [0.0, 0.0, 0.0]", "d_g = [0.02, 0.0, -0.03]");
    let v = with_attachments(&text, &[[0.04, 0.05]]);
    check_to(&v, &task(&v, "c", Some(3.0)), "c, a = (4, 5) cm, d_G", 1e-6);
}

/// Several arms and links, motor masses at the joints, each arm at its own attachment.
#[test]
fn offset_dual_arm_nominal_satisfies_lagrange_equations() {
    let v = with_attachments(DUAL, &[[0.08, 0.05], [-0.06, 0.03]]);
    let s = |offset: f64, amplitude: f64, omega: f64, phase: f64| Sinusoid {
        offset,
        amplitude,
        omega,
        phase,
    };
    for ramp in [0.0, 3.0] {
        let traj = Trajectory {
            name: "dual".into(),
            form: Form::Base,
            envelope: Envelope {
                ramp,
                duration: 4.0,
            },
            x: s(0.1, 0.4, 2.0, 0.3),
            z: s(-1.0, 0.2, 1.3, 0.0),
            q: (0..6)
                .map(|k| {
                    s(
                        0.2 * k as f64 - 0.5,
                        0.5,
                        1.5 + 0.2 * k as f64,
                        0.4 * k as f64,
                    )
                })
                .collect(),
        };
        let r = check_to(
            &v,
            &Plan::task_only(traj),
            &format!("dual with offsets, ramp {ramp}"),
            1e-6,
        );
        eprintln!("dual, ramp {ramp}: residual {r:.1e} of the input scale");
    }
}

/// A whole flight with the offset, take-off to landing, with compare's 3 s ramps (the plan's
/// transitions are at least 1 s).
#[test]
fn offset_flight_plan_satisfies_lagrange_equations() {
    let v = with_attachments(PAPER, &[[0.0, 0.06]]);
    let traj = Trajectory::from_toml(preset("c"), &v)
        .unwrap()
        .with_ramp(3.0)
        .and_then(|t| t.with_duration(3.0))
        .unwrap();
    let plan = Plan::flight(&v, traj, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap();
    let r = check_to(&v, &plan, "offset flight", 1e-6);
    eprintln!("flight: residual {r:.1e} of the input scale");
}

/// The check has teeth for the offset: the protocentric nominal (the offset ignored, as before
/// issue 17) leaves a residual far above the tolerance on the offset vehicle.
#[test]
fn residual_detects_an_ignored_offset() {
    let protocentric = paper();
    let offset = with_attachments(PAPER, &[[0.0, 0.06]]);
    let plan = task(&protocentric, "b", Some(0.0));
    let mut ws = Workspace::new(&protocentric);
    let n = evaluate(&protocentric, &plan, 0.7, FeedForwardMode::Dynamic, &mut ws).unwrap();
    let ignored = residual(&offset, &n, &ws.links).amax();
    let mut ws = Workspace::new(&offset);
    let n = evaluate(&offset, &plan, 0.7, FeedForwardMode::Dynamic, &mut ws).unwrap();
    let solved = residual(&offset, &n, &ws.links).amax();
    assert!(ignored > 1e-3, "ignored offset: residual {ignored:e}");
    assert!(solved < 1e-5, "solved offset: residual {solved:e}");
}

#[test]
fn paper_vehicle_nominal_satisfies_lagrange_equations() {
    let v = paper();
    for name in ["a", "b", "c"] {
        check(&v, &task(&v, name, Some(0.0)), name);
        check(&v, &task(&v, name, Some(2.0)), name);
    }
}

#[test]
fn dual_arm_vehicle_nominal_satisfies_lagrange_equations() {
    let v = dual();
    let s = |offset: f64, amplitude: f64, omega: f64, phase: f64| Sinusoid {
        offset,
        amplitude,
        omega,
        phase,
    };
    for ramp in [0.0, 1.5] {
        let traj = Trajectory {
            name: "dual".into(),
            form: Form::Base,
            envelope: Envelope {
                ramp,
                duration: 4.0,
            },
            x: s(0.1, 0.4, 2.0, 0.3),
            z: s(-1.0, 0.2, 1.3, 0.0),
            q: (0..6)
                .map(|k| {
                    s(
                        0.2 * k as f64 - 0.5,
                        0.5,
                        1.5 + 0.2 * k as f64,
                        0.4 * k as f64,
                    )
                })
                .collect(),
        };
        check(&v, &Plan::task_only(traj), &format!("dual, ramp {ramp}"));
    }
}

/// With the centre of actuation off P0, eq. (15)'s −d_Gx u_t term is exercised too.
#[test]
fn offset_centre_of_actuation_satisfies_lagrange_equations() {
    let text = PAPER.replace("d_g = [0.0, 0.0, 0.0]", "d_g = [0.02, 0.0, -0.03]");
    let v = Vehicle::from_toml(&text).unwrap();
    assert_eq!(v.base.d_g.x, 0.02);
    check(&v, &task(&v, "c", Some(0.0)), "c with d_G");
    check(&v, &task(&v, "b", Some(1.0)), "b with d_G");
}

/// Dynamic consistency holds over a whole flight plan, take-off to landing, in both forms.
#[test]
fn flight_plan_satisfies_lagrange_equations() {
    let v = paper();
    for form in [Form::Base, Form::EndEffector] {
        let mut traj = Trajectory::from_toml(preset("c"), &v)
            .unwrap()
            .with_duration(3.0)
            .unwrap();
        traj.form = form;
        if form == Form::EndEffector {
            traj.z.offset = -0.6;
        }
        let plan = Plan::flight(&v, traj, &Pose::rest(&v, 0.0), &PlanParams::default()).unwrap();
        check(&v, &plan, &format!("flight, {form:?}"));
    }
}

/// The check has teeth: a 1e-6 N m error in one torque, or the static torques in place of the
/// dynamic ones, shows up far above the tolerance.
#[test]
fn residual_detects_wrong_inputs() {
    let v = paper();
    let plan = task(&v, "c", Some(0.0));
    let mut ws = Workspace::new(&v);
    let n = evaluate(&v, &plan, 0.5, FeedForwardMode::Dynamic, &mut ws).unwrap();
    let mut links = ws.links.clone();
    assert!(residual(&v, &n, &links).amax() < 1e-12);
    links[1].tau += 1e-6;
    assert!(residual(&v, &n, &links).amax() > 5e-7);
    let _ = evaluate(&v, &plan, 0.5, FeedForwardMode::Static, &mut ws).unwrap();
    let mut links = ws.links.clone();
    for l in &mut links {
        l.tau = l.tau_ff;
    }
    assert!(residual(&v, &n, &links).amax() > 1e-3);
}
