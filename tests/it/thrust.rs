//! The online thrust estimate in flight (issue 17, item 3): a payload grasped in hover
//! (`--fault payload@T:KG`) on the realistic model. With the estimator the height error returns
//! within 5 mm in under 5 s; without it the PD of eq. (3) keeps its offset Δm·g/K^P_p0.

use crate::common::num;
use pam_station::telemetry::{read_record_file, Record};
use std::process::Command;

fn pam(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_pam-station"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run pam-station");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The payload [kg] and when it is grasped [s since the start of the flight].
const PAYLOAD: f64 = 0.1;
const GRASP_AT: f64 = 20.0;
/// K^P_p0 along z of the default gains (assets/gains/paper-robust.toml) [N/m].
const K_P_Z: f64 = 12.0;

/// Flies 40 s of hover at 1 m with the arm down, the payload grasped at [`GRASP_AT`], and
/// returns the record.
fn hover_with_payload(dir: &std::path::Path, estimator: &str) -> Record {
    let hover = dir.join("hover.toml");
    std::fs::write(
        &hover,
        "name = \"hover\"\nomega = 1.0\nramp = 1.0\nduration = 40.0\n[x]\noffset = 0.0\namplitude = 0.0\n\
         [z]\noffset = -1.0\namplitude = 0.0\n[[arms]]\nlinks = [{ offset_deg = 0.0, amplitude_deg = 0.0 }, \
         { offset_deg = 0.0, amplitude_deg = 0.0 }]\n",
    )
    .unwrap();
    let rec = dir.join(format!("payload-{estimator}.rec"));
    let fault = format!("payload@{GRASP_AT}:{PAYLOAD}");
    let (code, out, err) = pam(&[
        "fly",
        "--json",
        "-t",
        hover.to_str().unwrap(),
        "--model",
        "realistic",
        "--seed",
        "1",
        "--fault",
        &fault,
        "--thrust-estimator",
        estimator,
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(0), "{out} {err}");
    assert_eq!(num(&out, "allocations"), 0.0, "{out}");
    let r = read_record_file(&rec).unwrap();
    assert_eq!(r.meta("thrust_estimator"), Some(estimator));
    assert_eq!(r.meta("faults"), Some(fault.as_str()));
    r
}

/// (time [s], true height error z0 − z0^d [m], estimated mass [kg]) of every tick of the task.
fn task_rows(r: &Record) -> Vec<(f64, f64, f64)> {
    let (t, z, zd, m) = (
        r.values("t").unwrap(),
        r.values("true_z0").unwrap(),
        r.values("z0_d").unwrap(),
        r.values("thrust_mass_kg").unwrap(),
    );
    (0..r.len())
        .filter(|&k| r.text("phase", k) == Some("task"))
        .map(|k| (t[k], z[k] - zd[k], m[k]))
        .collect()
}

#[test]
fn a_payload_step_is_compensated_within_5_s_and_stays_without_the_estimator() {
    let dir = std::env::temp_dir().join(format!("pam-thrust-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The plant's mass with the payload: the file's 1.568 kg, seed 1's mismatch (−1.9 g).
    let m_true = 1.568 - 0.0019 + PAYLOAD;
    for estimator in ["on", "off"] {
        let r = hover_with_payload(&dir, estimator);
        let rows = task_rows(&r);
        let (t0, t1) = (rows[0].0, rows[rows.len() - 1].0);
        assert!(
            t0 + 5.0 < GRASP_AT && GRASP_AT + 15.0 < t1,
            "the grasp falls inside the hover task ({t0}–{t1} s)"
        );
        let before: Vec<_> = rows
            .iter()
            .filter(|r| r.0 > GRASP_AT - 5.0 && r.0 < GRASP_AT)
            .collect();
        let after: Vec<_> = rows.iter().filter(|r| r.0 >= GRASP_AT).collect();
        let worst_before = before.iter().map(|r| r.1.abs()).fold(0.0, f64::max);
        // The last tick beyond 5 mm after the grasp, and the worst error after it.
        let last_out = after
            .iter()
            .filter(|r| r.1.abs() > 5e-3)
            .map(|r| r.0)
            .fold(GRASP_AT, f64::max);
        let worst = after.iter().map(|r| r.1.abs()).fold(0.0, f64::max);
        let settled: Vec<f64> = after
            .iter()
            .filter(|r| r.0 > GRASP_AT + 10.0)
            .map(|r| r.1)
            .collect();
        let offset = settled.iter().sum::<f64>() / settled.len() as f64;
        // Off, the estimate still runs (and is recorded): it finds the payload either way.
        let m_end = after[after.len() - 1].2;
        println!(
            "estimator {estimator}: before the grasp worst {:.1} mm; after it worst {:.1} mm, back within 5 mm after {:.2} s, settled offset {:.1} mm; m̂ = {m_end:.4} kg (true {m_true:.4})",
            worst_before * 1e3,
            worst * 1e3,
            last_out - GRASP_AT,
            offset * 1e3
        );
        assert!(
            (m_end - m_true).abs() < 0.01,
            "estimate {m_end} kg, true {m_true} kg"
        );
        match estimator {
            "on" => {
                assert!(
                    worst_before < 5e-3,
                    "hover before the grasp: {worst_before} m"
                );
                assert!(
                    last_out - GRASP_AT < 5.0,
                    "back within 5 mm only {} s after the grasp",
                    last_out - GRASP_AT
                );
                // The grasp does move the vehicle: the estimator is what brings it back.
                assert!(worst > 5e-3, "worst after the grasp {worst} m");
            }
            _ => {
                // The PD's static deflection under the payload's weight (NED: down is +z).
                let expected = PAYLOAD * 9.81 / K_P_Z;
                assert!(
                    (offset - expected).abs() < 0.15 * expected,
                    "offset {offset} m, Δm·g/K^P = {expected} m"
                );
                assert!(last_out > t1 - 1.0, "never back within 5 mm");
            }
        }
    }
}

#[test]
fn bad_payload_specs_are_refused_naming_the_flag() {
    for (spec, why) in [
        ("payload@5:-0.1", "above 0"),
        ("payload@5:nan", "above 0"),
        ("payload@5:2", "at most 0.362 kg"),
        ("payload@5", "expected payload@T:KG"),
    ] {
        let (code, _, err) = pam(&["fly", "-t", "a", "--fault", spec]);
        assert_eq!(code, Some(2), "{spec}: {err}");
        assert!(
            err.contains(&format!("--fault {spec}: ")) && err.contains(why),
            "{spec}: {err}"
        );
    }
    let (code, _, err) = pam(&["fly", "-t", "a", "--thrust-estimator", "maybe"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--thrust-estimator"), "{err}");
}
