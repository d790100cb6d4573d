//! Parameter studies (`pam-station sweep`, `docs/sweeps.md`): one trajectory and feed-forward
//! mode flown over a range of seeds and a set of varied parameters (the realistic model's
//! imperfection sizes, any gain, the trajectory's amplitude and frequency), every flight whole
//! and headless as [`super::compare`] flies them, on every core.
//!
//! A run's row depends only on the sweep file and its index, never on the thread count or on
//! which chunk ran it: the runs are listed up front, each flight is deterministic on the virtual
//! clock, and rows are kept in the runs' order. So a sweep split into chunks on a cluster
//! ([`chunk_range`], [`Manifest`]) and collected gives the rows of a local run, byte for byte.

use super::{
    compare, run, FlightRequest, IdentifiedInput, Input, LinkChoice, Source, StationError,
    TaskInput,
};
use crate::flatness::{FeedForwardMode, Trajectory};
use crate::flight::runner::RunReport;
use crate::link::StatePath;
use crate::sim::{ModelKind, Rng, SimConfig, Sizes};
use crate::vehicle::{Gains, Site, Vehicle};
use serde::{Deserialize, Serialize};

/// The most runs a sweep flies without being told `--yes` (`max_runs` in the file).
pub const DEFAULT_MAX_RUNS: usize = 10_000;

/// Bins per parameter in the summary by default (`bins` in the file).
pub const DEFAULT_BINS: usize = 5;

/// The parameters a sweep can vary besides the gains (`gains.<field>`), with their unit and
/// what they are.
pub const PARAMETERS: [(&str, &str, &str); 8] = [
    (
        "sim.mass_mismatch",
        "-",
        "half-width of the mass and inertia mismatch, default 0.05",
    ),
    (
        "sim.state_latency",
        "s",
        "measured-state latency, default 0.005",
    ),
    ("sim.servo_lag", "s", "servo time constant, default 0.02"),
    ("sim.rotor_lag", "s", "rotor time constant, default 0.02"),
    (
        "sim.offset",
        "m",
        "attachment offset along +z0, default 0.06",
    ),
    (
        "sim.noise_scale",
        "-",
        "scale of the state noise σ, default 1",
    ),
    (
        "trajectory.amplitude_scale",
        "-",
        "scale of every output's amplitude, default 1",
    ),
    (
        "trajectory.omega",
        "rad/s",
        "every output's angular frequency, default the file's",
    ),
];

/// The sweep file as written (TOML, `docs/sweeps.md`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    trajectory: String,
    #[serde(default = "default_feedforward")]
    feedforward: String,
    #[serde(default = "default_model")]
    model: String,
    #[serde(default = "default_state")]
    state: String,
    vehicle: Option<String>,
    gains: Option<String>,
    #[serde(default = "default_ramp")]
    ramp: f64,
    #[serde(default = "default_duration")]
    duration: f64,
    seeds: SeedRange,
    #[serde(default = "default_sampling")]
    sampling: String,
    samples: Option<usize>,
    #[serde(default = "default_sampling_seed")]
    sampling_seed: u64,
    #[serde(default = "default_bins")]
    bins: usize,
    #[serde(default = "default_max_runs")]
    max_runs: usize,
    #[serde(default)]
    vary: Vec<VaryFile>,
    #[serde(default)]
    pacing: std::collections::BTreeMap<String, f64>,
}

/// `[pacing]`'s bounds, in the order of [`super::Pacing::NAMES`]: unit, the smallest and
/// largest value taken, and whether the smallest is allowed itself.
const PACING_BOUNDS: [(&str, f64, f64, bool); 7] = [
    ("m/s", 0.0, 5.0, false),
    ("m/s", 0.0, 5.0, false),
    ("rad/s", 0.0, 10.0, false),
    ("s", 0.0, 60.0, true),
    ("s", 0.0, 60.0, false),
    ("s", 0.0, 60.0, true),
    ("s", 0.0, 60.0, true),
];

/// `[pacing]`: the whole flight around the task, briskly (`docs/sweeps.md`); a field not given
/// keeps a first flight's value ([`super::Pacing::default`]).
fn pacing_of(
    file: &str,
    table: &std::collections::BTreeMap<String, f64>,
) -> Result<super::Pacing, StationError> {
    let names = super::Pacing::NAMES;
    let mut p = super::Pacing::default();
    for (name, &x) in table {
        let field = format!("pacing.{name}");
        let Some(k) = names.iter().position(|n| n == name) else {
            return Err(bad(
                file,
                &field,
                format!("unknown field (expected one of {})", names.join(", ")),
            ));
        };
        let (unit, lo, hi, closed) = PACING_BOUNDS[k];
        let above = if closed { x >= lo } else { x > lo };
        if !(x.is_finite() && above && x <= hi) {
            let low = if closed { "≥" } else { ">" };
            return Err(bad(
                file,
                &field,
                format!("must be {low} {lo} and ≤ {hi} [{unit}] (got {x})"),
            ));
        }
        *p.values_mut()[k] = x;
    }
    Ok(p)
}

fn default_feedforward() -> String {
    "dynamic".into()
}
fn default_model() -> String {
    "realistic".into()
}
fn default_state() -> String {
    "sim".into()
}
fn default_ramp() -> f64 {
    3.0
}
fn default_duration() -> f64 {
    30.0
}
fn default_sampling() -> String {
    "grid".into()
}
fn default_sampling_seed() -> u64 {
    1
}
fn default_bins() -> usize {
    DEFAULT_BINS
}
fn default_max_runs() -> usize {
    DEFAULT_MAX_RUNS
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct SeedRange {
    from: u64,
    to: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct VaryFile {
    parameter: String,
    values: Option<Vec<f64>>,
    from: Option<f64>,
    to: Option<f64>,
    steps: Option<usize>,
}

/// How the parameters' values are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sampling {
    /// Every combination of every parameter's values (the first parameter outermost).
    Grid,
    /// `samples` runs per seed, each drawing every parameter uniformly from its range (or its
    /// list) with the sampling seed.
    Random { samples: usize, seed: u64 },
}

/// One varied parameter's values.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    List(Vec<f64>),
    /// From `from` to `to` inclusive; `steps` evenly spaced values on a grid.
    Range {
        from: f64,
        to: f64,
        steps: Option<usize>,
    },
}

/// What a parameter changes in a run.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// A size of the realistic model (`sim.*`).
    Sim(&'static str),
    /// A field of the gains file: its TOML path (`vtol.k_p0_p`, `arms[0].k_p[1]`).
    Gains(String),
    TrajectoryAmplitudeScale,
    TrajectoryOmega,
}

/// One varied parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// As the file names it, and the column's name.
    pub name: String,
    pub target: Target,
    pub values: Values,
}

/// A validated sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// The sweep file's name, for messages.
    pub file: String,
    pub trajectory: String,
    pub feedforward: FeedForwardMode,
    pub model: ModelKind,
    pub state: StatePath,
    pub vehicle: Option<String>,
    pub gains: Option<String>,
    /// The task's ramp and hold [s] (default Table II's: 3 s and 30 s).
    pub ramp: f64,
    pub duration: f64,
    pub seeds: (u64, u64),
    pub sampling: Sampling,
    pub bins: usize,
    pub max_runs: usize,
    pub parameters: Vec<Parameter>,
    /// How briskly each flight gets to its task and back (`[pacing]`, default a first
    /// flight's).
    pub pacing: super::Pacing,
}

/// One run to fly: its index, seed and each parameter's value (in the parameters' order).
#[derive(Debug, Clone, PartialEq)]
pub struct RunPoint {
    pub run: usize,
    pub seed: u64,
    pub values: Vec<f64>,
}

fn bad(file: &str, field: &str, why: impl std::fmt::Display) -> StationError {
    StationError::BadInput(format!("{file}: {field}: {why}"))
}

/// Bounds of a `sim.*` size: (least, most, whether the least is excluded).
fn sim_bounds(name: &str) -> (f64, f64, bool) {
    match name {
        "sim.mass_mismatch" => (0.0, 0.5, false),
        "sim.state_latency" => (0.0, 0.5, false),
        "sim.servo_lag" | "sim.rotor_lag" => (0.0, 1.0, true),
        "sim.offset" => (-0.5, 0.5, false),
        "sim.noise_scale" => (0.0, 100.0, false),
        _ => (f64::NEG_INFINITY, f64::INFINITY, false),
    }
}

impl Sweep {
    /// Parses and checks a sweep file; every error names the file and the field.
    pub fn from_toml(file: &str, text: &str) -> Result<Self, StationError> {
        let f: SweepFile = toml::from_str(text).map_err(|e| {
            let msg = e.message().to_string();
            match e.span() {
                Some(span) => {
                    let line = text[..span.start.min(text.len())].lines().count().max(1);
                    StationError::BadInput(format!("{file}: line {line}: {msg}"))
                }
                None => StationError::BadInput(format!("{file}: {msg}")),
            }
        })?;
        let feedforward: FeedForwardMode = f
            .feedforward
            .parse()
            .map_err(|e| bad(file, "feedforward", e))?;
        let model = match f.model.as_str() {
            "ideal" => ModelKind::Ideal,
            "realistic" => ModelKind::Realistic,
            o => {
                return Err(bad(
                    file,
                    "model",
                    format!("`{o}` (expected ideal or realistic)"),
                ))
            }
        };
        let state = match f.state.as_str() {
            "sim" => StatePath::Sim,
            "mocap" => StatePath::Mocap,
            o => return Err(bad(file, "state", format!("`{o}` (expected sim or mocap)"))),
        };
        for (field, v) in [("ramp", f.ramp), ("duration", f.duration)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(
                    file,
                    field,
                    format!("must be a finite number ≥ 0 [s] (got {v})"),
                ));
            }
        }
        if f.seeds.from > f.seeds.to {
            return Err(bad(
                file,
                "seeds",
                format!(
                    "empty range: from = {} is after to = {}",
                    f.seeds.from, f.seeds.to
                ),
            ));
        }
        let sampling = match (f.sampling.as_str(), f.samples) {
            ("grid", None) => Sampling::Grid,
            ("grid", Some(_)) => {
                return Err(bad(file, "samples", "only with sampling = \"random\""));
            }
            ("random", Some(0)) => return Err(bad(file, "samples", "empty: must be at least 1")),
            ("random", Some(samples)) => Sampling::Random {
                samples,
                seed: f.sampling_seed,
            },
            ("random", None) => {
                return Err(bad(
                    file,
                    "samples",
                    "sampling = \"random\" needs samples = N",
                ));
            }
            (o, _) => {
                return Err(bad(
                    file,
                    "sampling",
                    format!("`{o}` (expected grid or random)"),
                ));
            }
        };
        if f.bins == 0 {
            return Err(bad(file, "bins", "must be at least 1"));
        }
        let mut parameters: Vec<Parameter> = Vec::new();
        for (i, v) in f.vary.iter().enumerate() {
            let field = |k: &str| format!("vary[{i}].{k}");
            let name = v.parameter.trim().to_string();
            if parameters.iter().any(|p| p.name == name) {
                return Err(bad(
                    file,
                    &field("parameter"),
                    format!("`{name}` is varied twice"),
                ));
            }
            let target = if let Some(path) = name.strip_prefix("gains.") {
                Target::Gains(path.to_string())
            } else if name == "trajectory.amplitude_scale" {
                Target::TrajectoryAmplitudeScale
            } else if name == "trajectory.omega" {
                Target::TrajectoryOmega
            } else if let Some((p, _, _)) = PARAMETERS.iter().find(|(p, _, _)| *p == name) {
                Target::Sim(p)
            } else {
                return Err(bad(
                    file,
                    &field("parameter"),
                    format!(
                        "unknown parameter `{name}` (expected gains.<field of the gains file> or one of {})",
                        PARAMETERS.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
                    ),
                ));
            };
            if let Target::Sim(_) = target {
                if model != ModelKind::Realistic {
                    return Err(bad(
                        file,
                        &field("parameter"),
                        format!("`{name}`: only the realistic model has imperfections to size (model = \"realistic\")"),
                    ));
                }
                if state == StatePath::Mocap
                    && matches!(name.as_str(), "sim.state_latency" | "sim.noise_scale")
                {
                    return Err(bad(
                        file,
                        &field("parameter"),
                        format!("`{name}` sizes the simulator's measured state, which state = \"mocap\" does not fly (use state = \"sim\")"),
                    ));
                }
            }
            let values = match (&v.values, v.from, v.to) {
                (Some(list), None, None) => {
                    if v.steps.is_some() {
                        return Err(bad(file, &field("steps"), "only with from and to"));
                    }
                    if list.is_empty() {
                        return Err(bad(file, &field("values"), "empty list"));
                    }
                    Values::List(list.clone())
                }
                (None, Some(from), Some(to)) => {
                    if !(from.is_finite() && to.is_finite()) || from > to {
                        return Err(bad(
                            file,
                            &field("from"),
                            format!("empty range: from = {from} to = {to}"),
                        ));
                    }
                    match (sampling, v.steps) {
                        (Sampling::Grid, None) => {
                            return Err(bad(
                                file,
                                &field("steps"),
                                "a grid needs steps = N (values from `from` to `to`)",
                            ));
                        }
                        (Sampling::Grid, Some(0)) => {
                            return Err(bad(file, &field("steps"), "empty range: steps = 0"));
                        }
                        (Sampling::Random { .. }, Some(_)) => {
                            return Err(bad(
                                file,
                                &field("steps"),
                                "only with sampling = \"grid\" (random draws from the range)",
                            ));
                        }
                        _ => {}
                    }
                    Values::Range {
                        from,
                        to,
                        steps: v.steps,
                    }
                }
                _ => {
                    return Err(bad(
                        file,
                        &field("parameter"),
                        format!("`{name}`: give either values = [...] or from, to (and steps on a grid)"),
                    ));
                }
            };
            let p = Parameter {
                name,
                target,
                values,
            };
            for x in p.extremes() {
                check_value(&p, x).map_err(|e| bad(file, &field("parameter"), e))?;
            }
            parameters.push(p);
        }
        Ok(Self {
            file: file.to_string(),
            trajectory: f.trajectory,
            feedforward,
            model,
            state,
            vehicle: f.vehicle,
            gains: f.gains,
            ramp: f.ramp,
            duration: f.duration,
            seeds: (f.seeds.from, f.seeds.to),
            sampling,
            bins: f.bins,
            max_runs: f.max_runs,
            parameters,
            pacing: pacing_of(file, &f.pacing)?,
        })
    }

    /// How many runs: points × seeds (saturating).
    pub fn run_count(&self) -> usize {
        let seeds = (self.seeds.1 - self.seeds.0).saturating_add(1) as usize;
        let points = match self.sampling {
            Sampling::Random { samples, .. } => samples,
            Sampling::Grid => self
                .parameters
                .iter()
                .fold(1usize, |n, p| n.saturating_mul(p.grid().len())),
        };
        points.saturating_mul(seeds)
    }

    /// Refuses more runs than the cap unless `yes`.
    pub fn check_cap(&self, yes: bool) -> Result<(), StationError> {
        let n = self.run_count();
        if n > self.max_runs && !yes {
            return Err(bad(
                &self.file,
                "max_runs",
                format!(
                    "the sweep has {n} runs, more than the cap of {} (raise max_runs or pass --yes)",
                    self.max_runs
                ),
            ));
        }
        Ok(())
    }

    /// Every run in order. On a grid each point is flown with every seed; at random every run
    /// draws its own point (Monte Carlo), `samples` runs per seed, the draws made in the runs'
    /// order from the sampling seed, so the list is the same wherever it is made.
    pub fn runs(&self) -> Vec<RunPoint> {
        let seeds: Vec<u64> = (self.seeds.0..=self.seeds.1).collect();
        let mut out = Vec::new();
        match self.sampling {
            Sampling::Grid => {
                let mut pts = vec![Vec::new()];
                for p in &self.parameters {
                    let g = p.grid();
                    pts = pts
                        .into_iter()
                        .flat_map(|pt| {
                            g.iter().map(move |x| {
                                let mut q = pt.clone();
                                q.push(*x);
                                q
                            })
                        })
                        .collect();
                }
                for pt in pts {
                    for &seed in &seeds {
                        out.push(RunPoint {
                            run: out.len(),
                            seed,
                            values: pt.clone(),
                        });
                    }
                }
            }
            Sampling::Random { samples, seed } => {
                let mut rng = Rng::new(seed);
                for _ in 0..samples {
                    for &s in &seeds {
                        let values = self.parameters.iter().map(|p| p.draw(&mut rng)).collect();
                        out.push(RunPoint {
                            run: out.len(),
                            seed: s,
                            values,
                        });
                    }
                }
            }
        }
        out
    }

    /// The parameters' names, in order.
    pub fn names(&self) -> Vec<String> {
        self.parameters.iter().map(|p| p.name.clone()).collect()
    }
}

impl Parameter {
    /// The values on a grid (a list as given; a range's `steps` evenly spaced values).
    pub fn grid(&self) -> Vec<f64> {
        match &self.values {
            Values::List(v) => v.clone(),
            Values::Range { from, to, steps } => {
                let n = steps.unwrap_or(1).max(1);
                if n == 1 {
                    return vec![*from];
                }
                (0..n)
                    .map(|k| from + (to - from) * k as f64 / (n - 1) as f64)
                    .collect()
            }
        }
    }

    /// One random value: uniform over the range, or one of the list's.
    fn draw(&self, rng: &mut Rng) -> f64 {
        match &self.values {
            Values::List(v) => v[((rng.uniform() * v.len() as f64) as usize).min(v.len() - 1)],
            Values::Range { from, to, .. } => from + (to - from) * rng.uniform(),
        }
    }

    /// The smallest and largest value it can take.
    pub fn extremes(&self) -> [f64; 2] {
        match &self.values {
            Values::List(v) => [
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ],
            Values::Range { from, to, .. } => [*from, *to],
        }
    }
}

/// Checks one value of a parameter against what it sizes (the gains are checked by their own
/// file's rules when a run is built).
fn check_value(p: &Parameter, x: f64) -> Result<(), String> {
    if !x.is_finite() {
        return Err(format!("`{}`: {x} is not finite", p.name));
    }
    let (lo, hi, strict) = match &p.target {
        Target::Sim(n) => sim_bounds(n),
        Target::TrajectoryAmplitudeScale => (0.0, 10.0, false),
        Target::TrajectoryOmega => (0.0, crate::flatness::MAX_OMEGA_RAD_S, true),
        Target::Gains(_) => return Ok(()),
    };
    let ok = if strict { x > lo } else { x >= lo } && x <= hi;
    if ok {
        Ok(())
    } else {
        let rel = if strict { "above" } else { "from" };
        Err(format!(
            "`{}`: {x} is out of range ({rel} {lo} to {hi})",
            p.name
        ))
    }
}

/// Sets a field of a gains file (TOML): `path` is `vtol.k_p0_p`, `vtol.k_p0_p[2]` or
/// `arms[0].k_p[1]`; a whole array takes the value in every component.
fn set_gain(table: &mut toml::Table, path: &str, x: f64) -> Result<(), String> {
    let unknown = || format!("the gains file has no field `{path}`");
    let mut parts = path.split('.').peekable();
    let mut node: Option<&mut toml::Value> = None;
    while let Some(part) = parts.next() {
        let (key, rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        let here = match node {
            None => table.get_mut(key),
            Some(toml::Value::Table(t)) => t.get_mut(key),
            Some(_) => None,
        };
        let mut cur = here.ok_or_else(unknown)?;
        let mut rest = rest;
        while let Some(r) = rest.strip_prefix('[') {
            let end = r.find(']').ok_or_else(unknown)?;
            let k: usize = r[..end].parse().map_err(|_| unknown())?;
            cur = match cur {
                toml::Value::Array(a) => a.get_mut(k).ok_or_else(unknown)?,
                _ => return Err(unknown()),
            };
            rest = &r[end + 1..];
        }
        if !rest.is_empty() {
            return Err(unknown());
        }
        if parts.peek().is_none() {
            return match cur {
                toml::Value::Float(_) | toml::Value::Integer(_) => {
                    *cur = toml::Value::Float(x);
                    Ok(())
                }
                toml::Value::Array(a)
                    if a.iter()
                        .all(|v| matches!(v, toml::Value::Float(_) | toml::Value::Integer(_))) =>
                {
                    a.iter_mut().for_each(|v| *v = toml::Value::Float(x));
                    Ok(())
                }
                _ => Err(format!("`{path}` is not a number or a list of numbers")),
            };
        }
        node = Some(cur);
    }
    Err(unknown())
}

/// What the sweep flies, loaded once: the vehicle, the base gains (and their file's text, for
/// `gains.*`), the site and the task.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub vehicle: Vehicle,
    pub gains: Gains,
    pub gains_name: String,
    pub gains_text: String,
    pub site: Site,
    pub task: Trajectory,
}

/// One run, ready to fly.
#[derive(Debug, Clone)]
pub struct RunSetup {
    pub point: RunPoint,
    pub gains: Gains,
    pub task: Trajectory,
    pub sizes: Sizes,
}

/// Builds every run's gains, task and sizes before anything flies, so a bad value stops the
/// sweep at once, naming the parameter.
pub fn build_runs(
    sweep: &Sweep,
    loaded: &Loaded,
    points: &[RunPoint],
) -> Result<Vec<RunSetup>, StationError> {
    let base_table: Option<toml::Table> = if sweep
        .parameters
        .iter()
        .any(|p| matches!(p.target, Target::Gains(_)))
    {
        Some(toml::from_str(&loaded.gains_text).map_err(|e| {
            StationError::BadInput(format!("{}: {}", loaded.gains_name, e.message()))
        })?)
    } else {
        None
    };
    let mut out = Vec::with_capacity(points.len());
    for pt in points {
        let mut sizes = Sizes::default();
        let mut task = loaded.task.clone();
        let mut table = base_table.clone();
        for (p, &x) in sweep.parameters.iter().zip(&pt.values) {
            let named = |e: String| {
                StationError::BadInput(format!("{}: vary `{}` = {x}: {e}", sweep.file, p.name))
            };
            check_value(p, x).map_err(named)?;
            match &p.target {
                Target::Sim(n) => {
                    let slot = match *n {
                        "sim.mass_mismatch" => &mut sizes.mass_mismatch,
                        "sim.state_latency" => &mut sizes.state_latency,
                        "sim.servo_lag" => &mut sizes.servo_lag,
                        "sim.rotor_lag" => &mut sizes.rotor_lag,
                        "sim.offset" => &mut sizes.offset,
                        _ => &mut sizes.noise_scale,
                    };
                    *slot = Some(x);
                }
                Target::TrajectoryAmplitudeScale => {
                    task.x.amplitude *= x;
                    task.z.amplitude *= x;
                    task.q.iter_mut().for_each(|q| q.amplitude *= x);
                }
                Target::TrajectoryOmega => {
                    task.x.omega = x;
                    task.z.omega = x;
                    task.q.iter_mut().for_each(|q| q.omega = x);
                }
                Target::Gains(path) => {
                    if let Some(t) = table.as_mut() {
                        set_gain(t, path, x).map_err(named)?;
                    }
                }
            }
        }
        let gains = match table {
            Some(t) => {
                let text = toml::to_string(&t).map_err(|e| {
                    StationError::Runtime(format!(
                        "{}: re-writing the gains: {e}",
                        loaded.gains_name
                    ))
                })?;
                Gains::from_toml(&text, &loaded.vehicle).map_err(|e| {
                    StationError::BadInput(format!(
                        "{}: run {} ({}): the varied gains of {}: {e}",
                        sweep.file,
                        pt.run,
                        describe_point(sweep, pt),
                        loaded.gains_name
                    ))
                })?
            }
            None => loaded.gains.clone(),
        };
        out.push(RunSetup {
            point: pt.clone(),
            gains,
            task,
            sizes,
        });
    }
    Ok(out)
}

fn describe_point(sweep: &Sweep, pt: &RunPoint) -> String {
    let mut s = format!("seed {}", pt.seed);
    for (p, x) in sweep.parameters.iter().zip(&pt.values) {
        s.push_str(&format!(", {} = {x}", p.name));
    }
    s
}

/// A failsafe, as a row holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowFailsafe {
    pub reason: String,
    /// Since the start of the flight [s].
    pub t_s: f64,
}

/// One run's result: its parameters and what the flight measured (ground truth, over the
/// task's steady oscillation, CONVENTIONS §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub run: usize,
    pub seed: u64,
    /// Each varied parameter's value, in the sweep's order.
    pub values: Vec<f64>,
    /// `None` when the flight never reached the steady oscillation (or was refused).
    pub ee_error_mean_m: Option<f64>,
    pub ee_error_std_m: Option<f64>,
    pub com_error_mean_m: Option<f64>,
    pub joint_error_mean_rad: Option<f64>,
    pub failsafe: Option<RowFailsafe>,
    /// Flight time [s].
    pub flight_time_s: f64,
    /// The arming checks refused the flight: why (an infeasible trajectory, say). Not flown.
    pub refused: Option<String>,
}

impl Row {
    /// A run that failed: ended in a failsafe, or was refused.
    pub fn failed(&self) -> bool {
        self.failsafe.is_some() || self.refused.is_some()
    }

    fn from_report(point: &RunPoint, r: &RunReport) -> Self {
        let ee = r.tracking.ee.first().copied().unwrap_or_default();
        let some = |x: f64| x.is_finite().then_some(x);
        let reached = ee.count() > 0;
        Self {
            run: point.run,
            seed: point.seed,
            values: point.values.clone(),
            ee_error_mean_m: reached.then(|| ee.mean()).and_then(some),
            ee_error_std_m: reached.then(|| ee.std()).and_then(some),
            com_error_mean_m: reached.then(|| r.tracking.com.mean()).and_then(some),
            joint_error_mean_rad: reached.then(|| r.tracking.joint.mean()).and_then(some),
            failsafe: r.failsafe.map(|f| RowFailsafe {
                reason: f.reason.as_str().to_string(),
                t_s: f.t,
            }),
            flight_time_s: r.duration,
            refused: None,
        }
    }
}

/// Flies `runs` on `threads` threads (`None`: every core), calling `progress(done, total)` as
/// each ends; the rows come back in the runs' order. A flight the arming checks refuse is a
/// row (`refused`); any other failure stops the sweep.
pub fn fly_runs(
    sweep: &Sweep,
    loaded: &Loaded,
    runs: &[RunSetup],
    threads: Option<usize>,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Vec<Row>, StationError> {
    let results = compare::run_jobs(
        runs,
        threads,
        |r| {
            let config = SimConfig {
                sizes: r.sizes,
                ..SimConfig::seeded(sweep.model, r.point.seed)
            };
            // The link is this run's own: the sweep sizes its model's imperfections.
            let link = super::connect::sim_link_with(&loaded.vehicle, config, sweep.state);
            let choice = LinkChoice::Sim {
                model: sweep.model,
                seed: r.point.seed,
                state: sweep.state,
                without: crate::sim::Imperfections::default(),
                physics_rate: None,
            };
            let mut request = FlightRequest::new(
                TaskInput::Given(r.task.clone(), Source::in_memory(&r.task.name)),
                sweep.feedforward,
                choice,
            );
            request.vehicle = Input::Given(
                loaded.vehicle.clone(),
                Source::in_memory("the sweep's vehicle"),
            );
            request.gains = Input::Given(r.gains.clone(), Source::in_memory("the run's gains"));
            request.site = Input::Given(loaded.site.clone(), Source::in_memory("the sweep's site"));
            request.identified = IdentifiedInput::Off;
            request.pacing = sweep.pacing;
            // As `compare`: the paper's loop, without the online thrust estimate or the lag
            // compensation, so that a study of the model's imperfections sees them
            // (docs/sweeps.md). Nobody reads the samples.
            request.stability_check = false;
            request.lag_compensation = Some(crate::flight::LagCompensation::NONE);
            request.run = run::StartOptions {
                headless: true,
                thrust_estimator: false,
                ..run::StartOptions::default()
            };
            let prepared = super::prepare(request)?;
            match prepared.start(link) {
                Ok(f) => f.finish().map(|o| Ok(o.report)),
                // Refused at arming (bad input): a row, not the end of the sweep.
                Err(failed) if failed.error.is_bad_input() => Ok(Err(failed.error.to_string())),
                Err(failed) => Err(failed.error),
            }
        },
        |done, total, _| progress(done, total),
    )?;
    Ok(runs
        .iter()
        .zip(results)
        .map(|(r, res)| match res {
            Ok(report) => Row::from_report(&r.point, &report),
            Err(why) => Row {
                run: r.point.run,
                seed: r.point.seed,
                values: r.point.values.clone(),
                ee_error_mean_m: None,
                ee_error_std_m: None,
                com_error_mean_m: None,
                joint_error_mean_rad: None,
                failsafe: None,
                flight_time_s: 0.0,
                refused: Some(why),
            },
        })
        .collect())
}

/// The rows as CSV: `run, seed`, each parameter, then the measures; numbers round-trip
/// exactly, an empty field is "none".
pub fn rows_csv(names: &[String], rows: &[Row]) -> String {
    let mut s = String::from("run,seed");
    for n in names {
        s.push(',');
        s.push_str(n);
    }
    s.push_str(
        ",ee_error_mean_m,ee_error_std_m,com_error_mean_m,joint_error_mean_rad,failsafe,failsafe_t_s,flight_time_s,refused\n",
    );
    let num = |s: &mut String, v: Option<f64>| {
        if let Some(v) = v {
            s.push_str(&format!("{v:?}"));
        }
    };
    for r in rows {
        s.push_str(&format!("{},{}", r.run, r.seed));
        for v in &r.values {
            s.push_str(&format!(",{v:?}"));
        }
        for v in [
            r.ee_error_mean_m,
            r.ee_error_std_m,
            r.com_error_mean_m,
            r.joint_error_mean_rad,
        ] {
            s.push(',');
            num(&mut s, v);
        }
        s.push(',');
        if let Some(f) = &r.failsafe {
            s.push_str(&f.reason);
        }
        s.push(',');
        num(&mut s, r.failsafe.as_ref().map(|f| f.t_s));
        s.push_str(&format!(",{:?},", r.flight_time_s));
        if let Some(why) = &r.refused {
            // One field: no commas or quotes inside.
            s.push_str(&why.replace([',', '"', '\n'], ";"));
        }
        s.push('\n');
    }
    s
}

/// The rows as JSON, as `runs.json` holds them and `--collect` reads them back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowsFile {
    pub parameters: Vec<String>,
    pub rows: Vec<Row>,
}

/// The `p`-quantile (0–1) of sorted values, by nearest rank; `None` when empty.
pub fn quantile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// Percentiles of the end-effector error and the failure rate of a set of runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub runs: usize,
    pub failsafes: usize,
    pub refused: usize,
    /// (failsafes + refused) / runs.
    pub failure_rate: f64,
    /// Over the runs that flew the task without a failsafe [m].
    pub ee_error_p50_m: Option<f64>,
    pub ee_error_p90_m: Option<f64>,
    pub ee_error_p95_m: Option<f64>,
    pub ee_error_max_m: Option<f64>,
    pub com_error_p50_m: Option<f64>,
    pub joint_error_p50_rad: Option<f64>,
}

impl Stats {
    pub fn of<'a>(rows: impl Iterator<Item = &'a Row>) -> Self {
        let rows: Vec<&Row> = rows.collect();
        let ok = |f: &dyn Fn(&Row) -> Option<f64>| {
            let mut v: Vec<f64> = rows
                .iter()
                .filter(|r| !r.failed())
                .filter_map(|r| f(r))
                .collect();
            v.sort_by(f64::total_cmp);
            v
        };
        let ee = ok(&|r| r.ee_error_mean_m);
        let com = ok(&|r| r.com_error_mean_m);
        let joint = ok(&|r| r.joint_error_mean_rad);
        let failsafes = rows.iter().filter(|r| r.failsafe.is_some()).count();
        let refused = rows.iter().filter(|r| r.refused.is_some()).count();
        Self {
            runs: rows.len(),
            failsafes,
            refused,
            failure_rate: if rows.is_empty() {
                0.0
            } else {
                (failsafes + refused) as f64 / rows.len() as f64
            },
            ee_error_p50_m: quantile(&ee, 0.5),
            ee_error_p90_m: quantile(&ee, 0.9),
            ee_error_p95_m: quantile(&ee, 0.95),
            ee_error_max_m: ee.last().copied(),
            com_error_p50_m: quantile(&com, 0.5),
            joint_error_p50_rad: quantile(&joint, 0.5),
        }
    }
}

/// One bin of one parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bin {
    /// The bin's bounds (equal for a bin of one value).
    pub lo: f64,
    pub hi: f64,
    #[serde(flatten)]
    pub stats: Stats,
}

/// The summary by bin of one parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterSummary {
    pub parameter: String,
    pub bins: Vec<Bin>,
}

/// The whole summary (`summary.json`; `plot --kind sweep` reads it back).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub trajectory: String,
    pub feedforward: String,
    pub model: String,
    pub gains: String,
    /// The `[pacing]` flown, when it is not a first flight's (`climb_speed 1 m/s, …`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pacing: Option<String>,
    pub all: Stats,
    pub by_parameter: Vec<ParameterSummary>,
}

/// The bins of a parameter: one per distinct value when there are at most `bins` of them,
/// otherwise `bins` equal widths over its extremes (the last one closed).
fn bins_of(p: &Parameter, rows: &[Row], k: usize, bins: usize) -> Vec<Bin> {
    let mut distinct: Vec<f64> = rows.iter().map(|r| r.values[k]).collect();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    if distinct.len() <= bins {
        return distinct
            .iter()
            .map(|&x| Bin {
                lo: x,
                hi: x,
                stats: Stats::of(rows.iter().filter(|r| r.values[k] == x)),
            })
            .collect();
    }
    let [lo, hi] = p.extremes();
    let w = (hi - lo) / bins as f64;
    (0..bins)
        .map(|b| {
            let (a, z) = (lo + w * b as f64, lo + w * (b + 1) as f64);
            let last = b + 1 == bins;
            Bin {
                lo: a,
                hi: z,
                stats: Stats::of(rows.iter().filter(|r| {
                    let x = r.values[k];
                    x >= a && (x < z || (last && x <= hi))
                })),
            }
        })
        .collect()
}

/// The summary of a sweep's rows.
pub fn summarize(sweep: &Sweep, gains_name: &str, rows: &[Row]) -> Summary {
    Summary {
        trajectory: sweep.trajectory.clone(),
        feedforward: sweep.feedforward.as_str().to_string(),
        model: sweep.model.as_str().to_string(),
        gains: gains_name.to_string(),
        pacing: pacing_text(&sweep.pacing),
        all: Stats::of(rows.iter()),
        by_parameter: sweep
            .parameters
            .iter()
            .enumerate()
            .map(|(k, p)| ParameterSummary {
                parameter: p.name.clone(),
                bins: bins_of(p, rows, k, sweep.bins),
            })
            .collect(),
    }
}

/// The fields of a pacing that differ from a first flight's, with their units; `None` when
/// none does.
pub fn pacing_text(p: &super::Pacing) -> Option<String> {
    let first = super::Pacing::default().values();
    let parts: Vec<String> = super::Pacing::NAMES
        .iter()
        .zip(p.values().iter().zip(first))
        .zip(PACING_BOUNDS)
        .filter(|((_, (x, def)), _)| **x != *def)
        .map(|((name, (x, _)), (unit, ..))| format!("{name} {x} {unit}"))
        .collect();
    (!parts.is_empty()).then(|| parts.join(", "))
}

/// The summary as text: one table per parameter, errors in mm.
pub fn summary_text(s: &Summary) -> Vec<String> {
    let mm = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:.1}", v * 1e3));
    let line = |label: &str, st: &Stats| {
        format!(
            "{label:<22} {:>6} {:>9} {:>7.1} % {:>8} {:>8} {:>8} {:>8}",
            st.runs,
            st.failsafes + st.refused,
            st.failure_rate * 100.0,
            mm(st.ee_error_p50_m),
            mm(st.ee_error_p90_m),
            mm(st.ee_error_p95_m),
            mm(st.ee_error_max_m)
        )
    };
    let header = format!(
        "{:<22} {:>6} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8}",
        "", "runs", "failures", "rate", "EE p50", "p90", "p95", "max"
    );
    let mut out = vec![
        format!(
            "sweep of ({}) {}, {} model; gains: {}",
            s.trajectory, s.feedforward, s.model, s.gains
        ),
        "end-effector error [mm] over the runs without a failsafe; failures: failsafes + refused"
            .to_string(),
        header.clone(),
        line("all", &s.all),
    ];
    if let Some(p) = &s.pacing {
        out.insert(1, format!("pacing (the flight around the task): {p}"));
    }
    for p in &s.by_parameter {
        out.push(String::new());
        out.push(format!("by {}", p.parameter));
        out.push(header.clone());
        for b in &p.bins {
            let label = if b.lo == b.hi {
                format!("{}", b.lo)
            } else {
                format!("[{:.4}, {:.4}]", b.lo, b.hi)
            };
            out.push(line(&label, &b.stats));
        }
    }
    out
}

/// The runs a chunk flies: chunk `k` (0-based) of `n`, contiguous, sizes differing by one at
/// most.
pub fn chunk_range(total: usize, k: usize, n: usize) -> std::ops::Range<usize> {
    let n = n.max(1);
    (k * total / n)..((k + 1) * total / n)
}

/// What a chunk writes beside its rows (`chunk.json`), so that `--collect` can check the
/// chunks belong together and rebuild the summary without the sweep file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// The sweep file's name and text.
    pub sweep_file: String,
    pub sweep_text: String,
    /// The gains file flown (for the summary).
    pub gains: String,
    /// This chunk, 0-based, of `chunks`.
    pub chunk: usize,
    pub chunks: usize,
    /// The sweep's whole run count.
    pub runs: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = "trajectory = \"b\"\nseeds = { from = 1, to = 3 }\n";

    fn sweep(extra: &str) -> Result<Sweep, StationError> {
        Sweep::from_toml("s.toml", &format!("{BASE}{extra}"))
    }

    /// A row read back from its JSON (`sweep --collect` merges the chunks' `runs.json`) is the
    /// row written, to the bit: serde_json's default float parser may miss by an ulp, which
    /// broke the collected CSV's byte identity on 0.009093622679406315 (read as …317).
    #[test]
    fn rows_read_back_from_json_are_the_rows_written() {
        let mut rng = Rng::new(11);
        let rows: Vec<Row> = (0..2000)
            .map(|i| Row {
                run: i,
                seed: i as u64,
                values: vec![rng.uniform() * 0.02, rng.gauss()],
                ee_error_mean_m: Some(rng.uniform() * 0.1),
                ee_error_std_m: Some(rng.uniform() * 1e-3),
                com_error_mean_m: Some(0.009093622679406315),
                joint_error_mean_rad: Some(rng.gauss() * 1e-7),
                failsafe: None,
                flight_time_s: 57.7 + rng.uniform(),
                refused: None,
            })
            .collect();
        let text = serde_json::to_string(&rows).unwrap();
        let back: Vec<Row> = serde_json::from_str(&text).unwrap();
        assert!(rows == back, "a float changed on its way through JSON");
    }

    #[test]
    fn grid_lists_every_combination_first_parameter_outermost() {
        let s = sweep(
            "[[vary]]\nparameter = \"sim.mass_mismatch\"\nfrom = 0.0\nto = 0.1\nsteps = 3\n\
             [[vary]]\nparameter = \"gains.vtol.k_p0_p\"\nvalues = [10.0, 12.0]\n",
        )
        .unwrap();
        assert_eq!(s.run_count(), 3 * 2 * 3);
        let runs = s.runs();
        assert_eq!(runs.len(), 18);
        assert_eq!(runs[0].values, [0.0, 10.0]);
        assert_eq!(runs[0].seed, 1);
        assert_eq!(runs[2].seed, 3);
        assert_eq!(runs[3].values, [0.0, 12.0]);
        assert_eq!(runs[6].values, [0.05, 10.0]);
        assert_eq!(runs[17].values, [0.1, 12.0]);
        assert!(runs.iter().enumerate().all(|(i, r)| r.run == i));
    }

    #[test]
    fn random_sampling_is_the_same_for_the_same_seed_and_stays_in_range() {
        let text = "sampling = \"random\"\nsamples = 50\nsampling_seed = 9\n\
             [[vary]]\nparameter = \"sim.state_latency\"\nfrom = 0.0\nto = 0.02\n";
        let (a, b) = (sweep(text).unwrap().runs(), sweep(text).unwrap().runs());
        assert_eq!(a, b);
        assert_eq!(a.len(), 150);
        assert!(a.iter().all(|r| (0.0..=0.02).contains(&r.values[0])));
        let other = sweep(&text.replace("= 9", "= 10")).unwrap().runs();
        assert_ne!(a, other);
    }

    #[test]
    fn pacing_defaults_to_a_first_flight_and_bad_values_name_the_field() {
        assert_eq!(sweep("").unwrap().pacing, super::super::Pacing::default());
        let p = sweep("[pacing]\nclimb_speed = 1.0\nhover = 0.0\nauto_disarm = 0.2\n")
            .unwrap()
            .pacing;
        assert_eq!(p.plan.climb_speed, 1.0);
        assert_eq!(p.plan.hover, 0.0);
        assert_eq!(p.auto_disarm, 0.2);
        // The others keep their defaults.
        let d = super::super::Pacing::default();
        assert_eq!((p.plan.arm_rate, p.spool_up), (d.plan.arm_rate, d.spool_up));
        for (extra, field) in [
            ("[pacing]\nclimb_speed = 0.0\n", "pacing.climb_speed"),
            ("[pacing]\narm_rate = -1.0\n", "pacing.arm_rate"),
            ("[pacing]\nspool_up = nan\n", "pacing.spool_up"),
            ("[pacing]\nhover = 1e9\n", "pacing.hover"),
            ("[pacing]\nclimb = 1.0\n", "climb"),
        ] {
            let e = sweep(extra).unwrap_err().to_string();
            assert!(e.contains("s.toml") && e.contains(field), "{extra}: {e}");
        }
    }

    #[test]
    fn bad_sweeps_name_the_field() {
        let cases = [
            (
                "[[vary]]\nparameter = \"sim.mass\"\nvalues = [0.1]\n",
                "vary[0].parameter",
            ),
            (
                "[[vary]]\nparameter = \"sim.mass_mismatch\"\nvalues = []\n",
                "vary[0].values",
            ),
            (
                "[[vary]]\nparameter = \"sim.mass_mismatch\"\nfrom = 0.1\nto = 0.0\nsteps = 2\n",
                "empty range",
            ),
            (
                "[[vary]]\nparameter = \"sim.mass_mismatch\"\nfrom = 0.0\nto = 0.1\nsteps = 0\n",
                "vary[0].steps",
            ),
            (
                "[[vary]]\nparameter = \"sim.servo_lag\"\nvalues = [0.0]\n",
                "out of range",
            ),
            ("feedforward = \"fast\"\n", "feedforward"),
            ("colour = 1\n", "colour"),
        ];
        for (text, needle) in cases {
            let e = sweep(text).unwrap_err().to_string();
            assert!(
                e.starts_with("s.toml: ") && e.contains(needle),
                "{text}: {e}"
            );
        }
        let e = Sweep::from_toml(
            "s.toml",
            "trajectory = \"b\"\nseeds = { from = 5, to = 1 }\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("seeds") && e.contains("empty range"), "{e}");
        let e = Sweep::from_toml(
            "s.toml",
            "trajectory = \"b\"\nmodel = \"ideal\"\nseeds = { from = 1, to = 1 }\n[[vary]]\nparameter = \"sim.offset\"\nvalues = [0.0]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("realistic"), "{e}");
    }

    #[test]
    fn the_cap_needs_yes() {
        let s = sweep("max_runs = 5\n[[vary]]\nparameter = \"sim.offset\"\nvalues = [0.0, 0.06]\n")
            .unwrap();
        assert_eq!(s.run_count(), 6);
        let e = s.check_cap(false).unwrap_err().to_string();
        assert!(e.contains("max_runs") && e.contains("6 runs"), "{e}");
        assert!(s.check_cap(true).is_ok());
    }

    #[test]
    fn gains_fields_are_set_by_path_and_unknown_ones_refused() {
        let text = include_str!("../../assets/gains/paper.toml");
        let mut t: toml::Table = toml::from_str(text).unwrap();
        set_gain(&mut t, "vtol.k_p0_p", 20.0).unwrap();
        set_gain(&mut t, "vtol.k_r0_d[2]", 0.5).unwrap();
        set_gain(&mut t, "arms[0].k_p[1]", 2.5).unwrap();
        let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
        let g = Gains::from_toml(&toml::to_string(&t).unwrap(), &v).unwrap();
        assert_eq!(g.vtol.k_p0_p, [20.0; 3]);
        assert_eq!(g.vtol.k_r0_d, [0.3, 0.3, 0.5]);
        assert_eq!(g.arms[0].k_p, [1.8, 2.5]);
        for bad in [
            "vtol.k_x",
            "arms[3].k_p",
            "vtol.k_p0_p[7]",
            "vtol",
            "arms[0].k_p[x]",
        ] {
            assert!(set_gain(&mut t, bad, 1.0).is_err(), "{bad}");
        }
    }

    #[test]
    fn quantiles_by_nearest_rank_and_bins_cover_every_row() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), Some(5.0));
        assert_eq!(quantile(&v, 0.9), Some(9.0));
        assert_eq!(quantile(&v, 0.95), Some(10.0));
        assert_eq!(quantile(&[], 0.5), None);
        let s = sweep(
            "sampling = \"random\"\nsamples = 40\nbins = 4\n[[vary]]\nparameter = \"sim.offset\"\nfrom = 0.0\nto = 0.1\n",
        )
        .unwrap();
        let rows: Vec<Row> = s
            .runs()
            .into_iter()
            .map(|p| Row {
                run: p.run,
                seed: p.seed,
                values: p.values,
                ee_error_mean_m: Some(0.01),
                ee_error_std_m: Some(0.0),
                com_error_mean_m: Some(0.0),
                joint_error_mean_rad: Some(0.0),
                failsafe: (p.run % 4 == 0).then(|| RowFailsafe {
                    reason: "tilt".into(),
                    t_s: 1.0,
                }),
                flight_time_s: 1.0,
                refused: None,
            })
            .collect();
        let sum = summarize(&s, "g", &rows);
        assert_eq!(sum.all.runs, 120);
        assert_eq!(sum.all.failsafes, 30);
        assert_eq!(sum.by_parameter[0].bins.len(), 4);
        let binned: usize = sum.by_parameter[0].bins.iter().map(|b| b.stats.runs).sum();
        assert_eq!(binned, 120);
    }

    #[test]
    fn chunks_tile_the_runs() {
        for (total, n) in [(10, 3), (7, 7), (3, 5), (1000, 8)] {
            let mut next = 0;
            for k in 0..n {
                let r = chunk_range(total, k, n);
                assert_eq!(r.start, next);
                next = r.end;
            }
            assert_eq!(next, total);
        }
    }
}
