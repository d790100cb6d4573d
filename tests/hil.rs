//! The serial path end to end: `pam-station hil` on pseudo-terminals, flown by
//! `pam-station fly --link serial`, in real time. One test, sequential scenarios, so that the
//! real-time runs never share the two cores with each other.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The real-time tests take turns: two HILs and two real-time loops on two cores would test the
/// machine, not the code.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn turn() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pam-station"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

struct Hil {
    child: Child,
    vtol: String,
    arm: String,
    /// The HIL's NatNet server on loopback.
    natnet: String,
}

impl Hil {
    fn start(extra: &[&str]) -> Self {
        let mut child = bin()
            .args(["hil", "--model", "realistic"])
            .args(extra)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the HIL");
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let mut path = |prefix: &str| {
            let l = lines.next().unwrap().unwrap();
            l.strip_prefix(prefix)
                .unwrap_or_else(|| panic!("{l}"))
                .to_string()
        };
        let vtol = path("vtol: ");
        let arm = path("arm: ");
        let natnet = path("natnet: ");
        Self {
            child,
            vtol,
            arm,
            natnet,
        }
    }
}

impl Drop for Hil {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn num(json: &str, key: &str) -> f64 {
    let k = format!("\"{key}\": ");
    let i = json
        .find(&k)
        .unwrap_or_else(|| panic!("no {key} in {json}"))
        + k.len();
    let rest = &json[i..];
    let end = rest.find([',', '}']).unwrap();
    rest[..end].trim().parse().unwrap_or(f64::NAN)
}

/// Calibrates the HIL's arm into a scratch file and returns its path.
fn calibrate(hil: &Hil) -> String {
    calibrate_into(hil, &[], "calibration.toml")
}

/// `pam-station calibrate` on the HIL's arm with `extra` flags, into scratch file `name`.
fn calibrate_into(hil: &Hil, extra: &[&str], name: &str) -> String {
    let dir = std::env::temp_dir().join(format!("pam-hil-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(name);
    let o = bin()
        .args(["calibrate", "--arm", &hil.arm])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out.to_str().unwrap().to_string()
}

fn fly_serial(hil: &Hil, extra: &[&str]) -> std::process::Child {
    let cal = calibrate(hil);
    fly_serial_with(hil, &[&["--calibration", cal.as_str()], extra].concat())
}

fn fly_serial_with(hil: &Hil, extra: &[&str]) -> std::process::Child {
    bin()
        .args([
            "fly",
            "-t",
            "b",
            "--duration",
            "3",
            "--json",
            "--link",
            "serial",
        ])
        .args(["--vtol", &hil.vtol, "--arm", &hil.arm])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("fly")
}

/// A real-time flight over pseudo-terminals on a shared 2-core machine can be failed by the
/// machine (a stalled HIL is a silent vehicle). One retry, with the first attempt's output shown,
/// so that a flake is visible and a real fault (which fails twice) still fails the test.
fn fly_retrying(hil: &Hil, args: &[&str]) -> (Option<i32>, String, String) {
    let first = finish(fly_serial_with(hil, args));
    if first.0 == Some(0) {
        return first;
    }
    eprintln!(
        "first attempt failed (retrying once): {} {}",
        first.1, first.2
    );
    finish(fly_serial_with(hil, args))
}

fn finish(child: std::process::Child) -> (Option<i32>, String, String) {
    let o = child.wait_with_output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The in-process flight the serial ones are measured against: (b), 3 s, the realistic model
/// with the same seed [m of mean end-effector error].
fn in_process_reference() -> f64 {
    let o = bin()
        .args([
            "fly",
            "-t",
            "b",
            "--duration",
            "3",
            "--json",
            "--model",
            "realistic",
        ])
        .output()
        .unwrap();
    num(&String::from_utf8_lossy(&o.stdout), "ee_error_mean_m")
}

#[test]
fn serial_path_end_to_end() {
    let _turn = turn();
    let reference = in_process_reference();
    assert!(reference.is_finite());

    // 1. A whole flight over the serial path, after the joint calibration it needs.
    {
        let hil = Hil::start(&[]);
        // Uncalibrated, the servos' zeros are off: the arming check refuses.
        let (code, _, err) = finish(fly_serial_with(&hil, &[]));
        assert_eq!(code, Some(2), "{err}");
        assert!(
            err.contains("not ready because") && err.contains("link 1_2 is"),
            "{err}"
        );
        let cal = calibrate(&hil);
        let text = std::fs::read_to_string(&cal).unwrap();
        // The HIL's servos sit at zeros 2048 and 2419 ticks; the rest pose finds them to a few.
        let zeros: Vec<i32> = text
            .lines()
            .filter_map(|l| l.strip_prefix("zero_ticks = "))
            .map(|v| v.parse().unwrap())
            .collect();
        assert!(
            (zeros[0] - 2048).abs() < 30 && (zeros[1] - 2419).abs() < 30,
            "{text}"
        );
        let (code, out, err) = fly_retrying(&hil, &["--calibration", &cal]);
        assert_eq!(code, Some(0), "{out} {err}");
        assert!(out.contains("\"failsafe\": null"), "{out}");
        let ee = num(&out, "ee_error_mean_m");
        assert!(
            ee < 2.0 * reference,
            "serial {ee} m against in-process {reference} m"
        );
        // The loop kept 500 Hz: one tick per 2 ms of flight, no allocation.
        let ticks = num(&out, "ticks");
        let duration = num(&out, "duration_s");
        assert!((ticks * 0.002 - duration).abs() < 0.01, "{out}");
        assert_eq!(num(&out, "allocations"), 0.0);
        assert!(
            num(&out, "vtol_frames") > 1000.0 && num(&out, "arm_frames") > 1000.0,
            "{out}"
        );
        drop(hil);
    }

    // 2. Corrupted bytes at 1 %: rejected by the CRC, the flight completes, the counters say so.
    {
        let hil = Hil::start(&["--corrupt", "0.01"]);
        let cal = calibrate(&hil);
        let (code, out, err) = fly_retrying(&hil, &["--calibration", &cal]);
        assert_eq!(code, Some(0), "{out} {err}");
        assert!(num(&out, "vtol_errors") > 0.0, "{out}");
        assert!(out.contains("\"failsafe\": null"), "{out}");
    }

    // 3. The servos stop answering: the arm link is lost and the vehicle lands, and the loop's
    //    timing does not care (the arm's I/O thread waits, not the loop).
    {
        let hil = Hil::start(&["--stall-servos-after", "14"]);
        let (code, out, err) = finish(fly_serial(&hil, &[]));
        assert_eq!(code, Some(4), "{out} {err}");
        assert!(out.contains("\"reason\": \"arm-link-lost\""), "{out}");
        assert!(num(&out, "period_error_p99_us") < 1000.0, "{out}");
        let ticks = num(&out, "ticks");
        assert!(
            (ticks * 0.002 - num(&out, "duration_s")).abs() < 0.01,
            "{out}"
        );
    }

    // 4. The HIL dies mid-flight: a failsafe within 100 ms of the silence, and the loop ends.
    {
        let mut hil = Hil::start(&[]);
        let fly = fly_serial(&hil, &[]);
        let started = Instant::now();
        std::thread::sleep(Duration::from_secs(6));
        // A second station cannot take a vehicle that is being flown.
        let (code, _, err) = finish(fly_serial_with(&hil, &[]));
        assert_eq!(code, Some(1), "{err}");
        assert!(
            err.contains("cannot open") && err.contains(&hil.vtol),
            "{err}"
        );
        std::thread::sleep(Duration::from_secs(6));
        let _ = hil.child.kill();
        let killed = started.elapsed().as_secs_f64();
        let (code, out, err) = finish(fly);
        assert_eq!(code, Some(4), "{out} {err}");
        let t = num(&out, "t_s");
        // The loop starts a moment after the process; the failsafe follows the kill at once.
        assert!(
            t > killed - 1.5 && t < killed + 0.1,
            "failsafe at {t} s, killed at {killed} s: {out}"
        );
    }
}

#[test]
fn motor_test_finds_a_motor_wired_backwards() {
    let _turn = turn();
    let hil = Hil::start(&[]);
    let o = bin()
        .args(["motor-test", "--vtol", &hil.vtol, "--yes"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "{out}");
    assert_eq!(out.matches(": ok (").count(), 4, "{out}");
    drop(hil);
    let hil = Hil::start(&["--reverse-rotor", "3"]);
    let o = bin()
        .args(["motor-test", "--vtol", &hil.vtol, "--yes"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("rotor 3 spins backwards"), "{out}");
    // Without a confirmation it refuses.
    let o = bin()
        .args(["motor-test", "--vtol", &hil.vtol])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn serial_link_refuses_a_missing_port() {
    let o = bin()
        .args([
            "fly",
            "-t",
            "b",
            "--link",
            "serial",
            "--vtol",
            "/dev/does-not-exist",
            "--arm",
            "/dev/null",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("/dev/does-not-exist: cannot open"), "{e}");
    let o = bin()
        .args(["fly", "-t", "b", "--link", "serial"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// A flight with the station's estimator on the HIL's motion capture.
fn fly_mocap(hil: &Hil, cal: &str, extra: &[&str]) -> std::process::Child {
    let base = [
        "--calibration",
        cal,
        "--state",
        "mocap",
        "--natnet",
        &hil.natnet,
    ];
    fly_serial_with(hil, &[&base[..], extra].concat())
}

/// A record's column, as numbers.
fn column(text: &str, name: &str) -> Vec<f64> {
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let c = header.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| l.split(',').nth(c).unwrap().parse().unwrap_or(f64::NAN))
        .collect()
}

/// The estimator in the loop (issue 8): the HIL streams NatNet on loopback and its IMU over the
/// VTOL link; the station's UKF fuses them into the state the loop flies on.
#[test]
fn mocap_estimator_over_the_hil() {
    let _turn = turn();
    let reference = in_process_reference();
    let dir = std::env::temp_dir().join(format!("pam-mocap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    // 1. Trajectory (b) with the estimator in the loop: within 1.5 times the in-process run.
    //    Calibrated from motion capture first: markers on the links give the joint angles
    //    wherever the arm is, so the zeros come out closer than from the nominal rest pose.
    for attempt in 1..=2 {
        // A fresh HIL each attempt: a failed flight may leave the simulated vehicle on its back.
        let hil = Hil::start(&[]);
        let cal = calibrate_into(&hil, &["--mocap", &hil.natnet], "mocap-calibration.toml");
        let zeros: Vec<i32> = std::fs::read_to_string(&cal)
            .unwrap()
            .lines()
            .filter_map(|l| l.strip_prefix("zero_ticks = "))
            .map(|v| v.parse().unwrap())
            .collect();
        eprintln!("mocap calibration: zeros {zeros:?} (true 2048, 2419)");
        assert!(
            (zeros[0] - 2048).abs() <= 8 && (zeros[1] - 2419).abs() <= 8,
            "{zeros:?}"
        );
        let (code, out, err) = finish(fly_mocap(&hil, &cal, &[]));
        if code != Some(0) && attempt == 1 {
            eprintln!("first attempt failed (retrying once): {out} {err}");
            continue;
        }
        assert_eq!(code, Some(0), "{out} {err}");
        assert!(out.contains("\"failsafe\": null"), "{out}");
        let ee = num(&out, "ee_error_mean_m");
        assert!(
            ee < 1.5 * reference,
            "with the estimator {ee} m against in-process {reference} m"
        );
        eprintln!("mocap (b): {ee} m with the estimator, {reference} m in-process");
        eprintln!(
            "{}",
            err.lines().find(|l| l.contains("estimator:")).unwrap_or("")
        );
        assert!(err.contains("estimator: valid"), "{err}");
        assert!(err.contains(" 0 dropped, 0 out of order"), "{err}");
        assert_eq!(num(&out, "allocations"), 0.0);
        break;
    }

    // 2. A 50 ms gap in the motion capture, airborne: the state rides on the IMU, flagged
    //    degraded, and the flight goes on.
    for attempt in 1..=2 {
        let hil = Hil::start(&["--mocap-gap", "10:0.05"]);
        let cal = calibrate(&hil);
        let rec = dir.join("gap50.rec");
        let (code, out, err) = finish(fly_mocap(&hil, &cal, &["--record", rec.to_str().unwrap()]));
        if code != Some(0) && attempt == 1 {
            eprintln!("first attempt failed (retrying once): {out} {err}");
            continue;
        }
        assert_eq!(code, Some(0), "{out} {err}");
        let text = std::fs::read_to_string(&rec).unwrap();
        // The gap's degraded run is the longest; a loaded machine may flag a tick or two
        // elsewhere (a late pose), which is not the gap.
        let flags = column(&text, "state_degraded");
        let runs: Vec<usize> = flags
            .split(|d| *d != 1.0)
            .map(|r| r.len())
            .filter(|n| *n > 0)
            .collect();
        let degraded = runs.iter().copied().max().unwrap_or(0);
        // Degraded from 25 ms after the last pose before the gap until the first pose after it
        // arrives (the gap's end, up to a camera period, plus 8 ms latency): about 20 ticks.
        eprintln!("mocap 50 ms gap: {degraded} degraded ticks (degraded runs {runs:?})");
        assert!((5..=40).contains(&degraded), "{degraded} degraded ticks");
        let worst_age = column(&text, "state_age")
            .iter()
            .copied()
            .fold(0.0, f64::max);
        assert!(worst_age < 0.05, "the state went stale: {worst_age} s");
        break;
    }

    // 3. A 300 ms gap: the estimator stops after 100 ms and the loop's stale-state failsafe
    //    follows 50 ms later, within 100 ms of that threshold. A machine stall that fires the
    //    failsafe before the gap (the loop's own period error shows it) gets one visible retry.
    for attempt in 1..=2 {
        let hil = Hil::start(&["--mocap-gap", "10:0.3"]);
        let cal = calibrate(&hil);
        let rec = dir.join(format!("gap300-{attempt}.rec"));
        let (code, out, err) = finish(fly_mocap(&hil, &cal, &["--record", rec.to_str().unwrap()]));
        assert_eq!(code, Some(4), "{out} {err}");
        assert!(out.contains("\"reason\": \"state-stale\""), "{out}");
        let failsafe_t = num(&out, "t_s");
        let text = std::fs::read_to_string(&rec).unwrap();
        let t = column(&text, "t");
        let deg = column(&text, "state_degraded");
        // The degraded run that leads into the failsafe: a loaded machine may flag a tick or
        // two degraded earlier in the flight (a late pose), which is not the gap.
        let end = t
            .iter()
            .rposition(|ti| *ti <= failsafe_t + 1e-9)
            .unwrap_or(0);
        let Some(last) = (0..=end).rev().find(|&i| deg[i] == 1.0) else {
            let stall = column(&text, "period_error_us")
                .iter()
                .copied()
                .fold(0.0, f64::max);
            assert!(
                attempt == 1 && stall > 10_000.0,
                "state-stale at {failsafe_t} s with no degraded state before it (worst loop lateness {stall} µs)"
            );
            eprintln!(
                "first attempt failed (retrying once): state-stale at {failsafe_t} s before the gap, the loop {stall} µs late"
            );
            continue;
        };
        let first = (0..=last)
            .rev()
            .take_while(|&i| deg[i] == 1.0)
            .last()
            .unwrap_or(last);
        let earlier = deg[..first].iter().filter(|d| **d == 1.0).count();
        if earlier > 0 {
            eprintln!("mocap 300 ms gap: {earlier} degraded ticks earlier in the flight");
        }
        // Degraded from 25 ms after the last pose; the threshold is 100 + 50 ms after it.
        let last_pose = t[first] - 0.025;
        let late = failsafe_t - (last_pose + 0.15);
        eprintln!("mocap 300 ms gap: failsafe {late} s after the 150 ms threshold");
        assert!(
            (-0.01..=0.1).contains(&late),
            "failsafe at {failsafe_t} s, last pose about {last_pose} s: {late} s after the threshold"
        );
        break;
    }
}
