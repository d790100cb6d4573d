use super::*;
use crate::station::{assets, stability};

fn load(gains: &str) -> (Vehicle, Gains) {
    let (v, src) = assets::load_vehicle(None).unwrap();
    let (g, _) = assets::load_gains(Some(std::path::Path::new(gains)), &v, &src).unwrap();
    (v, g)
}

fn hover(v: &Vehicle) -> OperatingPoint {
    OperatingPoint::hover(
        v,
        -1.0,
        &vec![0.0; v.link_count()],
        FeedForwardMode::Dynamic,
    )
    .unwrap()
}

fn realistic(v: &Vehicle, latency: f64) -> LoopConfig {
    let mut c = stability::loop_config(
        v,
        crate::sim::ModelKind::Realistic,
        crate::link::StatePath::Sim,
    );
    c.latency = latency;
    c
}

#[test]
fn table_one_loses_its_pitch_mode_to_the_lags_and_the_latency() {
    // CONVENTIONS §2: ζ ≈ 0.05–0.08 without lags, ≈ 0.007 with the rotors' lag, slightly
    // negative with 5 ms of latency, at about 1.04 Hz.
    let (v, g) = load("assets/gains/paper.toml");
    let op = hover(&v);
    let ideal = analyse(&v, &g, &LoopConfig::ideal(500.0, 250.0), &op).unwrap();
    let lags = analyse(&v, &g, &realistic(&v, 0.0), &op).unwrap();
    let late = analyse(&v, &g, &realistic(&v, 0.005), &op).unwrap();
    let (a, b, c) = (
        ideal.dominant().unwrap(),
        lags.dominant().unwrap(),
        late.dominant().unwrap(),
    );
    for m in [a, b, c] {
        assert!(m.name.contains("pitch"), "{}", m.name);
        assert!(
            (m.frequency_hz - 1.04).abs() < 0.03,
            "{} Hz",
            m.frequency_hz
        );
    }
    assert!(ideal.stable && lags.stable && !late.stable);
    assert!(a.damping > 0.03 && a.damping < 0.12, "{}", a.damping);
    assert!(b.damping > 0.0 && b.damping < 0.02, "{}", b.damping);
    assert!(c.damping < 0.0 && c.damping > -0.01, "{}", c.damping);
    // The loaded inertia the issue measured: 0.061 kg m² with the offset.
    assert!((late.locked_pitch_inertia - 0.061).abs() < 0.002);
    assert_eq!(late.delay_margin, 0.0);
    assert!(late.verdict().unwrap().contains("unstable"));
}

#[test]
fn the_delay_margin_is_where_a_latency_sweep_loses_stability() {
    let (v, g) = load("assets/gains/paper-robust.toml");
    let op = hover(&v);
    let base = 0.005;
    let a = analyse(&v, &g, &realistic(&v, base), &op).unwrap();
    let dm = a.delay_margin;
    assert!(dm.is_finite() && dm > 0.03, "{dm}");
    // Exact whole-step latencies: stable 4 ms (one lifted period) short of the margin,
    // unstable 4 ms past it.
    let rho = |extra: f64| spectral_radius(&v, &g, &realistic(&v, base + extra), &op).unwrap();
    assert!(rho(dm - 0.004) < 1.0, "{}", rho(dm - 0.004));
    assert!(rho(dm + 0.004) > 1.0, "{}", rho(dm + 0.004));
}

#[test]
fn the_robust_gains_meet_the_design_targets_on_every_scenario() {
    let (v, g) = load("assets/gains/paper-robust.toml");
    let op = hover(&v);
    for s in stability::design_scenarios(&v) {
        let a = analyse(&v, &g, &s.config, &op).unwrap();
        let z = a.modes.iter().map(|m| m.damping).fold(1.0, f64::min);
        assert!(z >= 0.3, "{}: ζ = {z}", s.name);
        if s.needs_delay_margin {
            assert!(a.delay_margin >= 0.03, "{}: {}", s.name, a.delay_margin);
        }
    }
    // K^P_p0 never below Table I's.
    let (_, t1) = load("assets/gains/paper.toml");
    for k in 0..3 {
        assert!(g.vtol.k_p0_p[k] >= t1.vtol.k_p0_p[k]);
    }
}

#[test]
fn table_one_position_gain_margin_explains_the_crash_at_20() {
    // Raising K^P_p0 x from 12 to 20 crashed the vehicle: its upper gain margin is below 20/12.
    let (v, g) = load("assets/gains/paper.toml");
    let op = hover(&v);
    let m = margins(&v, &g, &LoopConfig::ideal(500.0, 250.0), &op).unwrap();
    let x = m.loops.iter().find(|l| l.name == "position x").unwrap();
    assert!(x.upper > 1.0 && x.upper < 20.0 / 12.0, "{}", x.upper);
    // Halving the attitude gains destabilises the pitch loop: a lower margin exists.
    let p = m.loops.iter().find(|l| l.name == "pitch").unwrap();
    assert!(p.lower > 0.5 && p.lower < 1.0, "{}", p.lower);
    assert!(m.inertia_factor > 1.0 && m.inertia_factor < 3.0);
}

#[test]
fn bad_numbers_name_their_field() {
    let (v, mut g) = load("assets/gains/paper.toml");
    let op = hover(&v);
    g.vtol.k_r0_d[1] = f64::NAN;
    let e = analyse(&v, &g, &LoopConfig::ideal(500.0, 250.0), &op).unwrap_err();
    assert!(e.to_string().contains("vtol.k_r0_d[1]"), "{e}");
    let (_, g) = load("assets/gains/paper.toml");
    let mut c = LoopConfig::ideal(500.0, 250.0);
    c.latency = f64::NAN;
    let e = analyse(&v, &g, &c, &op).unwrap_err();
    assert!(e.to_string().contains("latency_s"), "{e}");
    c = LoopConfig::ideal(500.0, 300.0);
    let e = analyse(&v, &g, &c, &op).unwrap_err();
    assert!(e.to_string().contains("arm_rate_hz"), "{e}");
}
