//! A flight as the operator asks for it, and the one way it becomes a flight.
//!
//! A [`FlightRequest`] says what to fly in the operator's words: the vehicle, its gains, the
//! task, the feed-forward mode, the link and state path, the identified values, the faults, the
//! record. [`prepare`] reads each file once, resolves the identified values and the joint
//! calibration, and derives the [`FlightSetup`] and its [`RecordMeta`] in one place. The
//! [`PreparedFlight`] it returns is checked ([`PreparedFlight::findings`]: readiness and the
//! closed loop's stability) and started ([`PreparedFlight::start`], or [`PreparedFlight::fly`]
//! for a flight flown to its end).
//!
//! Every front-end goes through it: `fly`, `compare`, `identify`, `replay`, `sweep` and the
//! window. A caller that already holds a file's contents (a window's edits, a record's copy, a
//! table that flies one vehicle many times) gives them as [`Input::Given`], with the name and
//! text the record keeps.

use super::identify::UsedIdentified;
use super::{
    connect, Connected, FlightOutcome, FlightSetup, LinkChoice, Pacing, PlanChecks, RecordMeta,
    RunningFlight, Source, StartFailed, StartOptions, StationError, DEFAULT_RATES,
};
use crate::flatness::{FeedForwardMode, Trajectory};
use crate::link::Plant;
use crate::vehicle::{Gains, JointCalibration, Site, Vehicle};
use std::path::PathBuf;

/// One of a flight's description files.
#[derive(Debug, Clone)]
pub enum Input<T> {
    /// Read this file; `None`: the default (the vehicle: [`super::DEFAULT_VEHICLE`]; the gains:
    /// the file the vehicle names, beside it; the site: [`super::DEFAULT_SITE`]).
    File(Option<PathBuf>),
    /// Already in memory, with the name and text the record keeps.
    Given(T, Source),
}

/// The task a flight flies.
#[derive(Debug, Clone)]
pub enum TaskInput {
    /// A preset name (`a`, `b`, `c`) or a trajectory file, with its oscillation time replaced by
    /// `duration` [s] when given (`--duration`).
    Named { spec: String, duration: Option<f64> },
    /// Already in memory (the window's designer, identification's excitation, a record).
    Given(Trajectory, Source),
    /// A `goto` flight: its transfers, planned by [`prepare`] on the station's model of the
    /// vehicle (identified values applied), then the hold at the last pose, which is the task.
    Goto(super::goto::GotoRequest),
}

/// Which identified values (`pam-station identify`) the station's model of the vehicle takes.
#[derive(Debug, Clone)]
pub enum IdentifiedInput {
    /// The vehicle's identified-parameters file, when present and identified on this same link
    /// (otherwise the vehicle file's values, with a warning).
    Auto,
    /// This file, whichever link it was identified on (a warning when another).
    File(PathBuf),
    /// The vehicle file's values.
    Off,
    /// Already loaded.
    Given(UsedIdentified),
}

/// The joints' calibration a serial flight needs (the simulator has none).
#[derive(Debug, Clone)]
pub enum JointsInput {
    /// This file, or the one the vehicle names (`None`), or the defaults with a warning.
    File(Option<PathBuf>),
    Given(Vec<JointCalibration>),
}

/// What the operator asks for. [`FlightRequest::new`] gives a command-line flight of the
/// default files; set what differs.
#[derive(Debug, Clone)]
pub struct FlightRequest {
    pub vehicle: Input<Vehicle>,
    pub gains: Input<Gains>,
    pub task: TaskInput,
    pub mode: FeedForwardMode,
    /// Which vehicle, and where its base's state comes from.
    pub link: LinkChoice,
    pub identified: IdentifiedInput,
    pub joints: JointsInput,
    pub site: Input<Site>,
    /// Injected faults as the operator wrote them (`KIND@T`, `docs/faults.md`): parsed against
    /// the vehicle, and kept as written in the record.
    pub faults: Vec<String>,
    /// Propeller and arm command rates [Hz].
    pub rates: (f64, f64),
    pub pacing: Pacing,
    /// Record the flight here (`F.rrd`: a Rerun recording and the text record `F.rec`; any
    /// other name: the text record only).
    pub record: Option<PathBuf>,
    /// Which front-end asks, when not the command line (the record's `station`).
    pub station: Option<String>,
    /// Stream to a live viewer at this address (`spawn`: start one on loopback).
    pub viewer: Option<String>,
    /// Which lags the commands lead; `None`: the link's default
    /// ([`LinkChoice::lag_compensation`]).
    pub lag_compensation: Option<crate::flight::LagCompensation>,
    /// Refuse to arm when the gains leave a closed-loop mode unstable in hover, on the link's
    /// model and state path (`fly`, `identify`, the window). `compare` and `sweep` fly the
    /// published gains as the paper did, without it.
    pub stability_check: bool,
    /// How the loop runs: its clock, time limit, autostart, readiness wait, live samples,
    /// headlessness, thrust estimate and replay schedule. Its `faults`, `stability_check`,
    /// `lag_compensation` and `plant_vehicle` are derived by [`prepare`] from the fields above.
    pub run: StartOptions,
}

impl FlightRequest {
    /// A flight of `task` in `mode` over `link`, of the default vehicle with the gains it names,
    /// its identified values when they exist for this link, the lab's site, the paper's rates,
    /// the stability check on, no record, no faults.
    pub fn new(task: TaskInput, mode: FeedForwardMode, link: LinkChoice) -> Self {
        Self {
            vehicle: Input::File(None),
            gains: Input::File(None),
            task,
            mode,
            link,
            identified: IdentifiedInput::Auto,
            joints: JointsInput::File(None),
            site: Input::File(None),
            faults: Vec::new(),
            rates: DEFAULT_RATES,
            pacing: Pacing::default(),
            record: None,
            station: None,
            viewer: None,
            lag_compensation: None,
            stability_check: true,
            run: StartOptions::default(),
        }
    }
}

/// A flight ready to be checked and started: every file read, every value resolved.
#[derive(Debug, Clone)]
pub struct PreparedFlight {
    /// What the loop flies: the station's model of the vehicle (identified values applied),
    /// the gains, the task, the site, the rates and the record with its metadata.
    pub setup: FlightSetup,
    pub mode: FeedForwardMode,
    /// The loop's options, faults, stability check and lag compensation resolved.
    pub options: StartOptions,
    pub choice: LinkChoice,
    /// The vehicle as built (its file's values): what the link opens and the simulator flies.
    pub plant: Vehicle,
    /// The vehicle file as read (its folder holds the calibration and identified files).
    pub vehicle_source: Source,
    /// The joints' calibration the serial link needs (empty for the simulator).
    pub joints: Vec<JointCalibration>,
    /// The identified values the station's model took, if any.
    pub identified: Option<UsedIdentified>,
    /// What the operator should know before it flies (a calibration's defaults, an identified
    /// file of another link, …).
    pub warnings: Vec<String>,
    /// The files a refusal to arm comes from, in words: "trajectory T, gains G, site S".
    pub inputs: String,
    /// A `goto` flight's plan ([`TaskInput::Goto`]), on the station's model: what flies.
    pub goto: Option<super::goto::GotoPlan>,
}

fn bad(msg: String) -> StationError {
    StationError::BadInput(msg)
}

/// A request's description files, each read once, with the sources the record keeps.
struct Files {
    /// The vehicle as its file describes it (the plant).
    plant: Vehicle,
    vehicle: Source,
    gains: (Gains, Source),
    task: LoadedTask,
    site: (Site, Source),
}

/// The task as read: a trajectory, or a goto that waits for the station's model to be planned.
enum LoadedTask {
    Task(Trajectory, Source),
    Goto(super::goto::GotoRequest),
}

impl Files {
    fn load(
        vehicle: Input<Vehicle>,
        gains: Input<Gains>,
        task: TaskInput,
        site: Input<Site>,
    ) -> Result<Self, StationError> {
        let (plant, vehicle) = match vehicle {
            Input::File(path) => super::load_vehicle(path.as_deref())?,
            Input::Given(v, s) => (v, s),
        };
        let gains = match gains {
            Input::File(path) => super::load_gains(path.as_deref(), &plant, &vehicle)?,
            Input::Given(g, s) => (g, s),
        };
        let task = match task {
            TaskInput::Named { spec, duration } => {
                let (mut t, s) = super::load_trajectory(&spec, &plant)?;
                if let Some(d) = duration {
                    t = t
                        .with_duration(d)
                        .map_err(|e| bad(format!("--duration: {e}")))?;
                }
                LoadedTask::Task(t, s)
            }
            TaskInput::Given(t, s) => LoadedTask::Task(t, s),
            TaskInput::Goto(g) => LoadedTask::Goto(g),
        };
        let site = match site {
            Input::File(path) => super::assets::load_site_source(path.as_deref())?,
            Input::Given(s, source) => (s, source),
        };
        Ok(Self {
            plant,
            vehicle,
            gains,
            task,
            site,
        })
    }

    /// The identified values the station's model takes (warnings for a file of another link).
    fn identified(
        &self,
        input: IdentifiedInput,
        choice: &LinkChoice,
        warnings: &mut Vec<String>,
    ) -> Result<Option<UsedIdentified>, StationError> {
        let explicit = match input {
            IdentifiedInput::Off => return Ok(None),
            IdentifiedInput::Given(u) => return Ok(Some(u)),
            IdentifiedInput::Auto => None,
            IdentifiedInput::File(p) => Some(p),
        };
        super::identify::for_flight(
            &self.plant,
            &self.vehicle,
            explicit.as_deref(),
            false,
            &super::identify::link_source(choice),
            warnings,
        )
    }

    /// The joints' calibration a serial link needs (a warning when the defaults stand in).
    fn joints(
        &self,
        input: JointsInput,
        choice: &LinkChoice,
        warnings: &mut Vec<String>,
    ) -> Result<Vec<JointCalibration>, StationError> {
        Ok(match (choice, input) {
            (LinkChoice::Sim { .. }, _) => Vec::new(),
            (LinkChoice::Serial { .. }, JointsInput::Given(j)) => j,
            (LinkChoice::Serial { .. }, JointsInput::File(path)) => {
                let dir = self.vehicle.dir.as_deref();
                let cal = super::load_calibration(path.as_deref(), &self.plant, dir)?;
                warnings.extend(cal.warning);
                cal.joints
            }
        })
    }
}

/// The faults as written, parsed against `vehicle`; over serial only those the link can inject.
fn parse_faults(
    faults: &[String],
    vehicle: &Vehicle,
    choice: &LinkChoice,
) -> Result<Vec<(f64, crate::link::FaultKind)>, StationError> {
    let parsed = faults
        .iter()
        .map(|f| super::parse_fault(f, vehicle))
        .collect::<Result<Vec<_>, _>>()?;
    if matches!(choice, LinkChoice::Serial { .. })
        && parsed
            .iter()
            .any(|(_, k)| !super::faults::injectable_over_serial(*k))
    {
        return Err(bad(
            "--fault: over a serial link only kill and loop-panic can be injected here".into(),
        ));
    }
    Ok(parsed)
}

/// Reads each of `request`'s files once, resolves the identified values and the joint
/// calibration, and derives the flight's setup and record metadata.
pub fn prepare(request: FlightRequest) -> Result<PreparedFlight, StationError> {
    let FlightRequest {
        vehicle,
        gains,
        task,
        mode,
        link: choice,
        identified,
        joints,
        site,
        faults,
        rates,
        pacing,
        record,
        station,
        viewer,
        lag_compensation,
        stability_check,
        run,
    } = request;
    // The site's file (when the operator named one) and its name in a refusal.
    let (site_file, site_name) = match &site {
        Input::File(Some(p)) => (Some(p.clone()), p.display().to_string()),
        Input::File(None) => (None, super::DEFAULT_SITE.to_string()),
        Input::Given(_, s) => (None, s.name.clone()),
    };
    let calibration_file = match &joints {
        JointsInput::File(p) => p.clone(),
        JointsInput::Given(_) => None,
    };
    let files = Files::load(vehicle, gains, task, site)?;
    let mut warnings = Vec::new();
    let identified = files.identified(identified, &choice, &mut warnings)?;
    let joints = files.joints(joints, &choice, &mut warnings)?;
    if let Some(path) = &record {
        // The record is written over whatever is at its path: never over one of the inputs.
        let task_file = match &files.task {
            LoadedTask::Task(_, s) => Some(s.name.clone()),
            LoadedTask::Goto(g) => g.file.clone(),
        };
        let mut inputs: Vec<PathBuf> = [files.vehicle.name.clone(), files.gains.1.name.clone()]
            .into_iter()
            .chain(task_file)
            .map(PathBuf::from)
            .collect();
        inputs.extend(identified.as_ref().map(|u| PathBuf::from(&u.source.name)));
        inputs.extend(site_file);
        inputs.extend(calibration_file);
        for out in [path.clone(), super::text_record_path(path)] {
            super::refuse_overwrite("--record", &out, &inputs)?;
        }
    }
    let parsed_faults = parse_faults(&faults, &files.plant, &choice)?;
    let Files {
        plant,
        vehicle: vehicle_source,
        gains: (gains, gains_source),
        task,
        site: (site, site_source),
    } = files;
    // The station's model of the vehicle takes the identified values; the plant keeps its own.
    let model = match &identified {
        Some(u) => u.params.apply(&plant),
        None => plant.clone(),
    };
    // A goto is planned on that model: its transfers end where the model puts the target.
    let mut goto_meta = None;
    let (task, task_source, goto) = match task {
        LoadedTask::Task(t, s) => (t, s, None),
        LoadedTask::Goto(g) => {
            let plan = g.plan(&model, &site)?;
            goto_meta = Some((g.from, super::goto::waypoints_toml(&g.waypoints)));
            let name = g
                .file
                .clone()
                .unwrap_or_else(|| "the goto's final hold".into());
            let source = Source::in_memory(&name);
            (plan.flight.task().clone(), source, Some(plan))
        }
    };
    let inputs = format!(
        "trajectory {}, gains {}, site {site_name}",
        task_source.name, gains_source.name
    );
    let meta = record.as_ref().map(|_| {
        let mut meta = RecordMeta::for_flight(
            &task,
            mode,
            &choice,
            [&vehicle_source, &gains_source, &task_source]
                .map(|s| (s.name.clone(), s.text.clone())),
            identified
                .as_ref()
                .map(|u| (u.source.name.clone(), u.source.text.clone())),
        );
        meta.vtol_rate_hz = rates.0;
        meta.faults = faults;
        meta.station = station;
        meta.goto = goto_meta;
        meta.site = Some((site_source.name.clone(), site.to_toml()));
        meta
    });
    let mut setup = FlightSetup::new(model, gains, task, site);
    setup.rates = rates;
    setup.pacing = pacing;
    setup.viewer = viewer;
    setup.record = record.zip(meta);
    setup.goto = goto.as_ref().map(|p| p.transfers.clone());
    let replaying = !run.schedule.is_empty();
    let options = StartOptions {
        faults: parsed_faults
            .into_iter()
            // A replay's kill is an operator command: its schedule has it at its tick.
            .filter(|(_, k)| !(replaying && *k == crate::link::FaultKind::Kill))
            .collect(),
        stability_check: stability_check.then(|| choice.analysis_model()),
        lag_compensation: lag_compensation.unwrap_or_else(|| choice.lag_compensation()),
        plant_vehicle: identified.is_some().then(|| plant.clone()),
        ..run
    };
    Ok(PreparedFlight {
        setup,
        mode,
        options,
        choice,
        plant,
        vehicle_source,
        joints,
        identified,
        warnings,
        inputs,
        goto,
    })
}

impl PreparedFlight {
    /// Opens the link the request chose, for the vehicle as built.
    pub fn connect(&self) -> Result<Connected, StationError> {
        connect(&self.choice, &self.plant, &self.joints)
    }

    /// Why the vehicle may not arm now, from `link`'s latest readings (nothing waits): the
    /// arming checks, then the closed loop's stability refusal. Empty: it may arm. `cache`
    /// keeps the plan's sweep between checks of the same flight.
    pub fn findings<P: Plant>(
        &self,
        link: &mut P,
        cache: &mut Option<PlanChecks>,
    ) -> Result<Vec<String>, StationError> {
        let r = super::readiness_cached(
            &self.setup,
            self.mode,
            link,
            std::time::Duration::ZERO,
            cache,
        )?;
        Ok(self.refusals(r.not_ready))
    }

    /// `not_ready` with the closed loop's stability refusal added, when the request asked for it.
    pub(super) fn refusals(&self, not_ready: Vec<String>) -> Vec<String> {
        super::stability::arming_findings(
            not_ready,
            &self.setup,
            self.options.plant_vehicle.as_ref(),
            self.options.stability_check,
        )
    }

    /// Checks and starts the flight on `link` (see [`super::run::start`]).
    pub fn start<P: Plant + 'static>(self, link: P) -> Result<RunningFlight, StartFailed<P>> {
        super::run::start(self, link)
    }

    /// Connects, flies to the end and gives the outcome (the command line's flight).
    pub fn fly(self) -> Result<FlightOutcome, StationError> {
        let connected = self.connect()?;
        self.fly_on(connected.link)
    }

    /// Flies on `link` to the end (a caller that opened its own link: a table, a sweep).
    pub fn fly_on<P: Plant + 'static>(self, link: P) -> Result<FlightOutcome, StationError> {
        self.start(link).map_err(|f| f.error)?.finish()
    }

    /// "online thrust estimate on, lag compensation servo": what the station adds to the
    /// paper's controller in this flight.
    pub fn compensation(&self) -> String {
        format!(
            "online thrust estimate {}, lag compensation {}",
            super::on_off(self.options.thrust_estimator),
            self.options.lag_compensation
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{FaultKind, StatePath};
    use crate::sim::{Imperfections, ModelKind};
    use crate::vehicle::{IdentifiedArm, IdentifiedLink, IdentifiedParams};

    fn sim(model: ModelKind) -> LinkChoice {
        LinkChoice::Sim {
            model,
            seed: 1,
            state: StatePath::Sim,
            without: Imperfections::default(),
            physics_rate: None,
        }
    }

    fn serial() -> LinkChoice {
        LinkChoice::Serial {
            vtol: "/dev/null".into(),
            vtol_aux: None,
            arm: "/dev/null".into(),
            mocap: None,
            truth: None,
        }
    }

    fn named(spec: &str, duration: Option<f64>) -> TaskInput {
        TaskInput::Named {
            spec: spec.into(),
            duration,
        }
    }

    /// Identified values 10 % heavier than the file's, the attachment 2 cm below P0.
    fn heavier(vehicle: &Vehicle) -> UsedIdentified {
        let params = IdentifiedParams {
            vehicle: vehicle.name.clone(),
            source: "sim ideal seed 1".into(),
            date: "2026-12-25T00:00:00Z".into(),
            total_mass_kg: 1.1 * vehicle.total_mass(),
            total_mass_std_kg: 1e-4,
            condition_number: 1.2,
            arms: vehicle
                .arms
                .iter()
                .map(|a| IdentifiedArm {
                    attachment_m: [0.0, 0.02],
                    attachment_std_m: [1e-4; 2],
                    links: a
                        .links
                        .iter()
                        .map(|l| IdentifiedLink {
                            mass_kg: l.mass,
                            first_moment_kg_m: [0.0, l.mass * 0.1],
                            first_moment_std_kg_m: [1e-5; 2],
                        })
                        .collect(),
                })
                .collect(),
        };
        let text = params.to_toml().unwrap_or_default();
        UsedIdentified {
            params,
            source: Source {
                name: "heavier.toml".into(),
                dir: None,
                text,
            },
        }
    }

    #[test]
    fn identified_values_go_to_the_stations_model_and_the_record_not_to_the_plant() {
        let mut r = FlightRequest::new(
            named("b", None),
            FeedForwardMode::Dynamic,
            sim(ModelKind::Ideal),
        );
        let (file, _) = super::super::load_vehicle(None).expect("the paper's vehicle");
        let used = heavier(&file);
        r.identified = IdentifiedInput::Given(used.clone());
        r.record = Some("/tmp/never-written.rec".into());
        let p = prepare(r).expect("prepared");
        // The plant is the file's, what the link opens; the loop flies the identified model.
        assert_eq!(p.plant, file);
        assert_eq!(p.setup.vehicle, used.params.apply(&file));
        let heavier_by = p.setup.vehicle.total_mass() / file.total_mass();
        assert!((heavier_by - 1.1).abs() < 1e-9, "{heavier_by}");
        // The stability check's plant is the vehicle as built.
        assert_eq!(p.options.plant_vehicle.as_ref(), Some(&file));
        let meta = &p.setup.record.as_ref().expect("recorded").1;
        assert_eq!(
            meta.identified.as_ref().map(|(n, _)| n.as_str()),
            Some("heavier.toml")
        );
        // The record keeps the vehicle file as written, not the identified one.
        assert!(meta.vehicle_text.contains("paper"), "{}", meta.vehicle_file);
        assert_eq!(meta.trajectory, "b");
    }

    #[test]
    fn the_link_chooses_the_lag_compensation_unless_the_request_does() {
        let p = |model, lag| {
            let mut r = FlightRequest::new(named("b", None), FeedForwardMode::Dynamic, sim(model));
            r.identified = IdentifiedInput::Off;
            r.lag_compensation = lag;
            prepare(r).expect("prepared").options.lag_compensation
        };
        use crate::flight::{LagCompensation, LAG_COMPENSATION_DEFAULT};
        assert_eq!(p(ModelKind::Ideal, None), LagCompensation::NONE);
        assert_eq!(p(ModelKind::Realistic, None), LAG_COMPENSATION_DEFAULT);
        assert_eq!(
            p(ModelKind::Realistic, Some(LagCompensation::NONE)),
            LagCompensation::NONE
        );
    }

    #[test]
    fn faults_are_parsed_once_kept_as_written_and_a_replays_kill_is_its_schedules() {
        let mut r = FlightRequest::new(
            named("c", Some(4.0)),
            FeedForwardMode::Static,
            sim(ModelKind::Ideal),
        );
        r.identified = IdentifiedInput::Off;
        r.faults = vec!["kill@9".into(), "state-freeze@2.5".into()];
        r.record = Some("/tmp/never-written.rec".into());
        let p = prepare(r.clone()).expect("prepared");
        assert_eq!(p.setup.task.envelope.duration, 4.0, "--duration applied");
        assert_eq!(p.options.faults.len(), 2);
        let meta = &p.setup.record.as_ref().expect("recorded").1;
        assert_eq!(meta.faults, ["kill@9", "state-freeze@2.5"]);
        // A replay: the kill is an operator command in the schedule, not a fault to inject.
        r.run.schedule = vec![(0, crate::flight::OperatorCommand::Fly)];
        let replay = prepare(r).expect("prepared");
        assert_eq!(
            replay
                .options
                .faults
                .iter()
                .map(|(t, k)| (*t, *k))
                .collect::<Vec<_>>(),
            [(2.5, FaultKind::StateFreeze)]
        );
        let meta = &replay.setup.record.as_ref().expect("recorded").1;
        assert_eq!(meta.faults.len(), 2, "the record keeps both as written");
    }

    #[test]
    fn bad_inputs_are_refused_naming_what_is_wrong() {
        let refused = |r: FlightRequest| prepare(r).expect_err("refused").to_string();
        let base = || {
            FlightRequest::new(
                named("b", None),
                FeedForwardMode::Dynamic,
                sim(ModelKind::Ideal),
            )
        };
        let mut r = base();
        r.faults = vec!["stuck-rotor:9@3".into()];
        let e = refused(r);
        assert!(e.contains("--fault stuck-rotor:9@3"), "{e}");
        let mut r = base();
        r.task = named("no-such-trajectory.toml", None);
        let e = refused(r);
        assert!(e.contains("no-such-trajectory.toml"), "{e}");
        let mut r = base();
        r.task = named("b", Some(-1.0));
        let e = refused(r);
        assert!(e.contains("--duration"), "{e}");
        // Over serial only what the link can inject.
        let mut r = FlightRequest::new(named("b", None), FeedForwardMode::Dynamic, serial());
        r.identified = IdentifiedInput::Off;
        r.faults = vec!["state-freeze@2".into()];
        let e = refused(r);
        assert!(
            e.contains("over a serial link only kill and loop-panic"),
            "{e}"
        );
    }
}
