//! The lag compensation (issue 17, item 5; `docs/control.md`, "Lag compensation"), flown on the
//! realistic model with one imperfection at a time (`--only`), (b), dynamic feed-forward, seed 1:
//! each part removes the error of the lag it leads, down to the floor the model leaves without
//! any imperfection, and costs nothing in allocations. The ideal model, which has no lags, flies
//! without it unless told.

use crate::common::{num, run, scratch_in, stderr};
use pam_station::telemetry::read_record_file;

/// `fly -t b --model realistic --only ONLY --lag-compensation LAG --seed 1 --json`: the EE, P0
/// and joint errors [m, m, rad].
fn fly(only: &str, lag: &str) -> (f64, f64, f64) {
    let o = run(&[
        "fly",
        "--json",
        "-t",
        "b",
        "--model",
        "realistic",
        "--seed",
        "1",
        "--only",
        only,
        "--lag-compensation",
        lag,
    ]);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert_eq!(o.status.code(), Some(0), "{out} {}", stderr(&o));
    assert_eq!(num(&out, "allocations"), 0.0, "{out}");
    (
        num(&out, "ee_error_mean_m"),
        num(&out, "com_error_mean_m"),
        num(&out, "joint_error_mean_rad"),
    )
}

/// The model without its lags and latency (the encoders alone quantise; they cost nothing
/// measurable): what compensation can at best reach.
fn floor() -> (f64, f64, f64) {
    fly("encoders", "none")
}

#[test]
fn servo_lead_removes_most_of_the_servo_lag() {
    let (ee0, _, j0) = fly("servo-lag", "none");
    let (ee1, _, j1) = fly("servo-lag", "servo");
    let (eef, _, _) = floor();
    // Measured: 18.2 → 7.3 mm, the joint error 0.91° → 0.39°; the rest is the servo's inner
    // velocity loop (2 ms), which the file's first-order time constant does not describe.
    assert!(
        ee0 > 8.0 * eef,
        "the servo lag matters: {ee0} vs floor {eef}"
    );
    assert!(ee1 < 0.5 * ee0, "servo lead: EE {ee0} → {ee1} m");
    assert!(j1 < 0.5 * j0, "servo lead: joints {j0} → {j1} rad");
}

#[test]
fn rotor_lead_is_exact_alone() {
    let (ee0, p0, _) = fly("rotor-lag", "none");
    let (ee1, p1, _) = fly("rotor-lag", "rotor");
    let (eef, pf, _) = floor();
    // Measured: EE 8.14 → 1.28 mm against a 1.30 mm floor, P0 6.90 → 0.10 mm (floor 0.10).
    assert!(
        ee0 > 4.0 * eef,
        "the rotor lag matters: {ee0} vs floor {eef}"
    );
    assert!(
        ee1 < 1.2 * eef,
        "rotor lead: EE {ee0} → {ee1} m, floor {eef}"
    );
    assert!(
        p1 < 2.0 * pf + 1e-4,
        "rotor lead: P0 {p0} → {p1} m, floor {pf}"
    );
}

#[test]
fn latency_prediction_is_exact_alone() {
    let (ee0, p0, j0) = fly("latency", "none");
    let (ee1, p1, j1) = fly("latency", "latency");
    let (eef, pf, jf) = floor();
    // Measured: EE 5.34 → 1.21 mm (floor 1.30), P0 3.73 → 0.23 mm, joints at the floor.
    assert!(ee0 > 3.0 * eef, "the latency matters: {ee0} vs floor {eef}");
    assert!(
        ee1 < 1.2 * eef,
        "prediction: EE {ee0} → {ee1} m, floor {eef}"
    );
    assert!(
        p1 < 0.2 * p0 && p1 < pf + 1e-3,
        "prediction: P0 {p0} → {p1} m"
    );
    assert!(
        j1 < 1.1 * jf,
        "prediction: joints {j0} → {j1} rad, floor {jf}"
    );
}

/// Each part leads a lag the plant does not have here: the lead itself is the error. This is
/// why the ideal model flies without compensation by default.
#[test]
fn a_lead_without_its_lag_costs_accuracy() {
    let (eef, _, _) = floor();
    let (ee, _, _) = fly("encoders", "servo");
    assert!(
        ee > 4.0 * eef,
        "servo lead on lag-free servos: {ee} vs {eef}"
    );
}

/// The record says which parts the flight led; `replay` flies them again, to the bit.
#[test]
fn the_record_names_the_compensation_and_replay_repeats_it() {
    let rec = scratch_in("lag", "b.rec", "");
    std::fs::remove_file(&rec).unwrap();
    let rec_s = rec.to_str().unwrap();
    let args = [
        "fly",
        "--json",
        "-t",
        "b",
        "--model",
        "realistic",
        "--seed",
        "2",
        "--duration",
        "8",
        "--lag-compensation",
        "servo,latency",
        "--record",
        rec_s,
    ];
    let o = run(&args);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert_eq!(o.status.code(), Some(0), "{out} {}", stderr(&o));
    let r = read_record_file(&rec).unwrap();
    assert_eq!(r.meta("lag_compensation"), Some("servo,latency"));
    // The summary says what flew, live, replayed and from the record alone.
    let says = "\"lag_compensation\": \"servo,latency\"";
    assert!(out.contains(says), "{out}");
    let o = run(&["replay", rec_s, "--json"]);
    let again = String::from_utf8_lossy(&o.stdout).into_owned();
    assert_eq!(o.status.code(), Some(0), "{again} {}", stderr(&o));
    assert!(again.contains(says), "{again}");
    let o = run(&["inspect", rec_s, "--json"]);
    let inspected = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(inspected.contains(says), "{inspected}");
    assert_eq!(
        num(&out, "ee_error_mean_m").to_bits(),
        num(&again, "ee_error_mean_m").to_bits(),
        "{out}\n{again}"
    );
    // A record from before the compensation existed (no `lag_compensation` line) replays
    // without it, and the replay's record says so.
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    let old: String = text
        .lines()
        .filter(|l| !l.contains("lag_compensation"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert!(old.len() < text.len(), "the record had the key");
    let old_rec = scratch_in("lag", "old.rec", &old);
    let o = run(&["inspect", old_rec.to_str().unwrap(), "--json"]);
    let inspected = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        inspected.contains("\"lag_compensation\": \"none\""),
        "{inspected}"
    );
    let again_rec = old_rec.with_file_name("old-again.rec");
    let o = run(&[
        "replay",
        old_rec.to_str().unwrap(),
        "--out",
        again_rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let r = read_record_file(&again_rec).unwrap();
    assert_eq!(r.meta("lag_compensation"), Some("none"));
    let _ = std::fs::remove_file(&rec);
}

#[test]
fn defaults_follow_the_model_and_bad_lists_are_refused() {
    let text = |args: &[&str]| {
        let o = run(args);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let fly = ["fly", "-t", "a", "--duration", "2", "--model"];
    let ideal = text(&[&fly[..], &["ideal"]].concat());
    assert!(ideal.contains("lag compensation none"), "{ideal}");
    let realistic = text(&[&fly[..], &["realistic"]].concat());
    assert!(realistic.contains("lag compensation servo"), "{realistic}");
    // The motion-capture chain flies without (docs/control.md: no part helped there).
    let chain = text(&[&fly[..], &["realistic", "--state", "mocap"]].concat());
    assert!(chain.contains("lag compensation none"), "{chain}");
    let o = run(&["fly", "-t", "a", "--lag-compensation", "servo,warp"]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(
        err.contains("--lag-compensation") && err.contains("`warp`"),
        "{err}"
    );
}
