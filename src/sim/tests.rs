use super::*;
use crate::vehicle::Vehicle;

const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
const DUAL: &str = include_str!("../../assets/vehicles/dual-3dof.toml");

fn vehicle(text: &str) -> Vehicle {
    Vehicle::from_toml(text).expect("vehicle")
}

fn sim(text: &str, model: ModelKind, gravity: f64) -> (Vehicle, Sim) {
    let v = vehicle(text);
    let s = Sim::new(
        &v,
        SimConfig {
            model,
            gravity,
            ..SimConfig::default()
        },
    );
    (v, s)
}

/// Puts the vehicle in the air at `z`, with some motion everywhere.
fn tumble(s: &mut Sim, n: usize, z: f64) {
    let theta: Vec<f64> = (0..n).map(|k| 0.3 - 0.2 * k as f64).collect();
    let dtheta: Vec<f64> = (0..n).map(|k| 0.8 - 0.5 * k as f64).collect();
    s.set_state(
        Vector3::new(0.1, -0.2, z),
        Vector3::new(0.3, -0.1, 0.2),
        UnitQuaternion::from_euler_angles(0.2, -0.1, 0.4),
        Vector3::new(0.5, -0.3, 0.7),
        &theta,
        &dtheta,
    );
}

/// At rest at altitude `z` [m], level, with the joints at `theta`.
fn hang(s: &mut Sim, z: f64, theta: &[f64]) {
    let zeros = vec![0.0; theta.len()];
    s.set_state(
        Vector3::new(0.0, 0.0, z),
        Vector3::zeros(),
        UnitQuaternion::identity(),
        Vector3::zeros(),
        theta,
        &zeros,
    );
}

fn passive(v: &Vehicle) -> Commands {
    let mut c = Commands::idle(v);
    c.joints = JointInput::JointTorques;
    c
}

#[test]
fn rnea_inverts_forward_dynamics() {
    for (text, model) in [
        (PAPER, ModelKind::Ideal),
        (PAPER, ModelKind::Realistic),
        (DUAL, ModelKind::Ideal),
    ] {
        let (v, mut s) = sim(text, model, GRAVITY);
        let n = v.link_count();
        tumble(&mut s, n, -2.0);
        let x = s.x.clone();
        s.plant.kinematics(&x, &s.layout);
        let mb = s.plant.mb.clone();
        let sc = &mut s.plant.scratch;
        let g = Vector3::new(0.3, -0.2, 9.7);
        let tau: Vec<f64> = (0..n).map(|k| 0.4 * (k as f64 + 1.0) - 1.0).collect();
        // External forces on every body, e.g. contacts and rotors.
        let f_ext: Vec<Force> = (0..mb.bodies.len())
            .map(|i| Force {
                n: Vector3::new(0.1 * i as f64, -0.2, 0.05),
                f: Vector3::new(1.0, 0.5 * i as f64, -3.0),
            })
            .collect();
        let mut ddq = vec![0.0; mb.dofs()];
        assert!(mb.forward(sc, &g, &tau, &f_ext, &vec![false; n], &mut ddq));
        let mut back = vec![0.0; mb.dofs()];
        let a = Motion::new(
            Vector3::new(ddq[0], ddq[1], ddq[2]),
            Vector3::new(ddq[3], ddq[4], ddq[5]),
        );
        mb.rnea(sc, &g, &a, &ddq[6..], &f_ext, &mut back);
        for k in 0..6 {
            assert!(back[k].abs() < 1e-10, "{model}: base residual {}", back[k]);
        }
        for k in 0..n {
            assert!((back[6 + k] - tau[k]).abs() < 1e-10, "{model}: joint {k}");
        }
        // The mass matrix is symmetric and its quadratic form is the kinetic energy.
        mb.crba(sc);
        let d = mb.dofs();
        let mut qd = vec![0.0; d];
        qd[..3].copy_from_slice(&x[Layout::W..Layout::W + 3]);
        qd[3..6].copy_from_slice(&x[Layout::V..Layout::V + 3]);
        qd[6..].copy_from_slice(&x[13 + n..13 + 2 * n]);
        let mut e = 0.0;
        for r in 0..d {
            for c in 0..d {
                assert!((sc.mass[r * d + c] - sc.mass[c * d + r]).abs() < 1e-12);
                e += 0.5 * qd[r] * sc.mass[r * d + c] * qd[c];
            }
        }
        let (kin, _) = mb.energy(&sc.kin, 0.0);
        assert!((e - kin).abs() < 1e-12 * kin.max(1.0), "{e} vs {kin}");
    }
}

#[test]
fn energy_and_momentum_are_conserved_without_gravity() {
    for text in [PAPER, DUAL] {
        let (v, mut s) = sim(text, ModelKind::Ideal, 0.0);
        tumble(&mut s, v.link_count(), -5.0);
        s.set_commands(&passive(&v));
        let (k0, _, l0, a0) = s.energy_and_momentum();
        s.run_until(10.0);
        let (k1, _, l1, a1) = s.energy_and_momentum();
        assert!((k1 - k0).abs() < 1e-9 * k0, "energy {k0} → {k1}");
        assert!((l1 - l0).norm() < 1e-9 * l0.norm(), "linear momentum");
        assert!((a1 - a0).norm() < 1e-9 * a0.norm(), "angular momentum");
    }
}

#[test]
fn energy_drift_with_gravity_is_below_a_millionth() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    tumble(&mut s, 2, -200.0);
    s.set_commands(&passive(&v));
    let (k0, p0, _, _) = s.energy_and_momentum();
    let mut worst: f64 = 0.0;
    let mut k_max = k0;
    for i in 1..=50 {
        s.run_until(0.1 * i as f64);
        let (k, p, _, _) = s.energy_and_momentum();
        k_max = k_max.max(k);
        worst = worst.max(((k + p) - (k0 + p0)).abs());
    }
    // Relative to the largest kinetic energy reached (the fall makes it grow to ~190 J).
    assert!(worst < 1e-6 * k_max, "drift {worst} J of {k_max} J");
}

#[test]
fn free_fall_accelerates_at_g_and_leaves_the_arm_alone() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    let th = [0.4, -0.7];
    s.set_state(
        Vector3::new(0.0, 0.0, -50.0),
        Vector3::zeros(),
        UnitQuaternion::identity(),
        Vector3::zeros(),
        &th,
        &[0.0, 0.0],
    );
    s.set_commands(&passive(&v));
    s.run_until(1.0);
    let t = s.truth();
    assert!(
        (t.p0_in_world.z - (-50.0 + 0.5 * GRAVITY)).abs() < 1e-9,
        "{}",
        t.p0_in_world.z
    );
    assert!((t.v0_in_world.z - GRAVITY).abs() < 1e-9);
    assert!(t.world_from_body.angle() < 1e-12);
    assert!((t.theta[0] - th[0]).abs() < 1e-12 && (t.theta[1] - th[1]).abs() < 1e-12);
}

/// Rotor speeds that produce `wrench` through the vehicle's allocation.
fn speeds_for(v: &Vehicle, wrench: [f64; 4]) -> Vec<f64> {
    let mut f = vec![0.0; v.rotors.count()];
    v.allocation().thrusts_from_wrench(wrench, &mut f);
    f.iter().map(|fi| v.rotors.speed_for_thrust(*fi)).collect()
}

#[test]
fn hover_at_weight_stays_put() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    hang(&mut s, -1.0, &[0.0, 0.0]);
    let mut c = Commands::idle(&v);
    c.rotor_speed = speeds_for(&v, [v.total_mass() * GRAVITY, 0.0, 0.0, 0.0]);
    s.set_commands(&c);
    s.run_until(3.0);
    let t = s.truth();
    assert!((t.p0_in_world - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
    assert!(t.world_from_body.angle() < 1e-9);
}

/// On its feet, at 1 kHz and at a flight's 500 Hz (the window's simulated vehicle waits there
/// for as long as the operator likes): the feet's stiff contact and shear stay within RK4's
/// stability at either step.
#[test]
fn resting_on_the_ground_stays_put_then_lifts_off() {
    let cases = [1000.0, SimConfig::FLIGHT_PHYSICS_RATE]
        .into_iter()
        .flat_map(|rate| [(rate, ModelKind::Ideal), (rate, ModelKind::Realistic)]);
    for (rate, model) in cases {
        let v = vehicle(PAPER);
        let mut s = Sim::new(
            &v,
            SimConfig {
                model,
                physics_rate: rate,
                ..SimConfig::default()
            },
        );
        s.run_until(0.5);
        let settled = s.truth().p0_in_world;
        s.run_until(30.0);
        let t = s.truth();
        assert!(
            (t.p0_in_world - settled).norm() < 5e-4,
            "{model}: drifted to {:?}",
            t.p0_in_world
        );
        assert!(t.v0_in_world.norm() < 1e-3);
        assert!(
            s.measurement().unwrap().contacts[..4].iter().all(|c| *c),
            "feet on the ground"
        );
        assert_eq!(
            s.event_count(),
            0,
            "{model}: {:?}",
            s.events().collect::<Vec<_>>()
        );
        // 20 % above the weight: it lifts off.
        let mut c = Commands::idle(&v);
        c.rotor_speed = speeds_for(&v, [1.2 * s.total_mass() * GRAVITY, 0.0, 0.0, 0.0]);
        s.set_commands(&c);
        s.run_until(31.0);
        assert!(
            s.truth().p0_in_world.z < v.rest.z0 - 0.2,
            "{model}: did not climb"
        );
        assert!(s.events().any(|e| matches!(e, SimEvent::LiftOff { .. })));
        assert!(s.measurement().unwrap().contacts.iter().all(|c| !c));
    }
}

#[test]
fn dropped_from_a_metre_is_a_hard_landing() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    s.set_state(
        Vector3::new(0.0, 0.0, v.rest.z0 - 1.0),
        Vector3::zeros(),
        UnitQuaternion::identity(),
        Vector3::zeros(),
        &[0.21, -2.48],
        &[0.0, 0.0],
    );
    s.run_until(1.0);
    assert!(s
        .events()
        .any(|e| matches!(e, SimEvent::HardLanding { speed, .. } if *speed > 4.0)));
}

#[test]
fn arm_strike_is_reported() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    // Arm straight down from 0.4 m: the tip at 0.14 m below ground level when it lands.
    hang(&mut s, -0.6, &[0.0, 0.0]);
    s.set_commands(&passive(&v));
    s.run_until(1.0);
    assert!(
        s.events()
            .any(|e| matches!(e, SimEvent::ArmStrike { link: 1, .. })),
        "{:?}",
        s.events().collect::<Vec<_>>()
    );
}

#[test]
fn velocity_servo_has_its_time_constant_and_torque_limit() {
    let (v, mut s) = sim(PAPER, ModelKind::Realistic, 0.0);
    hang(&mut s, -5.0, &[0.0, 0.0]);
    let mut c = Commands::idle(&v);
    c.joint = vec![0.0, 1.0]; // motor 2 at 1 rad/s, motor 1 held
    s.set_commands(&c);
    let motor2 = |s: &Sim| s.truth().dtheta[0] + s.truth().dtheta[1];
    s.run_until(realistic::SERVO_TIME_CONSTANT);
    let at_tau = motor2(&s);
    assert!(
        (at_tau - (1.0 - (-1.0f64).exp())).abs() < 0.08,
        "63 % at one time constant, got {at_tau}"
    );
    s.run_until(0.3);
    assert!((motor2(&s) - 1.0).abs() < 0.05, "reached {}", motor2(&s));
    s.run_until(1.5);
    assert!(
        (motor2(&s) - 1.0).abs() < 0.005,
        "settled at {}",
        motor2(&s)
    );
    assert!(s.truth().dtheta[0].abs() < 0.02, "motor 1 held");

    // A large step saturates at the stall torque, and never exceeds it (a weak motor, so that
    // the light arm can load it).
    let weak = PAPER.replace("torque_limit = 6.0", "torque_limit = 0.5");
    let (v, mut s) = sim(&weak, ModelKind::Realistic, GRAVITY);
    let mut c = Commands::idle(&v);
    c.joint = vec![6.0, 0.0];
    hang(&mut s, -5.0, &[0.0, 0.0]);
    s.set_commands(&c);
    let mut peak: f64 = 0.0;
    for _ in 0..20 {
        s.step();
        peak = peak.max(s.motor_torques()[0].abs());
    }
    let limit = v.arms[0].links[0].actuator.torque_limit;
    assert!(
        peak <= limit + 1e-12 && peak > 0.95 * limit,
        "peak {peak} of {limit}"
    );
}

#[test]
fn belt_joint_sign_regression() {
    // Motor 2 drives φ2 = θ1 + θ2. Turning both motors together swings the whole arm with the
    // elbow fixed; turning motor 1 alone counter-rotates link 2 relative to link 1.
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, 0.0);
    hang(&mut s, -5.0, &[0.0, 0.0]);
    let mut c = Commands::idle(&v);
    c.joint = vec![0.5, 0.5];
    s.set_commands(&c);
    s.run_until(0.2);
    let t = s.truth();
    assert!(
        (t.dtheta[0] - 0.5).abs() < 1e-12 && t.dtheta[1].abs() < 1e-12,
        "{:?}",
        t.dtheta
    );
    c.joint = vec![0.5, 0.0];
    s.set_commands(&c);
    s.run_until(0.4);
    let t = s.truth();
    assert!((t.dtheta[1] + 0.5).abs() < 1e-12, "{:?}", t.dtheta);
    // Encoders read the motors: φ2 = θ1 + θ2.
    let m = s.measurement().unwrap();
    assert!((m.motor_angle[1] - (t.theta[0] + t.theta[1])).abs() < 1e-12);

    // Torques: a torque on motor 2 alone acts on both joints, τ1 = m1 + m2 and τ2 = m2.
    let (v, mut s) = sim(
        &PAPER.replace("kind = \"velocity\"", "kind = \"torque\""),
        ModelKind::Ideal,
        0.0,
    );
    hang(&mut s, -5.0, &[0.0, 0.0]);
    let mut c = Commands::idle(&v);
    c.joint = vec![0.0, 0.2];
    s.set_commands(&c);
    s.step();
    let mut direct = passive(&v);
    direct.joint = vec![0.2, 0.2];
    let (_, mut s2) = sim(PAPER, ModelKind::Ideal, 0.0);
    s2.set_state(
        Vector3::new(0.0, 0.0, -5.0),
        Vector3::zeros(),
        UnitQuaternion::identity(),
        Vector3::zeros(),
        &[0.0, 0.0],
        &[0.0, 0.0],
    );
    s2.set_commands(&direct);
    s2.step();
    assert_eq!(s.truth().dtheta, s2.truth().dtheta);
}

#[test]
fn velocity_jump_conserves_momentum() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, 0.0);
    tumble(&mut s, 2, -5.0);
    let (_, _, l0, a0) = s.energy_and_momentum();
    let mut c = Commands::idle(&v);
    c.joint = vec![1.5, -0.5];
    s.set_commands(&c);
    let (_, _, l1, a1) = s.energy_and_momentum();
    assert!((l1 - l0).norm() < 1e-12 && (a1 - a0).norm() < 1e-12);
    assert_eq!(s.truth().dtheta[0], 0.8); // not yet observed; truth updates on step
    s.step();
    assert!((s.truth().dtheta[0] - 1.5).abs() < 1e-12);
}

#[test]
fn measurements_follow_the_model() {
    // Ideal: exact and undelayed.
    let (_, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    tumble(&mut s, 2, -3.0);
    s.run_until(0.05);
    let (m, t) = (s.measurement().unwrap().clone(), s.truth().clone());
    assert_eq!(m.stamp, t.t);
    assert_eq!(m.p0_in_world, t.p0_in_world);
    assert_eq!(m.theta, t.theta);

    // Realistic: 5 ms old, noisy with the documented σ, encoders quantised.
    let (_, mut s) = sim(PAPER, ModelKind::Realistic, 0.0);
    hang(&mut s, -3.0, &[0.1, 0.2]);
    let mut sum2 = 0.0;
    let mut att2 = 0.0;
    let n = 4000;
    s.run_until(0.01);
    for _ in 0..n {
        s.step();
        let m = s.measurement().unwrap();
        assert!((s.time() - m.stamp - realistic::STATE_LATENCY).abs() < 1e-9);
        sum2 += (m.p0_in_world.x - 0.0).powi(2);
        att2 += m.world_from_body.angle().powi(2) / 3.0;
        let tick = std::f64::consts::TAU / realistic::ENCODER_TICKS;
        assert!(((m.motor_angle[0] / tick).round() * tick - m.motor_angle[0]).abs() < 1e-12);
    }
    let sigma = (sum2 / n as f64).sqrt();
    assert!(
        (sigma / realistic::NOISE_POSITION - 1.0).abs() < 0.1,
        "σ_x = {sigma}"
    );
    let sigma_att = (att2 / n as f64).sqrt();
    assert!(
        (sigma_att / realistic::NOISE_ATTITUDE - 1.0).abs() < 0.1,
        "σ_att = {sigma_att}"
    );
}

/// At the flights' 500 Hz physics the measured state is still the 1 kHz one with its 5 ms
/// latency (CONVENTIONS §5): each sample falls inside a step and comes from RK4's dense output,
/// and every 1 kHz sample draws its noise. So, seen every 2 ms, it is the 1 kHz simulator's
/// measurement: the same stamps, the same noise, the physics within micrometres.
#[test]
fn measured_state_at_500_hz_is_the_1_khz_one() {
    let v = vehicle(PAPER);
    let make = |rate: f64, sizes: Sizes, without: &str| {
        let mut s = Sim::new(
            &v,
            SimConfig {
                model: ModelKind::Realistic,
                seed: 4,
                physics_rate: rate,
                sizes,
                without: Imperfections::parse(without).unwrap(),
                ..Default::default()
            },
        );
        tumble(&mut s, 2, -3.0);
        let mut c = Commands::idle(&v);
        c.rotor_speed.iter_mut().for_each(|w| *w = 520.0);
        c.joint.iter_mut().for_each(|j| *j = 0.4);
        s.set_commands(&c);
        s
    };
    let (mut fine, mut coarse) = (
        make(1000.0, Sizes::default(), ""),
        make(500.0, Sizes::default(), ""),
    );
    let (mut dp, mut dv, mut dq, mut dth) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut dv_start = 0.0f64;
    // From the first sample after the start-up history on.
    for k in 3..=250 {
        let t = k as f64 * 0.002;
        fine.run_until(t);
        coarse.run_until(t);
        let (a, b) = (fine.measurement().unwrap(), coarse.measurement().unwrap());
        assert!((a.stamp - b.stamp).abs() < 1e-12 && (t - b.stamp - 0.005).abs() < 1e-9);
        dp = dp.max((a.p0_in_world - b.p0_in_world).norm());
        let e = (a.v0_in_world - b.v0_in_world).norm();
        if t < 0.02 {
            dv_start = dv_start.max(e);
        } else {
            dv = dv.max(e);
        }
        dq = dq.max(a.world_from_body.angle_to(&b.world_from_body));
        for (x, y) in a.theta.iter().zip(&b.theta) {
            dth = dth.max((x - y).abs());
        }
    }
    // The noise is 1 mm, 1 cm/s, 0.3° (5 mrad): a different draw would show at once. The
    // first milliseconds hold the servos' 2 ms inner-loop transient from the commands' jump at
    // the start, which 2 ms steps resolve less well (measured 0.2 mm/s there, 1 µm/s after).
    assert!(
        dp < 1e-6 && dv < 1e-5 && dq < 1e-5,
        "{dp} m, {dv} m/s, {dq} rad"
    );
    assert!(dv_start < 1e-3, "{dv_start} m/s in the first 20 ms");
    // Encoders: at most one tick (1.5 mrad) where the two physics straddle a tick's edge.
    assert!(
        dth <= std::f64::consts::TAU / realistic::ENCODER_TICKS + 1e-9,
        "{dth} rad"
    );

    // A latency of no whole number of steps (7.3 ms): the sample is the truth at its stamp,
    // here against a 10 kHz simulator's (noise and encoders off); a straight line between the
    // steps would be off by about h²/8 |a| ≈ 5 µm.
    let sizes = Sizes {
        state_latency: Some(0.0073),
        ..Sizes::default()
    };
    let mut coarse = make(500.0, sizes, "noise,encoders");
    let mut truth = make(10_000.0, Sizes::default(), "noise,encoders");
    let (mut dp, mut dv, mut dq) = (0.0f64, 0.0f64, 0.0f64);
    for k in 5..=250 {
        let t = k as f64 * 0.002;
        coarse.run_until(t);
        let m = coarse.measurement().unwrap().clone();
        assert!((t - m.stamp - 0.0073).abs() < 1e-9, "{}", m.stamp);
        truth.run_until(m.stamp);
        let tr = truth.truth();
        assert!((tr.t - m.stamp).abs() < 1e-9);
        dp = dp.max((tr.p0_in_world - m.p0_in_world).norm());
        dv = dv.max((tr.v0_in_world - m.v0_in_world).norm());
        dq = dq.max(tr.world_from_body.angle_to(&m.world_from_body));
    }
    assert!(
        dp < 5e-7 && dv < 1e-4 && dq < 1e-5,
        "{dp} m, {dv} m/s, {dq} rad"
    );
}

#[test]
fn realistic_model_has_offset_and_mismatch_per_seed() {
    let v = vehicle(PAPER);
    let make = |seed| {
        Sim::new(
            &v,
            SimConfig {
                model: ModelKind::Realistic,
                seed,
                ..Default::default()
            },
        )
    };
    let (a, b, c) = (make(1), make(1), make(2));
    assert_eq!(a.total_mass(), b.total_mass(), "same seed, same vehicle");
    assert_ne!(a.total_mass(), c.total_mass());
    assert!((a.total_mass() / v.total_mass() - 1.0).abs() <= realistic::MASS_MISMATCH);
    assert_eq!(
        a.plant.mb.bodies[1].joint_in_parent,
        Vector3::new(0.0, 0.0, 0.06)
    );
    let ideal = Sim::new(&v, SimConfig::default());
    assert_eq!(ideal.total_mass(), v.total_mass());
    assert_eq!(ideal.plant.mb.bodies[1].joint_in_parent, Vector3::zeros());
}

#[test]
fn faults_act_as_specified() {
    let (v, mut s) = sim(PAPER, ModelKind::Realistic, GRAVITY);
    let mut c = Commands::idle(&v);
    c.rotor_speed = vec![500.0; 4];
    s.set_commands(&c);
    s.run_until(0.3);
    // Freeze: the same sample again and again.
    s.set_faults(Faults {
        state_freeze: true,
        ..Default::default()
    });
    let stamp = s.measurement().unwrap().stamp;
    s.run_until(0.4);
    assert_eq!(s.measurement().unwrap().stamp, stamp);
    // Drop: nothing at all.
    s.set_faults(Faults {
        state_drop: true,
        ..Default::default()
    });
    s.step();
    assert!(s.measurement().is_none());
    // Stuck rotor: rotor 2 keeps its speed while the others follow the command.
    s.set_faults(Faults {
        stuck_rotor: Some(1),
        ..Default::default()
    });
    let stuck = s.truth().rotor_speed[1];
    c.rotor_speed = vec![300.0; 4];
    s.set_commands(&c);
    s.run_until(0.8);
    assert!((s.truth().rotor_speed[1] - stuck).abs() < 1e-6);
    assert!((s.truth().rotor_speed[0] - 300.0).abs() < 1.0);
    // Battery cut: everything spins down, the measurement shows 0 V.
    s.set_faults(Faults {
        battery_cut: true,
        ..Default::default()
    });
    s.run_until(1.2);
    assert!(s.truth().rotor_speed[0] < 1.0);
    assert_eq!(s.measurement().unwrap().battery_voltage, 0.0);
}

#[test]
fn stalled_joint_goes_limp() {
    let (v, mut s) = sim(PAPER, ModelKind::Realistic, GRAVITY);
    hang(&mut s, -5.0, &[0.5, 0.0]);
    s.set_faults(Faults {
        stalled_joint: Some(0),
        ..Default::default()
    });
    s.set_commands(&Commands::idle(&v));
    s.step();
    assert_eq!(s.motor_torques()[0], 0.0);
}

#[test]
fn upside_down_on_the_ground_is_a_crash() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    s.set_state(
        Vector3::new(0.0, 0.0, -0.3),
        Vector3::zeros(),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        Vector3::zeros(),
        &[0.21, -2.48],
        &[0.0, 0.0],
    );
    s.set_commands(&passive(&v));
    s.run_until(1.0);
    assert!(s.events().any(|e| matches!(e, SimEvent::Crash { .. })));
    assert!(
        s.truth().p0_in_world.z < 0.0,
        "the frame does not sink through the ground"
    );
}

/// CONVENTIONS §5's switches: with its rotor and servo lags off, the realistic model's rotors
/// take their commanded speed at once and a velocity servo its commanded rate (as the ideal
/// model's); with them on, both lag; `--only`/`--without` names parse both ways.
#[test]
fn the_realistic_lags_switch_off_one_at_a_time() {
    let v = vehicle(PAPER);
    let run = |without: Imperfections| {
        let mut s = Sim::new(
            &v,
            SimConfig {
                model: ModelKind::Realistic,
                without,
                ..SimConfig::default()
            },
        );
        let mut cmd = Commands::idle(&v);
        cmd.rotor_speed.iter_mut().for_each(|w| *w = 400.0);
        cmd.joint[0] = 0.5;
        s.set_commands(&cmd);
        s.step();
        (s.truth().rotor_speed[0], s.truth().dtheta[0])
    };
    let (w_lag, v_lag) = run(Imperfections::default());
    let (w_now, v_now) = run(Imperfections {
        rotor_lag: true,
        servo_lag: true,
        ..Imperfections::default()
    });
    assert!((w_now - 400.0).abs() < 1e-9, "{w_now}");
    assert!(
        w_lag < 50.0,
        "one 1 ms step of a 20 ms lag from rest: {w_lag}"
    );
    assert!(
        (v_now - 0.5).abs() < 1e-12 && v_lag < 0.05,
        "{v_now} {v_lag}"
    );
    let only = Imperfections::only("mass,noise").unwrap();
    assert!(!only.mass_mismatch && !only.noise && only.offset && only.servo_lag);
    assert_eq!(
        Imperfections::parse("offset,latency").unwrap().names(),
        "offset,latency"
    );
    assert!(Imperfections::parse("wind").is_err());
}

/// The size overrides (`SimConfig::sizes`) at the frozen model's own values change nothing, to
/// the bit; other values act where they should: the mismatch scales the seed's draws, the
/// latency and the offset are the ones asked for, the noise σ scales.
#[test]
fn imperfection_sizes_override_the_frozen_values_and_default_to_them() {
    let v = vehicle(PAPER);
    let make = |sizes: Sizes| {
        Sim::new(
            &v,
            SimConfig {
                model: ModelKind::Realistic,
                seed: 3,
                gravity: 0.0,
                sizes,
                ..Default::default()
            },
        )
    };
    let frozen = Sizes {
        mass_mismatch: Some(realistic::MASS_MISMATCH),
        state_latency: Some(realistic::STATE_LATENCY),
        servo_lag: Some(realistic::SERVO_TIME_CONSTANT),
        rotor_lag: Some(v.rotors.time_constant),
        offset: Some(realistic::ATTACHMENT_OFFSET_Z),
        noise_scale: Some(1.0),
    };
    let (mut a, mut b) = (make(Sizes::default()), make(frozen));
    let mut c = Commands::idle(&v);
    c.rotor_speed.iter_mut().for_each(|w| *w = 500.0);
    c.joint.iter_mut().for_each(|j| *j = 0.4);
    for s in [&mut a, &mut b] {
        hang(s, -3.0, &[0.1, 0.2]);
        s.set_commands(&c);
        s.run_until(0.5);
    }
    assert_eq!(a.truth().p0_in_world, b.truth().p0_in_world);
    assert_eq!(a.truth().theta, b.truth().theta);
    assert_eq!(
        a.measurement().unwrap().p0_in_world,
        b.measurement().unwrap().p0_in_world
    );

    // Twice the mismatch: twice each body's deviation, from the same draws.
    let double = make(Sizes {
        mass_mismatch: Some(2.0 * realistic::MASS_MISMATCH),
        ..Sizes::default()
    });
    let d1 = a.total_mass() - v.total_mass();
    let d2 = double.total_mass() - v.total_mass();
    assert!((d2 - 2.0 * d1).abs() < 1e-12, "{d1} {d2}");

    let mut other = make(Sizes {
        state_latency: Some(0.012),
        offset: Some(0.02),
        noise_scale: Some(0.0),
        ..Sizes::default()
    });
    assert_eq!(
        other.plant.mb.bodies[1].joint_in_parent,
        Vector3::new(0.0, 0.0, 0.02)
    );
    hang(&mut other, -3.0, &[0.1, 0.2]);
    other.run_until(0.05);
    for _ in 0..10 {
        other.step();
        let m = other.measurement().unwrap();
        assert!((other.time() - m.stamp - 0.012).abs() < 1e-9);
        // No noise: the delayed true position, exactly (the vehicle hangs at x = 0).
        assert!(m.p0_in_world.x.abs() < 1e-6, "{}", m.p0_in_world.x);
    }
}

/// The payload fault adds a point mass at the first arm's tip: the total mass grows by it, the
/// potential energy by its weight at the tip's height, the momentum by its velocity there; taking
/// it off restores the model.
#[test]
fn a_payload_is_a_point_mass_at_the_first_arms_tip() {
    let (v, mut s) = sim(PAPER, ModelKind::Ideal, GRAVITY);
    let n = v.link_count();
    tumble(&mut s, n, -1.0);
    let m0 = s.total_mass();
    let (k0, pot0, lin0, _) = s.energy_and_momentum();
    let tip = s.truth().link_ends[n - 1];
    s.set_faults(Faults {
        payload_kg: 0.1,
        ..Default::default()
    });
    assert!((s.total_mass() - m0 - 0.1).abs() < 1e-12);
    let (k1, pot1, lin1, _) = s.energy_and_momentum();
    // NED: the potential is −m g z.
    assert!(
        (pot1 - pot0 + 0.1 * GRAVITY * tip.z).abs() < 1e-9,
        "{pot0} → {pot1}"
    );
    // The tip's velocity, from the added momentum and kinetic energy: ½ m |v|² = Δk.
    let v_tip = (lin1 - lin0) / 0.1;
    assert!((k1 - k0 - 0.5 * 0.1 * v_tip.norm_squared()).abs() < 1e-9);
    assert!(v_tip.norm() > 0.1, "the tumbling arm's tip moves");
    s.set_faults(Faults::default());
    assert!((s.total_mass() - m0).abs() < 1e-12);
}

// The fast path against the reference (the generic algorithms it replaced, `reference.rs`):
// equal to the bit, every step, in every regime the step has (ground contact, lift-off, flight,
// arm strikes and crashes, prescribed and free joints, wrench and torque inputs, faults).

use super::reference::{self, RefScratch};

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits()
}

fn assert_bits(what: &str, a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(same(*x, *y), "{what}[{i}]: fast {x:e} ≠ reference {y:e}");
    }
}

fn assert_vec3(what: &str, a: &Vector3<f64>, b: &Vector3<f64>) {
    assert_bits(what, a.as_slice(), b.as_slice());
}

/// A simulator stepped twice: by the fast path and, on a clone, by the reference.
struct Twin {
    fast: Sim,
    slow: Sim,
    rs: RefScratch,
    steps: usize,
}

impl Twin {
    fn new(sim: Sim) -> Self {
        let rs = RefScratch::new(&sim.plant.mb);
        Self {
            slow: sim.clone(),
            fast: sim,
            rs,
            steps: 0,
        }
    }

    fn set_commands(&mut self, c: &Commands) {
        self.fast.set_commands(c);
        self.slow.set_commands(c);
    }

    fn set_faults(&mut self, f: Faults) {
        self.fast.set_faults(f);
        self.slow.set_faults(f);
    }

    fn step(&mut self) {
        self.fast.step();
        self.slow.step_ref(&mut self.rs);
        self.steps += 1;
        self.assert_same();
    }

    fn assert_same(&self) {
        let (a, b) = (&self.fast, &self.slow);
        let at = |what: &str| format!("step {} (t = {}): {what}", self.steps, b.t);
        assert!(same(a.t, b.t), "{}", at("t"));
        assert_bits(&at("x"), &a.x, &b.x);
        for k in 0..4 {
            assert_bits(&at(&format!("k[{k}]")), &a.k[k], &b.k[k]);
        }
        assert_bits(
            &at("motor torques"),
            &a.plant.motor_torque,
            &b.plant.motor_torque,
        );
        assert_eq!(a.in_contact, b.in_contact, "{}", at("contacts"));
        assert_eq!(
            a.events().collect::<Vec<_>>(),
            b.events().collect::<Vec<_>>(),
            "{}",
            at("events")
        );
        let (ta, tb) = (&a.truth, &b.truth);
        assert_vec3(&at("truth p0"), &ta.p0_in_world, &tb.p0_in_world);
        assert_vec3(&at("truth v0"), &ta.v0_in_world, &tb.v0_in_world);
        assert_bits(
            &at("truth q"),
            ta.world_from_body.coords.as_slice(),
            tb.world_from_body.coords.as_slice(),
        );
        for (k, (ea, eb)) in ta.link_ends.iter().zip(&tb.link_ends).enumerate() {
            assert_vec3(&at(&format!("link end {k}")), ea, eb);
        }
        let (ma, mb) = (&a.measurement, &b.measurement);
        assert_eq!(ma.available, mb.available, "{}", at("available"));
        assert!(same(ma.stamp, mb.stamp), "{}", at("stamp"));
        assert_vec3(&at("measured p0"), &ma.p0_in_world, &mb.p0_in_world);
        assert_vec3(&at("measured v0"), &ma.v0_in_world, &mb.v0_in_world);
        assert_vec3(&at("measured ω"), &ma.omega_in_body, &mb.omega_in_body);
        assert_bits(
            &at("measured q"),
            ma.world_from_body.coords.as_slice(),
            mb.world_from_body.coords.as_slice(),
        );
        assert_bits(&at("measured θ"), &ma.theta, &mb.theta);
        assert_bits(&at("measured θ̇"), &ma.dtheta, &mb.dtheta);
        assert_bits(&at("motor angles"), &ma.motor_angle, &mb.motor_angle);
        assert_bits(&at("rotor speeds"), &ma.rotor_speed, &mb.rotor_speed);
        assert_eq!(ma.contacts, mb.contacts, "{}", at("measured contacts"));
        assert!(same(ma.battery_voltage, mb.battery_voltage));
        assert_eq!(
            format!("{:?}", a.rng),
            format!("{:?}", b.rng),
            "{}",
            at("rng")
        );
    }
}

/// Commands of a vehicle flying about: rotor speeds around hover, joint commands swinging.
fn busy_commands(v: &Vehicle, t: f64, lift: f64) -> Commands {
    let mut c = Commands::idle(v);
    let hover = v
        .rotors
        .speed_for_thrust(lift * v.total_mass() * GRAVITY / v.rotors.count() as f64);
    for (i, w) in c.rotor_speed.iter_mut().enumerate() {
        *w = hover * (1.0 + 0.03 * (7.0 * t + i as f64).sin());
    }
    for (k, j) in c.joint.iter_mut().enumerate() {
        *j = 0.8 * (3.0 * t + k as f64).sin();
    }
    c
}

/// From the ground: spool-up, lift-off and flight with swinging joints, commands at 500 Hz.
fn fly_twin(tw: &mut Twin, v: &Vehicle, steps: usize, lift: f64) {
    for i in 0..steps {
        if i % 2 == 0 {
            let t = tw.fast.time();
            let ramp = (t / 0.5).min(1.0);
            tw.set_commands(&busy_commands(v, t, lift * ramp));
        }
        tw.step();
    }
}

#[test]
fn fast_path_matches_reference_from_the_ground_up() {
    for (text, model) in [
        (PAPER, ModelKind::Realistic),
        (PAPER, ModelKind::Ideal),
        (DUAL, ModelKind::Realistic),
        (DUAL, ModelKind::Ideal),
    ] {
        let v = vehicle(text);
        let mut tw = Twin::new(Sim::new(&v, SimConfig::seeded(model, 7)));
        fly_twin(&mut tw, &v, 1500, 1.15);
        assert!(
            tw.fast
                .events()
                .any(|e| matches!(e, SimEvent::LiftOff { .. })),
            "{model}: the scenario lifts off"
        );
    }
}

#[test]
fn fast_path_matches_reference_with_the_lags_off() {
    let v = vehicle(PAPER);
    for without in [
        Imperfections::ALL,
        Imperfections {
            servo_lag: true,
            ..Default::default()
        },
        Imperfections {
            rotor_lag: true,
            ..Default::default()
        },
    ] {
        let config = SimConfig {
            without,
            ..SimConfig::seeded(ModelKind::Realistic, 2)
        };
        let mut tw = Twin::new(Sim::new(&v, config));
        fly_twin(&mut tw, &v, 800, 1.2);
    }
}

#[test]
fn fast_path_matches_reference_tumbling_striking_and_crashing() {
    for (text, model) in [
        (PAPER, ModelKind::Ideal),
        (PAPER, ModelKind::Realistic),
        (DUAL, ModelKind::Ideal),
        (DUAL, ModelKind::Realistic),
    ] {
        let v = vehicle(text);
        let n = v.link_count();
        // Tumbling in the air, then falling onto the arm and the frame.
        let mut tw = Twin::new(Sim::new(&v, SimConfig::seeded(model, 4)));
        tumble(&mut tw.fast, n, -0.7);
        tumble(&mut tw.slow, n, -0.7);
        tw.assert_same();
        let mut c = passive(&v);
        for (k, j) in c.joint.iter_mut().enumerate() {
            *j = 0.05 * (k as f64 - 1.0);
            c.joint_slope[k] = 0.1;
        }
        tw.set_commands(&c);
        for _ in 0..1200 {
            tw.step();
        }
        assert!(
            tw.fast
                .events()
                .any(|e| matches!(e, SimEvent::ArmStrike { .. } | SimEvent::Crash { .. })),
            "{model}: {:?}",
            tw.fast.events().collect::<Vec<_>>()
        );
        // Upside down onto the ground, motors on.
        let mut tw = Twin::new(Sim::new(&v, SimConfig::seeded(model, 5)));
        for s in [&mut tw.fast, &mut tw.slow] {
            s.set_state(
                Vector3::new(0.0, 0.0, -0.3),
                Vector3::new(0.2, 0.1, 0.5),
                UnitQuaternion::from_euler_angles(3.0, 0.1, 0.2),
                Vector3::new(0.3, 0.2, -0.1),
                &vec![0.3; n],
                &vec![0.1; n],
            );
        }
        tw.set_commands(&busy_commands(&v, 0.0, 0.3));
        for _ in 0..800 {
            tw.step();
        }
    }
}

#[test]
fn fast_path_matches_reference_under_a_wrench_and_faults() {
    let v = vehicle(PAPER);
    let mut tw = Twin::new(Sim::new(&v, SimConfig::seeded(ModelKind::Realistic, 9)));
    // Open-loop replay: a wrench with slopes and joint torques with slopes.
    let mut c = passive(&v);
    c.base = BaseInput::Wrench;
    c.u_t = 1.1 * v.total_mass() * GRAVITY;
    c.u_t_slope = -0.5;
    c.u_r = Vector3::new(0.01, -0.02, 0.005);
    c.u_r_slope = Vector3::new(-0.01, 0.03, 0.0);
    c.joint = vec![0.05, -0.02];
    c.joint_slope = vec![0.01, 0.02];
    tw.set_commands(&c);
    for _ in 0..600 {
        tw.step();
    }
    // Motors again, then one fault after the other.
    fly_twin(&mut tw, &v, 400, 1.2);
    let faults = [
        Faults {
            payload_kg: 0.2,
            ..Default::default()
        },
        Faults {
            payload_kg: 0.2,
            stuck_rotor: Some(2),
            ..Default::default()
        },
        Faults {
            stalled_joint: Some(1),
            ..Default::default()
        },
        Faults {
            state_freeze: true,
            ..Default::default()
        },
        Faults {
            state_drop: true,
            ..Default::default()
        },
        Faults {
            battery_cut: true,
            ..Default::default()
        },
    ];
    for f in faults {
        tw.set_faults(f);
        fly_twin(&mut tw, &v, 200, 1.2);
    }
    // Torque actuators.
    let torque = PAPER.replace("kind = \"velocity\"", "kind = \"torque\"");
    let v = vehicle(&torque);
    let mut tw = Twin::new(Sim::new(&v, SimConfig::seeded(ModelKind::Realistic, 1)));
    fly_twin(&mut tw, &v, 600, 1.2);
}

/// The fast algorithms one by one against the reference, on tumbling states.
#[test]
fn fast_algorithms_match_reference_one_by_one() {
    for (text, model) in [
        (PAPER, ModelKind::Ideal),
        (PAPER, ModelKind::Realistic),
        (DUAL, ModelKind::Ideal),
    ] {
        let (v, mut s) = sim(text, model, GRAVITY);
        let n = v.link_count();
        let mut rs = RefScratch::new(&s.plant.mb);
        let mut rng = Rng::new(11);
        for trial in 0..200 {
            // A random state: the quaternion unnormalised, as RK4's stages have it.
            let len = s.layout.len();
            let mut x: Vec<f64> = (0..len).map(|_| rng.symmetric(2.0)).collect();
            if trial == 0 {
                // Level and at rest, with exact zeros.
                x.iter_mut().for_each(|v| *v = 0.0);
                x[Layout::Q] = 1.0;
            }
            s.plant.kinematics(&x, &s.layout);
            s.plant.kinematics_ref(&x, &s.layout, &mut rs.kin);
            let (ka, kb) = (&s.plant.scratch.kin, &rs.kin);
            for i in 0..s.plant.mb.bodies.len() {
                assert_bits(
                    "R",
                    ka.world_from_body[i].as_slice(),
                    kb.world_from_body[i].as_slice(),
                );
                assert_vec3("origin", &ka.origin_in_world[i], &kb.origin_in_world[i]);
                assert_vec3("ω", &ka.v[i].w, &kb.v[i].w);
                assert_vec3("v", &ka.v[i].v, &kb.v[i].v);
            }
            let mb = s.plant.mb.clone();
            let sc = &mut s.plant.scratch;
            let g = Vector3::new(rng.symmetric(1.0), rng.symmetric(1.0), 9.81);
            let tau: Vec<f64> = (0..n).map(|_| rng.symmetric(1.0)).collect();
            let f_ext: Vec<Force> = (0..mb.bodies.len())
                .map(|_| Force {
                    n: Vector3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0)),
                    f: Vector3::new(rng.symmetric(5.0), rng.symmetric(5.0), rng.symmetric(5.0)),
                })
                .collect();
            for pattern in 0..(1usize << n.min(3)) {
                let prescribed: Vec<bool> = (0..n).map(|k| pattern >> k & 1 == 1).collect();
                let mut a = vec![0.0; mb.dofs()];
                for k in 0..n {
                    a[6 + k] = rng.symmetric(3.0);
                }
                let mut b = a.clone();
                let ok_a = mb.forward(sc, &g, &tau, &f_ext, &prescribed, &mut a);
                let ok_b = reference::forward(&mb, &mut rs, &g, &tau, &f_ext, &prescribed, &mut b);
                assert_eq!(ok_a, ok_b);
                assert_bits("forward", &a, &b);
                let jump: Vec<f64> = (0..n).map(|_| rng.symmetric(1.0)).collect();
                let (mut da, mut db) = (vec![0.1; mb.dofs()], vec![0.1; mb.dofs()]);
                let ok_a = mb.velocity_jump(sc, &prescribed, &jump, &mut da);
                let ok_b = reference::velocity_jump(&mb, &mut rs, &prescribed, &jump, &mut db);
                assert_eq!(ok_a, ok_b);
                assert_bits("velocity jump", &da, &db);
            }
            let accel = Motion::new(
                Vector3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0)),
                Vector3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0)),
            );
            let dd: Vec<f64> = (0..n).map(|_| rng.symmetric(1.0)).collect();
            let (mut ta, mut tb) = (vec![0.0; mb.dofs()], vec![0.0; mb.dofs()]);
            mb.rnea(sc, &g, &accel, &dd, &f_ext, &mut ta);
            reference::rnea(&mb, &mut rs, &g, &accel, &dd, &f_ext, &mut tb);
            assert_bits("rnea", &ta, &tb);
            mb.crba(sc);
            reference::crba(&mb, &mut rs);
            assert_bits("mass matrix", &sc.mass, &rs.mass);
        }
    }
}

/// Random finite values of both signs over several magnitudes; with `zeros`, some exact zeros
/// (as the vehicles' planar geometry has: y offsets, xy and yz products of inertia).
fn draw(rng: &mut Rng, zeros: bool) -> f64 {
    if zeros && rng.uniform() < 0.3 {
        return if rng.uniform() < 0.5 { 0.0 } else { -0.0 };
    }
    rng.symmetric(1.0) * 10f64.powi((rng.uniform() * 6.0) as i32 - 3)
}

fn draw3(rng: &mut Rng, zeros: bool) -> Vector3<f64> {
    Vector3::new(draw(rng, zeros), draw(rng, zeros), draw(rng, zeros))
}

/// The specialised spatial algebra against the generic products it replaces, to the bit: on
/// random values, and where exact zeros appear, equal up to the sign of a zero result.
#[test]
fn specialised_spatial_products_match_the_generic_ones() {
    use super::spatial::{skew, skew_mul, skew_skew, Xform};
    let mut rng = Rng::new(5);
    let eq = |zeros: bool, a: f64, b: f64| {
        if zeros {
            a == b // +0 == −0
        } else {
            same(a, b)
        }
    };
    for trial in 0..20_000 {
        let zeros = trial % 2 == 1;
        let x = Xform::revolute_y(rng.symmetric(7.0), draw3(&mut rng, zeros));
        let mut m3 = Matrix3::zeros();
        m3.iter_mut().for_each(|v| *v = draw(&mut rng, zeros));
        let inertia = Inertia {
            m: rng.uniform() * 3.0,
            h: draw3(&mut rng, zeros),
            i_o: m3,
        };
        let (fast, slow) = (inertia.to_parent(&x), reference::to_parent(&inertia, &x));
        assert!(same(fast.m, slow.m));
        for (a, b) in fast.h.iter().zip(slow.h.iter()) {
            assert!(eq(zeros, *a, *b), "to_parent h: {a:e} vs {b:e}");
        }
        for (a, b) in fast.i_o.iter().zip(slow.i_o.iter()) {
            assert!(eq(zeros, *a, *b), "to_parent I_o: {a:e} vs {b:e}");
        }
        let (fast, slow) = (x.right_of(&m3), m3 * x.parent_from_child());
        for (a, b) in fast.iter().zip(slow.iter()) {
            assert!(eq(zeros, *a, *b), "R P: {a:e} vs {b:e}");
        }
        let (a3, b3) = (draw3(&mut rng, zeros), draw3(&mut rng, zeros));
        let (fast, slow) = (skew_skew(&a3, &b3), skew(&a3) * skew(&b3));
        for r in 0..3 {
            for c in 0..3 {
                assert!(eq(zeros, fast[r][c], slow[(r, c)]), "[a]×[b]×");
            }
        }
        let (fast, slow) = (skew_mul(&a3, &b3), skew(&a3) * b3);
        for (a, b) in fast.iter().zip(slow.iter()) {
            assert!(eq(zeros, *a, *b), "[a]× w");
        }
        let base = Motion::new(draw3(&mut rng, zeros), draw3(&mut rng, zeros));
        let v = Motion::new(draw3(&mut rng, zeros), draw3(&mut rng, zeros));
        let qd = draw(&mut rng, zeros);
        let fast = base.add_cross_joint(&v, qd);
        let s_qd = Motion::new(Vector3::new(0.0, qd, 0.0), Vector3::zeros());
        let slow = base + v.cross_motion(&s_qd);
        for (a, b) in fast
            .w
            .iter()
            .chain(fast.v.iter())
            .zip(slow.w.iter().chain(slow.v.iter()))
        {
            assert!(eq(zeros, *a, *b), "a + v × S q̇");
        }
    }
}

/// The Cholesky solve's unrolled small cases and its general case against the reference, to the
/// bit, on positive-definite matrices and on ones that are not (where `a` is left half-done).
#[test]
fn cholesky_matches_the_reference_for_every_size() {
    let mut rng = Rng::new(8);
    for n in 0..=7 {
        for trial in 0..3000 {
            let zeros = trial % 3 == 0;
            let l: Vec<f64> = (0..n * n).map(|_| draw(&mut rng, zeros)).collect();
            let mut a = vec![0.0; n * n];
            for r in 0..n {
                for c in 0..n {
                    a[r * n + c] = (0..n).map(|k| l[r * n + k] * l[c * n + k]).sum::<f64>();
                }
                if trial % 5 != 0 {
                    a[r * n + r] += 0.1; // positive definite; every fifth maybe not
                }
            }
            let b: Vec<f64> = (0..n).map(|_| draw(&mut rng, zeros)).collect();
            let (mut a1, mut b1, mut a2, mut b2) = (a.clone(), b.clone(), a, b);
            let ok1 = multibody::cholesky_solve(&mut a1, &mut b1, n);
            let ok2 = reference::cholesky_solve(&mut a2, &mut b2, n);
            assert_eq!(ok1, ok2, "n = {n}");
            assert_bits("L", &a1, &a2);
            assert_bits("x", &b1, &b2);
        }
    }
}

/// The first RK4 stage reuses the contact update's kinematics only while they still describe
/// the state: a kick, the energy, and even garbage written into the scratch through
/// `multibody()` between steps change nothing against the reference.
#[test]
fn fast_path_matches_reference_across_kicks_and_scratch_use() {
    for model in [ModelKind::Realistic, ModelKind::Ideal] {
        let v = vehicle(PAPER);
        let mut tw = Twin::new(Sim::new(&v, SimConfig::seeded(model, 3)));
        fly_twin(&mut tw, &v, 300, 1.2);
        for i in 0..60 {
            match i % 3 {
                0 => {
                    let kick = Vector3::new(0.3, -0.2, 0.1);
                    tw.fast.kick(kick);
                    tw.slow.kick(kick);
                }
                1 => {
                    let _ = tw.fast.energy_and_momentum();
                }
                _ => {
                    let (_, sc) = tw.fast.multibody();
                    sc.kin.world_from_body[0] = Matrix3::zeros();
                    sc.kin.origin_in_world[0] = Vector3::new(0.0, 0.0, 100.0);
                    sc.kin.v[0] = Motion::ZERO;
                }
            }
            fly_twin(&mut tw, &v, 7, 1.2);
        }
    }
}

/// The criterion bench's four cases (`benches/sim.rs`: hovering, 1 s in), stepped 2000 times by
/// the fast path and by the reference, for instruction counts under callgrind
/// (docs/performance.md, "Simulator step"):
///
/// ```text
/// valgrind --tool=callgrind --toggle-collect='*bench_steps_reference' <lib test binary> \
///     --ignored bench_cases
/// valgrind --tool=callgrind --toggle-collect='*bench_steps_fast' <lib test binary> \
///     --ignored bench_cases
/// ```
#[test]
#[ignore]
fn bench_cases_for_instruction_counts() {
    for text in [PAPER, DUAL] {
        let v = vehicle(text);
        for model in [ModelKind::Ideal, ModelKind::Realistic] {
            let mut sim = Sim::new(
                &v,
                SimConfig {
                    model,
                    ..Default::default()
                },
            );
            let mut cmd = Commands::idle(&v);
            let hover = v
                .rotors
                .speed_for_thrust(v.total_mass() * 9.81 / v.rotors.count() as f64);
            cmd.rotor_speed.iter_mut().for_each(|w| *w = hover);
            sim.set_commands(&cmd);
            sim.run_until(1.0);
            let mut tw = Twin::new(sim);
            bench_steps_fast(&mut tw.fast);
            bench_steps_reference(&mut tw.slow, &mut tw.rs);
            tw.assert_same();
            eprintln!("{} {model}: z = {}", v.name, tw.fast.truth().p0_in_world.z);
        }
    }
}

/// 2000 steps by the fast path (a function of its own, for callgrind's `--toggle-collect`).
#[inline(never)]
fn bench_steps_fast(sim: &mut Sim) {
    for _ in 0..2000 {
        sim.step();
    }
}

/// 2000 steps by the reference (a function of its own, for callgrind's `--toggle-collect`).
#[inline(never)]
fn bench_steps_reference(sim: &mut Sim, rs: &mut RefScratch) {
    for _ in 0..2000 {
        sim.step_ref(rs);
    }
}
