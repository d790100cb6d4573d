//! `pam-station tune`: the closed loop's modes and margins, and gain design.

use super::{load_trajectory, load_vehicle, refuse_overwrite, Fail, Output};
use pam_station::analysis::step::{StepMetrics, SETTLING_BAND};
use pam_station::analysis::{Analysis, LoopConfig, Margins};
use pam_station::flatness::{FeedForwardMode, Plan, Pose};
use pam_station::sim::{Imperfections, ModelKind};
use pam_station::station::step::{self, StepLoop, StepReport};
use pam_station::station::{self, stability, FlightRequest, Input, JointsInput, Source, TaskInput};
use pam_station::vehicle::{Gains, Vehicle};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct TuneArgs {
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Gains file to analyse, and the design's starting point [default: the one the vehicle
    /// file names].
    #[arg(long, value_name = "G")]
    pub gains: Option<PathBuf>,
    /// The loop to analyse: `realistic` has the rotors' and servos' lags, the +6 cm offset and
    /// the state latency; `ideal` none.
    #[arg(long, value_enum, default_value = "realistic")]
    pub model: super::sim::Model,
    /// Hover in this trajectory's start pose (preset a, b, c or a file), and also report the
    /// task's least damped instant [default: hover with the arm straight down].
    #[arg(long, short = 't', value_name = "T")]
    pub trajectory: Option<String>,
    /// Design gains for the vehicle (ζ ≥ 0.3 on every mode, ≥ 30 ms of delay margin on the
    /// realistic lags) and write them to this file, with their margins as comments.
    #[arg(long, value_name = "G2")]
    pub out: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// A step of one loop's reference, from a hover at 1 m with the links hanging down: `x` or
    /// `z` (5 cm), or a link's absolute angle `q1`, `q2` … (10°). Prints the response that the
    /// linearised loop of `--model` and `--state` predicts (delay included): rise time,
    /// overshoot, settling time. With `--fly`, flies it and compares (`docs/control.md`, "Step
    /// tests"). `pitch` is not flown yet.
    #[arg(long, value_name = "LOOP", conflicts_with_all = ["out", "trajectory"])]
    pub step: Option<String>,
    /// The step's size: metres for x and z, degrees for a link angle [default: 0.05 m, 10°].
    #[arg(
        long,
        value_name = "V",
        requires = "step",
        allow_negative_numbers = true
    )]
    pub size: Option<f64>,
    /// Fly the step (with `--step`) on `--link` and measure it: take off, hover, step, hold 5 s,
    /// land. Flown with the paper's controller alone (no lag compensation, no thrust estimate),
    /// the loop the prediction models. Exit 1 when the step was not flown or the flight ended
    /// in a failsafe.
    #[arg(long, requires = "step")]
    pub fly: bool,
    #[command(flatten)]
    pub links: super::link_args::LinkArgs,
    /// The simulator's seed (with `--fly`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Identified parameters for the station's model (with `--fly`) [default: the vehicle's
    /// file, when identified on this link].
    #[arg(long, value_name = "F", conflicts_with = "no_identified")]
    pub identified: Option<PathBuf>,
    /// Fly the vehicle file's values, even when identified ones exist (with `--fly`).
    #[arg(long)]
    pub no_identified: bool,
    /// Keep the step flight's record here (`F.rrd`: also a Rerun recording) [default: a
    /// scratch file, removed after].
    #[arg(long, value_name = "F", requires = "fly")]
    pub record: Option<PathBuf>,
    /// Stream the step flight to a live viewer (`spawn` starts one).
    #[arg(long, value_name = "URL", requires = "fly", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    pub viewer: Option<String>,
    /// Site file (geofence) for the step flight [default: assets/sites/lab.toml].
    #[arg(long, value_name = "F")]
    pub site: Option<PathBuf>,
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        "null".into()
    }
}

fn json_report(
    vehicle: &Vehicle,
    gains_name: &str,
    model: ModelKind,
    cfg: &LoopConfig,
    a: &Analysis,
    m: Option<&Margins>,
    ms: f64,
) -> String {
    let modes: Vec<String> = a
        .modes
        .iter()
        .map(|m| {
            format!(
                "{{\"name\":{},\"kind\":\"{}\",\"frequency_hz\":{},\"damping\":{},\"re_s\":{}}}",
                serde_json::Value::String(m.name.clone()),
                if m.kind == pam_station::analysis::ModeKind::Plant {
                    "plant"
                } else {
                    "fast"
                },
                num(m.frequency_hz),
                num(m.damping),
                num(m.s_re)
            )
        })
        .collect();
    let margins = match m {
        Some(m) => {
            let loops: Vec<String> = m
                .loops
                .iter()
                .map(|l| {
                    format!(
                        "{{\"loop\":\"{}\",\"lower\":{},\"upper\":{}}}",
                        l.name,
                        num(l.lower),
                        num(l.upper)
                    )
                })
                .collect();
            format!(
                ",\"gain_margins\":[{}],\"inertia_margin\":{{\"factor\":{},\"added_kg_m2\":{}}}",
                loops.join(","),
                num(m.inertia_factor),
                num(m.inertia_added)
            )
        }
        None => String::new(),
    };
    format!(
        "{{\"vehicle\":{},\"gains\":{},\"model\":\"{}\",\"loop\":{},\"stable\":{},\"delay_margin_s\":{},\"locked_pitch_inertia_kg_m2\":{},\"modes\":[{}]{margins},\"analysis_ms\":{}}}",
        serde_json::Value::String(vehicle.name.clone()),
        serde_json::Value::String(gains_name.to_string()),
        model,
        serde_json::Value::String(stability::describe_config(cfg)),
        a.stable,
        num(a.delay_margin),
        num(a.locked_pitch_inertia),
        modes.join(","),
        num(ms)
    )
}

/// The modes and margins as text lines.
pub fn text_report(a: &Analysis, m: Option<&Margins>) -> Vec<String> {
    let mut out = vec!["modes, least damped first:".to_string()];
    let fast: Vec<_> = a
        .modes
        .iter()
        .filter(|m| m.kind == pam_station::analysis::ModeKind::Fast)
        .collect();
    for mode in a.modes.iter().filter(|m| {
        m.kind == pam_station::analysis::ModeKind::Plant || m.magnitude >= 1.0 || m.damping < 0.3
    }) {
        let flag = if mode.magnitude >= 1.0 {
            "  UNSTABLE"
        } else if mode.damping < stability::MIN_SAFE_DAMPING {
            "  barely damped"
        } else {
            ""
        };
        out.push(format!(
            "  {:<20} {:>7.3} Hz   ζ = {:>7.4}   Re s = {:>+9.3} 1/s{flag}",
            mode.name, mode.frequency_hz, mode.damping, mode.s_re
        ));
    }
    if let Some(slowest) = fast.iter().map(|m| m.s_re).reduce(f64::max) {
        let zmin = fast.iter().map(|m| m.damping).fold(1.0, f64::min);
        out.push(format!(
            "  and {} fast modes (actuator lags, latency) above {:.0} Hz natural: least ζ = {zmin:.3}, slowest Re s = {slowest:.1} 1/s",
            fast.len(),
            pam_station::analysis::modes::FAST_MODE_HZ
        ));
    }
    out.push(if !a.stable {
        "delay margin: none, the loop is unstable now".to_string()
    } else if a.delay_margin.is_finite() {
        format!(
            "delay margin: {:.1} ms of extra state latency",
            a.delay_margin * 1e3
        )
    } else {
        "delay margin: no latency destabilises the loop".to_string()
    });
    out.push(format!(
        "rigid pitch inertia about the system CoM: {:.4} kg m²",
        a.locked_pitch_inertia
    ));
    if let Some(m) = m {
        out.push("gain margins (P and D of one loop scaled together):".to_string());
        for l in &m.loops {
            let lower = if l.lower > 0.0 {
                format!("×{:.3}", l.lower)
            } else {
                "none".to_string()
            };
            let upper = if l.upper.is_finite() {
                format!("×{:.2}", l.upper)
            } else {
                "none up to ×1000".to_string()
            };
            out.push(format!(
                "  {:<12} unstable below {lower:<10} and above {upper}",
                l.name
            ));
        }
        out.push(if m.inertia_factor.is_finite() {
            format!(
                "inertia margin: the base's pitch inertia may grow ×{:.2} (+{:.4} kg m²)",
                m.inertia_factor, m.inertia_added
            )
        } else {
            "inertia margin: holds up to ×100 the base's pitch inertia".to_string()
        });
    }
    out
}

fn round_gains(g: &mut Gains) {
    // Three significant figures: a file people read and edit.
    let r = |x: f64| {
        if x == 0.0 {
            0.0
        } else {
            let p = 10f64.powi(2 - x.abs().log10().floor() as i32);
            (x * p).round() / p
        }
    };
    for a in [
        &mut g.vtol.k_p0_p,
        &mut g.vtol.k_p0_d,
        &mut g.vtol.k_r0_p,
        &mut g.vtol.k_r0_d,
    ] {
        a.iter_mut().for_each(|x| *x = r(*x));
    }
    for arm in &mut g.arms {
        arm.k_p.iter_mut().for_each(|x| *x = r(*x));
        arm.k_d.iter_mut().for_each(|x| *x = r(*x));
    }
}

pub fn run(args: TuneArgs) -> Result<i32, Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    let (gains, gsource) = station::load_gains(args.gains.as_deref(), &vehicle, &vsource)?;
    let task = match &args.trajectory {
        Some(t) => Some(load_trajectory(t, &vehicle)?.0),
        None => None,
    };
    let model = ModelKind::from(args.model);
    if let Some(name) = args.step.clone() {
        return run_step(&args, &name, (vehicle, vsource), (gains, gsource), model);
    }
    let analysis_err =
        |e: pam_station::analysis::AnalysisError| Fail::BadInput(format!("{}: {e}", gsource.name));
    if let Some(out) = &args.out {
        let mut inputs = vec![PathBuf::from(&gsource.name)];
        inputs.extend(args.vehicle.clone());
        refuse_overwrite("--out", out, &inputs)?;
        let t0 = Instant::now();
        let report = stability::design(&vehicle, &gains, task.as_ref()).map_err(analysis_err)?;
        let mut g = report.gains.clone();
        round_gains(&mut g);
        let design_s = t0.elapsed().as_secs_f64();
        // The rounded gains' own numbers go into the file.
        let mut header = vec![
            format!(
                "Gains designed by `pam-station tune` for vehicle `{}`, from {}.",
                vehicle.name, gsource.name
            ),
            "Method: Nelder–Mead on the exact discrete closed loop (docs/control.md), hover"
                .to_string(),
            "with the arm at the task's start pose. Targets: ζ ≥ 0.3 on every mode, ≥ 30 ms of"
                .to_string(),
            "delay margin on the realistic lags, K^P_p0 at least the starting set's (torque"
                .to_string(),
            "joints' k^P at least half of theirs).".to_string(),
        ];
        let mut met = true;
        let mut lines = Vec::new();
        for s in stability::design_scenarios(&vehicle) {
            let op = stability::hover_point(
                &vehicle,
                task.as_ref(),
                pam_station::flatness::FeedForwardMode::Dynamic,
            )
            .map_err(analysis_err)?;
            let a = pam_station::analysis::analyse(&vehicle, &g, &s.config, &op)
                .map_err(analysis_err)?;
            let m = pam_station::analysis::margins(&vehicle, &g, &s.config, &op).ok();
            let zmin = a.modes.iter().map(|m| m.damping).fold(1.0, f64::min);
            met &= zmin >= 0.3 - 1e-9 && (!s.needs_delay_margin || a.delay_margin >= 0.030);
            header.push(String::new());
            header.push(format!(
                "{}: {}",
                s.name,
                stability::describe_config(&s.config)
            ));
            for l in text_report(&a, m.as_ref()) {
                header.push(format!("  {l}"));
            }
            lines.push(format!(
                "{}: least ζ = {zmin:.3}, delay margin {}",
                s.name,
                if a.delay_margin.is_finite() {
                    format!("{:.1} ms", a.delay_margin * 1e3)
                } else {
                    "unbounded".into()
                }
            ));
        }
        if !met {
            header.insert(
                4,
                "NOT ALL TARGETS MET: see each loop's least ζ and delay margin below.".to_string(),
            );
        }
        let mut o = Output::open(Some(out))?;
        o.write(g.to_toml(&vehicle, &header).as_bytes())?;
        o.finish()?;
        for l in &lines {
            eprintln!("{l}");
        }
        eprintln!(
            "designed in {design_s:.1} s ({} evaluations); wrote {}",
            report.evaluations,
            out.display()
        );
        if !met {
            eprintln!(
                "tune: not all targets are met (the scores above; docs/control.md says why for the shipped vehicles); the file holds the best set found"
            );
            return Ok(1);
        }
        return Ok(0);
    }
    let t0 = Instant::now();
    let (a, cfg, op) =
        stability::analyse_hover(&vehicle, &gains, model, args.links.state(), task.as_ref())
            .map_err(analysis_err)?;
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let m = if a.stable {
        Some(pam_station::analysis::margins(&vehicle, &gains, &cfg, &op).map_err(analysis_err)?)
    } else {
        None
    };
    let worst = match &task {
        Some(t) => {
            let plan = pam_station::flatness::Plan::task_only(t.clone());
            Some(
                stability::worst_instant(
                    &vehicle,
                    &gains,
                    &cfg,
                    &plan,
                    pam_station::flatness::FeedForwardMode::Dynamic,
                )
                .map_err(analysis_err)?,
            )
        }
        None => None,
    };
    if args.json {
        println!(
            "{}",
            json_report(&vehicle, &gsource.name, model, &cfg, &a, m.as_ref(), ms)
        );
    } else {
        println!(
            "{} on {}, {} model: {}; hover at 1 m",
            gsource.name,
            vehicle.name,
            model,
            stability::describe_config(&cfg)
        );
        for l in text_report(&a, m.as_ref()) {
            println!("{l}");
        }
        if let Some((t, w)) = &worst {
            if let Some(mode) = w.least_damped() {
                println!(
                    "task's least damped instant: t = {t:.2} s, the {} mode at {:.2} Hz, ζ = {:.4}; delay margin {:.1} ms",
                    mode.name,
                    mode.frequency_hz,
                    mode.damping,
                    w.delay_margin * 1e3
                );
            }
        }
        println!("analysed in {ms:.1} ms");
    }
    if let Some(v) = a.verdict() {
        return Err(Fail::BadInput(format!("{}: {v}", gsource.name)));
    }
    Ok(0)
}

/// `--size` in SI units (radians for an angle), checked: the loop's default step without it.
fn step_size(size: Option<f64>, which: StepLoop) -> Result<f64, Fail> {
    Ok(match size {
        None => which.default_step(),
        Some(v) => {
            let (limit, unit) = if which.is_angle() {
                (30.0, "°")
            } else {
                (0.5, " m")
            };
            if !(v.is_finite() && v != 0.0 && v.abs() <= limit) {
                return Err(Fail::BadInput(format!(
                    "--size: {v} is not a step: a non-zero number of at most {limit}{unit}"
                )));
            }
            if which.is_angle() {
                v.to_radians()
            } else {
                v
            }
        }
    })
}

/// `tune --step LOOP`: the prediction, and with `--fly` the flown step against it.
fn run_step(
    args: &TuneArgs,
    name: &str,
    (vehicle, vsource): (Vehicle, Source),
    (gains, gsource): (Gains, Source),
    model: ModelKind,
) -> Result<i32, Fail> {
    let which =
        StepLoop::parse(name, &vehicle).map_err(|e| Fail::BadInput(format!("--step: {e}")))?;
    let delta = step_size(args.size, which)?;
    let state = args.links.state();
    if !args.fly {
        let cfg = stability::loop_config(&vehicle, model, state);
        let predicted = step::prediction(&vehicle, &gains, &cfg, which, delta)
            .map_err(|e| Fail::BadInput(format!("{}: {e}", gsource.name)))?;
        let report = StepReport::new(which, delta, &predicted, None);
        print_step(args, &report, &cfg, None);
        return Ok(0);
    }
    let choice = args
        .links
        .choice(&vehicle, model, args.seed, Imperfections::default())?;
    let mut request = FlightRequest::new(
        TaskInput::Given(
            step::hover_task(&vehicle),
            Source::in_memory("the step test's hover"),
        ),
        FeedForwardMode::Dynamic,
        choice,
    );
    let mut ground = Pose::rest(&vehicle, 0.0);
    ground.z0 = vehicle.rest.z0;
    let plan = Plan::flight(
        &vehicle,
        step::hover_task(&vehicle),
        &ground,
        &request.pacing.plan,
    )
    .map_err(|e| Fail::BadInput(format!("the step test's hover: {e}")))?;
    let (schedule, _) = step::schedule(
        &plan,
        request.pacing.spool_up,
        request.rates.0,
        which,
        delta,
    );
    request.vehicle = Input::Given(vehicle.clone(), vsource);
    request.gains = Input::Given(gains.clone(), gsource);
    request.site = Input::File(args.site.clone());
    request.identified = super::identified_input(&args.identified, args.no_identified);
    request.joints = JointsInput::File(args.links.calibration.clone());
    request.viewer = args.viewer.clone();
    // The loop the prediction models: the paper's controller, without the station's additions.
    request.lag_compensation = Some(pam_station::flight::LagCompensation::NONE);
    request.run.thrust_estimator = false;
    request.run.autostart = false;
    request.run.schedule = schedule;
    request.run.clock = args.links.clock();
    request.run.max_time = Some(step::ARM_AT_S + plan.duration() + step::WINDOW_S + 30.0);
    // The response is read back from the record: the operator's, or one of this run's own.
    let super::Flown {
        vehicle: flown_vehicle,
        gains: flown_gains,
        outcome,
        record,
        ..
    } = super::fly_recorded(request, args.record.as_deref(), "step")?;
    // The prediction on the station's model of the vehicle, as flown (identified values
    // applied), with the gains flown.
    let cfg = stability::loop_config(&flown_vehicle, model, state);
    let predicted = step::prediction(&flown_vehicle, &flown_gains, &cfg, which, delta)
        .map_err(|e| Fail::BadInput(format!("the flown vehicle: {e}")))?;
    let measured = step::measured(&record, &flown_vehicle, which);
    let report = StepReport::new(which, delta, &predicted, measured.as_ref());
    print_step(args, &report, &cfg, Some(&outcome.outcome()));
    if measured.is_none() {
        eprintln!(
            "tune: the step was not flown: no step-test phase in the record (the flight {})",
            outcome.outcome()
        );
        return Ok(1);
    }
    if let Some(f) = &outcome.report.failsafe {
        eprintln!(
            "tune: the flight ended in a failsafe: {}",
            f.reason.as_str()
        );
        return Ok(1);
    }
    Ok(0)
}

/// The step report: JSON, or a table of predicted against measured with the disagreement in
/// words.
fn print_step(args: &TuneArgs, r: &StepReport, cfg: &LoopConfig, outcome: Option<&str>) {
    if args.json {
        println!("{}", r.json());
        return;
    }
    let (scale, unit) = if r.which.is_angle() {
        (1f64.to_degrees(), "°")
    } else {
        (1.0, " m")
    };
    println!(
        "step of {} by {:+.3}{unit} from a hover at 1 m; prediction on {}",
        r.which.name(),
        r.delta * scale,
        stability::describe_config(cfg)
    );
    let time = |t: Option<f64>| t.map_or("not reached".to_string(), |t| format!("{t:.3} s"));
    let row = |what: &str, m: &StepMetrics| {
        println!(
            "  {what:<9} rise time (10–90 %) {:>12}   overshoot {:>5.1} %   settling (±{:.0} %) {:>12}",
            time(m.rise_time),
            m.overshoot * 100.0,
            SETTLING_BAND * 100.0,
            time(m.settling_time)
        )
    };
    row("predicted", &r.predicted);
    if let Some(m) = &r.measured {
        row("measured", m);
        match &r.disagreement {
            Some(d) => println!("{d}"),
            None => println!("the flight agrees with the prediction"),
        }
    }
    if let Some(o) = outcome {
        println!("the flight {o}");
    }
}
