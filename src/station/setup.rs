//! What one flight is: the vehicle, its gains, the task, the site, the rates, and where it is
//! recorded, with the metadata that reproduces it.

use crate::flatness::transfer::Transfer;
use crate::flatness::{FeedForwardMode, Plan, PlanError, Pose, Trajectory};
use crate::link::StatePath;
use crate::sim::ModelKind;
use crate::telemetry::Record;
use crate::vehicle::{Gains, Site, Vehicle};
use std::path::{Path, PathBuf};

/// One flight, ready to be checked and started. [`FlightSetup::new`] builds one.
#[derive(Debug, Clone)]
pub struct FlightSetup {
    pub vehicle: Vehicle,
    pub gains: Gains,
    pub task: Trajectory,
    pub site: Site,
    /// Propeller and arm command rates [Hz] (CONVENTIONS §2: 500 and 250).
    pub rates: (f64, f64),
    /// Write the flight record here: `F.rrd` gets a Rerun recording and the text record `F.rec`
    /// beside it; any other name the text record only.
    pub record: Option<(PathBuf, RecordMeta)>,
    /// Stream to a live viewer at this address (`spawn`: start one on loopback).
    pub viewer: Option<String>,
    /// How briskly the flight gets to its task and back: the plan's transitions and the time
    /// on the ground before take-off and after touchdown. The default everywhere but a sweep
    /// file's `[pacing]` (`docs/sweeps.md`).
    pub pacing: Pacing,
    /// A `goto` flight's transfers, flown in place of the task (`goto --fly`): from the first
    /// transfer's start, each rest to rest, then [`crate::flatness::transfer::HOLD_S`] of hold
    /// at the last pose (the task, then, is that hold). `None`: the task's flight.
    pub goto: Option<Vec<Transfer>>,
}

impl FlightSetup {
    /// A flight of `task` on `vehicle` with `gains` in `site`: the paper's rates, no record,
    /// no viewer, the default pacing. The one constructor outside tests; set what differs.
    pub fn new(vehicle: Vehicle, gains: Gains, task: Trajectory, site: Site) -> Self {
        Self {
            vehicle,
            gains,
            task,
            site,
            rates: DEFAULT_RATES,
            record: None,
            viewer: None,
            pacing: Pacing::default(),
            goto: None,
        }
    }

    /// The whole flight from `ground`: take-off, the task (or the goto's transfers and hold),
    /// landing, paced by [`FlightSetup::pacing`].
    pub fn plan(&self, ground: &Pose) -> Result<Plan, PlanError> {
        match &self.goto {
            Some(transfers) => match transfers.first() {
                Some(first) => crate::flatness::transfer::flight_plan(
                    &self.vehicle,
                    ground,
                    &first.from,
                    transfers,
                    &self.pacing.plan,
                ),
                None => Err(PlanError::NoTransfer),
            },
            None => Plan::flight(&self.vehicle, self.task.clone(), ground, &self.pacing.plan),
        }
    }
}

/// The parts of a whole flight around its task that a study may shorten: the transitions of
/// the plan (take-off, unfolding, hover, folding, landing) and the idle time on the ground.
/// The task itself, its ramps and every check are the same whatever the pacing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pacing {
    pub plan: crate::flatness::PlanParams,
    /// Rotors idle after arming before take-off [s] (`FlightConfig::spool_up`).
    pub spool_up: f64,
    /// Disarm this long after touchdown [s] (`FlightConfig::auto_disarm`).
    pub auto_disarm: f64,
}

impl Pacing {
    /// The fields as a sweep file's `[pacing]` names them, in the order of
    /// [`Pacing::values`].
    pub const NAMES: [&'static str; 7] = [
        "climb_speed",
        "speed",
        "arm_rate",
        "hover",
        "min_segment",
        "spool_up",
        "auto_disarm",
    ];

    /// Every field, in the order of [`Pacing::NAMES`].
    pub fn values(&self) -> [f64; 7] {
        let p = &self.plan;
        [
            p.climb_speed,
            p.speed,
            p.arm_rate,
            p.hover,
            p.min_segment,
            self.spool_up,
            self.auto_disarm,
        ]
    }

    /// Every field to set, in the order of [`Pacing::NAMES`].
    pub fn values_mut(&mut self) -> [&mut f64; 7] {
        let p = &mut self.plan;
        [
            &mut p.climb_speed,
            &mut p.speed,
            &mut p.arm_rate,
            &mut p.hover,
            &mut p.min_segment,
            &mut self.spool_up,
            &mut self.auto_disarm,
        ]
    }
}

impl Default for Pacing {
    /// A first flight's: [`crate::flatness::PlanParams::default`] and the loop's defaults.
    fn default() -> Self {
        let config = crate::flight::FlightConfig::default();
        Self {
            plan: crate::flatness::PlanParams::default(),
            spool_up: config.spool_up,
            auto_disarm: config.auto_disarm,
        }
    }
}

/// The propeller and arm command rates of CONVENTIONS §2 [Hz].
pub const DEFAULT_RATES: (f64, f64) = (500.0, 250.0);

/// The slowest rate a `--rate`, `--vtol-rate` or `--arm-rate` (or a record's) may ask for [Hz].
pub const MIN_RATE_HZ: f64 = 1.0;
/// The fastest: 2 kHz, four times the paper's 500 Hz loop (`docs/safety.md`).
pub const MAX_RATE_HZ: f64 = 2000.0;

/// Which vehicle flew.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkKind {
    /// The in-process simulated vehicle.
    Sim,
    /// Serial ports: the hardware or the HIL simulator.
    Serial,
}

impl LinkKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            LinkKind::Sim => "sim",
            LinkKind::Serial => "serial",
        }
    }
}

/// A record's metadata: what is needed to reproduce the flight (`docs/telemetry.md`).
///
/// Written by [`RecordMeta::pairs`] as `# key: value` lines, in this order, and read back by
/// [`RecordedMeta::from_record`]. The record writer adds `software` and `date` itself.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordMeta {
    /// The trajectory's name.
    pub trajectory: String,
    /// Oscillation time at full amplitude [s].
    pub duration_s: f64,
    pub feedforward: FeedForwardMode,
    pub link: LinkKind,
    /// The simulation model; `None` for hardware.
    pub model: Option<ModelKind>,
    /// The realistic model's seed; `None` for hardware.
    pub seed: Option<u64>,
    pub state: StatePath,
    /// Propeller command rate [Hz].
    pub vtol_rate_hz: f64,
    /// The injected faults, as given (`KIND@T`).
    pub faults: Vec<String>,
    pub vehicle_file: String,
    pub vehicle_text: String,
    pub gains_file: String,
    pub gains_text: String,
    pub trajectory_file: String,
    pub trajectory_text: String,
    /// Which front-end flew it, when not the command line (`gui`).
    pub station: Option<String>,
    /// The realistic model's imperfections switched off (`--without`), comma-separated; empty
    /// when none (then the record has no such line).
    pub without: String,
    /// The identified-parameters file the flight applied to the vehicle (`pam-station
    /// identify`): its name and text; `None` when it flew the vehicle file's values (the record
    /// then says `identified_file: none`).
    pub identified: Option<(String, String)>,
    /// The simulated vehicle's physics rate [Hz]; `None`: the flight's default for its state
    /// path ([`super::connect::flight_physics_rate`]). Written for simulated flights only.
    pub physics_rate_hz: Option<f64>,
    /// A goto flight's hover P0 [m] and its waypoint file ([`super::goto::waypoints_toml`]).
    pub goto: Option<([f64; 2], String)>,
    /// The site flown in (its geofence): its file's name and text; `None` in records from
    /// before 2026-12-25, which a replay flies in the lab's.
    pub site: Option<(String, String)>,
}

/// The metadata keys, as written in a record.
pub mod key {
    pub const TRAJECTORY: &str = "trajectory";
    pub const DURATION: &str = "duration_s";
    pub const FEEDFORWARD: &str = "feedforward";
    pub const LINK: &str = "link";
    pub const MODEL: &str = "model";
    pub const SEED: &str = "seed";
    pub const STATE: &str = "state";
    pub const VTOL_RATE: &str = "vtol_rate_hz";
    pub const FAULTS: &str = "faults";
    pub const VEHICLE_FILE: &str = "vehicle_file";
    pub const VEHICLE: &str = "vehicle";
    pub const GAINS_FILE: &str = "gains_file";
    pub const GAINS: &str = "gains";
    pub const TRAJECTORY_FILE: &str = "trajectory_file";
    pub const TRAJECTORY_TEXT: &str = "trajectory_text";
    pub const STATION: &str = "station";
    pub const WITHOUT: &str = "without";
    /// `on` or `off`: whether the online thrust estimate corrected the thrust feed-forward
    /// (absent in older records, which flew without it).
    pub const THRUST_ESTIMATOR: &str = "thrust_estimator";
    /// `none`, `all` or the parts (`servo,rotor,latency`) the commands led (absent in older
    /// records, which flew without it).
    pub const LAG_COMPENSATION: &str = "lag_compensation";
    /// The simulated vehicle's physics rate [Hz] (absent in older records, which stepped at
    /// 1 kHz).
    pub const PHYSICS_RATE: &str = "physics_rate_hz";
    /// A goto flight's hover P0 `x z` [m] and its waypoint file (`goto --waypoints`'s format),
    /// from which `replay` plans its transfers again.
    pub const GOTO_FROM: &str = "goto_from";
    pub const GOTO: &str = "goto";
    /// The site's file and its text (the geofence the flight was checked and flown in).
    pub const SITE_FILE: &str = "site_file";
    pub const SITE: &str = "site";
    pub const IDENTIFIED_FILE: &str = "identified_file";
    pub const IDENTIFIED: &str = "identified";
    /// Written by the record writer itself.
    pub const SOFTWARE: &str = "software";
    pub const DATE: &str = "date";
}

/// What a record says of its flight, read back leniently: a field the record lacks (an older
/// record, or another tool's) reads as `None`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordedMeta {
    pub trajectory: Option<String>,
    pub feedforward: Option<String>,
    pub link: Option<String>,
    pub model: Option<String>,
    pub seed: Option<String>,
    pub state: Option<String>,
    pub software: Option<String>,
    pub date: Option<String>,
    pub station: Option<String>,
    pub without: Option<String>,
    pub thrust_estimator: Option<String>,
    pub lag_compensation: Option<String>,
}

impl RecordedMeta {
    /// What `record` says of its flight.
    pub fn from_record(record: &Record) -> Self {
        let get = |k: &str| record.meta(k).map(str::to_string);
        RecordedMeta {
            trajectory: get(key::TRAJECTORY),
            feedforward: get(key::FEEDFORWARD),
            link: get(key::LINK),
            model: get(key::MODEL),
            seed: get(key::SEED),
            state: get(key::STATE),
            software: get(key::SOFTWARE),
            date: get(key::DATE),
            station: get(key::STATION),
            without: get(key::WITHOUT),
            thrust_estimator: get(key::THRUST_ESTIMATOR),
            lag_compensation: get(key::LAG_COMPENSATION),
        }
    }

    /// The online thrust estimate's switch at the start (`on`, `off`); a record from before the
    /// key existed flew without it.
    pub fn thrust_estimator_or_before(&self) -> &str {
        self.thrust_estimator.as_deref().unwrap_or("off")
    }

    /// The lag compensation flown (`none`, `servo`, …); a record from before the key existed
    /// flew without it.
    pub fn lag_compensation_or_before(&self) -> &str {
        self.lag_compensation.as_deref().unwrap_or("none")
    }

    /// The model, or `serial` for a flight over the serial links (as `fly --json` names it).
    pub fn model_or_link(&self) -> &str {
        if self.link.as_deref() == Some("serial") {
            "serial"
        } else {
            self.model.as_deref().unwrap_or("?")
        }
    }
}

/// A file as a record keeps it: its name (or a description, such as "(the GUI's designer)")
/// and its text.
pub type NamedText = (String, String);

impl RecordMeta {
    /// The metadata of a flight of `task` in `mode` over `choice`: the link, model, seed,
    /// state path, imperfections and physics rate from the choice; the vehicle, gains and
    /// trajectory as given (`files`), and the identified values applied, if any. No faults, no
    /// station tag, the paper's 500 Hz: the caller sets what differs. The one constructor
    /// outside tests.
    pub fn for_flight(
        task: &Trajectory,
        mode: FeedForwardMode,
        choice: &super::LinkChoice,
        [vehicle, gains, trajectory]: [NamedText; 3],
        identified: Option<NamedText>,
    ) -> Self {
        let (link, model, seed, without, physics_rate_hz) = match choice {
            super::LinkChoice::Sim {
                model,
                seed,
                without,
                physics_rate,
                ..
            } => (
                LinkKind::Sim,
                Some(*model),
                Some(*seed),
                without.names(),
                *physics_rate,
            ),
            super::LinkChoice::Serial { .. } => (LinkKind::Serial, None, None, String::new(), None),
        };
        Self {
            trajectory: task.name.clone(),
            duration_s: task.envelope.duration,
            feedforward: mode,
            link,
            model,
            seed,
            state: choice.state(),
            vtol_rate_hz: DEFAULT_RATES.0,
            faults: Vec::new(),
            vehicle_file: vehicle.0,
            vehicle_text: vehicle.1,
            gains_file: gains.0,
            gains_text: gains.1,
            trajectory_file: trajectory.0,
            trajectory_text: trajectory.1,
            station: None,
            without,
            identified,
            physics_rate_hz,
            goto: None,
            site: None,
        }
    }

    /// The `(key, value)` pairs for the record writer, in the record's order.
    pub fn pairs(&self) -> Vec<(&'static str, String)> {
        let mut p = vec![
            (key::TRAJECTORY, self.trajectory.clone()),
            (key::DURATION, format!("{:?}", self.duration_s)),
            (key::FEEDFORWARD, self.feedforward.as_str().to_string()),
            (key::LINK, self.link.as_str().to_string()),
            (
                key::MODEL,
                self.model.map_or("hardware", |m| m.as_str()).to_string(),
            ),
            (
                key::SEED,
                self.seed.map_or("-".to_string(), |s| s.to_string()),
            ),
            (key::STATE, self.state.as_str().to_string()),
            (key::VTOL_RATE, format!("{:?}", self.vtol_rate_hz)),
            (key::FAULTS, self.faults.join(" ")),
            (key::VEHICLE_FILE, self.vehicle_file.clone()),
            (key::VEHICLE, self.vehicle_text.clone()),
            (key::GAINS_FILE, self.gains_file.clone()),
            (key::GAINS, self.gains_text.clone()),
            (key::TRAJECTORY_FILE, self.trajectory_file.clone()),
            (key::TRAJECTORY_TEXT, self.trajectory_text.clone()),
        ];
        if self.link == LinkKind::Sim {
            let rate = self
                .physics_rate_hz
                .unwrap_or_else(|| super::connect::flight_physics_rate(self.state));
            p.push((key::PHYSICS_RATE, format!("{rate:?}")));
        }
        if let Some(s) = &self.station {
            p.push((key::STATION, s.clone()));
        }
        if let Some(([x, z], waypoints)) = &self.goto {
            p.push((key::GOTO_FROM, format!("{x:?} {z:?}")));
            p.push((key::GOTO, waypoints.clone()));
        }
        if let Some((file, text)) = &self.site {
            p.push((key::SITE_FILE, file.clone()));
            p.push((key::SITE, text.clone()));
        }
        if !self.without.is_empty() {
            p.push((key::WITHOUT, self.without.clone()));
        }
        match &self.identified {
            Some((file, text)) => {
                p.push((key::IDENTIFIED_FILE, file.clone()));
                p.push((key::IDENTIFIED, text.clone()));
            }
            None => p.push((key::IDENTIFIED_FILE, "none".into())),
        }
        p
    }
}

/// `on` or `off`, as a record and `--thrust-estimator` write a switch.
pub fn on_off(on: bool) -> &'static str {
    if on {
        "on"
    } else {
        "off"
    }
}

/// The text record written beside an `.rrd`: `F.rrd` → `F.rec`.
pub fn companion(rrd: &Path) -> PathBuf {
    rrd.with_extension("rec")
}

/// The text record of a record path: an `.rrd`'s companion, or the path itself.
pub fn text_record_path(path: &Path) -> PathBuf {
    if is_rrd(path) {
        companion(path)
    } else {
        path.to_path_buf()
    }
}

/// Whether `path` names a Rerun recording.
pub fn is_rrd(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "rrd")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_reads_back_what_was_written() {
        let meta = RecordMeta {
            trajectory: "c".into(),
            duration_s: 30.0,
            feedforward: FeedForwardMode::Static,
            link: LinkKind::Sim,
            model: Some(ModelKind::Realistic),
            seed: Some(3),
            state: StatePath::Mocap,
            vtol_rate_hz: 500.0,
            faults: vec!["kill@3".into(), "state-drop@2".into()],
            vehicle_file: "v.toml".into(),
            vehicle_text: "a = 1\nb = 2".into(),
            gains_file: "g.toml".into(),
            gains_text: "[vtol]".into(),
            trajectory_file: "c.toml".into(),
            trajectory_text: "name = \"c\"".into(),
            station: None,
            without: String::new(),
            identified: None,
            physics_rate_hz: None,
            goto: None,
            site: None,
        };
        let pairs = meta.pairs();
        assert_eq!(pairs[0], ("trajectory", "c".to_string()));
        assert_eq!(pairs[1].1, "30.0");
        assert_eq!(pairs[7].1, "500.0");
        assert_eq!(pairs[8].1, "kill@3 state-drop@2");
        let mut text = String::from("# pam-station flight record, format 1\n");
        for (k, v) in &pairs {
            for line in v.lines() {
                text.push_str(&format!("# {k}: {line}\n"));
            }
        }
        text.push_str("tick,t\n0,0.0\n");
        let rec = crate::telemetry::read_record(&text).unwrap();
        let back = RecordedMeta::from_record(&rec);
        assert_eq!(back.trajectory.as_deref(), Some("c"));
        assert_eq!(back.feedforward.as_deref(), Some("static"));
        assert_eq!(back.model_or_link(), "realistic");
        assert_eq!(back.seed.as_deref(), Some("3"));
        assert_eq!(back.state.as_deref(), Some("mocap"));
        assert_eq!(back.station, None);
        let hw = RecordMeta {
            link: LinkKind::Serial,
            model: None,
            seed: None,
            ..meta
        };
        let p = hw.pairs();
        assert_eq!(p[4].1, "hardware");
        assert_eq!(p[5].1, "-");
        // The physics rate: a simulated flight's (1 kHz through the mocap chain), none for
        // hardware.
        let rate = |p: &[(&str, String)]| {
            p.iter()
                .find(|(k, _)| *k == key::PHYSICS_RATE)
                .map(|(_, v)| v.clone())
        };
        assert_eq!(rate(&pairs).as_deref(), Some("1000.0"));
        assert_eq!(rate(&p), None);
    }

    #[test]
    fn an_rrd_is_read_through_its_companion() {
        assert_eq!(companion(Path::new("a/f.rrd")), PathBuf::from("a/f.rec"));
        assert_eq!(text_record_path(Path::new("f.rrd")), PathBuf::from("f.rec"));
        assert_eq!(text_record_path(Path::new("f.rec")), PathBuf::from("f.rec"));
    }
}
