//! The paper's Table II in simulation (CONVENTIONS §3): trajectories (a), (b), (c) × the three
//! feed-forward modes, 30 s of oscillation each with a 3 s ramp, one seed on the ideal model and
//! seeds 1–5 on the realistic one.

use super::identify::UsedIdentified;
use super::{
    load_trajectory, run, FlightRequest, IdentifiedInput, Input, LinkChoice, Source, StationError,
    TaskInput,
};
use crate::flatness::{FeedForwardMode, Trajectory};
use crate::flight::runner::RunReport;
use crate::link::StatePath;
use crate::sim::ModelKind;
use crate::vehicle::{Gains, Site, Vehicle};
use serde::Serialize;

/// The paper's Table II: mean and σ of the tracking error [m], methods 1–3 per trajectory.
pub const PAPER_TABLE: [(&str, [(f64, f64); 3]); 3] = [
    ("a", [(0.058, 0.021), (0.033, 0.012), (0.014, 0.005)]),
    ("b", [(0.056, 0.023), (0.174, 0.085), (0.054, 0.023)]),
    ("c", [(0.171, 0.078), (0.209, 0.106), (0.066, 0.034)]),
];

/// One cell of the table: a trajectory and a mode, averaged over the seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableRow {
    pub trajectory: &'static str,
    pub feedforward: FeedForwardMode,
    /// Mean over the seeds of each run's mean end-effector error [m].
    pub ee_error_mean_m: f64,
    pub ee_error_std_m: f64,
    pub com_error_mean_m: f64,
    /// Runs that lost control and ended in a failsafe.
    pub failsafes: usize,
    /// Largest minus smallest mean across the seeds [m].
    #[serde(skip)]
    pub spread_m: f64,
    /// The paper's mean and σ [m].
    #[serde(skip)]
    pub paper: (f64, f64),
}

impl Serialize for FeedForwardMode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// The whole table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    pub model: ModelKind,
    /// The gains file flown (the caller names it; empty when unknown).
    pub gains: String,
    /// The station flew each seed's identified values (`compare --identify`), not the file's.
    pub identified: bool,
    /// The online thrust estimate corrected the thrust feed-forward.
    pub thrust_estimator: bool,
    /// The lags the commands led (`none`, `all`, or the parts).
    pub lag_compensation: String,
    pub rows: Vec<TableRow>,
    /// Whether the paper's orderings hold in this table.
    pub orderings: Orderings,
    #[serde(skip)]
    pub seeds: Vec<u64>,
}

/// The paper's orderings (Sec. V), read off a table's mean end-effector errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Orderings {
    /// Dynamic compensation has the lowest error, on (a), (b) and (c).
    pub dynamic_best: [bool; 3],
    /// Static compensation beats minimal on (a), the least dynamic trajectory.
    pub static_beats_minimal_on_a: bool,
    /// Minimal compensation beats static on (b), where the arm and the base move in opposite
    /// phase.
    pub minimal_beats_static_on_b: bool,
}

impl Orderings {
    /// From the rows of a table (any row missing reads as not holding).
    pub fn of(rows: &[TableRow]) -> Self {
        let ee = |traj: &str, mode: FeedForwardMode| {
            rows.iter()
                .find(|r| r.trajectory == traj && r.feedforward == mode)
                .map_or(f64::NAN, |r| r.ee_error_mean_m)
        };
        let best = |traj: &str| {
            let d = ee(traj, FeedForwardMode::Dynamic);
            d < ee(traj, FeedForwardMode::Static) && d < ee(traj, FeedForwardMode::Minimal)
        };
        Self {
            dynamic_best: [best("a"), best("b"), best("c")],
            static_beats_minimal_on_a: ee("a", FeedForwardMode::Static)
                < ee("a", FeedForwardMode::Minimal),
            minimal_beats_static_on_b: ee("b", FeedForwardMode::Minimal)
                < ee("b", FeedForwardMode::Static),
        }
    }

    pub fn all_hold(&self) -> bool {
        self.dynamic_best.iter().all(|b| *b)
            && self.static_beats_minimal_on_a
            && self.minimal_beats_static_on_b
    }

    /// One line: each ordering, and whether it holds.
    pub fn text(&self) -> String {
        let yn = |b: bool| if b { "holds" } else { "DOES NOT hold" };
        let traj = ["a", "b", "c"];
        let best: Vec<String> = traj
            .iter()
            .zip(self.dynamic_best)
            .map(|(t, b)| format!("({t}) {}", yn(b)))
            .collect();
        format!(
            "the paper's orderings: dynamic lowest {}; static < minimal on (a) {}; minimal < static on (b) {}",
            best.join(", "),
            yn(self.static_beats_minimal_on_a),
            yn(self.minimal_beats_static_on_b)
        )
    }
}

impl Serialize for ModelKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// The seeds a model averages over: one for the ideal model, 1–5 for the realistic.
pub fn seeds(model: ModelKind) -> Vec<u64> {
    match model {
        ModelKind::Ideal => vec![1],
        ModelKind::Realistic => (1..=5).collect(),
    }
}

/// One of a table's flights, to its end: `task` in `mode` on the simulated vehicle `link`, the
/// paper's rates, no record and no stability check (the tables fly the published gains as the
/// paper did), headless; `identified` gives the station's model of the vehicle. `thrust_estimator`
/// and `lag` are the station's compensation.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fly_table_run(
    vehicle: &Vehicle,
    gains: &Gains,
    site: &Site,
    task: &Trajectory,
    mode: FeedForwardMode,
    link: LinkChoice,
    identified: Option<&UsedIdentified>,
    (thrust_estimator, lag): (bool, crate::flight::LagCompensation),
) -> Result<RunReport, StationError> {
    let mut request = FlightRequest::new(
        TaskInput::Given(task.clone(), Source::in_memory(&task.name)),
        mode,
        link,
    );
    request.vehicle = Input::Given(vehicle.clone(), Source::in_memory("the table's vehicle"));
    request.gains = Input::Given(gains.clone(), Source::in_memory("the table's gains"));
    request.site = Input::Given(site.clone(), Source::in_memory("the table's site"));
    request.identified =
        identified.map_or(IdentifiedInput::Off, |u| IdentifiedInput::Given(u.clone()));
    request.stability_check = false;
    request.lag_compensation = Some(lag);
    request.run = run::StartOptions {
        headless: true,
        thrust_estimator,
        ..run::StartOptions::default()
    };
    Ok(super::prepare(request)?.fly()?.report)
}

/// The most threads `compare` flies on.
const COMPARE_THREADS: usize = 4;

/// Flies every job on a rayon pool of `threads` threads (`None`: one per core) and returns the
/// results in the jobs' order, whatever order they end in (so the means are summed in one order
/// and a table is the same bytes on every run); `progress(done, total, job)` is called as each
/// ends. The first failure stops the rest.
pub(crate) fn run_jobs<J: Sync, T: Send>(
    jobs: &[J],
    threads: Option<usize>,
    fly: impl Fn(&J) -> Result<T, StationError> + Sync,
    progress: impl Fn(usize, usize, &J) + Sync,
) -> Result<Vec<T>, StationError> {
    use rayon::prelude::*;
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut pool = rayon::ThreadPoolBuilder::new().thread_name(|i| format!("pam-jobs-{i}"));
    if let Some(n) = threads {
        pool = pool.num_threads(n.max(1));
    }
    let pool = pool
        .build()
        .map_err(|e| StationError::Runtime(format!("cannot start the worker threads: {e}")))?;
    pool.install(|| {
        jobs.par_iter()
            .map(|job| {
                let r = fly(job)?;
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(d, total, job);
                Ok(r)
            })
            .collect()
    })
}

/// The threads `compare` flies on: one per core, at most [`COMPARE_THREADS`].
fn compare_threads() -> Option<usize> {
    Some(
        std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(COMPARE_THREADS),
    )
}

/// Flies the table's runs on up to four threads; `progress(done, total, trajectory, mode,
/// seed)` is called as each run ends. `thrust_estimator`: the flights correct their thrust
/// feed-forward with the online estimate; `lag`: the lags they lead (off and none: as the
/// paper).
#[allow(clippy::too_many_arguments)]
pub fn table(
    vehicle: &Vehicle,
    gains: &Gains,
    site: &Site,
    model: ModelKind,
    state: StatePath,
    thrust_estimator: bool,
    lag: crate::flight::LagCompensation,
    identified: &[(u64, UsedIdentified)],
    progress: impl Fn(usize, usize, &str, FeedForwardMode, u64) + Sync,
) -> Result<Table, StationError> {
    let seeds = seeds(model);
    let mut jobs = Vec::new();
    for (traj, _) in PAPER_TABLE {
        let (task, _) = load_trajectory(traj, vehicle)?;
        // CONVENTIONS §3: 10 periods (30 s) of oscillation with a 3 s ramp.
        let task = task
            .with_ramp(3.0)
            .and_then(|t| t.with_duration(30.0))
            .map_err(|e| StationError::BadInput(e.to_string()))?;
        for mode in FeedForwardMode::ALL {
            for &seed in &seeds {
                jobs.push((traj, mode, seed, task.clone()));
            }
        }
    }
    let reports = run_jobs(
        &jobs,
        compare_threads(),
        |(_, mode, seed, task)| {
            // The plant is the vehicle as built; the station flies its own model of it, the
            // seed's identified values when given (`identify_seeds`).
            let link = LinkChoice::Sim {
                model,
                seed: *seed,
                state,
                without: crate::sim::Imperfections::default(),
                physics_rate: None,
            };
            let used = identified.iter().find(|(s, _)| s == seed).map(|(_, u)| u);
            fly_table_run(
                vehicle,
                gains,
                site,
                task,
                *mode,
                link,
                used,
                (thrust_estimator, lag),
            )
        },
        |done, total, (traj, mode, seed, _)| progress(done, total, traj, *mode, *seed),
    )?;
    let results: Vec<_> = jobs
        .iter()
        .zip(reports)
        .enumerate()
        .map(|(i, ((traj, mode, seed, _), r))| (i, *traj, *mode, *seed, r))
        .collect();
    let mut rows = Vec::new();
    for (traj, paper) in PAPER_TABLE {
        for (m, mode) in FeedForwardMode::ALL.iter().enumerate() {
            let runs: Vec<&RunReport> = results
                .iter()
                .filter(|(_, t, md, _, _)| *t == traj && md == mode)
                .map(|(_, _, _, _, r)| r)
                .collect();
            let ee = |r: &RunReport| r.tracking.ee.first().copied().unwrap_or_default();
            let means: Vec<f64> = runs.iter().map(|r| ee(r).mean()).collect();
            let stds: Vec<f64> = runs.iter().map(|r| ee(r).std()).collect();
            let coms: Vec<f64> = runs.iter().map(|r| r.tracking.com.mean()).collect();
            let avg = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let (lo, hi) = means
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                    (a.min(*x), b.max(*x))
                });
            rows.push(TableRow {
                trajectory: traj,
                feedforward: *mode,
                ee_error_mean_m: avg(&means),
                ee_error_std_m: avg(&stds),
                com_error_mean_m: avg(&coms),
                failsafes: runs.iter().filter(|r| r.failsafe.is_some()).count(),
                spread_m: hi - lo,
                paper: paper[m],
            });
        }
    }
    Ok(Table {
        model,
        gains: String::new(),
        identified: !identified.is_empty(),
        thrust_estimator,
        lag_compensation: lag.to_string(),
        orderings: Orderings::of(&rows),
        rows,
        seeds,
    })
}

/// One row of [`decompose`]: the realistic model with only `imperfection` on ("none": all off,
/// "all": the whole model), averaged over the seeds.
#[derive(Debug, Clone, Serialize)]
pub struct DecomposeRow {
    pub imperfection: String,
    pub ee_error_mean_m: f64,
    pub ee_error_std_m: f64,
    pub com_error_mean_m: f64,
    pub failsafes: usize,
}

/// The one-at-a-time table (issue 17): `task` in `mode` on the realistic model with each of its
/// imperfections alone, with none, and with all, over seeds 1–5: what limits the accuracy.
/// `thrust_estimator`: the flights correct their thrust feed-forward with the online estimate;
/// `lag`: the lags they lead.
#[allow(clippy::too_many_arguments)]
pub fn decompose(
    vehicle: &Vehicle,
    gains: &Gains,
    site: &Site,
    task: &Trajectory,
    mode: FeedForwardMode,
    state: StatePath,
    thrust_estimator: bool,
    lag: crate::flight::LagCompensation,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Vec<DecomposeRow>, StationError> {
    use crate::sim::Imperfections;
    let mut cases: Vec<(String, Imperfections)> = vec![("none".to_string(), Imperfections::ALL)];
    for name in Imperfections::NAMES {
        let only = Imperfections::only(name).map_err(StationError::BadInput)?;
        cases.push((name.to_string(), only));
    }
    cases.push(("all".to_string(), Imperfections::default()));
    let seeds = seeds(ModelKind::Realistic);
    let jobs: Vec<(usize, u64)> = (0..cases.len())
        .flat_map(|c| seeds.iter().map(move |s| (c, *s)))
        .collect();
    let reports = run_jobs(
        &jobs,
        compare_threads(),
        |(c, seed)| {
            let link = LinkChoice::Sim {
                model: ModelKind::Realistic,
                seed: *seed,
                state,
                without: cases[*c].1,
                physics_rate: None,
            };
            fly_table_run(
                vehicle,
                gains,
                site,
                task,
                mode,
                link,
                None,
                (thrust_estimator, lag),
            )
        },
        |done, total, _| progress(done, total),
    )?;
    let mut rows = Vec::new();
    for (c, (name, _)) in cases.iter().enumerate() {
        let runs: Vec<&RunReport> = jobs
            .iter()
            .zip(&reports)
            .filter(|((k, _), _)| *k == c)
            .map(|(_, r)| r)
            .collect();
        let ee = |r: &RunReport| r.tracking.ee.first().copied().unwrap_or_default();
        let avg = |f: &dyn Fn(&RunReport) -> f64| {
            runs.iter().map(|r| f(r)).sum::<f64>() / runs.len().max(1) as f64
        };
        rows.push(DecomposeRow {
            imperfection: name.clone(),
            ee_error_mean_m: avg(&|r| ee(r).mean()),
            ee_error_std_m: avg(&|r| ee(r).std()),
            com_error_mean_m: avg(&|r| r.tracking.com.mean()),
            failsafes: runs.iter().filter(|r| r.failsafe.is_some()).count(),
        });
    }
    Ok(rows)
}
