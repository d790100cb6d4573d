//! Identification of the mass properties from an identification flight (`pam-station identify`,
//! `docs/identification.md`): the calibration flown on the simulated vehicle, the estimates
//! against the plant's truth, and the identified-parameters file's refusals.

use crate::common::{bin, run, scratch_in, stderr};
use pam_station::link::StatePath;
use pam_station::sim::{Imperfections, ModelKind};
use pam_station::station::identify::{
    self, IdentificationEnd, IdentificationOutcome, IdentificationSpec,
};
use pam_station::station::{self, LinkChoice};
use std::path::PathBuf;

fn calibrate(model: ModelKind, seed: u64) -> IdentificationOutcome {
    calibrate_on(model, seed, StatePath::Sim, StatePath::Sim, None)
}

/// The identification flight on `state`, flying the excitation designed for `excitation`'s
/// state path (its hold and heave).
fn calibrate_on(
    model: ModelKind,
    seed: u64,
    state: StatePath,
    excitation: StatePath,
    record: Option<PathBuf>,
) -> IdentificationOutcome {
    let (vehicle, vsource) = station::load_vehicle(None).unwrap();
    let (gains, gsource) = station::load_gains(None, &vehicle, &vsource).unwrap();
    let spec = IdentificationSpec {
        task: identify::excitation(&vehicle, excitation),
        vehicle,
        vehicle_source: vsource,
        gains,
        gains_source: gsource,
        site: station::load_site(None).unwrap(),
        choice: LinkChoice::Sim {
            model,
            seed,
            state,
            without: Imperfections::default(),
            physics_rate: None,
        },
        joints: Vec::new(),
        record,
    };
    match identify::fly_identification(spec, |_| {}).expect("the calibration flies") {
        IdentificationEnd::Done(o) => *o,
        IdentificationEnd::Failsafe(why) => panic!("{why}"),
    }
}

/// Errors against the truth: total mass [relative], attachment offset [m] (worst component),
/// link first moments [relative to their norm] (worst link).
fn errors(o: &IdentificationOutcome) -> (f64, f64, f64) {
    let p = &o.identification.properties;
    let t = o.truth.as_ref().expect("a simulated vehicle has a truth");
    let mass = (p.total_mass.value[0] - t.total_mass).abs() / t.total_mass;
    let a = p.arms[0].attachment.value;
    let ta = t.attachments[0];
    let offset = (a[0] - ta[0]).abs().max((a[1] - ta[1]).abs());
    let md = p.arms[0]
        .links
        .iter()
        .zip(&t.link_first_moments)
        .map(|(l, tm)| {
            let v = l.first_moment.value;
            (v[0] - tm[0]).hypot(v[1] - tm[1]) / tm[0].hypot(tm[1])
        })
        .fold(0.0, f64::max);
    (mass, offset, md)
}

#[test]
fn the_ideal_model_s_calibration_recovers_the_vehicle_file() {
    // Exact actuators and state: what is left is the filter's and the sampling's error.
    let o = calibrate(ModelKind::Ideal, 1);
    let (mass, offset, md) = errors(&o);
    assert!(mass < 1e-4, "mass error {mass:.2e}");
    assert!(offset < 2e-4, "offset error {offset:.2e} m");
    assert!(md < 2e-3, "first-moment error {md:.2e}");
    assert!(o.identification.properties.all_identified());
}

#[test]
fn the_realistic_calibration_meets_the_targets_on_the_largest_mismatch() {
    // Seed 2: the total mass 53.6 g above the file's, the largest of compare's seeds.
    let o = calibrate(ModelKind::Realistic, 2);
    let (mass, offset, md) = errors(&o);
    let p = &o.identification.properties;
    assert!(p.all_identified(), "{:?}", p.not_identified());
    assert!(mass < 0.005, "mass error {:.3} %", mass * 100.0);
    assert!(offset < 0.005, "offset error {:.1} mm", offset * 1e3);
    assert!(md < 0.03, "first-moment error {:.2} %", md * 100.0);
    // The plant's latency is 5 ms: the search finds it within a millisecond or two.
    let l = o.identification.latency;
    assert!((0.003..=0.008).contains(&l), "latency {l}");
}

/// Issue 27: on the real chain (simulated mocap + IMU through the UKF) seed 2's identification
/// flight (the chain's 60 s hold) identifies everything. With the measured state's 25 s hold and
/// default kernel, link 1_1's first moment was left unidentified (σ 1.67 % of it, 1.5 % needed):
/// the UKF's position error is coloured, in the band of the regressor's second derivative, and
/// the chain's wider kernel keeps it out. The refusal names the quantity, its σ, the condition
/// number and what would help.
#[test]
fn the_chain_calibration_identifies_the_largest_mismatch() {
    let dir = std::env::temp_dir().join(format!("pam-chain-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("seed2.rec");
    let o = calibrate_on(
        ModelKind::Realistic,
        2,
        StatePath::Mocap,
        StatePath::Mocap,
        None,
    );
    let p = &o.identification.properties;
    assert!(p.all_identified(), "{:?}", p.not_identified());
    let (mass, offset, md) = errors(&o);
    assert!(mass < 0.005, "mass error {:.3} %", mass * 100.0);
    assert!(md < 0.03, "first-moment error {:.2} %", md * 100.0);
    // The UKF's position error follows the base's acceleration, which the force equation cannot
    // tell from the offset's moment: the offset comes out 5–7 mm short on this chain
    // (docs/identification.md).
    assert!(offset < 0.01, "offset error {:.1} mm", offset * 1e3);

    // The measured state's shorter excitation (25 s hold) on the chain, with the measured
    // state's narrower kernel: refused, and the refusal says why and what would help.
    let _ = calibrate_on(
        ModelKind::Realistic,
        2,
        StatePath::Mocap,
        StatePath::Sim,
        Some(rec.clone()),
    );
    let (vehicle, _) = station::load_vehicle(None).unwrap();
    let record = pam_station::telemetry::read_record_file(&rec).unwrap();
    let choice = LinkChoice::Sim {
        model: ModelKind::Realistic,
        seed: 2,
        state: StatePath::Mocap,
        without: Imperfections::default(),
        physics_rate: None,
    };
    let (lag, latencies) = identify::link_timing(&choice, &vehicle);
    assert_eq!(
        identify::estimator_options(&choice).filter_sigma,
        identify::CHAIN_FILTER_SIGMA
    );
    let narrow = identify::identify_record(
        &record,
        &vehicle,
        lag,
        &latencies,
        &pam_station::identification::Options::default(),
    )
    .unwrap();
    assert!(!narrow.properties.all_identified());
    let why = identify::unidentified_report(&narrow);
    for needle in [
        "link 1_1 first moment: σ = ",
        " g·m exceeds the ",
        "condition number 1.",
        "a longer or richer excitation would help",
    ] {
        assert!(why.contains(needle), "`{needle}` in: {why}");
    }
}

fn scratch(name: &str, text: &str) -> PathBuf {
    scratch_in("identify", name, text)
}

const GOOD: &str = r#"vehicle = "paper-2dof"
source = "sim realistic seed 1"
date = "2026-12-18T00:00:00Z"
total_mass_kg = 1.5661
total_mass_std_kg = 0.0004
condition_number = 12.0

[[arms]]
attachment_m = [0.0003, 0.0597]
attachment_std_m = [0.0004, 0.0005]

[[arms.links]]
mass_kg = 0.1431
first_moment_kg_m = [0.0001, 0.02075]
first_moment_std_kg_m = [0.00005, 0.00006]

[[arms.links]]
mass_kg = 0.1262
first_moment_kg_m = [-0.00002, 0.01578]
first_moment_std_kg_m = [0.00003, 0.00004]
"#;

#[test]
fn an_identified_file_is_applied_and_recorded() {
    let f = scratch("good.toml", GOOD);
    let rec = scratch("good.rec", "");
    let o = run(&[
        "fly",
        "-t",
        "a",
        "--duration",
        "1",
        "--model",
        "realistic",
        "--identified",
        f.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    assert!(
        text.contains(&format!("# identified_file: {}", f.display()))
            && text.contains("# identified: total_mass_kg = 1.5661"),
        "{}",
        &text[..2000.min(text.len())]
    );
    let o = run(&[
        "fly",
        "-t",
        "a",
        "--duration",
        "1",
        "--no-identified",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    assert!(text.contains("# identified_file: none"));
}

#[test]
fn an_identified_file_for_another_vehicle_or_with_nan_is_refused_naming_the_field() {
    for (name, text, field) in [
        (
            "other.toml",
            GOOD.replace("\"paper-2dof\"", "\"dual-3dof\""),
            "field `vehicle`",
        ),
        (
            "nan.toml",
            GOOD.replace("total_mass_kg = 1.5661", "total_mass_kg = nan"),
            "field `total_mass_kg`",
        ),
        (
            "range.toml",
            GOOD.replace("mass_kg = 0.1262", "mass_kg = 1.262"),
            "field `arms[0].links[1].mass_kg`",
        ),
        (
            "offset.toml",
            GOOD.replace("[0.0003, 0.0597]", "[0.0003, 5.97]"),
            "field `arms[0].attachment_m[1]`",
        ),
    ] {
        let f = scratch(name, &text);
        let o = run(&[
            "fly",
            "-t",
            "a",
            "--duration",
            "1",
            "--identified",
            f.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(&f.display().to_string()) && e.contains(field),
            "{name}: {e}"
        );
        assert_eq!(e.trim().lines().count(), 1, "{name}: one line: {e}");
    }
}

#[test]
fn an_infeasible_excitation_is_refused_before_flying_and_writes_no_file() {
    let t = scratch(
        "wild.toml",
        r#"name = "wild"
form = "base"
omega = 9.0
ramp = 1.0
duration = 5.0
[x]
offset = 0.0
amplitude = 0.6
[z]
offset = -1.0
amplitude = 0.0
[[arms]]
links = [ { offset_deg = 0.0, amplitude_deg = 80.0 }, { offset_deg = 0.0, amplitude_deg = 90.0 } ]
"#,
    );
    let out = t.with_file_name("wild-identified.toml");
    let o = run(&[
        "identify",
        "--excitation",
        t.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("fails its feasibility check"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
}

#[test]
fn a_hover_calibration_reports_what_it_cannot_identify_and_writes_no_file() {
    let t = scratch(
        "still.toml",
        r#"name = "still"
form = "base"
omega = 1.0
ramp = 1.0
duration = 6.0
[x]
offset = 0.0
amplitude = 0.0
[z]
offset = -1.0
amplitude = 0.0
[[arms]]
links = [ { offset_deg = 0.0, amplitude_deg = 0.0 }, { offset_deg = 0.0, amplitude_deg = 0.0 } ]
"#,
    );
    let out = t.with_file_name("still-identified.toml");
    let o = run(&[
        "identify",
        "--excitation",
        t.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("no file was written") && e.contains("link 1_2 first moment"),
        "{e}"
    );
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(json["identified"], false, "{json}");
    // The mass is still identified from the hover: within 0.5 % of the plant's (seed 1:
    // 1.9 g under the file's 1568 g).
    let m = json["total_mass_kg"].as_f64().unwrap();
    let truth = json["truth"]["total_mass_kg"].as_f64().unwrap();
    assert!((m - truth).abs() < 0.005 * truth, "{json}");
    let not: Vec<String> = serde_json::from_value(json["not_identified"].clone()).unwrap();
    assert!(not.iter().all(|s| !s.starts_with("total mass")), "{not:?}");
    assert!(!out.exists());
}

/// `compare --three-ways` (issue 17, item 6) with the designed gains, realistic model, seeds
/// 1–5: "as the paper" keeps the mass mismatch's height offset (Δm·g/K^P_p0: dynamic P0 errors of
/// 21–23 mm); "identified" (each seed identified first, as `--identify`) loses it (below 10 mm;
/// measured 2–4 mm); "identified + compensated" (the thrust estimate and the servo lead) meets
/// the issue's targets on the dynamic mode's end-effector error, ≤ 7 / 11 / 9 mm on (a) / (b) /
/// (c) (measured 3.7 / 3.3 / 6.8 mm). The paper's orderings hold in all three.
#[test]
fn compare_three_ways_loses_the_height_offset_and_meets_the_targets() {
    let out = bin()
        .args([
            "compare",
            "--model",
            "realistic",
            "--gains",
            "assets/gains/paper-robust.toml",
            "--three-ways",
            "--json",
            "--quiet",
        ])
        .output()
        .expect("compare runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("compare --json prints JSON");
    let ways = json["three_ways"].as_array().expect("three tables");
    let names: Vec<&str> = ways.iter().filter_map(|w| w["name"].as_str()).collect();
    assert_eq!(
        names,
        ["as the paper", "identified", "identified + compensated"]
    );
    let dynamic = |w: &serde_json::Value, key: &str| -> Vec<f64> {
        let rows = w["rows"].as_array().expect("rows");
        ["a", "b", "c"]
            .iter()
            .map(|t| {
                rows.iter()
                    .find(|r| r["trajectory"] == *t && r["feedforward"] == "dynamic")
                    .and_then(|r| r[key].as_f64())
                    .unwrap_or(f64::NAN)
            })
            .collect()
    };
    for w in ways {
        let o = &w["orderings"];
        assert_eq!(
            o["dynamic_best"],
            serde_json::json!([true, true, true]),
            "{w}"
        );
        assert_eq!(o["static_beats_minimal_on_a"], true, "{w}");
        assert_eq!(o["minimal_beats_static_on_b"], true, "{w}");
        eprintln!(
            "{}: dynamic EE {:?} mm, P0 {:?} mm",
            w["name"],
            dynamic(w, "ee_error_mean_m")
                .iter()
                .map(|v| v * 1e3)
                .collect::<Vec<_>>(),
            dynamic(w, "com_error_mean_m")
                .iter()
                .map(|v| v * 1e3)
                .collect::<Vec<_>>()
        );
    }
    let (paper, identified, compensated) = (&ways[0], &ways[1], &ways[2]);
    assert_eq!(
        (
            paper["identified"].as_bool(),
            identified["identified"].as_bool()
        ),
        (Some(false), Some(true))
    );
    assert_eq!(compensated["thrust_estimator"], true);
    assert_eq!(compensated["lag_compensation"], "servo");
    for p0 in dynamic(paper, "com_error_mean_m") {
        assert!(p0 > 15e-3, "as the paper: P0 error {p0} m");
    }
    for p0 in dynamic(identified, "com_error_mean_m") {
        assert!(p0 < 10e-3, "identified: P0 error {p0} m");
    }
    let ee = dynamic(compensated, "ee_error_mean_m");
    for (e, target) in ee.iter().zip([7e-3, 11e-3, 9e-3]) {
        assert!(
            *e <= target,
            "identified + compensated: EE {ee:?} m against ≤ 7 / 11 / 9 mm"
        );
    }
}
