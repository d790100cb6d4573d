//! `pam-station plot`: figures from flight records (`station::figures`).

use super::Fail;
use pam_station::station::figures::{self, Format, Input, Kind};
use pam_station::station::{load_record, text_record_path};
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum KindArg {
    /// The end effector in the x–z plane over the steady oscillation, reference against flown
    /// (ground truth when the record has it), the paper's Fig. 5–7; several records overlaid.
    Ee,
    /// Pitch, joint angles and end-effector error over the whole flight, desired against flown.
    Series,
    /// One end-effector panel per record, side by side, in the order minimal, static, dynamic.
    Modes,
    /// Sweeps instead of records: each a sweep's folder or its summary.json; the error and the
    /// failure rate against each varied parameter (a row each, at most 3), one line per sweep
    /// (named by its gains).
    Sweep,
}

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct PlotArgs {
    /// Flight records written by `fly --record` (or by the GUI); with `--kind sweep`, sweep
    /// folders (or their summary.json).
    #[arg(required = true, value_name = "RECORD")]
    pub records: Vec<PathBuf>,
    /// The figure: `FIG.svg` or `FIG.png` (never one of the records).
    #[arg(long, value_name = "FIG.svg|FIG.png")]
    pub out: PathBuf,
    /// Which figure.
    #[arg(long, value_enum, default_value = "ee")]
    pub kind: KindArg,
}

pub fn run(args: PlotArgs) -> Result<(), Fail> {
    // An input is never overwritten, whatever the output's name.
    let mut inputs = Vec::new();
    for p in &args.records {
        inputs.push(p.clone());
        inputs.push(text_record_path(p));
        inputs.push(p.join("summary.json"));
    }
    super::refuse_overwrite("--out", &args.out, &inputs)?;
    let Some(format) = Format::of_path(&args.out) else {
        return Err(Fail::BadInput(format!(
            "--out {}: the name must end in .svg or .png",
            args.out.display()
        )));
    };
    if args.kind == KindArg::Modes && args.records.len() > 6 {
        return Err(Fail::BadInput(format!(
            "--kind modes: at most 6 records side by side (got {})",
            args.records.len()
        )));
    }
    if args.kind == KindArg::Sweep {
        return plot_sweeps(&args, format);
    }
    let mut records = Vec::new();
    for p in &args.records {
        records.push((p.display().to_string(), load_record(p)?));
    }
    let kind = match args.kind {
        KindArg::Ee => Kind::Ee,
        KindArg::Series => Kind::Series,
        KindArg::Modes => Kind::Modes,
        KindArg::Sweep => return Err(Fail::Runtime("--kind sweep draws no records".into())),
    };
    let inputs: Vec<Input> = records
        .iter()
        .map(|(label, record)| Input {
            label: label.clone(),
            record,
        })
        .collect();
    let bytes = figures::record_figure(kind, &inputs, format).map_err(|e| match e {
        figures::FigureError::Draw(_) => Fail::Runtime(format!("{}: {e}", args.out.display())),
        _ => Fail::BadInput(e.to_string()),
    })?;
    let mut out = super::Output::open(Some(&args.out))?;
    out.write(&bytes)?;
    out.finish()?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

/// `--kind sweep`: the summaries of several sweeps overlaid.
fn plot_sweeps(args: &PlotArgs, format: Format) -> Result<(), Fail> {
    use pam_station::station::sweep::Summary;
    let mut summaries = Vec::new();
    for p in &args.records {
        let file = if p.is_dir() {
            p.join("summary.json")
        } else {
            p.clone()
        };
        let text = std::fs::read_to_string(&file)
            .map_err(|e| Fail::BadInput(format!("{}: cannot read: {e}", file.display())))?;
        let s: Summary = serde_json::from_str(&text).map_err(|e| {
            Fail::BadInput(format!(
                "{}: not a sweep's summary.json: {e}",
                file.display()
            ))
        })?;
        if s.by_parameter.is_empty() {
            return Err(Fail::BadInput(format!(
                "{}: the sweep varies no parameter: nothing to draw against",
                file.display()
            )));
        }
        summaries.push(s);
    }
    let labelled: Vec<(String, &Summary)> = summaries
        .iter()
        .map(|s| {
            let name = std::path::Path::new(&s.gains)
                .file_name()
                .map_or(s.gains.clone(), |n| n.to_string_lossy().into_owned());
            (name, s)
        })
        .collect();
    let bytes = figures::sweep_figure_of(&labelled, format)
        .map_err(|e| Fail::Runtime(format!("{}: {e}", args.out.display())))?;
    let mut out = super::Output::open(Some(&args.out))?;
    out.write(&bytes)?;
    out.finish()?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
