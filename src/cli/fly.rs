//! `pam-station fly` and `pam-station compare`: closed-loop flights of the simulated vehicle.

use super::{check_flag, check_rate, load_trajectory, load_vehicle, Fail, OnOff};
use pam_station::flatness::FeedForwardMode;
use pam_station::flight::runner::Clock;
use pam_station::link::StatePath;
use pam_station::sim::{Imperfections, ModelKind};
use pam_station::station::{
    self, compare::Table, FlightRequest, Input, JointsInput, RunSummary, TaskInput,
};
use pam_station::vehicle::{Gains, Vehicle};
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClockArg {
    Virtual,
    Wall,
}

pub use super::link_args::LinkArg;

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
    /// Oscillation time at full amplitude [s], overriding the trajectory file's; the task
    /// (ramps included) lasts at most an hour.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// `virtual`: lock-step with the simulator, as fast as possible; `wall`: real time.
    /// Default: virtual with `--link sim`, wall with `--link serial` (the only one it allows).
    #[arg(long, value_enum)]
    pub clock: Option<ClockArg>,
    #[command(flatten)]
    pub links: super::link_args::LinkArgs,
    /// Seed of the realistic model's mismatch and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Switch these imperfections of the realistic model off, comma-separated: mass, servo-lag,
    /// rotor-lag, offset, latency, noise, encoders (CONVENTIONS §5; the model itself is frozen).
    #[arg(long, value_name = "LIST", conflicts_with = "only")]
    pub without: Option<String>,
    /// Keep only these imperfections of the realistic model on (the same names as --without).
    #[arg(long, value_name = "LIST")]
    pub only: Option<String>,
    /// Apply these identified parameters (`pam-station identify`) to the vehicle [default: the
    /// vehicle's identified-parameters file beside its joint calibration, when present and
    /// identified on this same link; the record names the file used, or `none`].
    #[arg(long, value_name = "F", conflicts_with = "no_identified")]
    pub identified: Option<PathBuf>,
    /// Fly the vehicle file's nominal values even when an identified-parameters file exists.
    #[arg(long)]
    pub no_identified: bool,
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
    /// Propeller command rate [Hz], from 1 to 2000; the loop ticks at this rate.
    #[arg(long, default_value_t = 500.0, value_name = "HZ")]
    pub vtol_rate: f64,
    /// Arm command rate [Hz], from 1 to 2000; must divide the propeller rate.
    #[arg(long, default_value_t = 250.0, value_name = "HZ")]
    pub arm_rate: f64,
    /// Inject a fault at T seconds after the start: state-freeze@T, state-drop@T,
    /// stuck-rotor[:N]@T, stall-joint[:N]@T, battery-cut@T, battery-low@T, vtol-link-loss@T,
    /// arm-link-loss@T, nan-state@T, loop-panic@T, kill@T (N counts from 1; T at most 7200),
    /// payload@T:KG (a point mass of KG kg grasped at the first arm's end effector).
    /// Repeatable.
    #[arg(long, value_name = "KIND@T")]
    pub fault: Vec<String>,
    /// Correct the thrust feed-forward with the online estimate of the vehicle's effective mass
    /// (measured vertical acceleration against the commanded thrust, at most 10 % of the weight
    /// per second; docs/control.md). On by default: it removes the height offset of the
    /// realistic model's mass mismatch (Table II's dynamic P0 error 21–23 → 3–8 mm) and of a
    /// grasped payload. Off, it is still estimated and recorded, not applied.
    #[arg(long, value_enum, default_value = "on", value_name = "on|off")]
    pub thrust_estimator: OnOff,
    /// Lead the lags the controller knows of (docs/control.md, "Lag compensation"): `servo`
    /// adds τ_s θ̈^d to each velocity servo's command (τ_s: the vehicle file's
    /// actuator.time_constant), `rotor` leads the thrust and base-torque feed-forward by
    /// rotors.time_constant times their rate, `latency` predicts the measured state forward
    /// over its age. `all`, `none`, or a comma-separated list [default: `servo` on the
    /// realistic model's measured state and on serial links without motion capture, where it
    /// helps (Table II's identified dynamic (b) 16.0 → 3.3 mm); `none` on the ideal model,
    /// which has no lags, and on the motion-capture chain (`--state mocap`), where
    /// every part measured worse than none].
    #[arg(long, value_name = "LIST", value_parser = super::parse_lag)]
    pub lag_compensation: Option<pam_station::flight::LagCompensation>,
}

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct CompareArgs {
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Gains file [default: the vehicle's published gains (Table I, assets/gains/paper.toml for
    /// the paper's vehicle), or its flying default when it names none].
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
    /// Instead of Table II: one trajectory and mode on the realistic model with each of its
    /// imperfections alone (mass, servo-lag, rotor-lag, offset, latency, noise, encoders), with
    /// none and with all, seeds 1–5: what limits the accuracy.
    #[arg(long)]
    pub decompose: bool,
    /// The trajectory `--decompose` flies (preset or file; 10 periods with a 3 s ramp, as Table II).
    #[arg(
        long,
        short = 't',
        value_name = "T",
        default_value = "b",
        requires = "decompose"
    )]
    pub trajectory: String,
    /// The feed-forward mode `--decompose` flies.
    #[arg(
        long,
        value_enum,
        default_value = "dynamic",
        value_name = "M",
        requires = "decompose"
    )]
    pub feedforward: super::nominal::Mode,
    /// No progress bar (one shows on standard error when it is a terminal).
    #[arg(long)]
    pub quiet: bool,
    /// Identify each seed's vehicle first (the built-in calibration of `pam-station identify`,
    /// flown with the vehicle's flying default gains), then fly Table II on the identified
    /// values: mass, attachment offset and first moments (`docs/identification.md`). The
    /// plant stays the realistic model; only the station's model of it changes.
    #[arg(long, conflicts_with = "decompose")]
    pub identify: bool,
    /// Table II three ways, one after the other on the same seeds (issue 17): "as the paper"
    /// (the vehicle file's values, no compensation), "identified" (as `--identify`), and
    /// "identified + compensated" (also the online thrust estimate and the lag compensation's
    /// default for the model and state path: `servo` on the realistic model's measured state,
    /// none on the ideal model and with `--state mocap`), each with its P0 error and whether the
    /// paper's orderings hold. It sets the thrust estimate and the lag compensation itself.
    #[arg(
        long,
        conflicts_with_all = ["decompose", "identify", "thrust_estimator", "lag_compensation"]
    )]
    pub three_ways: bool,
    /// Correct the thrust feed-forward with the online estimate of the vehicle's effective mass
    /// (as `fly --thrust-estimator`). Off by default: Table II as the paper flew it.
    #[arg(long, value_enum, default_value = "off", value_name = "on|off")]
    pub thrust_estimator: OnOff,
    /// Lead the lags the controller knows of (as `fly --lag-compensation`: servo, rotor,
    /// latency, all or none). None by default: Table II as the paper flew it.
    #[arg(long, value_name = "LIST", default_value = "none", value_parser = super::parse_lag)]
    pub lag_compensation: pam_station::flight::LagCompensation,
}

/// The imperfections `--without` or `--only` switch off (only the realistic model has them).
fn imperfections(
    without: Option<&str>,
    only: Option<&str>,
    model: ModelKind,
) -> Result<Imperfections, Fail> {
    let (flag, parsed) = match (without, only) {
        (Some(w), _) => ("--without", Imperfections::parse(w)),
        (None, Some(o)) => ("--only", Imperfections::only(o)),
        (None, None) => return Ok(Imperfections::default()),
    };
    if model != ModelKind::Realistic {
        return Err(Fail::BadInput(format!(
            "{flag}: only the realistic model has imperfections to switch (add --model realistic)"
        )));
    }
    parsed.map_err(|e| Fail::BadInput(format!("{flag}: {e}")))
}

/// `fly`: the flags → the station's request → the flight → the report.
pub fn run_fly(args: FlyArgs) -> Result<i32, Fail> {
    let prepared = station::prepare(fly_request(&args)?)?;
    for w in &prepared.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(u) = &prepared.identified {
        eprintln!("identified: flying the values of {}", u.source.name);
    }
    let connected = prepared.connect()?;
    for w in &connected.warnings {
        eprintln!("warning: {w}");
    }
    let name = prepared.setup.task.name.clone();
    let (mode, clock) = (prepared.mode, prepared.options.clock);
    let model = ModelKind::from(args.model);
    let compensation = prepared.compensation();
    let r = prepared.fly_on(connected.link)?.report;
    report_flight(&args, &r, (&name, mode, model), clock, &compensation);
    Ok(if r.failsafe.is_some() { 4 } else { 0 })
}

/// The flags in the operator's words: what to fly, on which link, with which files. The
/// vehicle is read here (the link's motion-capture plausibility is the vehicle's); the station
/// reads the rest ([`station::prepare`]).
fn fly_request(args: &FlyArgs) -> Result<FlightRequest, Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    if let Some(d) = args.duration {
        check_flag("duration", d, 0.0, false)?;
    }
    let (rates, clock) = loop_flags(args)?;
    let model = ModelKind::from(args.model);
    let without = imperfections(args.without.as_deref(), args.only.as_deref(), model)?;
    let choice = args.links.choice(&vehicle, model, args.seed, without)?;
    let task = TaskInput::Named {
        spec: args.trajectory.clone(),
        duration: args.duration,
    };
    let mut request = FlightRequest::new(task, FeedForwardMode::from(args.feedforward), choice);
    request.vehicle = Input::Given(vehicle, vsource);
    request.gains = Input::File(args.gains.clone());
    request.site = Input::File(args.site.clone());
    request.identified = super::identified_input(&args.identified, args.no_identified);
    request.joints = JointsInput::File(args.links.calibration.clone());
    request.faults = args.fault.clone();
    request.rates = rates;
    request.record = args.record.clone();
    request.viewer = args.viewer.clone();
    request.lag_compensation = args.lag_compensation;
    request.run.clock = clock;
    request.run.thrust_estimator = args.thrust_estimator.is_on();
    Ok(request)
}

/// The flight's report: `--json`'s summary (events on standard error) or the text, and a
/// warning when the loop could not run at real-time priority.
fn report_flight(
    args: &FlyArgs,
    r: &pam_station::flight::runner::RunReport,
    (name, mode, model): (&str, FeedForwardMode, ModelKind),
    clock: Clock,
    compensation: &str,
) {
    let model_name = match args.links.link {
        LinkArg::Sim => model.as_str(),
        LinkArg::Serial => "serial",
    };
    let summary = RunSummary::from_report(r, name, mode, model_name);
    if clock == Clock::Wall && !r.realtime.starts_with("SCHED_FIFO") {
        eprintln!(
            "warning: the loop ran at normal priority ({}): on a loaded machine its ticks are late",
            r.realtime
        );
    }
    if args.json {
        // The events (servo alerts, the estimator's summary) go to standard error.
        for e in &r.events {
            eprintln!("event: {e}");
        }
        println!("{}", summary.to_json());
    } else {
        let vehicle = match args.links.link {
            LinkArg::Sim => format!("{model} model"),
            LinkArg::Serial => "serial link".to_string(),
        };
        print_flight(
            r,
            &summary,
            (name, mode, &vehicle),
            compensation,
            args.links.is_serial(),
        );
    }
}

/// The end-of-flight text: the outcome, the station's compensation, the link, the tracking,
/// the loop's timing, the telemetry, the links' counts over serial, events, alarms, failsafe.
fn print_flight(
    r: &pam_station::flight::runner::RunReport,
    summary: &RunSummary,
    (name, mode, vehicle): (&str, FeedForwardMode, &str),
    compensation: &str,
    serial: bool,
) {
    // The outcome first (a failsafe says so), then where the vehicle is at the end.
    let end = r.end_phase.as_str();
    let outcome = station::report::outcome_text(end, r.failsafe.map(|f| (f.reason.as_str(), f.t)));
    let after = if r.failsafe.is_some() {
        format!("; {end}")
    } else {
        String::new()
    };
    println!(
        "flight of `{name}` ({mode} feed-forward, {vehicle}): {:.1} s, {outcome}{after}",
        r.duration
    );
    println!("  station: {compensation}");
    if let Some(l) = &summary.link {
        println!("  {}", l.text());
    }
    if r.tracking.ee.first().is_some_and(|e| e.count() > 0) {
        println!("  {}", summary.tracking_line());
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
    if serial {
        println!(
            "  links: VTOL {} frames, {} rejected; arm {} packets, {} rejected",
            r.vtol_health.frames, r.vtol_health.errors, r.arm_health.frames, r.arm_health.errors
        );
    }
    for e in &r.events {
        println!("  event: {e}");
    }
    for a in &summary.alarms {
        println!("  {}", a.text());
    }
    if let Some(f) = r.failsafe {
        println!("  FAILSAFE: {} at t = {:.3} s", f.reason.as_str(), f.t);
    }
}

/// The loop's flags: the command rates (the arm's must divide the VTOL's) and the clock (a
/// serial vehicle runs in real time).
fn loop_flags(args: &FlyArgs) -> Result<((f64, f64), Clock), Fail> {
    let rates = (
        check_rate("vtol-rate", args.vtol_rate)?,
        check_rate("arm-rate", args.arm_rate)?,
    );
    let ratio = rates.0 / rates.1;
    if !(ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9) {
        return Err(Fail::BadInput(format!(
            "--arm-rate: must divide --vtol-rate (got {} Hz and {} Hz)",
            rates.1, rates.0
        )));
    }
    let clock = match args.links.link {
        LinkArg::Sim => match args.clock {
            Some(ClockArg::Wall) => Clock::Wall,
            _ => Clock::Virtual,
        },
        LinkArg::Serial => {
            if args.clock == Some(ClockArg::Virtual) {
                return Err(Fail::BadInput(
                    "--clock virtual: a serial vehicle runs in real time; use --clock wall".into(),
                ));
            }
            Clock::Wall
        }
    };
    Ok((rates, clock))
}

pub fn run_compare(args: CompareArgs) -> Result<i32, Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    // Table II is the paper's experiment: the published gains unless `--gains` names others.
    let (gains, gsource) =
        station::load_published_gains(args.gains.as_deref(), &vehicle, &vsource)?;
    eprintln!("compare: flying the gains of {}", gsource.name);
    if args.decompose {
        return decompose(&args, &vehicle, &gains, &gsource.name);
    }
    let site = super::load_site(None)?;
    let model = ModelKind::from(args.model);
    let seeds = station::compare::seeds(model);
    if args.three_ways {
        return three_ways(&args, &vehicle, &vsource, &gains, &gsource.name, &site);
    }
    let identified = if args.identify {
        let (fly_gains, fly_source) = super::load_gains(None, &vehicle, &vsource)?;
        eprintln!(
            "compare: identifying seeds {seeds:?} (identification flights with {})",
            fly_source.name
        );
        station::identify::identify_seeds(
            &vehicle,
            &vsource,
            (&fly_gains, &fly_source),
            &site,
            (model, args.state),
            &seeds,
        )?
    } else {
        Vec::new()
    };
    let runs = 9 * seeds.len();
    let bar = super::progress::Bar::new(runs, "flights", args.quiet);
    let mut table = station::compare::table(
        &vehicle,
        &gains,
        &site,
        model,
        args.state,
        args.thrust_estimator.is_on(),
        args.lag_compensation,
        &identified,
        |done, _, _, _, _| bar.set(done),
    )?;
    bar.finish();
    table.gains = gsource.name.clone();
    if args.json {
        println!("{}", station::report::to_json_line(&table));
    } else {
        println!("gains: {}", gsource.name);
        println!(
            "station's vehicle: {}; online thrust estimate: {}; lag compensation: {}",
            if args.identify {
                "identified per seed"
            } else {
                "the vehicle file"
            },
            station::on_off(args.thrust_estimator.is_on()),
            args.lag_compensation
        );
        for line in table_text(&table, args.state) {
            println!("{line}");
        }
    }
    Ok(0)
}

/// `compare --three-ways`: Table II as the paper, identified, identified + compensated.
fn three_ways(
    args: &CompareArgs,
    vehicle: &Vehicle,
    vsource: &station::Source,
    gains: &Gains,
    gains_name: &str,
    site: &pam_station::vehicle::Site,
) -> Result<i32, Fail> {
    use pam_station::flight::LagCompensation;
    let model = ModelKind::from(args.model);
    // The compensation: the servo lead wherever the plant has lags (none on the ideal model).
    // On the simulator's measured state that is the link's default. On the motion-capture
    // chain the link's default is none, since no part helped the file's values there, but once
    // the vehicle is identified the servo lead pays there too: dynamic (a) / (b) / (c) 8.7 /
    // 12.7 / 8.5 mm without it, 3.9 / 6.5 / 3.5 mm with it (docs/results.md).
    let lag = match model {
        ModelKind::Ideal => LagCompensation::NONE,
        ModelKind::Realistic => pam_station::flight::LAG_COMPENSATION_DEFAULT,
    };
    let seeds = station::compare::seeds(model);
    let (fly_gains, fly_source) = super::load_gains(None, vehicle, vsource)?;
    eprintln!(
        "compare: identifying seeds {seeds:?} (identification flights with {})",
        fly_source.name
    );
    let identified = station::identify::identify_seeds(
        vehicle,
        vsource,
        (&fly_gains, &fly_source),
        site,
        (model, args.state),
        &seeds,
    )?;
    let ways: [(&str, bool, bool, LagCompensation); 3] = [
        ("as the paper", false, false, LagCompensation::NONE),
        ("identified", true, false, LagCompensation::NONE),
        ("identified + compensated", true, true, lag),
    ];
    let per_table = 9 * seeds.len();
    let bar = super::progress::Bar::new(3 * per_table, "flights", args.quiet);
    let mut tables = Vec::new();
    for (k, (name, id, te, lag)) in ways.iter().enumerate() {
        let none = Vec::new();
        let mut t = station::compare::table(
            vehicle,
            gains,
            site,
            model,
            args.state,
            *te,
            *lag,
            if *id { &identified } else { &none },
            |done, _, _, _, _| bar.set(k * per_table + done),
        )?;
        t.gains = gains_name.to_string();
        tables.push((*name, t));
    }
    bar.finish();
    if args.json {
        #[derive(serde::Serialize)]
        struct Way<'a> {
            name: &'a str,
            #[serde(flatten)]
            table: &'a Table,
        }
        #[derive(serde::Serialize)]
        struct Out<'a> {
            three_ways: Vec<Way<'a>>,
        }
        let out = Out {
            three_ways: tables
                .iter()
                .map(|(name, table)| Way { name, table })
                .collect(),
        };
        println!("{}", station::report::to_json_line(&out));
    } else {
        println!("gains: {gains_name}");
        for (name, t) in &tables {
            println!();
            println!(
                "== {name}: online thrust estimate {}, lag compensation {}",
                station::on_off(t.thrust_estimator),
                t.lag_compensation
            );
            for line in table_text(t, args.state) {
                println!("{line}");
            }
        }
    }
    Ok(0)
}

/// `compare --decompose`: the one-at-a-time table.
fn decompose(
    args: &CompareArgs,
    vehicle: &Vehicle,
    gains: &Gains,
    gains_name: &str,
) -> Result<i32, Fail> {
    let site = super::load_site(None)?;
    let (task, _) = load_trajectory(&args.trajectory, vehicle)?;
    let task = task
        .with_ramp(3.0)
        .and_then(|t| t.with_duration(30.0))
        .map_err(|e| Fail::BadInput(format!("--trajectory {}: {e}", args.trajectory)))?;
    let mode = FeedForwardMode::from(args.feedforward);
    let runs =
        (Imperfections::NAMES.len() + 2) * station::compare::seeds(ModelKind::Realistic).len();
    let bar = super::progress::Bar::new(runs, "flights", args.quiet);
    let thrust_estimator = args.thrust_estimator.is_on();
    let rows = station::compare::decompose(
        vehicle,
        gains,
        &site,
        &task,
        mode,
        args.state,
        thrust_estimator,
        args.lag_compensation,
        |d, _| bar.set(d),
    )?;
    bar.finish();
    if args.json {
        #[derive(serde::Serialize)]
        struct Out<'a> {
            trajectory: &'a str,
            feedforward: &'a str,
            gains: &'a str,
            thrust_estimator: bool,
            lag_compensation: String,
            rows: &'a [station::compare::DecomposeRow],
        }
        let out = Out {
            trajectory: &task.name,
            feedforward: mode.as_str(),
            gains: gains_name,
            thrust_estimator,
            lag_compensation: args.lag_compensation.to_string(),
            rows: &rows,
        };
        println!("{}", station::report::to_json_line(&out));
    } else {
        println!(
            "({}) {mode}, realistic model, one imperfection at a time, mean over seeds 1-5; gains: {gains_name}; thrust estimator {}; lag compensation {}",
            task.name,
            station::on_off(thrust_estimator),
            args.lag_compensation
        );
        println!(
            "{:<12} {:>14} {:>10} {:>14} {:>10}",
            "imperfection", "EE error [mm]", "σ [mm]", "P0 error [mm]", "failsafes"
        );
        for r in &rows {
            let label = match r.imperfection.as_str() {
                "none" => "none".to_string(),
                "all" => "all".to_string(),
                n => format!("{n} alone"),
            };
            println!(
                "{label:<16} {:>14.1} {:>10.1} {:>14.1} {:>10}",
                r.ee_error_mean_m * 1e3,
                r.ee_error_std_m * 1e3,
                r.com_error_mean_m * 1e3,
                r.failsafes
            );
        }
    }
    Ok(0)
}

/// Table II as text: mean (std) [mm] per cell, the paper's in brackets, `*` where runs lost
/// control.
fn table_text(table: &Table, state: StatePath) -> Vec<String> {
    let seeds = table.seeds.len();
    let mut out = vec![format!(
        "Table II, {} model{}{}: end-effector tracking error [mm], mean (std); paper's in brackets",
        table.model,
        if state == StatePath::Mocap {
            ", state from simulated mocap + IMU (UKF)"
        } else {
            ""
        },
        if seeds > 1 {
            ", mean over seeds 1-5 (spread of the mean across seeds)"
        } else {
            ""
        }
    )];
    out.push(format!(
        "{:<6} {:>31} {:>31} {:>31}",
        "traj", "1 minimal", "2 static", "3 dynamic"
    ));
    for traj in ["a", "b", "c"] {
        let mut line = format!("({traj})  ");
        for r in table.rows.iter().filter(|r| r.trajectory == traj) {
            let mark = if r.failsafes > 0 { "*" } else { "" };
            let (mean, std, paper) = (r.ee_error_mean_m, r.ee_error_std_m, r.paper);
            let cell = if seeds > 1 {
                format!(
                    "{:.1}{mark} ({:.1}) ±{:.1} [{:.0} ({:.0})]",
                    mean * 1e3,
                    std * 1e3,
                    r.spread_m * 1e3 / 2.0,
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
        out.push(line);
    }
    let mut line = "P0 error [mm]".to_string();
    for traj in ["a", "b", "c"] {
        let p0: Vec<String> = table
            .rows
            .iter()
            .filter(|r| r.trajectory == traj)
            .map(|r| format!("{:.1}", r.com_error_mean_m * 1e3))
            .collect();
        line.push_str(&format!("  ({traj}) {}", p0.join(" / ")));
    }
    out.push(format!("{line}  (minimal / static / dynamic)"));
    out.push(table.orderings.text());
    for r in table.rows.iter().filter(|r| r.failsafes > 0) {
        out.push(format!(
            "* ({}) {}: {} of {seeds} runs lost control and ended in a failsafe; the mean covers the task until then",
            r.trajectory, r.feedforward, r.failsafes
        ));
    }
    out
}
