//! The command line as a user meets it: columns, exact numbers, exit codes, one-line errors.

mod common;
use common::*;
use pam_station::flatness::{evaluate, FeedForwardMode, Workspace};
use std::path::PathBuf;
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pam-station"))
}

fn run(args: &[&str]) -> Output {
    bin()
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run pam-station")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A scratch file unique to this test process.
fn scratch(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pam-station-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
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
        "compare",
        "hil",
        "inspect",
        "calibrate",
        "motor-test",
    ] {
        assert!(s.contains(c), "{c} missing from --help:\n{s}");
    }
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
