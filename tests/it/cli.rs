//! The command line as a user meets it: columns, exact numbers, exit codes, one-line errors.

use crate::common::*;
use pam_station::flatness::{evaluate, FeedForwardMode, Workspace};
use std::path::PathBuf;
use std::process::{Command, Output};

/// A scratch file unique to this test process.
fn scratch(name: &str, text: &str) -> PathBuf {
    scratch_in("cli", name, text)
}

/// A bare `pam-station` opens the GUI; without a display it says so, points at the command
/// line, and exits 1 instead of panicking.
#[test]
fn bare_invocation_without_a_display_fails_clearly() {
    let o = Command::new(env!("CARGO_BIN_EXE_pam-station"))
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("cannot open the window") && e.contains("--help"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn help_lists_the_gui_and_every_command() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    for c in [
        "gui",
        "nominal",
        "fly",
        "goto",
        "compare",
        "hil",
        "inspect",
        "calibrate",
        "motor-test",
    ] {
        assert!(s.contains(c), "{c} missing from --help:\n{s}");
    }
}

/// The window's `--help` names the one flag that commands a flight, and says the measurement
/// flags command nothing (issue 25).
#[test]
fn gui_help_names_the_flag_that_flies() {
    let o = run(&["gui", "--help"]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("--demo") && s.contains("the only flag that commands a flight"),
        "{s}"
    );
    assert_eq!(s.matches("commands nothing").count(), 2, "{s}");
}

#[test]
fn nominal_columns_follow_the_conventions() {
    let o = run(&["nominal", "-t", "a", "--rate", "10", "--duration", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8(o.stdout.clone()).unwrap();
    let header = s.lines().next().unwrap();
    assert_eq!(
        header,
        "t,x0,z0,dx0,dz0,ddx0,ddz0,theta0,dtheta0,ddtheta0,u_t,u_r,\
         q_1_1,theta_1_1,dtheta_1_1,ddtheta_1_1,tau_1_1,\
         q_1_2,theta_1_2,dtheta_1_2,ddtheta_1_2,tau_1_2,f_1,f_2,f_3,f_4"
    );
    // 2 × 3 s ramp + 1 s hold at 10 Hz, both ends included.
    assert_eq!(s.lines().count(), 1 + 71);
    assert!(stderr(&o).contains("feasibility: Feasible"));

    let o = run(&[
        "nominal",
        "-t",
        "tests/data/dual-wave.toml",
        "--vehicle",
        "assets/vehicles/dual-3dof.toml",
        "--rate",
        "5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8(o.stdout).unwrap();
    let cols: Vec<&str> = s.lines().next().unwrap().split(',').collect();
    assert_eq!(cols.len(), 12 + 6 * 5 + 6);
    assert_eq!(cols[12 + 5 * 5], "q_2_3");
    assert_eq!(*cols.last().unwrap(), "f_6");
}

/// Numbers round-trip: the CSV parses back to the library's values bit for bit.
#[test]
fn nominal_numbers_round_trip_exactly() {
    let o = run(&[
        "nominal",
        "-t",
        "c",
        "--ramp",
        "0",
        "--rate",
        "8",
        "--duration",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = paper();
    let plan = task(&v, "c", Some(0.0))
        .task()
        .clone()
        .with_duration(2.0)
        .unwrap();
    let plan = pam_station::flatness::Plan::task_only(plan);
    let mut ws = Workspace::new(&v);
    let s = String::from_utf8(o.stdout).unwrap();
    for (i, line) in s.lines().skip(1).enumerate() {
        let row: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let t = i as f64 / 8.0;
        let n = evaluate(&v, &plan, t, FeedForwardMode::Dynamic, &mut ws).unwrap();
        assert_eq!(row[0].to_bits(), t.to_bits());
        assert_eq!(row[7].to_bits(), n.theta0.to_bits());
        assert_eq!(row[10].to_bits(), n.u_t.to_bits());
        assert_eq!(row[16].to_bits(), ws.links[0].tau.to_bits());
        assert_eq!(row[22].to_bits(), ws.thrusts[0].to_bits());
    }
}

#[test]
fn feedforward_mode_changes_only_the_inputs() {
    let args = ["nominal", "-t", "c", "--rate", "20", "--duration", "1"];
    let dynamic = run(&args);
    let minimal = run(&[&args[..], &["--feedforward", "minimal"]].concat());
    let (d, m) = (
        String::from_utf8(dynamic.stdout).unwrap(),
        String::from_utf8(minimal.stdout).unwrap(),
    );
    let m_s_g = (paper().total_mass() * pam_station::vehicle::GRAVITY).to_string();
    for (ld, lm) in d.lines().zip(m.lines()).skip(1) {
        let (rd, rm): (Vec<&str>, Vec<&str>) = (ld.split(',').collect(), lm.split(',').collect());
        assert_eq!(rd[..10], rm[..10], "state columns are the dynamic nominal");
        assert_eq!(
            rm[10].parse::<f64>().unwrap(),
            m_s_g.parse::<f64>().unwrap()
        );
        assert_eq!(rm[11], "0.0");
    }
}

#[test]
fn plan_prints_the_whole_flight_from_the_ground() {
    let o = run(&[
        "nominal",
        "-t",
        "a",
        "--plan",
        "--rate",
        "10",
        "--duration",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8(o.stdout).unwrap();
    let z: Vec<f64> = s
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect();
    assert_eq!(z[0], -0.36, "starts on the ground");
    assert!(
        (z.last().unwrap() + 0.36).abs() < 1e-9,
        "ends on the ground"
    );
    assert!(z.iter().any(|&zi| zi == -1.0));
}

#[test]
fn out_writes_the_file_and_leaves_no_partial() {
    let out = scratch("nominal.csv", "");
    std::fs::remove_file(&out).unwrap();
    let o = run(&[
        "nominal",
        "-t",
        "b",
        "--rate",
        "50",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(o.stdout.is_empty());
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(text.lines().count(), 1 + 36 * 50 + 1);
    let mut partial = out.into_os_string();
    partial.push(".partial");
    assert!(!PathBuf::from(partial).exists());
}

/// Exit 2, one line on stderr, naming the file and the field.
fn assert_bad_input(o: &Output, needles: &[&str]) {
    assert_eq!(o.status.code(), Some(2), "{}", stderr(o));
    let e = stderr(o);
    assert_eq!(e.trim_end().lines().count(), 1, "one line: {e}");
    for n in needles {
        assert!(e.contains(n), "`{n}` missing from: {e}");
    }
}

#[test]
fn bad_vehicle_files_exit_2_naming_file_and_field() {
    let cases = [
        (
            "unknown.toml",
            PAPER.replace("mass = 1.3 ", "mass = 1.3\nmasss = 1 "),
            "base.masss",
        ),
        (
            "missing.toml",
            PAPER.replace("inertia = 1.2e-3", ""),
            "arms[0].links[0]",
        ),
        (
            "negative.toml",
            PAPER.replace("mass = 0.123", "mass = -0.123"),
            "arms[0].links[1].mass",
        ),
        (
            "nan.toml",
            PAPER.replace("k_f = 1.2e-5", "k_f = nan"),
            "rotors.k_f",
        ),
        (
            "order.toml",
            PAPER.replace("joint_max_deg = 110.0", "joint_max_deg = -120.0"),
            "joint_min_deg",
        ),
    ];
    for (name, text, field) in cases {
        let p = scratch(name, &text);
        let o = run(&["nominal", "-t", "a", "--vehicle", p.to_str().unwrap()]);
        assert_bad_input(&o, &[name, field]);
    }
}

#[test]
fn bad_flags_and_trajectories_exit_2() {
    assert_bad_input(&run(&["nominal", "-t", "a", "--rate", "0"]), &["--rate"]);
    assert_bad_input(&run(&["nominal", "-t", "a", "--rate", "nan"]), &["--rate"]);
    assert_bad_input(&run(&["nominal", "-t", "a", "--ramp", "-1"]), &["--ramp"]);
    assert_bad_input(
        &run(&["nominal", "-t", "a", "--duration", "inf"]),
        &["--duration"],
    );
    assert_bad_input(
        &run(&["nominal", "-t", "no-such.toml"]),
        &["no-such.toml", "cannot read"],
    );
    assert_bad_input(
        &run(&["nominal", "-t", "a", "--plan", "--ramp", "0"]),
        &["a.toml", "ramp > 0"],
    );
    // A trajectory for another vehicle.
    assert_bad_input(
        &run(&[
            "nominal",
            "-t",
            "a",
            "--vehicle",
            "assets/vehicles/dual-3dof.toml",
        ]),
        &["a.toml", "field `arms`"],
    );
    // Free fall.
    // Free fall: z0 = −3 + A sin(ωt) with A ω² = g reaches p̈c = g e_z at t = 2.25 s.
    let a = pam_station::vehicle::GRAVITY / (2.0943951023931953f64 * 2.0943951023931953);
    let ff = scratch(
        "freefall.toml",
        &format!(
            "name = \"ff\"\nomega = 2.0943951023931953\nramp = 0.0\nduration = 3.0\n\
             [x]\noffset = 0.0\namplitude = 0.0\n[z]\noffset = -3.0\namplitude = {a:?}\n\
             [[arms]]\nlinks = [{{ offset_deg = 0.0, amplitude_deg = 0.0 }}, \
             {{ offset_deg = 0.0, amplitude_deg = 0.0 }}]\n"
        ),
    );
    let o = run(&["nominal", "-t", ff.to_str().unwrap(), "--ramp", "0"]);
    assert_bad_input(&o, &["freefall.toml", "free fall at t ="]);
    // Clap's own usage errors exit 2 as well.
    assert_eq!(run(&["nominal"]).status.code(), Some(2));
    assert_eq!(
        run(&["nominal", "-t", "a", "--feedforward", "max"])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn shipped_assets_are_built_in_when_run_elsewhere() {
    let dir = std::env::temp_dir();
    let o = bin()
        .args(["nominal", "-t", "c", "--rate", "1"])
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Every duration, ramp, rate and fault time has an upper bound (`docs/safety.md`): exit 2,
/// one line naming the flag or the field.
#[test]
fn durations_ramps_rates_and_fault_times_are_bounded() {
    let fly = |extra: &[&str]| {
        let mut a = vec!["fly", "-t", "a"];
        a.extend_from_slice(extra);
        run(&a)
    };
    // 1e300 used to wrap the sample count to 0 and pass the arming check at once.
    assert_bad_input(&fly(&["--duration", "1e300"]), &["--duration", "3600"]);
    assert_bad_input(&fly(&["--duration", "1e9"]), &["--duration", "3600"]);
    assert_bad_input(&fly(&["--duration", "3600"]), &["--duration", "3600"]);
    assert_bad_input(&fly(&["--vtol-rate", "1e9"]), &["--vtol-rate", "2000"]);
    assert_bad_input(&fly(&["--vtol-rate", "0.5"]), &["--vtol-rate"]);
    assert_bad_input(&fly(&["--arm-rate", "1e-300"]), &["--arm-rate"]);
    assert_bad_input(
        &fly(&["--vtol-rate", "500", "--arm-rate", "300"]),
        &["--arm-rate", "divide"],
    );
    assert_bad_input(
        &fly(&["--fault", "kill@1e300"]),
        &["--fault kill@1e300", "7200"],
    );
    assert_bad_input(&fly(&["--fault", "state-drop@7201"]), &["--fault", "7200"]);
    let nominal = |extra: &[&str]| {
        let mut a = vec!["nominal", "-t", "a"];
        a.extend_from_slice(extra);
        run(&a)
    };
    assert_bad_input(&nominal(&["--duration", "1e300"]), &["--duration"]);
    assert_bad_input(&nominal(&["--ramp", "601"]), &["--ramp", "600"]);
    assert_bad_input(&nominal(&["--ramp", "1e300"]), &["--ramp"]);
    assert_bad_input(&nominal(&["--rate", "1e6"]), &["--rate", "2000"]);
    assert_bad_input(&nominal(&["--rate", "0.1"]), &["--rate"]);
    // `nominal` wrote 6.8 GB: a long CSV needs --max-rows.
    assert_bad_input(
        &nominal(&["--duration", "3000", "--rate", "2000"]),
        &["--max-rows", "rows"],
    );
    assert_bad_input(
        &nominal(&["--duration", "2", "--rate", "100", "--max-rows", "10"]),
        &["--max-rows 10"],
    );
    let o = nominal(&[
        "--duration",
        "2",
        "--rate",
        "10",
        "--ramp",
        "0",
        "--max-rows",
        "21",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // Trajectory files: duration, ramp, omega.
    let traj = std::fs::read_to_string("assets/trajectories/a.toml").unwrap();
    for (name, from, to, field) in [
        (
            "t-dur.toml",
            "\nduration = ",
            "\nduration = 1e300 #",
            "duration",
        ),
        ("t-ramp.toml", "\nramp = ", "\nramp = 1e9 #", "ramp"),
        ("t-omega.toml", "\nomega = ", "\nomega = 1e6 #", "omega"),
    ] {
        let text = traj.replacen(from, to, 1);
        assert_ne!(text, traj, "{name}");
        let p = scratch(name, &text);
        assert_bad_input(
            &run(&["nominal", "-t", p.to_str().unwrap()]),
            &[name, field],
        );
    }
    // The HIL's fault times, checked before it opens anything.
    let hil = |extra: &[&str]| {
        let mut a = vec!["hil"];
        a.extend_from_slice(extra);
        run(&a)
    };
    assert_bad_input(
        &hil(&["--stall-servos-after", "1e300"]),
        &["--stall-servos-after", "7200"],
    );
    assert_bad_input(&hil(&["--mocap-gap", "1e300:1"]), &["--mocap-gap", "7200"]);
    assert_bad_input(&hil(&["--mocap-gap", "1:1e300"]), &["--mocap-gap", "60"]);
}

/// The vehicle file's limits, validated at load (issue 16): still exit 2 from the command line.
#[test]
fn vehicle_limits_exit_2() {
    for (name, text, needle) in [
        (
            "rotors10.toml",
            PAPER.replacen("count = 4", "count = 10", 1),
            "rotors",
        ),
        (
            "rotors2e9.toml",
            PAPER.replacen("count = 4", "count = 2000000000", 1),
            "rotors",
        ),
        (
            "dup-ids.toml",
            PAPER.replacen("bus_id = 2", "bus_id = 1", 1),
            "bus_id",
        ),
    ] {
        assert_ne!(text, PAPER, "{name}");
        let p = scratch(name, &text);
        assert_bad_input(
            &run(&["fly", "-t", "a", "--vehicle", p.to_str().unwrap()]),
            &[name, needle],
        );
    }
}

/// `sim --inputs`: the rows' spacing and span are bounded; a replay that diverges stops with
/// exit 1 and says when.
#[test]
fn sim_bounds_its_inputs_and_stops_on_divergence() {
    let o = run(&["nominal", "-t", "a", "--rate", "100", "--duration", "1"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let csv = String::from_utf8(o.stdout).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap().to_string();
    let rows: Vec<&str> = lines.collect();
    let retime = |dt: f64, n: usize| {
        let mut s = header.clone();
        for (k, r) in rows.iter().take(n).enumerate() {
            let (_, rest) = r.split_once(',').unwrap();
            s.push_str(&format!("\n{:?},{rest}", k as f64 * dt));
        }
        s.push('\n');
        s
    };
    for (name, dt, n, needle) in [
        ("wide.csv", 5.0, 3, "spacing"),
        ("narrow.csv", 1e-6, 3, "spacing"),
        ("long.csv", 1.0, 7300, "7200"),
    ] {
        let text = if n > rows.len() {
            let mut s = header.clone();
            for k in 0..n {
                let (_, rest) = rows[k % rows.len()].split_once(',').unwrap();
                s.push_str(&format!("\n{:?},{rest}", k as f64 * dt));
            }
            s
        } else {
            retime(dt, n)
        };
        let p = scratch(name, &text);
        assert_bad_input(
            &run(&["sim", "--inputs", p.to_str().unwrap()]),
            &[name, needle],
        );
    }
    // A thrust of 1e300 N diverges: exit 1, naming the time.
    let cols: Vec<&str> = header.split(',').collect();
    let ut = cols.iter().position(|c| *c == "u_t").unwrap();
    let mut text = header.clone();
    for r in &rows {
        let mut f: Vec<String> = r.split(',').map(String::from).collect();
        f[ut] = "1e300".into();
        text.push('\n');
        text.push_str(&f.join(","));
    }
    let p = scratch("diverge.csv", &text);
    let out = p.with_extension("out.csv");
    let o = run(&[
        "sim",
        "--inputs",
        p.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(e.contains("diverged at t = "), "{e}");
    assert!(!out.exists(), "no output of a diverged replay");
    // --out over the input is refused.
    let good = scratch("good.csv", &csv);
    assert_bad_input(
        &run(&[
            "sim",
            "--inputs",
            good.to_str().unwrap(),
            "--out",
            good.to_str().unwrap(),
        ]),
        &["--out", "destroy"],
    );
    assert_eq!(
        std::fs::read_to_string(&good).unwrap(),
        csv,
        "the input stands"
    );
}

/// `inspect X --csv X` truncated the record: an output that is an input is refused; several
/// records with one stem export to different files.
#[test]
fn exports_never_destroy_a_record_or_each_other() {
    let dir = std::env::temp_dir().join(format!("pam-station-cli-rec-{}", std::process::id()));
    for sub in ["one", "two"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let rec = dir.join("one/flight.rec");
    let o = run(&[
        "fly",
        "-t",
        "a",
        "--duration",
        "0",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(o.status.code() == Some(0), "{}", stderr(&o));
    let rec2 = dir.join("two/flight.rec");
    std::fs::copy(&rec, &rec2).unwrap();
    let before = std::fs::read(&rec).unwrap();
    assert!(!before.is_empty());
    let r = rec.to_str().unwrap();
    assert_bad_input(&run(&["inspect", r, "--csv", r]), &["--csv", "destroy"]);
    // Another name for it: a symbolic link.
    let link = dir.join("alias.rec");
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&rec, &link).unwrap();
    assert_bad_input(
        &run(&["inspect", r, "--csv", link.to_str().unwrap()]),
        &["--csv", "destroy"],
    );
    // An .rrd's companion .rec is an input too.
    let rrd = dir.join("one/flight.rrd");
    std::fs::write(&rrd, b"").unwrap();
    assert_bad_input(
        &run(&["inspect", rrd.to_str().unwrap(), "--csv", r]),
        &["--csv", "destroy"],
    );
    assert_eq!(std::fs::read(&rec).unwrap(), before, "the record stands");
    // Same stem in two folders: two files.
    let out = dir.join("csv");
    let o = run(&[
        "inspect",
        r,
        rec2.to_str().unwrap(),
        "--csv",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["one-flight.csv", "two-flight.csv"]);
    // The same record twice: a counter.
    let out2 = dir.join("csv2");
    let o = run(&["inspect", r, r, "--csv", out2.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(std::fs::read_dir(&out2).unwrap().count(), 2);
    // A CSV is not a record; /dev/zero ends at the line bound.
    let csv = scratch("plain.csv", "t,x\n0,1\n");
    assert_bad_input(
        &run(&["inspect", csv.to_str().unwrap()]),
        &["plain.csv", "not a pam-station record"],
    );
    assert_bad_input(
        &run(&["inspect", "/dev/zero"]),
        &["/dev/zero", "not a pam-station record"],
    );
    // nominal --out over its trajectory file.
    let traj = scratch(
        "t-out.toml",
        &std::fs::read_to_string("assets/trajectories/a.toml").unwrap(),
    );
    let t = traj.to_str().unwrap();
    assert_bad_input(
        &run(&["nominal", "-t", t, "--out", t]),
        &["--out", "destroy"],
    );
}

/// A port that cannot be opened is bad input: exit 2, naming the path.
#[test]
fn ports_that_cannot_be_opened_exit_2() {
    let o = run(&[
        "fly",
        "-t",
        "a",
        "--link",
        "serial",
        "--vtol",
        "/nonexistent-v",
        "--arm",
        "/nonexistent-a",
        "--state",
        "sim",
        "--truth",
        "127.0.0.1:9",
    ]);
    assert_bad_port(&o, &["/nonexistent-"]);
    assert_bad_port(
        &run(&["calibrate", "--arm", "/nonexistent-a"]),
        &["/nonexistent-a"],
    );
    assert_bad_port(
        &run(&["motor-test", "--vtol", "/nonexistent-v", "--yes"]),
        &["/nonexistent-v"],
    );
}

/// Exit 2, the last line of stderr naming the port (a calibration warning may come first).
fn assert_bad_port(o: &Output, needles: &[&str]) {
    assert_eq!(o.status.code(), Some(2), "{}", stderr(o));
    let e = stderr(o);
    let last = e.trim_end().lines().last().unwrap_or_default();
    for n in needles {
        assert!(last.contains(n), "`{n}` missing from: {e}");
    }
}

/// `tune`: Table I's gains are refused with one line naming the unstable mode; the flying
/// default reports its margins (JSON); NaN gains name their field; `--out` never overwrites its
/// input.
#[test]
fn tune_names_the_unstable_mode_and_reports_the_default_margins() {
    let o = run(&["tune", "--gains", "assets/gains/paper.toml"]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("pitch") && err.contains("unstable") && err.contains("ζ = -0.00"),
        "{err}"
    );
    let o = run(&["tune", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["stable"], true);
    assert!(j["delay_margin_s"].as_f64().unwrap() > 0.03, "{j}");
    let least = j["modes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["damping"].as_f64().unwrap())
        .fold(1.0, f64::min);
    assert!(least >= 0.3, "{j}");
    assert!(j["gain_margins"].as_array().unwrap().len() == 5, "{j}");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/gains/paper.toml"
    ))
    .unwrap()
    .replace("k_r0_d = [0.3, 0.3, 0.3]", "k_r0_d = [nan, 0.3, 0.3]");
    let g = scratch("nan-gains.toml", &text);
    let o = run(&["tune", "--gains", g.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("vtol.k_r0_d[0]"), "{}", stderr(&o));
    let o = run(&[
        "tune",
        "--gains",
        "assets/gains/paper.toml",
        "--out",
        "assets/gains/paper.toml",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("would destroy it"), "{}", stderr(&o));
}

/// A small sweep: (b) with a 3 s ramp and 2 s of oscillation, two latencies × two seeds.
const SMALL_SWEEP: &str = "trajectory = \"b\"\nramp = 3.0\nduration = 2.0\n\
    seeds = { from = 1, to = 2 }\n\
    [[vary]]\nparameter = \"sim.state_latency\"\nvalues = [0.0, 0.01]\n\
    [[vary]]\nparameter = \"gains.vtol.k_p0_p\"\nvalues = [12.0]\n";

/// Where a test's sweep `name` writes.
fn sweep_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("pam-station-sweep-{}-{name}", std::process::id()))
}

/// [`sweep_path`], emptied.
fn sweep_dir(name: &str) -> PathBuf {
    let d = sweep_path(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn read(p: &std::path::Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The same sweep file gives the same rows, byte for byte, on one thread and on two; every
/// output is there and the rows name their parameters.
#[test]
fn sweep_rows_are_the_same_whatever_the_thread_count() {
    let file = scratch("small-sweep.toml", SMALL_SWEEP);
    let f = file.to_str().unwrap();
    let (one, two) = (sweep_dir("t1"), sweep_dir("t2"));
    for (dir, threads) in [(&one, "1"), (&two, "2")] {
        let o = run(&[
            "sweep",
            f,
            "--out",
            dir.to_str().unwrap(),
            "--threads",
            threads,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        // Not a terminal: no progress bar, nothing but errors on stderr.
        assert!(stderr(&o).is_empty(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.contains("by sim.state_latency"), "{out}");
    }
    for name in ["runs.csv", "runs.json"] {
        assert_eq!(read(&one.join(name)), read(&two.join(name)), "{name}");
    }
    let csv = read(&one.join("runs.csv"));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "run,seed,sim.state_latency,gains.vtol.k_p0_p,ee_error_mean_m,ee_error_std_m,\
         com_error_mean_m,joint_error_mean_rad,failsafe,failsafe_t_s,flight_time_s,refused"
    );
    assert_eq!(lines.len(), 5);
    assert!(lines[1].starts_with("0,1,0.0,12.0,"), "{}", lines[1]);
    assert!(lines[4].starts_with("3,2,0.01,12.0,"), "{}", lines[4]);
    // Every run flew the task: an error in millimetres, no failsafe.
    for l in &lines[1..] {
        let ee: f64 = l.split(',').nth(4).unwrap().parse().unwrap();
        assert!(ee > 1e-4 && ee < 0.2, "{l}");
    }
    // The latency changes the flight (the override reaches the simulator).
    assert_ne!(lines[1].split(',').nth(4), lines[3].split(',').nth(4));
    let summary: serde_json::Value =
        serde_json::from_str(&read(&one.join("summary.json"))).unwrap();
    assert_eq!(summary["all"]["runs"], 4);
    assert_eq!(
        summary["by_parameter"][0]["bins"].as_array().unwrap().len(),
        2
    );
    assert!(read(&one.join("sweep.svg")).starts_with("<svg"));
}

/// `[pacing]` shortens the flight around the task, not the task: seed for seed the brisk
/// flights' end-effector error over the steady oscillation is the paced ones' within a few
/// tenths of a millimetre, in at least 10 s less flight. A take-off too brisk for the rotors is
/// refused by the same arming checks, as a row.
#[test]
fn sweep_pacing_shortens_the_flight_not_the_task() {
    let base = "trajectory = \"b\"\nramp = 3.0\nduration = 3.0\nseeds = { from = 1, to = 3 }\n";
    let brisk = "[pacing]\nclimb_speed = 1.0\nspeed = 1.0\narm_rate = 4.0\nmin_segment = 0.8\n\
                 hover = 0.0\nspool_up = 0.2\nauto_disarm = 0.2\n";
    let rows = |name: &str, text: &str| -> Vec<Vec<String>> {
        let file = scratch(&format!("{name}.toml"), text);
        let dir = sweep_dir(name);
        let o = run(&[
            "sweep",
            file.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        read(&dir.join("runs.csv"))
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect()
    };
    let paced = rows("paced", base);
    let quick = rows("brisk", &format!("{base}{brisk}"));
    // The summary says it was not a first flight's pacing.
    let said = read(&sweep_path("brisk").join("summary.json"));
    assert!(
        said.contains("climb_speed 1 m/s") && said.contains("spool_up 0.2 s"),
        "{said}"
    );
    assert!(!read(&sweep_path("paced").join("summary.json")).contains("pacing"));
    assert_eq!((paced.len(), quick.len()), (3, 3));
    // run, seed, ee_error_mean_m, ee_error_std_m, com, joint, failsafe, t, flight_time_s, refused
    for (a, b) in paced.iter().zip(&quick) {
        assert!(
            a[6].is_empty() && b[6].is_empty() && b[9].is_empty(),
            "{a:?} {b:?}"
        );
        let (ea, eb): (f64, f64) = (a[2].parse().unwrap(), b[2].parse().unwrap());
        assert!(
            (ea - eb).abs() < 5e-4,
            "seed {}: {ea} m against {eb} m",
            a[1]
        );
        let (ta, tb): (f64, f64) = (a[8].parse().unwrap(), b[8].parse().unwrap());
        assert!(tb < ta - 10.0, "seed {}: {tb} s against {ta} s", a[1]);
    }
    let reckless = rows(
        "reckless",
        &format!("{base}[pacing]\nclimb_speed = 1.5\nmin_segment = 0.5\n"),
    );
    for r in &reckless {
        assert!(
            r[9].contains("infeasible") && r[9].contains("thrust"),
            "{r:?}"
        );
    }
}

/// Bad sweeps exit 2 naming the field: an unknown parameter, an empty range, more runs than
/// the cap without --yes, a gain the gains file does not have, an output over the input.
#[test]
fn bad_sweeps_exit_2_naming_the_field() {
    let base = "trajectory = \"b\"\nseeds = { from = 1, to = 3 }\n";
    let cases = [
        (
            "[[vary]]\nparameter = \"sim.weight\"\nvalues = [1.0]\n",
            vec!["vary[0].parameter", "unknown parameter `sim.weight`"],
        ),
        (
            "[[vary]]\nparameter = \"sim.offset\"\nfrom = 0.1\nto = 0.0\nsteps = 3\n",
            vec!["vary[0].from", "empty range"],
        ),
        (
            "[[vary]]\nparameter = \"sim.offset\"\nvalues = []\n",
            vec!["vary[0].values", "empty"],
        ),
        ("max_runs = 2\n", vec!["max_runs", "3 runs", "--yes"]),
        (
            "[[vary]]\nparameter = \"gains.vtol.k_q\"\nvalues = [1.0]\n",
            vec!["gains.vtol.k_q", "no field `vtol.k_q`"],
        ),
        (
            "[[vary]]\nparameter = \"gains.vtol.k_p0_p\"\nvalues = [-1.0]\n",
            vec!["k_p0_p"],
        ),
    ];
    for (extra, needles) in cases {
        let file = scratch("bad-sweep.toml", &format!("{base}{extra}"));
        let o = run(&[
            "sweep",
            file.to_str().unwrap(),
            "--out",
            sweep_dir("bad").to_str().unwrap(),
        ]);
        let mut n = needles.clone();
        n.push("bad-sweep.toml");
        assert_bad_input(&o, &n);
    }
    // The seeds' range empty.
    let file = scratch(
        "bad-sweep.toml",
        "trajectory = \"b\"\nseeds = { from = 4, to = 1 }\n",
    );
    assert_bad_input(
        &run(&["sweep", file.to_str().unwrap()]),
        &["seeds", "empty range"],
    );
    // An output that is the sweep file itself is refused before anything flies.
    let dir = sweep_dir("clash");
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("runs.csv");
    std::fs::write(&input, SMALL_SWEEP).unwrap();
    let o = run(&[
        "sweep",
        input.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_bad_input(&o, &["--out", "destroy"]);
    assert_eq!(read(&input), SMALL_SWEEP);
}

/// The cluster path: the emitted commands, run one by one, and --collect give the rows and the
/// summary of a local sweep.
#[test]
fn emitted_chunks_collected_give_the_local_rows() {
    let file = scratch("chunked-sweep.toml", SMALL_SWEEP);
    let f = file.to_str().unwrap();
    let local = sweep_dir("local");
    let o = run(&["sweep", f, "--out", local.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let chunks = sweep_dir("chunks");
    let o = run(&[
        "sweep",
        f,
        "--emit-jobs",
        "--chunks",
        "3",
        "--out",
        chunks.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let jobs = String::from_utf8(o.stdout).unwrap();
    let lines: Vec<&str> = jobs.lines().collect();
    assert_eq!(lines.len(), 3, "{jobs}");
    assert!(lines[1].contains("--chunk 2/3"), "{jobs}");
    // Run each from elsewhere: the commands are self-contained.
    for l in &lines {
        let o = Command::new("sh")
            .args(["-c", l])
            .current_dir(std::env::temp_dir())
            .output()
            .unwrap();
        assert!(o.status.success(), "{l}: {}", stderr(&o));
    }
    // Collecting before every chunk is there names the missing one.
    let partial = sweep_dir("partial");
    std::fs::create_dir_all(&partial).unwrap();
    let first = std::fs::read_dir(&chunks)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let name = first.file_name().unwrap();
    std::fs::create_dir_all(partial.join(name)).unwrap();
    for n in ["runs.json", "chunk.json"] {
        std::fs::copy(first.join(n), partial.join(name).join(n)).unwrap();
    }
    assert_bad_input(
        &run(&["sweep", "--collect", partial.to_str().unwrap()]),
        &["1 of 3 chunks", "missing"],
    );
    let o = run(&["sweep", "--collect", chunks.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    for name in [
        "runs.csv",
        "runs.json",
        "summary.txt",
        "summary.json",
        "sweep.svg",
    ] {
        assert_eq!(read(&local.join(name)), read(&chunks.join(name)), "{name}");
    }
}

/// `plot` draws each kind from records into SVG and PNG, with units on the axes; a record
/// without a needed series is named (exit 2), and the figure is never written over a record.
#[test]
fn plot_draws_each_kind_and_names_a_missing_series() {
    let dir = sweep_dir("plot");
    std::fs::create_dir_all(&dir).unwrap();
    let mut recs = Vec::new();
    for mode in ["minimal", "dynamic"] {
        let rec = dir.join(format!("{mode}.rec"));
        let o = run(&[
            "fly",
            "-t",
            "b",
            "--duration",
            "3",
            "--feedforward",
            mode,
            "--record",
            rec.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        recs.push(rec.to_str().unwrap().to_string());
    }
    for (kind, needles) in [
        ("ee", vec!["x [m]", "height −z [m]", "reference"]),
        (
            "series",
            vec![
                "t [s]",
                "pitch θ0 [deg]",
                "joint angle [deg]",
                "EE error [mm]",
            ],
        ),
        ("modes", vec!["minimal", "dynamic", "x [m]"]),
    ] {
        let out = dir.join(format!("{kind}.svg"));
        let mut args = vec!["plot"];
        args.extend(recs.iter().map(String::as_str));
        args.extend(["--kind", kind, "--out", out.to_str().unwrap()]);
        let o = run(&args);
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        let svg = read(&out);
        assert!(svg.starts_with("<svg"), "{kind}");
        for n in needles {
            assert!(svg.contains(n), "{kind}: `{n}` missing");
        }
    }
    let png = dir.join("ee.png");
    let o = run(&["plot", &recs[1], "--out", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(&std::fs::read(&png).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    // A record whose desired end effector was not written.
    let text = pam_station::telemetry::record::read_text(std::path::Path::new(&recs[1])).unwrap();
    let broken = dir.join("broken.rec");
    std::fs::write(&broken, text.replacen(",ee_x_d_1,", ",ee_x_wanted_1,", 1)).unwrap();
    assert_bad_input(
        &run(&[
            "plot",
            broken.to_str().unwrap(),
            "--out",
            dir.join("b.svg").to_str().unwrap(),
        ]),
        &["broken.rec", "ee_x_d_1"],
    );
    assert_bad_input(
        &run(&["plot", &recs[0], "--out", &recs[0]]),
        &["--out", "destroy"],
    );
    assert_bad_input(
        &run(&[
            "plot",
            &recs[0],
            "--out",
            dir.join("f.pdf").to_str().unwrap(),
        ]),
        &["--out", ".svg or .png"],
    );
}

/// `goto --json`: one object with the contract's keys, whose duration is the library's and
/// whose binding limit is named; an array for a waypoint file, in order (issue 30).
#[test]
fn goto_json_has_the_target_split_duration_and_binding_limit() {
    use pam_station::flatness::transfer::{self, Split, Target};
    let o = run(&["goto", "--ee", "0.3,-0.7", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let keys: Vec<&String> = j.as_object().unwrap().keys().collect();
    assert_eq!(keys.len(), 4, "{j}");
    assert_eq!(j["target"]["ee"], serde_json::json!([0.3, -0.7]));
    assert_eq!(j["split"], "both");
    let site =
        pam_station::vehicle::Site::from_toml(include_str!("../../assets/sites/lab.toml")).unwrap();
    let v = paper();
    let start = transfer::hover_pose(&v, [0.0, -1.0]);
    let t = transfer::plan_transfer(
        &v,
        &site,
        &start,
        Target::EndEffector([0.3, -0.7]),
        Split::Both,
        &Default::default(),
    )
    .unwrap();
    assert_eq!(j["duration_s"].as_f64(), Some(t.duration));
    assert_eq!(j["binding_limit"]["kind"], t.binding.kind());
    assert_eq!(j["binding_limit"]["subject"], t.binding.subject());
    assert!(j["binding_limit"]["text"]
        .as_str()
        .unwrap()
        .contains(" at its "));

    let wp = scratch(
        "goto.toml",
        "[[waypoint]]\nee = [0.3, -0.7]\nsplit = \"arm\"\n\n[[waypoint]]\nbase = [0.5, -1.2]\n",
    );
    let o = run(&["goto", "--waypoints", wp.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = j.as_array().expect("an array for a waypoint file");
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0]["split"], "arm");
    assert_eq!(rows[1]["target"]["base"], serde_json::json!([0.5, -1.2]));
    assert_eq!(rows[1]["split"], "base");
    for r in rows {
        assert!(r["duration_s"].as_f64().unwrap() > 0.0, "{r}");
    }
}

/// `goto` in words: the duration with its unit, the binding limit, the whole flight.
#[test]
fn goto_prints_the_duration_and_binding_limit_in_words() {
    let o = run(&["goto", "--ee", "0.3,-0.7", "--split", "arm"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8(o.stdout).unwrap();
    assert!(
        s.contains("split arm: ") && s.contains(" s, bound by "),
        "{s}"
    );
    assert!(s.contains("P0 holds"), "{s}");
    assert!(
        s.contains("flight: take-off, unfold, 1 transfer, hold 2.0 s, fold, land"),
        "{s}"
    );
    let o = run(&["goto", "--help"]);
    let h = String::from_utf8(o.stdout).unwrap();
    assert!(
        h.contains("(0.1 m)²") && h.contains("(1 rad)²"),
        "the cost is stated: {h}"
    );
}

/// A refused target exits 2 with one line naming the split and the binding constraint.
#[test]
fn goto_refusals_name_the_split_and_the_constraint() {
    assert_bad_input(
        &run(&["goto", "--ee", "0.3,0.1"]),
        &["split `both`", "the ground", "below the ground"],
    );
    assert_bad_input(
        &run(&["goto", "--ee", "0.5,-0.5", "--split", "arm"]),
        &["split `arm`", "out of reach"],
    );
    assert_bad_input(
        &run(&["goto", "--ee", "0,-0.9", "--split", "arm"]),
        &["split `arm`", "a joint limit", "joint 1_2"],
    );
    assert_bad_input(
        &run(&["goto", "--base", "3.5,-1"]),
        &["split `base`", "geofence", "P0 (x)"],
    );
    let site = scratch(
        "small-site.toml",
        "name = \"small\"\ngeofence_min = [-0.2, -1.0, -3.0]\ngeofence_max = [0.2, 1.0, 0.1]\n",
    );
    assert_bad_input(
        &run(&["goto", "--ee", "0.9,-0.9", "--site", site.to_str().unwrap()]),
        &["split `both`", "geofence"],
    );
}

/// Bad flags and waypoint files exit 2 with one line naming the flag, or the file and field;
/// nothing panics.
#[test]
fn goto_bad_input_names_the_flag_or_the_file_and_field() {
    for (args, needles) in [
        (vec!["goto", "--ee", "abc"], vec!["--ee", "X,Z"]),
        (vec!["goto", "--ee", "0.3,nan"], vec!["--ee"]),
        (vec!["goto", "--ee", "1,2,3"], vec!["--ee"]),
        (
            vec!["goto", "--base", "0,-1", "--split", "arm"],
            vec!["--split", "end-effector"],
        ),
        (vec!["goto"], vec!["--ee", "--base", "--waypoints"]),
        (
            vec!["goto", "--waypoints", "/nonexistent/w.toml"],
            vec!["/nonexistent/w.toml"],
        ),
    ] {
        let o = run(&args);
        assert_bad_input(&o, &needles);
        assert!(!stderr(&o).contains("panicked"));
    }
    for (name, text, field) in [
        ("empty.toml", "", "waypoint"),
        (
            "none.toml",
            "[[waypoint]]\nsplit = \"arm\"\n",
            "waypoint[0]",
        ),
        (
            "split.toml",
            "[[waypoint]]\nee = [0.3, -0.7]\n[[waypoint]]\nee = [0.2, -0.7]\nsplit = \"elbow\"\n",
            "waypoint[1].split",
        ),
        ("short.toml", "[[waypoint]]\nee = [0.3]\n", "waypoint[0].ee"),
        (
            "typo.toml",
            "[[waypoint]]\nee = [0.3, -0.7]\nspeed = 1.0\n",
            "waypoint[0]",
        ),
        (
            "refused.toml",
            "[[waypoint]]\nee = [0.3, -0.7]\n[[waypoint]]\nee = [0.3, 0.2]\n",
            "waypoint[1]",
        ),
    ] {
        let p = scratch(name, text);
        let o = run(&["goto", "--waypoints", p.to_str().unwrap()]);
        assert_bad_input(&o, &[name, field]);
    }
}

/// `tune --step L --fly --json` as a JSON object.
fn step_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["tune", "--fly", "--json"];
    all.extend_from_slice(args);
    let o = run(&all);
    assert_eq!(o.status.code(), Some(0), "{all:?}: {}", stderr(&o));
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

/// A reference step flown on the simulator against the linearised loop's prediction (issue
/// 30): on the ideal model the two are the same loop (to the sampling and the linearisation),
/// on the realistic one (lags, latency, the +6 cm offset, noise, seed 1) they still agree.
#[test]
fn a_flown_step_agrees_with_its_prediction() {
    let metric = |v: &serde_json::Value, side: &str, key: &str| {
        v[side][key]
            .as_f64()
            .unwrap_or_else(|| panic!("{side}.{key} in {v}"))
    };
    for (model, loop_, rise_tol, over_tol) in [
        ("ideal", "x", 0.01, 0.005),
        ("ideal", "q1", 0.01, 0.005),
        ("realistic", "x", 0.05, 0.03),
        ("realistic", "z", 0.05, 0.03),
    ] {
        let v = step_json(&["--step", loop_, "--model", model]);
        assert_eq!(v["loop"], loop_);
        let (rp, rm) = (
            metric(&v, "predicted", "rise_time_s"),
            metric(&v, "measured", "rise_time_s"),
        );
        assert!(
            (rm - rp).abs() <= rise_tol * rp,
            "{model} {loop_}: rise {rm} s against {rp} s predicted"
        );
        let (op, om) = (
            metric(&v, "predicted", "overshoot"),
            metric(&v, "measured", "overshoot"),
        );
        assert!(
            (om - op).abs() <= over_tol,
            "{model} {loop_}: overshoot {om} against {op} predicted"
        );
        assert!(metric(&v, "measured", "settling_time_s") > 0.0);
        assert_eq!(v["agrees"], true, "{v}");
    }
    // The x loop of the flying gains overshoots, the z loop barely: the ordering the
    // analysis gives, measured.
    let x = step_json(&["--step", "x"]);
    let z = step_json(&["--step", "z"]);
    assert!(metric(&x, "measured", "overshoot") > metric(&z, "measured", "overshoot") + 0.1);
    // The step is said in the loop's unit: 10° for a link, 5 cm for a position.
    assert_eq!(step_json(&["--step", "q2"])["step"], 10.0);
    assert_eq!(z["step"], 0.05);
}

#[test]
fn tune_step_refuses_what_it_cannot_fly() {
    for (args, says) in [
        (&["tune", "--step", "pitch"][..], "pitch step"),
        (&["tune", "--step", "q3"][..], "x, z or q1 … q2"),
        (&["tune", "--step", "y"][..], "not a loop of this vehicle"),
        (&["tune", "--step", "z", "--size", "0"][..], "--size"),
        (&["tune", "--step", "z", "--size", "nan"][..], "--size"),
        (&["tune", "--step", "q1", "--size", "45"][..], "at most 30°"),
        (&["tune", "--fly"][..], "--step"),
        (&["tune", "--step", "z", "--out", "g.toml"][..], "--out"),
    ] {
        let o = run(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
}

/// Inputs a bad-input sweep found accepted, destroyed or misnamed (issue 29): each is refused
/// with exit 2 in one line naming the flag, the file or the field, and nothing is destroyed.
#[test]
fn a_record_never_overwrites_an_input_and_odd_flags_name_themselves() {
    let vehicle = scratch("own-vehicle.toml", PAPER);
    let gains = scratch("own-gains.toml", PAPER_GAINS);
    let v = vehicle.to_str().unwrap();
    // The vehicle names its gains relative to its folder: point it at the scratch copy.
    std::fs::write(
        &vehicle,
        PAPER.replace("\"../gains/paper-robust.toml\"", "\"own-gains.toml\""),
    )
    .unwrap();
    let before = std::fs::read(&vehicle).unwrap();
    for over in [v, gains.to_str().unwrap()] {
        let o = run(&[
            "fly",
            "-t",
            "a",
            "--duration",
            "0",
            "--vehicle",
            v,
            "--record",
            over,
        ]);
        assert_bad_input(&o, &["--record", "destroy"]);
    }
    assert_eq!(
        std::fs::read(&vehicle).unwrap(),
        before,
        "the vehicle file was written"
    );
    // A record's metadata is read back with the same care as a flag.
    let rec = scratch("rate.rec", "");
    let o = run(&[
        "fly",
        "-t",
        "a",
        "--duration",
        "0",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    for (field, from, to) in [
        (
            "vtol_rate_hz",
            "# vtol_rate_hz: 500.0",
            "# vtol_rate_hz: 1e9",
        ),
        (
            "vtol_rate_hz",
            "# vtol_rate_hz: 500.0",
            "# vtol_rate_hz: NaN",
        ),
        ("duration_s", "# duration_s: 0.0", "# duration_s: NaN"),
    ] {
        assert!(text.contains(from), "{from} not in the record");
        let bad = scratch("bad-meta.rec", &text.replacen(from, to, 1));
        let out = rec.with_file_name("replayed.rec");
        let o = run(&[
            "replay",
            bad.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_bad_input(&o, &["bad-meta.rec", field]);
    }
    // A record whose time is not finite.
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let header = lines.iter().position(|l| !l.starts_with('#')).unwrap();
    assert!(lines[header].starts_with("tick,t,"), "{}", lines[header]);
    for l in lines
        .iter_mut()
        .skip(header + 1)
        .filter(|l| !l.starts_with('#'))
    {
        let mut fields: Vec<&str> = l.split(',').collect();
        fields[1] = "NaN";
        *l = fields.join(",");
    }
    let nan_t = scratch("nan-t.rec", &(lines.join("\n") + "\n"));
    assert_bad_input(
        &run(&["inspect", nan_t.to_str().unwrap()]),
        &["nan-t.rec", "`t`"],
    );
    // Outputs that cannot be written are the operator's to mend, and leave nothing behind.
    let dir = rec.with_file_name("a-folder");
    std::fs::create_dir_all(&dir).unwrap();
    let d = dir.to_str().unwrap();
    assert_bad_input(
        &run(&["nominal", "-t", "a", "--out", d]),
        &["--out", "directory"],
    );
    assert!(!rec.with_file_name("a-folder.partial").exists());
    let missing = dir.join("missing/x.csv");
    assert_bad_input(
        &run(&[
            "inspect",
            rec.to_str().unwrap(),
            "--csv",
            missing.to_str().unwrap(),
        ]),
        &["--csv"],
    );
    // Flags that did not name themselves, or were taken without a word.
    assert_bad_input(&run(&["gui", "--exit-after", "inf"]), &["--exit-after"]);
    assert_bad_input(&run(&["gui", "--exit-after", "1e30"]), &["--exit-after"]);
    assert_bad_input(
        &run(&["hil", "--reverse-rotor", "99"]),
        &["--reverse-rotor"],
    );
    assert_bad_input(
        &run(&["hil", "--overload-servo", "99"]),
        &["--overload-servo"],
    );
    assert_bad_input(
        &run(&["fly", "-t", "a", "--calibration", "/nonexistent.toml"]),
        &["--calibration", "--link serial"],
    );
    for args in [
        &["identify", "--seed", "-1"][..],
        &["sim", "--inputs", "x.csv", "--seed", "-1"][..],
        &[
            "sweep",
            "assets/sweeps/robustness-paper.toml",
            "--threads",
            "-1",
        ][..],
    ] {
        let o = run(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(args[args.len() - 2]),
            "{args:?}: the flag is not named: {e}"
        );
    }
}

/// `goto --fly` (issue 30): the plan flown through the station's request, the arrival read
/// from the record. On the ideal model the end effector ends within a millimetre of the
/// target. On the realistic one, unidentified, it misses by the arm's +6 cm attachment offset
/// that the station's model does not know: not reached, exit 1, and the JSON says by how much.
#[test]
fn a_flown_goto_reaches_its_target() {
    let o = run(&["goto", "--ee", "0.3,-0.7", "--fly", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let e = v["final_ee_error_m"]
        .as_f64()
        .expect("final_ee_error_m after a flight");
    assert!((0.0..0.002).contains(&e), "ideal: {e} m from the target");
    assert_eq!(v["split"], "both");
    let o = run(&[
        "goto",
        "--ee",
        "0.3,-0.7",
        "--fly",
        "--model",
        "realistic",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("not reached"), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let e = v["final_ee_error_m"]
        .as_f64()
        .expect("final_ee_error_m after a flight");
    assert!(
        (0.04..0.08).contains(&e),
        "realistic: {e} m, not the 6 cm offset"
    );
    // Identified, the station plans on its model (the offset and the masses known): the same
    // target is reached within the 2 cm the issue allows, the transfer longer, bound by the
    // offset's nominal (its pitch must converge).
    let id = scratch("goto-identified.toml", "");
    let o = run(&[
        "identify",
        "--model",
        "realistic",
        "--out",
        id.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = run(&[
        "goto",
        "--ee",
        "0.3,-0.7",
        "--fly",
        "--model",
        "realistic",
        "--identified",
        id.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let e = v["final_ee_error_m"].as_f64().expect("final_ee_error_m");
    assert!(
        (0.0..0.02).contains(&e),
        "identified: {e} m from the target"
    );
    assert_eq!(v["binding_limit"]["kind"], "nominal", "{v}");
    assert!(v["duration_s"].as_f64().is_some_and(|d| d > 0.585), "{v}");
    // A queue: the last waypoint's row carries the arrival.
    let w = scratch(
        "fly-waypoints.toml",
        "[[waypoint]]\nee = [0.3, -0.7]\n\n[[waypoint]]\nbase = [0.2, -1.1]\n",
    );
    let o = run(&[
        "goto",
        "--waypoints",
        w.to_str().unwrap(),
        "--fly",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v.as_array().expect("an array");
    assert!(rows[0].get("final_ee_error_m").is_none(), "{v}");
    assert!(
        rows[1]["final_ee_error_m"]
            .as_f64()
            .is_some_and(|e| e < 0.002),
        "{v}"
    );
    // The text says it in words.
    let o = run(&["goto", "--base", "0.2,-1.1", "--fly"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("flown: the end effector (ground truth)") && out.contains("reached"),
        "{out}"
    );
    // Fly options without --fly are refused, naming the flag.
    let o = run(&["goto", "--ee", "0.3,-0.7", "--seed", "3"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--fly"), "{}", stderr(&o));
}

/// A flown goto's record holds its targets (issue 30): the request (`goto_from`, `goto`), and
/// each transfer's target as an event at the tick it starts, in order. `inspect` names them, and
/// `replay` plans the goto again on the same model and flies the same rows.
#[test]
fn a_goto_record_holds_its_targets_and_replays_them() {
    let w = scratch(
        "record-waypoints.toml",
        "[[waypoint]]\nee = [0.3, -0.7]\n\n[[waypoint]]\nbase = [0.2, -1.1]\n",
    );
    let rec = scratch("goto.rec", "");
    let o = run(&[
        "goto",
        "--waypoints",
        w.to_str().unwrap(),
        "--fly",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    assert!(text.contains("\n# goto_from: "), "no goto_from");
    let targets: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("# event: target "))
        .collect();
    assert_eq!(targets.len(), 2, "{targets:?}");
    let tick = |l: &str| -> u64 { l.split_whitespace().nth(3).unwrap().parse().unwrap() };
    assert!(tick(targets[0]) < tick(targets[1]), "{targets:?}");
    assert!(
        targets[0].contains(" 1. ") && targets[1].contains(" 2. "),
        "{targets:?}"
    );
    // The second starts where the first transfer ends: its duration after the first, in ticks
    // of the 500 Hz loop.
    let first_s: f64 = targets[0]
        .split(": ")
        .nth(2)
        .and_then(|d| d.split(" s").next())
        .and_then(|d| d.parse().ok())
        .unwrap_or_else(|| panic!("no duration in {}", targets[0]));
    let gap = (tick(targets[1]) - tick(targets[0])) as f64 / 500.0;
    assert!((gap - first_s).abs() < 0.004, "{gap} s against {first_s} s");
    let o = run(&["inspect", rec.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.matches("transfer to target").count(), 2, "{out}");
    let again = rec.with_file_name("goto-again.rec");
    let o = run(&[
        "replay",
        rec.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let read = |p: &std::path::Path| pam_station::telemetry::read_record_file(p).unwrap();
    let (original, replayed) = (read(&rec), read(&again));
    assert!(original.len() > 1000, "{} rows", original.len());
    crate::station::assert_same_rows(&original, &replayed);
    let targets = |r: &pam_station::telemetry::Record| -> Vec<(u64, String)> {
        r.events()
            .into_iter()
            .filter(|e| e.kind == "target")
            .map(|e| (e.tick, e.detail))
            .collect()
    };
    assert_eq!(targets(&original), targets(&replayed));
    // The site is in the record, and the replay flies in it: a geofence that the base target
    // is outside of refuses the replay's plan.
    assert!(
        text.contains("\n# site_file: ") && text.contains("\n# site: name = \"lab\"\n"),
        "no site"
    );
    let fenced = scratch(
        "goto-fenced.rec",
        &text.replacen(
            "# site: geofence_max = [3.0, 3.0, 0.1]",
            "# site: geofence_max = [0.1, 3.0, 0.1]",
            1,
        ),
    );
    let o = run(&[
        "replay",
        fenced.to_str().unwrap(),
        "--out",
        rec.with_file_name("goto-fenced-again.rec")
            .to_str()
            .unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("geofence"), "{}", stderr(&o));
    // A goto record from before its targets were written is refused, naming the field.
    let old: String = text
        .lines()
        .filter(|l| !l.starts_with("# goto"))
        .map(|l| format!("{l}\n"))
        .collect();
    let old_rec = scratch("goto-old.rec", &old);
    let o = run(&[
        "replay",
        old_rec.to_str().unwrap(),
        "--out",
        rec.with_file_name("goto-old-again.rec").to_str().unwrap(),
    ]);
    assert_bad_input(&o, &["goto-old.rec", "goto_from"]);
}
