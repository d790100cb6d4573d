//! The telemetry thread under a stalled live viewer and a slow `.rrd` encoder: the Rerun side
//! drops and counts, the record stays complete, and the loop's work never waits.

use crate::common::*;
use pam_station::flatness::{Plan, PlanParams, Pose, Trajectory};
use pam_station::flight::runner::{Clock, LoopHandle, RunSpec};
use pam_station::flight::{Flight, FlightConfig};
use pam_station::link::sim::SimLink;
use pam_station::sim::{ModelKind, Sim, SimConfig};
use pam_station::telemetry::{read_record, RecordWriter, RerunSink, Sinks};
use pam_station::vehicle::Gains;
use std::time::Duration;

#[test]
fn a_stalled_live_viewer_drops_and_counts_while_the_record_stays_complete() {
    let v = paper();
    let gains = Gains::from_toml(PAPER_GAINS, &v).expect("gains");
    let task = Trajectory::from_toml(preset("c"), &v).expect("preset");
    let mut ground = Pose::rest(&v, 0.0);
    ground.z0 = v.rest.z0;
    let plan = Plan::flight(&v, task, &ground, &PlanParams::default()).expect("plan");
    let flight = Flight::new(v.clone(), gains, plan, FlightConfig::default()).expect("flight");
    let sim = Sim::new(
        &v,
        SimConfig {
            model: ModelKind::Ideal,
            seed: 1,
            ..SimConfig::default()
        },
    );
    let dir = std::env::temp_dir().join(format!("pam-stall-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("flight.rec");
    let writer = RecordWriter::create(&rec, &v, &[("trajectory", "c")]).unwrap();
    let live = RerunSink::to_file(&dir.join("live.rrd"), &v, &[]).unwrap();
    let (tx, rx) = crossbeam_channel::bounded(5000);
    let drain = pam_station::telemetry::spawn(
        rx,
        Sinks {
            record: Some(writer),
            live: Some(live),
            // The viewer stops reading for 2.5 s: its 1000-sample queue overflows.
            live_stall: Some(Duration::from_millis(2500)),
            ..Default::default()
        },
    )
    .unwrap();
    let spec = RunSpec {
        clock: Clock::Wall,
        max_time: 4.0,
        faults: Vec::new(),
        autostart: true,
        schedule: Vec::new(),
        unread: false,
    };
    let report = LoopHandle::start(flight, SimLink::new(&v, sim), spec, tx)
        .unwrap()
        .finish()
        .expect("the loop ends");
    let (stats, writer) = drain.join().expect("the telemetry thread ends");
    writer.expect("the writer").finish(&[]).unwrap();

    // The viewer's side lost samples and said how many.
    assert!(
        stats.live_dropped >= 200,
        "dropped {} of {}",
        stats.live_dropped,
        report.ticks
    );
    // The loop lost nothing, the record has every tick in order.
    assert_eq!(report.telemetry_dropped, 0);
    assert_eq!(stats.loop_dropped, 0);
    assert_eq!(stats.written, report.ticks);
    let text = pam_station::telemetry::record::read_text(&rec).unwrap();
    let r = read_record(&text).unwrap();
    assert_eq!(r.len() as u64, report.ticks);
    for (i, tick) in r.values("tick").unwrap().iter().enumerate() {
        assert_eq!(*tick, i as f64);
    }
    // The loop's own work never waited on the stalled sink: every tick's compute time stayed
    // far below the 2 ms period. (Its wake-up jitter is the OS's; it is reported, not asserted.)
    assert!(
        report.compute.max() < 2000.0,
        "compute max {} µs",
        report.compute.max()
    );
    eprintln!(
        "stalled viewer: {} ticks, {} dropped by the viewer, compute max {:.0} µs, wake-up p99 {} µs, {} overruns",
        report.ticks,
        stats.live_dropped,
        report.compute.max(),
        report.period_error.quantile(0.99),
        report.overruns
    );
}

/// A simulated flight recorded to `.rrd` decodes back with Rerun's own decoder: every scalar
/// entity has one row per tick, the scene one per 20 ticks, the final values are the record's
/// last row, and the default blueprint is in the file.
#[test]
fn an_rrd_recording_decodes_back_to_what_the_loop_produced() {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::log::LogMsg;
    use std::collections::HashMap;

    let dir = std::env::temp_dir().join(format!("pam-rrd-decode-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rrd = dir.join("flight.rrd");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pam-station"))
        .args(["fly", "-t", "b", "--duration", "2", "--json", "--record"])
        .arg(&rrd)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let record =
        read_record(&pam_station::telemetry::record::read_text(&dir.join("flight.rec")).unwrap())
            .unwrap();
    let ticks = record.len();

    let mut rows: HashMap<String, usize> = HashMap::new();
    let mut last: HashMap<String, Vec<f64>> = HashMap::new();
    let mut blueprint_msgs = 0;
    let scalars = rerun::Scalars::descriptor_scalars().component;
    let file = std::io::BufReader::new(std::fs::File::open(&rrd).unwrap());
    for msg in DecoderApp::decode_lazy(file) {
        let LogMsg::ArrowMsg(store, arrow) = msg.expect("a valid message") else {
            continue;
        };
        if !store.is_recording() {
            blueprint_msgs += 1;
            continue;
        }
        let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).expect("a chunk");
        if chunk.is_static() {
            continue;
        }
        let path = chunk.entity_path().to_string();
        *rows.entry(path.clone()).or_default() += chunk.num_rows();
        if let Some(v) = chunk.iter_slices::<f64>(scalars).last() {
            last.insert(path, v.to_vec());
        }
    }
    assert!(blueprint_msgs > 0, "the default blueprint is in the file");

    let v = paper();
    let col = |name: &str| record.values(name).unwrap()[ticks - 1];
    for (path, names) in RerunSink::scalar_entities(&v) {
        let key = format!("/{path}");
        assert_eq!(
            rows.get(&key).copied(),
            Some(ticks),
            "{key}: one row per tick"
        );
        assert_eq!(
            last[&key].len(),
            names.len(),
            "{key}: one instance per series"
        );
    }
    let same = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
    let x0 = &last["/state/x0"];
    assert!(same(x0[0], col("x0_d")) && same(x0[1], col("x0")), "{x0:?}");
    let th = &last["/joints/theta_1_2"];
    assert!(same(th[1], col("theta_1_2")), "{th:?}");
    let f = &last["/rotors/thrust"];
    assert!(same(f[3], col("f_4")), "{f:?}");
    let ee = &last["/ee/arm_1/x"];
    assert!(
        same(ee[0], col("ee_x_d_1"))
            && same(ee[1], col("ee_x_1"))
            && same(ee[2], col("true_ee_x_1"))
    );
    // The ideal model measures the exact state with the exact geometry: the end effector from
    // the measured state is the simulator's, on every tick.
    let c = |n: &str| record.values(n).unwrap();
    let (ex, tx, ez, tz) = (c("ee_x_1"), c("true_ee_x_1"), c("ee_z_1"), c("true_ee_z_1"));
    let worst = (0..ticks)
        .map(|k| (ex[k] - tx[k]).abs().max((ez[k] - tz[k]).abs()))
        .fold(0.0, f64::max);
    assert!(
        ex.iter().all(|x| x.is_finite()),
        "every tick has an estimate"
    );
    assert!(worst < 1e-6, "measured vs true end effector: {worst} m");
    assert!(
        last["/links"][0] <= 20.0,
        "the VTOL link's last frame is fresh"
    );
    let scene_frames = ticks.div_ceil(20);
    for e in [
        "/scene/vtol",
        "/scene/arms",
        "/scene/ee_trail",
        "/scene/ghost",
    ] {
        assert_eq!(
            rows.get(e).copied(),
            Some(scene_frames),
            "{e}: one frame per 20 ticks"
        );
    }
}

/// A flight of preset (c) on the ideal model, and its simulator.
fn flight_c() -> (Flight, SimLink) {
    let v = paper();
    let gains = Gains::from_toml(PAPER_GAINS, &v).expect("gains");
    let task = Trajectory::from_toml(preset("c"), &v).expect("preset");
    let mut ground = Pose::rest(&v, 0.0);
    ground.z0 = v.rest.z0;
    let plan = Plan::flight(&v, task, &ground, &PlanParams::default()).expect("plan");
    let flight = Flight::new(v.clone(), gains, plan, FlightConfig::default()).expect("flight");
    let sim = Sim::new(
        &v,
        SimConfig {
            model: ModelKind::Ideal,
            seed: 1,
            ..SimConfig::default()
        },
    );
    (flight, SimLink::new(&v, sim))
}

/// Rows per scalar entity in an `.rrd` file (Rerun's own decoder).
fn rrd_rows(path: &std::path::Path, entity: &str) -> usize {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::log::LogMsg;
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut rows = 0;
    for msg in DecoderApp::decode_lazy(file) {
        let LogMsg::ArrowMsg(store, arrow) = msg.expect("a valid message") else {
            continue;
        };
        if !store.is_recording() {
            continue;
        }
        let chunk = rerun::log::Chunk::from_arrow_msg(&arrow).expect("a chunk");
        if !chunk.is_static() && chunk.entity_path().to_string() == entity {
            rows += chunk.num_rows();
        }
    }
    rows
}

/// Flies `flight` with a text record and an `.rrd` whose encoder sleeps `delay` per sample,
/// behind a loop queue of `queue` samples; returns the loop's ticks and drops, the telemetry
/// stats, the record, the `.rrd`'s rows and how long the telemetry thread took to end after
/// the loop.
struct SlowRrd {
    report: pam_station::flight::runner::RunReport,
    stats: pam_station::telemetry::TelemetryStats,
    record: pam_station::telemetry::Record,
    rows: usize,
    shutdown: Duration,
}

fn fly_with_slow_rrd(
    name: &str,
    clock: Clock,
    max_time: f64,
    queue: usize,
    delay: Duration,
) -> SlowRrd {
    let v = paper();
    let (flight, link) = flight_c();
    let dir = std::env::temp_dir().join(format!("pam-slow-rrd-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (rec, rrd) = (dir.join("flight.rec"), dir.join("flight.rrd"));
    let writer = RecordWriter::create(&rec, &v, &[("trajectory", "c")]).unwrap();
    let rerun = RerunSink::to_file(&rrd, &v, &[]).unwrap();
    let (tx, rx) = crossbeam_channel::bounded(queue);
    let drain = pam_station::telemetry::spawn(
        rx,
        Sinks {
            record: Some(writer),
            rerun: Some(rerun),
            rerun_lossless: clock == Clock::Virtual,
            rerun_delay: Some(delay),
            ..Default::default()
        },
    )
    .unwrap();
    let spec = RunSpec {
        clock,
        max_time,
        faults: Vec::new(),
        autostart: true,
        schedule: Vec::new(),
        unread: false,
    };
    let report = LoopHandle::start(flight, link, spec, tx)
        .unwrap()
        .finish()
        .expect("the loop ends");
    let ended = std::time::Instant::now();
    let (stats, writer) = drain.join().expect("the telemetry thread ends");
    let shutdown = ended.elapsed();
    writer.expect("the writer").finish(&[]).unwrap();
    let record = read_record(&pam_station::telemetry::record::read_text(&rec).unwrap()).unwrap();
    let rows = rrd_rows(&rrd, "/state/x0");
    SlowRrd {
        report,
        stats,
        record,
        rows,
        shutdown,
    }
}

/// The record keeps every tick in order (no gap in the tick index), one row per tick.
fn assert_complete(record: &pam_station::telemetry::Record, ticks: u64) {
    assert_eq!(record.len() as u64, ticks);
    for (i, tick) in record.values("tick").unwrap().iter().enumerate() {
        assert_eq!(*tick, i as f64, "row {i}");
    }
}

/// An `.rrd` encoder that takes 5 ms per sample (200 a second, 2.5 times too slow for 500 Hz)
/// behind a loop queue of 1 s: the text record still keeps every tick of a wall-clock flight,
/// because the `.rrd` falls behind on its own thread and queue, not on the record's. What it
/// could not take by the end is dropped, counted, and missing from the `.rrd` exactly; the
/// shutdown stays within 2 s. (With the `.rrd` on the record's thread, as before, the loop's
/// 1 s queue filled in under 2 s and the loop dropped ticks from both files.)
#[test]
fn a_slow_rrd_encoder_drops_and_counts_while_the_record_keeps_every_tick() {
    let SlowRrd {
        report,
        stats,
        record,
        rows,
        shutdown,
    } = fly_with_slow_rrd("wall", Clock::Wall, 4.0, 500, Duration::from_millis(5));
    assert_eq!(report.telemetry_dropped, 0, "the loop dropped nothing");
    assert_eq!(stats.loop_dropped, 0);
    assert_eq!(stats.written, report.ticks);
    assert_complete(&record, report.ticks);
    // 4 s of flight and 1.5 s of shutdown at 200 samples a second: about 1100 of 2000 taken.
    assert!(
        stats.rerun_dropped >= report.ticks / 4 && stats.rerun_dropped < report.ticks,
        "the .rrd dropped {} of {}",
        stats.rerun_dropped,
        report.ticks
    );
    assert_eq!(
        rows as u64 + stats.rerun_dropped,
        report.ticks,
        "every tick is in the .rrd or counted as dropped"
    );
    assert_eq!(stats.rerun_errors, 0);
    assert!(
        shutdown < Duration::from_millis(2500),
        "shutdown {shutdown:?}"
    );
    eprintln!(
        "slow .rrd, wall clock: {} ticks, {} in the .rrd, {} dropped, shutdown {:?}",
        report.ticks, rows, stats.rerun_dropped, shutdown
    );
}

/// Under the virtual clock the telemetry thread waits for the slow `.rrd` (the loop waits for it
/// anyway): both files keep every tick, and nothing is dropped. 500 ticks at 1 ms each fill the
/// `.rrd`'s 250-sample queue twice over, so the waiting is exercised.
#[test]
fn under_the_virtual_clock_a_slow_rrd_loses_nothing() {
    let SlowRrd {
        report,
        stats,
        record,
        rows,
        shutdown,
    } = fly_with_slow_rrd(
        "virtual",
        Clock::Virtual,
        1.0,
        500,
        Duration::from_millis(1),
    );
    assert!(report.ticks >= 500, "{} ticks", report.ticks);
    assert!(
        shutdown < Duration::from_millis(1500),
        "shutdown {shutdown:?}"
    );
    assert_eq!((report.telemetry_dropped, stats.loop_dropped), (0, 0));
    assert_complete(&record, report.ticks);
    assert_eq!(stats.rerun_dropped, 0);
    assert_eq!(rows as u64, report.ticks, "every tick in the .rrd");
}
