//! `pam-station replay RECORD`: flies a recorded flight again on the simulated vehicle, with
//! every operator command, gain change and feed-forward switch at the tick it took effect.

use super::Fail;
use pam_station::station::{self, replay, RunSummary};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct ReplayArgs {
    /// The record to fly again (`.rec`, or an `.rrd` beside its `.rec`). It must come from the
    /// simulated vehicle and carry event lines (records from this version on do).
    #[arg(value_name = "RECORD")]
    pub record: PathBuf,
    /// Record the replay here (`.rec` text, or `.rrd` with its `.rec`): its rows are the
    /// original's but the timing columns.
    #[arg(long, value_name = "F")]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON (the fields of `fly --json`).
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ReplayArgs) -> Result<i32, Fail> {
    let record = station::load_record(&args.record)?;
    let text = station::text_record_path(&args.record);
    let mut request = replay::from_record(&text, &record)?;
    if let Some(out) = &args.out {
        super::refuse_overwrite("--out", out, &[args.record.clone(), text.clone()])?;
        if station::is_rrd(out) {
            super::refuse_overwrite(
                "--out",
                &station::text_record_path(out),
                std::slice::from_ref(&text),
            )?;
        }
    }
    request.record = args.out.clone();
    let prepared = station::prepare(request)?;
    let name = prepared.setup.task.name.clone();
    let mode = prepared.mode;
    let model = match &prepared.choice {
        station::LinkChoice::Sim { model, .. } => model.as_str(),
        station::LinkChoice::Serial { .. } => "serial",
    };
    let report = prepared.fly()?.report;
    let summary = RunSummary::from_report(&report, &name, mode, model);
    if args.json {
        println!("{}", summary.to_json());
    } else {
        let outcome = station::report::outcome_text(
            report.end_phase.as_str(),
            report.failsafe.map(|f| (f.reason.as_str(), f.t)),
        );
        println!(
            "replay of {}: `{name}` ({} feed-forward, {model} model): {:.1} s, {} ticks, {outcome}",
            args.record.display(),
            mode.as_str(),
            report.duration,
            report.ticks
        );
        if report.tracking.ee.first().is_some_and(|e| e.count() > 0) {
            println!("  {}", summary.tracking_line());
        }
        if let Some(out) = &args.out {
            println!("  recorded to {}", out.display());
        }
    }
    Ok(if report.failsafe.is_some() { 4 } else { 0 })
}
