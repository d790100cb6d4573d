//! The GUI's side of a flight: the link to the vehicle, the running flight and its samples.
//!
//! The GUI thread never waits: a serial link opens on a worker thread, commands and the kill
//! switch reach the loop without blocking (`station::RunningFlight`), samples come back through
//! a lossy bounded queue, and the flight's end (its threads joined, its record completed) is
//! polled once per frame. The link belongs to the session while it is idle (to show its health
//! and run the arming checks) and moves into the loop's thread at arming; when the flight ends
//! the session connects again.

use crossbeam_channel::Receiver;
use pam_station::flight::runner::{self, Clock};
use pam_station::flight::{OperatorCommand, Sample};
use pam_station::link::estimator::EstimatorMonitor;
use pam_station::link::{BaseState, Link, LinkHealth, LinkMeasurement, StateSource};
use pam_station::station::{
    self, AnyLink, Connected, LoadedCalibration, PlanChecks, PreparedFlight, RunningFlight,
    StartOptions, StationError,
};
use pam_station::telemetry::TelemetryStats;
use pam_station::vehicle::{JointCalibration, Vehicle};
use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub use pam_station::station::LinkChoice;

/// How many samples the GUI keeps for its live plots: 60 s at 500 Hz.
pub const HISTORY: usize = 30_000;

enum Conn {
    Idle,
    /// A serial link opening on a worker thread.
    Connecting(Receiver<Result<Connected, StationError>>),
    Connected(Box<AnyLink>),
    Flying(Box<RunningFlight>),
}

/// What the operator sees of the link while it is idle.
#[derive(Debug, Clone, Default)]
pub struct IdleHealth {
    pub vtol: LinkHealth,
    pub arm: LinkHealth,
    pub battery: f64,
    pub have_state: bool,
    /// A hardware link's board, streams and drops (`fly --json`'s `"link"`), live.
    pub link: Option<pam_station::link::LinkCounts>,
}

/// The arming checks' latest verdict.
#[derive(Debug, Clone, Default)]
pub struct Verdict {
    pub not_ready: Vec<String>,
    pub checked_at: Option<Instant>,
}

/// How the last flight ended, as the window shows it: the station's outcome, its record the
/// session's own path.
pub type FlightResult = pam_station::station::FlightOutcome;

/// How often the idle arming checks run.
const CHECK_EVERY: Duration = Duration::from_millis(500);

pub struct Session {
    pub choice: LinkChoice,
    conn: Conn,
    /// Calibration of the arm's joints for a serial link (the vehicle's calibration file).
    pub calibration: Vec<JointCalibration>,
    /// Why the calibration is the defaults (no file yet), or why it could not be read: shown
    /// with the serial link's warnings.
    pub calibration_note: Option<String>,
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
    /// Flights ended since the window opened (the app applies the folder's retention after
    /// each).
    pub flights_ended: u64,
    /// Where this flight is being recorded.
    pub recording: Option<PathBuf>,
    /// Connect again after a flight ends (the simulated vehicle starts over at rest).
    pub reconnect: bool,
    /// Test hook: the longest the loop may run [s] (default: four hours).
    pub max_time: f64,
    /// The estimator's monitor, with motion capture (serial, or the simulator's chain); it
    /// lasts through the flight.
    pub estimator: Option<EstimatorMonitor>,
    /// When the running loop was started (its tick k is due k periods later, at the earliest).
    pub loop_started: Option<Instant>,
    /// The idle arming checks' plan and sweep, while the flight they are for stays the same.
    plan_checks: Option<PlanChecks>,
    /// How the last flight ended when the operator must acknowledge it before arming again (a
    /// failsafe, a kill, a crash, a loop that died).
    pub alarm: Option<String>,
    /// The worst period error of the running flight's samples so far [µs].
    pub worst_period_error_us: f64,
    /// The next flight corrects its thrust feed-forward with the online thrust estimate (the
    /// Fly tab's switch; `FlightConfig::thrust_estimator`).
    pub thrust_estimator: bool,
    /// The running flight's latest divergence alarm, until the operator acknowledges it, and
    /// how many alarms its samples have carried.
    pub flight_alarm: Option<String>,
    alarms_seen: u32,
}

impl Session {
    pub fn new(choice: LinkChoice) -> Self {
        Self {
            choice,
            conn: Conn::Idle,
            calibration: Vec::new(),
            calibration_note: None,
            last_error: None,
            warnings: Vec::new(),
            verdict: Verdict::default(),
            idle: IdleHealth::default(),
            history: VecDeque::with_capacity(HISTORY),
            latest: None,
            latest_at: None,
            last_flight: None,
            flights_ended: 0,
            recording: None,
            reconnect: true,
            max_time: 4.0 * 3600.0,
            estimator: None,
            loop_started: None,
            plan_checks: None,
            alarm: None,
            worst_period_error_us: 0.0,
            flight_alarm: None,
            alarms_seen: 0,
            thrust_estimator: pam_station::flight::THRUST_ESTIMATOR_DEFAULT,
        }
    }

    /// The operator has read the last flight's alarm: arming is allowed again.
    pub fn acknowledge(&mut self) {
        self.alarm = None;
    }

    fn finished(&mut self, result: FlightResult) {
        // The ended flight's banner says its alarms now.
        self.flight_alarm = None;
        self.alarms_seen = 0;
        self.alarm = result.alarm();
        self.last_flight = Some(result);
        self.flights_ended += 1;
    }

    /// Connected, or opening the link.
    pub fn is_connected(&self) -> bool {
        !matches!(self.conn, Conn::Idle)
    }
    /// Opening a serial link on its worker thread.
    pub fn is_connecting(&self) -> bool {
        matches!(self.conn, Conn::Connecting(_))
    }
    pub fn is_flying(&self) -> bool {
        matches!(self.conn, Conn::Flying(_))
    }

    /// The joint calibration a serial link will read its encoders through: the vehicle's file,
    /// or the defaults with a note why.
    pub fn set_calibration(&mut self, loaded: Result<LoadedCalibration, StationError>) {
        match loaded {
            Ok(c) => {
                self.calibration = c.joints;
                self.calibration_note = c.warning;
            }
            Err(e) => {
                self.calibration = Vec::new();
                self.calibration_note =
                    Some(format!("joint calibration not loaded (defaults used): {e}"));
            }
        }
    }

    /// Opens the chosen link. The simulated vehicle connects at once; serial ports open on a
    /// worker thread (up to a second or so), and [`Session::poll`] takes the result.
    pub fn connect(&mut self, vehicle: &Vehicle) {
        if self.is_connected() {
            return;
        }
        self.last_error = None;
        self.warnings.clear();
        self.estimator = None;
        self.verdict = Verdict::default();
        // Every link opens on a worker: a serial port may take seconds, and even the simulated
        // vehicle takes tens of milliseconds to build (70 ms measured at a flight's end, when
        // the window reconnects: a frame held that long).
        {
            let (tx, rx) = crossbeam_channel::bounded(1);
            let (choice, vehicle, cal) = (
                self.choice.clone(),
                vehicle.clone(),
                self.calibration.clone(),
            );
            let worker = std::thread::Builder::new()
                .name("pam-connect".into())
                .spawn(move || {
                    let _ = tx.send(station::connect(&choice, &vehicle, &cal));
                });
            match worker {
                Ok(_) => self.conn = Conn::Connecting(rx),
                Err(e) => self.last_error = Some(format!("connect: cannot start a worker: {e}")),
            }
        }
    }

    fn connected(&mut self, result: Result<Connected, StationError>) {
        match result {
            Ok(c) => {
                self.warnings = c.warnings;
                if matches!(self.choice, LinkChoice::Serial { .. }) {
                    self.warnings.extend(self.calibration_note.clone());
                }
                self.estimator = c.estimator;
                self.conn = Conn::Connected(Box::new(c.link));
            }
            Err(e) => {
                self.conn = Conn::Idle;
                self.last_error = Some(format!("connect: {e}"));
            }
        }
    }

    /// Closes the link; refused while flying (land first). A link still opening is dropped
    /// when its worker ends.
    pub fn disconnect(&mut self) -> bool {
        if self.is_flying() {
            return false;
        }
        self.conn = Conn::Idle;
        self.reconnect = false;
        self.estimator = None;
        true
    }

    /// Whether the arming checks are due: forced, never run, or older than 0.5 s.
    pub fn check_due(&self, force: bool) -> bool {
        force
            || self
                .verdict
                .checked_at
                .is_none_or(|t| t.elapsed() > CHECK_EVERY)
    }

    /// Reruns the arming checks of `prepared` against the idle link (every half second, or when
    /// `force`): readiness, then the closed loop's stability. Never waits for the vehicle: the
    /// checks use its latest readings. A flight the station could not prepare is not ready,
    /// for that reason.
    pub fn check(&mut self, prepared: &Result<PreparedFlight, String>, force: bool) {
        if !self.check_due(force) {
            return;
        }
        let verdict = match &mut self.conn {
            Conn::Idle => vec!["the vehicle is not connected".to_string()],
            Conn::Connecting(_) => vec!["the link is opening".to_string()],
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
                    link: link.link_counts(),
                };
                match prepared {
                    Ok(p) => p
                        .findings(link, &mut self.plan_checks)
                        .unwrap_or_else(|e| vec![e.to_string()]),
                    Err(e) => vec![e.clone()],
                }
            }
        };
        self.verdict = Verdict {
            not_ready: verdict,
            checked_at: Some(Instant::now()),
        };
    }

    /// How the window flies ([`pam_station::station::FlightRequest::run`]): on the wall clock,
    /// armed and waiting for the operator's Take off, with live samples, for at most the
    /// session's time limit.
    pub fn window_options(&self) -> StartOptions {
        StartOptions {
            clock: Clock::Wall,
            max_time: Some(self.max_time),
            autostart: false,
            readiness_wait: Duration::ZERO,
            live_samples: true,
            thrust_estimator: self.thrust_estimator,
            ..StartOptions::default()
        }
    }

    /// Arms: plans from the vehicle's ground pose, checks again, starts the telemetry thread
    /// (recording where `prepared` asks) and the real-time loop, and spools the rotors up. The
    /// checks use the link's latest readings (the idle checks keep them fresh): nothing waits.
    pub fn arm(&mut self, prepared: PreparedFlight) -> Result<(), String> {
        let Conn::Connected(link) = std::mem::replace(&mut self.conn, Conn::Idle) else {
            return Err("not connected".into());
        };
        let recording = prepared.setup.record.as_ref().map(|(p, _)| p.clone());
        match prepared.start(*link) {
            Ok(flight) => {
                self.loop_started = Some(flight.started());
                self.recording = recording;
                self.history.clear();
                self.latest = None;
                self.worst_period_error_us = 0.0;
                self.reconnect = true;
                self.conn = Conn::Flying(Box::new(flight));
                Ok(())
            }
            Err(failed) => {
                if let Some(link) = failed.link {
                    self.conn = Conn::Connected(Box::new(link));
                }
                Err(failed.error.to_string())
            }
        }
    }

    /// The window is closing: a running flight lands and disarms, and the session waits up to
    /// [`runner::SHUTDOWN_WAIT`] for it, so that its record is complete. This one blocks.
    pub fn close(&mut self) {
        if let Conn::Flying(f) = std::mem::replace(&mut self.conn, Conn::Idle) {
            if let Some(Ok(o)) = f.land_and_wait(runner::SHUTDOWN_WAIT) {
                let record = self.recording.take();
                self.finished(FlightResult { record, ..o });
            }
        }
    }

    /// The task of the running flight.
    pub fn flying_task(&self) -> Option<&pam_station::flatness::Trajectory> {
        match &self.conn {
            Conn::Flying(f) => Some(&f.setup().task),
            _ => None,
        }
    }

    /// Sends a command to the loop; false when no flight runs or its queue is full. A kill goes
    /// through the loop's kill switch, which no queue can hold up.
    pub fn send(&self, cmd: OperatorCommand) -> bool {
        match &self.conn {
            Conn::Flying(f) if cmd == OperatorCommand::Kill => {
                f.kill();
                true
            }
            Conn::Flying(f) => f.send(cmd),
            _ => false,
        }
    }

    /// Connects a live Rerun viewer to the running flight.
    pub fn attach_viewer(&self, url: &str) -> Result<(), String> {
        match &self.conn {
            Conn::Flying(f) => f.attach_viewer(url).map_err(|e| e.to_string()),
            _ => Err("no flight is running".into()),
        }
    }

    /// The telemetry thread's counters of the running flight.
    pub fn telemetry(&self) -> Option<TelemetryStats> {
        match &self.conn {
            Conn::Flying(f) => Some(f.telemetry()),
            _ => self.last_flight.as_ref().map(|r| r.stats),
        }
    }

    pub(crate) fn push(&mut self, s: Sample) {
        if self.history.len() == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back(s);
        self.worst_period_error_us = self.worst_period_error_us.max(s.period_error_us);
        if s.alarms > self.alarms_seen {
            self.alarms_seen = s.alarms;
            self.flight_alarm = s.alarm.map(|a| a.banner());
        }
        self.latest = Some(s);
        self.latest_at = Some(Instant::now());
    }

    /// Takes the samples that arrived, a link that opened, the end of a flight. Call once per
    /// frame; it returns at once.
    pub fn poll(&mut self, vehicle: &Vehicle) {
        if let Conn::Connecting(rx) = &self.conn {
            match rx.try_recv() {
                Ok(r) => self.connected(r),
                Err(crossbeam_channel::TryRecvError::Empty) => {}
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    self.conn = Conn::Idle;
                    self.last_error = Some("connect: the worker ended without a link".into());
                }
            }
        }
        let mut outcome = None;
        let mut taken = Vec::new();
        if let Conn::Flying(f) = &mut self.conn {
            if let Some(rx) = f.samples() {
                taken.extend(rx.try_iter());
            }
            outcome = f.try_finish();
            // The last samples the telemetry thread passed on before the flight ended.
            if outcome.is_some() {
                if let Some(rx) = f.samples() {
                    taken.extend(rx.try_iter());
                }
            }
        }
        for s in taken {
            self.push(s);
        }
        let Some(outcome) = outcome else {
            return;
        };
        self.conn = Conn::Idle;
        match outcome {
            Ok(o) => {
                if let Some(e) = &o.record_error {
                    self.last_error = Some(e.clone());
                }
                let record = self.recording.take();
                self.finished(FlightResult { record, ..o });
            }
            Err(e) => {
                self.alarm = Some(format!("the flight ended abnormally: {e}"));
                self.last_error = Some(e.to_string());
            }
        }
        if self.reconnect {
            self.connect(vehicle);
        }
    }
}
