use super::*;
use crate::station::assets;

fn paper() -> (Vehicle, Gains) {
    let (v, src) = assets::load_vehicle(None).unwrap();
    let (g, _) = assets::load_gains(
        Some(std::path::Path::new("assets/gains/paper.toml")),
        &v,
        &src,
    )
    .unwrap();
    (v, g)
}

fn realistic(latency: f64) -> LoopConfig {
    let mut c = LoopConfig::ideal(500.0, 250.0);
    c.plant.rotor_lag = 0.02;
    c.plant.servo_lag = 0.02;
    c.plant.servo_inner_lag = 0.002;
    c.plant.servo_integral_rate = 5.0;
    c.plant.attachment_offset_z = 0.06;
    c.latency = latency;
    c
}

#[test]
fn print_table_one() {
    let (v, g) = paper();
    let op = OperatingPoint::hover(&v, -1.0, &[0.0, 0.0], FeedForwardMode::Dynamic).unwrap();
    for (name, cfg) in [
        ("ideal", LoopConfig::ideal(500.0, 250.0)),
        ("lags", realistic(0.0)),
        ("lags+5ms", realistic(0.005)),
    ] {
        let a = analyse(&v, &g, &cfg, &op).unwrap();
        eprintln!(
            "{name}: stable {} dm {:.4} J {:.4}",
            a.stable, a.delay_margin, a.locked_pitch_inertia
        );
        for m in &a.modes {
            eprintln!(
                "  {:>16} {:?} f {:.3} Hz zeta {:.4} re {:.3}",
                m.name, m.kind, m.frequency_hz, m.damping, m.s_re
            );
        }
    }
}
