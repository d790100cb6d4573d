//! The predicted step response (issue 30, "Tune by looking"): the lifted closed loop of
//! [`super::lifted`], delay included, released from the state that a reference step leaves it
//! in; and the metrics that compare a prediction with a flown response.
//!
//! A step test steps one flat output's reference at once (CONVENTIONS §3: P0's x or z, or a
//! link's absolute angle q_k), the feed-forward that of the hover at the new pose. About that
//! pose the loop is `δẊ = A δX + B δU`, `δU = K δX_measured` ([`super::linearise`]), and the
//! step is its free response from `δX(0) = X_before − X_after`. The measurement latency
//! delays the controller's output (the line of [`Lifted`]): at the step, the line holds what
//! the controller makes of the old state against the new reference, `K δX(0)`, in every slot.
//!
//! Pure: no clock, no I/O.

use super::lifted::Lifted;
use super::{linearise, AnalysisError, Linearised, LoopConfig, OperatingPoint};
use crate::flatness::FeedForwardMode;
use crate::vehicle::{Gains, Vehicle, MAX_LINKS};
use nalgebra::DVector;

/// The band around the target that the settling time counts, as a fraction of the step.
pub const SETTLING_BAND: f64 = 0.05;

/// The zero-phase filter's cutoff for the metrics [Hz]: well above the position and joint
/// loops' bandwidths (about 1 and 3 Hz here), well below the 250–500 Hz sample noise.
pub const METRICS_CUTOFF_HZ: f64 = 10.0;

/// A predicted (or measured) response: times from the step [s] and the stepped output's
/// change from its value before the step (m for x and z, rad for a link angle).
#[derive(Debug, Clone, PartialEq)]
pub struct StepResponse {
    pub t: Vec<f64>,
    pub y: Vec<f64>,
}

/// The hover a step starts from and the step: P0's altitude `z0` [m] (NED), the links'
/// absolute angles `q` [rad], the output (0 = x, 1 = z, 2 + k = link k's absolute angle, as
/// the flight's step test numbers them) and its step `delta` [m or rad].
#[derive(Debug, Clone, PartialEq)]
pub struct StepSpec {
    pub z0: f64,
    pub q: Vec<f64>,
    pub output: usize,
    pub delta: f64,
}

/// The response of the linearised loop (`cfg`: the lags and the latency of the model flown) to
/// `spec`'s step, over `horizon` [s], one sample per lifted period (the arm's command period).
pub fn predict(
    vehicle: &Vehicle,
    gains: &Gains,
    cfg: &LoopConfig,
    spec: &StepSpec,
    horizon: f64,
) -> Result<StepResponse, AnalysisError> {
    let n = vehicle.link_count();
    if spec.output >= 2 + n || spec.output >= 2 + MAX_LINKS {
        return Err(super::bad(
            "output",
            format!("{} is not x, z or one of the {n} link angles", spec.output),
        ));
    }
    if !(spec.delta.is_finite() && horizon.is_finite() && horizon > 0.0) {
        return Err(super::bad(
            "step",
            "the step and the horizon must be finite, the horizon positive",
        ));
    }
    let mode = FeedForwardMode::Dynamic;
    let before = OperatingPoint::hover(vehicle, spec.z0, &spec.q, mode)?;
    let (mut z1, mut q1) = (spec.z0, spec.q.clone());
    match spec.output {
        0 => {}
        1 => z1 += spec.delta,
        o => q1[o - 2] += spec.delta,
    }
    let after = OperatingPoint::hover(vehicle, z1, &q1, mode)?;
    let lin_before = linearise(vehicle, gains, cfg, &before)?;
    let lin = linearise(vehicle, gains, cfg, &after)?;
    // δX(0): where the step leaves the loop, about the new pose. Hover is the same at every x,
    // so an x step is the plant displaced by −Δ. The servos' integrators hold each pose's
    // static load: they start at the old one's and must wind to the new one's.
    let mut dx0 = at_rest(vehicle, cfg, &lin_before) - at_rest(vehicle, cfg, &lin);
    if spec.output == 0 {
        dx0[0] -= spec.delta;
    }
    let lifted = Lifted::new(&lin, cfg);
    let m = lifted.closed_loop()?;
    let nx = lifted.nx;
    let ns = m.nrows();
    let nu = lin.k.nrows();
    let mut s = DVector::zeros(ns);
    s.rows_mut(0, nx).copy_from(&dx0);
    let v0 = &lin.k * &dx0;
    let mut slot = nx;
    while slot + nu <= ns {
        s.rows_mut(slot, nu).copy_from(&v0);
        slot += nu;
    }
    let steps = (horizon / lifted.period).ceil() as usize;
    let mut out = StepResponse {
        t: Vec::with_capacity(steps + 1),
        y: Vec::with_capacity(steps + 1),
    };
    for i in 0..=steps {
        out.t.push(i as f64 * lifted.period);
        out.y
            .push(spec.delta + output_deviation(vehicle, &lin, spec.output, &s));
        s = &m * s;
    }
    if out.y.iter().all(|v| v.is_finite()) {
        Ok(out)
    } else {
        Err(AnalysisError::Singular(
            "the predicted response is not finite".into(),
        ))
    }
}

/// The operating state with each looped servo's integrator at the value that holds the pose
/// (its motor torque the static load: the free coordinates' accelerations zero, in the least
/// squares sense). The integrators enter the dynamics linearly, so A and B do not depend on
/// them ([`super::linearise`] leaves them at 0); the state a step starts from does.
fn at_rest(vehicle: &Vehicle, cfg: &LoopConfig, lin: &Linearised) -> DVector<f64> {
    let layout = &lin.layout;
    let loops = layout.servo_loop.len();
    let mut x = lin.x0.clone();
    if loops == 0 {
        return x;
    }
    let plant = super::plant::PlantModel::new(vehicle, cfg.plant);
    let rows: Vec<usize> = layout.free.iter().map(|&i| layout.rate(i)).collect();
    let accel = |x: &DVector<f64>| {
        let dx = super::dynamics(&plant, layout, x, &lin.u0);
        DVector::from_iterator(rows.len(), rows.iter().map(|&r| dx[r]))
    };
    let first = layout.servo() + loops;
    let a0 = accel(&x);
    // Linear in the integrators: one column per integrator, from a unit change of it.
    let mut j = nalgebra::DMatrix::zeros(rows.len(), loops);
    for i in 0..loops {
        let mut xi = x.clone();
        xi[first + i] += 1.0;
        j.set_column(i, &(accel(&xi) - &a0));
    }
    if let Ok(held) = j.svd(true, true).solve(&(-a0), 1e-12) {
        if held.iter().all(|v| v.is_finite()) {
            for i in 0..loops {
                x[first + i] = held[i];
            }
        }
    }
    x
}

/// The stepped output's deviation from its new reference in the lifted state `s`: x, z, or
/// link k's absolute angle θ0 + Σ θ (CONVENTIONS §1), linear in the relative angles.
fn output_deviation(vehicle: &Vehicle, lin: &Linearised, output: usize, s: &DVector<f64>) -> f64 {
    match output {
        0 | 1 => s[output],
        o => {
            let n = lin.layout.nq - 3;
            let theta: Vec<f64> = (0..n).map(|j| s[3 + j]).collect();
            let mut q = [0.0; MAX_LINKS];
            vehicle.absolute_from_relative(s[2], &theta, &mut q[..n]);
            q[o - 2]
        }
    }
}

/// Rise time, overshoot and settling time of a response to a step of `delta`, as the
/// operator reads them (issue 30): taken on the response filtered without phase lag
/// ([`zero_phase`]), so that noise does not pass for overshoot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepMetrics {
    /// From 10 % to 90 % of the step [s]; `None` until the response has reached 90 %.
    pub rise_time: Option<f64>,
    /// The peak beyond the target, as a fraction of the step (0 without overshoot).
    pub overshoot: f64,
    /// From the step to the last instant outside ±[`SETTLING_BAND`] of the step around the
    /// target [s]; `None` if the response is outside the band at its end.
    pub settling_time: Option<f64>,
}

/// The metrics of `y(t)` (the output's change since the step, `t` from the step) for a step of
/// `delta`, after [`zero_phase`] at [`METRICS_CUTOFF_HZ`].
pub fn metrics(t: &[f64], y: &[f64], delta: f64) -> StepMetrics {
    let smooth = zero_phase(t, y, METRICS_CUTOFF_HZ);
    raw_metrics(t, &smooth, delta)
}

/// The metrics of `y(t)` as given (no filter).
pub fn raw_metrics(t: &[f64], y: &[f64], delta: f64) -> StepMetrics {
    let size = delta.abs();
    if !(size > 0.0) || t.is_empty() {
        return StepMetrics {
            rise_time: None,
            overshoot: 0.0,
            settling_time: None,
        };
    }
    // The fraction of the step reached.
    let frac = |v: f64| v * delta.signum() / size;
    let first = |level: f64| {
        t.iter()
            .zip(y)
            .find(|(_, v)| frac(**v) >= level)
            .map(|(t, _)| *t)
    };
    let peak = y.iter().map(|v| frac(*v)).fold(f64::NEG_INFINITY, f64::max);
    let outside = |v: &f64| (frac(*v) - 1.0).abs() > SETTLING_BAND;
    let settling_time = match y.iter().rposition(outside) {
        None => Some(t[0]),
        Some(i) if i + 1 < t.len() => Some(t[i + 1]),
        Some(_) => None,
    };
    StepMetrics {
        rise_time: first(0.1).zip(first(0.9)).map(|(a, b)| b - a),
        overshoot: (peak - 1.0).max(0.0),
        settling_time,
    }
}

/// `y(t)` low-passed forward then backward by a first-order filter of cutoff `cutoff_hz`: the
/// two passes' phase lags cancel (a zero-phase filter), so a peak stays where it was. Samples
/// may be unevenly spaced; the filter starts and ends at the first and last sample (no
/// transient at either end).
pub fn zero_phase(t: &[f64], y: &[f64], cutoff_hz: f64) -> Vec<f64> {
    let n = t.len().min(y.len());
    let mut out: Vec<f64> = y[..n].to_vec();
    if n < 2 || !(cutoff_hz > 0.0) {
        return out;
    }
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
    let gain = |dt: f64| 1.0 - (-(dt.abs()) / tau).exp();
    for i in 1..n {
        out[i] = out[i - 1] + gain(t[i] - t[i - 1]) * (out[i] - out[i - 1]);
    }
    for i in (0..n - 1).rev() {
        out[i] = out[i + 1] + gain(t[i + 1] - t[i]) * (out[i] - out[i + 1]);
    }
    out
}

/// Whether a measured response disagrees with its prediction, in words: `None` when they
/// agree (rise and settling times within 30 % or 50 ms, overshoot within 10 % of the step).
pub fn disagreement(predicted: &StepMetrics, measured: &StepMetrics) -> Option<String> {
    let mut what = Vec::new();
    let time = |name: &str, p: Option<f64>, m: Option<f64>, what: &mut Vec<String>| match (p, m) {
        (Some(p), Some(m)) if (m - p).abs() > (0.3 * p).max(0.05) => {
            what.push(format!("{name} {m:.2} s against {p:.2} s predicted"))
        }
        (Some(p), None) => what.push(format!("{name} not reached (predicted {p:.2} s)")),
        (None, Some(m)) => what.push(format!("{name} {m:.2} s, where none was predicted")),
        _ => {}
    };
    time(
        "rise time",
        predicted.rise_time,
        measured.rise_time,
        &mut what,
    );
    if (measured.overshoot - predicted.overshoot).abs() > 0.1 {
        what.push(format!(
            "overshoot {:.0} % against {:.0} % predicted",
            measured.overshoot * 100.0,
            predicted.overshoot * 100.0
        ));
    }
    time(
        "settling time",
        predicted.settling_time,
        measured.settling_time,
        &mut what,
    );
    if what.is_empty() {
        None
    } else {
        Some(format!(
            "the flight disagrees with the prediction ({}): the model is wrong about this \
             vehicle, and identification (`pam-station identify`) may help",
            what.join("; ")
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metrics_of_a_second_order_step() {
        // ζ = 0.5, ω = 2π: overshoot exp(−πζ/√(1−ζ²)) = 16.3 %.
        let (zeta, w) = (0.5_f64, 2.0 * std::f64::consts::PI);
        let wd = w * (1.0 - zeta * zeta).sqrt();
        let t: Vec<f64> = (0..=5000).map(|i| i as f64 * 1e-3).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|t| {
                let e = (-zeta * w * t).exp();
                0.2 * (1.0
                    - e * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin()))
            })
            .collect();
        let m = raw_metrics(&t, &y, 0.2);
        let want = (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        assert!(
            (m.overshoot - want).abs() < 1e-3,
            "{} vs {want}",
            m.overshoot
        );
        // The 5 % settling time of the envelope, ln(1/(0.05 √(1−ζ²)))/(ζω) = 1.00 s, is an
        // upper bound; the response itself leaves the band at a crossing before it.
        let ts = m.settling_time.unwrap();
        assert!(ts > 0.6 && ts <= 1.01, "{ts}");
        // Rise time 10–90 % ≈ 1.64/ω for ζ = 0.5.
        let rise = m.rise_time.unwrap();
        assert!((rise - 1.64 / w).abs() < 0.005, "{rise}");
        // Downwards: the same numbers.
        let down: Vec<f64> = y.iter().map(|v| -v).collect();
        assert_eq!(raw_metrics(&t, &down, -0.2), m);
    }

    #[test]
    fn the_zero_phase_filter_keeps_the_peak_in_place_and_removes_noise() {
        let t: Vec<f64> = (0..=2000).map(|i| i as f64 * 2e-3).collect();
        let bump = |t: f64| (-(t - 2.0).powi(2) / (2.0 * 0.2 * 0.2)).exp();
        // Deterministic "noise" at 125 Hz, 5 % of the bump.
        let y: Vec<f64> = t
            .iter()
            .map(|t| bump(*t) + 0.05 * (2.0 * std::f64::consts::PI * 125.0 * t).sin())
            .collect();
        let s = zero_phase(&t, &y, 10.0);
        let peak = |v: &[f64]| {
            v.iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| t[i])
                .unwrap()
        };
        assert!((peak(&s) - 2.0).abs() < 0.01, "peak moved to {}", peak(&s));
        let worst = t
            .iter()
            .zip(&s)
            .map(|(t, v)| (v - bump(*t)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.01, "residual {worst}");
    }

    #[test]
    fn a_z_step_on_the_ideal_loop_is_the_second_order_of_its_pd() {
        // With ideal actuators and no latency, hover's vertical motion is the whole vehicle's
        // M δz̈ = −K^P δz − K^D δż (eq. 3): a second-order response, whatever the arm does.
        let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml"))
            .expect("the paper's vehicle");
        let g = Gains::from_toml(include_str!("../../assets/gains/paper.toml"), &v)
            .expect("Table I's gains");
        let cfg = LoopConfig::ideal(500.0, 250.0);
        let spec = StepSpec {
            z0: -1.0,
            q: vec![0.0; 2],
            output: 1,
            delta: 0.05,
        };
        let p = predict(&v, &g, &cfg, &spec, 5.0).expect("a prediction");
        let m = v.total_mass();
        let (kp, kd) = (g.vtol.k_p0_p[2], g.vtol.k_p0_d[2]);
        let w = (kp / m).sqrt();
        let zeta = kd / (2.0 * (kp * m).sqrt());
        assert!(
            zeta < 1.0,
            "ζ = {zeta}: the formula below is the underdamped one"
        );
        let wd = w * (1.0 - zeta * zeta).sqrt();
        let exact = |t: f64| {
            0.05 * (1.0
                - (-zeta * w * t).exp()
                    * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin()))
        };
        let worst =
            p.t.iter()
                .zip(&p.y)
                .map(|(t, y)| (y - exact(*t)).abs())
                .fold(0.0, f64::max);
        // The sampled loop (a 2 ms zero-order hold on a 0.44 Hz mode) is within 1 % of it.
        assert!(worst < 0.01 * 0.05, "worst deviation {worst} m");
        assert!(
            (p.y.last().copied().unwrap_or(0.0) - 0.05).abs() < 1e-4,
            "settles on the step"
        );
    }

    #[test]
    fn a_link_step_with_latency_settles_on_the_step_and_later_than_without() {
        let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml"))
            .expect("the paper's vehicle");
        let g = Gains::from_toml(include_str!("../../assets/gains/paper-robust.toml"), &v)
            .expect("the designed gains");
        let spec = StepSpec {
            z0: -1.0,
            q: vec![0.0; 2],
            output: 2,
            delta: 10f64.to_radians(),
        };
        let ideal = LoopConfig::ideal(500.0, 250.0);
        let mut late = ideal;
        late.latency = 0.02;
        let a = predict(&v, &g, &ideal, &spec, 5.0).expect("a prediction");
        let b = predict(&v, &g, &late, &spec, 5.0).expect("a prediction");
        for r in [&a, &b] {
            let end = r.y.last().copied().unwrap_or(0.0);
            assert!(
                (end - spec.delta).abs() < 1e-3 * spec.delta,
                "ends at {end}"
            );
            assert!(r.y[0].abs() < 1e-9, "starts where it was: {}", r.y[0]);
        }
        // A delayed loop cannot rise sooner.
        let (ma, mb) = (
            raw_metrics(&a.t, &a.y, spec.delta),
            raw_metrics(&b.t, &b.y, spec.delta),
        );
        let first = |r: &StepResponse| {
            r.t.iter()
                .zip(&r.y)
                .find(|(_, y)| **y >= 0.1 * spec.delta)
                .map(|(t, _)| *t)
                .unwrap_or(f64::INFINITY)
        };
        assert!(first(&b) >= first(&a), "{ma:?} vs {mb:?}");
    }

    #[test]
    fn a_disagreement_is_said_and_an_agreement_is_not() {
        let p = StepMetrics {
            rise_time: Some(0.5),
            overshoot: 0.1,
            settling_time: Some(1.5),
        };
        assert_eq!(disagreement(&p, &p), None);
        let slow = StepMetrics {
            rise_time: Some(0.9),
            ..p
        };
        let said = disagreement(&p, &slow).unwrap();
        assert!(said.contains("rise time 0.90 s against 0.50 s") && said.contains("identif"));
    }
}
