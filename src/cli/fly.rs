//! `pam-station fly` and `pam-station compare`: closed-loop flights of the simulated vehicle.

use super::{check_flag, load_gains, load_trajectory, load_vehicle, Fail};
use pam_station::flatness::{
    sweep, FeedForwardMode, Plan, PlanParams, Pose, Trajectory, Workspace,
};
use pam_station::flight::runner::{self, Clock, FaultKind, RunReport, RunSpec};
use pam_station::flight::{Flight, FlightConfig};
use pam_station::link::sim::SimLink;
use pam_station::link::{BaseState, LinkMeasurement, Plant, StatePath};
use pam_station::sim::{ModelKind, Sim, SimConfig};
use pam_station::vehicle::{Gains, Vehicle};
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClockArg {
    Virtual,
    Wall,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkArg {
    /// The in-process simulated vehicle.
    Sim,
    /// Serial ports: the VTOL (`--vtol`) and the arm bus (`--arm`), e.g. from `pam-station hil`.
    Serial,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxesArg {
    /// Motive's default: Y up.
    YUp,
    /// Z up, x forward.
    ZUp,
    /// Already north-east-down.
    Ned,
}

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct FlyArgs {
    /// Trajectory: a preset name (a, b, c) or a trajectory file.
    #[arg(long, short = 't', value_name = "T")]
    pub trajectory: String,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Gains file [default: the one the vehicle file names].
    #[arg(long, value_name = "G")]
    pub gains: Option<PathBuf>,
    /// Feed-forward mode (Sec. V): minimal, static or dynamic.
    #[arg(long, value_enum, default_value = "dynamic", value_name = "M")]
    pub feedforward: super::nominal::Mode,
    /// Simulation model.
    #[arg(long, value_enum, default_value = "ideal")]
    pub model: super::sim::Model,
    /// Oscillation time at full amplitude [s], overriding the trajectory file's.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// `virtual`: lock-step with the simulator, as fast as possible; `wall`: real time.
    /// Default: virtual with `--link sim`, wall with `--link serial` (the only one it allows).
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,
    /// Which vehicle to fly.
    #[arg(long, value_enum, default_value = "sim")]
    pub link: LinkArg,
    /// The VTOL's serial port (with `--link serial`).
    #[arg(long, value_name = "PATH")]
    pub vtol: Option<String>,
    /// The arm bus's serial port (with `--link serial`).
    #[arg(long, value_name = "PATH")]
    pub arm: Option<String>,
    /// Joint calibration file (with `--link serial`) [default: the one the vehicle names].
    #[arg(long, value_name = "F")]
    pub calibration: Option<PathBuf>,
    /// Where the base's state comes from.
    #[arg(long, value_enum, default_value = "sim")]
    pub state: StatePath,
    /// With `--state mocap`: the NatNet server's command address (Motive: HOST:1510; the HIL
    /// prints its own). Its frames are received unicast on an ephemeral port.
    #[arg(long, value_name = "ADDR")]
    pub natnet: Option<std::net::SocketAddr>,
    /// With `--state mocap`: receive the frames from this multicast group on port 1511 instead
    /// (Motive's multicast default is 239.255.42.99).
    #[arg(long, value_name = "GROUP")]
    pub natnet_multicast: Option<std::net::Ipv4Addr>,
    /// With `--state mocap`: the rigid body to follow, by name or by ID.
    #[arg(long, default_value = "pam", value_name = "NAME|ID")]
    pub body: String,
    /// With `--state mocap`: the motion capture's axes.
    #[arg(long, value_enum, default_value = "y-up")]
    pub axes: AxesArg,
    /// Seed of the realistic model's mismatch and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print the summary as JSON (CONVENTIONS §4).
    #[arg(long)]
    pub json: bool,
    /// Record the flight: every tick, with the metadata to reproduce it (`docs/telemetry.md`).
    /// `F.rrd` writes a Rerun recording and, beside it, the text record `F.rec`; any other name
    /// writes the text record only. Read either with `pam-station inspect`.
    #[arg(long, value_name = "F")]
    pub record: Option<PathBuf>,
    /// Stream the flight live to a Rerun viewer: one running at this address [default:
    /// rerun+http://127.0.0.1:9876/proxy, loopback], or `--viewer spawn` to start `rerun` from
    /// the PATH, listening on loopback only. The viewer may drop samples; the record never does.
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    pub viewer: Option<String>,
    /// Site file with the geofence [default: assets/sites/lab.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub site: Option<PathBuf>,
    /// Propeller command rate [Hz]; the loop ticks at this rate.
    #[arg(long, default_value_t = 500.0, value_name = "HZ")]
    pub vtol_rate: f64,
    /// Arm command rate [Hz]; must divide the propeller rate.
    #[arg(long, default_value_t = 250.0, value_name = "HZ")]
    pub arm_rate: f64,
    /// Inject a fault at T seconds after the start: state-freeze@T, state-drop@T,
    /// stuck-rotor[:N]@T, stall-joint[:N]@T, battery-cut@T, battery-low@T, vtol-link-loss@T,
    /// arm-link-loss@T, nan-state@T, loop-panic@T, kill@T (N counts from 1). Repeatable.
    #[arg(long, value_name = "KIND@T")]
    pub fault: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Gains file [default: the one the vehicle file names].
    #[arg(long, value_name = "G")]
    pub gains: Option<PathBuf>,
    /// Simulation model; `realistic` averages over seeds 1–5.
    #[arg(long, value_enum, default_value = "ideal")]
    pub model: super::sim::Model,
    /// Where the base's state comes from: the simulator's measured state (Table II's stand-in,
    /// CONVENTIONS §5) or the real chain (simulated mocap + IMU through the UKF).
    #[arg(long, value_enum, default_value = "sim")]
    pub state: StatePath,
    /// Print the table as JSON (CONVENTIONS §4).
    #[arg(long)]
    pub json: bool,
}

fn parse_fault(spec: &str, vehicle: &Vehicle) -> Result<(f64, FaultKind), Fail> {
    let bad = |why: &str| Fail::BadInput(format!("--fault {spec}: {why}"));
    let (kind, at) = spec
        .split_once('@')
        .ok_or_else(|| bad("expected KIND@T, e.g. state-freeze@5"))?;
    let t: f64 = at.parse().map_err(|_| bad("T must be a time in seconds"))?;
    if !(t.is_finite() && t >= 0.0) {
        return Err(bad("T must be a time in seconds, at least 0"));
    }
    let (name, index) = match kind.split_once(':') {
        Some((n, i)) => (
            n,
            Some(
                i.parse::<usize>()
                    .map_err(|_| bad("the index after `:` must be a whole number from 1"))?,
            ),
        ),
        None => (kind, None),
    };
    let one_based = |i: Option<usize>, count: usize, what: &str| -> Result<usize, Fail> {
        let i = i.unwrap_or(1);
        if i == 0 || i > count {
            Err(bad(&format!("{what} {i} does not exist (1 to {count})")))
        } else {
            Ok(i - 1)
        }
    };
    let k = match name {
        "state-freeze" => FaultKind::StateFreeze,
        "state-drop" => FaultKind::StateDrop,
        "stuck-rotor" => FaultKind::StuckRotor(one_based(index, vehicle.rotors.count(), "rotor")?),
        "stall-joint" => FaultKind::StallJoint(one_based(index, vehicle.link_count(), "joint")?),
        "battery-cut" => FaultKind::BatteryCut,
        "battery-low" => FaultKind::BatteryLow,
        "vtol-link-loss" => FaultKind::VtolLinkLoss,
        "arm-link-loss" => FaultKind::ArmLinkLoss,
        "nan-state" => FaultKind::NanState,
        "loop-panic" => FaultKind::LoopPanic,
        "kill" => FaultKind::Kill,
        _ => return Err(bad(
            "unknown kind (state-freeze, state-drop, stuck-rotor, stall-joint, battery-cut, battery-low, vtol-link-loss, arm-link-loss, nan-state, loop-panic, kill)",
        )),
    };
    Ok((t, k))
}

/// One simulated flight of a whole plan.
pub struct FlightSetup {
    pub vehicle: Vehicle,
    pub gains: Gains,
    pub task: Trajectory,
    pub site: pam_station::vehicle::Site,
    /// Propeller and arm command rates [Hz].
    pub rates: (f64, f64),
    /// Write the flight record here, with this metadata.
    pub record: Option<(PathBuf, Vec<(String, String)>)>,
    /// Stream to a live viewer at this address.
    pub viewer: Option<String>,
}

#[allow(clippy::too_many_arguments)]
pub fn fly_once(
    setup: &FlightSetup,
    mode: FeedForwardMode,
    model: ModelKind,
    state: StatePath,
    seed: u64,
    clock: Clock,
    faults: Vec<(f64, FaultKind)>,
) -> Result<RunReport, Fail> {
    let v = &setup.vehicle;
    let sim = Sim::new(
        v,
        SimConfig {
            model,
            seed,
            ..SimConfig::default()
        },
    );
    fly_plant(
        setup,
        mode,
        SimLink::with_state(v, sim, state),
        clock,
        faults,
    )
}

/// Whether a vehicle may arm for a flight of `setup`'s task, and the plan it would fly.
pub struct Readiness {
    /// The whole flight, anchored at the measured ground pose.
    pub plan: Plan,
    pub config: FlightConfig,
    /// "not ready because …": empty when the vehicle may arm.
    pub not_ready: Vec<String>,
}

/// Reads the vehicle's latest measurements (waiting up to `wait` for the first ones), plans the
/// flight from its ground pose and runs the arming checks. Never starts anything.
pub fn readiness<P: Plant>(
    setup: &FlightSetup,
    mode: FeedForwardMode,
    link: &mut P,
    wait: std::time::Duration,
) -> Result<Readiness, Fail> {
    readiness_cached(setup, mode, link, wait, &mut None)
}

/// The plan and its sweep for the arming checks, kept while the vehicle, the task, the site and
/// the ground pose (to 1 cm) stay the same: an idle station re-checks every half second, and
/// the sweep is the costly part (a few ms). Arming itself always plans afresh.
#[derive(Debug, Clone)]
pub struct PlanChecks {
    vehicle: Vehicle,
    task: Trajectory,
    site: pam_station::vehicle::Site,
    ground_cm: i64,
    plan: Plan,
    feasibility: pam_station::flatness::FeasibilityReport,
    outside: Option<f64>,
}

/// [`readiness`], reusing `cache` when it is for the same flight.
pub fn readiness_cached<P: Plant>(
    setup: &FlightSetup,
    mode: FeedForwardMode,
    link: &mut P,
    wait: std::time::Duration,
    cache: &mut Option<PlanChecks>,
) -> Result<Readiness, Fail> {
    let v = &setup.vehicle;
    // The plan is anchored at the measured ground pose: wait for the vehicle's first readings.
    let (mut meas, mut base) = (LinkMeasurement::default(), BaseState::default());
    let waiting = std::time::Instant::now();
    let (have_link, have_state) = loop {
        link.advance_to(0.0);
        let l = link.receive(&mut meas);
        let b = link.latest(&mut base);
        // The battery streams at 10 Hz: wait for its first reading too.
        if l && b && meas.battery_voltage > 0.0 {
            break (true, true);
        }
        if waiting.elapsed() >= wait {
            break (l, b);
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    let ground_cm = (base.p0_in_world.x * 100.0).round() as i64;
    let fresh = cache.as_ref().is_some_and(|c| {
        c.ground_cm == ground_cm && c.vehicle == *v && c.task == setup.task && c.site == setup.site
    });
    if !fresh {
        let mut ground = Pose::rest(v, base.p0_in_world.x);
        ground.z0 = v.rest.z0;
        let plan = Plan::flight(v, setup.task.clone(), &ground, &PlanParams::default())
            .map_err(|e| Fail::BadInput(format!("trajectory `{}`: {e}", setup.task.name)))?;
        // Arming checks: the whole plan must be feasible and stay inside the geofence.
        let mut ws = Workspace::new(v);
        let mut outside = None;
        let feasibility = sweep(
            v,
            &plan,
            FeedForwardMode::Dynamic,
            100.0,
            &mut ws,
            |n, _| {
                if outside.is_none() && !setup.site.contains([n.p0[0], 0.0, n.p0[1]]) {
                    outside = Some(n.t);
                }
            },
        )
        .map_err(|e| Fail::BadInput(format!("trajectory `{}`: {e}", setup.task.name)))?;
        *cache = Some(PlanChecks {
            vehicle: v.clone(),
            task: setup.task.clone(),
            site: setup.site.clone(),
            ground_cm,
            plan,
            feasibility,
            outside,
        });
    }
    let Some(checks) = cache.as_ref() else {
        return Err(Fail::Runtime("the arming checks have no plan".into()));
    };
    let (plan, feasibility, outside) = (&checks.plan, &checks.feasibility, checks.outside);
    let config = FlightConfig {
        mode,
        vtol_rate: setup.rates.0,
        arm_rate: setup.rates.1,
        geofence: Some(pam_station::flight::Geofence {
            min: setup.site.geofence_min,
            max: setup.site.geofence_max,
        }),
        ..FlightConfig::default()
    };
    let timeout = config.link_timeout;
    let healthy = |h: pam_station::link::LinkHealth| !h.lost && -h.last_rx <= timeout;
    let status = pam_station::flight::LinkStatus {
        vtol_ok: healthy(link.vtol_health()),
        arm_ok: healthy(link.arm_health()),
    };
    let not_ready =
        pam_station::flight::arming::not_ready(&pam_station::flight::arming::ArmingInput {
            vehicle: v,
            config: &config,
            plan,
            feasibility,
            leaves_geofence_at: outside,
            status,
            base: have_state.then_some(&base),
            link: have_link.then_some(&meas),
            now: 0.0,
        });
    Ok(Readiness {
        plan: plan.clone(),
        config,
        not_ready,
    })
}

/// The record, Rerun and live-viewer sinks `setup` asks for.
pub fn record_sinks(setup: &FlightSetup) -> Result<pam_station::telemetry::Sinks, Fail> {
    let v = &setup.vehicle;
    let (writer, rerun) = match &setup.record {
        Some((path, meta)) => {
            let meta: Vec<(&str, &str)> =
                meta.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
            // A `.rrd` path gets the Rerun recording, with the text record beside it.
            let is_rrd = path.extension().is_some_and(|e| e == "rrd");
            let rec_path = if is_rrd {
                companion(path)
            } else {
                path.clone()
            };
            let writer = pam_station::telemetry::RecordWriter::create(&rec_path, v, &meta)
                .map_err(|e| {
                    Fail::BadInput(format!(
                        "--record {}: cannot create: {e}",
                        rec_path.display()
                    ))
                })?;
            let rerun = if is_rrd {
                Some(
                    pam_station::telemetry::RerunSink::to_file(path, v, &meta)
                        .map_err(|e| Fail::BadInput(format!("--record {}: {e}", path.display())))?,
                )
            } else {
                None
            };
            (Some(writer), rerun)
        }
        None => (None, None),
    };
    let live = match setup.viewer.as_deref() {
        Some("spawn") => {
            let url = pam_station::telemetry::spawn_viewer()
                .map_err(|e| Fail::Runtime(format!("--viewer spawn: {e}")))?;
            Some(live_sink(setup, url)?)
        }
        Some(url) => Some(live_sink(setup, url)?),
        None => None,
    };
    Ok(pam_station::telemetry::Sinks {
        record: writer,
        rerun,
        live,
        ..Default::default()
    })
}

/// A live-viewer sink for `setup`'s flight, connected to the viewer at `url`.
pub fn live_sink(
    setup: &FlightSetup,
    url: &str,
) -> Result<pam_station::telemetry::RerunSink, Fail> {
    let meta: Vec<(&str, &str)> = setup
        .record
        .as_ref()
        .map(|(_, m)| m.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect())
        .unwrap_or_default();
    pam_station::telemetry::RerunSink::to_viewer(url, &setup.vehicle, &meta)
        .map_err(|e| Fail::BadInput(format!("--viewer {url}: {e}")))
}

/// Writes the record's summary line: the loop's and the telemetry thread's counts.
pub fn finish_record(
    writer: pam_station::telemetry::RecordWriter,
    report: &RunReport,
    stats: &pam_station::telemetry::TelemetryStats,
) -> Result<(), Fail> {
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
        ("end_phase", report.end_phase.as_str().to_string()),
        ("vtol_frames", report.vtol_health.frames.to_string()),
        ("vtol_errors", report.vtol_health.errors.to_string()),
        ("arm_frames", report.arm_health.frames.to_string()),
        ("arm_errors", report.arm_health.errors.to_string()),
    ];
    writer
        .finish(&summary)
        .map_err(|e| Fail::Runtime(format!("writing the record: {e}")))
}

/// Flies a whole plan on any vehicle behind the `Plant` seam.
pub fn fly_plant<P: Plant + 'static>(
    setup: &FlightSetup,
    mode: FeedForwardMode,
    mut link: P,
    clock: Clock,
    faults: Vec<(f64, FaultKind)>,
) -> Result<RunReport, Fail> {
    let v = &setup.vehicle;
    let ready = readiness(setup, mode, &mut link, std::time::Duration::from_secs(3))?;
    if !ready.not_ready.is_empty() {
        return Err(Fail::BadInput(format!(
            "not ready because {}",
            ready.not_ready.join("; ")
        )));
    }
    let plan = ready.plan;
    let flight = Flight::new(v.clone(), setup.gains.clone(), plan.clone(), ready.config)
        .map_err(|e| Fail::BadInput(format!("--vtol-rate/--arm-rate: {e}")))?;
    // Ten seconds of telemetry at 500 Hz: the record path loses nothing in practice.
    let (tel_tx, tel_rx) = crossbeam_channel::bounded(5000);
    let drain = pam_station::telemetry::spawn(tel_rx, record_sinks(setup)?)
        .map_err(|e| Fail::Runtime(format!("cannot start the telemetry thread: {e}")))?;
    let spec = RunSpec {
        clock,
        max_time: plan.duration() + 30.0,
        faults,
        autostart: true,
    };
    let handle = runner::LoopHandle::start(flight, link, spec, tel_tx)
        .map_err(|e| Fail::Runtime(format!("cannot start the real-time thread: {e}")))?;
    let report = handle
        .finish()
        .ok_or_else(|| Fail::Runtime("the real-time thread panicked; motors were cut".into()))?;
    let (stats, writer) = drain
        .join()
        .map_err(|_| Fail::Runtime("the telemetry thread panicked".into()))?;
    if let Some(w) = writer {
        finish_record(w, &report, &stats)?;
    }
    Ok(report)
}

/// The text record written beside an `.rrd`: `F.rrd` → `F.rec`.
pub fn companion(rrd: &std::path::Path) -> PathBuf {
    rrd.with_extension("rec")
}

fn setup(
    vehicle: Option<&std::path::Path>,
    gains: Option<&std::path::Path>,
    trajectory: Option<(&str, Option<f64>)>,
) -> Result<(Vehicle, Gains, Option<Trajectory>), Fail> {
    let (vehicle, vsource) = load_vehicle(vehicle)?;
    let (gains, _) = load_gains(gains, &vehicle, &vsource)?;
    let task = match trajectory {
        Some((t, duration)) => {
            let (mut task, _) = load_trajectory(t, &vehicle)?;
            if let Some(d) = duration {
                task = task
                    .with_duration(check_flag("duration", d, 0.0, false)?)
                    .map_err(|e| Fail::BadInput(format!("--duration: {e}")))?;
            }
            Some(task)
        }
        None => None,
    };
    Ok((vehicle, gains, task))
}

fn json_num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        "null".into()
    }
}

pub fn run_fly(args: FlyArgs) -> Result<i32, Fail> {
    let (vehicle, gains, task) = setup(
        args.vehicle.as_deref(),
        args.gains.as_deref(),
        Some((&args.trajectory, args.duration)),
    )?;
    let faults = args
        .fault
        .iter()
        .map(|f| parse_fault(f, &vehicle))
        .collect::<Result<Vec<_>, _>>()?;
    let task = task.ok_or_else(|| Fail::Runtime("no trajectory".into()))?;
    let name = task.name.clone();
    let site = super::load_site(args.site.as_deref())?;
    let rates = (
        check_flag("vtol-rate", args.vtol_rate, 0.0, true)?,
        check_flag("arm-rate", args.arm_rate, 0.0, true)?,
    );
    let record = match &args.record {
        Some(path) => {
            let (_, vsource) = super::load_vehicle(args.vehicle.as_deref())?;
            let (_, gsource) = super::load_gains(args.gains.as_deref(), &vehicle, &vsource)?;
            let (_, tsource) = super::load_trajectory(&args.trajectory, &vehicle)?;
            let mode = FeedForwardMode::from(args.feedforward);
            let meta = vec![
                ("trajectory".to_string(), task.name.clone()),
                (
                    "duration_s".to_string(),
                    format!("{:?}", task.envelope.duration),
                ),
                ("feedforward".to_string(), mode.as_str().to_string()),
                (
                    "link".to_string(),
                    format!("{:?}", args.link).to_lowercase(),
                ),
                (
                    "model".to_string(),
                    ModelKind::from(args.model).as_str().to_string(),
                ),
                ("seed".to_string(), args.seed.to_string()),
                (
                    "state".to_string(),
                    format!("{:?}", args.state).to_lowercase(),
                ),
                ("vtol_rate_hz".to_string(), format!("{:?}", rates.0)),
                ("faults".to_string(), args.fault.join(" ")),
                ("vehicle_file".to_string(), vsource.name.clone()),
                ("vehicle".to_string(), vsource.text.clone()),
                ("gains_file".to_string(), gsource.name.clone()),
                ("gains".to_string(), gsource.text.clone()),
                ("trajectory_file".to_string(), tsource.name.clone()),
                ("trajectory_text".to_string(), tsource.text.clone()),
            ];
            Some((path.clone(), meta))
        }
        None => None,
    };
    let s = FlightSetup {
        vehicle,
        gains,
        task,
        site,
        rates,
        record,
        viewer: args.viewer.clone(),
    };
    let mode = FeedForwardMode::from(args.feedforward);
    let model = ModelKind::from(args.model);
    let r = match args.link {
        LinkArg::Sim => {
            let clock = match args.clock {
                Some(ClockArg::Wall) => Clock::Wall,
                _ => Clock::Virtual,
            };
            if args.natnet.is_some() || args.natnet_multicast.is_some() {
                return Err(Fail::BadInput(
                    "--natnet: the in-process simulator has its own simulated cameras; a NatNet server is for --link serial".into(),
                ));
            }
            let state = args.state;
            fly_once(&s, mode, model, state, args.seed, clock, faults)?
        }
        LinkArg::Serial => {
            if args.clock == Some(ClockArg::Virtual) {
                return Err(Fail::BadInput(
                    "--clock virtual: a serial vehicle runs in real time; use --clock wall".into(),
                ));
            }
            let mocap = match args.state {
                StatePath::Sim => None,
                StatePath::Mocap => {
                    use pam_station::link::natnet::{Axes, BodySelector, ReceiverConfig};
                    if args.natnet.is_none() && args.natnet_multicast.is_none() {
                        return Err(Fail::BadInput(
                            "--state mocap needs --natnet ADDR (the server's command address) or --natnet-multicast GROUP".into(),
                        ));
                    }
                    let local = match (args.natnet_multicast, args.natnet) {
                        (Some(_), _) => "0.0.0.0:1511".parse(),
                        (None, Some(a)) if a.ip().is_loopback() => "127.0.0.1:0".parse(),
                        _ => "0.0.0.0:0".parse(),
                    }
                    .map_err(|e| Fail::Runtime(format!("natnet address: {e}")))?;
                    Some(ReceiverConfig {
                        local,
                        multicast: args.natnet_multicast,
                        server: args.natnet,
                        body: match args.body.parse::<i32>() {
                            Ok(id) => BodySelector::Id(id),
                            Err(_) => BodySelector::Name(args.body.clone()),
                        },
                        axes: match args.axes {
                            AxesArg::YUp => Axes::YUp,
                            AxesArg::ZUp => Axes::ZUp,
                            AxesArg::Ned => Axes::Ned,
                        },
                        default_latency: 0.0,
                    })
                }
            };
            let (Some(vtol), Some(arm)) = (args.vtol.as_deref(), args.arm.as_deref()) else {
                return Err(Fail::BadInput(
                    "--link serial needs --vtol PATH and --arm PATH".into(),
                ));
            };
            if faults
                .iter()
                .any(|(_, k)| !matches!(k, FaultKind::Kill | FaultKind::LoopPanic))
            {
                return Err(Fail::BadInput(
                    "--fault: over a serial link only kill and loop-panic can be injected here"
                        .into(),
                ));
            }
            let (_, vsource) = super::load_vehicle(args.vehicle.as_deref())?;
            let cal = super::workflows::load_calibration(
                args.calibration.as_deref(),
                &s.vehicle,
                vsource.dir.as_deref(),
            )?;
            let link = pam_station::link::serial::SerialLink::open_with_state(
                &s.vehicle, vtol, arm, &cal, mocap,
            )
            .map_err(|e| Fail::Runtime(e.to_string()))?;
            for w in &link.warnings {
                eprintln!("warning: {w}");
            }
            fly_plant(&s, mode, link, Clock::Wall, faults)?
        }
    };
    let ee = r.tracking.ee.first().copied().unwrap_or_default();
    let model_name = match args.link {
        LinkArg::Sim => model.as_str(),
        LinkArg::Serial => "serial",
    };
    if args.json {
        // The events (servo alerts, the estimator's summary) go to standard error.
        for e in &r.events {
            eprintln!("event: {e}");
        }
        let failsafe = match r.failsafe {
            Some(f) => format!(
                "{{\"reason\": \"{}\", \"t_s\": {}}}",
                f.reason.as_str(),
                json_num(f.t)
            ),
            None => "null".into(),
        };
        println!(
            "{{\"trajectory\": \"{name}\", \"feedforward\": \"{mode}\", \"model\": \"{model_name}\", \"duration_s\": {}, \
\"ee_error_mean_m\": {}, \"ee_error_std_m\": {}, \"com_error_mean_m\": {}, \"joint_error_mean_rad\": {}, \
\"loop\": {{\"ticks\": {}, \"period_error_p50_us\": {}, \"period_error_p99_us\": {}, \"period_error_max_us\": {}, \
\"overruns\": {}, \"allocations\": {}}}, \"telemetry\": {{\"sent\": {}, \"dropped\": {}}}, \"failsafe\": {failsafe}, \"links\": {{\"vtol_frames\": {}, \"vtol_errors\": {}, \"arm_frames\": {}, \"arm_errors\": {}}}}}",
            json_num(r.duration),
            json_num(ee.mean()),
            json_num(ee.std()),
            json_num(r.tracking.com.mean()),
            json_num(r.tracking.joint.mean()),
            r.ticks,
            json_num(r.period_error.quantile(0.5)),
            json_num(r.period_error.quantile(0.99)),
            json_num(r.period_error.max()),
            r.overruns,
            r.allocations.map_or("null".into(), |a| a.to_string()),
            r.telemetry_sent,
            r.telemetry_dropped,
            r.vtol_health.frames,
            r.vtol_health.errors,
            r.arm_health.frames,
            r.arm_health.errors,
        );
    } else {
        let vehicle = match args.link {
            LinkArg::Sim => format!("{model} model"),
            LinkArg::Serial => "serial link".to_string(),
        };
        println!(
            "flight of `{name}` ({mode} feed-forward, {vehicle}): {:.1} s, ended {}",
            r.duration, r.end_phase
        );
        if ee.count() > 0 {
            println!(
                "  end-effector error: mean {:.2} mm, std {:.2} mm; P0 error {:.2} mm; joint error {:.3} deg",
                ee.mean() * 1e3,
                ee.std() * 1e3,
                r.tracking.com.mean() * 1e3,
                r.tracking.joint.mean().to_degrees()
            );
        } else {
            println!("  tracking: the flight never reached the task's steady oscillation");
        }
        println!(
            "  loop: {} ticks, period error p50 {} µs, p99 {} µs, max {:.0} µs, {} overruns, {} allocations ({})",
            r.ticks,
            r.period_error.quantile(0.5),
            r.period_error.quantile(0.99),
            r.period_error.max(),
            r.overruns,
            r.allocations.map_or("not counted".into(), |a| a.to_string()),
            r.realtime
        );
        println!(
            "  tick compute time: p50 {} µs, p99 {} µs, max {:.0} µs",
            r.compute.quantile(0.5),
            r.compute.quantile(0.99),
            r.compute.max()
        );
        println!(
            "  telemetry: {} sent, {} dropped",
            r.telemetry_sent, r.telemetry_dropped
        );
        if args.link == LinkArg::Serial {
            println!(
                "  links: VTOL {} frames, {} rejected; arm {} packets, {} rejected",
                r.vtol_health.frames,
                r.vtol_health.errors,
                r.arm_health.frames,
                r.arm_health.errors
            );
        }
        for e in &r.events {
            println!("  event: {e}");
        }
        if let Some(f) = r.failsafe {
            println!("  FAILSAFE: {} at t = {:.3} s", f.reason.as_str(), f.t);
        }
    }
    Ok(if r.failsafe.is_some() { 4 } else { 0 })
}

/// The paper's Table II: mean and σ of the tracking error [m], methods 1–3 per trajectory.
const PAPER_TABLE: [(&str, [(f64, f64); 3]); 3] = [
    ("a", [(0.058, 0.021), (0.033, 0.012), (0.014, 0.005)]),
    ("b", [(0.056, 0.023), (0.174, 0.085), (0.054, 0.023)]),
    ("c", [(0.171, 0.078), (0.209, 0.106), (0.066, 0.034)]),
];

pub fn run_compare(args: CompareArgs) -> Result<i32, Fail> {
    let (vehicle, gains, _) = setup(args.vehicle.as_deref(), args.gains.as_deref(), None)?;
    let site = super::load_site(None)?;
    let model = ModelKind::from(args.model);
    let state = args.state;
    let seeds: Vec<u64> = match model {
        ModelKind::Ideal => vec![1],
        ModelKind::Realistic => (1..=5).collect(),
    };
    let mut jobs = Vec::new();
    for (traj, _) in PAPER_TABLE {
        let (task, _) = load_trajectory(traj, &vehicle)?;
        // CONVENTIONS §3: 10 periods (30 s) of oscillation with a 3 s ramp.
        let task = task
            .with_ramp(3.0)
            .and_then(|t| t.with_duration(30.0))
            .map_err(|e| Fail::BadInput(e.to_string()))?;
        for mode in FeedForwardMode::ALL {
            for &seed in &seeds {
                jobs.push((traj, mode, seed, task.clone()));
            }
        }
    }
    let total = jobs.len();
    let results = std::sync::Mutex::new(Vec::with_capacity(total));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(4);
    let failure = std::sync::Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((traj, mode, seed, task)) = jobs.get(i) else {
                    break;
                };
                let s = FlightSetup {
                    vehicle: vehicle.clone(),
                    gains: gains.clone(),
                    task: task.clone(),
                    site: site.clone(),
                    rates: (500.0, 250.0),
                    record: None,
                    viewer: None,
                };
                match fly_once(&s, *mode, model, state, *seed, Clock::Virtual, Vec::new()) {
                    Ok(r) => {
                        let mut res = results.lock().unwrap_or_else(|p| p.into_inner());
                        res.push((*traj, *mode, *seed, r));
                        eprintln!("[{}/{total}] ({traj}) {mode} seed {seed}", res.len());
                    }
                    Err(e) => {
                        *failure.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                        break;
                    }
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    let mut rows = Vec::new();
    let mut any_failsafe = false; // reported per row
    for (traj, paper) in PAPER_TABLE {
        for (m, mode) in FeedForwardMode::ALL.iter().enumerate() {
            let runs: Vec<&RunReport> = results
                .iter()
                .filter(|(t, md, _, _)| *t == traj && md == mode)
                .map(|(_, _, _, r)| r)
                .collect();
            any_failsafe |= runs.iter().any(|r| r.failsafe.is_some());
            let means: Vec<f64> = runs.iter().map(|r| r.tracking.ee[0].mean()).collect();
            let stds: Vec<f64> = runs.iter().map(|r| r.tracking.ee[0].std()).collect();
            let coms: Vec<f64> = runs.iter().map(|r| r.tracking.com.mean()).collect();
            let avg = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let spread = |v: &[f64]| {
                let (lo, hi) = v
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                        (a.min(*x), b.max(*x))
                    });
                hi - lo
            };
            let failsafes = runs.iter().filter(|r| r.failsafe.is_some()).count();
            rows.push((
                traj,
                *mode,
                avg(&means),
                avg(&stds),
                avg(&coms),
                spread(&means),
                paper[m],
                failsafes,
            ));
        }
    }
    if args.json {
        let body: Vec<String> = rows
            .iter()
            .map(|(t, m, mean, std, com, _, _, failsafes)| {
                format!(
                    "{{\"trajectory\": \"{t}\", \"feedforward\": \"{m}\", \"ee_error_mean_m\": {}, \"ee_error_std_m\": {}, \"com_error_mean_m\": {}, \"failsafes\": {failsafes}}}",
                    json_num(*mean),
                    json_num(*std),
                    json_num(*com)
                )
            })
            .collect();
        println!(
            "{{\"model\": \"{model}\", \"rows\": [{}]}}",
            body.join(", ")
        );
    } else {
        println!(
            "Table II, {model} model{}{}: end-effector tracking error [mm], mean (std); paper's in brackets",
            if state == StatePath::Mocap { ", state from simulated mocap + IMU (UKF)" } else { "" },
            if seeds.len() > 1 { ", mean over seeds 1-5 (spread of the mean across seeds)" } else { "" }
        );
        println!(
            "{:<6} {:>31} {:>31} {:>31}",
            "traj", "1 minimal", "2 static", "3 dynamic"
        );
        for traj in ["a", "b", "c"] {
            let mut line = format!("({traj})  ");
            for (_, _, mean, std, _, spread, paper, failsafes) in
                rows.iter().filter(|r| r.0 == traj)
            {
                let mark = if *failsafes > 0 { "*" } else { "" };
                let cell = if seeds.len() > 1 {
                    format!(
                        "{:.1}{mark} ({:.1}) ±{:.1} [{:.0} ({:.0})]",
                        mean * 1e3,
                        std * 1e3,
                        spread * 1e3 / 2.0,
                        paper.0 * 1e3,
                        paper.1 * 1e3
                    )
                } else {
                    format!(
                        "{:.1}{mark} ({:.1}) [{:.0} ({:.0})]",
                        mean * 1e3,
                        std * 1e3,
                        paper.0 * 1e3,
                        paper.1 * 1e3
                    )
                };
                // At least one space between cells, however wide a cell gets.
                line.push_str(&format!(" {cell:>31}"));
            }
            println!("{line}");
        }
        for (t, m, _, _, _, _, _, failsafes) in rows.iter().filter(|r| r.7 > 0) {
            println!(
                "* ({t}) {m}: {failsafes} of {} runs lost control and ended in a failsafe; the mean covers the task until then",
                seeds.len()
            );
        }
    }
    let _ = any_failsafe;
    Ok(0)
}
