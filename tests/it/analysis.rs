//! The linear closed-loop analysis against the simulator: a pitch kick in hover rings down (or
//! up) at the frequency and rate the analysis predicts, on the ideal model and on the realistic
//! model's actuators (lags, belt, offset, latency; without the per-seed mass draw and the noise,
//! so that one flight measures the mode).

use nalgebra::{DMatrix, DVector, Vector3};
use pam_station::analysis::{analyse, LoopConfig, OperatingPoint};
use pam_station::flatness::{FeedForwardMode, Plan, PlanParams, Pose, Trajectory};
use pam_station::flight::{Flight, FlightConfig, LinkStatus, OperatorCommand, Phase, Sample};
use pam_station::link::sim::SimLink;
use pam_station::link::{ActuatorCommand, BaseState, Link, LinkMeasurement, StateSource};
use pam_station::sim::{realistic, Imperfections, ModelKind, Sim, SimConfig};
use pam_station::vehicle::{Gains, Vehicle};

const HOVER: &str = r#"
name = "hover"
form = "base"
omega = 1.0
ramp = 1.0
duration = 60.0
[x]
offset = 0.0
amplitude = 0.0
[z]
offset = -1.0
amplitude = 0.0
[[arms]]
links = [{ offset_deg = 0.0, amplitude_deg = 0.0 }, { offset_deg = 0.0, amplitude_deg = 0.0 }]
"#;

/// Flies the plan to the hover task, kicks the pitch rate by `kick` [rad/s], and returns the
/// true pitch [rad] at every tick for `span` seconds after the kick.
fn ring_down(v: &Vehicle, g: &Gains, model: ModelKind, kick: f64, span: f64) -> (f64, Vec<f64>) {
    let task = Trajectory::from_toml(HOVER, v).unwrap();
    let plan = Plan::flight(v, task, &Pose::rest(v, 0.0), &PlanParams::default()).unwrap();
    let task_start = plan.task_start();
    let sim = Sim::new(
        v,
        SimConfig {
            model,
            seed: 1,
            without: Imperfections {
                mass_mismatch: true,
                noise: true,
                encoders: true,
                ..Imperfections::default()
            },
            ..SimConfig::default()
        },
    );
    let mut link = SimLink::new(v, sim);
    let mut flight = Flight::new(v.clone(), g.clone(), plan, FlightConfig::default()).unwrap();
    let (mut cmd, mut meas, mut base, mut sample) = (
        ActuatorCommand::default(),
        LinkMeasurement::default(),
        BaseState::default(),
        Sample::empty(),
    );
    let rate = 500.0;
    flight.command(OperatorCommand::Fly, 0.0);
    let mut out = Vec::new();
    let mut kicked_at = None;
    // Settle 8 s in the task's hover, then kick.
    let kick_t = task_start + 8.0;
    let mut tick = 0u64;
    loop {
        let t = tick as f64 / rate;
        if t > kick_t + span {
            break;
        }
        link.advance_to(t);
        let l = link.receive(&mut meas);
        let b = link.latest(&mut base);
        flight.tick(
            t,
            l.then_some(&meas),
            b.then_some(&base),
            LinkStatus::OK,
            &mut cmd,
            &mut sample,
        );
        link.send(&cmd);
        if kicked_at.is_none() && t >= kick_t {
            assert!(
                matches!(flight.phase(), Phase::Plan(_)),
                "still flying at the kick: {:?}",
                flight.phase()
            );
            link.sim_mut().kick(Vector3::new(0.0, kick, 0.0));
            kicked_at = Some(t);
        }
        if kicked_at.is_some() {
            let q = link.truth().world_from_body;
            out.push(q.euler_angles().1);
        }
        tick += 1;
    }
    (1.0 / rate, out)
}

/// Fits `A e^{σt} cos(ωt + φ) + c0 + c1 t` to `y` by a grid over (ω, σ) with the amplitudes
/// solved by least squares, then a finer grid around the best. Returns (f [Hz], σ [1/s]).
fn fit(dt: f64, y: &[f64], f_guess: f64) -> (f64, f64) {
    let n = y.len();
    let yv = DVector::from_column_slice(y);
    let resid = |w: f64, s: f64| -> f64 {
        let a = DMatrix::from_fn(n, 4, |i, j| {
            let t = i as f64 * dt;
            match j {
                0 => (s * t).exp() * (w * t).cos(),
                1 => (s * t).exp() * (w * t).sin(),
                2 => 1.0,
                _ => t,
            }
        });
        match a.clone().svd(true, true).solve(&yv, 1e-12) {
            Ok(c) => (a * c - &yv).norm_squared(),
            Err(_) => f64::INFINITY,
        }
    };
    let (mut w0, mut s0) = (std::f64::consts::TAU * f_guess, 0.0);
    let (mut dw, mut ds) = (0.3 * w0, 3.0);
    for _ in 0..5 {
        let mut best = (f64::INFINITY, w0, s0);
        for i in -6..=6 {
            for j in -6..=6 {
                let w = w0 + dw * i as f64 / 6.0;
                let s = s0 + ds * j as f64 / 6.0;
                let r = resid(w, s);
                if r < best.0 {
                    best = (r, w, s);
                }
            }
        }
        (w0, s0) = (best.1, best.2);
        dw /= 4.0;
        ds /= 4.0;
    }
    (w0 / std::f64::consts::TAU, s0)
}

fn gains(k_r0_p: f64, k_r0_d: f64) -> Gains {
    let v = crate::common::paper();
    let mut g = Gains::from_toml(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/gains/paper.toml"
        ))
        .unwrap(),
        &v,
    )
    .unwrap();
    g.vtol.k_r0_p = [k_r0_p; 3];
    g.vtol.k_r0_d = [k_r0_d; 3];
    g
}

fn config(model: ModelKind) -> LoopConfig {
    let mut c = LoopConfig::ideal(500.0, 250.0);
    if model == ModelKind::Realistic {
        let v = crate::common::paper();
        c.plant.rotor_lag = v.rotors.time_constant;
        c.plant.servo_lag = realistic::SERVO_TIME_CONSTANT;
        c.plant.servo_inner_lag = realistic::SERVO_INNER_TIME_CONSTANT;
        c.plant.servo_integral_rate = realistic::SERVO_INTEGRAL_RATE;
        c.plant.attachment_offset_z = realistic::ATTACHMENT_OFFSET_Z;
        c.latency = realistic::STATE_LATENCY;
    }
    c
}

#[test]
fn predicted_modes_match_the_simulated_ring_down() {
    let v = crate::common::paper();
    let op = OperatingPoint::hover(&v, -1.0, &[0.0, 0.0], FeedForwardMode::Dynamic).unwrap();
    let mut report = String::new();
    for (kp, kd) in [(3.0, 0.3), (3.0, 0.6), (5.0, 0.8)] {
        for model in [ModelKind::Ideal, ModelKind::Realistic] {
            let g = gains(kp, kd);
            let a = analyse(&v, &g, &config(model), &op).unwrap();
            let m = a.dominant().expect("an oscillating mode").clone();
            let span = (6.0 / m.s_re.abs().max(0.2)).clamp(6.0, 24.0);
            let (dt, y) = ring_down(&v, &g, model, 0.3, span);
            // Skip the first half period: the faster modes die out there.
            let skip = ((0.5 / m.frequency_hz) / dt) as usize;
            let (f, sigma) = fit(dt, &y[skip..], m.frequency_hz);
            let line = format!(
                "K_R0 = ({kp}, {kd}) {model}: predicted {:.3} Hz, Re s = {:.3}/s ({}, ζ = {:.4}); simulated {f:.3} Hz, {sigma:.3}/s\n",
                m.frequency_hz, m.s_re, m.name, m.damping
            );
            report.push_str(&line);
            assert!(
                (f - m.frequency_hz).abs() <= 0.05 * m.frequency_hz,
                "frequency off by more than 5 %:\n{report}"
            );
            assert!(
                (sigma - m.s_re).abs() <= 0.2 * m.s_re.abs(),
                "decay rate off by more than 20 %:\n{report}"
            );
        }
    }
    eprintln!("{report}");
}
