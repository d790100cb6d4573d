//! The GUI's side of a flight: the link to the vehicle, the real-time loop and its telemetry.
//!
//! The GUI thread never waits on the loop: commands go out through the loop's bounded command
//! queue (`try_send`), samples come back through a lossy bounded queue from the telemetry thread,
//! and everything else is polled. The link belongs to the session while it is idle (to show its
//! health and run the arming checks) and moves into the loop's thread at arming; when the flight
//! ends the session connects again.

use crate::cli::fly::{
    finish_record, live_sink, readiness, readiness_cached, record_sinks, FlightSetup,
};
use crossbeam_channel::{Receiver, Sender};
use pam_station::flatness::FeedForwardMode;
use pam_station::flight::runner::{Clock, LoopHandle, RunReport, RunSpec};
use pam_station::flight::{Flight, OperatorCommand, Sample};
use pam_station::link::serial::SerialLink;
use pam_station::link::sim::SimLink;
use pam_station::link::{
    ActuatorCommand, BaseState, FaultKind, GroundTruth, Link, LinkHealth, LinkMeasurement, Plant,
    StatePath, StateSource,
};
use pam_station::sim::{ModelKind, Sim, SimConfig};
use pam_station::telemetry::{LiveCounters, RecordWriter, RerunSink, TelemetryStats};
use pam_station::vehicle::{JointCalibration, Vehicle};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What the vehicle is.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkChoice {
    /// The simulated vehicle, in-process.
    Sim {
        model: ModelKind,
        seed: u64,
        /// The state from the simulated cameras and IMU through the UKF, not the simulator's
        /// measured state.
        estimated: bool,
    },
    /// The hardware (or the HIL simulator) over two serial ports; the state from the vehicle's
    /// own stream, or from motion capture fused with the IMU by the station (`mocap`).
    Serial {
        vtol: String,
        arm: String,
        mocap: Option<pam_station::link::natnet::ReceiverConfig>,
    },
}

/// Either vehicle, behind the one `Plant` seam the loop flies.
pub enum AnyLink {
    Sim(Box<SimLink>),
    Serial(Box<SerialLink>),
}

macro_rules! both {
    ($self:expr, $l:ident => $e:expr) => {
        match $self {
            AnyLink::Sim($l) => $e,
            AnyLink::Serial($l) => $e,
        }
    };
}

impl Link for AnyLink {
    fn send(&mut self, cmd: &ActuatorCommand) {
        both!(self, l => l.send(cmd))
    }
    fn receive(&mut self, out: &mut LinkMeasurement) -> bool {
        both!(self, l => l.receive(out))
    }
    fn vtol_health(&self) -> LinkHealth {
        both!(self, l => l.vtol_health())
    }
    fn arm_health(&self) -> LinkHealth {
        both!(self, l => l.arm_health())
    }
    fn advance_to(&mut self, t: f64) {
        both!(self, l => l.advance_to(t))
    }
}

impl StateSource for AnyLink {
    fn latest(&mut self, out: &mut BaseState) -> bool {
        both!(self, l => l.latest(out))
    }
}

impl Plant for AnyLink {
    fn truth(&mut self) -> Option<&GroundTruth> {
        both!(self, l => Plant::truth(l.as_mut()))
    }
    fn attachment(&self, arm: usize) -> [f64; 2] {
        both!(self, l => Plant::attachment(l.as_ref(), arm))
    }
    fn inject(&mut self, fault: FaultKind) -> bool {
        both!(self, l => Plant::inject(l.as_mut(), fault))
    }
    fn events(&self) -> Vec<String> {
        both!(self, l => Plant::events(l.as_ref()))
    }
}

/// How many samples the GUI keeps for its live plots: 60 s at 500 Hz.
pub const HISTORY: usize = 30_000;

/// The queue from the telemetry thread to the GUI: 2 s at 500 Hz.
const GUI_QUEUE: usize = 1000;

/// A running flight.
struct Flying {
    handle: LoopHandle,
    drain: std::thread::JoinHandle<(TelemetryStats, Option<RecordWriter>)>,
    samples: Receiver<Sample>,
    attach: Sender<RerunSink>,
    counters: Arc<LiveCounters>,
    setup: FlightSetup,
}

enum Conn {
    Idle,
    Connected(Box<AnyLink>),
    Flying(Box<Flying>),
}

/// What the operator sees of the link while it is idle.
#[derive(Debug, Clone, Default)]
pub struct IdleHealth {
    pub vtol: LinkHealth,
    pub arm: LinkHealth,
    pub battery: f64,
    pub have_state: bool,
}

/// The arming checks' latest verdict.
#[derive(Debug, Clone, Default)]
pub struct Verdict {
    pub not_ready: Vec<String>,
    pub checked_at: Option<Instant>,
}

/// A finished flight.
#[derive(Debug, Clone)]
pub struct FlightResult {
    pub report: RunReport,
    pub stats: TelemetryStats,
    pub record: Option<PathBuf>,
}

pub struct Session {
    pub choice: LinkChoice,
    conn: Conn,
    /// Calibration of the arm's joints for a serial link (the vehicle's calibration file).
    pub calibration: Vec<JointCalibration>,
    pub last_error: Option<String>,
    pub warnings: Vec<String>,
    pub verdict: Verdict,
    pub idle: IdleHealth,
    /// The latest samples, oldest first.
    pub history: VecDeque<Sample>,
    pub latest: Option<Sample>,
    /// When the latest sample arrived.
    pub latest_at: Option<Instant>,
    pub last_flight: Option<FlightResult>,
    /// Where this flight is being recorded.
    pub recording: Option<PathBuf>,
    /// Connect again after a flight ends (the simulated vehicle starts over at rest).
    pub reconnect: bool,
    /// Test hook: the longest the loop may run [s] (default: four hours).
    pub max_time: f64,
    /// The estimator's monitor, with motion capture (serial, or the simulator's chain); it
    /// lasts through the flight.
    pub estimator: Option<pam_station::link::estimator::EstimatorMonitor>,
    /// When the running loop was started (its tick k is due k periods later, at the earliest).
    pub loop_started: Option<Instant>,
    /// The idle arming checks' plan and sweep, while the flight they are for stays the same.
    plan_checks: Option<crate::cli::fly::PlanChecks>,
}

impl Session {
    pub fn new(choice: LinkChoice) -> Self {
        Self {
            choice,
            conn: Conn::Idle,
            calibration: Vec::new(),
            last_error: None,
            warnings: Vec::new(),
            verdict: Verdict::default(),
            idle: IdleHealth::default(),
            history: VecDeque::with_capacity(HISTORY),
            latest: None,
            latest_at: None,
            last_flight: None,
            recording: None,
            reconnect: true,
            max_time: 4.0 * 3600.0,
            estimator: None,
            loop_started: None,
            plan_checks: None,
        }
    }

    pub fn is_connected(&self) -> bool {
        !matches!(self.conn, Conn::Idle)
    }
    pub fn is_flying(&self) -> bool {
        matches!(self.conn, Conn::Flying(_))
    }

    /// Opens the chosen link. The simulated vehicle connects at once; serial ports are opened
    /// and the servos set up (up to a second or so).
    pub fn connect(&mut self, vehicle: &Vehicle) {
        if self.is_connected() {
            return;
        }
        self.last_error = None;
        self.warnings.clear();
        self.estimator = None;
        match &self.choice {
            LinkChoice::Sim {
                model,
                seed,
                estimated,
            } => {
                let sim = Sim::new(
                    vehicle,
                    SimConfig {
                        model: *model,
                        seed: *seed,
                        ..SimConfig::default()
                    },
                );
                let state = if *estimated {
                    StatePath::Mocap
                } else {
                    StatePath::Sim
                };
                let link = SimLink::with_state(vehicle, sim, state);
                self.estimator = link
                    .estimator_status()
                    .map(pam_station::link::estimator::EstimatorMonitor::in_process);
                self.conn = Conn::Connected(Box::new(AnyLink::Sim(Box::new(link))));
            }
            LinkChoice::Serial { vtol, arm, mocap } => {
                match SerialLink::open_with_state(
                    vehicle,
                    vtol,
                    arm,
                    &self.calibration,
                    mocap.clone(),
                ) {
                    Ok(l) => {
                        self.warnings = l.warnings.clone();
                        self.estimator = l.estimator_monitor();
                        self.conn = Conn::Connected(Box::new(AnyLink::Serial(Box::new(l))));
                    }
                    Err(e) => self.last_error = Some(format!("connect: {e}")),
                }
            }
        }
        self.verdict = Verdict::default();
    }

    /// Closes the link; refused while flying (land first).
    pub fn disconnect(&mut self) -> bool {
        if self.is_flying() {
            return false;
        }
        self.conn = Conn::Idle;
        self.reconnect = false;
        self.estimator = None;
        true
    }

    /// Reruns the arming checks against the idle link (every half second, or when `force`).
    pub fn check(&mut self, setup: &FlightSetup, mode: FeedForwardMode, force: bool) {
        let due = force
            || self
                .verdict
                .checked_at
                .is_none_or(|t| t.elapsed() > Duration::from_millis(500));
        if !due {
            return;
        }
        let verdict = match &mut self.conn {
            Conn::Idle => vec!["the vehicle is not connected".to_string()],
            Conn::Flying(_) => vec!["a flight is in progress".to_string()],
            Conn::Connected(link) => {
                let link = link.as_mut();
                let mut meas = LinkMeasurement::default();
                let mut base = BaseState::default();
                link.advance_to(0.0);
                let have_link = link.receive(&mut meas);
                self.idle = IdleHealth {
                    vtol: link.vtol_health(),
                    arm: link.arm_health(),
                    battery: if have_link {
                        meas.battery_voltage
                    } else {
                        f64::NAN
                    },
                    have_state: link.latest(&mut base),
                };
                match readiness_cached(setup, mode, link, Duration::ZERO, &mut self.plan_checks) {
                    Ok(r) => r.not_ready,
                    Err(e) => vec![e.to_string()],
                }
            }
        };
        self.verdict = Verdict {
            not_ready: verdict,
            checked_at: Some(Instant::now()),
        };
    }

    /// Arms: plans from the vehicle's ground pose, checks again, starts the telemetry thread
    /// (recording into `setup.record`) and the real-time loop, and spools the rotors up.
    pub fn arm(&mut self, setup: FlightSetup, mode: FeedForwardMode) -> Result<(), String> {
        let Conn::Connected(mut link) = std::mem::replace(&mut self.conn, Conn::Idle) else {
            return Err("not connected".into());
        };
        let result = (|| {
            let ready = readiness(&setup, mode, link.as_mut(), Duration::from_millis(200))
                .map_err(|e| e.to_string())?;
            if !ready.not_ready.is_empty() {
                return Err(format!("not ready because {}", ready.not_ready.join("; ")));
            }
            let flight = Flight::new(
                setup.vehicle.clone(),
                setup.gains.clone(),
                ready.plan,
                ready.config,
            )
            .map_err(|e| e.to_string())?;
            Ok(flight)
        })();
        let flight = match result {
            Ok(f) => f,
            Err(e) => {
                self.conn = Conn::Connected(link);
                return Err(e);
            }
        };
        let mut sinks = match record_sinks(&setup) {
            Ok(s) => s,
            Err(e) => {
                self.conn = Conn::Connected(link);
                return Err(e.to_string());
            }
        };
        let (gui_tx, gui_rx) = crossbeam_channel::bounded(GUI_QUEUE);
        let (attach_tx, attach_rx) = crossbeam_channel::bounded(2);
        let counters = Arc::new(LiveCounters::default());
        sinks.gui = Some(gui_tx);
        sinks.attach = Some(attach_rx);
        sinks.counters = Some(counters.clone());
        // Ten seconds of telemetry at 500 Hz between the loop and the record.
        let (tel_tx, tel_rx) = crossbeam_channel::bounded(5000);
        let drain = pam_station::telemetry::spawn(tel_rx, sinks)
            .map_err(|e| format!("cannot start the telemetry thread: {e}"))?;
        let spec = RunSpec {
            clock: Clock::Wall,
            max_time: self.max_time,
            faults: Vec::new(),
            autostart: false,
        };
        self.loop_started = Some(Instant::now());
        let handle = LoopHandle::start(flight, *link, spec, tel_tx)
            .map_err(|e| format!("cannot start the real-time thread: {e}"))?;
        handle.send(OperatorCommand::Arm);
        self.recording = setup.record.as_ref().map(|(p, _)| p.clone());
        self.history.clear();
        self.latest = None;
        self.reconnect = true;
        self.conn = Conn::Flying(Box::new(Flying {
            handle,
            drain,
            samples: gui_rx,
            attach: attach_tx,
            counters,
            setup,
        }));
        Ok(())
    }

    /// The task of the running flight.
    pub fn flying_task(&self) -> Option<&pam_station::flatness::Trajectory> {
        match &self.conn {
            Conn::Flying(f) => Some(&f.setup.task),
            _ => None,
        }
    }

    /// Sends a command to the loop; false when no flight runs or its queue is full.
    pub fn send(&self, cmd: OperatorCommand) -> bool {
        match &self.conn {
            Conn::Flying(f) => f.handle.send(cmd),
            _ => false,
        }
    }

    /// Connects a live Rerun viewer to the running flight.
    pub fn attach_viewer(&self, url: &str) -> Result<(), String> {
        match &self.conn {
            Conn::Flying(f) => {
                let sink = live_sink(&f.setup, url).map_err(|e| e.to_string())?;
                f.attach
                    .try_send(sink)
                    .map_err(|_| "the telemetry thread is busy; try again".to_string())
            }
            _ => Err("no flight is running".into()),
        }
    }

    /// The telemetry thread's counters of the running flight.
    pub fn telemetry(&self) -> Option<TelemetryStats> {
        match &self.conn {
            Conn::Flying(f) => Some(f.counters.snapshot()),
            _ => self.last_flight.as_ref().map(|r| r.stats),
        }
    }

    /// Takes the samples that arrived, notices the end of a flight. Call once per frame.
    pub fn poll(&mut self, vehicle: &Vehicle) {
        let mut finished = false;
        if let Conn::Flying(f) = &self.conn {
            while let Ok(s) = f.samples.try_recv() {
                if self.history.len() == HISTORY {
                    self.history.pop_front();
                }
                self.history.push_back(s);
                self.latest = Some(s);
                self.latest_at = Some(Instant::now());
            }
            finished = f.handle.is_finished();
        }
        if finished {
            if let Conn::Flying(f) = std::mem::replace(&mut self.conn, Conn::Idle) {
                let Flying {
                    handle,
                    drain,
                    samples,
                    ..
                } = *f;
                let report = handle.finish();
                let joined = drain.join();
                // The last samples the telemetry thread passed on before the channel closed.
                while let Ok(s) = samples.try_recv() {
                    if self.history.len() == HISTORY {
                        self.history.pop_front();
                    }
                    self.history.push_back(s);
                    self.latest = Some(s);
                }
                match (report, joined) {
                    (Some(report), Ok((stats, writer))) => {
                        if let Some(w) = writer {
                            if let Err(e) = finish_record(w, &report, &stats) {
                                self.last_error = Some(e.to_string());
                            }
                        }
                        self.last_flight = Some(FlightResult {
                            report,
                            stats,
                            record: self.recording.take(),
                        });
                    }
                    (None, _) => {
                        self.last_error =
                            Some("the real-time thread panicked; the motors were cut".into())
                    }
                    (_, Err(_)) => self.last_error = Some("the telemetry thread panicked".into()),
                }
            }
            if self.reconnect {
                self.connect(vehicle);
            }
        }
    }
}
