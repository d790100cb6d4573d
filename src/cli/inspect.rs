//! `pam-station inspect`: a recorded flight's metrics, metadata and events, or a comparison of
//! several; `--csv` exports the time series.

use super::Fail;
use pam_station::station::report::{comparison, describe};
use pam_station::station::{load_record, RunSummary};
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
    /// (one CSV per record) for several.
    #[arg(long, value_name = "OUT")]
    pub csv: Option<PathBuf>,
}

pub fn run(args: InspectArgs) -> Result<(), Fail> {
    let mut records = Vec::new();
    for p in &args.records {
        records.push((p.clone(), load_record(p)?));
    }
    if let Some(out) = &args.csv {
        if records.len() == 1 {
            records[0]
                .1
                .export_csv(out)
                .map_err(|e| Fail::Runtime(format!("{}: {e}", out.display())))?;
        } else {
            std::fs::create_dir_all(out)
                .map_err(|e| Fail::Runtime(format!("{}: {e}", out.display())))?;
            for (p, r) in &records {
                let name = p
                    .file_stem()
                    .map_or("record".into(), |s| s.to_string_lossy().into_owned());
                let f = out.join(format!("{name}.csv"));
                r.export_csv(&f)
                    .map_err(|e| Fail::Runtime(format!("{}: {e}", f.display())))?;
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
        table.push((
            summary.trajectory,
            summary.feedforward,
            summary.ee_error_mean_m,
            summary.ee_error_std_m,
        ));
    }
    if records.len() > 1 && !args.json {
        println!();
        for line in comparison(&table) {
            println!("{line}");
        }
    }
    Ok(())
}
