use super::*;
use crate::flatness::{rotation_y, FeedForward3d};
use crate::vehicle::{Gains, Vehicle, GRAVITY};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
const GAINS: &str = include_str!("../../assets/gains/paper.toml");

fn setup() -> (Vehicle, Controller) {
    let v = Vehicle::from_toml(PAPER).unwrap();
    let g = Gains::from_toml(GAINS, &v).unwrap();
    let c = Controller::new(&v, g);
    (v, c)
}

fn hover_ff(v: &Vehicle) -> FeedForward3d {
    FeedForward3d {
        p0_d: Vector3::new(0.0, 0.0, -1.0),
        dp0_d: Vector3::zeros(),
        f0_d: -v.total_mass() * GRAVITY * Vector3::z(),
        r0_d: Matrix3::identity(),
        omega0_d: Vector3::zeros(),
        u_r_d: Vector3::zeros(),
    }
}

fn state_at(ff: &FeedForward3d, r0: Matrix3<f64>) -> ControlState {
    ControlState {
        p0: ff.p0_d,
        v0: ff.dp0_d,
        r0,
        omega0: Vector3::zeros(),
        theta: vec![0.0, 0.0],
        dtheta: vec![0.0, 0.0],
    }
}

fn joints() -> JointReference {
    JointReference {
        theta_d: vec![0.0, 0.0],
        dtheta_d: vec![0.0, 0.0],
        tau_d: vec![0.0, 0.0],
        velocity_lead: vec![0.0, 0.0],
    }
}

#[test]
fn hover_commands_identity_and_weight() {
    // GIVEN the vehicle at its hover reference WHEN the controller runs THEN R0^c = I, u_t = m_s g.
    let (v, mut c) = setup();
    let ff = hover_ff(&v);
    let mut out = ControlOutput::new(&v);
    c.update(
        &v,
        &state_at(&ff, Matrix3::identity()),
        &ff,
        &joints(),
        0.002,
        &mut out,
    );
    assert!((out.r0_c - Matrix3::identity()).norm() < 1e-15);
    assert!((out.u_t - v.total_mass() * GRAVITY).abs() < 1e-12);
    assert!(out.u_r.norm() < 1e-15 && out.e_r.norm() < 1e-15);
}

#[test]
fn eq5_gives_the_desired_attitude_for_the_desired_thrust() {
    for theta in [-0.6, -0.1, 0.0, 0.3, 1.0] {
        let r_d = rotation_y(theta);
        let f0_d = -15.0 * (r_d * Vector3::z());
        let (r_c, deg) = commanded_attitude(&f0_d, &Matrix3::identity()).unwrap();
        assert!(!deg);
        assert!((r_c - r_d).norm() < 1e-14, "θ = {theta}");
    }
    // Degenerate cases are explicit.
    assert!(commanded_attitude(&Vector3::new(0.0, 0.0, 1e-6), &Matrix3::identity()).is_none());
    let (r_c, deg) =
        commanded_attitude(&Vector3::new(-10.0, 0.0, 0.0), &Matrix3::identity()).unwrap();
    assert!(deg);
    assert!((r_c.transpose() * r_c - Matrix3::identity()).norm() < 1e-12);
    assert!((r_c.column(2) - Vector3::x()).norm() < 1e-12);
}

#[test]
fn attitude_error_sign_is_negative_feedback() {
    // CONVENTIONS §1: with the body pitched up by +δ relative to the command, e_R = −δ e2, and
    // the torque pushes it back.
    let (v, mut c) = setup();
    let ff = hover_ff(&v);
    let mut out = ControlOutput::new(&v);
    let delta = 0.1;
    c.update(
        &v,
        &state_at(&ff, rotation_y(delta)),
        &ff,
        &joints(),
        0.002,
        &mut out,
    );
    // f0 is −m g e3 (position is on reference) so R0^c = I.
    assert!(
        (out.e_r - Vector3::new(0.0, -delta.sin(), 0.0)).norm() < 1e-12,
        "{:?}",
        out.e_r
    );
    assert!(out.u_r.y < 0.0);
    // e_ω = R0ᵀ R0^d ω^d − ω, as printed.
    let mut s = state_at(&ff, Matrix3::identity());
    s.omega0 = Vector3::new(0.0, 0.5, 0.0);
    c.update(&v, &s, &ff, &joints(), 0.002, &mut out);
    assert_eq!(out.e_omega, Vector3::new(0.0, -0.5, 0.0));
}

/// Rigid-body attitude dynamics under the controller, from 170°, with either quaternion sign.
#[test]
fn attitude_converges_from_170_degrees_with_either_quaternion_sign() {
    let (v, mut c) = setup();
    let ff = hover_ff(&v);
    let j = v.base.inertia;
    for sign in [1.0, -1.0] {
        c.reset();
        let mut q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 170f64.to_radians());
        let mut w = Vector3::zeros();
        let mut out = ControlOutput::new(&v);
        let h = 0.001;
        for _ in 0..20_000 {
            // The estimator may hand over either q or −q: the same rotation.
            let qq = nalgebra::Quaternion::from(q.quaternion().coords * sign);
            let r0 = UnitQuaternion::from_quaternion(qq)
                .to_rotation_matrix()
                .into_inner();
            let mut s = state_at(&ff, r0);
            s.omega0 = w;
            c.update(&v, &s, &ff, &joints(), h, &mut out);
            let dw = j.try_inverse().unwrap() * (out.u_r - w.cross(&(j * w)));
            w += dw * h;
            q *= UnitQuaternion::from_scaled_axis(w * h);
        }
        assert!(
            q.angle() < 1f64.to_radians(),
            "sign {sign}: {}°",
            q.angle().to_degrees()
        );
    }
}

#[test]
fn belt_velocity_command_goes_through_the_transmission() {
    let (v, mut c) = setup();
    let ff = hover_ff(&v);
    let mut out = ControlOutput::new(&v);
    let j = JointReference {
        theta_d: vec![0.1, -0.2],
        dtheta_d: vec![0.5, 0.3],
        tau_d: vec![0.0, 0.0],
        velocity_lead: vec![0.0, 0.0],
    };
    c.update(
        &v,
        &state_at(&ff, Matrix3::identity()),
        &ff,
        &j,
        0.002,
        &mut out,
    );
    // eq. (8): θ̇_c = θ̇_d + k_P (θ_d − θ), with k_P = 1.8 and 1.6.
    let (c1, c2) = (0.5 + 1.8 * 0.1, 0.3 + 1.6 * -0.2);
    assert!((out.joint[0] - c1).abs() < 1e-15 && (out.joint[1] - c2).abs() < 1e-15);
    // CONVENTIONS §1: motor 1 gets θ̇1^c, motor 2 gets θ̇1^c + θ̇2^c.
    assert!((out.motor[0] - c1).abs() < 1e-15);
    assert!((out.motor[1] - (c1 + c2)).abs() < 1e-15);
}

#[test]
fn gain_and_mode_changes_are_bumpless() {
    let (v, mut c) = setup();
    let ff = hover_ff(&v);
    let mut s = state_at(&ff, rotation_y(0.05));
    s.p0.x += 0.05;
    s.theta = vec![0.1, 0.0];
    let mut out = ControlOutput::new(&v);
    c.update(&v, &s, &ff, &joints(), 0.002, &mut out);
    let before = out.clone();
    let mut g = c.gains().clone();
    g.vtol.k_p0_p = [30.0; 3];
    g.vtol.k_r0_p = [8.0; 3];
    g.arms[0].k_p = vec![4.0, 4.0];
    c.set_gains(g);
    c.update(&v, &s, &ff, &joints(), 0.002, &mut out);
    assert!((out.u_t - before.u_t).abs() < 1e-12, "no jump in u_t");
    assert!((out.u_r - before.u_r).norm() < 1e-12, "no jump in u_r");
    assert!((out.motor[0] - before.motor[0]).abs() < 1e-12);
    // Then it settles on the new gains' command.
    for _ in 0..2000 {
        c.update(&v, &s, &ff, &joints(), 0.002, &mut out);
    }
    let mut fresh = Controller::new(&v, c.gains().clone());
    let mut target = ControlOutput::new(&v);
    fresh.update(&v, &s, &ff, &joints(), 0.002, &mut target);
    assert!((out.u_r - target.u_r).norm() < 1e-6 && (out.motor[0] - target.motor[0]).abs() < 1e-6);
    assert!(
        (before.motor[0] - target.motor[0]).abs() > 0.1,
        "the gains did change the command"
    );
    // A mode change: a different feed-forward, still no jump.
    let before = out.clone();
    let mut ff2 = ff;
    ff2.u_r_d = Vector3::new(0.0, 0.3, 0.0);
    c.mode_changed();
    c.update(&v, &s, &ff2, &joints(), 0.002, &mut out);
    assert!((out.u_r - before.u_r).norm() < 1e-12);
}

#[test]
fn mixer_inverts_the_allocation_when_unsaturated() {
    let v = Vehicle::from_toml(PAPER).unwrap();
    let mut m = Mixer::new(&v);
    let (mut f, mut w) = ([0.0; 4], [0.0; 4]);
    let wrench = [15.4, 0.05, -0.2, 0.01];
    let s = m.mix(&v, wrench, &mut f, &mut w);
    assert!(!s.saturated());
    let back = v.allocation().wrench_from_thrusts(&f);
    for k in 0..4 {
        assert!((back[k] - wrench[k]).abs() < 1e-12);
    }
    for (fi, wi) in f.iter().zip(&w) {
        assert!((v.rotors.k_f * wi * wi - fi).abs() < 1e-12);
    }
}

#[test]
fn mixer_gives_up_yaw_first_then_roll_keeping_thrust_and_pitch() {
    let v = Vehicle::from_toml(PAPER).unwrap();
    let mut m = Mixer::new(&v);
    let (mut f, mut w) = ([0.0; 4], [0.0; 4]);
    // High thrust with pitch, roll and a big yaw demand: pitch fits on top of the thrust.
    let s = m.mix(&v, [18.0, 0.3, 0.3, 0.2], &mut f, &mut w);
    assert!(s.saturated());
    assert_eq!(s.kept[0], 1.0, "thrust kept");
    assert_eq!(s.kept[2], 1.0, "pitch kept");
    assert!(s.kept[1] < 1.0 && s.kept[3] < 1.0, "{:?}", s.kept);
    assert!(
        s.kept[3] <= s.kept[1],
        "yaw given up before roll: {:?}",
        s.kept
    );
    assert!(f.iter().all(|fi| *fi <= v.rotors.thrust_max + 1e-12));
    let back = v.allocation().wrench_from_thrusts(&f);
    assert!((back[0] - 18.0).abs() < 1e-9 && (back[2] - 0.3).abs() < 1e-9);
    // Pitch that does not fit on top of the thrust: the collective makes room.
    let s = m.mix(&v, [19.0, 0.0, 0.4, 0.0], &mut f, &mut w);
    assert_eq!(s.kept[2], 1.0);
    assert!(s.kept[0] < 1.0);
    let back = v.allocation().wrench_from_thrusts(&f);
    assert!(
        (back[2] - 0.4).abs() < 1e-9 && (back[0] - 19.0 * s.kept[0]).abs() < 1e-9,
        "{back:?} {s:?}"
    );
    assert!(f.iter().all(|fi| *fi <= v.rotors.thrust_max + 1e-12));
    // Thrust beyond what the rotors can give: clamped, and reported.
    let s = m.mix(&v, [30.0, 0.0, 0.0, 0.0], &mut f, &mut w);
    assert!(s.kept[0] < 1.0 && s.any_rotor_at_limit);
}
