//! The ground station's window (eframe/egui): the vehicle and link panel on the left; tabs to
//! design and preview a trajectory, fly it (controls, live plots, gain tuning) and inspect
//! recorded flights; the kill switch and the phase banner on top; a status bar below.
//!
//! The GUI never blocks the real-time loop and never waits on it ([`session`]).

pub mod designer;
pub mod file_dialog;
pub mod flight_panel;
pub mod goto;
pub mod identify;
pub mod inspector;
pub mod live;
pub mod plots;
pub mod preview;
pub mod session;
pub mod signals;
pub mod tuning;
pub mod vehicle_panel;

#[cfg(test)]
mod tests;

use designer::{designer_ui, Designer};
use egui::{RichText, Ui};
use flight_panel::{
    alarm_banner_ui, banner_ui, flight_alarm_banner_ui, flight_bar_ui, kill_button_ui,
    readiness_ui, thrust_estimate_ui, FlightAction, FlightControls, ALARM_RED, KILL_SHORTCUT,
};
use identify::{identify_ui, IdentifyAction, IdentifyPanel};
use inspector::{inspector_ui, Inspector};
use live::{live_plots_ui, LivePlots};
use pam_station::flatness::FeedForwardMode;
use pam_station::flight::stats::Histogram;
use pam_station::flight::OperatorCommand;
use pam_station::link::StatePath;
use pam_station::sim::ModelKind;
use pam_station::station::identify::{self as ident, UsedIdentified};
use pam_station::station::{
    self, load_gains, load_site, load_trajectory, load_vehicle, FlightRequest, IdentifiedInput,
    Input, JointsInput, PreparedFlight, Source, StationError as Fail, TaskInput, DEFAULT_RATES,
};
use pam_station::vehicle::{Site, Vehicle};
use preview::{drawing_ui, preview_ui, Preview};
use session::{LinkChoice, Session};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tuning::{tuning_ui, Tuning};
use vehicle_panel::{vehicle_panel_ui, VehicleAction, VehiclePanel};

/// `pam-station gui` (also what a bare `pam-station` opens).
#[derive(clap::Args, Debug, Default)]
#[command(allow_negative_numbers = true)]
pub struct GuiArgs {
    /// Flight records to open in the inspector.
    #[arg(long, value_name = "RECORD", num_args = 1..)]
    pub open: Vec<PathBuf>,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Gains file [default: the file the vehicle names].
    #[arg(long, value_name = "F")]
    pub gains: Option<PathBuf>,
    /// The trajectory to start with: a, b, c (Table I) or a trajectory file.
    #[arg(short, long, default_value = "c", value_name = "T")]
    pub trajectory: String,
    /// Site file with the geofence [default: assets/sites/lab.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub site: Option<PathBuf>,
    /// Where every flight is recorded [default: $XDG_DATA_HOME/pam-station/flights, or
    /// ~/.local/share/pam-station/flights].
    #[arg(long, value_name = "DIR")]
    pub flights: Option<PathBuf>,
    /// The demo, and the only flag that commands a flight: as soon as the simulated vehicle is
    /// ready, arm, take off and start the loaded task, each command sent once; the plan then
    /// hovers, folds, lands and disarms by itself. Simulated link only (a serial link is never
    /// armed by a flag). Kill and every flight button work as usual.
    #[arg(long, alias = "fly-on-start")]
    pub demo: bool,
    /// Close the window after this many seconds (for measurements). It commands nothing by
    /// itself: a flight still running at the deadline is landed (or disarmed on the ground), and
    /// the window closes once the loop has disarmed and the record's summary is written.
    #[arg(long, value_name = "S")]
    pub exit_after: Option<f64>,
    /// On exit, print the frame-time statistics as JSON on standard output. It commands nothing.
    #[arg(long)]
    pub frame_report: bool,
}

/// The longest `--exit-after` [s]: a week.
pub const MAX_EXIT_AFTER_S: f64 = 604_800.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    Design,
    Fly,
    Inspect,
}

/// What `--demo` sends next: each command once, in this order, when the loop can take it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DemoStep {
    Arm,
    TakeOff,
    StartTask,
    Done,
}

/// How often an idle window over the simulated vehicle repaints with no input [ms].
pub const IDLE_REPAINT_MS: u64 = 2000;
/// How often the window repaints in flight with no input [ms]: 30 Hz follows the telemetry
/// smoothly, and the window's CPU in flight is 0.74 of what it was at 60 Hz under software GL
/// (docs/performance.md, "The window in flight").
pub const FLIGHT_REPAINT_MS: u64 = 33;

/// Why Arm waits a moment after a gain edit on the ground.
pub const GAIN_BOUNDS_PENDING: &str = "computing the gains' stable intervals…";

/// Why Arm is disabled while the last flight's alarm is not acknowledged.
pub const ACKNOWLEDGE_FIRST: &str = "acknowledge the last flight's failsafe first";

/// The whole ground station.
pub struct StationApp {
    /// The vehicle file's values (what the preview shows and the identification flight flies).
    pub vehicle: Vehicle,
    pub vehicle_file: String,
    pub vehicle_text: String,
    /// The vehicle file's folder (its gains, calibration and identified files are beside it).
    pub vehicle_dir: Option<PathBuf>,
    /// What flights fly: the vehicle with the identified values applied, when there are some
    /// for this link and the operator flies them (`identified`); else the file's values.
    pub flight_vehicle: Vehicle,
    pub identified: Option<UsedIdentified>,
    /// The operator flies identified values when there are some (the panel's checkbox).
    pub use_identified: bool,
    /// Why an identified file is not flown (another link's, unreadable).
    pub identified_note: Option<String>,
    /// "Before the first flight": the identification.
    pub identify: IdentifyPanel,
    pub gains_file: String,
    pub site: Site,
    pub vehicle_panel: VehiclePanel,
    pub designer: Designer,
    pub flight: FlightControls,
    /// Click to fly: the side view's targets and the armed goto flight's arrival.
    pub goto: goto::GotoPanel,
    pub live: LivePlots,
    pub tuning: Tuning,
    pub inspector: Inspector,
    pub session: Session,
    pub tab: Tab,
    pub flights_dir: PathBuf,
    /// Time spent building each frame [µs].
    pub frame_us: Histogram,
    /// Each frame's whole CPU time (UI, tessellation, painting) as eframe measures it [ms],
    /// the last 100 000 frames.
    pub frame_total_ms: Vec<f64>,
    pub(crate) last_frame_us: f64,
    frame_started: Option<Instant>,
    /// Test hook: sleep this long inside the next frame (a stalled GUI).
    pub stall_next_frame: Option<Duration>,
    pub viewer_url: String,
    /// Each flight also writes a Rerun recording beside its text record (off by default: the
    /// `.rrd` is about 1 MB/s, 4 times the compressed record, which has every tick).
    pub save_rrd: bool,
    pub viewer_message: Option<(bool, String)>,
    /// `--demo`: the next command the demo sends, once each.
    demo: Option<DemoStep>,
    exit_at: Option<Instant>,
    /// The window is closing (the deadline, or a second close): it landed the flight and waits
    /// for the loop to disarm and the record to be finished, then closes.
    closing: bool,
    /// The closing's Land reached the loop.
    land_sent: bool,
    pub frame_report: bool,
    /// Set when a kill was sent (for the banner and tests).
    pub killed_at: Option<Instant>,
    close_warned: bool,
    /// `session.flights_ended` when retention last ran.
    retention_at: u64,
}

/// A plot over time [s] of `height`, its x axis linked to the others of `group`, without a
/// legend (add [`legend`]). The mouse
/// wheel scrolls the page, not the plot (drag to pan, Ctrl + wheel to zoom, double-click to
/// reset).
pub fn time_plot(id: &str, y: &str, height: f32, group: egui::Id) -> egui_plot::Plot<'static> {
    egui_plot::Plot::new(id.to_string())
        .height(height)
        .link_axis(group, [true, false])
        .x_axis_label("t [s]")
        .y_axis_label(y.to_string())
        .x_grid_spacer(egui_plot::log_grid_spacer(5))
        .y_grid_spacer(egui_plot::log_grid_spacer(5))
        .x_axis_formatter(tick_label)
        .y_axis_formatter(tick_label)
        .allow_scroll(false)
}

/// A tick's label with as many decimals as its grid step needs, so that neighbouring ticks
/// never read alike ("0, -0.0, -0.1, -0.1"), and never "-0".
pub fn tick_label(mark: egui_plot::GridMark, _range: &std::ops::RangeInclusive<f64>) -> String {
    let step = mark.step_size.abs();
    // The fewest decimals that write the step itself exactly: 0.25 takes two, 0.0016 four
    // (a 5-based grid), so that neighbouring ticks never round alike.
    let decimals = (0..=12usize)
        .find(|d| {
            let scaled = step * 10f64.powi(*d as i32);
            (scaled - scaled.round()).abs() <= 1e-6 * scaled.max(1.0)
        })
        .unwrap_or_else(|| (-step.log10().floor()).clamp(0.0, 12.0) as usize);
    // A tick at zero computed as -1e-17 reads 0.
    let v = if mark.value.abs() < 1e-9 * step.max(f64::MIN_POSITIVE) {
        0.0
    } else {
        mark.value
    };
    let text = format!("{v:.decimals$}");
    match text.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => text,
    }
}

/// `dir/stem-N.ext` for the smallest N from 1 whose `.ext` and `.rec` companion are both free
/// (a record is an `.rrd` beside its `.rec`).
pub fn unique_path(dir: &std::path::Path, stem: &str, ext: &str) -> PathBuf {
    (1u32..=9999)
        .map(|n| dir.join(format!("{stem}-{n}.{ext}")))
        .find(|p| !p.exists() && !p.with_extension("rec").exists())
        .unwrap_or_else(|| dir.join(format!("{stem}-{}.{ext}", std::process::id())))
}

/// The default flights folder.
pub fn default_flights_dir() -> PathBuf {
    let base = std::env::var_os("XDG_DATA_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
        .unwrap_or_else(|| PathBuf::from("."));
    base.join("pam-station").join("flights")
}

/// What a flight flies: a trajectory, or click to fly's targets.
enum FlightTask {
    Task(pam_station::flatness::Trajectory),
    Goto(pam_station::station::goto::GotoRequest),
}

/// The flight bar's answer to Arm, shown until the rotors have spooled up.
const ARMED_MESSAGE: &str = "armed: the rotors spool up";

impl StationApp {
    pub fn new(args: &GuiArgs) -> Result<Self, Fail> {
        if let Some(s) = args.exit_after {
            if !(s.is_finite() && (0.0..=MAX_EXIT_AFTER_S).contains(&s)) {
                return Err(Fail::BadInput(format!(
                    "--exit-after: a number of seconds from 0 to {MAX_EXIT_AFTER_S} (got {s})"
                )));
            }
        }
        let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
        let (gains, gsource) = load_gains(args.gains.as_deref(), &vehicle, &vsource)?;
        let (task, _) = load_trajectory(&args.trajectory, &vehicle)?;
        let site = load_site(args.site.as_deref())?;
        let flights_dir = args.flights.clone().unwrap_or_else(default_flights_dir);
        let mut inspector = Inspector::new(flights_dir.clone());
        for p in &args.open {
            inspector.open(p);
        }
        let tab = if args.open.is_empty() {
            Tab::Design
        } else {
            Tab::Inspect
        };
        // The simulated vehicle flies on the real chain's state by default: what the hardware
        // flies on, and stable on long flights, where the measured-state stand-in's 5 ms latency
        // is not (docs/simulation.md).
        let mut session = Session::new(LinkChoice::Sim {
            model: ModelKind::Realistic,
            seed: 1,
            state: StatePath::Mocap,
            without: pam_station::sim::Imperfections::default(),
            physics_rate: None,
        });
        session.set_calibration(station::load_calibration(
            None,
            &vehicle,
            vsource.dir.as_deref(),
        ));
        session.connect(&vehicle);
        let tuned_path = format!("{}-tuned.toml", vehicle.name);
        let mut app = Self {
            vehicle_panel: VehiclePanel::new(vsource.name.clone(), gsource.name.clone()),
            designer: Designer::new(&vehicle, &task),
            flight: FlightControls::default(),
            goto: goto::GotoPanel::default(),
            live: LivePlots::default(),
            tuning: Tuning::new(gains, FeedForwardMode::Dynamic, tuned_path),
            inspector,
            session,
            tab,
            flights_dir,
            frame_us: Histogram::new(),
            frame_total_ms: Vec::new(),
            last_frame_us: 0.0,
            frame_started: None,
            stall_next_frame: None,
            viewer_url: pam_station::telemetry::LOOPBACK_VIEWER.into(),
            save_rrd: false,
            viewer_message: None,
            demo: args.demo.then_some(DemoStep::Arm),
            closing: false,
            land_sent: false,
            exit_at: args
                .exit_after
                .map(|s| Instant::now() + Duration::from_secs_f64(s)),
            frame_report: args.frame_report,
            killed_at: None,
            close_warned: false,
            retention_at: 0,
            vehicle_file: vsource.name,
            vehicle_text: vsource.text,
            vehicle_dir: vsource.dir,
            flight_vehicle: vehicle.clone(),
            identified: None,
            use_identified: true,
            identified_note: None,
            identify: IdentifyPanel::default(),
            gains_file: gsource.name,
            site,
            vehicle,
        };
        app.resolve_identified();
        app.refresh_preview();
        Ok(app)
    }

    /// Recomputes the preview from the designer's fields.
    pub fn refresh_preview(&mut self) {
        let scrub = self.designer.preview.scrub;
        self.designer.preview = Preview::compute(&self.vehicle, &self.designer.task(), &self.site);
        self.designer.preview.margins = Some(preview::worst_instant_line(
            &self.vehicle,
            &self.designer.task(),
            &self.tuning.edit,
            self.session.choice.analysis_model(),
        ));
        self.designer.preview.scrub = scrub.min(self.designer.preview.duration());
        self.designer.dirty = false;
        self.session.verdict.checked_at = None;
    }

    /// The vehicle file as read, for the files resolved beside it.
    pub fn vehicle_source(&self) -> Source {
        Source {
            name: self.vehicle_file.clone(),
            dir: self.vehicle_dir.clone(),
            text: self.vehicle_text.clone(),
        }
    }

    /// Which identified values flights fly on the current link (`station::identify::
    /// for_flight`, as `fly` applies them): read again after a load, a new link, an accept, the
    /// checkbox. The preview keeps the file's values; the arming checks and the flight use these.
    pub fn resolve_identified(&mut self) {
        let mut warnings = Vec::new();
        let found = ident::for_flight(
            &self.vehicle,
            &self.vehicle_source(),
            None,
            !self.use_identified,
            &ident::link_source(&self.session.choice),
            &mut warnings,
        );
        (self.identified, self.identified_note) = match found {
            Ok(u) => (u, warnings.into_iter().next()),
            Err(e) => (None, Some(format!("{e}: flying the vehicle file's values"))),
        };
        self.flight_vehicle = match &self.identified {
            Some(u) => u.params.apply(&self.vehicle),
            None => self.vehicle.clone(),
        };
        // The targets are planned on the model flown.
        self.goto.replan(&self.flight_vehicle, &self.site);
        self.session.verdict.checked_at = None;
    }

    /// The flight as it would be armed now, prepared by the station: the designer's task, the
    /// tuned gains, the identified values when flown, a record in the flights folder.
    pub fn prepared(&self, record: bool) -> Result<PreparedFlight, Fail> {
        let task = match self.goto.request().filter(|_| self.goto.fly_queue) {
            Some(g) => FlightTask::Goto(g),
            None => FlightTask::Task(self.designer.task()),
        };
        self.prepare(
            task,
            self.tuning.mode,
            self.identified.clone(),
            ("gui", "(the GUI's designer)"),
            record,
        )
    }

    /// The identification flight: the built-in excitation on the vehicle file's values (what
    /// is identified is the file's error), dynamic mode, recorded.
    pub fn prepared_identification(&self) -> Result<PreparedFlight, Fail> {
        self.prepare(
            FlightTask::Task(ident::excitation(
                &self.vehicle,
                self.session.choice.state(),
            )),
            FeedForwardMode::Dynamic,
            None,
            ("identify", "(identify's excitation)"),
            true,
        )
    }

    /// The station's request for a flight of `task` in `mode` on the loaded vehicle (with
    /// `identified` applied) over the session's link, in the window's way (the wall clock, the
    /// operator's Take off, live plots), `tag` the record's station and trajectory file.
    fn prepare(
        &self,
        task: FlightTask,
        mode: FeedForwardMode,
        identified: Option<UsedIdentified>,
        tag: (&str, &str),
        record: bool,
    ) -> Result<PreparedFlight, Fail> {
        let (task, name) = match task {
            FlightTask::Task(task) => {
                let name = task.name.clone();
                let source = Source {
                    name: tag.1.to_string(),
                    dir: None,
                    text: task.to_toml(&self.vehicle),
                };
                (TaskInput::Given(task, source), name)
            }
            FlightTask::Goto(g) => (TaskInput::Goto(g), "goto".to_string()),
        };
        let record = record.then(|| self.record_path(&name, mode));
        let gains_source = Source {
            name: format!("{} (as tuned at arming)", self.gains_file),
            dir: None,
            text: Tuning::to_toml(&self.tuning.edit, &self.vehicle),
        };
        let mut request = FlightRequest::new(task, mode, self.session.choice.clone());
        request.vehicle = Input::Given(self.vehicle.clone(), self.vehicle_source());
        request.gains = Input::Given(self.tuning.edit.clone(), gains_source);
        request.site = Input::Given(self.site.clone(), Source::in_memory("the window's site"));
        request.identified = identified.map_or(IdentifiedInput::Off, IdentifiedInput::Given);
        request.joints = JointsInput::Given(self.session.calibration.clone());
        request.record = record;
        request.station = Some(tag.0.to_string());
        request.run = self.session.window_options();
        station::prepare(request)
    }

    /// A new record's path in the flights folder: the trajectory, the mode, the gains file;
    /// then the time and a suffix that makes the name unique even for two flights armed within
    /// the same second.
    fn record_path(&self, task: &str, mode: FeedForwardMode) -> PathBuf {
        let date = pam_station::telemetry::record::utc_now();
        let stamp: String = date
            .chars()
            .map(|c| if c == ':' { '-' } else { c })
            .collect();
        let safe = |name: &str| -> String {
            name.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '-' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect()
        };
        let gains = std::path::Path::new(&self.gains_file)
            .file_stem()
            .map_or_else(|| "gains".to_string(), |s| s.to_string_lossy().into_owned());
        unique_path(
            &self.flights_dir,
            &format!("{}_{}_{}_{stamp}", safe(task), mode.as_str(), safe(&gains)),
            if self.save_rrd { "rrd" } else { "rec" },
        )
    }

    /// Why the vehicle may not arm now: the preview's verdict, then the loop's own checks.
    pub fn not_ready(&self) -> Vec<String> {
        if self.session.alarm.is_some() && !self.session.is_flying() {
            return vec![ACKNOWLEDGE_FIRST.to_string()];
        }
        let mut why: Vec<String> = if self.goto.fly_queue {
            match (&self.goto.plan, self.goto.queue.is_empty()) {
                (_, true) => vec!["no targets: click in the Fly tab's side view".into()],
                (None, false) => vec![format!(
                    "the targets have no plan: {}",
                    self.goto.refusal.as_deref().unwrap_or("not planned")
                )],
                (Some(_), false) => Vec::new(),
            }
        } else {
            self.designer
                .preview
                .problems()
                .into_iter()
                .map(|p| format!("the trajectory is infeasible: {p}"))
                .collect()
        };
        if why.is_empty() {
            why.extend(self.session.verdict.not_ready.iter().cloned());
        }
        if self.session.verdict.checked_at.is_none() && why.is_empty() {
            why.push("checking…".into());
        }
        if why.is_empty() && !self.gain_bounds_ready() {
            why.push(GAIN_BOUNDS_PENDING.into());
        }
        why
    }

    fn arm(&mut self) {
        if let Err(e) = std::fs::create_dir_all(&self.flights_dir) {
            self.flight.message = Some(format!(
                "cannot create the flights folder {}: {e}",
                self.flights_dir.display()
            ));
            return;
        }
        let mut goto = None;
        let armed = self
            .prepared(true)
            .map_err(|e| e.to_string())
            .and_then(|p| {
                goto = p.goto.clone().map(|g| (p.setup.vehicle.clone(), g));
                self.session.arm(p)
            });
        self.goto.flying = None;
        if let (Ok(()), Some((v, g))) = (&armed, &goto) {
            self.goto.armed(v, g);
        }
        self.flight.message = Some(match armed {
            Ok(()) => {
                self.tab = Tab::Fly;
                ARMED_MESSAGE.into()
            }
            Err(e) => format!("arm refused: {e}"),
        });
    }

    /// True when the gains being edited have their stable intervals (or none exist): a flight
    /// is armed only then, so that every gain edited in it is bounded by its interval.
    pub fn gain_bounds_ready(&self) -> bool {
        self.tuning.margins.bounds_ready(&self.tuning.edit)
    }

    /// Why the identification flight cannot be armed now; `None`: it can.
    pub fn identification_blocker(&self) -> Option<String> {
        if self.session.is_flying() {
            Some("a flight is running".into())
        } else if !self.gain_bounds_ready() {
            Some(GAIN_BOUNDS_PENDING.into())
        } else if self.session.alarm.is_some() {
            Some(ACKNOWLEDGE_FIRST.into())
        } else if !self.session.is_connected() {
            Some("connect the link first".into())
        } else {
            None
        }
    }

    /// Arms the identification's identification flight; the operator flies it from the Fly tab.
    pub fn arm_identification(&mut self) {
        if let Err(e) = std::fs::create_dir_all(&self.flights_dir) {
            self.identify.message = Some((
                false,
                format!(
                    "cannot create the flights folder {}: {e}",
                    self.flights_dir.display()
                ),
            ));
            return;
        }
        let prepared = match self.prepared_identification() {
            Ok(p) => p,
            Err(e) => {
                self.identify.message = Some((false, e.to_string()));
                return;
            }
        };
        if let Err(e) = ident::check_feasible(&self.vehicle, &prepared.setup.task) {
            self.identify.message = Some((false, e.to_string()));
            return;
        }
        let record = prepared.setup.record.as_ref().map(|(p, _)| p.clone());
        // What the result will be of: this vehicle, on this link (whatever is loaded later).
        let inputs = identify::Inputs {
            vehicle: self.vehicle.clone(),
            vehicle_source: self.vehicle_source(),
            choice: self.session.choice.clone(),
        };
        match self.session.arm(prepared) {
            Ok(()) => {
                self.identify.flying = Some(identify::Flying {
                    record,
                    ended_before: self.session.flights_ended,
                    inputs,
                });
                self.identify.message = None;
                self.identify.result = None;
                self.tab = Tab::Fly;
                self.flight.message = Some(ARMED_MESSAGE.into());
            }
            Err(e) => {
                self.identify.message = Some((false, format!("identification flight refused: {e}")))
            }
        }
    }

    /// After a poll: the identification flight has ended, so identify from its record.
    fn watch_identification(&mut self) {
        if self.identify.flying.is_none() || self.session.is_flying() {
            return;
        }
        let Some(flying) = self.identify.flying.take() else {
            return;
        };
        match &self.session.last_flight {
            Some(f) if self.session.flights_ended > flying.ended_before => {
                let failsafe = f
                    .report
                    .failsafe
                    .map(|e| format!("{} at t = {:.2} s", e.reason.as_str(), e.t));
                let record = f.record.clone().or(flying.record);
                match &f.record_error {
                    // The telemetry thread could not finish the record: it may be cut short.
                    Some(e) => {
                        self.identify.result = Some(Err(format!(
                            "the identification flight's record is incomplete ({e}): nothing identified"
                        )));
                    }
                    None => self
                        .identify
                        .flight_ended(record.as_deref(), failsafe, flying.inputs),
                }
            }
            _ => {
                self.identify.flying = None;
                self.identify.result = Some(Err(
                    "the identification flight ended abnormally: nothing identified".into(),
                ));
            }
        }
    }

    /// Writes accepted identified values and flies them from now on.
    fn accept_identified(
        &mut self,
        params: &pam_station::vehicle::IdentifiedParams,
        path: &std::path::Path,
    ) {
        match pam_station::station::identify::write_params(params, path) {
            Ok(()) => {
                self.use_identified = true;
                self.resolve_identified();
                let flown = self.identified.is_some();
                self.identify.message = Some((
                    flown,
                    if flown {
                        format!("wrote {}: flights fly its values", path.display())
                    } else {
                        format!(
                            "wrote {}, but flights do not fly it: {}",
                            path.display(),
                            self.identified_note.clone().unwrap_or_default()
                        )
                    },
                ));
            }
            Err(e) => self.identify.message = Some((false, e)),
        }
    }

    pub fn kill(&mut self) {
        if self.session.send(OperatorCommand::Kill) {
            self.killed_at = Some(Instant::now());
            self.flight.message = Some("KILL sent: motors cut".into());
        }
    }

    fn load_files(&mut self, vehicle: &str, gains: &str) {
        let vp = (!vehicle.trim().is_empty()).then(|| PathBuf::from(vehicle.trim()));
        let gp = (!gains.trim().is_empty()).then(|| PathBuf::from(gains.trim()));
        let result = (|| {
            let (v, vs) = load_vehicle(vp.as_deref())?;
            let (g, gs) = load_gains(gp.as_deref(), &v, &vs)?;
            Ok::<_, Fail>((v, vs, g, gs))
        })();
        match result {
            Ok((v, vs, g, gs)) => {
                let task = if v.link_count() == self.vehicle.link_count()
                    && v.arms.len() == self.vehicle.arms.len()
                {
                    self.designer.task()
                } else {
                    // A different arm layout: start from a still hover at the rest pose.
                    still_task(&v)
                };
                self.session.disconnect();
                self.session.set_calibration(station::load_calibration(
                    None,
                    &v,
                    vs.dir.as_deref(),
                ));
                self.designer = Designer::new(&v, &task);
                self.tuning = Tuning::new(g, self.tuning.mode, format!("{}-tuned.toml", v.name));
                self.vehicle_panel.message =
                    Some((true, format!("loaded {} and {}", vs.name, gs.name)));
                self.vehicle_file = vs.name;
                self.vehicle_text = vs.text;
                self.vehicle_dir = vs.dir;
                self.gains_file = gs.name;
                self.vehicle = v;
                self.session.reconnect = true;
                self.identify.result = None;
                self.resolve_identified();
                self.refresh_preview();
            }
            Err(e) => self.vehicle_panel.message = Some((false, e.to_string())),
        }
    }

    fn status_bar_ui(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            match self.session.latest.filter(|_| self.session.is_flying()) {
                Some(s) => {
                    // The flight's health so far, not this tick's: a late tick shows until the
                    // flight ends.
                    let text = format!(
                        "Loop {:.0} Hz · t {:.1} s · {} overruns · worst period error {:.0} µs · compute {:.0} µs",
                        DEFAULT_RATES.0, s.t, s.overruns, self.session.worst_period_error_us, s.compute_us
                    );
                    if s.overruns > 0 {
                        ui.colored_label(egui::Color32::from_rgb(220, 140, 0), text);
                    } else {
                        ui.label(text);
                    }
                }
                None => match &self.session.last_flight {
                    Some(f) => {
                        ui.label(format!(
                            "Loop: idle (last flight {} overruns, worst period error {:.0} µs)",
                            f.report.overruns,
                            f.report.period_error.max()
                        ));
                    }
                    None => {
                        ui.label("Loop: idle");
                    }
                },
            }
            ui.separator();
            if self.session.is_flying() {
                ui.label("Link: in the loop");
            } else if self.session.is_connected() {
                let h = &self.session.idle;
                ui.label(format!(
                    "Link: VTOL {} frames / {} errors, arm {} / {}",
                    h.vtol.frames, h.vtol.errors, h.arm.frames, h.arm.errors
                ));
            } else {
                ui.label("Link: disconnected");
            }
            ui.separator();
            match self.session.telemetry() {
                Some(t) => ui.label(format!(
                    "Telemetry drops: loop {} · viewer {} · plots {}",
                    t.loop_dropped, t.live_dropped, t.gui_dropped
                )),
                None => ui.label("Telemetry: none"),
            };
            ui.separator();
            ui.label(format!(
                "Frame {:.1} ms (median {:.1} ms; with painting {:.1} ms)",
                self.last_frame_us / 1e3,
                self.frame_us.quantile(0.5) / 1e3,
                self.frame_total_ms.last().copied().unwrap_or(0.0)
            ));
            if let Some(p) = &self.session.recording {
                ui.separator();
                // The file's name fits the bar; the whole path is on hover.
                let name = p.file_name().map_or_else(
                    || p.display().to_string(),
                    |n| n.to_string_lossy().into_owned(),
                );
                ui.label(format!("Recording {name}"))
                    .on_hover_text(p.display().to_string());
            }
        });
    }

    fn rerun_ui(&mut self, ui: &mut Ui) {
        ui.horizontal(|ui| {
            let flying = self.session.is_flying();
            if ui
                .add_enabled(flying, egui::Button::new("Rerun viewer"))
                .on_hover_text("Start the `rerun` viewer if it is installed, and stream this flight to it (loopback)")
                .on_disabled_hover_text("arm first: the viewer shows the current flight")
                .clicked()
            {
                // Starting a viewer is harmless when one already runs: it cannot bind the port
                // and exits; the stream goes to the running one.
                let spawned = pam_station::telemetry::spawn_viewer();
                let url = self.viewer_url.clone();
                self.viewer_message = Some(match self.session.attach_viewer(&url) {
                    Ok(()) => match spawned {
                        Ok(_) => (true, format!("streaming to {url}")),
                        Err(e) => (true, format!("streaming to {url}; {e}")),
                    },
                    Err(e) => (false, e),
                });
            }
            ui.add(egui::TextEdit::singleline(&mut self.viewer_url).desired_width(260.0))
                .accessible_name("Viewer address");
        });
        ui.add_enabled(
            !self.session.is_flying(),
            egui::Checkbox::new(&mut self.save_rrd, "Also save a Rerun recording (.rrd)"),
        )
        .on_hover_text(
            "The next flights write F.rrd beside their record F.rec, for Rerun's viewer: about \
             1 MB/s, where the compressed record (every tick, every digit) is about 0.23 MB/s. \
             The record alone is what Inspect and replay read.",
        );
        // Below the row and wrapped to the panel's width: a long error never widens the tab
        // and pushes the gains column off the window.
        if let Some((ok, m)) = &self.viewer_message {
            let color = if *ok {
                ui.visuals().text_color()
            } else {
                ui.visuals().error_fg_color
            };
            ui.add(egui::Label::new(RichText::new(m).color(color)).wrap());
        }
    }

    /// `--demo`: arms, takes off and starts the task, each command sent once and only when the
    /// loop can take it (the task starts from the unfold's hold). Nothing else ever commands a
    /// flight but the operator.
    fn demo_ui(&mut self) {
        use pam_station::flatness::SegmentKind;
        use pam_station::flight::Phase;
        let Some(step) = self.demo else {
            return;
        };
        let phase = self
            .session
            .latest
            .filter(|_| self.session.is_flying())
            .map(|s| s.phase);
        let next = match step {
            DemoStep::Arm if self.closing => DemoStep::Done,
            DemoStep::Arm if !self.session.is_flying() && self.not_ready().is_empty() => {
                if !matches!(self.session.choice, LinkChoice::Sim { .. }) {
                    self.flight.message =
                        Some("--demo flies the simulated vehicle only: arm by hand".into());
                    DemoStep::Done
                } else {
                    self.arm();
                    if self.session.is_flying() {
                        DemoStep::TakeOff
                    } else {
                        DemoStep::Done
                    }
                }
            }
            DemoStep::TakeOff if phase == Some(Phase::Armed) => {
                if self.session.send(OperatorCommand::TakeOff) {
                    DemoStep::StartTask
                } else {
                    step
                }
            }
            DemoStep::StartTask if phase == Some(Phase::Plan(SegmentKind::Unfold)) => {
                if self.session.send(OperatorCommand::StartTask) {
                    DemoStep::Done
                } else {
                    step
                }
            }
            // The flight ended (a kill, a failsafe) before the demo's next step: it is over.
            DemoStep::TakeOff | DemoStep::StartTask if !self.session.is_flying() => DemoStep::Done,
            _ => step,
        };
        self.demo = (next != DemoStep::Done).then_some(next);
    }

    /// Closing: the window never exits with a flight running. A close request in flight (the
    /// operator's first one is refused with a word; `--exit-after`'s deadline is not) lands the
    /// vehicle, or disarms it on the ground, once; the window then closes when the loop has
    /// disarmed and the record is finished, its summary written.
    fn close_ui(&mut self, ctx: &egui::Context) {
        let requested = ctx.input(|i| i.viewport().close_requested());
        let deadline = self.exit_at.is_some_and(|t| Instant::now() >= t);
        let flying = self.session.is_flying();
        if requested && flying {
            ctx.send_viewport_cmd(egui::ViewportCommand::CancelClose);
            if !self.close_warned && !deadline && !self.closing {
                self.close_warned = true;
                self.flight.message = Some(
                    "A flight is in progress: land and disarm before closing. Closing again lands the vehicle, and the window closes once it has disarmed."
                        .into(),
                );
                return;
            }
        }
        if (requested || deadline) && !self.closing {
            self.closing = true;
            if flying {
                self.flight.message = Some(
                    "Closing: landing; the window closes once the vehicle has disarmed.".into(),
                );
            }
        }
        if !self.closing {
            return;
        }
        if flying {
            // Land once (a full command queue is asked again next frame), then keep polling
            // the loop while it lands.
            if !self.land_sent {
                self.land_sent = self.session.send(OperatorCommand::Land);
            }
            ctx.request_repaint_after(Duration::from_millis(50));
        } else {
            ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        }
    }

    /// One frame of the whole window.
    pub fn ui(&mut self, ui: &mut Ui) {
        let started = Instant::now();
        if let Some(d) = self.stall_next_frame.take() {
            std::thread::sleep(d);
        }
        // The kill shortcut first, before any widget can take the key.
        if ui.ctx().input_mut(|i| i.consume_shortcut(&KILL_SHORTCUT)) {
            self.kill();
        }
        if self.designer.dirty {
            self.refresh_preview();
        }
        self.session.poll(&self.vehicle);
        self.flight.goto = self.goto.fly_queue;
        self.goto.follow(self.session.history.iter());
        self.watch_identification();
        if self.session.flights_ended != self.retention_at {
            // A flight ended: its record is complete; keep the folder under its size.
            self.retention_at = self.session.flights_ended;
            self.inspector.apply_retention(None);
            self.inspector.refresh_recent(true);
        }
        // The gains' analysis and stable intervals, whatever tab is open.
        self.tuning.update_margins(&self.session, &self.vehicle);
        // The flight the checks judge is built only when they are due (twice a second), not
        // every frame.
        if self.session.check_due(false) {
            let prepared = self.prepared(false).map_err(|e| e.to_string());
            self.session.check(&prepared, false);
        }
        self.demo_ui();
        // The answer to Arm is true while the rotors spool up, not for the rest of the flight.
        if self.flight.message.as_deref() == Some(ARMED_MESSAGE)
            && self.session.is_flying()
            && self
                .session
                .latest
                .is_some_and(|s| s.phase.airborne_control())
        {
            self.flight.message = None;
        }
        // The flight bar, then the alarm banners below it, so that they shift nothing in it.
        let why = self.not_ready();
        if self.top_bar_ui(ui, &why) {
            self.arm();
        }
        self.alarm_banners_ui(ui);
        egui::Panel::bottom("status").show(ui, |ui| self.status_bar_ui(ui));
        self.side_panel_ui(ui, &why);
        self.central_ui(ui);
        if self.session.is_flying() {
            // Live plots and banners follow the telemetry.
            ui.ctx()
                .request_repaint_after(Duration::from_millis(FLIGHT_REPAINT_MS));
        } else if self.session.is_connected() {
            // Idle costs nothing: the window repaints on input, and otherwise only as often as
            // the idle arming checks can change their verdict (a real vehicle's readings move
            // every 0.5 s; the simulated one stands still on the ground).
            let every = match self.session.choice {
                LinkChoice::Serial { .. } => 500,
                LinkChoice::Sim { .. } => IDLE_REPAINT_MS,
            };
            ui.ctx().request_repaint_after(Duration::from_millis(every));
        }
        self.close_ui(ui.ctx());
        let us = started.elapsed().as_secs_f64() * 1e6;
        self.last_frame_us = us;
        self.frame_us.record(us);
        self.frame_started = Some(started);
    }

    /// The flight bar: never scrolls, never moves. Row 1: the kill switch, the tabs, the phase,
    /// the spool-up; row 2: every flight control. True when Arm was asked for.
    fn top_bar_ui(&mut self, ui: &mut Ui, why: &[String]) -> bool {
        let mut armed = false;
        egui::Panel::top("top").show(ui, |ui| {
            ui.horizontal(|ui| {
                if kill_button_ui(ui, &self.session) {
                    self.kill();
                }
                ui.separator();
                for (tab, label) in [
                    (Tab::Design, "Design"),
                    (Tab::Fly, "Fly"),
                    (Tab::Inspect, "Inspect"),
                ] {
                    ui.selectable_value(&mut self.tab, tab, RichText::new(label).size(15.0));
                }
                ui.separator();
                banner_ui(ui, &self.session);
                if let Some(f) = flight_panel::spool_up_progress(&self.session) {
                    ui.add(
                        egui::ProgressBar::new(f as f32)
                            .desired_width(160.0)
                            .text(format!("spooling up {:.0} %", f * 100.0)),
                    );
                }
            });
            ui.horizontal(|ui| {
                armed =
                    flight_bar_ui(ui, &mut self.flight, &self.session, why) == FlightAction::Arm;
            });
        });
        armed
    }

    /// The red banners under the flight bar, across the window, until acknowledged: the last
    /// flight's alarm, and a divergence alarm in flight. They shift nothing in the bar.
    fn alarm_banners_ui(&mut self, ui: &mut Ui) {
        if let Some(alarm) = self.session.alarm.clone() {
            // Right under the top bar, across the window, until acknowledged.
            egui::Panel::top("alarm")
                .frame(egui::Frame::NONE.fill(ALARM_RED).inner_margin(6.0))
                .show(ui, |ui| {
                    if alarm_banner_ui(ui, &alarm) {
                        self.session.acknowledge();
                        self.session.verdict.checked_at = None;
                    }
                });
        }
        if let Some(alarm) = self.session.flight_alarm.clone() {
            // A divergence alarm in flight: the same red banner, until acknowledged.
            egui::Panel::top("flight-alarm")
                .frame(egui::Frame::NONE.fill(ALARM_RED).inner_margin(6.0))
                .show(ui, |ui| {
                    if flight_alarm_banner_ui(ui, &alarm) {
                        self.session.flight_alarm = None;
                    }
                });
        }
    }

    /// The left panel: the vehicle and its link, the identification, the readiness.
    fn side_panel_ui(&mut self, ui: &mut Ui, why: &[String]) {
        egui::Panel::left("vehicle")
            .default_size(340.0)
            .resizable(true)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| {
                    let telemetry = self.session.telemetry();
                    match vehicle_panel_ui(ui, &mut self.vehicle_panel, &self.session, telemetry) {
                        VehicleAction::None => {}
                        VehicleAction::Load { vehicle, gains } => self.load_files(&vehicle, &gains),
                        VehicleAction::Connect(choice) => {
                            self.session.choice = choice;
                            self.session.reconnect = true;
                            self.session.connect(&self.vehicle);
                            // A result from the last link is not this one's to accept.
                            self.identify.result = None;
                            self.resolve_identified();
                        }
                        VehicleAction::Disconnect => {
                            self.session.disconnect();
                        }
                    }
                    let blocker = self.identification_blocker();
                    let used = self.identified.as_ref().map(|u| u.source.name.clone());
                    match identify_ui(
                        ui,
                        &mut self.identify,
                        blocker.as_deref(),
                        used.as_deref(),
                        self.identified_note.as_deref(),
                        self.use_identified,
                        self.session.is_flying(),
                    ) {
                        IdentifyAction::None => {}
                        IdentifyAction::Arm => self.arm_identification(),
                        IdentifyAction::Accept(params, path) => {
                            self.accept_identified(&params, &path)
                        }
                        IdentifyAction::UseIdentified(on) => {
                            self.use_identified = on;
                            self.resolve_identified();
                        }
                    }
                    ui.separator();
                    readiness_ui(ui, &self.flight, &self.session, why);
                });
            });
    }

    /// The tab's own content: the designer, the flight's tuning and live plots, the inspector.
    fn central_ui(&mut self, ui: &mut Ui) {
        egui::CentralPanel::default_margins().show(ui, |ui| match self.tab {
            Tab::Design => {
                egui::ScrollArea::vertical().show(ui, |ui| {
                    ui.horizontal_top(|ui| {
                        ui.vertical(|ui| designer_ui(ui, &mut self.designer, &self.vehicle));
                        ui.add_space(16.0);
                        ui.vertical(|ui| drawing_ui(ui, &mut self.designer.preview, &self.vehicle));
                    });
                    ui.separator();
                    preview_ui(ui, &mut self.designer.preview, &self.vehicle);
                });
            }
            Tab::Fly => {
                self.rerun_ui(ui);
                egui::Panel::right("tuning")
                    .default_size(420.0)
                    .resizable(true)
                    .show(ui, |ui| {
                        egui::ScrollArea::vertical().show(ui, |ui| {
                            tuning_ui(ui, &mut self.tuning, &self.session, &self.vehicle);
                            ui.separator();
                            let task = self
                                .session
                                .flying_task()
                                .cloned()
                                .unwrap_or_else(|| self.designer.task());
                            tuning::step_test_ui(
                                ui,
                                &mut self.tuning.step,
                                &self.session,
                                &self.vehicle,
                                &task,
                                (&self.tuning.edit, self.tuning.margins.model),
                            );
                            ui.separator();
                            thrust_estimate_ui(
                                ui,
                                &mut self.session,
                                &self.flight_vehicle,
                                self.identified.is_some(),
                            );
                        });
                    });
                egui::CollapsingHeader::new("Click to fly: the side view and its targets")
                    .default_open(true)
                    .show(ui, |ui| self.click_to_fly_ui(ui));
                live_plots_ui(ui, &mut self.live, &self.session, &self.vehicle);
            }
            Tab::Inspect => inspector_ui(ui, &mut self.inspector),
        });
    }

    /// The Fly tab's side view, then the queue of targets under it.
    fn click_to_fly_ui(&mut self, ui: &mut Ui) {
        let flying = self.session.is_flying();
        let latest = self.session.latest.as_ref().filter(|_| flying);
        goto::side_view_ui(ui, &mut self.goto, latest, &self.flight_vehicle, &self.site);
        goto::queue_ui(ui, &mut self.goto, &self.flight_vehicle, &self.site, flying);
    }

    /// The frame-time statistics as a JSON object.
    pub fn frame_json(&self) -> String {
        let mut f = self.frame_total_ms.clone();
        f.sort_by(f64::total_cmp);
        let q = |p: f64| {
            f.get(((p * f.len() as f64) as usize).min(f.len().saturating_sub(1)))
                .copied()
                .unwrap_or(f64::NAN)
        };
        format!(
            "{{\"frames\": {}, \"frame_build_p50_ms\": {:.3}, \"frame_build_p99_ms\": {:.3}, \"frame_build_max_ms\": {:.3}, \"frame_cpu_p50_ms\": {:.3}, \"frame_cpu_p99_ms\": {:.3}, \"frame_cpu_max_ms\": {:.3}}}",
            self.frame_us.count(),
            self.frame_us.quantile(0.5) / 1e3,
            self.frame_us.quantile(0.99) / 1e3,
            self.frame_us.max() / 1e3,
            q(0.5),
            q(0.99),
            f.last().copied().unwrap_or(f64::NAN)
        )
    }
}

/// A task that holds the vehicle still in hover at its rest pose (for a newly loaded vehicle).
fn still_task(v: &Vehicle) -> pam_station::flatness::Trajectory {
    use pam_station::flatness::{Envelope, Form, Sinusoid, Trajectory};
    let s = |offset: f64| Sinusoid {
        offset,
        amplitude: 0.0,
        omega: 1.0,
        phase: 0.0,
    };
    Trajectory {
        name: "hover".into(),
        form: Form::Base,
        envelope: Envelope {
            ramp: 1.0,
            duration: 5.0,
        },
        x: s(0.0),
        z: s(-1.0),
        q: v.rest.q.iter().flatten().map(|q| s(*q)).collect(),
    }
}

impl eframe::App for StationApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        // The previous frame's whole CPU time: building the UI, tessellating, painting.
        if let Some(s) = frame.info().cpu_usage {
            if self.frame_total_ms.len() < 100_000 {
                self.frame_total_ms.push(f64::from(s) * 1e3);
            }
        }
        StationApp::ui(self, ui);
    }
    fn on_exit(&mut self, _gl: Option<&eframe::glow::Context>) {
        self.session.close();
        if self.frame_report {
            println!("{}", self.frame_json());
        }
    }
}

/// Opens the window.
pub fn run(args: GuiArgs) -> Result<(), Fail> {
    let app = StationApp::new(&args)?;
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("pam-station")
            .with_inner_size([1500.0, 900.0])
            .with_min_inner_size([900.0, 600.0]),
        ..Default::default()
    };
    eframe::run_native("pam-station", options, Box::new(|_cc| Ok(Box::new(app))))
        .map_err(|e| Fail::Runtime(format!("cannot open the window: {e} (is there a display? the command line works without one: pam-station --help)")))
}
