//! The station layer without real time: the arming checks, the one way to fly, its reports, and
//! a flight handle that never blocks its caller, whatever the live viewer does.

use crate::common::*;
use pam_station::flatness::{FeedForwardMode, Trajectory};
use pam_station::flight::runner::Clock;
use pam_station::flight::{FailsafeReason, OperatorCommand, Phase};
use pam_station::link::StatePath;
use pam_station::sim::ModelKind;
use pam_station::station::{
    self, FlightRequest, IdentifiedInput, Input, PreparedFlight, RunSummary, Source, StartOptions,
    TaskInput,
};
use pam_station::vehicle::Gains;
use std::time::{Duration, Instant};

/// The paper's vehicle and gains flying `task` for 3 s on the ideal simulated vehicle (seed 1),
/// recorded to `record`; as `compare` flies: no stability check, no lag compensation.
fn request(task: &str, record: Option<std::path::PathBuf>) -> FlightRequest {
    let v = paper();
    let gains = Gains::from_toml(PAPER_GAINS, &v).expect("gains");
    let t = Trajectory::from_toml(preset(task), &v)
        .and_then(|t| t.with_duration(3.0))
        .expect("preset");
    let named = |name: &str, text: &str| Source {
        name: name.into(),
        dir: None,
        text: text.into(),
    };
    let mut r = FlightRequest::new(
        TaskInput::Given(t, named(&format!("{task}.toml"), preset(task))),
        FeedForwardMode::Dynamic,
        sim(ModelKind::Ideal, 1, None),
    );
    r.vehicle = Input::Given(v, named("paper-2dof.toml", PAPER));
    r.gains = Input::Given(gains, named("paper.toml", PAPER_GAINS));
    r.identified = IdentifiedInput::Off;
    r.record = record;
    r.stability_check = false;
    r.lag_compensation = Some(pam_station::flight::LagCompensation::NONE);
    r
}

/// The simulated vehicle's link: `model`, `seed`, the measured state, at `physics_rate` [Hz]
/// (`None`: the flight's default).
fn sim(model: ModelKind, seed: u64, physics_rate: Option<f64>) -> station::LinkChoice {
    station::LinkChoice::Sim {
        model,
        seed,
        state: StatePath::Sim,
        without: pam_station::sim::Imperfections::default(),
        physics_rate,
    }
}

/// `request` with the loop's `options`, prepared.
fn prepared(mut request: FlightRequest, options: StartOptions) -> PreparedFlight {
    request.run = options;
    station::prepare(request).expect("prepared")
}

/// Starts `p` on its own link.
fn start(p: PreparedFlight) -> station::RunningFlight {
    let link = p.connect().expect("the simulated vehicle").link;
    p.start(link).expect("starts")
}

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("pam-station-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

#[test]
fn the_arming_checks_pass_on_the_ground_and_refuse_a_task_outside_the_geofence() {
    let p = prepared(request("c", None), StartOptions::default());
    let mut link = p.connect().expect("the simulated vehicle").link;
    let r = station::readiness(
        &p.setup,
        FeedForwardMode::Dynamic,
        &mut link,
        Duration::from_secs(1),
    )
    .expect("checks run");
    assert!(r.not_ready.is_empty(), "{:?}", r.not_ready);
    // The plan takes off before the task and lands after it.
    assert!(r.plan.task_start() > 0.0 && r.plan.duration() > r.plan.task_start() + 3.0);
    // 40 m of x amplitude leaves the lab: refused, with the reason.
    let mut far = p.setup.clone();
    let text = preset("c").replace("amplitude = 0.5 ", "amplitude = 40.0 ");
    assert_ne!(text, preset("c"));
    far.task = Trajectory::from_toml(&text, &far.vehicle).expect("still a trajectory");
    let r = station::readiness(&far, FeedForwardMode::Dynamic, &mut link, Duration::ZERO)
        .expect("checks run");
    assert!(!r.not_ready.is_empty());
}

#[test]
fn a_flight_reports_the_same_summary_live_and_from_its_record() {
    let dir = temp("summary");
    let rec = dir.join("c.rec");
    let o = prepared(request("c", Some(rec.clone())), StartOptions::default())
        .fly()
        .expect("the flight");
    assert_eq!(o.report.end_phase, Phase::Disarmed);
    assert!(o.report.failsafe.is_none());
    assert_eq!(o.record.as_deref(), Some(rec.as_path()));
    assert_eq!(
        o.stats.written, o.report.ticks,
        "every tick is in the record"
    );
    let live = RunSummary::from_report(&o.report, "c", FeedForwardMode::Dynamic, "ideal");
    let record = station::load_record(&rec).expect("the record reads back");
    let back = RunSummary::from_record(&record);
    assert_eq!(back.to_json(), live.to_json());
    // The ideal chain tracks to about a millimetre (Table II's ideal row).
    assert!(live.ee_error_mean_m < 5e-3, "{}", live.ee_error_mean_m);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_kill_switch_cuts_the_motors_and_the_outcome_says_kill() {
    let options = StartOptions {
        // The loop arms and waits for the operator; nothing takes off.
        autostart: false,
        ..StartOptions::default()
    };
    let mut f = start(prepared(request("c", None), options));
    assert!(f.send(OperatorCommand::TakeOff));
    f.kill();
    let deadline = Instant::now() + Duration::from_secs(60);
    let o = loop {
        if let Some(o) = f.try_finish() {
            break o.expect("an outcome");
        }
        assert!(Instant::now() < deadline, "the flight never ended");
        std::thread::sleep(Duration::from_millis(5));
    };
    let fs = o.report.failsafe.expect("a failsafe");
    assert_eq!(fs.reason, FailsafeReason::Kill);
    assert_eq!(o.report.end_phase, Phase::Disarmed);
}

#[test]
fn an_absent_live_viewer_never_blocks_the_flight_handle_and_the_record_completes() {
    let dir = temp("viewer");
    let rec = dir.join("c.rec");
    let options = StartOptions {
        clock: Clock::Wall,
        autostart: false,
        readiness_wait: Duration::from_secs(1),
        ..StartOptions::default()
    };
    let mut f = start(prepared(request("c", Some(rec.clone())), options));
    // Nothing listens on this port: the viewer's sink can never flush.
    let _ = f.attach_viewer("rerun+http://127.0.0.1:9/proxy");
    std::thread::sleep(Duration::from_millis(300));
    f.kill();
    // Every call returns at once (a join here would wait for the viewer, for ever), and the
    // outcome arrives within the live viewer's bounded shutdown.
    let start = Instant::now();
    let mut slowest = Duration::ZERO;
    let o = loop {
        let t = Instant::now();
        let polled = f.try_finish();
        let _ = f.telemetry();
        slowest = slowest.max(t.elapsed());
        if let Some(o) = polled {
            break o.expect("an outcome");
        }
        assert!(
            start.elapsed() < pam_station::telemetry::LIVE_SHUTDOWN + Duration::from_secs(20),
            "no outcome (the loop {})",
            if f.loop_finished() {
                "ended"
            } else {
                "runs on"
            }
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    // A blocking call would take the viewer's 2 s shutdown at least; a VM stall is far shorter.
    assert!(
        slowest < Duration::from_millis(500),
        "a call took {slowest:?}"
    );
    assert_eq!(
        o.report.failsafe.map(|f| f.reason),
        Some(FailsafeReason::Kill)
    );
    let record = station::load_record(&rec).expect("the record");
    assert!(
        !record.summary.is_empty(),
        "the record has its summary line"
    );
    assert_eq!(record.len() as u64, o.report.ticks);
    let _ = std::fs::remove_dir_all(&dir);
}

/// An unstable gain change (K^D_R0 = 0.05, through the loop's gain command) raises an
/// oscillation alarm before the tilt failsafe, and the live report, the record's alarm line and
/// summary key, and `inspect`'s text all say it.
#[test]
fn a_divergence_alarm_is_in_the_report_the_record_and_inspect() {
    let dir = temp("alarm");
    let rec = dir.join("alarm.rec");
    let p = prepared(request("c", Some(rec.clone())), StartOptions::default());
    let mut unstable = p.setup.gains.clone();
    unstable.vtol.k_r0_d = [0.05; 3];
    let options = StartOptions {
        autostart: false,
        max_time: Some(120.0),
        live_samples: true,
        ..StartOptions::default()
    };
    let f = start(PreparedFlight { options, ..p });
    // After the Arm that start sends: the new gains; once armed, take off and hold.
    assert!(f.send(OperatorCommand::Gains(Box::new(unstable))));
    let samples = f.samples().expect("live samples").clone();
    while samples.recv().expect("a sample").phase != Phase::Armed {}
    assert!(f.send(OperatorCommand::TakeOff));
    drop(samples);
    let o = f.finish().expect("the flight");
    let alarm = o.report.alarms.first().expect("an alarm");
    let fs = o.report.failsafe.expect("the tilt failsafe");
    assert_eq!(alarm.kind(), "oscillation");
    assert!(alarm.t < fs.t, "the alarm first: {} vs {}", alarm.t, fs.t);
    let live = RunSummary::from_report(&o.report, "c", FeedForwardMode::Dynamic, "ideal");
    let json = live.to_json();
    assert!(
        json.contains(r#""alarms": [{"kind": "oscillation", "t_s": "#),
        "{json}"
    );
    let record = station::load_record(&rec).expect("the record reads back");
    assert_eq!(RunSummary::from_record(&record).to_json(), json);
    let key = record.summary("alarms").expect("the summary key");
    assert!(key.starts_with("oscillation@"), "{key}");
    let text = station::report::describe(&rec, &record).join("\n");
    assert!(text.contains("ALARM: oscillation at t = "), "{text}");
    assert!(text.contains("pitch oscillation growing"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A flight with a gain change and a feed-forward switch mid-task: its record carries both as
/// event lines, with the command that started it; replayed from the record alone, the flight
/// gives the same rows (but the measured compute time), tick for tick.
#[test]
fn a_record_replays_to_the_same_rows() {
    let dir = temp("replay");
    let rec = dir.join("orig.rec");
    let mut original_request = request("c", Some(rec.clone()));
    original_request.link = sim(ModelKind::Realistic, 2, None);
    let gains = match &original_request.gains {
        Input::Given(g, _) => g.clone(),
        Input::File(_) => unreachable!("the helper gives its gains"),
    };
    let mut softer = gains;
    softer.vtol.k_p0_p = [4.0; 3];
    softer.arms[0].k_p[0] *= 0.8;
    let (gain_tick, mode_tick) = (6_000, 7_500);
    let options = StartOptions {
        autostart: false,
        schedule: vec![
            (0, OperatorCommand::Fly),
            (gain_tick, OperatorCommand::Gains(Box::new(softer.clone()))),
            (
                mode_tick,
                OperatorCommand::FeedForward(FeedForwardMode::Static),
            ),
        ],
        ..StartOptions::default()
    };
    let first = prepared(original_request, options).fly().expect("flies");
    let original = station::load_record(&rec).expect("the record");
    let events = original.events();
    let kinds: Vec<(&str, u64)> = events.iter().map(|e| (e.kind.as_str(), e.tick)).collect();
    assert_eq!(
        kinds,
        [
            ("command", 0),
            ("gains", gain_tick),
            ("feedforward", mode_tick)
        ],
        "{events:#?}"
    );
    assert!(
        events[1].detail.contains("k_p0_p=[4.0,4.0,4.0]"),
        "{}",
        events[1].detail
    );
    assert_eq!(events[2].detail, "static");

    let r = station::replay::from_record(&rec, &original).expect("replayable");
    assert_eq!(r.run.schedule.len(), 3);
    assert_eq!(
        physics_rate(&r),
        pam_station::sim::SimConfig::FLIGHT_PHYSICS_RATE
    );
    let (ticks, replayed) = fly_replay(r, &dir.join("again.rec"));
    assert_eq!(first.report.ticks, ticks);
    assert_same_rows(&original, &replayed);
    assert_eq!(replayed.events().len(), events.len());
    // A record without its vehicle cannot be replayed: the field is named.
    let bare = pam_station::telemetry::Record::default();
    let e = station::replay::from_record(&rec, &bare)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("field `link`"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The physics rate a replay's simulated vehicle steps at [Hz].
fn physics_rate(r: &FlightRequest) -> f64 {
    match r.link {
        station::LinkChoice::Sim {
            physics_rate: Some(rate),
            ..
        } => rate,
        _ => panic!("a replay flies the simulated vehicle at its record's rate"),
    }
}

/// Flies a replay's request into the record `out`: its ticks and that record.
fn fly_replay(
    mut r: FlightRequest,
    out: &std::path::Path,
) -> (u64, pam_station::telemetry::Record) {
    r.record = Some(out.to_path_buf());
    let done = station::prepare(r)
        .expect("the record's flight")
        .fly()
        .expect("replays");
    let record = station::load_record(out).expect("the replay's record");
    (done.report.ticks, record)
}

/// Every column of two records the same, tick for tick, but the measured compute time.
pub(crate) fn assert_same_rows(
    original: &pam_station::telemetry::Record,
    replayed: &pam_station::telemetry::Record,
) {
    assert_eq!(original.columns, replayed.columns);
    assert_eq!(original.len(), replayed.len());
    for c in &original.columns {
        if c == "compute_us" {
            continue;
        }
        match (original.values(c), replayed.values(c)) {
            (Some(a), Some(b)) => {
                let first_diff = a
                    .iter()
                    .zip(b)
                    .position(|(x, y)| !(x == y || (x.is_nan() && y.is_nan())));
                assert!(
                    first_diff.is_none(),
                    "column {c} differs from row {first_diff:?}"
                );
            }
            _ => {
                for k in 0..original.len() {
                    assert_eq!(
                        original.text(c, k),
                        replayed.text(c, k),
                        "column {c} row {k}"
                    );
                }
            }
        }
    }
}

/// A record from before the physics rate was written (those stepped at 1 kHz) replays at 1 kHz,
/// to the same rows; flown at today's 500 Hz it would not be (micrometres apart), so the rate
/// is what makes it exact. A rate the record's state path cannot fly is refused by name.
#[test]
fn an_older_record_replays_at_its_1_khz_physics() {
    let dir = temp("replay-1khz");
    let rec = dir.join("old.rec");
    // The helper's record names (c) as its trajectory's text.
    let mut old = request("c", Some(rec.clone()));
    old.link = sim(ModelKind::Realistic, 3, Some(1000.0));
    let options = StartOptions {
        autostart: false,
        schedule: vec![(0, OperatorCommand::Fly)],
        ..StartOptions::default()
    };
    prepared(old, options).fly().expect("flies");
    // As an older record: without the key.
    let text = pam_station::telemetry::record::read_text(&rec).expect("the record");
    assert!(text.contains("# physics_rate_hz: 1000.0\n"));
    std::fs::write(&rec, text.replace("# physics_rate_hz: 1000.0\n", "")).expect("rewritten");
    let original = station::load_record(&rec).expect("the record");
    let replay = |rate: Option<f64>, name: &str| {
        let mut r = station::replay::from_record(&rec, &original).expect("replayable");
        assert_eq!(
            physics_rate(&r),
            1000.0,
            "a record without the key stepped at 1 kHz"
        );
        if let (Some(rate), station::LinkChoice::Sim { physics_rate, .. }) = (rate, &mut r.link) {
            *physics_rate = Some(rate);
        }
        fly_replay(r, &dir.join(name)).1
    };
    assert_same_rows(&original, &replay(None, "again.rec"));
    let at_500 = replay(Some(500.0), "at-500.rec");
    let (a, b) = (original.values("x0").unwrap(), at_500.values("x0").unwrap());
    let gap = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(gap > 0.0 && gap < 1e-4, "x0 at 500 Hz differs by {gap} m");

    // A rate that the mocap chain cannot fly at, named.
    let bad = text
        .replace("# state: sim\n", "# state: mocap\n")
        .replace("# physics_rate_hz: 1000.0\n", "# physics_rate_hz: 500.0\n");
    let record = pam_station::telemetry::read_record(&bad).expect("parses");
    let e = station::replay::from_record(&rec, &record)
        .expect_err("refused")
        .to_string();
    assert!(
        e.contains("field `physics_rate_hz`") && e.contains("mocap"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A headless flight (`compare`, `sweep`) starts no telemetry thread, and flies the same flight:
/// every tick, the same errors to the bit; only the samples go nowhere.
#[test]
fn a_headless_flight_is_the_same_flight_without_its_samples() {
    let fly = |headless: bool| {
        let mut r = request("b", None);
        r.link = sim(ModelKind::Realistic, 2, None);
        let options = StartOptions {
            headless,
            ..StartOptions::default()
        };
        start(prepared(r, options)).finish().expect("an outcome")
    };
    let (read, unread) = (fly(false), fly(true));
    assert_eq!(read.report.ticks, unread.report.ticks);
    assert_eq!(read.report.telemetry_sent, read.report.ticks);
    assert_eq!(
        (
            unread.report.telemetry_sent,
            unread.report.telemetry_dropped
        ),
        (0, 0),
        "nobody reads a headless flight's samples"
    );
    assert_eq!(unread.stats.written, 0);
    let ee = |o: &station::FlightOutcome| o.report.tracking.ee[0];
    assert!(ee(&read).count() > 1000, "the task was tracked");
    assert_eq!(ee(&read).mean().to_bits(), ee(&unread).mean().to_bits());
    assert_eq!(
        read.report.tracking.com.mean().to_bits(),
        unread.report.tracking.com.mean().to_bits()
    );
    assert_eq!(read.report.failsafe, unread.report.failsafe);
}

/// Stop during a goto's transfer (the window's Esc or Hold, issue 30): the reference brakes
/// along a C⁴ from where it was, without a jump, comes to rest short of the target and holds
/// there, the vehicle with it, until Land returns to the last target, folds and lands.
#[test]
fn a_stop_in_a_transfer_brakes_holds_and_lands_on_land() {
    use pam_station::flatness::transfer::{Split, Target, TransferOptions};
    use pam_station::station::goto::{GotoRequest, Waypoint};
    use pam_station::telemetry::Record;
    let dir = temp("hold");
    let target_x = 0.5;
    let fly_goto = |name: &str, schedule: Vec<(u64, OperatorCommand)>| {
        let rec = dir.join(name);
        let mut r = request("c", Some(rec.clone()));
        r.task = TaskInput::Goto(GotoRequest {
            from: [0.0, -1.0],
            waypoints: vec![Waypoint {
                target: Target::Base([target_x, -1.2]),
                split: Split::Both,
            }],
            options: TransferOptions::default(),
            file: None,
        });
        let options = StartOptions {
            autostart: false,
            schedule,
            ..StartOptions::default()
        };
        let done = prepared(r, options).fly().expect("flies");
        assert!(done.report.failsafe.is_none(), "{:?}", done.report.failsafe);
        station::load_record(&rec).expect("the record")
    };
    let rows = |r: &Record, phase: &str| -> Vec<usize> {
        (0..r.len())
            .filter(|&k| r.text("phase", k) == Some(phase))
            .collect()
    };
    let col = |r: &Record, c: &str| -> Vec<f64> { r.values(c).expect(c).to_vec() };
    // Flown through, for the transfer's ticks and its fastest reference.
    let through = fly_goto("through.rec", vec![(0, OperatorCommand::Fly)]);
    let transfer = rows(&through, "transfer");
    assert!(transfer.len() > 100, "{} transfer rows", transfer.len());
    let (tick, x_d) = (col(&through, "tick"), col(&through, "x0_d"));
    let fastest = transfer
        .windows(2)
        .map(|w| (x_d[w[1]] - x_d[w[0]]).abs())
        .fold(0.0, f64::max);
    let (first, last) = (tick[transfer[0]], tick[*transfer.last().unwrap()]);
    let stop_tick = (first + (last - first) * 0.25).round() as u64;
    let land_tick = stop_tick + 2_500;
    let held = fly_goto(
        "held.rec",
        vec![
            (0, OperatorCommand::Fly),
            (stop_tick, OperatorCommand::Stop),
            (land_tick, OperatorCommand::Land),
        ],
    );
    let (tick, x_d, x) = (col(&held, "tick"), col(&held, "x0_d"), col(&held, "x0"));
    let row = |t: u64| tick.iter().position(|&k| k as u64 == t).expect("the tick");
    let (stop_row, land_row) = (row(stop_tick), row(land_tick));
    assert_eq!(held.text("phase", stop_row), Some("stopping"));
    assert_eq!(held.text("phase", stop_row - 1), Some("transfer"));
    // Braking: no jump, and never faster than the transfer was.
    let step = (stop_row - 20..stop_row + 250)
        .map(|k| (x_d[k + 1] - x_d[k]).abs())
        .fold(0.0, f64::max);
    assert!(
        step <= fastest * 1.001,
        "{step} m a tick, the transfer's fastest {fastest}"
    );
    // At rest short of the target, held there for the last second before Land, the vehicle too.
    let hold = x_d[land_row - 1];
    assert!(
        x_d[stop_row] < hold && hold < target_x - 0.02,
        "held at {hold} m, braked from {} m",
        x_d[stop_row]
    );
    for k in land_row - 500..land_row {
        assert_eq!(x_d[k], hold, "row {k}: the reference moves in the hold");
        assert!((x[k] - hold).abs() < 0.005, "row {k}: x0 {} m", x[k]);
    }
    for k in stop_row..land_row {
        assert_eq!(held.text("phase", k), Some("stopping"), "row {k}");
    }
    // Land: back to the last target, then the plan's fold and landing.
    let fold = rows(&held, "fold");
    assert!(!fold.is_empty() && fold[0] > land_row, "no fold after Land");
    assert!(
        (x_d[fold[0]] - target_x).abs() < 1e-6,
        "folds at {} m",
        x_d[fold[0]]
    );
    assert!(!rows(&held, "landed").is_empty(), "never landed");
    assert_eq!(held.text("phase", held.len() - 1), Some("disarmed"));
    let _ = std::fs::remove_dir_all(&dir);
}
