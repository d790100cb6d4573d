//! `pam-station inspect`: a recorded flight's metrics, metadata and events, or a comparison of
//! several; `--csv` exports the time series.

use super::Fail;
use pam_station::station::report::{comparison, describe};
use pam_station::station::{load_record, text_record_path, RunSummary};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct InspectArgs {
    /// Flight records written by `fly --record` (or by the GUI).
    #[arg(required = true, value_name = "RECORD")]
    pub records: Vec<PathBuf>,
    /// Print the metrics as JSON, with the fields of `fly --json` (one object per line).
    #[arg(long)]
    pub json: bool,
    /// Export every time series at full rate: to this file for one record, or into this folder
    /// (one CSV per record) for several, named after each record's stem; records that share a
    /// stem are named `FOLDER-STEM.csv` after their folder, then `STEM-2.csv`, `STEM-3.csv`… An
    /// output that is one of the records (or an `.rrd`'s `.rec`) is refused.
    #[arg(long, value_name = "OUT")]
    pub csv: Option<PathBuf>,
}

pub fn run(args: InspectArgs) -> Result<(), Fail> {
    let mut records = Vec::new();
    for p in &args.records {
        records.push((p.clone(), load_record(p)?));
    }
    if let Some(out) = &args.csv {
        // Every file read: the records named and the text records behind them.
        let mut inputs = Vec::new();
        for p in &args.records {
            inputs.push(p.clone());
            inputs.push(text_record_path(p));
        }
        if records.len() == 1 {
            super::refuse_overwrite("--csv", out, &inputs)?;
            records[0]
                .1
                .export_csv(out)
                .map_err(|e| csv_error(out, e))?;
        } else {
            let names = csv_names(&args.records);
            let files: Vec<PathBuf> = names.iter().map(|n| out.join(n)).collect();
            for f in &files {
                super::refuse_overwrite("--csv", f, &inputs)?;
            }
            std::fs::create_dir_all(out).map_err(|e| csv_error(out, e))?;
            for ((_, r), f) in records.iter().zip(&files) {
                r.export_csv(f).map_err(|e| csv_error(f, e))?;
            }
        }
    }
    let mut table = Vec::new();
    for (path, rec) in &records {
        let summary = RunSummary::from_record(rec);
        if args.json {
            println!("{}", summary.to_json());
        } else {
            for line in describe(path, rec) {
                println!("{line}");
            }
        }
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        table.push(pam_station::station::report::comparison_row(&name, rec));
    }
    if records.len() > 1 && !args.json {
        println!();
        for line in comparison(&table) {
            println!("{line}");
        }
    }
    Ok(())
}

/// One CSV name per record, all different: the stem; where stems repeat, `FOLDER-STEM`; where
/// those still repeat, a counter (`STEM-2`, `STEM-3`, …).
/// A CSV that cannot be written: bad input naming `--csv` when the path is the operator's to
/// mend (a missing folder, a directory, no permission), a runtime failure otherwise.
fn csv_error(out: &std::path::Path, e: std::io::Error) -> Fail {
    use std::io::ErrorKind::{IsADirectory, NotADirectory, NotFound, PermissionDenied};
    let text = format!("--csv {}: cannot write: {e}", out.display());
    match e.kind() {
        NotFound | IsADirectory | NotADirectory | PermissionDenied => Fail::BadInput(text),
        _ => Fail::Runtime(text),
    }
}

pub fn csv_names(records: &[PathBuf]) -> Vec<String> {
    let stem = |p: &PathBuf| {
        p.file_stem()
            .map_or("record".into(), |s| s.to_string_lossy().into_owned())
    };
    let stems: Vec<String> = records.iter().map(stem).collect();
    let mut names = Vec::with_capacity(records.len());
    let mut used = std::collections::HashSet::new();
    for (p, s) in records.iter().zip(&stems) {
        let shared = stems.iter().filter(|o| *o == s).count() > 1;
        let base = match p.parent().and_then(|d| std::fs::canonicalize(d).ok()) {
            Some(dir) if shared => match dir.file_name() {
                Some(d) => format!("{}-{s}", d.to_string_lossy()),
                None => s.clone(),
            },
            _ => s.clone(),
        };
        let mut name = format!("{base}.csv");
        let mut k = 2;
        while used.contains(&name) {
            name = format!("{base}-{k}.csv");
            k += 1;
        }
        used.insert(name.clone());
        names.push(name);
    }
    names
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_names_never_repeat() {
        let p = |s: &str| PathBuf::from(s);
        assert_eq!(csv_names(&[p("a.rec"), p("b.rrd")]), ["a.csv", "b.csv"]);
        let n = csv_names(&[p("/tmp/x.rec"), p("/x.rrd"), p("/tmp/x.rrd")]);
        assert_eq!(n[0], "tmp-x.csv");
        assert_eq!(n[2], "tmp-x-2.csv");
        assert_eq!(n.len(), 3);
        let unique: std::collections::HashSet<_> = n.iter().collect();
        assert_eq!(unique.len(), 3, "{n:?}");
    }
}
