//! The serial path end to end: `pam-station hil` on pseudo-terminals, flown by
//! `pam-station fly --link serial` (and `identify`, `calibrate`, `motor-test`), in real time.
//! The tests take turns on one process-wide lock, so that the real-time runs never share the
//! two cores with each other; the HIL and the station run at SCHED_FIFO, and a test that cannot
//! have them fails. No scenario passes without measuring what it is for.

mod common;
#[path = "hil/observer.rs"]
mod observer;

use common::num;
use pam_station::flight::FlightConfig;
use pam_station::telemetry::{read_record_file, Record};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The real-time tests take turns: two HILs and two real-time loops on two cores would test the
/// machine, not the code.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn turn() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

/// The binary under test: this build's, or `PAM_STATION_BIN` (to run these tests again and again
/// against one build while the tree is rebuilt, as the ten-runs-in-a-row check does).
fn bin() -> Command {
    let exe = std::env::var_os("PAM_STATION_BIN")
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_pam-station").into());
    let mut c = Command::new(exe);
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

struct Hil {
    child: Child,
    vtol: String,
    arm: String,
    /// The HIL's NatNet server on loopback.
    natnet: String,
    /// Its truth side channel on loopback: the ground truth and the stand-in pose.
    truth: String,
    /// Its standard error: the episodes when the simulated vehicle fell behind real time.
    log: String,
    /// The ICRA-era board's second port (`--vtol-device mkfl1.7`).
    vtol_aux: Option<String>,
}

impl Hil {
    fn start(extra: &[&str]) -> Self {
        static STARTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = STARTED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let log = scratch(&format!("hil-{n}.err"));
        let mut child = bin()
            // Servos already at the bus's rate, as after `arm-scan --set-baud 1000000`.
            .args(["hil", "--model", "realistic", "--arm-baud", "1000000"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap())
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
        let truth = path("truth: ");
        let next = lines.next().unwrap().unwrap();
        let vtol_aux = next.strip_prefix("vtol-aux: ").map(str::to_string);
        // The HIL said, before its paths, whether it runs at real-time priority.
        let said = std::fs::read_to_string(&log).unwrap_or_default();
        assert_real_time(&said, "the HIL");
        Self {
            child,
            vtol,
            arm,
            natnet,
            truth,
            log,
            vtol_aux,
        }
    }

    /// How far the simulated vehicle fell behind real time, by its own clock, in the episodes
    /// it reported that overlap Unix times [from, to] [s].
    fn behind(&self, from: f64, to: f64) -> f64 {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        text.lines()
            .filter_map(|l| {
                let rest = l.strip_prefix("hil: behind real time by up to ")?;
                let (ms, rest) = rest.split_once(" ms from unix ")?;
                let (a, b) = rest.split_once(" to ")?;
                Some((
                    ms.parse::<f64>().ok()? * 1e-3,
                    a.parse().ok()?,
                    b.parse().ok()?,
                ))
            })
            .filter(|&(_, a, b): &(f64, f64, f64)| b >= from && a <= to)
            .map(|(l, _, _)| l)
            .fold(0.0, f64::max)
    }
}

/// The vehicle and the station run at SCHED_FIFO in these tests, as in flight, so that each
/// scenario measures the station and not the machine's other load: a refusal fails the test,
/// saying so (CI runs as root; elsewhere, grant CAP_SYS_NICE).
fn assert_real_time(stderr: &str, who: &str) {
    assert!(
        !stderr.contains("real time refused")
            && !stderr.contains("at normal priority")
            && !stderr.contains("SCHED_FIFO 50 refused"),
        "{who} could not run at real-time priority (SCHED_FIFO); these tests need it: run them \
         as root or with CAP_SYS_NICE:\n{stderr}"
    );
}

/// Now, in Unix time [s].
fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

impl Drop for Hil {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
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

fn fly_serial_with(hil: &Hil, extra: &[&str]) -> std::process::Child {
    bin()
        .args(["fly", "-t", "b", "--json", "--link", "serial"])
        // Three seconds of (b) unless the flight names its own.
        .args(if extra.contains(&"--duration") {
            &[][..]
        } else {
            &["--duration", "3"][..]
        })
        .args([
            "--vtol", &hil.vtol, "--arm", &hil.arm, "--truth", &hil.truth,
        ])
        // Over serial the default state is motion capture's; these flights name theirs.
        .args(if extra.contains(&"--state") {
            &[][..]
        } else {
            &["--state", "sim"][..]
        })
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("fly")
}

fn finish(child: std::process::Child) -> (Option<i32>, String, String) {
    let o = child.wait_with_output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The JSON object of `key` in `text` (its first occurrence), braces balanced.
fn json_object(text: &str, key: &str) -> String {
    let at = text
        .find(&format!("\"{key}\": {{"))
        .unwrap_or_else(|| panic!("no object `{key}` in {text}"));
    let start = at + key.len() + 4;
    let mut depth = 0;
    for (i, c) in text[start..].char_indices() {
        match c {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return text[start..=start + i].to_string();
                }
            }
            _ => {}
        }
    }
    panic!("unbalanced `{key}` in {text}")
}

/// A scratch file of this test process.
fn scratch(name: &str) -> String {
    let dir = std::env::temp_dir().join(format!("pam-hil-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name).to_str().unwrap().to_string()
}

/// A finished real-time flight: its exit code, `fly --json`, standard error and record.
struct Flown {
    code: Option<i32>,
    out: String,
    err: String,
    rec: Record,
    /// The record's path, named in failures.
    path: String,
    /// When the process started and ended [Unix s].
    spawned: f64,
    exited: f64,
}

/// Flies with `--record` into scratch file `name` and reads the record back.
fn fly_recorded(hil: &Hil, args: &[&str], name: &str) -> Flown {
    let path = scratch(name);
    let spawned = unix_now();
    let (code, out, err) = finish(fly_serial_with(
        hil,
        &[args, &["--record", path.as_str()]].concat(),
    ));
    let exited = unix_now();
    assert_real_time(&err, "the station");
    let rec = read_record_file(std::path::Path::new(&path))
        .unwrap_or_else(|e| panic!("{path}: {e}; {out} {err}"));
    Flown {
        code,
        out,
        err,
        rec,
        path,
        spawned,
        exited,
    }
}

impl Flown {
    fn col(&self, name: &str) -> &[f64] {
        self.rec
            .values(name)
            .unwrap_or_else(|| panic!("no column {name}"))
    }

    /// The row of the first tick at or after loop time `t`.
    fn row_at(&self, t: f64) -> usize {
        let ts = self.col("t");
        ts.iter()
            .position(|x| *x >= t - 1e-9)
            .unwrap_or(ts.len() - 1)
    }

    /// Loop time `t` in Unix time, as an interval [s]: the loop started after the process did,
    /// and ran its ticks before the process ended.
    fn unix_of(&self, t: f64) -> (f64, f64) {
        let ran = self.col("t").len() as f64 / FlightConfig::default().vtol_rate;
        (self.spawned + t, self.exited - ran + t)
    }

    /// How far the vehicle fell behind real time over loop times [from, to] [s].
    fn vehicle_behind(&self, hil: &Hil, from: f64, to: f64) -> f64 {
        hil.behind(self.unix_of(from).0, self.unix_of(to).1)
    }

    /// The loop times of the first and last tick counted for tracking [s].
    fn tracked_span(&self) -> (f64, f64) {
        let (t, tr) = (self.col("t"), self.col("tracked"));
        let first = tr.iter().position(|x| *x == 1.0).unwrap_or(0);
        let last = tr.iter().rposition(|x| *x == 1.0).unwrap_or(t.len() - 1);
        (t[first], t[last])
    }

    /// The first failsafe's reason in `fly --json`.
    fn reason(&self) -> &str {
        self.out
            .split("\"reason\": \"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap_or("none")
    }

    /// The loop's worst lateness over loop times [from, to] [s], from its own clock (the
    /// record's `period_error_us`).
    fn worst_lateness(&self, from: f64, to: f64) -> f64 {
        let (t, pe) = (self.col("t"), self.col("period_error_us"));
        t.iter()
            .zip(pe)
            .filter(|(t, _)| **t >= from - 1e-9 && **t <= to + 1e-9)
            .map(|(_, e)| e * 1e-6)
            .fold(0.0, f64::max)
    }
}

/// What the machine did around a failsafe that a flight did not mean to meet, for its failure
/// message: the silence that fired it and, meanwhile, the loop's lateness on its own clock and
/// how far the vehicle fell behind real time by its own. Both run at SCHED_FIFO
/// ([`assert_real_time`]), so a flight must fly through whatever else the machine does.
fn diagnose(f: &Flown, hil: &Hil) -> String {
    let cfg = FlightConfig::default();
    let reason = f.reason();
    let t_fail = num(&f.out, "t_s");
    let i = f.row_at(t_fail);
    let (age, limit) = match reason {
        "state-stale" => (f.col("state_age")[i], cfg.stale_state),
        "vtol-link-lost" => (f.col("vtol_age")[i], cfg.link_timeout),
        "arm-link-lost" => (f.col("arm_age")[i], cfg.link_timeout),
        _ => return format!("{reason} at {t_fail} s (record {})", f.path),
    };
    let from = if age.is_finite() {
        t_fail - age
    } else {
        t_fail
    };
    format!(
        "{reason} at {t_fail} s on a {:.1} ms silence (threshold {:.0} ms); meanwhile the loop \
         was at most {:.1} ms late and the vehicle up to {:.1} ms behind real time (record {})",
        age * 1e3,
        limit * 1e3,
        f.worst_lateness(from, t_fail) * 1e3,
        hil.behind(f.unix_of(from).0, f.unix_of(t_fail).1) * 1e3,
        f.path
    )
}

/// A flight meant to complete: it did (exit 0), or the test fails with what the machine did.
fn completed(f: Flown, hil: &Hil, what: &str) -> Flown {
    assert_eq!(
        f.code,
        Some(0),
        "{what}: {}\n{} {}",
        diagnose(&f, hil),
        f.out,
        f.err
    );
    f
}

/// Says how far the vehicle fell behind real time (by its own clock) over the loop times
/// [from, to] whose tracking or timing a test measures, and how late the loop was. Both run at
/// SCHED_FIFO, so what is left is the whole machine stalling (a virtual machine's CPU taken
/// away: the loop's own clock shows it too), which a flight must ride through: the measurement
/// that follows holds whatever this says.
fn report_timing(f: &Flown, hil: &Hil, from: f64, to: f64, what: &str) {
    eprintln!(
        "{what}: between {from:.2} s and {to:.2} s the vehicle fell up to {:.1} ms behind real \
         time and the loop was up to {:.1} ms late",
        f.vehicle_behind(hil, from, to) * 1e3,
        f.worst_lateness(from, to) * 1e3
    );
}

/// The loop kept 500 Hz: 99 % of the ticks woke within 1 ms of their absolute deadline k × 2 ms
/// from the loop's start (`duration_s` is ticks × period by construction, so it cannot say).
fn kept_its_rate(out: &str) {
    assert!(num(out, "period_error_p99_us") < 1000.0, "{out}");
}

/// The in-process flight the serial ones are measured against: (b), 3 s, the realistic model
/// with the same seed [m of mean end-effector error].
/// `lag`: the lag compensation the compared flight gets by default (the serial link's: `servo`
/// without motion capture, `none` with it), so that both fly the same controller.
fn in_process_reference(lag: &str) -> f64 {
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
            "--lag-compensation",
            lag,
        ])
        .output()
        .unwrap();
    num(&String::from_utf8_lossy(&o.stdout), "ee_error_mean_m")
}

#[test]
fn serial_path_end_to_end() {
    let _turn = turn();
    let reference = in_process_reference("servo");
    assert!(reference.is_finite());
    let period = 1.0 / FlightConfig::default().vtol_rate;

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
        let f = fly_recorded(&hil, &["--calibration", &cal], "serial.rec");
        {
            let f = completed(f, &hil, "serial flight");
            let out = &f.out;
            assert!(out.contains("\"failsafe\": null"), "{out}");
            // The board and bus as measured (issue 27's report), the errors against the HIL's
            // truth, and the record says the same.
            assert!(out.contains("\"error_source\": \"truth\""), "{out}");
            let link = json_object(out, "link");
            assert!(
                link.starts_with(
                    "{\"device\": \"mkfl\", \"revision\": 1.8, \"arm_protocol\": \"1.0\""
                ),
                "{link}"
            );
            let imu = json_object(&link, "imu");
            assert!(imu.contains("\"requested_hz\": 1000.0"), "{imu}");
            assert!(num(&imu, "measured_hz") > 800.0, "{imu}");
            let o = bin().args(["inspect", "--json", &f.path]).output().unwrap();
            let inspected = String::from_utf8_lossy(&o.stdout);
            assert_eq!(json_object(&inspected, "link"), link, "{inspected}");
            kept_its_rate(out);
            assert_eq!(num(out, "allocations"), 0.0);
            assert!(
                num(out, "vtol_frames") > 1000.0 && num(out, "arm_frames") > 1000.0,
                "{out}"
            );
            let (a, b) = f.tracked_span();
            report_timing(&f, &hil, a, b, "serial flight's tracking");
            {
                let ee = num(out, "ee_error_mean_m");
                eprintln!("serial (b): {ee} m, {reference} m in-process");
                assert!(
                    ee < 2.0 * reference,
                    "serial {ee} m against in-process {reference} m (record {})",
                    f.path
                );
            }
        }
        drop(hil);
    }

    // Corrupted bytes (1 %) are protocol logic, not timing: the serial link's unit test
    // `a_stream_with_one_percent_corrupted_bytes_loses_only_the_corrupted_frames` covers them
    // off real time.

    // 3. The servos stop answering: the arm link is lost and the vehicle lands, and the loop's
    //    timing does not care (the arm's I/O thread waits, not the loop).
    {
        let hil = Hil::start(&["--stall-servos-after", "14"]);
        let cal = calibrate(&hil);
        let f = fly_recorded(&hil, &["--calibration", &cal], "stalled-servos.rec");
        assert_eq!(f.code, Some(4), "{} {}", f.out, f.err);
        if f.out.contains("\"reason\": \"arm-link-lost\"") {
            kept_its_rate(&f.out);
        } else {
            panic!(
                "stalled servos: another failsafe first: {}\n{}",
                diagnose(&f, &hil),
                f.out
            );
        }
    }

    // 4. The HIL dies mid-flight: a failsafe within 100 ms of the silence, and the loop ends.
    {
        let mut hil = Hil::start(&[]);
        let cal = calibrate(&hil);
        let path = scratch("killed.rec");
        let spawned = unix_now();
        let fly = fly_serial_with(&hil, &["--calibration", &cal, "--record", &path]);
        let started = Instant::now();
        std::thread::sleep(Duration::from_secs(6));
        // A second station cannot take a vehicle that is being flown: a port that cannot be
        // opened is bad input (exit 2, naming it).
        let (code, _, err) = finish(fly_serial_with(&hil, &[]));
        assert_eq!(code, Some(2), "{err}");
        assert!(
            err.contains("cannot open") && err.contains(&hil.vtol),
            "{err}"
        );
        std::thread::sleep(Duration::from_secs(6));
        let _ = hil.child.kill();
        let killed = started.elapsed().as_secs_f64();
        let (code, out, err) = finish(fly);
        assert_eq!(code, Some(4), "{out} {err}");
        let f = Flown {
            code,
            rec: read_record_file(std::path::Path::new(&path)).unwrap(),
            out,
            err,
            path,
            spawned,
            exited: unix_now(),
        };
        // Measured on the loop's own clock: the silence starts at the vehicle's last frame (the
        // record's `vtol_age`, which the I/O thread keeps from its own instants, crediting any
        // time it did not run), and the failsafe's tick is within the link's timeout of it.
        let t_fail = num(&f.out, "t_s");
        let i = f.row_at(t_fail);
        let silent_for = f.col("vtol_age")[i];
        let silence = t_fail - silent_for;
        // The loop's t = 0 is after the spin-up ramp, on the test's clock `ramp` later.
        let ramp = pam_station::vehicle::Vehicle::from_toml(include_str!(
            "../assets/vehicles/paper-2dof.toml"
        ))
        .unwrap()
        .vtol
        .ramp_s;
        let killed = killed - ramp;
        if silence < killed - 1.5 {
            panic!(
                "a failsafe before the kill: {}\n{}",
                diagnose(&f, &hil),
                f.out
            );
        }
        eprintln!(
            "HIL killed: failsafe {} at {t_fail} s, {:.1} ms after the last frame",
            f.reason(),
            silent_for * 1e3
        );
        assert!(
            (0.0..=FlightConfig::default().link_timeout + period + 1e-9).contains(&silent_for),
            "failsafe {silent_for} s after the last frame: {}",
            f.out
        );
        // The silence is the kill, not a stall: the vehicle is never heard again.
        let (t, ages) = (f.col("t"), f.col("vtol_age"));
        let timeout = FlightConfig::default().link_timeout;
        let heard = (i..t.len()).find(|&k| t[k] >= t_fail + timeout && ages[k] < timeout);
        assert!(
            heard.is_none(),
            "the link came back at {:?} s",
            heard.map(|k| t[k])
        );
        // And it is the kill's: the loop's clock started after the process and its ramp (this
        // bound is the test's clock, loose by the station's start-up).
        assert!(
            silence > killed - 1.5 && silence < killed + 0.1,
            "silence from {silence} s, killed at {killed} s: {}",
            f.out
        );
    }
}

/// The paper's arm on Protocol 2.0 (MX(2.0) firmware; `serial_path_end_to_end` flies the
/// vehicle file's 1.0): a whole serial flight, calibrated under 2.0, with no failsafe.
#[test]
fn a_serial_flight_under_protocol_2() {
    let _turn = turn();
    // The paper's vehicle file on 2.0, its gains named where they are.
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/");
    let text = include_str!("../assets/vehicles/paper-2dof.toml")
        .replace("protocol = \"1.0\"", "protocol = \"2.0\"")
        .replace("\"../", &format!("\"{assets}"));
    let vehicle = scratch("paper-2dof-2.0.toml");
    std::fs::write(&vehicle, text).unwrap();
    let vehicle = vehicle.as_str();
    let hil = Hil::start(&["--vehicle", vehicle]);
    let cal = calibrate_into(&hil, &["--vehicle", vehicle], "calibration-2.0.toml");
    let text = std::fs::read_to_string(&cal).unwrap();
    assert!(text.contains("protocol = \"2.0\""), "{text}");
    let f = fly_recorded(
        &hil,
        &["--vehicle", vehicle, "--calibration", &cal],
        "serial-2.0.rec",
    );
    {
        let f = completed(f, &hil, "serial flight under 2.0");
        assert!(f.out.contains("\"failsafe\": null"), "{}", f.out);
        assert!(num(&f.out, "arm_frames") > 1000.0, "{}", f.out);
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
            "--state",
            "sim",
            "--truth",
            "127.0.0.1:9",
        ])
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "a port that cannot be opened is bad input"
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("/dev/does-not-exist: cannot open"), "{e}");
    let o = bin()
        .args(["fly", "-t", "b", "--link", "serial"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    // Over serial the state is motion capture's by default, and that needs its server ...
    let serial = [
        "fly",
        "-t",
        "b",
        "--link",
        "serial",
        "--vtol",
        "/dev/null",
        "--arm",
        "/dev/null",
    ];
    let o = bin().args(serial).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--state mocap needs --natnet"), "{e}");
    // ... and the stand-in pose exists only on the HIL's truth side channel.
    let o = bin()
        .args(serial)
        .args(["--state", "sim"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("--state sim over --link serial") && e.contains("--truth ADDR"),
        "{e}"
    );
}

/// The estimator in the loop (issue 8): the HIL streams NatNet on loopback and its IMU over the
/// VTOL link; the station's UKF fuses them into the state the loop flies on.
#[test]
fn mocap_estimator_over_the_hil() {
    let _turn = turn();
    let reference = in_process_reference("none");
    let dir = std::env::temp_dir().join(format!("pam-mocap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    // 1. Trajectory (b) with the estimator in the loop: within 1.5 times the in-process run.
    //    Calibrated from motion capture first: markers on the links give the joint angles
    //    wherever the arm is, so the zeros come out closer than from the nominal rest pose.
    {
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
        let f = fly_recorded(&hil, &mocap_args(&hil, &cal), "mocap.rec");
        {
            let f = completed(f, &hil, "mocap (b)");
            let (out, err) = (&f.out, &f.err);
            assert!(out.contains("\"failsafe\": null"), "{out}");
            let (a, b) = f.tracked_span();
            report_timing(&f, &hil, a, b, "mocap (b)'s tracking");
            {
                let ee = num(out, "ee_error_mean_m");
                assert!(
                    ee < 1.5 * reference,
                    "with the estimator {ee} m against in-process {reference} m (record {})",
                    f.path
                );
                eprintln!("mocap (b): {ee} m with the estimator, {reference} m in-process");
            }
            eprintln!(
                "{}",
                err.lines().find(|l| l.contains("estimator:")).unwrap_or("")
            );
            assert!(err.contains("estimator: valid"), "{err}");
            assert!(err.contains(" 0 dropped, 0 out of order"), "{err}");
            assert_eq!(num(out, "allocations"), 0.0);
        }
    }

    // 2. A 50 ms gap in the motion capture, airborne: the state rides on the IMU, flagged
    //    degraded, and the flight goes on.
    {
        let hil = Hil::start(&["--mocap-gap", "10:0.05"]);
        let cal = calibrate(&hil);
        let f = fly_recorded(&hil, &mocap_args(&hil, &cal), "gap50.rec");
        {
            let f = completed(f, &hil, "mocap 50 ms gap");
            // The gap's degraded run is the longest; a loaded machine may flag a tick or two
            // elsewhere (a late pose), which is not the gap.
            let runs = degraded_runs(&f);
            let gap = runs.iter().max_by_key(|r| r.len()).cloned().unwrap_or(0..0);
            let t = f.col("t");
            let (from, to) = (t[gap.start] - 0.1, t[gap.end.min(t.len() - 1)] + 0.1);
            report_timing(&f, &hil, from, to, "mocap 50 ms gap");
            {
                // Degraded from 25 ms after the last pose before the gap until the first pose
                // after it arrives (the gap's end, up to a camera period, plus 8 ms latency):
                // about 20 ticks.
                let degraded = gap.len();
                eprintln!("mocap 50 ms gap: {degraded} degraded ticks (degraded runs {runs:?})");
                assert!((5..=40).contains(&degraded), "{degraded} degraded ticks");
                let worst_age = f.col("state_age")[f.row_at(from)..f.row_at(to)]
                    .iter()
                    .copied()
                    .fold(0.0, f64::max);
                assert!(worst_age < 0.05, "the state went stale: {worst_age} s");
            }
        }
    }

    // 3. A 300 ms gap: the estimator is degraded 25 ms after the last pose, stops after 100 ms,
    //    and the loop's stale-state failsafe follows 50 ms later: 125 ms after the first
    //    degraded tick, all on the loop's own clock.
    {
        let hil = Hil::start(&["--mocap-gap", "10:0.3"]);
        let cal = calibrate(&hil);
        let f = fly_recorded(&hil, &mocap_args(&hil, &cal), "gap300.rec");
        assert_eq!(f.code, Some(4), "{} {}", f.out, f.err);
        assert_eq!(
            f.reason(),
            "state-stale",
            "mocap 300 ms gap: {}\n{}",
            diagnose(&f, &hil),
            f.out
        );
        let failsafe_t = num(&f.out, "t_s");
        let t = f.col("t");
        // The degraded run that leads into the failsafe: a loaded machine may flag a tick or
        // two degraded earlier in the flight (a late pose), which is not the gap.
        let runs = degraded_runs(&f);
        let Some(gap) = runs.iter().rev().find(|r| t[r.start] <= failsafe_t + 1e-9) else {
            // No degraded state before it: the failsafe is not the gap's.
            panic!(
                "state-stale before the gap: {}\n{}",
                diagnose(&f, &hil),
                f.out
            );
        };
        let earlier: usize = runs
            .iter()
            .take_while(|r| r.start < gap.start)
            .map(|r| r.len())
            .sum();
        if earlier > 0 {
            eprintln!("mocap 300 ms gap: {earlier} degraded ticks earlier in the flight");
        }
        let cfg = FlightConfig::default();
        let period = 1.0 / cfg.vtol_rate;
        // The estimator's thresholds (`UkfConfig`): degraded after 25 ms, invalid after 100 ms.
        let ukf = pam_station::estimation::UkfConfig::default();
        let expected = t[gap.start] + (ukf.invalid_after - ukf.degraded_after) + cfg.stale_state;
        let late = failsafe_t - expected;
        // Tolerance: two ticks (the loop sees the degraded flag and the stale age each on a tick),
        // 10 ms for the IMU sample that carries the degraded state to reach the loop through the
        // VTOL and estimator threads (seen: −5 to +5 ms with nothing reported late), and any stall in that window, measured: the loop's own
        // lateness (a stall shifts the ticks it lands on) and the vehicle's, by its own clock
        // (a late vehicle delays the samples that carry the degraded flag).
        let stall = f.worst_lateness(t[gap.start], failsafe_t);
        let behind = f.vehicle_behind(&hil, t[gap.start] - 0.025, failsafe_t);
        let tol = 2.0 * period + 0.01 + stall + behind;
        eprintln!(
            "mocap 300 ms gap: failsafe {:.1} ms from the 150 ms threshold (tolerance {:.1} ms: \
             loop up to {:.1} ms late, vehicle up to {:.1} ms behind)",
            late * 1e3,
            tol * 1e3,
            stall * 1e3,
            behind * 1e3
        );
        assert!(
            late.abs() <= tol,
            "failsafe at {failsafe_t} s, degraded from {} s: {late} s off the threshold",
            t[gap.start]
        );
    }
}

/// Hostile motion-capture traffic on loopback during the task (issue 16): from 9 s after the
/// HIL starts a second port forges frames (numbered 0x7FFFFFFF, and numbered as the next real
/// one with the body 1 m away), a SERVER_INFO with a 0 Hz clock, a model definition re-mapping
/// `pam`, and random bytes, at 60 Hz to the end; from 9.5 s the server's own socket also sends
/// random datagrams; at 10.5 s the server restarts its numbering from 0. The flight goes on
/// without a failsafe, and the station's events line counts every rejection.
#[test]
fn mocap_under_attack_over_the_hil() {
    let _turn = turn();
    let hil = Hil::start(&[
        "--mocap-forge-at",
        "9",
        "--mocap-garbage-at",
        "9.5",
        "--mocap-restart-at",
        "10.5",
    ]);
    let cal = calibrate(&hil);
    let f = fly_recorded(&hil, &mocap_args(&hil, &cal), "attack.rec");
    let log = std::fs::read_to_string(&hil.log).unwrap_or_default();
    for started in [
        "forged motion capture from",
        "random datagrams from",
        "restarted at",
    ] {
        assert!(log.contains(started), "the HIL's faults began: {log}");
    }
    let f = completed(f, &hil, "mocap under attack");
    assert!(f.out.contains("\"failsafe\": null"), "{}", f.out);
    let line = f
        .err
        .lines()
        .find(|l| l.contains("mocap frames ") && l.contains("; rejected: "))
        .unwrap_or_else(|| panic!("no mocap events line with rejections: {}", f.err));
    eprintln!("mocap under attack: {line}");
    let from_others = count_before(line, " from other senders");
    let implausible_poses = count_before(line, " implausible poses");
    let bad_info = count_before(line, " bad server info");
    let model_changes = count_before(line, " model changes");
    let resyncs = count_before(line, " resyncs");
    let undecodable = count_before(line, " undecodable");
    eprintln!(
        "mocap under attack: {from_others} from other senders, {implausible_poses} implausible \
         poses, {bad_info} bad server info, {model_changes} model changes, {resyncs} resyncs, \
         {undecodable} undecodable"
    );
    // The forger's datagrams (frames, server info, model definitions, bytes) come from another
    // port: each is refused as from another sender, at 60 Hz while the station listens.
    assert!(from_others > 0, "{line}");
    assert!(resyncs >= 1, "the restart was followed: {line}");
    assert!(undecodable > 0, "the server's garbage was counted: {line}");
}

/// The count just before `phrase` in an events line (`…, 12 resyncs, …`).
fn count_before(line: &str, phrase: &str) -> u64 {
    let (before, _) = line
        .split_once(phrase)
        .unwrap_or_else(|| panic!("no `{phrase}` in {line}"));
    let n = before.rsplit([' ', ':']).next().unwrap_or_default();
    n.parse()
        .unwrap_or_else(|_| panic!("`{n}` before `{phrase}` is not a count: {line}"))
}

/// The flags for a flight with the station's estimator on the HIL's motion capture.
fn mocap_args<'a>(hil: &'a Hil, cal: &'a str) -> Vec<&'a str> {
    vec![
        "--calibration",
        cal,
        "--state",
        "mocap",
        "--natnet",
        &hil.natnet,
    ]
}

/// The record's runs of degraded ticks, as row ranges, in order.
fn degraded_runs(f: &Flown) -> Vec<std::ops::Range<usize>> {
    let d = f.col("state_degraded");
    let mut runs = Vec::new();
    let mut from = None;
    for (i, v) in d.iter().enumerate() {
        match (from, *v == 1.0) {
            (None, true) => from = Some(i),
            (Some(s), false) => {
                runs.push(s..i);
                from = None;
            }
            _ => {}
        }
    }
    if let Some(s) = from {
        runs.push(s..d.len());
    }
    runs
}

/// `pam-station identify --link serial` over the HIL (issue 17, item 2): the calibration flies
/// in real time over the serial links, and the least squares find the HIL plant's mass and
/// attachment offset (seed 1 of the realistic model) within the targets.
/// The identification flight on the real chain over the tk3 HIL: motion capture (NatNet) fused
/// with the board's IMU through the UKF, as on a real rig, and every quantity identified.
#[test]
fn identify_over_the_hil() {
    let _turn = turn();
    let hil = Hil::start(&[]);
    let cal = calibrate_into(&hil, &["--mocap", &hil.natnet], "identify-calibration.toml");
    let out_file = scratch("hil-identified.toml");
    let rec_file = scratch("hil-identify.rec");
    let started = unix_now();
    let o = bin()
        .args([
            "identify",
            "--link",
            "serial",
            "--vtol",
            &hil.vtol,
            "--arm",
            &hil.arm,
            "--natnet",
            &hil.natnet,
            "--truth",
            &hil.truth,
            "--calibration",
            &cal,
            "--out",
            &out_file,
            "--record",
            &rec_file,
            "--json",
            "--quiet",
        ])
        .output()
        .unwrap();
    let exited = unix_now();
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    // Both at SCHED_FIFO: a stall of the whole machine (seen: the loop 19.7 ms late, the
    // vehicle 21.6 ms behind) is a few ticks of a 60 s hold, and the identification must hold.
    eprintln!(
        "identify over the HIL: the vehicle fell up to {:.1} ms behind real time",
        hil.behind(started, exited) * 1e3
    );
    assert_eq!(o.status.code(), Some(0), "{out} {err}");
    let vehicle = common::paper();
    let truth = pam_station::station::identify::sim_truth(
        &vehicle,
        pam_station::sim::ModelKind::Realistic,
        1,
        pam_station::sim::Imperfections::default(),
    );
    let json: serde_json::Value = serde_json::from_str(&out).expect("identify --json");
    let mass = json["total_mass_kg"].as_f64().unwrap_or(f64::NAN);
    assert!(
        (mass - truth.total_mass).abs() < 0.005 * truth.total_mass,
        "mass {mass} kg, truth {} kg: {out}",
        truth.total_mass
    );
    let text = std::fs::read_to_string(&out_file).unwrap();
    assert!(text.contains("source = \"serial\""), "{text}");
    // The attachment's z: the realistic model's +6 cm (the file says 0). On the motion-capture
    // chain it is off by a few millimetres, a bias of the UKF's position error
    // (docs/identification.md, "Not solved"), which tests/it/identify.rs allows 10 mm too; over
    // the HIL, seeds 1–5 gave −3.1 to +6.6 mm (seed 1: +4.9 mm, and +8.3 mm on another run).
    let z = json["attachment_offset_m"][1].as_f64().unwrap_or(f64::NAN);
    let z_true = truth.attachments[0][1];
    assert!(
        (z - z_true).abs() < 0.010,
        "offset z {z} m, truth {z_true} m: {out}"
    );
    drop(hil);
}

/// The VTOL terminal is a tk3 board, and the station refuses one that is not the vehicle file's
/// (exit 2, naming both and the fix) or whose motor fails its start (exit 1, naming the motor;
/// nothing spins).
#[test]
fn tk3_refusals_over_the_hil() {
    let _turn = turn();
    for (flags, says) in [
        (
            &["--vtol-ident", "hello"][..],
            "unsupported hardware device `hello'",
        ),
        (&["--vtol-ident", "mkfl1.7"][..], "1.8 or newer is required"),
        (
            &["--vtol-device", "flymu"][..],
            "the board is `flymu` but the vehicle file names `mkfl`",
        ),
    ] {
        let hil = Hil::start(flags);
        let (code, out, err) = finish(fly_serial_with(&hil, &[]));
        assert_eq!(code, Some(2), "{flags:?}: {out} {err}");
        assert!(
            err.contains(says) && err.contains("fix:"),
            "{flags:?}: {err}"
        );
        assert_eq!(
            err.trim()
                .lines()
                .filter(|l| l.starts_with("error:"))
                .count(),
            1,
            "{err}"
        );
    }
    let hil = Hil::start(&["--fail-motor", "2"]);
    let cal = calibrate(&hil);
    let (code, out, err) = finish(fly_serial_with(&hil, &["--calibration", &cal]));
    assert_eq!(code, Some(1), "{out} {err}");
    assert!(
        err.contains("the motors did not start: rotor 2 (motor 2) raised emergency"),
        "{err}"
    );
    drop(hil);
    // An IMU at 70 % of its rate: the start's 80 % check refuses it, naming the stream and
    // both rates; nothing flies.
    let hil = Hil::start(&["--imu-rate-factor", "0.7"]);
    let cal = calibrate(&hil);
    let (code, out, err) = finish(fly_serial_with(&hil, &["--calibration", &cal]));
    assert_eq!(code, Some(1), "{out} {err}");
    let line = err
        .lines()
        .find(|l| l.contains("the motors did not start"))
        .unwrap_or_else(|| panic!("{err}"));
    assert!(
        line.contains("the imu stream measured") && line.contains("below 80 % of 1000 Hz"),
        "{line}"
    );
}

/// The board's IMU stream stops in flight (the HIL's board goes silent on `I` 6 s after every
/// motor spins: 3 s of spin-up ramp, then about 3 s into the flight, airborne): the station's
/// monitor names it within its 0.2 s and 10 silent periods, the flight lands on the state it
/// still has (`imu-rate`, exit 4), and the record is complete, its summary saying the IMU
/// measured 0 Hz at the end.
#[test]
fn the_imu_stopping_in_flight_lands_on_imu_rate() {
    let _turn = turn();
    let hil = Hil::start(&["--imu-stop-after-spin", "6"]);
    let cal = calibrate(&hil);
    let f = fly_recorded(&hil, &["--calibration", &cal], "imu-stop.rec");
    assert_eq!(f.code, Some(4), "{} {}", f.out, f.err);
    assert_eq!(f.reason(), "imu-rate", "{}", f.out);
    let t_fail = num(&f.out, "t_s");
    // The IMU stops 6 s after the HIL's motors all spin; the flight's t = 0 comes after the
    // start's rate hold (0.2 s) and the 3 s ramp, so at 2.8 s, give or take the start's own
    // reporting (the station sees "all spin" within a motor period, 10 ms, and polls its start
    // every few ms). The monitor fires 10 silent periods of 1 ms and its 0.2 s later: 3.01 s.
    let stop = 6.0
        - pam_station::vehicle::Vehicle::from_toml(include_str!(
            "../assets/vehicles/paper-2dof.toml"
        ))
        .unwrap()
        .vtol
        .ramp_s
        - pam_station::link::tk3::connect::START_RATE_HOLD_S;
    let expected = stop + 0.01 + pam_station::link::tk3::monitor::LOW_RATE_S;
    assert!(
        (expected - 0.1..expected + 0.5).contains(&t_fail),
        "imu-rate at {t_fail} s: {}",
        f.out
    );
    // Airborne when it fired, then the controlled landing, not a cut.
    let i = f.row_at(t_fail);
    let phase = |k: usize| f.rec.text("phase", k).unwrap_or("").to_string();
    assert!(
        !matches!(
            phase(i - 1).as_str(),
            "armed" | "spool-up" | "landed" | "disarmed"
        ),
        "before the failsafe: {}",
        phase(i - 1)
    );
    let after: Vec<String> = (i..f.col("t").len()).map(phase).collect();
    assert!(after.iter().any(|p| p == "emergency-land"), "{after:?}");
    assert!(
        !after.iter().any(|p| p == "cut"),
        "cut after imu-rate: {after:?}"
    );
    // The record is whole, and its link object says what the IMU did.
    assert!(f.rec.summary("link").is_some(), "{:?}", f.rec.summary);
    let outcome = f.rec.summary("outcome").unwrap_or("");
    assert!(outcome.starts_with("failsafe:imu-rate@"), "{outcome}");
    let link = json_object(&f.out, "link");
    let imu = json_object(&link, "imu");
    assert!(
        num(&imu, "requested_hz") == 1000.0 && num(&imu, "measured_hz") == 0.0,
        "{imu}"
    );
}

/// The ICRA-era board (`mkfl1.7`, two ports, as in the paper's 2016 flights): refused without
/// its second port, naming the fix; with it (`--vtol-aux`), the motor test starts, checks and
/// stops every motor, and a whole serial flight flies with no failsafe.
#[test]
fn the_icra_era_board_on_two_ports() {
    let _turn = turn();
    let hil = Hil::start(&["--vtol-device", "mkfl1.7"]);
    let aux = hil.vtol_aux.clone().expect("the HIL prints vtol-aux");
    let o = bin()
        .args(["motor-test", "--vtol", &hil.vtol, "--yes"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("1.8 or newer") && err.contains("--vtol-aux") && err.contains("fix:"),
        "{err}"
    );
    let o = bin()
        .args([
            "motor-test",
            "--vtol",
            &hil.vtol,
            "--vtol-aux",
            &aux,
            "--yes",
        ])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{out} {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(out.matches(": ok (").count(), 4, "{out}");
    let cal = calibrate(&hil);
    let f = fly_recorded(
        &hil,
        &["--vtol-aux", &aux, "--calibration", &cal],
        "serial-icra.rec",
    );
    {
        let f = completed(f, &hil, "serial flight over the ICRA-era board");
        assert!(f.out.contains("\"failsafe\": null"), "{}", f.out);
    }
}

/// The station and the HIL's board with an independent observer between them on the VTOL line
/// (tests/hil/observer.rs): every frame decoded both ways by a decoder written from the
/// published protocol, and junk a tk3 host must ignore injected towards the station every
/// 100 ms. (b) in dynamic mode for 8 s on the real chain (motion capture + IMU through the UKF)
/// ends with no failsafe, within 30 % + 1 mm of the in-process flight on the same chain.
#[test]
fn an_observer_on_the_vtol_line_sees_only_tk3() {
    let _turn = turn();
    let o = bin()
        .args(["fly", "-t", "b", "--duration", "8", "--json"])
        .args(["--model", "realistic", "--state", "mocap", "--seed", "1"])
        .output()
        .unwrap();
    let reference = num(&String::from_utf8_lossy(&o.stdout), "ee_error_mean_m");
    let mut hil = Hil::start(&[]);
    let cal = calibrate_into(&hil, &["--mocap", &hil.natnet], "observer-calibration.toml");
    let watcher = observer::Observer::start(&hil.vtol, 4);
    hil.vtol = watcher.path.clone();
    let args = [&mocap_args(&hil, &cal)[..], &["--duration", "8"]].concat();
    let f = fly_recorded(&hil, &args, "observer.rec");
    let seen = watcher.finish();

    // What crossed towards the board is tk3, and the session is a host's.
    let violations = seen.session_violations(4);
    assert!(violations.is_empty(), "{violations:#?}");
    assert!(seen.count(b'w') > 4000, "{} w", seen.count(b'w'));
    assert!(seen.board_messages > 10_000, "{}", seen.board_messages);
    // Junk went in all along: connect, spin-up, the ramp, the flight and the landing (> 14 s).
    let junk: usize = seen.junk.iter().sum();
    assert!(
        junk > 140 && seen.junk.iter().all(|k| *k > 25),
        "{:?}",
        seen.junk
    );
    eprintln!(
        "observer: {} station messages ({} w, {} g, {} x), {} board messages, junk {:?}",
        seen.station.len(),
        seen.count(b'w'),
        seen.count(b'g'),
        seen.count(b'x'),
        seen.board_messages,
        seen.junk
    );
    {
        let f = completed(f, &hil, "observed (b)");
        let out = &f.out;
        assert!(out.contains("\"failsafe\": null"), "{out}");
        // The station ignored the junk, and counted it by cause.
        let dropped = json_object(&json_object(out, "link"), "dropped");
        for cause in ["aborted", "overlong", "outside_bytes"] {
            assert!(num(&dropped, cause) >= 20.0, "{cause}: {dropped}");
        }
        for cause in ["unknown_type", "wrong_length", "implausible"] {
            assert_eq!(num(&dropped, cause), 0.0, "{cause}: {dropped}");
        }
        let (a, b) = f.tracked_span();
        report_timing(&f, &hil, a, b, "observed (b)'s tracking");
        {
            let ee = num(out, "ee_error_mean_m");
            eprintln!("observed (b): {ee} m over tk3, {reference} m in-process");
            assert!(
                (ee - reference).abs() <= 0.3 * reference + 0.001,
                "over tk3 {ee} m against in-process {reference} m (record {})",
                f.path
            );
        }
    }
}
