//! The one way to fly: [`start`] (reached through [`super::PreparedFlight::start`]) checks
//! the vehicle, starts the telemetry thread and the real-time loop and returns a
//! [`RunningFlight`]; [`RunningFlight::try_finish`] (a window, every frame) or
//! [`RunningFlight::finish`] (the command line) gives its outcome.
//!
//! Nothing in a running flight's handle blocks: commands and the kill switch reach the loop
//! without waiting ([`LoopControl`]), and the threads are joined by a supervisor thread of its
//! own, which completes the record (its summary line) and then hands the outcome over. A
//! stalled live viewer can delay the outcome by at most the telemetry thread's bounded
//! shutdown; it can never freeze the caller.

use super::{FlightSetup, PreparedFlight, RecordMeta, StationError};
use crate::flight::runner::{Clock, LoopControl, LoopHandle, RunReport, RunSpec};
use crate::flight::{Flight, OperatorCommand, Sample};
use crate::link::{FaultKind, Plant};
use crate::telemetry::{LiveCounters, RecordWriter, RerunSink, Sinks, TelemetryStats};
use crossbeam_channel::{Receiver, Sender, TryRecvError};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The queue from the loop to the telemetry thread: ten seconds at 500 Hz, so the record path
/// loses nothing in practice.
const TELEMETRY_QUEUE: usize = 5000;

/// The queue from the telemetry thread to a window's live plots: 2 s at 500 Hz.
const LIVE_SAMPLES_QUEUE: usize = 1000;

/// How a flight runs.
#[derive(Debug, Clone)]
pub struct StartOptions {
    pub clock: Clock,
    /// Stop after this long whatever happens [s]; `None`: the plan's duration + 30 s.
    pub max_time: Option<f64>,
    /// Faults to inject, at seconds since the start.
    pub faults: Vec<(f64, FaultKind)>,
    /// Fly the whole plan at once (the command line). Otherwise the loop arms and waits for
    /// the operator's Take off.
    pub autostart: bool,
    /// How long the arming checks wait for the vehicle's first readings.
    pub readiness_wait: Duration,
    /// Keep a lossy copy of every sample for a window's live plots ([`RunningFlight::samples`]).
    pub live_samples: bool,
    /// Refuse to arm when the gains leave a closed-loop mode unstable in hover on this model
    /// and state path (`fly` and the window set it; `compare` flies the published gains as the
    /// paper did, and leaves it off).
    pub stability_check: Option<(crate::sim::ModelKind, crate::link::StatePath)>,
    /// A replay's operator commands, each at the tick it took effect in the record
    /// ([`super::replay`]); the loop then starts nothing itself.
    pub schedule: Vec<(u64, crate::flight::OperatorCommand)>,
    /// Nobody reads the samples (`compare`, `sweep`): unless a record, a viewer or live plots
    /// need them, no telemetry thread is started and the loop's sends fail at once, neither
    /// sent nor dropped. The report is the loop's own, the same either way. Two headless
    /// flights at once then share two cores with nothing else (`docs/performance.md`).
    pub headless: bool,
    /// Correct the thrust feed-forward with the online thrust estimate
    /// (`FlightConfig::thrust_estimator`; `--thrust-estimator`), default
    /// [`crate::flight::THRUST_ESTIMATOR_DEFAULT`]. The record says which (`thrust_estimator`).
    pub thrust_estimator: bool,
    /// Which lags the commands lead (`FlightConfig::lag_compensation`; `--lag-compensation`),
    /// default none: a caller that knows its link sets the link's
    /// ([`super::LinkChoice::lag_compensation`]). The record says which (`lag_compensation`).
    pub lag_compensation: crate::flight::LagCompensation,
    /// The vehicle as built, for the stability check's plant, when the station's model of it
    /// differs (identified values, `pam-station identify`): the analysis adds the realistic
    /// model's offset to the plant's own attachment. `None`: the setup's vehicle.
    pub plant_vehicle: Option<crate::vehicle::Vehicle>,
}

impl Default for StartOptions {
    /// The command line's flight: the virtual clock, the whole plan at once, 3 s for the first
    /// readings.
    fn default() -> Self {
        Self {
            clock: Clock::Virtual,
            max_time: None,
            faults: Vec::new(),
            autostart: true,
            readiness_wait: Duration::from_secs(3),
            live_samples: false,
            stability_check: None,
            schedule: Vec::new(),
            headless: false,
            thrust_estimator: crate::flight::THRUST_ESTIMATOR_DEFAULT,
            lag_compensation: crate::flight::LagCompensation::NONE,
            plant_vehicle: None,
        }
    }
}

/// A flight that could not start, with the link when it was not yet handed to the loop.
pub struct StartFailed<P> {
    pub error: StationError,
    pub link: Option<P>,
}

impl<P> std::fmt::Debug for StartFailed<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "StartFailed({:?})", self.error)
    }
}

/// A finished flight.
#[derive(Debug, Clone)]
pub struct FlightOutcome {
    /// What the loop reports: the fields of `fly --json`.
    pub report: RunReport,
    /// What the telemetry thread did.
    pub stats: TelemetryStats,
    /// The record, complete with its summary line.
    pub record: Option<PathBuf>,
    /// The record could not be completed: why.
    pub record_error: Option<String>,
}

impl FlightOutcome {
    /// How the flight ended: "ended in failsafe: kill at t = 23.86 s", "ended disarmed on the
    /// ground", …
    pub fn outcome(&self) -> String {
        let r = &self.report;
        super::report::outcome_text(
            r.end_phase.as_str(),
            r.failsafe.map(|f| (f.reason.as_str(), f.t)),
        )
    }

    /// What the operator must acknowledge before arming again: a failsafe (a kill is one) or a
    /// crash; `None` for a flight that ended as planned.
    /// A divergence alarm counts too: the gains it flew may be unstable.
    pub fn alarm(&self) -> Option<String> {
        let crashed = self.report.events.iter().any(|e| e.starts_with("Crash"));
        let ended = match (self.report.failsafe, crashed) {
            (Some(_), true) => Some(format!("{}; the vehicle crashed", self.outcome())),
            (Some(_), false) => Some(self.outcome()),
            (None, true) => Some(format!(
                "{}, but the vehicle crashed (a rotor struck the ground)",
                self.outcome()
            )),
            (None, false) => None,
        };
        let alarms = &self.report.alarms;
        let Some(last) = alarms.last() else {
            return ended;
        };
        let n = match alarms.len() {
            1 => "a divergence alarm".to_string(),
            n => format!("{n} divergence alarms, the last"),
        };
        Some(format!(
            "{}, after {n} at t = {:.2} s: {}",
            ended.unwrap_or_else(|| self.outcome()),
            last.t,
            last.detail()
        ))
    }
}

type Outcome = Result<FlightOutcome, StationError>;

/// A running flight. Every method returns at once.
pub struct RunningFlight {
    control: LoopControl,
    outcome: Receiver<Outcome>,
    samples: Option<Receiver<Sample>>,
    attach: Sender<RerunSink>,
    counters: Arc<LiveCounters>,
    setup: FlightSetup,
    started: Instant,
    loop_done: Arc<std::sync::atomic::AtomicBool>,
}

/// Checks the vehicle, starts the telemetry thread (with the record and viewers the flight
/// asks for) and the real-time loop, and arms. The arming checks refuse with "not ready
/// because …". Reached through [`super::PreparedFlight::start`].
pub(super) fn start<P: Plant + 'static>(
    prepared: PreparedFlight,
    mut link: P,
) -> Result<RunningFlight, StartFailed<P>> {
    macro_rules! fail {
        ($e:expr) => {
            return Err(StartFailed {
                error: $e,
                link: Some(link),
            })
        };
    }
    let ready = match super::readiness(
        &prepared.setup,
        prepared.mode,
        &mut link,
        prepared.options.readiness_wait,
    ) {
        Ok(r) => r,
        Err(e) => fail!(e),
    };
    let not_ready = prepared.refusals(ready.not_ready.clone());
    if !not_ready.is_empty() {
        fail!(StationError::BadInput(format!(
            "not ready because {} ({})",
            not_ready.join("; "),
            prepared.inputs
        )));
    }
    let PreparedFlight { setup, options, .. } = prepared;
    // A tk3 board's start step: every motor spinning and the streams at rate, or not a flight
    // (every motor is sent `x`).
    if let Err(e) = link.start_motors() {
        fail!(StationError::Runtime(format!(
            "the motors did not start: {e}"
        )));
    }
    let max_time = options
        .max_time
        .unwrap_or_else(|| ready.plan.duration() + 30.0);
    let config = crate::flight::FlightConfig {
        thrust_estimator: options.thrust_estimator,
        lag_compensation: options.lag_compensation,
        ..ready.config
    };
    let flight = match Flight::new(
        setup.vehicle.clone(),
        setup.gains.clone(),
        ready.plan,
        config,
    ) {
        Ok(f) => f,
        Err(e) => fail!(StationError::BadInput(format!(
            "--vtol-rate/--arm-rate: {e}"
        ))),
    };
    let mut sinks = match record_sinks(&setup, options.thrust_estimator, options.lag_compensation) {
        Ok(s) => s,
        Err(e) => fail!(e),
    };
    let samples = options.live_samples.then(|| {
        let (tx, rx) = crossbeam_channel::bounded(LIVE_SAMPLES_QUEUE);
        sinks.gui = Some(tx);
        rx
    });
    let (attach_tx, attach_rx) = crossbeam_channel::bounded(2);
    let counters = Arc::new(LiveCounters::default());
    sinks.attach = Some(attach_rx);
    sinks.counters = Some(counters.clone());
    // The virtual clock waits for the telemetry thread, which may then wait for the `.rrd`: both
    // files keep every tick. The wall clock never waits: a `.rrd` that falls behind drops there.
    sinks.rerun_lossless = options.clock == Clock::Virtual;
    let unread = options.headless
        && sinks.record.is_none()
        && sinks.rerun.is_none()
        && sinks.live.is_none()
        && sinks.gui.is_none();
    let (tel_tx, tel_rx) = crossbeam_channel::bounded(if unread { 1 } else { TELEMETRY_QUEUE });
    let drain = if unread {
        // Dropping the receiver disconnects the loop's sends: nothing is queued or copied.
        drop(tel_rx);
        None
    } else {
        match crate::telemetry::spawn(tel_rx, sinks) {
            Ok(d) => Some(d),
            Err(e) => fail!(StationError::Runtime(format!(
                "cannot start the telemetry thread: {e}"
            ))),
        }
    };
    let replaying = !options.schedule.is_empty();
    let spec = RunSpec {
        clock: options.clock,
        max_time,
        faults: options.faults,
        autostart: options.autostart,
        schedule: options.schedule,
        unread,
    };
    let started = Instant::now();
    let handle = LoopHandle::start(flight, link, spec, tel_tx).map_err(|e| StartFailed {
        error: StationError::Runtime(format!("cannot start the real-time thread: {e}")),
        link: None,
    })?;
    let Some((control, join)) = handle.into_parts() else {
        return Err(StartFailed {
            error: StationError::Runtime("the real-time thread has no handle".into()),
            link: None,
        });
    };
    if !options.autostart && !replaying {
        control.send(OperatorCommand::Arm);
    }
    let (out_tx, out_rx) = crossbeam_channel::bounded(1);
    let loop_done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let record = setup.record.as_ref().map(|(p, _)| p.clone());
    let done = loop_done.clone();
    // The supervisor: joins the loop, then the telemetry thread, completes the record and
    // hands the outcome over. Whoever holds the flight only polls for it.
    let supervisor = std::thread::Builder::new()
        .name("pam-flight".into())
        .spawn(move || {
            let report = join.join().ok();
            done.store(true, std::sync::atomic::Ordering::Relaxed);
            let joined = match drain {
                Some(d) => d.join(),
                None => Ok((TelemetryStats::default(), None)),
            };
            let outcome = match (report, joined) {
                (Some(report), Ok((stats, writer))) => {
                    let record_error = writer
                        .and_then(|w| finish_record(w, &report, &stats).err())
                        .map(|e| e.to_string());
                    Ok(FlightOutcome {
                        report,
                        stats,
                        record,
                        record_error,
                    })
                }
                (None, _) => Err(StationError::Runtime(
                    "the real-time thread panicked; the motors were cut".into(),
                )),
                (_, Err(_)) => Err(StationError::Runtime(
                    "the telemetry thread panicked".into(),
                )),
            };
            let _ = out_tx.send(outcome);
        });
    if let Err(e) = supervisor {
        // The loop runs on: without a supervisor nobody joins it, but it still lands when the
        // control is dropped. Say so rather than fly unwatched.
        drop(control);
        return Err(StartFailed {
            error: StationError::Runtime(format!("cannot start the flight's supervisor: {e}")),
            link: None,
        });
    }
    Ok(RunningFlight {
        control,
        outcome: out_rx,
        samples,
        attach: attach_tx,
        counters,
        setup,
        started,
        loop_done,
    })
}

impl RunningFlight {
    /// Sends an operator command; false when the loop has ended or its queue is full.
    pub fn send(&self, cmd: OperatorCommand) -> bool {
        self.control.send(cmd)
    }

    /// Cuts the motors at the loop's next tick. Never waits, whatever the queue holds.
    pub fn kill(&self) {
        self.control.kill();
        // Also through the queue, so the loop's command log shows it where the queue has room.
        let _ = self.control.send(OperatorCommand::Kill);
    }

    /// The live samples (with [`StartOptions::live_samples`]).
    pub fn samples(&self) -> Option<&Receiver<Sample>> {
        self.samples.as_ref()
    }

    /// The flight as set up.
    pub fn setup(&self) -> &FlightSetup {
        &self.setup
    }

    /// When the loop was started (its tick k is due k periods later, at the earliest).
    pub fn started(&self) -> Instant {
        self.started
    }

    /// Where the flight is being recorded.
    pub fn record_path(&self) -> Option<&Path> {
        self.setup.record.as_ref().map(|(p, _)| p.as_path())
    }

    /// The telemetry thread's counters so far.
    pub fn telemetry(&self) -> TelemetryStats {
        self.counters.snapshot()
    }

    /// True once the real-time loop has ended (the record may still be completing).
    pub fn loop_finished(&self) -> bool {
        self.loop_done.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Connects a live Rerun viewer to the running flight; never waits for it.
    pub fn attach_viewer(&self, url: &str) -> Result<(), StationError> {
        let sink = live_sink(&self.setup, url)?;
        self.attach
            .try_send(sink)
            .map_err(|_| StationError::Runtime("the telemetry thread is still attaching the previous viewer; press the button once more".into()))
    }

    /// The outcome once the flight has ended and its record is complete; `None` while it runs.
    /// Returns at once. After it has returned `Some`, it returns an error.
    pub fn try_finish(&mut self) -> Option<Outcome> {
        match self.outcome.try_recv() {
            Ok(o) => Some(o),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => Some(Err(StationError::Runtime(
                "the flight's supervisor ended without an outcome".into(),
            ))),
        }
    }

    /// For a front-end that is closing: tells the loop its operator is gone (it lands and
    /// disarms) and waits up to `wait` for the flight to end and its record to complete. This
    /// one blocks, up to `wait`.
    pub fn land_and_wait(self, wait: Duration) -> Option<Outcome> {
        let RunningFlight {
            control, outcome, ..
        } = self;
        let _ = control.send(OperatorCommand::Land);
        drop(control);
        outcome.recv_timeout(wait).ok()
    }

    /// Waits for the flight to end and its record to complete (the command line).
    pub fn finish(self) -> Outcome {
        let outcome = self.outcome.recv().map_err(|_| {
            StationError::Runtime("the flight's supervisor ended without an outcome".into())
        })??;
        if let Some(e) = &outcome.record_error {
            return Err(StationError::Runtime(e.clone()));
        }
        Ok(outcome)
    }
}

/// The record, Rerun and live-viewer sinks `setup` asks for.
pub fn record_sinks(
    setup: &FlightSetup,
    thrust_estimator: bool,
    lag_compensation: crate::flight::LagCompensation,
) -> Result<Sinks, StationError> {
    let v = &setup.vehicle;
    let (writer, rerun) = match &setup.record {
        Some((path, meta)) => {
            let mut pairs = meta.pairs();
            // What the loop flies with, from the flight's own options (a replay reads it back).
            pairs.push((
                super::setup::key::THRUST_ESTIMATOR,
                super::setup::on_off(thrust_estimator).to_string(),
            ));
            pairs.push((
                super::setup::key::LAG_COMPENSATION,
                lag_compensation.to_string(),
            ));
            let pairs: Vec<(&str, &str)> = pairs.iter().map(|(k, v)| (*k, v.as_str())).collect();
            // A `.rrd` path gets the Rerun recording, with the text record beside it.
            let rec_path = super::text_record_path(path);
            let writer = RecordWriter::create(&rec_path, v, &pairs).map_err(|e| {
                StationError::BadInput(format!(
                    "--record {}: cannot create: {e}",
                    rec_path.display()
                ))
            })?;
            // A goto's transfers follow each other: each starts where the last ends.
            let mut start = 0.0;
            let targets = setup
                .goto
                .iter()
                .flatten()
                .map(|t| {
                    let at = start;
                    start += t.duration;
                    (at, super::goto::describe(t))
                })
                .collect();
            let writer = writer.with_targets(targets);
            let rerun = if super::is_rrd(path) {
                Some(RerunSink::to_file(path, v, &pairs).map_err(|e| {
                    StationError::BadInput(format!("--record {}: {e}", path.display()))
                })?)
            } else {
                None
            };
            (Some(writer), rerun)
        }
        None => (None, None),
    };
    let live = match setup.viewer.as_deref() {
        Some("spawn") => {
            let url = crate::telemetry::spawn_viewer()
                .map_err(|e| StationError::Runtime(format!("--viewer spawn: {e}")))?;
            Some(live_sink(setup, url)?)
        }
        Some(url) => Some(live_sink(setup, url)?),
        None => None,
    };
    Ok(Sinks {
        record: writer,
        rerun,
        live,
        ..Default::default()
    })
}

/// A live-viewer sink for `setup`'s flight, connected to the viewer at `url`.
pub fn live_sink(setup: &FlightSetup, url: &str) -> Result<RerunSink, StationError> {
    let pairs = setup
        .record
        .as_ref()
        .map(|(_, m)| RecordMeta::pairs(m))
        .unwrap_or_default();
    let pairs: Vec<(&str, &str)> = pairs.iter().map(|(k, v)| (*k, v.as_str())).collect();
    RerunSink::to_viewer(url, &setup.vehicle, &pairs)
        .map_err(|e| StationError::BadInput(format!("--viewer {url}: {e}")))
}

/// Writes the record's summary line: the loop's and the telemetry thread's counts.
pub fn finish_record(
    writer: RecordWriter,
    report: &RunReport,
    stats: &TelemetryStats,
) -> Result<(), StationError> {
    let summary = [
        ("ticks", report.ticks.to_string()),
        ("overruns", report.overruns.to_string()),
        (
            "allocations",
            report.allocations.map_or("null".into(), |a| a.to_string()),
        ),
        ("telemetry_sent", report.telemetry_sent.to_string()),
        ("telemetry_dropped", report.telemetry_dropped.to_string()),
        ("written", stats.written.to_string()),
        ("write_errors", stats.write_errors.to_string()),
        ("rerun_errors", stats.rerun_errors.to_string()),
        ("live_dropped", stats.live_dropped.to_string()),
        ("rerun_dropped", stats.rerun_dropped.to_string()),
        ("end_phase", report.end_phase.as_str().to_string()),
        (
            "outcome",
            super::report::outcome_key(
                report.end_phase.as_str(),
                report.failsafe.map(|f| (f.reason.as_str(), f.t)),
            ),
        ),
        ("alarms", super::report::alarms_key(&report.alarms)),
        ("vtol_frames", report.vtol_health.frames.to_string()),
        ("vtol_errors", report.vtol_health.errors.to_string()),
        ("arm_frames", report.arm_health.frames.to_string()),
        ("arm_errors", report.arm_health.errors.to_string()),
        ("error_source", report.error_source.to_string()),
        (
            "link",
            report.link.as_ref().map_or("null".into(), |c| {
                super::report::LinkSummary::from_counts(c).to_record_value()
            }),
        ),
    ];
    writer
        .finish(&summary)
        .map_err(|e| StationError::Runtime(format!("writing the record: {e}")))
}
