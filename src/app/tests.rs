//! The GUI as an operator uses it, through egui_kittest: widgets found by their labels, clicks,
//! typed values and key presses; no display, no pixels.

use super::*;
use egui_kittest::kittest::{NodeT, Queryable};
use egui_kittest::Harness;
use pam_station::flatness::SegmentKind;
use pam_station::flight::Phase;

fn flights_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pam-gui-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn harness(name: &str) -> Harness<'static, StationApp> {
    harness_sized(name, egui::vec2(1600.0, 1000.0))
}

fn harness_sized(name: &str, size: egui::Vec2) -> Harness<'static, StationApp> {
    let app = StationApp::new(&GuiArgs {
        trajectory: "c".into(),
        flights: Some(flights_dir(name)),
        ..Default::default()
    })
    .expect("the app starts with the shipped assets");
    Harness::builder()
        .with_size(size)
        .with_max_steps(100_000)
        .build_ui_state(|ui, app: &mut StationApp| app.ui(ui), app)
}

/// Steps the UI (real time passes between steps) until `done` or `timeout`.
fn step_until(
    h: &mut Harness<'static, StationApp>,
    timeout: Duration,
    what: &str,
    mut done: impl FnMut(&StationApp) -> bool,
) {
    let until = Instant::now() + timeout;
    while !done(h.state()) {
        assert!(
            Instant::now() < until,
            "timed out waiting for {what}; not ready: {:?}; phase {:?}; message {:?}",
            h.state().not_ready(),
            phase(h.state()),
            h.state().flight.message
        );
        h.step();
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn phase(app: &StationApp) -> Option<Phase> {
    app.session
        .latest
        .filter(|_| app.session.is_flying())
        .map(|s| s.phase)
}

fn is_disabled(h: &Harness<'static, StationApp>, label: &str) -> bool {
    h.get_by_label(label).accesskit_node().is_disabled()
}

#[test]
fn preset_c_is_feasible_and_a_large_amplitude_names_the_limit_and_disables_arm() {
    let mut h = harness("verdict");
    h.get_by_label("(c)").click();
    h.run_steps(3);
    h.get_by_label("Verdict: feasible");
    step_until(&mut h, ARMING_WAIT, "the arming checks", |a| {
        a.not_ready().is_empty()
    });
    h.run_steps(2);
    assert!(!is_disabled(&h, "Arm"), "{:?}", h.state().not_ready());

    // Raise x's amplitude until the plan needs more than the rotors give.
    h.get_by_label("x amplitude [m]").set_value_accesskit(3.0);
    h.run_steps(3);
    assert!((h.state().designer.rows[0].amplitude - 3.0).abs() < 1e-9);
    // The verdict says infeasible; each violation is listed in plain words with its time.
    assert!(h.query_by_label_contains("Verdict: infeasible").is_some());
    let named = h.query_all_by_label_contains("thrust above its").count()
        + h.query_all_by_label_contains("pitch beyond its").count();
    assert!(named >= 1);
    assert!(h.query_all_by_label_contains(" from t = ").count() >= 1);
    // No internal names, no infinities on screen.
    assert_eq!(h.query_all_by_label_contains("Infeasible").count(), 0);
    assert_eq!(h.query_all_by_label_contains("-inf").count(), 0);
    assert_eq!(h.query_all_by_label_contains("inf]").count(), 0);
    assert!(is_disabled(&h, "Arm"));
    assert!(
        h.query_all_by_label_contains("the trajectory is infeasible")
            .count()
            >= 1
    );
    // Every violated interval is shaded on its plot.
    assert!(!h.state().designer.preview.violation_intervals().is_empty());
    // A 100 m amplitude is a geofence problem first: the root cause heads the list, which
    // folds after three lines.
    h.get_by_label("x amplitude [m]").set_value_accesskit(100.0);
    h.run_steps(3);
    let problems = h.state().designer.preview.problems();
    assert!(problems.len() > 3, "{problems:?}");
    assert!(problems[0].contains("geofence"), "{problems:?}");
    assert!(h.query_all_by_label_contains("Show ").count() >= 1);
}

/// A tick whose compute time passes this waited on something [µs]: a tenth of the test's 1 s GUI
/// stall, above the machine's own stalls.
const GUI_WAIT_BOUND_US: f64 = 100_000.0;

/// A short task so that whole flights fit in a test: preset (c)'s 3 s ramps, a 1 s hold.
fn shorten(h: &mut Harness<'static, StationApp>) {
    h.get_by_label("Duration [s]").set_value_accesskit(1.0);
    h.run_steps(3);
    let d = &h.state().designer;
    assert_eq!((d.ramp, d.duration), (3.0, 1.0));
}

/// How long a test waits for the arming checks: they include the gains' stable intervals,
/// about a second of arithmetic on a worker at the lowest priority, slower while the other GUI
/// tests run. A wait, not a measurement.
const ARMING_WAIT: Duration = Duration::from_secs(60);

fn arm_by_sliding(h: &mut Harness<'static, StationApp>) {
    step_until(h, ARMING_WAIT, "ready to arm", |a| a.not_ready().is_empty());
    h.run_steps(2);
    h.get_by_label("Arm").click();
    h.run_steps(2);
    // Nothing happens until the slide reaches its end.
    assert!(!h.state().session.is_flying());
    h.get_by_label("Slide to arm >>").set_value_accesskit(100.0);
    h.run_steps(2);
    step_until(h, Duration::from_secs(5), "the loop's first samples", |a| {
        a.session.latest.is_some()
    });
}

#[test]
fn fly_tune_stall_land_inspect_then_kill_from_another_tab() {
    let mut h = harness("fly");
    shorten(&mut h);
    arm_and_wait(&mut h);
    h.get_by_label("Take off").click();
    h.run_steps(1);
    step_until(&mut h, Duration::from_secs(20), "the unfold", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Unfold))
    });
    h.run_steps(1);
    h.get_by_label("Start task").click();
    h.run_steps(1);
    step_until(&mut h, Duration::from_secs(30), "the task", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Task))
    });
    // Telemetry reaches the live plots.
    step_until(&mut h, Duration::from_secs(2), "live plots", |a| {
        a.live.shown > 50
    });
    h.get_by_label_contains("samples drawn");
    // The online thrust estimate is shown, with its σ and the correction it applies.
    h.get_by_label_contains("kg (σ); the file's 1.568 kg");
    h.get_by_label_contains("Correction of the thrust feed-forward:");

    // A gain change reaches the controller at the loop's next tick.
    let new_kp = h.state().tuning.file.vtol.k_p0_p[0] * 1.25;
    let started = h.state().session.loop_started.expect("the loop's start");
    h.get_by_label("K^P_p0 x [N/m]").set_value_accesskit(new_kp);
    h.step();
    // The panel analyses the edit (a few ms) before it sends: time from the send itself.
    let sent = h.state().tuning.sent_at.expect("the edit was sent");
    let period = 1.0 / 500.0;
    let latest_possible = ((sent - started).as_secs_f64() / period).ceil() as u64 + 1;
    step_until(
        &mut h,
        Duration::from_secs(2),
        "the new gain in the samples",
        |a| {
            a.session
                .history
                .iter()
                .any(|s| (s.gains.vtol.k_p0_p[0] - new_kp).abs() < 1e-9)
        },
    );
    let first = h
        .state()
        .session
        .history
        .iter()
        .find(|s| (s.gains.vtol.k_p0_p[0] - new_kp).abs() < 1e-9)
        .map(|s| s.tick)
        .unwrap_or(u64::MAX);
    assert!(
        first <= latest_possible,
        "the gain arrived at tick {first}, sent before tick {latest_possible}"
    );
    h.get_by_label_contains("Controller reports");
    // The panel shows the loop's margins; an edit the analysis calls unstable is held back until
    // the operator confirms it by name, and the loop keeps its gains meanwhile.
    h.get_by_label_contains("Closed loop in hover");
    h.get_by_label("K^D_R0 y [N m s/rad]")
        .set_value_accesskit(0.05);
    h.run_steps(3);
    h.get_by_label_contains("Not sent: the");
    let why = h
        .state()
        .tuning
        .pending
        .as_ref()
        .map(|p| p.1.clone())
        .unwrap_or_default();
    assert!(why.contains("pitch") && why.contains("unstable"), "{why}");
    let held = h.state().session.latest.map_or(0, |s| s.tick);
    step_until(
        &mut h,
        Duration::from_secs(2),
        "ticks after the held edit",
        |a| a.session.latest.is_some_and(|s| s.tick > held + 100),
    );
    assert!(
        h.state()
            .session
            .history
            .iter()
            .filter(|s| s.tick > held)
            .all(|s| (s.gains.vtol.k_r0_d[1] - 0.05).abs() > 1e-9),
        "an unconfirmed unstable edit reached the loop"
    );
    h.get_by_label("Undo the edit").click();
    h.run_steps(2);
    assert!(h.state().tuning.pending.is_none());
    assert!((h.state().tuning.edit.vtol.k_r0_d[1] - 0.05).abs() > 1e-9);

    // A stalled GUI (1 s inside a frame) leaves the loop on time.
    let before = h.state().session.latest.map_or(0, |s| s.tick);
    h.state_mut().stall_next_frame = Some(Duration::from_secs(1));
    h.step();
    h.run_steps(2);
    step_until(
        &mut h,
        Duration::from_secs(2),
        "samples after the stall",
        |a| a.session.latest.is_some_and(|s| s.tick > before + 550),
    );
    // The loop's own work never waited on the GUI: a tick that waited on the stalled frame
    // would take what is left of its 1 s. No tick's compute time comes near that; the bound
    // is above the 21–71 ms stalls of the whole shared machine (tests/hil.rs), which preempt
    // the loop's thread mid-tick and once made a 10 µs tick read 2.3 ms under the parallel GUI
    // tests. (The 2 ms period and the wake-up jitter are the loop's statistics' to measure,
    // docs/performance.md, not this test's.)
    let window: Vec<_> = h
        .state()
        .session
        .history
        .iter()
        .filter(|s| s.tick > before && s.tick <= before + 500)
        .copied()
        .collect();
    let seen = window.len();
    let waited = |s: &&pam_station::flight::Sample| s.compute_us > GUI_WAIT_BOUND_US;
    let overruns = window.iter().filter(waited).count();
    let worst_compute = window.iter().map(|s| s.compute_us).fold(0.0, f64::max);
    let worst_wake = window.iter().map(|s| s.period_error_us).fold(0.0, f64::max);
    eprintln!("GUI stall: worst compute {worst_compute:.0} µs, worst wake-up {worst_wake:.0} µs");
    assert_eq!(
        seen, 500,
        "every tick of the stalled second reached the GUI afterwards"
    );
    assert_eq!(
        overruns, 0,
        "a tick waited while the GUI stalled: worst compute {worst_compute} µs"
    );

    // After the task: hover, then land; the flight ends disarmed.
    step_until(&mut h, Duration::from_secs(30), "the hover", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Hover))
    });
    // A step test in hover: 10 cm down in z, smoothed over 2 s, then back.
    h.get_by_label("Step [m]").set_value_accesskit(0.1);
    h.run_steps(2);
    assert!(h.query_by_label_contains("step is feasible").is_some());
    h.get_by_label("Step").click();
    h.run_steps(1);
    step_until(&mut h, Duration::from_secs(2), "the step test", |a| {
        phase(a) == Some(Phase::StepTest)
    });
    step_until(&mut h, Duration::from_secs(6), "the step's rise", |a| {
        let st = &a.tuning.step;
        st.measured_metrics().is_some_and(|m| m.rise_time.is_some())
            && st.t.last().is_some_and(|t| *t > 3.0)
    });
    h.run_steps(1);
    let st = &h.state().tuning.step;
    let (_, y0) = st.started.expect("started");
    let m = st.measured_metrics().expect("a response");
    let dref: Vec<f64> = st.y_ref.iter().map(|v| v - y0).collect();
    let r = pam_station::analysis::step::metrics(&st.t, &dref, 0.1);
    // The vehicle follows the smoothed step: a rise close to the reference's, little overshoot.
    let (rise, rise_ref) = (
        m.rise_time.unwrap_or(f64::NAN),
        r.rise_time.unwrap_or(f64::NAN),
    );
    assert!(
        (rise - rise_ref).abs() < 0.5 && m.overshoot < 0.3,
        "{m:?} vs {r:?}"
    );
    h.get_by_label_contains("Response: rise time");
    h.get_by_label("Step back").click();
    step_until(&mut h, Duration::from_secs(10), "back in hover", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Hover))
    });
    h.run_steps(1);
    // A reference step (duration 0): its prediction is on screen before it flies, for the
    // gains on screen, and the flown response is compared with it.
    h.get_by_label("Duration [s]").set_value_accesskit(0.0);
    h.run_steps(2);
    assert!(h.query_by_label_contains("A reference step").is_some());
    assert!(h.query_by_label_contains("Predicted: rise time").is_some());
    let predicted = h
        .state()
        .tuning
        .step
        .predicted_metrics()
        .expect("a prediction");
    h.get_by_label("Step").click();
    h.run_steps(1);
    step_until(&mut h, Duration::from_secs(2), "the reference step", |a| {
        phase(a) == Some(Phase::StepTest)
    });
    step_until(
        &mut h,
        Duration::from_secs(12),
        "its 5 s of response",
        |a| {
            a.tuning
                .step
                .t
                .last()
                .is_some_and(|t| *t > tuning::PREDICTION_S)
        },
    );
    h.run_steps(1);
    let m = h
        .state()
        .tuning
        .step
        .measured_metrics()
        .expect("a response");
    let (rp, rm) = (
        predicted.rise_time.expect("a predicted rise"),
        m.rise_time.expect("a measured rise"),
    );
    assert!(
        (rm - rp).abs() < 0.15 * rp,
        "rise {rm} s flown against {rp} s predicted: {m:?} vs {predicted:?}"
    );
    assert!(
        h.query_by_label_contains("agrees with the prediction")
            .is_some()
            || h.query_by_label_contains("disagrees with the prediction")
                .is_some()
    );
    h.get_by_label("Step back").click();
    step_until(&mut h, Duration::from_secs(10), "back in hover", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Hover))
    });
    h.run_steps(1);
    h.get_by_label("Land").click();
    h.run_steps(1);
    step_until(
        &mut h,
        Duration::from_secs(40),
        "the end of the flight",
        |a| !a.session.is_flying() && a.session.last_flight.is_some(),
    );
    let result = h
        .state()
        .session
        .last_flight
        .clone()
        .expect("a finished flight");
    assert_eq!(result.report.end_phase, Phase::Disarmed);
    assert!(
        result.report.failsafe.is_none(),
        "{:?}",
        result.report.failsafe
    );
    assert_eq!(
        result.report.allocations,
        Some(0),
        "the real-time thread allocated"
    );
    let rrd = result.record.expect("the flight was recorded");
    assert!(rrd.starts_with(&h.state().flights_dir));
    let rec = pam_station::station::companion(&rrd);

    // The inspector reads the record as `pam-station inspect` does.
    h.get_by_label("Inspect").click();
    h.run_steps(2);
    h.state_mut().inspector.paths = rec.display().to_string();
    h.get_by_label("Open").click();
    // Read on a worker thread: the frames go on meanwhile.
    step_until(&mut h, Duration::from_secs(10), "the record read", |a| {
        a.inspector.pending.is_empty() && !a.inspector.loaded.is_empty()
    });
    h.run_steps(2);
    // The recent-flights list names it with its duration and outcome.
    let entry = h
        .state()
        .inspector
        .recent
        .iter()
        .find(|f| f.path == rec)
        .cloned()
        .expect("the flight is in the recent list");
    assert!(entry.duration_s.is_some_and(|d| d > 1.0), "{entry:?}");
    assert!(!entry.outcome.contains("no summary"), "{entry:?}");
    // The in-flight gain change is in the record at the tick it took effect, and the inspector
    // lists it (and draws it on the time axis).
    let gain_event = h.state().inspector.loaded[0]
        .events
        .iter()
        .find(|e| e.kind == "gains")
        .cloned()
        .expect("a gains event");
    assert_eq!(
        gain_event.tick, first,
        "the event's tick is the first with the new gain"
    );
    h.get_by_label_contains(&format!("(tick {first}): gains changed to"));
    h.get_by_label_contains("replay: pam-station replay");
    let record = pam_station::station::load_record(&rec).expect("the record loads");
    let lines = pam_station::station::report::describe(&rec, &record);
    let ee_line = lines
        .iter()
        .find(|l| l.contains("end-effector error"))
        .expect("tracked the task");
    h.get_by_label(ee_line);
    let ee = result.report.tracking.ee[0];
    assert!(
        ee_line.contains(&format!("mean {:.2} mm", ee.mean() * 1e3)),
        "{ee_line} vs the loop's {}",
        ee.mean()
    );
    assert_eq!(record.metrics().ticks, result.report.ticks);

    // The inspector exports the figure `plot --kind ee` draws, on a worker thread, and refuses
    // to write over the record it shows.
    h.state_mut().inspector.figure_out = rec.display().to_string();
    h.get_by_label("Export figure").click();
    h.run_steps(2);
    h.get_by_label_contains("the name must end in .svg or .png");
    let svg_over_record = rec.with_extension("svg");
    std::fs::hard_link(&rec, &svg_over_record).expect("a second name for the record");
    h.state_mut().inspector.figure_out = svg_over_record.display().to_string();
    h.get_by_label("Export figure").click();
    h.run_steps(2);
    h.get_by_label_contains("writing it would destroy it");
    assert_eq!(
        pam_station::station::load_record(&svg_over_record)
            .expect("the record is intact")
            .len(),
        record.len()
    );
    let fig = h.state().flights_dir.join("inspected-ee.svg");
    h.state_mut().inspector.figure_out = fig.display().to_string();
    h.state_mut().inspector.figure_message = None;
    h.get_by_label("Export figure").click();
    step_until(&mut h, Duration::from_secs(20), "the figure drawn", |a| {
        a.inspector.figure_job.is_none() && a.inspector.figure_message.is_some()
    });
    h.run_steps(2);
    let said = h.state().inspector.figure_message.clone();
    assert!(
        said.as_ref().is_some_and(|(ok, _)| *ok),
        "the export says {said:?}"
    );
    h.get_by_label_contains(&format!("wrote {}", fig.display()));
    let label = rec.file_name().unwrap().to_string_lossy().into_owned();
    let expected = pam_station::station::figures::record_figure(
        pam_station::station::figures::Kind::Ee,
        &[pam_station::station::figures::Input {
            label,
            record: &record,
        }],
        pam_station::station::figures::Format::Svg,
    )
    .expect("plot draws the record");
    assert_eq!(
        std::fs::read(&fig).expect("the figure was written"),
        expected,
        "the window's figure is plot's"
    );

    // A second flight, killed from the Inspect tab while a text field has focus.
    step_until(&mut h, Duration::from_secs(5), "reconnected", |a| {
        a.session.is_connected()
    });
    h.get_by_label("Design").click();
    h.run_steps(2);
    arm_and_wait(&mut h);
    h.get_by_label("Take off").click();
    step_until(&mut h, Duration::from_secs(20), "airborne", |a| {
        a.session.latest.is_some_and(|s| s.p0[2] < -0.5)
    });
    h.get_by_label("Inspect").click();
    h.run_steps(2);
    // Typing into the field does not kill; the shortcut does.
    h.get_by_label("Records to open").focus();
    h.run_steps(1);
    assert!(h.get_by_label("Records to open").is_focused());
    h.get_by_label("Records to open").type_text("kK ");
    h.run_steps(2);
    assert!(h.state().killed_at.is_none());
    let pressed = Instant::now();
    h.key_press_modifiers(egui::Modifiers::CTRL | egui::Modifiers::SHIFT, egui::Key::K);
    step_until(&mut h, Duration::from_secs(1), "the cut", |a| {
        a.session.latest.is_some_and(|s| {
            matches!(s.phase, Phase::Cut | Phase::Disarmed)
                && s.rotor_speed.iter().all(|w| *w == 0.0)
        })
    });
    let took = pressed.elapsed();
    assert!(
        h.state().inspector.paths.ends_with("kK "),
        "the typing reached the field"
    );
    assert!(
        took < Duration::from_millis(100),
        "disarmed {took:?} after the kill"
    );
    h.get_by_label_contains("FAILSAFE: kill");

    // Both flights side by side: one row per record, each with its outcome.
    step_until(
        &mut h,
        Duration::from_secs(30),
        "the killed flight's end",
        |a| !a.session.is_flying() && a.session.flights_ended == 2,
    );
    let killed = pam_station::station::companion(
        h.state()
            .session
            .last_flight
            .as_ref()
            .and_then(|f| f.record.clone())
            .as_ref()
            .expect("recorded"),
    );
    h.state_mut().inspector.open(&killed);
    step_until(&mut h, Duration::from_secs(10), "both records", |a| {
        a.inspector.pending.is_empty() && a.inspector.loaded.len() == 2
    });
    h.run_steps(2);
    h.get_by_label("Comparison: one row per record");
    for p in [&rec, &killed] {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            h.query_all_by_label(&name).count() >= 1,
            "{name} has its row"
        );
    }
    assert!(
        h.query_all_by_label_contains("ended in failsafe: kill at t =")
            .count()
            >= 2,
        "the killed flight's row and its banner say how it ended"
    );
}

/// The hardware path from the vehicle panel: serial ports and motion capture from an in-process
/// HIL; once connected, the estimator's health shows in the panel, valid.
#[test]
fn serial_link_with_motion_capture_shows_the_estimator_health() {
    let mut h = harness("mocap");
    let v = h.state().vehicle.clone();
    let hil = pam_station::hil::Hil::start(&v, pam_station::sim::ModelKind::Realistic, 1)
        .expect("the HIL starts");
    choose_the_hil(&mut h, &hil);
    h.get_by_label("State from motion capture (NatNet) + IMU")
        .click();
    h.run_steps(1);
    h.state_mut().vehicle_panel.natnet_server = hil.natnet.to_string();
    h.get_by_label("Connect").click();
    h.run_steps(2);
    assert!(
        h.state().session.is_connected(),
        "{:?}",
        h.state().session.last_error
    );
    step_until(&mut h, Duration::from_secs(5), "the estimator", |a| {
        a.session
            .estimator
            .as_ref()
            .and_then(|m| m.try_status())
            .is_some_and(|s| s.health == pam_station::estimation::Health::Valid)
    });
    h.run_steps(2);
    h.get_by_label("Estimator: VALID");
    h.get_by_label_contains("Mocap: ");
    h.get_by_label_contains("NIS");
    // Uncalibrated servos: the arming checks say so, by name.
    step_until(&mut h, ARMING_WAIT, "the arming checks", |a| {
        a.not_ready().iter().any(|w| w.contains("link 1_2"))
    });
    h.get_by_label("Disconnect").click();
    h.run_steps(1);
    drop(hil);
}

/// The simulated vehicle flies on the real chain by default: its cameras and IMU through the
/// UKF. Connected at start, the panel shows the estimator valid, on the poses of its time on the
/// ground; unticked, the vehicle connects with the measured-state stand-in and no estimator.
#[test]
fn simulated_vehicle_with_the_estimator_chain_shows_its_health() {
    let mut h = harness("chain");
    h.run_steps(2);
    let st = h
        .state()
        .session
        .estimator
        .as_ref()
        .and_then(|m| m.try_status())
        .expect("the chain's monitor");
    assert_eq!(st.health, pam_station::estimation::Health::Valid);
    // 2 s on the ground at 120 Hz, less the one still in flight.
    assert!((230..=240).contains(&st.ukf.poses_accepted), "{:?}", st.ukf);
    assert!(
        st.sigma[0] < 2e-3 && st.sigma[1] < 0.5f64.to_radians(),
        "{st:?}"
    );
    h.get_by_label("Estimator: VALID");
    h.get_by_label_contains("Poses: ");
    step_until(&mut h, ARMING_WAIT, "the arming checks", |a| {
        a.not_ready().is_empty()
    });
    h.get_by_label("Disconnect").click();
    h.run_steps(2);
    assert!(h.state().session.estimator.is_none());
    h.get_by_label("State from simulated mocap (120 Hz) + IMU (1 kHz) through the UKF")
        .click();
    h.run_steps(1);
    h.get_by_label("Connect").click();
    h.run_steps(2);
    assert!(h.state().session.is_connected());
    assert!(
        h.state().session.estimator.is_none(),
        "the stand-in has none"
    );
    assert!(h.query_by_label("Estimator: VALID").is_none());
}

/// Disconnects the simulated vehicle and types the HIL's two ports into the panel, as an
/// operator does.
fn choose_the_hil(h: &mut Harness<'static, StationApp>, hil: &pam_station::hil::Hil) {
    h.get_by_label("Disconnect").click();
    h.run_steps(2);
    h.get_by_label("Serial ports (hardware or HIL)").click();
    h.run_steps(1);
    h.get_by_label("VTOL port path").focus();
    h.get_by_label("VTOL port path").type_text(&hil.vtol_path);
    h.get_by_label("Arm port path").focus();
    h.get_by_label("Arm port path").type_text(&hil.arm_path);
    h.run_steps(1);
}

/// Arms by sliding and waits for the Armed phase.
fn arm_and_wait(h: &mut Harness<'static, StationApp>) {
    arm_by_sliding(h);
    step_until(h, Duration::from_secs(5), "armed", |a| {
        phase(a) == Some(Phase::Armed)
    });
    h.run_steps(1);
}

/// Arms, takes off and waits until the vehicle is half a metre up.
fn take_off(h: &mut Harness<'static, StationApp>) {
    arm_and_wait(h);
    h.get_by_label("Take off").click();
    step_until(h, Duration::from_secs(20), "airborne", |a| {
        a.session.latest.is_some_and(|s| s.p0[2] < -0.5)
    });
}

/// Steps until the flight has ended and its outcome is in (10 s at most).
fn wait_for_the_end(h: &mut Harness<'static, StationApp>) {
    step_until(h, Duration::from_secs(10), "the end of the flight", |a| {
        !a.session.is_flying() && a.session.last_flight.is_some()
    });
}

/// Kill in flight: the window, the record's summary and `inspect` say "ended in failsafe: kill
/// at t = …", never "ended disarmed"; a red banner says it too, and Arm waits for the
/// operator's acknowledgement.
#[test]
fn a_kill_in_flight_is_reported_as_a_failsafe_everywhere() {
    let mut h = harness("outcome");
    shorten(&mut h);
    take_off(&mut h);
    h.get_by_label_contains("KILL (").click();
    wait_for_the_end(&mut h);
    h.run_steps(2);
    let result = h.state().session.last_flight.clone().expect("a flight");
    let f = result.report.failsafe.expect("the kill's failsafe");
    let said = format!("ended in failsafe: kill at t = {:.2} s", f.t);
    h.get_by_label_contains(&format!(
        "Last flight: {:.1} s, {said}",
        result.report.duration
    ));
    assert!(h.query_by_label_contains("ended disarmed").is_none());
    // The record's summary line and `inspect`'s text say the same.
    let rec_path = pam_station::station::companion(&result.record.expect("recorded"));
    let rec = pam_station::station::load_record(&rec_path).expect("the record loads");
    assert_eq!(
        rec.summary("outcome"),
        Some(format!("failsafe:kill@{:.3}", f.t).as_str())
    );
    let lines = pam_station::station::report::describe(&rec_path, &rec);
    assert!(lines.iter().any(|l| l.contains(&said)), "{lines:?}");
    assert!(
        !lines.iter().any(|l| l.contains("ended disarmed")),
        "{lines:?}"
    );
}

/// The status bar shows the flight's overruns and its worst period error so far (not this
/// tick's); with no flight and no motion-capture poses the estimator reads "idle", in flight
/// its health.
#[test]
fn the_status_bar_shows_the_worst_period_and_an_idle_estimator_reads_idle() {
    let mut h = harness("health");
    // Connected on the ground, nothing flying: the simulated cameras send nothing.
    let until = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < until {
        h.step();
        std::thread::sleep(Duration::from_millis(20));
    }
    h.run_steps(2);
    h.get_by_label_contains("Estimator: idle (no mocap pose for");
    assert!(h.query_by_label("Estimator: VALID").is_none());
    h.get_by_label("Loop: idle");

    arm_by_sliding(&mut h);
    step_until(&mut h, Duration::from_secs(5), "a second of samples", |a| {
        a.session.history.len() > 500
    });
    h.run_steps(1);
    // In flight the poses flow: the estimator's own health.
    h.get_by_label("Estimator: VALID");
    let app = h.state();
    let worst = app
        .session
        .history
        .iter()
        .map(|s| s.period_error_us)
        .fold(0.0, f64::max);
    assert_eq!(app.session.worst_period_error_us, worst);
    let overruns = app.session.latest.map_or(0, |s| s.overruns);
    h.get_by_label_contains(&format!(
        "{overruns} overruns · worst period error {worst:.0} µs"
    ));
    // A late tick stays on the bar for the rest of the flight.
    h.state_mut().session.worst_period_error_us = 12_345.0;
    h.run_steps(3);
    h.get_by_label_contains("worst period error 12345 µs");
    assert!(h.query_by_label_contains("period error 0 µs").is_none());
    h.get_by_label("Disarm").click();
    wait_for_the_end(&mut h);
    h.run_steps(1);
    h.get_by_label_contains("Loop: idle (last flight ");
}

/// A long Rerun error wraps: the Fly tab's right column (gains, step test) stays inside a
/// 1280×720 window.
#[test]
fn a_long_viewer_message_leaves_the_gains_column_on_the_window() {
    let mut h = harness_sized("wrap", egui::vec2(1280.0, 720.0));
    h.state_mut().tab = Tab::Fly;
    let long = format!(
        "cannot connect to rerun+http://127.0.0.1:9876/proxy: {}",
        "connection refused (os error 111); ".repeat(12)
    );
    h.state_mut().viewer_message = Some((false, long));
    h.run_steps(4);
    let window = egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(1280.0, 720.0));
    for label in [
        "Gains (eq. 3, 6, 7, 8)",
        "K^P_p0 x [N/m]",
        "Step test (in hover)",
    ] {
        let r = h.get_by_label(label).rect();
        assert!(
            window.contains_rect(r),
            "{label} at {r:?} is off the 1280×720 window"
        );
    }
    // The message is all there, on several lines.
    let msg = h.get_by_label_contains("cannot connect to rerun").rect();
    assert!(msg.height() > 20.0 && msg.max.x <= 1280.0, "{msg:?}");
}

/// On the ground Land is disabled (Disarm is the button); the hold at the task's start reads
/// "HOLD" in the phase banner, and there Land is enabled.
#[test]
fn land_is_disabled_on_the_ground_and_the_hold_before_the_task_reads_hold() {
    let mut h = harness("hold");
    shorten(&mut h);
    arm_and_wait(&mut h);
    assert!(is_disabled(&h, "Land"));
    assert!(!is_disabled(&h, "Disarm"));
    h.get_by_label("Take off").click();
    step_until(&mut h, Duration::from_secs(20), "the unfold", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Unfold))
    });
    step_until(&mut h, Duration::from_secs(20), "the hold", |a| {
        flight_panel::holding_before_task(&a.session)
    });
    h.run_steps(1);
    h.get_by_label("Phase: HOLD");
    assert!(h.query_by_label("Phase: UNFOLD").is_none());
    assert!(!is_disabled(&h, "Land"));
    assert!(!is_disabled(&h, "Start task"));
    h.get_by_label_contains("KILL (").click();
    wait_for_the_end(&mut h);
}

/// A divergence alarm in a sample puts a red banner in plain words across the window, until the
/// operator acknowledges it.
#[test]
fn a_divergence_alarm_shows_a_red_banner_until_acknowledged() {
    use pam_station::flight::divergence::{Channel, Finding};
    use pam_station::flight::{Alarm, AlarmAction, Sample};
    let mut h = harness("divergence");
    h.run_steps(2);
    let mut s = Sample::empty();
    s.alarm = Some(Alarm {
        t: 47.2,
        finding: Finding::Oscillation {
            channel: Channel::Pitch,
            growth_per_period: 0.35,
            frequency_hz: 1.1,
            amplitude: 4.2f64.to_radians(),
        },
        action: AlarmAction::RevertedGains,
    });
    s.alarms = 1;
    h.state_mut().session.push(s);
    h.run_steps(2);
    h.get_by_label(
        "ALARM at t = 47.20 s: pitch oscillation growing 35 %/period at 1.1 Hz (±4.2°) — gains reverted to the last stable set",
    );
    // The same alarm again is not a new one; acknowledging hides it.
    h.state_mut().session.push(s);
    h.get_by_label("Acknowledge").click();
    h.run_steps(2);
    assert!(h.query_by_label_contains("ALARM at t =").is_none());
    h.state_mut().session.push(s);
    h.run_steps(2);
    assert!(h.query_by_label_contains("ALARM at t =").is_none());
}

/// A live viewer that accepts the connection and never reads (stalled), pressed in flight: the
/// kill arrives at once, the disarm too, no frame takes 50 ms or more, and the record is
/// complete with its summary (issue 14's freeze: the window once joined the viewer's flush).
#[test]
fn a_stalled_viewer_never_freezes_the_window_and_the_kill_arrives() {
    let mut h = harness("stalled-viewer");
    shorten(&mut h);
    let stalled = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("rerun+http://{}/proxy", stalled.local_addr().unwrap());
    take_off(&mut h);
    h.get_by_label("Fly").click();
    h.run_steps(2);
    h.state_mut().viewer_url = url;
    h.get_by_label("Rerun viewer").click();
    h.run_steps(10);
    // From here on every frame counts.
    h.state_mut().frame_us = pam_station::flight::stats::Histogram::new();
    let pressed = Instant::now();
    h.get_by_label_contains("KILL (").click();
    step_until(&mut h, Duration::from_secs(1), "the cut", |a| {
        a.session.latest.is_some_and(|s| {
            matches!(s.phase, Phase::Cut | Phase::Disarmed)
                && s.rotor_speed.iter().all(|w| *w == 0.0)
        })
    });
    let took = pressed.elapsed();
    assert!(
        took < Duration::from_millis(200),
        "cut {took:?} after the kill"
    );
    if phase(h.state()) == Some(Phase::Cut) {
        h.get_by_label("Disarm").click();
    }
    let until = Instant::now() + pam_station::telemetry::LIVE_SHUTDOWN + Duration::from_secs(20);
    let mut slow = Vec::new();
    while h.state().session.is_flying() || h.state().session.last_flight.is_none() {
        assert!(Instant::now() < until, "the flight never ended");
        h.step();
        let us = h.state().last_frame_us;
        if us > 20_000.0 {
            slow.push((us / 1e3, h.state().session.is_flying(), phase(h.state())));
        }
    }
    for _ in 0..3 {
        h.step();
        let us = h.state().last_frame_us;
        if us > 20_000.0 {
            slow.push((us / 1e3, false, None));
        }
    }
    eprintln!("frames over 20 ms (ms, flying, phase): {slow:?}");
    let worst_ms = h.state().frame_us.max() / 1e3;
    eprintln!("worst frame from the kill to the flight's end: {worst_ms:.1} ms");
    assert!(
        worst_ms < 50.0,
        "a frame took {worst_ms:.1} ms while the viewer stalled"
    );
    assert!(
        h.query_all_by_label_contains("ended in failsafe: kill")
            .count()
            >= 1
    );
    let result = h.state().session.last_flight.as_ref().unwrap();
    let rec = pam_station::station::companion(result.record.as_ref().expect("recorded"));
    let record = pam_station::station::load_record(&rec).expect("the record");
    assert!(
        !record.summary.is_empty(),
        "the record has its summary line"
    );
    assert_eq!(record.len() as u64, result.report.ticks);
    drop(stalled);
}

/// The Fly tab's thrust-estimate switch: on by default, off for the next flight by a click.
#[test]
fn the_thrust_estimate_switch_sets_the_next_flight() {
    let mut h = harness("thrust-switch");
    h.get_by_label("Fly").click();
    h.run_steps(2);
    h.get_by_label_contains("no estimate until a flight");
    assert!(h.state().session.thrust_estimator);
    h.get_by_label("Correct the thrust feed-forward with the estimated mass")
        .click();
    h.run_steps(2);
    assert!(!h.state().session.thrust_estimator);
}

/// A copy of the paper vehicle and its gains in a scratch folder, so that an identification's
/// file lands there and not beside the shipped assets: `(vehicle file, identified file)`.
fn scratch_vehicle(name: &str) -> (PathBuf, PathBuf) {
    let root = flights_dir(&format!("{name}-assets"));
    for (sub, file, text) in [
        (
            "vehicles",
            "paper-2dof.toml",
            include_str!("../../assets/vehicles/paper-2dof.toml"),
        ),
        (
            "gains",
            "paper-robust.toml",
            include_str!("../../assets/gains/paper-robust.toml"),
        ),
        (
            "gains",
            "paper.toml",
            include_str!("../../assets/gains/paper.toml"),
        ),
    ] {
        std::fs::create_dir_all(root.join(sub)).unwrap();
        std::fs::write(root.join(sub).join(file), text).unwrap();
    }
    (
        root.join("vehicles/paper-2dof.toml"),
        root.join("calibration/paper-2dof-identified.toml"),
    )
}

fn harness_with_vehicle(name: &str, vehicle: &std::path::Path) -> Harness<'static, StationApp> {
    let app = StationApp::new(&GuiArgs {
        trajectory: "c".into(),
        vehicle: Some(vehicle.to_path_buf()),
        flights: Some(flights_dir(name)),
        ..Default::default()
    })
    .expect("the app starts with the scratch vehicle");
    Harness::builder()
        .with_size(egui::vec2(1600.0, 1000.0))
        .with_max_steps(100_000)
        .build_ui_state(|ui, app: &mut StationApp| app.ui(ui), app)
}

/// A calibration record of the app's link, flown by the station layer on the virtual clock
/// (the window's own calibration flies on the wall clock, as any of its flights).
fn calibration_record(app: &StationApp, name: &str) -> PathBuf {
    let rec = flights_dir(name).join("calibration.rec");
    std::fs::create_dir_all(rec.parent().unwrap()).unwrap();
    let gains_source = Source {
        name: app.gains_file.clone(),
        dir: None,
        text: Tuning::to_toml(&app.tuning.edit, &app.vehicle),
    };
    let spec = ident::IdentificationSpec {
        vehicle: app.vehicle.clone(),
        vehicle_source: app.vehicle_source(),
        gains: app.tuning.edit.clone(),
        gains_source,
        site: app.site.clone(),
        choice: app.session.choice.clone(),
        joints: Vec::new(),
        task: ident::excitation(&app.vehicle, app.session.choice.state()),
        record: Some(rec.clone()),
    };
    match ident::fly_identification(spec, |_| {}).expect("the calibration flies") {
        ident::IdentificationEnd::Done(_) => rec,
        ident::IdentificationEnd::Failsafe(why) => panic!("{why}"),
    }
}

fn identify_inputs(app: &StationApp) -> identify::Inputs {
    identify::Inputs {
        vehicle: app.vehicle.clone(),
        vehicle_source: app.vehicle_source(),
        choice: app.session.choice.clone(),
    }
}

/// "Before the first flight" → identify: the result of a calibration's record shows each
/// estimate against the file and the plant's truth; Reject writes nothing; Accept writes the
/// identified file beside the calibration, and from then on flights fly its values (the
/// setup's vehicle and its record's metadata), until the operator unticks them.
#[test]
fn an_identification_is_shown_then_rejected_or_accepted_and_flown() {
    let (vehicle, identified) = scratch_vehicle("identify");
    let mut h = harness_with_vehicle("identify", &vehicle);
    h.run_steps(2);
    assert!(h.state().identified.is_none());
    h.get_by_label_contains("nothing identified on this link yet");
    let rec = calibration_record(h.state(), "identify-rec");

    // Reject: nothing written.
    let inputs = identify_inputs(h.state());
    h.state_mut()
        .identify
        .flight_ended(Some(&rec), None, inputs);
    step_until(&mut h, Duration::from_secs(30), "the identification", |a| {
        a.identify.result.is_some()
    });
    h.run_steps(2);
    h.get_by_label_contains("total mass");
    assert!(h.query_all_by_label_contains("truth").count() >= 3);
    h.get_by_label("Reject").click_accesskit();
    h.run_steps(2);
    h.get_by_label_contains("rejected: nothing written");
    assert!(!identified.exists());
    assert!(h.state().identified.is_none());

    // Accept: written, flown.
    let inputs = identify_inputs(h.state());
    h.state_mut()
        .identify
        .flight_ended(Some(&rec), None, inputs);
    step_until(&mut h, Duration::from_secs(30), "the identification", |a| {
        a.identify.result.is_some()
    });
    h.run_steps(2);
    h.get_by_label("Accept").click_accesskit();
    h.run_steps(2);
    assert!(identified.exists(), "{:?}", h.state().identify.message);
    let app = h.state();
    let used = app
        .identified
        .as_ref()
        .expect("the identified values are flown");
    assert!(used.source.name.contains("paper-2dof-identified.toml"));
    // The plant's truth: the realistic model of seed 1 (1.9 g lighter than the file, the arm
    // 6 cm below the CoM); flown, the identified values are within the targets of it.
    let truth = match &app.session.choice {
        LinkChoice::Sim {
            model,
            seed,
            without,
            ..
        } => ident::sim_truth(&app.vehicle, *model, *seed, *without),
        LinkChoice::Serial { .. } => unreachable!("the window starts on the simulated vehicle"),
    };
    let flown = app.flight_vehicle.total_mass();
    assert!(
        (flown - truth.total_mass).abs() < 0.005 * truth.total_mass,
        "flown {flown} kg, truth {} kg",
        truth.total_mass
    );
    assert!((app.vehicle.total_mass() - truth.total_mass).abs() > 1e-3);
    let a = app.flight_vehicle.arms[0].attachment;
    let a_true = truth.attachments[0];
    assert!(
        (a[0] - a_true[0]).hypot(a[1] - a_true[1]) < 0.005,
        "attachment {a:?} m, truth {a_true:?} m"
    );
    let prepared = app.prepared(true).expect("prepared");
    let setup = &prepared.setup;
    assert_eq!(setup.vehicle, app.flight_vehicle);
    // The plant stays the vehicle as built: only the station's model takes the identified values.
    assert_eq!(prepared.plant, app.vehicle);
    let meta = &setup.record.as_ref().expect("recorded").1;
    assert!(meta
        .identified
        .as_ref()
        .is_some_and(|(name, _)| name.contains("identified")));
    // The preview and the calibration keep the file's values.
    assert_eq!(
        app.prepared_identification()
            .expect("prepared")
            .setup
            .vehicle,
        app.vehicle
    );
    h.get_by_label_contains("wrote ");
    // The idle arming checks pass on the identified values: their stability check's plant is
    // the vehicle as built (the model's offset added once, not onto the identified one).
    step_until(&mut h, ARMING_WAIT, "ready to arm", |a| {
        a.session.verdict.checked_at.is_some() && a.not_ready().is_empty()
    });
    // Unticked: the file's values again, and the file stays.
    h.get_by_label_contains("Fly the identified values of")
        .click_accesskit();
    h.run_steps(2);
    assert!(h.state().identified.is_none());
    assert_eq!(
        h.state().prepared(false).expect("prepared").setup.vehicle,
        h.state().vehicle
    );
    assert!(identified.exists());
}

/// The panel arms the calibration as an ordinary flight of the window, flown from the Fly tab:
/// the excitation on the vehicle file's values. A kill ends it in a failsafe, which identifies
/// nothing and says why.
#[test]
fn the_calibration_arms_from_the_panel_and_a_kill_identifies_nothing() {
    let (vehicle, identified) = scratch_vehicle("calibration");
    let mut h = harness_with_vehicle("calibration", &vehicle);
    step_until(&mut h, ARMING_WAIT, "the link and the gains' bounds", |a| {
        a.session.is_connected() && a.identification_blocker().is_none()
    });
    h.run_steps(2);
    h.get_by_label("Identify: arm the identification flight")
        .click();
    h.run_steps(2);
    let app = h.state();
    assert!(app.session.is_flying(), "{:?}", app.identify.message);
    assert_eq!(app.tab, Tab::Fly);
    let task = app.session.flying_task().expect("the calibration's task");
    assert_eq!(
        task.name,
        ident::excitation(&app.vehicle, app.session.choice.state()).name
    );
    assert!(is_disabled(&h, "Identify: arm the identification flight"));
    h.get_by_label_contains("Calibration armed");
    h.get_by_label_contains("KILL (").click();
    step_until(&mut h, Duration::from_secs(20), "the end", |a| {
        !a.session.is_flying() && a.identify.result.is_some()
    });
    h.run_steps(2);
    h.get_by_label_contains("ended in a failsafe (kill");
    h.get_by_label("Dismiss").click_accesskit();
    h.run_steps(2);
    assert!(h.state().identify.result.is_none());
    assert!(!identified.exists());
}

fn harness_with(name: &str, edit: impl FnOnce(&mut GuiArgs)) -> Harness<'static, StationApp> {
    let mut args = GuiArgs {
        trajectory: "c".into(),
        flights: Some(flights_dir(name)),
        ..Default::default()
    };
    edit(&mut args);
    let app = StationApp::new(&args).expect("the app starts with the shipped assets");
    Harness::builder()
        .with_size(egui::vec2(1600.0, 1000.0))
        .with_max_steps(100_000)
        .build_ui_state(|ui, app: &mut StationApp| app.ui(ui), app)
}

/// The record of the last flight, read as `inspect` reads it.
fn last_record(app: &StationApp) -> pam_station::telemetry::Record {
    let result = app.session.last_flight.as_ref().expect("a finished flight");
    let rrd = result.record.as_ref().expect("the flight was recorded");
    pam_station::station::load_record(&pam_station::station::companion(rrd))
        .expect("the record loads")
}

/// The operator commands a record holds, by name, in order.
fn recorded_commands(rec: &pam_station::telemetry::Record) -> Vec<String> {
    rec.events()
        .into_iter()
        .filter(|e| e.kind == "command")
        .map(|e| e.detail)
        .collect()
}

/// The window closed itself: a Close went out in the last frame.
fn sent_close(h: &Harness<'static, StationApp>) -> bool {
    h.output()
        .viewport_output
        .get(&egui::ViewportId::ROOT)
        .is_some_and(|v| v.commands.contains(&egui::ViewportCommand::Close))
}

/// Typing a gain digit by digit in flight sends nothing until Enter: the loop and the record
/// see only the committed value (issue 25: "20" flew 2.0 for 36 ms before 20.0 arrived).
#[test]
fn a_gain_typed_digit_by_digit_reaches_the_loop_only_when_committed() {
    let mut h = harness("typed-gain");
    shorten(&mut h);
    take_off(&mut h);
    let file = h.state().tuning.file.vtol.k_p0_p[0];
    // A stable value with two digits (the flying default's 1.2x, as the other test sends).
    let target = (file * 1.2).round();
    let digits = format!("{target:.0}");
    assert!(digits.len() >= 2, "{digits}");
    let label = "K^P_p0 x [N/m]";
    h.get_by_label(label).click();
    h.run_steps(3);
    let typed_from = h.state().session.latest.map_or(0, |s| s.tick);
    for (k, d) in digits.chars().enumerate() {
        h.event(egui::Event::Text(d.to_string()));
        h.run_steps(2);
        // Let the loop run a few ticks on whatever it was sent.
        std::thread::sleep(Duration::from_millis(20));
        h.run_steps(1);
        assert!(
            h.state().tuning.sent_at.is_none(),
            "a half-typed gain was sent after digit {k} of {digits}"
        );
        assert!(
            (h.state().tuning.edit.vtol.k_p0_p[0] - file).abs() < 1e-12,
            "the edit took the half-typed text"
        );
    }
    h.key_press(egui::Key::Enter);
    h.run_steps(2);
    assert!(
        h.state().tuning.pending.is_none(),
        "{:?}",
        h.state().tuning.pending
    );
    assert!(h.state().tuning.sent_at.is_some(), "Enter sent the gain");
    assert_eq!(h.state().tuning.edit.vtol.k_p0_p[0], target);
    step_until(
        &mut h,
        Duration::from_secs(2),
        "the gain in the loop",
        |a| {
            a.session
                .latest
                .is_some_and(|s| s.gains.vtol.k_p0_p[0] == target)
        },
    );
    // Every tick since typing began flew the file's value or the committed one.
    let flown: Vec<f64> = h
        .state()
        .session
        .history
        .iter()
        .filter(|s| s.tick >= typed_from)
        .map(|s| s.gains.vtol.k_p0_p[0])
        .collect();
    assert!(
        flown.iter().all(|&k| k == file || k == target),
        "the loop flew another value: {:?}",
        flown.iter().find(|&&k| k != file && k != target)
    );
    // The − button commits a step at once, one event.
    h.get_by_label(&format!("{label} −")).click();
    h.run_steps(2);
    let stepped = h.state().tuning.edit.vtol.k_p0_p[0];
    assert!((stepped - target * (1.0 - tuning::GAIN_STEP)).abs() < 1e-9);
    step_until(&mut h, Duration::from_secs(2), "the stepped gain", |a| {
        a.session
            .latest
            .is_some_and(|s| s.gains.vtol.k_p0_p[0] == stepped)
    });
    h.get_by_label("Land").click();
    h.run_steps(1);
    step_until(&mut h, Duration::from_secs(60), "the end", |a| {
        !a.session.is_flying() && a.session.last_flight.is_some()
    });
    // The record's gain changes: the committed value, then the step; nothing half-typed.
    let rec = last_record(h.state());
    let changes: Vec<String> = rec
        .events()
        .into_iter()
        .filter(|e| e.kind == "gains")
        .map(|e| e.detail)
        .collect();
    let kp_x = |d: &str| -> Option<f64> {
        let rest = d.split("k_p0_p=[").nth(1)?;
        rest.split([',', ']']).next()?.trim().parse().ok()
    };
    let values: Vec<Option<f64>> = changes.iter().map(|d| kp_x(d)).collect();
    assert_eq!(
        values,
        vec![Some(target), Some(stepped)],
        "the record's gain changes: {changes:?}"
    );
}

/// `--exit-after` and `--frame-report` measure; they never fly. Armed by the button, the
/// vehicle stays on the ground: no take-off, task start or landing comes from the window.
#[test]
fn the_measurement_flags_never_command_a_flight() {
    for (name, edit) in [
        (
            "exit-after",
            (|a: &mut GuiArgs| a.exit_after = Some(600.0)) as fn(&mut GuiArgs),
        ),
        ("frame-report", |a: &mut GuiArgs| a.frame_report = true),
    ] {
        let mut h = harness_with(name, edit);
        shorten(&mut h);
        arm_and_wait(&mut h);
        let armed_at = h.state().session.latest.map_or(0, |s| s.tick);
        // Three seconds on the ground, armed, at the window's frame rate.
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            h.step();
            std::thread::sleep(Duration::from_millis(16));
        }
        let s = h.state().session.latest.expect("samples");
        assert!(s.tick > armed_at + 500, "{name}: the loop ran");
        assert_eq!(s.phase, Phase::Armed, "{name}: the window flew by itself");
        h.get_by_label("Disarm").click();
        h.run_steps(1);
        wait_for_the_end(&mut h);
        let rec = last_record(h.state());
        let commands = recorded_commands(&rec);
        assert!(
            commands
                .iter()
                .all(|c| !matches!(c.as_str(), "takeoff" | "start-task" | "land" | "fly")),
            "{name}: the window commanded {commands:?}"
        );
        assert_eq!(
            commands.iter().filter(|c| c.as_str() == "disarm").count(),
            1,
            "{name}: {commands:?}"
        );
    }
}

/// `--demo` flies by itself, and sends each command once: one take-off, one task start.
#[test]
fn the_demo_sends_each_command_once() {
    let mut h = harness_with("demo", |a| a.demo = true);
    shorten(&mut h);
    step_until(&mut h, Duration::from_secs(60), "the demo's task", |a| {
        phase(a) == Some(Phase::Plan(SegmentKind::Task))
    });
    // A second of the task at the window's rate: no command repeats.
    for _ in 0..60 {
        h.step();
        std::thread::sleep(Duration::from_millis(16));
    }
    h.get_by_label_contains("KILL (").click();
    wait_for_the_end(&mut h);
    let commands = recorded_commands(&last_record(h.state()));
    for c in ["takeoff", "start-task"] {
        assert_eq!(
            commands.iter().filter(|x| x.as_str() == c).count(),
            1,
            "{c}: {commands:?}"
        );
    }
}

/// The exit deadline in flight lands the vehicle; the window closes only once the loop has
/// disarmed and the record holds its summary.
#[test]
fn the_exit_deadline_in_flight_lands_and_closes_with_the_record_complete() {
    let mut h = harness_with("deadline", |a| a.exit_after = Some(600.0));
    shorten(&mut h);
    take_off(&mut h);
    h.state_mut().exit_at = Some(Instant::now());
    let until = Instant::now() + Duration::from_secs(90);
    let mut closed = false;
    while !closed {
        assert!(Instant::now() < until, "the window never closed");
        h.step();
        closed = sent_close(&h);
        assert!(
            !closed || !h.state().session.is_flying(),
            "the window closed with a flight running: {:?}",
            phase(h.state())
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let result = h
        .state()
        .session
        .last_flight
        .clone()
        .expect("the flight ended");
    assert_eq!(result.report.end_phase, Phase::Disarmed);
    assert!(
        result.report.failsafe.is_none(),
        "{:?}",
        result.report.failsafe
    );
    let rec = last_record(h.state());
    assert_eq!(
        rec.summary("outcome"),
        Some("disarmed"),
        "{:?}",
        rec.summary
    );
    let commands = recorded_commands(&rec);
    assert_eq!(
        commands.iter().filter(|c| c.as_str() == "land").count(),
        1,
        "{commands:?}"
    );
}

/// Armed from the Design tab, without opening Fly first, every planar gain is bounded by its
/// stable interval: the field's range ends at the interval's end (times the confirmation
/// margin), not at the generic 5x the file's value.
#[test]
fn arming_from_design_bounds_the_gains_by_their_stable_interval() {
    let mut h = harness("bounds");
    shorten(&mut h);
    assert_eq!(h.state().tab, Tab::Design);
    arm_and_wait(&mut h);
    assert_eq!(h.state().tab, Tab::Fly, "arming opens the Fly tab");
    h.run_steps(2);
    let armed = h.state().tuning.edit.clone();
    assert!(h.state().tuning.margins.bounds_ready(&armed));
    let b = h
        .state()
        .tuning
        .margins
        .bound("vtol.k_p0_p[0]")
        .cloned()
        .expect("K^P_p0 x has a stable interval");
    assert!(
        b.min <= armed.vtol.k_p0_p[0] && armed.vtol.k_p0_p[0] <= b.max,
        "{b:?}"
    );
    let node = h.get_by_label("K^P_p0 x [N/m]");
    let hi = node
        .accesskit_node()
        .max_numeric_value()
        .expect("the field's range");
    let expected = (b.max * tuning::PAST_STABLE).max(armed.vtol.k_p0_p[0]);
    assert!(
        (hi - expected).abs() < 1e-9,
        "range to {hi}, interval {b:?}"
    );
    h.get_by_label("Disarm").click();
    h.run_steps(1);
    wait_for_the_end(&mut h);
}

/// The vehicle panel's arm scan runs in-process (no child process) and lists each servo's
/// protocol, model and firmware: the HIL's stock Protocol 1.0 servos (57142 bps, found at the
/// standard 57600 within the UART's tolerance).
#[test]
fn the_vehicle_panel_scans_a_stock_arm() {
    let mut h = harness("arm-scan");
    let v = h.state().vehicle.clone();
    let options = pam_station::hil::HilOptions {
        servos: pam_station::hil::ServoSetup::stock(pam_station::vehicle::ArmProtocol::V1),
        ..pam_station::hil::HilOptions::for_vehicle(&v)
    };
    let hil = pam_station::hil::Hil::start_with(&v, ModelKind::Ideal, 1, options)
        .expect("the HIL starts");
    h.get_by_label("Disconnect").click();
    h.run_steps(2);
    h.get_by_label("Serial ports (hardware or HIL)").click();
    h.run_steps(1);
    h.get_by_label("Arm port path").focus();
    h.get_by_label("Arm port path").type_text(&hil.arm_path);
    h.run_steps(1);
    h.get_by_label("Arm scan: IDs up to")
        .set_value_accesskit(3.0);
    h.run_steps(1);
    assert_eq!(h.state().vehicle_panel.scan_max_id, 3);
    h.get_by_label("Arm scan").click();
    h.run_steps(1);
    h.get_by_label("Confirm: run the arm scan").click();
    h.run_steps(1);
    let until = Instant::now() + Duration::from_secs(60);
    while h.query_by_label_contains("Arm scan finished").is_none() {
        assert!(Instant::now() < until, "the scan never finished");
        h.step();
        std::thread::sleep(Duration::from_millis(20));
    }
    h.run_steps(1);
    let found = &h.state().vehicle_panel.scanned;
    let ids: Vec<u8> = found.iter().map(|s| s.id).collect();
    let expected: Vec<u8> = v
        .link_indices()
        .enumerate()
        .map(|(k, (i, j))| v.arms[i].links[j].actuator.bus_id.unwrap_or(k as u8 + 1))
        .collect();
    assert_eq!(ids, expected, "{found:?}");
    for s in found {
        assert_eq!(s.protocol, pam_station::vehicle::ArmProtocol::V1);
        assert_eq!(s.baud, 57_600);
        assert!(s.model().is_some(), "an MX model: {s:?}");
    }
    h.get_by_label_contains("Arm scan finished: 2 servo(s) found");
    assert!(h.query_all_by_label("Protocol 1.0").count() >= 2);
    drop(hil);
}

/// The HIL without motion capture: its truth side channel's address in the panel, the serial
/// link connects on the stand-in pose; without it the connection is refused, naming the
/// side channel.
#[test]
fn the_hil_connects_on_its_truth_side_channel() {
    let mut h = harness("hil-truth");
    let v = h.state().vehicle.clone();
    let hil = pam_station::hil::Hil::start(&v, ModelKind::Realistic, 1).expect("the HIL starts");
    choose_the_hil(&mut h, &hil);
    h.get_by_label("Connect").click();
    step_until(&mut h, Duration::from_secs(20), "the refusal", |a| {
        a.session.last_error.is_some() && !a.session.is_connected()
    });
    h.run_steps(1);
    let e = h.state().session.last_error.clone().unwrap_or_default();
    assert!(e.contains("--truth") || e.contains("side channel"), "{e}");
    h.get_by_label("HIL truth side channel address").focus();
    h.get_by_label("HIL truth side channel address")
        .type_text(&hil.truth_addr.to_string());
    h.run_steps(1);
    h.get_by_label("Connect").click();
    step_until(&mut h, Duration::from_secs(20), "the link", |a| {
        a.session.is_connected() && !a.session.is_connecting()
    });
    assert!(
        h.state().session.last_error.is_none(),
        "{:?}",
        h.state().session.last_error
    );
    // The board and its streams, live: the IMU reaches its 1 kHz (the 80 % that arming asks).
    step_until(&mut h, Duration::from_secs(10), "the IMU at rate", |a| {
        a.session.idle.link.is_some_and(|c| {
            c.streams[0].requested_hz == 1000.0 && c.streams[0].measured_hz > 800.0
        })
    });
    h.run_steps(2);
    h.get_by_label_contains("Board: mkfl 1.8, arm bus on Dynamixel Protocol 1.0");
    h.get_by_label_contains("IMU: ");
    h.get_by_label_contains("Hz of 1000 Hz requested");
    h.get_by_label_contains("Magnetometer: off");
    h.get_by_label_contains("Dropped: ");
    h.get_by_label("Disconnect").click();
    h.run_steps(2);
    drop(hil);
}

/// Issue 29: the joint calibration and the motor test run in-process from the panel (no child
/// process), their progress as lines: the calibration writes the file beside the vehicle's, and
/// a motor test cancelled after its first rotor stops every motor and says so.
#[test]
fn the_panel_calibrates_the_joints_and_cancels_a_motor_test_in_process() {
    let (vehicle, _) = scratch_vehicle("panel-workflows");
    let cal_file = vehicle
        .parent()
        .and_then(|d| d.parent())
        .expect("the scratch assets")
        .join("calibration/paper-2dof.toml");
    let mut h = harness_with_vehicle("panel-workflows", &vehicle);
    let v = h.state().vehicle.clone();
    let hil = pam_station::hil::Hil::start(&v, ModelKind::Realistic, 1).expect("the HIL starts");
    choose_the_hil(&mut h, &hil);
    let wait_for = |h: &mut Harness<'static, StationApp>, text: &str, secs: u64| {
        let until = Instant::now() + Duration::from_secs(secs);
        while h.query_by_label_contains(text).is_none() {
            assert!(
                Instant::now() < until,
                "never saw {text:?}: {:?}",
                h.state().vehicle_panel.workflow_output
            );
            h.step();
            std::thread::sleep(Duration::from_millis(20));
        }
        h.run_steps(1);
    };

    h.get_by_label("Joint calibration").click_accesskit();
    h.run_steps(1);
    h.get_by_label("Confirm: run the joint calibration")
        .click_accesskit();
    h.run_steps(1);
    wait_for(&mut h, "Joint calibration finished", 30);
    h.get_by_label_contains("calibrating `paper-2dof` with the arm held in its rest pose");
    h.get_by_label_contains("Joint calibration finished: wrote ");
    h.get_by_label_contains("calibration/paper-2dof.toml");
    let zeros: Vec<i32> = std::fs::read_to_string(&cal_file)
        .expect("the calibration file")
        .lines()
        .filter_map(|l| l.strip_prefix("zero_ticks = "))
        .map(|z| z.parse().expect("ticks"))
        .collect();
    // The HIL's servos: zero at 2048 and 2419 ticks (the realistic model's encoder offset).
    assert!(
        zeros.len() == 2 && (zeros[0] - 2048).abs() < 30 && (zeros[1] - 2419).abs() < 30,
        "{zeros:?}"
    );

    h.get_by_label("Motor test").click_accesskit();
    h.run_steps(1);
    h.get_by_label("Confirm: run the motor test")
        .click_accesskit();
    h.run_steps(1);
    wait_for(&mut h, "rotor 1 at", 30);
    h.get_by_label_contains("seen from above: ok (");
    h.get_by_label("Cancel").click_accesskit();
    h.run_steps(1);
    wait_for(&mut h, "Motor test finished", 10);
    h.get_by_label_contains("Motor test finished: cancelled, every motor stopped");
    assert!(
        h.query_by_label_contains("rotor 4 at").is_none(),
        "cancelled before the last rotor"
    );
    drop(hil);
}

/// Sends one mouse-wheel notch of `dy` points (negative: scroll down) at `pos`, with `modifiers`.
fn wheel_at(
    h: &mut Harness<'static, StationApp>,
    pos: egui::Pos2,
    dy: f32,
    modifiers: egui::Modifiers,
) {
    h.hover_at(pos);
    h.run_steps(1);
    h.event(egui::Event::MouseWheel {
        unit: egui::MouseWheelUnit::Point,
        delta: egui::vec2(0.0, dy),
        phase: egui::TouchPhase::Move,
        source: egui::MouseWheelSource::Wheel,
        modifiers,
    });
    h.run_steps(30);
}

/// Issue 30: the wheel over a live plot scrolls the page; the plot's bounds stay where they
/// were (pan is a drag, zoom Ctrl + wheel).
#[test]
fn the_wheel_over_a_live_plot_scrolls_the_page_and_leaves_the_plot() {
    let mut h = harness_sized("wheel-live", egui::vec2(1280.0, 720.0));
    h.get_by_label("Fly").click();
    h.run_steps(3);
    let plot = |h: &Harness<'static, StationApp>| {
        h.state()
            .live
            .bounds
            .iter()
            .find(|b| b.0 == "live-pos")
            .map(|b| (b.1, b.2))
            .expect("the position plot is drawn")
    };
    let (before, rect) = plot(&h);
    assert_eq!(h.state().live.scroll, 0.0);
    wheel_at(&mut h, rect.center(), -120.0, egui::Modifiers::NONE);
    assert!(
        h.state().live.scroll > 20.0,
        "the page scrolled by {}",
        h.state().live.scroll
    );
    assert_eq!(plot(&h).0, before, "the wheel moved the plot's bounds");
}

/// A small record of known values in the flights folder: t = k / 100 s for k = 0..=200, the
/// take-off until 0.5 s then the task, x0 = 2 t [m], theta0 = t [rad], a gain change at 1 s.
fn known_record(dir: &std::path::Path, name: &str, mode: &str) -> PathBuf {
    std::fs::create_dir_all(dir).expect("the folder");
    let mut text = format!(
        "{}\n# trajectory: b\n# feedforward: {mode}\n# link: sim\n# model: ideal\n",
        pam_station::telemetry::record::FORMAT_LINE
    );
    text.push_str("# event: gains 100 1.0 k_p0_p=[1.0,1.0,1.0]\ntick,t,phase,x0,theta0\n");
    for k in 0..=200 {
        let t = k as f64 / 100.0;
        let phase = if t < 0.5 { "takeoff" } else { "task" };
        text.push_str(&format!("{k},{t:?},{phase},{:?},{t:?}\n", 2.0 * t));
    }
    let path = dir.join(name);
    std::fs::write(&path, text).expect("the record written");
    path
}

fn open_records(h: &mut Harness<'static, StationApp>, paths: &[&std::path::Path]) {
    h.get_by_label("Inspect").click();
    h.run_steps(2);
    for p in paths {
        h.state_mut().inspector.open(p);
    }
    let n = paths.len();
    step_until(h, Duration::from_secs(10), "the records read", |a| {
        a.inspector.pending.is_empty() && a.inspector.loaded.len() == n
    });
    h.run_steps(3);
}

/// A 1280×720 window inspecting one known record (`known_record`, static mode).
fn inspecting_a_known_record(name: &str) -> Harness<'static, StationApp> {
    let mut h = harness_sized(name, egui::vec2(1280.0, 720.0));
    let dir = h.state().flights_dir.join("known");
    let rec = known_record(&dir, "known.rec", "static");
    open_records(&mut h, &[&rec]);
    h
}

/// Issue 30: the cursors read every plotted value at their instant (aligned at the task's
/// start), and Δt and Δvalue between them; a click on a plot places cursor A there. The
/// record's phases are bands and its gain change a mark.
#[test]
fn two_cursors_read_a_known_record_and_their_differences() {
    let mut h = inspecting_a_known_record("cursors");
    let l = &h.state().inspector.loaded[0];
    assert_eq!(l.task_start, Some(0.5));
    let phases: Vec<(f64, f64, &str)> = l
        .phases
        .iter()
        .map(|b| (b.from, b.to, b.name.as_str()))
        .collect();
    assert_eq!(phases, [(0.0, 0.5, "takeoff"), (0.5, 2.0, "task")]);

    // A click at the plot's middle places A at the time under the pointer.
    let (_, bounds, rect) = h.state().inspector.composer.states[0].drawn[0].clone();
    h.hover_at(rect.center());
    h.run_steps(1);
    h.event(egui::Event::PointerButton {
        pos: rect.center(),
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: egui::Modifiers::NONE,
    });
    h.event(egui::Event::PointerButton {
        pos: rect.center(),
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: egui::Modifiers::NONE,
    });
    h.run_steps(2);
    let a = h.state().inspector.cursors[0].expect("the click placed A");
    let mid = 0.5 * (bounds.min()[0] + bounds.max()[0]);
    assert!(
        (a - mid).abs() < 0.02 * bounds.width(),
        "A at {a}, middle {mid}"
    );

    // Typed times read exact values: t − 0.5 = 0.25 s is t = 0.75 s, x0 = 1.5 m.
    h.state_mut().inspector.cursors = [Some(0.25), Some(0.75)];
    h.run_steps(2);
    h.get_by_label("Δt = 0.5000 s");
    h.get_by_label("1.500 m");
    h.get_by_label("2.500 m");
    h.get_by_label("1.000 m");
    assert_eq!(
        h.query_all_by_label("x0 [m]").count(),
        3,
        "the browser's row, the legend and the readout's row"
    );
    // Add the pitch: a second unit, a second plot; the cursors read it in degrees.
    h.state_mut().inspector.composer.views[0].add("theta0");
    h.run_steps(2);
    assert_eq!(h.state().inspector.composer.states[0].drawn.len(), 2);
    h.get_by_label(&format!("{:.2} deg", 0.75f64.to_degrees()));
}

/// Issue 30: `export.csv` typed with two records open is one file, not a folder, its header
/// in units and each row naming its record; the file dialog saves a name typed without its
/// extension as a `.csv`. The comparison says each record's model, the legends its own mode.
#[test]
fn export_csv_typed_or_chosen_is_a_file_with_units_in_its_header() {
    let mut h = harness_sized("export", egui::vec2(1280.0, 720.0));
    let dir = h.state().flights_dir.join("known");
    let a = known_record(&dir, "a.rec", "static");
    let b = known_record(&dir, "b.rec", "dynamic");
    open_records(&mut h, &[&a, &b]);
    let out = dir.join("export.csv");
    h.state_mut().inspector.csv_out = out.display().to_string();
    h.get_by_label("Export CSV").scroll_to_me();
    h.run_steps(3);
    h.get_by_label("Export CSV").click();
    h.run_steps(2);
    assert!(out.is_file(), "{:?}", h.state().inspector.csv_message);
    let csv = std::fs::read_to_string(&out).expect("the CSV");
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "record,tick [-],t [s],phase,x0 [m],theta0 [rad]");
    assert_eq!(lines.len(), 1 + 2 * 201, "one header, every row of both");
    assert_eq!(lines[1], "a.rec,0,0.0,takeoff,0.0,0.0");
    assert!(lines[202].starts_with("b.rec,0,"), "{}", lines[202]);

    h.get_by_label("CSV file…").scroll_to_me();
    h.run_steps(3);
    h.get_by_label("CSV file…").click();
    h.run_steps(4);
    assert!(h.state().inspector.dialog.is_some());
    h.get_by_label("export.csv");
    h.state_mut()
        .inspector
        .dialog
        .as_mut()
        .expect("the dialog")
        .1
        .name = "chosen".into();
    h.get_by_label("Save file").click();
    h.run_steps(3);
    assert!(h.state().inspector.dialog.is_none());
    let chosen = dir.join("chosen.csv");
    assert!(chosen.is_file(), "{:?}", h.state().inspector.csv_message);

    assert!(h.query_all_by_label("model").count() >= 1);
    assert!(
        h.query_all_by_label("ideal").count() >= 2,
        "each row's model"
    );
    h.get_by_label_contains("a.rec (static)");
    h.get_by_label_contains("b.rec (dynamic)");
}

/// Issue 30: a signal ticked in the inspector's browser appears in a plot; a signal of a
/// second unit stacks a second plot, its time axis the first's; a new tab starts empty.
#[test]
fn a_signal_from_the_browser_is_plotted_and_a_second_unit_stacks_a_plot() {
    let mut h = inspecting_a_known_record("browser");
    assert_eq!(h.state().inspector.composer.states[0].drawn.len(), 1);
    h.get_by_label("theta0 [deg]").click();
    h.run_steps(3);
    let c = &h.state().inspector.composer;
    assert_eq!(c.views[0].axes.len(), 2, "{:?}", c.views[0]);
    assert_eq!(c.views[0].axes[1].columns, ["theta0"]);
    let drawn = &c.states[0].drawn;
    assert_eq!(drawn.len(), 2, "two plots, one unit each");
    assert_eq!(
        (drawn[0].1.min()[0], drawn[0].1.max()[0]),
        (drawn[1].1.min()[0], drawn[1].1.max()[0]),
        "one time axis"
    );
    assert!(drawn[1].2.top() > drawn[0].2.bottom(), "stacked under it");
    h.get_by_label("New plot").click();
    h.run_steps(3);
    assert_eq!(h.state().inspector.composer.views.len(), 2);
    h.get_by_label_contains("No signal on this plot");
}

/// Issue 30: the live plots compose too: a new tab, the vehicle's every signal in the
/// browser, a signal ticked there is plotted, and the standard plots are a tab away.
#[test]
fn the_live_plots_take_any_signal_from_the_browser() {
    let mut h = harness_sized("live-browser", egui::vec2(1280.0, 720.0));
    h.get_by_label("Fly").click();
    h.run_steps(2);
    // Folded, the side view leaves the plots the height of the window.
    h.get_by_label("Click to fly: the side view and its targets")
        .click();
    h.run_steps(2);
    h.get_by_label("New plot").click();
    h.run_steps(3);
    assert!(!h.state().live.standard);
    assert!(h.state().live.columns.len() > 60, "every recorded signal");
    h.get_by_label("x0 [m]").click();
    h.run_steps(2);
    h.get_by_label("theta0 [deg]").click();
    h.run_steps(3);
    let lp = &h.state().live;
    assert_eq!(lp.composer.views[0].axes.len(), 2);
    assert_eq!(lp.composer.states[0].drawn.len(), 2);
    h.get_by_label("Standard").click();
    h.run_steps(2);
    assert!(h.state().live.standard);
    assert!(h.state().live.bounds.iter().any(|b| b.0 == "live-rotors"));
}

/// A click at world `(x, z)` [m] in the Fly tab's side view, with `modifiers`.
fn click_side_view(h: &mut Harness<'static, StationApp>, at: [f64; 2], modifiers: egui::Modifiers) {
    let view = h.state().goto.view.expect("the side view is drawn");
    let pos = view.to_screen(at);
    h.hover_at(pos);
    h.event(egui::Event::ModifiersChanged(modifiers));
    h.run_steps(1);
    for pressed in [true, false] {
        h.event(egui::Event::PointerButton {
            pos,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers,
        });
    }
    h.run_steps(1);
    h.event(egui::Event::ModifiersChanged(egui::Modifiers::NONE));
    h.run_steps(1);
}

/// A window at 1280×720 connected to the ideal simulated vehicle, on the Fly tab. The ideal
/// vehicle is its model: the true end effector goes where the station plans.
fn ideal_fly_tab(name: &str) -> Harness<'static, StationApp> {
    let mut h = harness_sized(name, egui::vec2(1280.0, 720.0));
    h.get_by_label("Disconnect").click();
    h.run_steps(2);
    h.get_by_label("ideal").click();
    h.run_steps(2);
    h.get_by_label("Connect").click();
    h.run_steps(2);
    assert_eq!(h.state().vehicle_panel.model, ModelKind::Ideal);
    assert!(h.state().session.is_connected());
    h.get_by_label("Fly").click();
    h.run_steps(3);
    h
}

/// Issue 30, click to fly, as an operator at 1280×720: a click in the side view places an
/// end-effector target, planned at once (duration and binding limit on screen); a target
/// under the ground is refused at the click, naming the split and the ground; a Shift-click
/// is a base target, removable. Arm flies the queue: Take off, Go, and the marker reads
/// "reached", the end effector (truth) within 2 cm of the target; Land lands.
#[test]
fn a_clicked_target_is_planned_flown_and_reached() {
    let mut h = ideal_fly_tab("click-to-fly");
    let target = [0.3, -0.7];
    click_side_view(&mut h, target, egui::Modifiers::NONE);
    let gp = &h.state().goto;
    assert_eq!(gp.queue.len(), 1, "refusal: {:?}", gp.refusal);
    let plan = gp.plan.as_ref().expect("the click is planned");
    let t = &plan.transfers[0];
    // The view's pixel rounds the target by at most a pixel: a few millimetres.
    let placed = gp.queue[0].target.point();
    assert!((placed[0] - target[0]).hypot(placed[1] - target[1]) < 0.01);
    assert!(t.duration > 0.2 && t.duration < 5.0, "{} s", t.duration);
    h.get_by_label_contains("1. end-effector target (");
    h.get_by_label_contains(&format!("{:.3} s, bound by ", t.duration));

    // Under the ground: refused, the queue unchanged.
    click_side_view(&mut h, [0.7, 0.04], egui::Modifiers::NONE);
    let gp = &h.state().goto;
    assert_eq!(gp.queue.len(), 1);
    let why = gp.refusal.clone().expect("the click is refused");
    assert!(
        why.starts_with("refused at the click")
            && why.contains("split `both`")
            && why.contains("ground"),
        "{why}"
    );
    h.get_by_label_contains("refused at the click");

    // A Shift-click is a base target; its remove button takes it out again.
    click_side_view(&mut h, [0.2, -1.1], egui::Modifiers::SHIFT);
    assert_eq!(h.state().goto.queue.len(), 2);
    assert!(matches!(
        h.state().goto.queue[1].target,
        pam_station::flatness::transfer::Target::Base(_)
    ));
    h.get_all_by_label("remove")
        .nth(1)
        .expect("two remove buttons")
        .click();
    h.run_steps(2);
    assert_eq!(h.state().goto.queue.len(), 1);
    assert!(h.state().goto.plan.is_some());

    h.get_by_label("Arm flies the targets (Take off, then Go)")
        .click();
    h.run_steps(2);
    assert!(h.state().goto.fly_queue);
    take_off(&mut h);
    step_until(&mut h, Duration::from_secs(30), "the hold before Go", |a| {
        flight_panel::holding_before_task(&a.session)
    });
    h.get_by_label("Go").click();
    step_until(&mut h, Duration::from_secs(20), "the target reached", |a| {
        a.goto.flying.is_some_and(|f| f.reached)
    });
    h.run_steps(2);
    h.get_by_label_contains(") m reached by the true end effector: within 2 cm");
    let a = h.state().goto.flying.expect("followed");
    let s = h.state().session.latest.expect("a sample");
    let truth = (s.true_ee[0][0] - a.target[0]).hypot(s.true_ee[0][1] - a.target[1]);
    assert!(
        a.distance < 0.02 && truth < 0.02,
        "estimate {} m, truth {truth} m",
        a.distance
    );
    // A manual flight holds the last pose until Land; the marker stays reached.
    h.get_by_label("Land").click();
    h.run_steps(1);
    step_until(&mut h, Duration::from_secs(60), "the end", |a| {
        !a.session.is_flying() && a.session.last_flight.is_some()
    });
    assert!(h.state().goto.flying.is_some_and(|a| a.reached));
}

/// Issue 30: Esc during a transfer is the Hold (the Fly bar's Stop reads Hold in a goto). The
/// loop brakes along a C⁴ and holds until Land, which returns to the target, folds and lands.
#[test]
fn esc_in_a_transfer_holds_short_of_the_target_until_land() {
    let mut h = ideal_fly_tab("hold");
    click_side_view(&mut h, [0.6, -1.2], egui::Modifiers::SHIFT);
    assert_eq!(
        h.state().goto.queue.len(),
        1,
        "{:?}",
        h.state().goto.refusal
    );
    h.get_by_label("Arm flies the targets (Take off, then Go)")
        .click();
    h.run_steps(2);
    take_off(&mut h);
    step_until(&mut h, Duration::from_secs(30), "the hold before Go", |a| {
        flight_panel::holding_before_task(&a.session)
    });
    h.get_by_label("Go").click();
    step_until(&mut h, Duration::from_secs(10), "the transfer", |a| {
        a.session
            .latest
            .is_some_and(|s| s.phase == Phase::Plan(SegmentKind::Transfer))
    });
    h.key_press(egui::Key::Escape);
    step_until(&mut h, Duration::from_secs(5), "the hold", |a| {
        a.session.latest.is_some_and(|s| s.phase == Phase::Stopping)
    });
    // Braked and held: 2 s later the loop still holds (a transfer flown to its end would be in
    // the plan's hover), the vehicle at its reference. Where it stops depends on when the key
    // came; `tests/it/station.rs` measures the brake on the virtual clock.
    let x_stop = h
        .state()
        .session
        .latest
        .map(|s| s.p0_d[0])
        .unwrap_or(f64::NAN);
    let since = Instant::now();
    step_until(&mut h, Duration::from_secs(20), "2 s of hold", |_| {
        since.elapsed() > Duration::from_secs(2)
    });
    let s = h.state().session.latest.expect("a sample");
    assert_eq!(s.phase, Phase::Stopping, "the hold ended by itself");
    assert!(
        (x_stop..=0.6 + 1e-9).contains(&s.p0_d[0]) && (s.p0[0] - s.p0_d[0]).abs() < 0.01,
        "x0 {} m, its reference {} m, braked from {x_stop} m",
        s.p0[0],
        s.p0_d[0]
    );
    h.get_by_label("Hold");
    h.get_by_label("Land").click();
    step_until(&mut h, Duration::from_secs(60), "the end", |a| {
        !a.session.is_flying() && a.session.last_flight.is_some()
    });
}
