//! `pam-station sweep`: parameter studies from a sweep file (`docs/sweeps.md`), on every core,
//! or split into chunks for a cluster (`--emit-jobs`, `--chunk`, `--collect`).

use super::{load_gains, load_trajectory, load_vehicle, read_source, Fail, Output};
use pam_station::station::sweep::{self, Loaded, Manifest, Row, RowsFile, Sweep};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct SweepArgs {
    /// Sweep file (TOML, `docs/sweeps.md`): the trajectory, mode and model, the seeds, the
    /// varied parameters and how they are sampled, and optionally `[pacing]`: how briskly each
    /// whole flight takes off, unfolds, folds and lands around its task.
    #[arg(value_name = "FILE", required_unless_present = "collect")]
    pub file: Option<PathBuf>,
    /// Output folder: runs.csv and runs.json (one row per run), summary.txt and summary.json
    /// (percentiles and failure rates by parameter bin), sweep.svg (error and failure rate
    /// against each varied parameter) [default: FILE's stem + `-sweep`; with --collect,
    /// DIR itself]. Never written over an input.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Worker threads [default: one per core]. The rows are the same whatever the count.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub threads: Option<u16>,
    /// Fly more runs than the sweep file's cap (`max_runs`, default 10000).
    #[arg(long)]
    pub yes: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Fly only chunk K of N (1-based), into --out: its rows and a manifest for --collect.
    #[arg(long, value_name = "K/N", conflicts_with_all = ["emit_jobs", "collect"])]
    pub chunk: Option<String>,
    /// Print one self-contained shell command per chunk (for GNU parallel or a Slurm array)
    /// instead of flying: each flies its chunk into --out/chunk-K.
    #[arg(long, conflicts_with = "collect")]
    pub emit_jobs: bool,
    /// With --emit-jobs: how many chunks [default: one per 100 runs].
    #[arg(long, value_name = "N", requires = "emit_jobs", value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub chunks: Option<u32>,
    /// Merge the chunks under DIR (each `chunk-K/` from `--chunk`) into the outputs of a local
    /// sweep: the same rows, summary and figure.
    #[arg(long, value_name = "DIR", conflicts_with = "file")]
    pub collect: Option<PathBuf>,
}

/// The files a sweep writes into its folder.
const ROWS_CSV: &str = "runs.csv";
const ROWS_JSON: &str = "runs.json";
const SUMMARY_TXT: &str = "summary.txt";
const SUMMARY_JSON: &str = "summary.json";
const FIGURE: &str = "sweep.svg";
const MANIFEST: &str = "chunk.json";

pub fn run(args: SweepArgs) -> Result<(), Fail> {
    if let Some(dir) = &args.collect {
        return collect(dir, args.out.as_ref().unwrap_or(dir));
    }
    let file = args
        .file
        .clone()
        .ok_or_else(|| Fail::BadInput("sweep: give a sweep FILE (or --collect DIR)".into()))?;
    let source = read_source(&file)?;
    let sweep = Sweep::from_toml(&source.name, &source.text)?;
    sweep.check_cap(args.yes)?;
    let out_dir = args.out.clone().unwrap_or_else(|| {
        let stem = file
            .file_stem()
            .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from(format!("{stem}-sweep"))
    });
    let total = sweep.run_count();
    if args.emit_jobs {
        let chunks = args
            .chunks
            .map_or(total.div_ceil(100).max(1), |n| n as usize)
            .min(total.max(1));
        return emit_jobs(&file, &out_dir, chunks, args.yes);
    }
    let chunk = args.chunk.as_deref().map(parse_chunk).transpose()?;
    let (loaded, inputs) = load(&sweep, &file)?;
    let mut points = sweep.runs();
    if let Some((k, n)) = chunk {
        points = points[sweep::chunk_range(total, k, n)].to_vec();
    }
    let names = sweep.names();
    let mut outputs = vec![ROWS_CSV, ROWS_JSON];
    if chunk.is_some() {
        outputs.push(MANIFEST);
    } else {
        outputs.extend([SUMMARY_TXT, SUMMARY_JSON, FIGURE]);
    }
    for o in &outputs {
        super::refuse_overwrite("--out", &out_dir.join(o), &inputs)?;
    }
    let runs = sweep::build_runs(&sweep, &loaded, &points)?;
    let bar = super::progress::Bar::new(runs.len(), "flights", args.quiet);
    let rows = sweep::fly_runs(
        &sweep,
        &loaded,
        &runs,
        args.threads.map(usize::from),
        |done, _| bar.set(done),
    )?;
    bar.finish();
    std::fs::create_dir_all(&out_dir)
        .map_err(|e| Fail::Runtime(format!("--out {}: {e}", out_dir.display())))?;
    write_rows(&out_dir, &names, &rows)?;
    match chunk {
        Some((k, n)) => {
            let manifest = Manifest {
                sweep_file: source.name.clone(),
                sweep_text: source.text.clone(),
                gains: loaded.gains_name.clone(),
                chunk: k,
                chunks: n,
                runs: total,
            };
            let text = serde_json::to_string_pretty(&manifest)
                .map_err(|e| Fail::Runtime(format!("chunk manifest: {e}")))?;
            write_file(&out_dir.join(MANIFEST), text.as_bytes())?;
            if !args.quiet {
                eprintln!(
                    "sweep: chunk {}/{n}: {} runs into {}",
                    k + 1,
                    rows.len(),
                    out_dir.display()
                );
            }
        }
        None => finish(&sweep, &loaded.gains_name, &rows, &out_dir)?,
    }
    Ok(())
}

/// Writes the summary and the figure, and prints the summary.
fn finish(sweep: &Sweep, gains: &str, rows: &[Row], out_dir: &Path) -> Result<(), Fail> {
    let summary = sweep::summarize(sweep, gains, rows);
    let text = sweep::summary_text(&summary);
    let mut t = text.join("\n");
    t.push('\n');
    write_file(&out_dir.join(SUMMARY_TXT), t.as_bytes())?;
    let mut j = pam_station::station::report::to_json_line(&summary);
    j.push('\n');
    write_file(&out_dir.join(SUMMARY_JSON), j.as_bytes())?;
    let svg = pam_station::station::figures::sweep_figure(&summary)
        .map_err(|e| Fail::Runtime(format!("{}: {e}", out_dir.join(FIGURE).display())))?;
    write_file(&out_dir.join(FIGURE), svg.as_bytes())?;
    for line in text {
        println!("{line}");
    }
    println!("wrote {} runs into {}", rows.len(), out_dir.display());
    Ok(())
}

/// Loads what the sweep flies; returns it with every input file read (never an output).
fn load(sweep: &Sweep, file: &Path) -> Result<(Loaded, Vec<PathBuf>), Fail> {
    let vpath = sweep.vehicle.as_ref().map(PathBuf::from);
    let (vehicle, vsource) = load_vehicle(vpath.as_deref())?;
    let gpath = sweep.gains.as_ref().map(PathBuf::from);
    let (gains, gsource) = load_gains(gpath.as_deref(), &vehicle, &vsource)?;
    let (task, tsource) = load_trajectory(&sweep.trajectory, &vehicle)?;
    let task = task
        .with_ramp(sweep.ramp)
        .and_then(|t| t.with_duration(sweep.duration))
        .map_err(|e| Fail::BadInput(format!("{}: ramp/duration: {e}", sweep.file)))?;
    let site = super::load_site(None)?;
    let inputs = vec![
        file.to_path_buf(),
        PathBuf::from(&vsource.name),
        PathBuf::from(&gsource.name),
        PathBuf::from(&tsource.name),
    ];
    Ok((
        Loaded {
            vehicle,
            gains,
            gains_name: gsource.name,
            gains_text: gsource.text,
            site,
            task,
        },
        inputs,
    ))
}

/// `K/N`, 1-based, as a 0-based chunk and the count.
fn parse_chunk(s: &str) -> Result<(usize, usize), Fail> {
    let bad = || {
        Fail::BadInput(format!(
            "--chunk {s}: expected K/N with 1 ≤ K ≤ N (e.g. 3/10)"
        ))
    };
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k - 1, n))
}

/// Writes a whole file through a partial copy renamed when complete.
fn write_file(path: &Path, bytes: &[u8]) -> Result<(), Fail> {
    let mut out = Output::open(Some(&path.to_path_buf()))?;
    out.write(bytes)?;
    out.finish()
}

fn write_rows(dir: &Path, names: &[String], rows: &[Row]) -> Result<(), Fail> {
    write_file(&dir.join(ROWS_CSV), sweep::rows_csv(names, rows).as_bytes())?;
    let file = RowsFile {
        parameters: names.to_vec(),
        rows: rows.to_vec(),
    };
    let mut json =
        serde_json::to_string(&file).map_err(|e| Fail::Runtime(format!("runs.json: {e}")))?;
    json.push('\n');
    write_file(&dir.join(ROWS_JSON), json.as_bytes())
}

/// A word for the shell, single-quoted.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

fn absolute(p: &Path) -> Result<PathBuf, Fail> {
    std::path::absolute(p).map_err(|e| Fail::Runtime(format!("{}: {e}", p.display())))
}

/// One line per chunk: `cd` to this folder (the sweep file's other files resolve as here), then
/// this binary flies the chunk into `OUT/chunk-K`.
fn emit_jobs(file: &Path, out_dir: &Path, chunks: usize, yes: bool) -> Result<(), Fail> {
    let exe = std::env::current_exe()
        .map_err(|e| Fail::Runtime(format!("cannot name this program's path: {e}")))?;
    let cwd = std::env::current_dir()
        .map_err(|e| Fail::Runtime(format!("cannot name the current folder: {e}")))?;
    let file = absolute(file)?;
    let out_dir = absolute(out_dir)?;
    let width = chunks.to_string().len();
    for k in 1..=chunks {
        let dir = out_dir.join(format!("chunk-{k:0width$}"));
        println!(
            "cd {} && {} sweep {} --chunk {k}/{chunks} --out {} --quiet{}",
            quote(&cwd.to_string_lossy()),
            quote(&exe.to_string_lossy()),
            quote(&file.to_string_lossy()),
            quote(&dir.to_string_lossy()),
            if yes { " --yes" } else { "" }
        );
    }
    Ok(())
}

/// Merges the chunks under `dir` into the outputs of a local sweep, in `out`.
fn collect(dir: &Path, out: &Path) -> Result<(), Fail> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| Fail::BadInput(format!("--collect {}: {e}", dir.display())))?;
    let mut chunk_dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join(MANIFEST).is_file())
        .collect();
    chunk_dirs.sort();
    if chunk_dirs.is_empty() {
        return Err(Fail::BadInput(format!(
            "--collect {}: no chunk folders (each with a {MANIFEST}) in it",
            dir.display()
        )));
    }
    let mut first: Option<Manifest> = None;
    let mut parts: Vec<(usize, Vec<Row>)> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let mut inputs = Vec::new();
    for d in &chunk_dirs {
        let mpath = d.join(MANIFEST);
        let rpath = d.join(ROWS_JSON);
        let read = |p: &Path| {
            std::fs::read_to_string(p)
                .map_err(|e| Fail::BadInput(format!("--collect: {}: {e}", p.display())))
        };
        let m: Manifest = serde_json::from_str(&read(&mpath)?)
            .map_err(|e| Fail::BadInput(format!("--collect: {}: {e}", mpath.display())))?;
        let rows: RowsFile = serde_json::from_str(&read(&rpath)?)
            .map_err(|e| Fail::BadInput(format!("--collect: {}: {e}", rpath.display())))?;
        if let Some(f) = &first {
            if f.sweep_text != m.sweep_text || f.chunks != m.chunks || f.runs != m.runs {
                return Err(Fail::BadInput(format!(
                    "--collect: {} is a chunk of another sweep than {} (its sweep file or chunk count differs)",
                    mpath.display(),
                    chunk_dirs[0].join(MANIFEST).display()
                )));
            }
        } else {
            names = rows.parameters.clone();
            first = Some(m.clone());
        }
        let want = sweep::chunk_range(m.runs, m.chunk, m.chunks);
        let got: Vec<usize> = rows.rows.iter().map(|r| r.run).collect();
        if got != want.clone().collect::<Vec<_>>() {
            return Err(Fail::BadInput(format!(
                "--collect: {}: chunk {}/{} should hold runs {}..{}, it holds {} rows (an unfinished chunk?)",
                rpath.display(),
                m.chunk + 1,
                m.chunks,
                want.start,
                want.end,
                got.len()
            )));
        }
        if parts.iter().any(|(k, _)| *k == m.chunk) {
            return Err(Fail::BadInput(format!(
                "--collect: {}: chunk {}/{} appears twice",
                mpath.display(),
                m.chunk + 1,
                m.chunks
            )));
        }
        inputs.push(mpath);
        inputs.push(rpath);
        parts.push((m.chunk, rows.rows));
    }
    let Some(m) = first else {
        return Err(Fail::BadInput(format!(
            "--collect {}: no chunks",
            dir.display()
        )));
    };
    if parts.len() != m.chunks {
        let mut missing: Vec<usize> = (0..m.chunks)
            .filter(|k| !parts.iter().any(|(c, _)| c == k))
            .map(|k| k + 1)
            .collect();
        missing.truncate(10);
        return Err(Fail::BadInput(format!(
            "--collect {}: {} of {} chunks found; missing chunk(s) {:?}",
            dir.display(),
            parts.len(),
            m.chunks,
            missing
        )));
    }
    parts.sort_by_key(|(k, _)| *k);
    let rows: Vec<Row> = parts.into_iter().flat_map(|(_, r)| r).collect();
    let sweep = Sweep::from_toml(&m.sweep_file, &m.sweep_text)?;
    for o in [ROWS_CSV, ROWS_JSON, SUMMARY_TXT, SUMMARY_JSON, FIGURE] {
        super::refuse_overwrite("--out", &out.join(o), &inputs)?;
    }
    std::fs::create_dir_all(out)
        .map_err(|e| Fail::Runtime(format!("--out {}: {e}", out.display())))?;
    write_rows(out, &names, &rows)?;
    finish(&sweep, &m.gains, &rows, out)
}
