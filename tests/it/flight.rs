//! Closed-loop flights of the simulated vehicle through the `fly` and `compare` commands, as
//! a user runs them: tracking, whole flights, Table II's ordering, failsafes, allocations.

use crate::common::num;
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

fn fly(args: &[&str]) -> (i32, String) {
    let mut a = vec!["fly", "--json"];
    a.extend_from_slice(args);
    let (code, out, err) = pam(&a);
    assert!(out.starts_with('{'), "stdout {out}, stderr {err}");
    (code.unwrap_or(-1), out)
}

#[test]
fn ideal_dynamic_flights_track_within_5_mm_and_end_disarmed() {
    let dir = std::env::temp_dir().join(format!("pam-flight-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for t in ["a", "b", "c"] {
        let rec = dir.join(format!("ideal-{t}.rec"));
        let (code, j) = fly(&[
            "-t",
            t,
            "--duration",
            "9",
            "--record",
            rec.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{j}");
        assert!(j.contains("\"failsafe\": null"));
        let ee = num(&j, "ee_error_mean_m");
        assert!(ee < 5e-3, "({t}): mean EE error {ee} m");
        assert_eq!(
            num(&j, "allocations"),
            0.0,
            "the loop allocates nothing per tick"
        );
        // Every tick reached the record, in order. (The virtual clock waits for the telemetry
        // queue, so its `dropped` is 0 by construction; what can fail is the writer.)
        let r = pam_station::telemetry::read_record_file(&rec).unwrap();
        let ticks = num(&j, "ticks");
        assert_eq!(r.len() as f64, ticks, "({t}): rows of the record");
        assert_eq!(r.summary("written"), Some(format!("{ticks}").as_str()));
        assert!(r
            .values("tick")
            .unwrap()
            .iter()
            .enumerate()
            .all(|(i, k)| *k == i as f64));
    }
}

#[test]
fn hover_is_held_to_a_millimetre() {
    let dir = std::env::temp_dir().join(format!("pam-flight-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let hover = dir.join("hover.toml");
    std::fs::write(
        &hover,
        "name = \"hover\"\nomega = 1.0\nramp = 1.0\nduration = 5.0\n[x]\noffset = 0.0\namplitude = 0.0\n\
         [z]\noffset = -1.0\namplitude = 0.0\n[[arms]]\nlinks = [{ offset_deg = 0.0, amplitude_deg = 0.0 }, \
         { offset_deg = 0.0, amplitude_deg = 0.0 }]\n",
    )
    .unwrap();
    let (code, j) = fly(&["-t", hover.to_str().unwrap()]);
    assert_eq!(code, 0, "{j}");
    assert!(num(&j, "com_error_mean_m") < 1e-3, "{j}");
    assert!(num(&j, "ee_error_mean_m") < 1e-3, "{j}");
}

/// `compare --json`'s rows: (trajectory, mode) → mean EE error [m].
fn table_two(args: &[&str]) -> std::collections::HashMap<(String, String), f64> {
    let (code, out, err) = pam(&[&["compare", "--json"][..], args].concat());
    assert_eq!(code, Some(0), "{err}");
    let mut rows = std::collections::HashMap::new();
    for row in out.split("{\"trajectory\": ").skip(1) {
        let traj = row[1..2].to_string();
        let mode = row
            .split("\"feedforward\": \"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        rows.insert((traj, mode.to_string()), num(row, "ee_error_mean_m"));
    }
    assert_eq!(rows.len(), 9, "{out}");
    rows
}

#[test]
fn table_two_realistic_dynamic_is_best_on_every_trajectory() {
    let rows = table_two(&["--model", "realistic"]);
    for t in ["a", "b", "c"] {
        let e = |m: &str| rows[&(t.to_string(), m.to_string())];
        assert!(
            e("dynamic") < e("static") && e("dynamic") < e("minimal"),
            "({t}): {rows:?}"
        );
    }
    // The paper's qualitative findings: static beats minimal on (a), minimal beats static on (b).
    let e = |t: &str, m: &str| rows[&(t.to_string(), m.to_string())];
    assert!(e("a", "static") < e("a", "minimal"));
    assert!(e("b", "minimal") < e("b", "static"));
}

/// Table II on the real chain (simulated mocap + IMU through the UKF): the same ordering, and
/// dynamic compensation tracks at least as well as on the stand-in's state.
#[test]
fn table_two_on_the_real_chain_keeps_its_ordering() {
    let rows = table_two(&["--model", "realistic", "--state", "mocap"]);
    let e = |t: &str, m: &str| rows[&(t.to_string(), m.to_string())];
    for t in ["a", "b", "c"] {
        assert!(
            e(t, "dynamic") < e(t, "static") && e(t, "dynamic") < e(t, "minimal"),
            "({t}): {rows:?}"
        );
        assert!(
            e(t, "dynamic") < 0.03,
            "({t}) dynamic: {} m",
            e(t, "dynamic")
        );
    }
    assert!(e("a", "static") < e("a", "minimal"));
    assert!(e("b", "minimal") < e("b", "static"));
}

#[test]
fn stale_state_triggers_blind_descent_within_100_ms() {
    let dir = std::env::temp_dir().join(format!("pam-blind-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for fault in ["state-freeze@20", "state-drop@20"] {
        let rec = dir.join(format!("{}.rec", fault.replace('@', "-")));
        let (code, j) = fly(&[
            "-t",
            "a",
            "--fault",
            fault,
            "--record",
            rec.to_str().unwrap(),
        ]);
        assert_eq!(code, 4, "failsafe exit code: {j}");
        assert!(j.contains("\"reason\": \"state-stale\""), "{j}");
        let t = num(&j, "t_s");
        // The threshold is 50 ms of silence; the action within 100 ms of it.
        assert!((20.05..20.15).contains(&t), "{fault}: fired at {t}");
        assert!(num(&j, "ee_error_mean_m").is_finite());
        // The action is the blind descent (docs/safety.md), entered on the failsafe's tick:
        // the task until then, equal rotor speeds in it, and a cut once its 2 s are over
        // without fresh state.
        let r = pam_station::telemetry::read_record_file(&rec).unwrap();
        let times = r.values("t").unwrap();
        let phase = |i: usize| r.text("phase", i).unwrap_or("");
        let first = (0..times.len())
            .find(|&i| phase(i) == "blind-descent")
            .unwrap_or_else(|| panic!("{fault}: no blind descent in the record"));
        assert!(
            (times[first] - t).abs() < 1e-9,
            "{fault}: blind descent from {}, failsafe at {t}",
            times[first]
        );
        assert_eq!(
            phase(first - 1),
            "task",
            "{fault}: before the blind descent"
        );
        let end = (first..times.len())
            .find(|&i| phase(i) != "blind-descent")
            .unwrap_or_else(|| panic!("{fault}: the blind descent never ended"));
        assert_eq!(phase(end), "cut", "{fault}: after the blind descent");
        let held = times[end] - times[first];
        assert!(
            held > 2.0 && held <= 2.0 + 0.002 + 1e-9,
            "{fault}: blind descent held {held} s, its limit is 2 s"
        );
        let w: Vec<&[f64]> = (1..=4)
            .map(|k| r.values(&format!("w_{k}")).unwrap())
            .collect();
        for i in first..end {
            assert!(
                w.iter().all(|c| c[i] == w[0][i] && c[i] > 0.0),
                "{fault}: rotor speeds at {} s not equal: {:?}",
                times[i],
                w.iter().map(|c| c[i]).collect::<Vec<_>>()
            );
        }
    }
}

/// Trajectory (b) on the realistic model with the real chain's state.
const CHAIN_B: [&str; 6] = ["-t", "b", "--model", "realistic", "--state", "mocap"];

/// The real chain in-process (CONVENTIONS §5): the simulator's cameras (120 Hz, 8 ms late) and
/// IMU (1 kHz, biased) through the station's UKF. It flies (b) at least as well as the
/// measured-state stand-in (within 1.5 times), allocates nothing per tick, and is reproducible.
/// A camera outage rides on the IMU, flagged degraded, until the estimator gives up 100 ms after
/// the last pose; the stale-state failsafe follows 50 ms later.
#[test]
fn the_estimator_chain_flies_in_process() {
    // The same controller on both state paths: the lag compensation leads the stand-in's
    // lags and the chain's differently (docs/control.md), and this compares the states.
    let (code, stand_in) = fly(&[
        "-t",
        "b",
        "--model",
        "realistic",
        "--lag-compensation",
        "none",
    ]);
    assert_eq!(code, 0, "{stand_in}");
    let chain_args = [
        &["fly", "--json"][..],
        &CHAIN_B,
        &["--lag-compensation", "none"],
    ]
    .concat();
    let (code, chain, err) = pam(&chain_args);
    assert_eq!(code, Some(0), "{chain} {err}");
    assert!(chain.contains("\"failsafe\": null"), "{chain}");
    let (ee, reference) = (
        num(&chain, "ee_error_mean_m"),
        num(&stand_in, "ee_error_mean_m"),
    );
    assert!(
        ee < 1.5 * reference,
        "with the estimator {ee} m, with the stand-in {reference} m"
    );
    assert_eq!(num(&chain, "allocations"), 0.0, "{chain}");
    assert!(err.contains("estimator: valid"), "{err}");
    assert_eq!(
        pam(&chain_args).1,
        chain,
        "the same seed flies the same flight"
    );

    let dir = std::env::temp_dir().join(format!("pam-chain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("drop.rec");
    let dropped = [&chain_args[..], &["--fault", "state-drop@20", "--record"]].concat();
    let (code, j, err) = pam(&[&dropped[..], &[rec.to_str().unwrap()]].concat());
    assert_eq!(code, Some(4), "{j} {err}");
    assert!(j.contains("\"reason\": \"state-stale\""), "{j}");
    // The last pose is captured within one camera period (8.3 ms) before 20 s.
    let t = num(&j, "t_s");
    assert!((20.14..=20.16).contains(&t), "fired at {t}");
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (ct, cd, cx, ctx) = (col("t"), col("state_degraded"), col("x0"), col("true_x0"));
    let mut degraded = Vec::new();
    let mut worst = 0f64;
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let ti: f64 = f[ct].parse().unwrap();
        if f[cd] == "1" {
            degraded.push(ti);
        }
        if ti < 20.0 {
            let e = f[cx].parse::<f64>().unwrap() - f[ctx].parse::<f64>().unwrap();
            worst = worst.max(e.abs());
        }
    }
    assert!(
        worst < 5e-3,
        "estimate {worst} m from the truth before the outage"
    );
    let (first, last) = (degraded[0], degraded[degraded.len() - 1]);
    assert!(
        (20.017..=20.027).contains(&first) && (20.09..=20.1).contains(&last),
        "degraded from {first} to {last} s"
    );
    assert_eq!(
        degraded.len() as f64,
        ((last - first) / 0.002).round() + 1.0
    );
}

/// Long flights on the real chain stay put: (b) for 120 s (four times the preset) ends without a
/// failsafe and tracks as well as the 30 s flight. (With Table I's gains, the measured-state
/// stand-in's 5 ms latency lets the pitch–x mode grow, ζ = −0.002: docs/control.md.)
#[test]
fn the_real_chain_holds_a_long_flight() {
    let (code, j) = fly(&[&CHAIN_B[..], &["--duration", "120"]].concat());
    assert_eq!(code, 0, "{j}");
    assert!(j.contains("\"failsafe\": null"), "{j}");
    let ee = num(&j, "ee_error_mean_m");
    assert!(ee < 0.02, "mean EE error {ee} m over 120 s");
}

/// Issue 13: with the default (designed) gains, ten minutes of (b) on the realistic model hold
/// on both state paths, with no failsafe and no alarm; the two flights run side by side.
#[test]
fn ten_minutes_of_b_hold_with_the_default_gains_on_both_state_paths() {
    let runs: Vec<_> = ["sim", "mocap"]
        .into_iter()
        .map(|state| {
            std::thread::spawn(move || {
                let args = [
                    "-t",
                    "b",
                    "--model",
                    "realistic",
                    "--state",
                    state,
                    "--seed",
                    "2",
                    "--duration",
                    "600",
                ];
                (state, fly(&args))
            })
        })
        .collect();
    for r in runs {
        let (state, (code, j)) = r.join().unwrap();
        assert_eq!(code, 0, "{state}: {j}");
        assert!(j.contains("\"failsafe\": null"), "{state}: {j}");
        assert!(num(&j, "duration_s") > 600.0, "{state}: {j}");
        // The steady error is the seed's +54 g of mass over the PD loop (Δm g / K^P_p0 = 44 mm
        // of height), not an oscillation: its spread stays small.
        let std = num(&j, "ee_error_std_m");
        assert!(std < 0.02, "{state}: EE error σ {std} m over 600 s");
    }
}

#[test]
fn kill_cuts_at_once_and_ends_disarmed() {
    let (code, out, _) = pam(&["fly", "-t", "b", "--fault", "kill@12.5"]);
    assert_eq!(code, Some(4));
    // The outcome, truthfully, then where the vehicle ended: disarmed.
    assert!(
        out.contains("ended in failsafe: kill at t = 12.50 s; disarmed"),
        "{out}"
    );
    assert!(out.contains("FAILSAFE: kill at t = 12.500 s"), "{out}");
}

#[test]
fn a_stuck_rotor_ends_in_a_failsafe() {
    // The vehicle drifts away on three rotors: the geofence or the tilt limit catches it.
    let (code, j) = fly(&["-t", "a", "--fault", "stuck-rotor:2@10"]);
    assert_eq!(code, 4);
    assert!(
        j.contains("\"reason\": \"tilt\"") || j.contains("\"reason\": \"geofence\""),
        "{j}"
    );
    assert!(num(&j, "t_s") > 10.0);
}

#[test]
fn bad_fault_specs_exit_2() {
    for f in ["nonsense@1", "kill", "stuck-rotor:9@1", "kill@-1"] {
        let (code, _, err) = pam(&["fly", "-t", "a", "--fault", f]);
        assert_eq!(code, Some(2), "{f}: {err}");
        assert!(err.contains("--fault"), "{err}");
    }
}

/// Every cause of the failsafe table (`docs/safety.md`) that the simulator can produce: the
/// right reason, within 100 ms of its threshold, and the flight ends disarmed.
#[test]
fn each_failsafe_fires_in_time_and_ends_disarmed() {
    // (fault, reason, threshold after the fault [s])
    let cases = [
        ("state-freeze@20", "state-stale", 0.05),
        ("state-drop@20", "state-stale", 0.05),
        ("vtol-link-loss@20", "vtol-link-lost", 0.1),
        ("arm-link-loss@20", "arm-link-lost", 0.1),
        ("nan-state@20", "nan", 0.0),
        ("kill@20", "kill", 0.0),
        ("battery-low@20", "low-battery", 0.0),
        ("loop-panic@20", "panic", 0.0),
    ];
    for (fault, reason, threshold) in cases {
        let (code, out, err) = pam(&["fly", "-t", "a", "--fault", fault]);
        assert_eq!(code, Some(4), "{fault}: {out} {err}");
        assert!(
            out.contains("ended in failsafe: ") && out.contains("; disarmed"),
            "{fault}: {out}"
        );
        let line = out.lines().find(|l| l.contains("FAILSAFE")).unwrap();
        assert!(line.contains(reason), "{fault}: {line}");
        let t: f64 = line
            .rsplit("t = ")
            .next()
            .unwrap()
            .trim_end_matches(" s")
            .parse()
            .unwrap();
        let due = 20.0 + threshold;
        assert!(
            t >= due - 1e-9 && t <= due + 0.1,
            "{fault}: fired at {t}, due {due}"
        );
        assert!(!out.contains("NaN"), "{fault}: {out}");
    }
    // Low battery stops the task, folds and lands: no strike, no crash.
    let (_, out, _) = pam(&["fly", "-t", "a", "--fault", "battery-low@20"]);
    assert!(
        !out.contains("Crash") && !out.contains("ArmStrike"),
        "{out}"
    );
}

#[test]
fn a_plan_outside_the_geofence_is_refused() {
    let dir = std::env::temp_dir().join(format!("pam-fence-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let site = dir.join("small.toml");
    std::fs::write(
        &site,
        "name = \"small\"\ngeofence_min = [-0.3, -1.0, -2.0]\ngeofence_max = [1.0, 1.0, 0.1]\n",
    )
    .unwrap();
    let (code, _, err) = pam(&["fly", "-t", "b", "--site", site.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("not ready because the plan leaves the geofence"),
        "{err}"
    );
}

#[test]
fn realistic_whole_flights_end_disarmed_on_the_ground() {
    for t in ["a", "b", "c"] {
        let (code, out, err) = pam(&[
            "fly",
            "-t",
            t,
            "--model",
            "realistic",
            "--seed",
            "2",
            "--duration",
            "6",
        ]);
        assert_eq!(code, Some(0), "({t}): {out} {err}");
        assert!(out.contains("ended disarmed on the ground"), "({t}): {out}");
        assert!(
            !out.contains("Crash") && !out.contains("HardLanding") && !out.contains("ArmStrike"),
            "{out}"
        );
    }
}

/// A recorded flight decodes back: `inspect` reproduces `fly --json` exactly, the record has a
/// row per tick, and a flight killed mid-air leaves a record that ends at the kill.
#[test]
fn records_reproduce_the_flight_metrics_exactly() {
    let dir = std::env::temp_dir().join(format!("pam-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, extra) in [("whole", vec![]), ("killed", vec!["--fault", "kill@20"])] {
        let rec = dir.join(format!("{name}.rec"));
        let mut args = vec![
            "fly",
            "-t",
            "a",
            "--json",
            "--record",
            rec.to_str().unwrap(),
        ];
        args.extend(extra.iter().copied());
        let (_, fly, err) = pam(&args);
        assert!(fly.starts_with('{'), "{err}");
        let (code, ins, err) = pam(&["inspect", "--json", rec.to_str().unwrap()]);
        assert_eq!(code, Some(0), "{err}");
        assert_eq!(ins.trim(), fly.trim(), "{name}: inspect differs from fly");
        let text = pam_station::telemetry::record::read_text(&rec).unwrap();
        let rows = text.lines().filter(|l| !l.starts_with('#')).count() - 1;
        assert_eq!(rows as f64, num(&fly, "ticks"));
        assert!(
            text.contains("# vehicle: name = \"paper-2dof\""),
            "metadata holds the vehicle file"
        );
        assert!(text.contains("# feedforward: dynamic"));
        // The software and the commit it was built from.
        assert!(text.contains("# software: pam-station "), "software line");
        if std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.git")).exists() {
            assert!(
                text.contains("(commit ") && !text.contains("(commit unknown)"),
                "the commit is recorded"
            );
        }
        if name == "killed" {
            let last = text.lines().rfind(|l| !l.starts_with('#')).unwrap();
            assert!(
                last.contains("disarmed") && last.contains(",kill,"),
                "{last}"
            );
        }
    }
    // CSV export and a comparison of several.
    let out = dir.join("export.csv");
    let (code, table, _) = pam(&[
        "inspect",
        dir.join("whole.rec").to_str().unwrap(),
        dir.join("killed.rec").to_str().unwrap(),
        "--csv",
        dir.join("export").to_str().unwrap(),
    ]);
    assert_eq!(code, Some(0));
    assert!(table.contains("end-effector tracking error"), "{table}");
    assert!(dir.join("export").join("whole.csv").exists());
    let _ = out;
    // A file that is not a record is refused by name.
    let bad = dir.join("bad.rec");
    std::fs::write(&bad, "").unwrap();
    let (code, _, err) = pam(&["inspect", bad.to_str().unwrap()]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("bad.rec") && err.contains("not a pam-station record"),
        "{err}"
    );
}

/// `--record F.rrd` writes a Rerun recording and its companion text record; `inspect` reads the
/// companion and reproduces the flight's metrics; the loop still allocates nothing.
#[test]
fn rerun_recordings_come_with_their_companion_record() {
    let dir = std::env::temp_dir().join(format!("pam-rrd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rrd = dir.join("flight.rrd");
    let (code, fly, err) = pam(&[
        "fly",
        "-t",
        "b",
        "--duration",
        "3",
        "--json",
        "--record",
        rrd.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let bytes = std::fs::read(&rrd).unwrap();
    assert!(
        bytes.len() > 100_000 && bytes.starts_with(b"RRF2"),
        "an .rrd file"
    );
    let (code, ins, err) = pam(&["inspect", "--json", rrd.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(ins.trim(), fly.trim());
    let companion = pam_station::telemetry::record::read_text(&dir.join("flight.rec")).unwrap();
    assert!(
        companion.contains("rerun_errors=0"),
        "{}",
        companion.lines().last().unwrap()
    );
    assert_eq!(num(&fly, "allocations"), 0.0);
}

/// Issue 17, item 1: `compare --decompose` flies one trajectory with each imperfection of the
/// realistic model alone: none of them alone is better than none at all, the whole model is at
/// least as bad as its worst part, and the mass mismatch (a height offset of Δm·g/K^P) costs
/// more than the noise. `--without`/`--only` refuse unknown names and the ideal model.
#[test]
fn decompose_ranks_the_realistic_models_imperfections() {
    let (code, out, err) = pam(&["compare", "--decompose", "-t", "b", "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rows = j["rows"].as_array().unwrap();
    let ee = |name: &str| {
        rows.iter()
            .find(|r| r["imperfection"] == name)
            .and_then(|r| r["ee_error_mean_m"].as_f64())
            .unwrap_or_else(|| panic!("no row {name}: {out}"))
    };
    let singles = pam_station::sim::Imperfections::NAMES;
    assert_eq!(rows.len(), singles.len() + 2);
    let none = ee("none");
    let worst = singles.iter().map(|s| ee(s)).fold(0.0, f64::max);
    for s in singles {
        assert!(
            ee(s) >= none * 0.98,
            "{s} alone {} < none {none}: {out}",
            ee(s)
        );
    }
    assert!(ee("all") >= 0.9 * worst, "{out}");
    assert!(ee("mass") > ee("noise"), "{out}");
    for (args, needle) in [
        (
            &[
                "fly",
                "-t",
                "b",
                "--model",
                "realistic",
                "--without",
                "wind",
            ][..],
            "unknown imperfection",
        ),
        (
            &["fly", "-t", "b", "--only", "mass"][..],
            "only the realistic model",
        ),
    ] {
        let (code, _, err) = pam(args);
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains(needle), "{err}");
    }
}
