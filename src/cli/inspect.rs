//! `pam-station inspect`: a recorded flight's metrics, metadata and events, or a comparison of
//! several; `--csv` exports the time series.

use super::Fail;
use pam_station::telemetry::record::{read_record_file, Record};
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

fn json_num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        "null".into()
    }
}

/// Reads a record (an `.rrd` through its companion text record).
pub fn load(path: &std::path::Path) -> Result<Record, Fail> {
    // A Rerun recording is read through its companion text record, written beside it.
    let path = &if path.extension().is_some_and(|e| e == "rrd") {
        let c = super::fly::companion(path);
        if !c.exists() {
            return Err(Fail::BadInput(format!(
                "{}: no companion record {} beside it (inspect reads that one)",
                path.display(),
                c.display()
            )));
        }
        c
    } else {
        path.to_path_buf()
    };
    read_record_file(path).map_err(|e| Fail::BadInput(format!("{}: {e}", path.display())))
}

fn dt(rec: &Record) -> f64 {
    match rec.values("t") {
        Some([a, b, ..]) => b - a,
        _ => 0.002,
    }
}

pub fn run(args: InspectArgs) -> Result<(), Fail> {
    let mut records = Vec::new();
    for p in &args.records {
        records.push((p.clone(), load(p)?));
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
        let m = rec.metrics();
        let meta = |k: &str| rec.meta(k).unwrap_or("?").to_string();
        let duration = m.ticks as f64 * dt(rec);
        let summary = |k: &str| rec.summary(k).unwrap_or("null").to_string();
        if args.json {
            let failsafe = match &m.failsafe {
                Some((r, t)) => format!("{{\"reason\": \"{r}\", \"t_s\": {}}}", json_num(*t)),
                None => "null".into(),
            };
            println!(
                "{{\"trajectory\": \"{}\", \"feedforward\": \"{}\", \"model\": \"{}\", \"duration_s\": {}, \
\"ee_error_mean_m\": {}, \"ee_error_std_m\": {}, \"com_error_mean_m\": {}, \"joint_error_mean_rad\": {}, \
\"loop\": {{\"ticks\": {}, \"period_error_p50_us\": {}, \"period_error_p99_us\": {}, \"period_error_max_us\": {}, \
\"overruns\": {}, \"allocations\": {}}}, \"telemetry\": {{\"sent\": {}, \"dropped\": {}}}, \"failsafe\": {failsafe}, \"links\": {{\"vtol_frames\": {}, \"vtol_errors\": {}, \"arm_frames\": {}, \"arm_errors\": {}}}}}",
                meta("trajectory"),
                meta("feedforward"),
                if meta("link") == "serial" { "serial".to_string() } else { meta("model") },
                json_num(duration),
                json_num(m.ee.mean()),
                json_num(m.ee.std()),
                json_num(m.com.mean()),
                json_num(m.joint.mean()),
                m.ticks,
                json_num(m.period_error.quantile(0.5)),
                json_num(m.period_error.quantile(0.99)),
                json_num(m.period_error.max()),
                m.overruns,
                summary("allocations"),
                summary("telemetry_sent"),
                summary("telemetry_dropped"),
                summary("vtol_frames"),
                summary("vtol_errors"),
                summary("arm_frames"),
                summary("arm_errors"),
            );
        } else {
            for line in describe(path, rec) {
                println!("{line}");
            }
        }
        table.push((
            meta("trajectory"),
            meta("feedforward"),
            m.ee.mean(),
            m.ee.std(),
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

/// The text `inspect` prints for one record: what flew, the metrics, the phases, any failsafe.
pub fn describe(path: &std::path::Path, rec: &Record) -> Vec<String> {
    let m = rec.metrics();
    let meta = |k: &str| rec.meta(k).unwrap_or("?").to_string();
    let duration = m.ticks as f64 * dt(rec);
    let summary = |k: &str| rec.summary(k).unwrap_or("null").to_string();
    let mut out = Vec::new();
    out.push(format!("{}:", path.display()));
    out.push(format!(
        "  flight of `{}` ({} feed-forward, {} {}{}, seed {}), recorded {} by {}",
        meta("trajectory"),
        meta("feedforward"),
        meta("link"),
        meta("model"),
        match rec.meta("state") {
            Some("mocap") => ", state from mocap + IMU (UKF)",
            _ => "",
        },
        meta("seed"),
        meta("date"),
        meta("software")
    ));
    out.push(format!(
        "  {:.1} s, {} ticks, ended {}",
        duration,
        m.ticks,
        summary("end_phase")
    ));
    if m.ee.count() > 0 {
        out.push(format!(
                    "  end-effector error: mean {:.2} mm, std {:.2} mm; P0 error {:.2} mm; joint error {:.3} deg",
                    m.ee.mean() * 1e3,
                    m.ee.std() * 1e3,
                    m.com.mean() * 1e3,
                    m.joint.mean().to_degrees()
                ));
    }
    out.push(format!(
                "  loop: period error p50 {} µs, p99 {} µs, max {:.0} µs, {} overruns, {} allocations; telemetry {} sent, {} dropped",
                m.period_error.quantile(0.5),
                m.period_error.quantile(0.99),
                m.period_error.max(),
                m.overruns,
                summary("allocations"),
                summary("telemetry_sent"),
                summary("telemetry_dropped")
            ));
    let phases: Vec<String> = m
        .phases
        .iter()
        .map(|(t, p)| format!("{t:.2} s {p}"))
        .collect();
    out.push(format!("  phases: {}", phases.join(", ")));
    if let Some((r, t)) = &m.failsafe {
        out.push(format!("  FAILSAFE: {r} at t = {t:.3} s"));
    }
    if rec.summary.is_empty() {
        out.push("  (no summary: the recording process ended abruptly; the rows up to then are complete)".to_string());
    }
    out
}

/// A Table II-style comparison: one row per trajectory, one column per feed-forward mode, the
/// end-effector error's mean (std) in mm. Rows are (trajectory, mode, mean [m], std [m]).
pub fn comparison(table: &[(String, String, f64, f64)]) -> Vec<String> {
    let mut out = vec!["end-effector tracking error [mm], mean (std):".to_string()];
    let modes = ["minimal", "static", "dynamic"];
    out.push(format!(
        "{:<12}{:>16}{:>16}{:>16}",
        "trajectory", modes[0], modes[1], modes[2]
    ));
    let mut trajs: Vec<&String> = table.iter().map(|r| &r.0).collect();
    trajs.sort();
    trajs.dedup();
    for t in trajs {
        let mut line = format!("{t:<12}");
        for m in modes {
            let cell = table
                .iter()
                .filter(|r| &r.0 == t && r.1 == m)
                .map(|r| format!("{:.1} ({:.1})", r.2 * 1e3, r.3 * 1e3))
                .next()
                .unwrap_or_else(|| "-".into());
            line.push_str(&format!("{cell:>16}"));
        }
        out.push(line);
    }
    out
}
