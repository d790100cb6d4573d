//! `pam-station nominal`: the nominal states and inputs of a trajectory as CSV.

use super::{check_flag, load_trajectory, load_vehicle, push_num, Fail, Output};
use pam_station::flatness::{
    sample_count, sweep, FeedForwardMode, Plan, PlanParams, Pose, Workspace,
};
use pam_station::vehicle::Vehicle;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct NominalArgs {
    /// Trajectory: a preset name (a, b, c of the paper's Table I) or a trajectory file.
    #[arg(long, short = 't', value_name = "T")]
    pub trajectory: String,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Feed-forward mode of the input columns (the state columns are always the dynamic nominal).
    #[arg(long, value_enum, default_value = "dynamic", value_name = "M")]
    pub feedforward: Mode,
    /// Sample rate [Hz], from 1 to 2000.
    #[arg(long, default_value_t = 1000.0, value_name = "HZ")]
    pub rate: f64,
    /// Ramp-in/ramp-out time [s], overriding the trajectory file's; 0 is the pure sine.
    #[arg(long, value_name = "S")]
    pub ramp: Option<f64>,
    /// Oscillation time at full amplitude [s], overriding the trajectory file's.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Print the whole flight from the ground (take-off, unfold, task, hover, fold, land)
    /// instead of the task alone.
    #[arg(long)]
    pub plan: bool,
    /// Write the CSV here instead of standard output (never over one of the input files).
    #[arg(long, value_name = "F.csv")]
    pub out: Option<PathBuf>,
    /// Refuse to write more rows than this (about 400 bytes each): a guard against a rate or
    /// duration typed wrong. Raise it to write a longer CSV.
    #[arg(long, default_value_t = DEFAULT_MAX_ROWS, value_name = "N")]
    pub max_rows: usize,
    /// No progress bar (one shows on a terminal for exports over 100 000 rows).
    #[arg(long)]
    pub quiet: bool,
}

/// Exports at least this long show a progress bar on a terminal.
const PROGRESS_ROWS: usize = 100_000;

/// `--max-rows`' default: ten minutes at 1 kHz, about 0.4 GB of CSV.
pub const DEFAULT_MAX_ROWS: usize = 600_001;

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Mode {
    Minimal,
    Static,
    Dynamic,
}

impl From<Mode> for FeedForwardMode {
    fn from(m: Mode) -> Self {
        match m {
            Mode::Minimal => FeedForwardMode::Minimal,
            Mode::Static => FeedForwardMode::Static,
            Mode::Dynamic => FeedForwardMode::Dynamic,
        }
    }
}

/// The CSV header of CONVENTIONS §4.
pub fn header(vehicle: &Vehicle) -> String {
    let mut h = String::from("t,x0,z0,dx0,dz0,ddx0,ddz0,theta0,dtheta0,ddtheta0,u_t,u_r");
    for (i, j) in vehicle.link_indices() {
        let l = Vehicle::link_label(i, j);
        for c in ["q", "theta", "dtheta", "ddtheta", "tau"] {
            h.push_str(&format!(",{c}_{l}"));
        }
    }
    for r in 0..vehicle.rotors.count() {
        h.push_str(&format!(",f_{}", r + 1));
    }
    h
}

pub fn run(args: NominalArgs) -> Result<(), Fail> {
    let rate = super::check_rate("rate", args.rate)?;
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    let (mut task, tsource) = load_trajectory(&args.trajectory, &vehicle)?;
    if let Some(r) = args.ramp {
        task = task
            .with_ramp(check_flag("ramp", r, 0.0, false)?)
            .map_err(|e| Fail::BadInput(format!("--ramp: {e}")))?;
    }
    if let Some(d) = args.duration {
        task = task
            .with_duration(check_flag("duration", d, 0.0, false)?)
            .map_err(|e| Fail::BadInput(format!("--duration: {e}")))?;
    }
    let plan = if args.plan {
        let start_x = task.x.offset;
        let ground = Pose::rest(&vehicle, start_x);
        Plan::flight(&vehicle, task, &ground, &PlanParams::default())
            .map_err(|e| Fail::BadInput(format!("{}: --plan: {e}", tsource.name)))?
    } else {
        Plan::task_only(task)
    };
    if !vehicle.is_protocentric() {
        eprintln!(
            "note: {}: the arms are not attached at P0; the nominal includes their offset (θ0 solved as a fixed point, docs/flatness.md)",
            vsource.name
        );
    }

    let rows = sample_count(plan.duration(), rate);
    if rows > args.max_rows {
        return Err(Fail::BadInput(format!(
            "{} s at --rate {rate} Hz is {rows} rows, more than --max-rows {} (raise it to write them)",
            plan.duration(),
            args.max_rows
        )));
    }
    if let Some(out) = &args.out {
        let inputs = [&vsource.name, &tsource.name].map(PathBuf::from);
        super::refuse_overwrite("--out", out, &inputs)?;
    }
    let mode = FeedForwardMode::from(args.feedforward);
    let mut ws = Workspace::new(&vehicle);
    let mut out = Output::open(args.out.as_ref())?;
    let mut line = header(&vehicle);
    line.push('\n');
    out.write(line.as_bytes())?;
    let mut io_error = None;
    let bar = super::progress::Bar::new(rows, "rows", args.quiet || rows < PROGRESS_ROWS);
    let mut written = 0usize;
    let report = sweep(&vehicle, &plan, mode, rate, &mut ws, |n, ws| {
        if io_error.is_some() {
            return;
        }
        written += 1;
        if written.is_multiple_of(4096) {
            bar.set(written);
        }
        line.clear();
        for v in [
            n.t, n.p0[0], n.p0[1], n.dp0[0], n.dp0[1], n.ddp0[0], n.ddp0[1], n.theta0, n.dtheta0,
            n.ddtheta0, n.u_t_ff, n.u_r_ff,
        ] {
            push_num(&mut line, v);
            line.push(',');
        }
        for l in &ws.links {
            for v in [l.q, l.theta, l.dtheta, l.ddtheta, l.tau_ff] {
                push_num(&mut line, v);
                line.push(',');
            }
        }
        for f in &ws.thrusts {
            push_num(&mut line, *f);
            line.push(',');
        }
        line.pop();
        line.push('\n');
        if let Err(e) = out.write(line.as_bytes()) {
            io_error = Some(e);
        }
    })
    .map_err(|e| Fail::BadInput(format!("{}: {e}", tsource.name)))?;
    bar.finish();
    if let Some(e) = io_error {
        return Err(e);
    }
    out.finish()?;
    eprint!("{report}");
    Ok(())
}
