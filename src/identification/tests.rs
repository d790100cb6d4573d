use super::*;
use crate::sim::Rng;

fn paper() -> Vehicle {
    Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap()
}

/// The paper vehicle as the realistic model might build it: masses off by a few per cent, the
/// first joint 6 cm below P0.
fn perturbed(v: &Vehicle) -> Vehicle {
    let mut t = v.clone();
    t.base.mass *= 1.03;
    t.arms[0].links[0].mass *= 0.96;
    t.arms[0].links[1].mass *= 1.045;
    t.arms[0].attachment = [0.0, 0.06];
    t
}

/// A smooth excitation: sums of two sines per output [m] or [rad], with their derivatives.
#[derive(Clone, Copy)]
struct Wave([(f64, f64, f64); 2], f64);

impl Wave {
    fn jet(&self, t: f64) -> [f64; 3] {
        let mut out = [self.1, 0.0, 0.0];
        for (a, w, p) in self.0 {
            let (s, c) = (w * t + p).sin_cos();
            out[0] += a * s;
            out[1] += a * w * c;
            out[2] -= a * w * w * s;
        }
        out
    }
}

fn waves() -> (Wave, Wave, Wave, Wave, Wave) {
    (
        Wave([(0.12, 2.1, 0.0), (0.03, 5.3, 1.0)], 0.0), // x0
        Wave([(0.05, 1.7, 0.4), (0.01, 4.1, 0.0)], -1.0), // z0
        Wave([(0.15, 1.3, 0.2), (0.05, 3.7, 0.9)], 0.0), // θ0
        Wave([(0.8, 2.9, 0.0), (0.2, 1.1, 0.5)], 0.1),   // q1
        Wave([(1.0, 4.4, 1.3), (0.3, 0.7, 0.0)], -0.2),  // q2
    )
}

#[test]
fn the_regressor_is_the_second_derivative_of_the_first_moment_map() {
    let v = paper();
    let (x, z, th, q1, q2) = waves();
    let p = parameter_count(&v);
    let phi_at = |t: f64| {
        let mut out = vec![[0.0; 2]; p];
        first_moment_map(
            &v,
            [x.jet(t)[0], z.jet(t)[0]],
            th.jet(t)[0],
            &[q1.jet(t)[0], q2.jet(t)[0]],
            &mut out,
        );
        out
    };
    let h = 1e-4;
    for t in [0.3, 1.7, 4.2] {
        let mut y = vec![[0.0; 2]; p];
        regressor(
            &v,
            [x.jet(t)[2], z.jet(t)[2]],
            th.jet(t),
            &[q1.jet(t), q2.jet(t)],
            &mut y,
        );
        let (a, b, c) = (phi_at(t - h), phi_at(t), phi_at(t + h));
        for j in 0..p {
            for r in 0..2 {
                let fd = (a[j][r] - 2.0 * b[j][r] + c[j][r]) / (h * h);
                let expect = fd - if j == 0 && r == 1 { GRAVITY } else { 0.0 };
                assert!(
                    (y[j][r] - expect).abs() < 1e-5,
                    "column {j} row {r} at t = {t}: {} vs {expect}",
                    y[j][r]
                );
            }
        }
    }
}

#[test]
fn the_first_moment_map_is_the_vehicle_s_centre_of_mass() {
    // m_s p_c from the map and the nominal π against the sum over bodies of eq. (11)–(13).
    let v = perturbed(&paper());
    let pi = nominal_parameters(&v);
    let (p0, th0, q) = ([0.3, -1.2], 0.2, [0.5, -0.7]);
    let mut cols = vec![[0.0; 2]; pi.len()];
    first_moment_map(&v, p0, th0, &q, &mut cols);
    let mut mp = [0.0; 2];
    for (c, p) in cols.iter().zip(&pi) {
        mp[0] += c[0] * p;
        mp[1] += c[1] * p;
    }
    let arm = &v.arms[0];
    let a = rotate_xz(th0, arm.attachment);
    let j1 = [p0[0] + a[0], p0[1] + a[1]];
    let c1 = rotate_xz(q[0], arm.links[0].d);
    let e1 = rotate_xz(q[0], arm.links[0].d_bar());
    let c2 = rotate_xz(q[1], arm.links[1].d);
    let (m0, m1, m2) = (v.base.mass, arm.links[0].mass, arm.links[1].mass);
    for r in 0..2 {
        let expect = m0 * p0[r] + m1 * (j1[r] + c1[r]) + m2 * (j1[r] + e1[r] + c2[r]);
        assert!((mp[r] - expect).abs() < 1e-14, "{r}: {} vs {expect}", mp[r]);
    }
}

#[test]
fn exact_recovery_from_noise_free_analytic_data() {
    let v = paper();
    let truth = perturbed(&v);
    let pi = nominal_parameters(&truth);
    let (x, z, th, q1, q2) = waves();
    let p = pi.len();
    let n = 400;
    let mut a = DMatrix::zeros(2 * n, p);
    let mut b = DVector::zeros(2 * n);
    let mut y = vec![[0.0; 2]; p];
    for k in 0..n {
        let t = k as f64 * 0.05;
        regressor(
            &v,
            [x.jet(t)[2], z.jet(t)[2]],
            th.jet(t),
            &[q1.jet(t), q2.jet(t)],
            &mut y,
        );
        for j in 0..p {
            a[(2 * k, j)] = y[j][0];
            a[(2 * k + 1, j)] = y[j][1];
            b[2 * k] += y[j][0] * pi[j];
            b[2 * k + 1] += y[j][1] * pi[j];
        }
    }
    let est = solve(
        &LinearSystem {
            a,
            b,
            noise_var: Vec::new(),
        },
        10,
    )
    .unwrap();
    for (j, (e, t)) in est.pi.iter().zip(&pi).enumerate() {
        let scale = t.abs().max(1e-3);
        assert!(
            (e - t).abs() < 1e-9 * scale,
            "π[{j}]: {e} vs {t} (relative {:.1e})",
            (e - t).abs() / scale
        );
    }
    assert!(est.condition_number.is_finite() && est.condition_number > 1.0);
    let props = mass_properties(&v, &est, &Acceptance::default());
    assert!(props.all_identified(), "{:?}", props.not_identified());
    let m = props.total_mass.value[0];
    assert!((m - truth.total_mass()).abs() < 1e-9 * m);
    let off = props.arms[0].attachment.value;
    assert!(
        off[0].abs() < 1e-10 && (off[1] - 0.06).abs() < 1e-10,
        "{off:?}"
    );
    for (l, tl) in props.arms[0].links.iter().zip(&truth.arms[0].links) {
        let md = [tl.mass * tl.d[0], tl.mass * tl.d[1]];
        let got = l.first_moment.value;
        assert!((got[0] - md[0]).abs() < 1e-10 && (got[1] - md[1]).abs() < 1e-10);
        assert!((l.mass.value[0] - tl.mass).abs() < 1e-9);
    }
}

/// Samples a flight at `rate` whose CoM follows `x`, `z` and whose links follow `q1`, `q2`, with
/// the pitch and thrust the truth's force equation implies (eq. 9–10) and P0 from eq. (11):
/// consistent data without any derivative taken.
fn synthetic_flight(truth: &Vehicle, seconds: f64, rate: f64, noise: Option<u64>) -> FlightData {
    let (x, z, _, q1, q2) = waves();
    let pi = nominal_parameters(truth);
    let m = pi[0];
    let n = (seconds * rate) as usize;
    let mut d = FlightData {
        dt: 1.0 / rate,
        theta: vec![Vec::new(), Vec::new()],
        ..Default::default()
    };
    let mut rng = noise.map(Rng::new);
    let mut cols = vec![[0.0; 2]; pi.len()];
    for k in 0..n {
        let t = k as f64 / rate;
        let (pc, ac) = ([x.jet(t)[0], z.jet(t)[0]], [x.jet(t)[2], z.jet(t)[2]]);
        // f = m (p̈_c − g e_z) = −u_t (sin θ0, cos θ0).
        let f = [m * ac[0], m * (ac[1] - GRAVITY)];
        let theta0 = (-f[0]).atan2(-f[1]);
        let u_t = (f[0] * f[0] + f[1] * f[1]).sqrt();
        let q = [q1.jet(t)[0], q2.jet(t)[0]];
        // m p0 = m p_c − (Φ π without the M column).
        first_moment_map(truth, [0.0, 0.0], theta0, &q, &mut cols);
        let mut p0 = [m * pc[0], m * pc[1]];
        for (c, p) in cols.iter().zip(&pi).skip(1) {
            p0[0] -= c[0] * p;
            p0[1] -= c[1] * p;
        }
        let mut th = [0.0; 2];
        truth.relative_from_absolute(theta0, &q, &mut th);
        let (mut nx, mut nz, mut nt) = (0.0, 0.0, 0.0);
        if let Some(r) = rng.as_mut() {
            nx = 1e-3 * r.gauss();
            nz = 1e-3 * r.gauss();
            nt = 0.3_f64.to_radians() * r.gauss();
        }
        d.x0.push(p0[0] / m + nx);
        d.z0.push(p0[1] / m + nz);
        d.theta0.push(theta0 + nt);
        d.theta[0].push(th[0] - nt);
        d.theta[1].push(th[1]);
        d.u_t.push(u_t);
    }
    d
}

#[test]
fn the_filtered_pipeline_recovers_the_parameters_from_sampled_noise_free_data() {
    let v = paper();
    let truth = perturbed(&v);
    let data = synthetic_flight(&truth, 20.0, 500.0, None);
    let id = identify(&v, &data, &Options::default()).unwrap();
    let pi = nominal_parameters(&truth);
    for (j, (e, t)) in id.estimate.pi.iter().zip(&pi).enumerate() {
        let scale = t.abs().max(1e-2);
        assert!(
            (e - t).abs() < 2e-5 * scale,
            "π[{j}]: {e} vs {t} (relative {:.1e})",
            (e - t).abs() / scale
        );
    }
    assert!(id.properties.all_identified());
}

#[test]
fn noisy_data_give_estimates_within_a_few_sigma() {
    let v = paper();
    let truth = perturbed(&v);
    let data = synthetic_flight(&truth, 25.0, 500.0, Some(7));
    let id = identify(&v, &data, &Options::default()).unwrap();
    let p = &id.properties;
    let m = p.total_mass.value[0];
    assert!(
        (m - truth.total_mass()).abs() < 4.0 * p.total_mass.std[0] + 1e-9,
        "{m} ± {}",
        p.total_mass.std[0]
    );
    let a = &p.arms[0].attachment;
    assert!(
        (a.value[1] - 0.06).abs() < 4.0 * a.std[1] && a.std[1] < 5e-3,
        "{a:?}"
    );
    for (l, tl) in p.arms[0].links.iter().zip(&truth.arms[0].links) {
        let md = tl.mass * tl.d[1];
        let q = &l.first_moment;
        assert!((q.value[1] - md).abs() < 4.0 * q.std[1], "{q:?} vs {md}");
    }
}

#[test]
fn a_pure_hover_identifies_the_mass_and_reports_the_rest_as_not_excited() {
    let v = paper();
    let m = perturbed(&v).total_mass();
    for noise in [None, Some(3)] {
        // At rest 1 m up, the arm hanging, the thrust holding the weight; the measurements
        // with or without their noise.
        let n = 6000;
        let mut rng = noise.map(Rng::new);
        let mut g = || rng.as_mut().map_or(0.0, |r| r.gauss());
        let mut data = FlightData {
            dt: 0.002,
            theta: vec![Vec::new(), Vec::new()],
            ..Default::default()
        };
        for _ in 0..n {
            let nt = 0.3_f64.to_radians() * g();
            data.x0.push(1e-3 * g());
            data.z0.push(-1.0 + 1e-3 * g());
            data.theta0.push(nt);
            data.theta[0].push(-nt);
            data.theta[1].push(0.0);
            data.u_t.push(m * GRAVITY);
        }
        let id = identify(&v, &data, &Options::default()).unwrap();
        let props = &id.properties;
        assert!(
            props.total_mass.status.is_identified()
                && (props.total_mass.value[0] - m).abs() < 1e-3 * m,
            "{noise:?}: {:?}",
            props.total_mass
        );
        let missing = props.not_identified();
        assert!(
            missing
                .iter()
                .any(|s| s.starts_with("arm 1 attachment offset"))
                && missing
                    .iter()
                    .any(|s| s.starts_with("link 1_1 first moment"))
                && missing
                    .iter()
                    .any(|s| s.starts_with("link 1_2 first moment")),
            "{noise:?}: {missing:?}"
        );
        // A report, not garbage: an unexcited quantity carries a σ beyond its acceptance.
        let l = &props.arms[0].links[1].first_moment;
        assert!(!(l.std[1] < 1e-3 * 0.123 * 0.125), "{noise:?}: {l:?}");
    }
}

#[test]
fn too_short_or_non_finite_data_are_refused() {
    let v = paper();
    let data = synthetic_flight(&v, 3.0, 500.0, None);
    assert!(matches!(
        identify(&v, &data, &Options::default()),
        Err(IdentError::TooShort { .. })
    ));
    let mut data = synthetic_flight(&v, 10.0, 500.0, None);
    data.theta[1][17] = f64::NAN;
    let e = identify(&v, &data, &Options::default()).unwrap_err();
    assert_eq!(
        e,
        IdentError::NotFinite {
            series: "theta[1]".into(),
            index: 17
        }
    );
}

#[test]
fn the_latency_search_finds_the_state_s_delay() {
    let v = paper();
    let truth = perturbed(&v);
    let mut data = synthetic_flight(&truth, 15.0, 500.0, None);
    // Delay the state by 6 ms (3 ticks) against the thrust.
    let delay = 3;
    for s in [&mut data.x0, &mut data.z0, &mut data.theta0]
        .into_iter()
        .chain(data.theta.iter_mut())
    {
        let first = s[0];
        s.rotate_right(delay);
        s[..delay].fill(first);
    }
    let cands: Vec<f64> = (0..=10).map(|i| i as f64 * 0.002).collect();
    let id = identify_latency_search(&v, &data, &Options::default(), &cands).unwrap();
    assert!((id.latency - 0.006).abs() < 1e-9, "{}", id.latency);
}

#[test]
fn the_rotor_lag_is_solved_exactly_over_each_hold() {
    let v = paper();
    let model = RotorModel::of(&v, 0.02);
    let dt = 0.002;
    let cmd = vec![0.0, 400.0, 400.0, 400.0, 400.0, 400.0];
    let u = rotor_thrust(&model, dt, &[&cmd]);
    for (k, u) in u.iter().enumerate() {
        // The 400 rad/s step starts at tick 1.
        let t = (k as f64 - 1.0).max(0.0) * dt;
        let w = 400.0 * (1.0 - (-t / 0.02).exp());
        assert!((u - v.rotors.k_f * w * w).abs() < 1e-12, "{k}: {u}");
    }
}
