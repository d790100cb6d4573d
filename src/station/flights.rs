//! The flights folder: what each record says of its flight at a glance (without reading it
//! whole), and its retention (the oldest flights removed first to keep the folder under a size).

use super::report::outcome_from_key;
use super::setup::key;
use std::io::{BufRead, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// A record as the recent-flights list shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightEntry {
    /// The text record (`.rec`).
    pub path: PathBuf,
    pub trajectory: Option<String>,
    pub feedforward: Option<String>,
    /// Flight time [s] from the summary's ticks and the loop's rate; `None` without a summary.
    pub duration_s: Option<f64>,
    /// How it ended, in words; a record without its summary line says so.
    pub outcome: String,
    /// The record's size with its `.rrd` companion [bytes].
    pub bytes: u64,
    pub modified: std::time::SystemTime,
}

/// How far into a record its head's metadata keys are looked for, and how much of its end holds
/// the summary line [bytes].
const HEAD_LINES: usize = 16;
const TAIL_BYTES: u64 = 16 * 1024;

/// What the record at `path` says of its flight, from its first lines and its last 16 KiB.
pub fn peek(path: &Path) -> std::io::Result<FlightEntry> {
    let mut f = std::fs::File::open(path)?;
    let meta = f.metadata()?;
    let mut head = std::collections::HashMap::new();
    {
        let reader = crate::telemetry::record::open_text(path)?;
        for line in reader.lines().take(HEAD_LINES) {
            let line = line?;
            // The metadata lines come first; the header row ends them.
            let Some(meta) = line.strip_prefix("# ") else {
                break;
            };
            if let Some((k, v)) = meta.split_once(": ") {
                head.entry(k.to_string()).or_insert_with(|| v.to_string());
            }
        }
    }
    let len = meta.len();
    f.seek(SeekFrom::Start(len.saturating_sub(TAIL_BYTES)))?;
    let mut tail = Vec::new();
    f.take(TAIL_BYTES).read_to_end(&mut tail)?;
    let tail = crate::telemetry::record::summary_in_tail(&tail).unwrap_or_default();
    let summary: Vec<(&str, &str)> = tail
        .split(' ')
        .filter_map(|kv| kv.split_once('='))
        .collect();
    let get = |k: &str| summary.iter().find(|(key, _)| *key == k).map(|(_, v)| *v);
    let rate = head
        .get(key::VTOL_RATE)
        .and_then(|r| r.parse::<f64>().ok())
        .filter(|r| *r > 0.0);
    let duration_s = match (get("ticks").and_then(|t| t.parse::<f64>().ok()), rate) {
        (Some(t), Some(r)) => Some(t / r),
        _ => None,
    };
    let outcome = if summary.is_empty() {
        "no summary: the station stopped before the flight ended".to_string()
    } else {
        get("outcome")
            .and_then(outcome_from_key)
            .or_else(|| get("end_phase").map(|p| format!("ended {p}")))
            .unwrap_or_else(|| "ended".to_string())
    };
    let rrd = path.with_extension("rrd");
    let bytes = len + std::fs::metadata(&rrd).map_or(0, |m| m.len());
    Ok(FlightEntry {
        path: path.to_path_buf(),
        trajectory: head.get(key::TRAJECTORY).cloned(),
        feedforward: head.get(key::FEEDFORWARD).cloned(),
        duration_s,
        outcome,
        bytes,
        modified: meta.modified()?,
    })
}

/// The folder's records (`.rec`), newest first; unreadable ones are left out.
pub fn list(dir: &Path) -> Vec<FlightEntry> {
    let mut v: Vec<FlightEntry> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "rec"))
        .filter_map(|p| peek(&p).ok())
        .collect();
    v.sort_by(|a, b| b.modified.cmp(&a.modified).then(b.path.cmp(&a.path)));
    v
}

/// A flight that retention removed.
#[derive(Debug, Clone, PartialEq)]
pub struct Removed {
    pub path: PathBuf,
    pub bytes: u64,
}

/// Keeps the folder's records (with their `.rrd`) under `max_bytes` by removing the oldest
/// first, never one of `keep` (the flight being recorded, the records open in the inspector).
/// Returns what it removed; a file it cannot remove is an error naming it.
pub fn enforce_retention(
    dir: &Path,
    max_bytes: u64,
    keep: &[PathBuf],
) -> Result<Vec<Removed>, String> {
    let mut all = list(dir);
    let mut total: u64 = all.iter().map(|f| f.bytes).sum();
    let mut removed = Vec::new();
    // Oldest first.
    all.reverse();
    for f in all {
        if total <= max_bytes {
            break;
        }
        let kept = keep.iter().any(|k| {
            k == &f.path || k.with_extension("rec") == f.path || k.with_extension("rrd") == f.path
        });
        if kept {
            continue;
        }
        for p in [f.path.clone(), f.path.with_extension("rrd")] {
            match std::fs::remove_file(&p) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(format!("{}: cannot remove: {e}", p.display())),
            }
        }
        total -= f.bytes;
        removed.push(Removed {
            path: f.path,
            bytes: f.bytes,
        });
    }
    Ok(removed)
}

/// The settings file of a flights folder: the size it is kept under.
pub const SETTINGS_FILE: &str = "settings.toml";
/// The default size a flights folder is kept under [MB]: about 100 ten-minute flights' text
/// records, or 1.5 h of Rerun recordings.
pub const DEFAULT_KEEP_MB: u64 = 5000;

/// The folder's retention size [MB], from its settings file (the default when absent); a bad
/// file names its field.
pub fn keep_mb(dir: &Path) -> Result<u64, String> {
    let path = dir.join(SETTINGS_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(DEFAULT_KEEP_MB),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Settings {
        keep_mb: u64,
    }
    toml::from_str::<Settings>(&text)
        .map(|s| s.keep_mb)
        .map_err(|e| format!("{}: field `keep_mb`: {}", path.display(), e.message()))
}

/// Writes the folder's retention size.
pub fn set_keep_mb(dir: &Path, mb: u64) -> Result<(), String> {
    let path = dir.join(SETTINGS_FILE);
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    std::fs::write(
        &path,
        format!("# pam-station flights folder: keep it under this size [MB]; the oldest flights go first\nkeep_mb = {mb}\n"),
    )
    .map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(dir: &Path, name: &str, ticks: u64, outcome: &str, pad: usize) -> PathBuf {
        let p = dir.join(format!("{name}.rec"));
        let mut text = String::from(
            "# pam-station flight record, format 1\n# software: test\n# date: x\n# trajectory: c\n# duration_s: 1.0\n# feedforward: dynamic\n# vtol_rate_hz: 500.0\ntick,t\n",
        );
        text.push_str(&"0,0.0\n".repeat(pad));
        if !outcome.is_empty() {
            text.push_str(&format!("# summary: ticks={ticks} outcome={outcome}\n"));
        }
        std::fs::write(&p, text).unwrap();
        p
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pam-flights-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Duration and outcome come from the head and the summary; a record cut short says so.
    #[test]
    fn entries_say_duration_and_outcome() {
        let d = tmp("peek");
        let a = record(&d, "a", 15_000, "failsafe:tilt@12.5", 10_000);
        let b = record(&d, "b", 0, "", 10);
        let e = peek(&a).unwrap();
        assert_eq!(e.duration_s, Some(30.0));
        assert_eq!(e.outcome, "ended in failsafe: tilt at t = 12.50 s");
        assert_eq!(
            (e.trajectory.as_deref(), e.feedforward.as_deref()),
            (Some("c"), Some("dynamic"))
        );
        let e = peek(&b).unwrap();
        assert_eq!(e.duration_s, None);
        assert!(e.outcome.contains("no summary"), "{}", e.outcome);
        let _ = std::fs::remove_dir_all(&d);
    }

    /// The oldest go first until the folder fits; kept ones and their .rrd stay.
    #[test]
    fn retention_removes_the_oldest_first() {
        let d = tmp("keep");
        let mut paths = Vec::new();
        for k in 0..4 {
            let p = record(&d, &format!("f{k}"), 500, "disarmed", 1000);
            std::fs::write(p.with_extension("rrd"), vec![0u8; 4000]).unwrap();
            // Distinct modification times, oldest first.
            let t = std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000 + k);
            std::fs::File::options()
                .write(true)
                .open(&p)
                .unwrap()
                .set_modified(t)
                .unwrap();
            paths.push(p);
        }
        let each = peek(&paths[0]).unwrap().bytes;
        // Keep f0 (open in the inspector): f1 and f2 go, f0 and f3 stay.
        let removed = enforce_retention(&d, 2 * each, &[paths[0].clone()]).unwrap();
        let names: Vec<_> = removed.iter().map(|r| r.path.clone()).collect();
        assert_eq!(names, vec![paths[1].clone(), paths[2].clone()]);
        assert!(paths[0].exists() && paths[3].exists() && paths[3].with_extension("rrd").exists());
        assert!(!paths[1].exists() && !paths[1].with_extension("rrd").exists());
        assert!(enforce_retention(&d, 2 * each, &[]).unwrap().is_empty());
        // The setting reads back, and a bad file names its field.
        assert_eq!(keep_mb(&d).unwrap(), DEFAULT_KEEP_MB);
        set_keep_mb(&d, 250).unwrap();
        assert_eq!(keep_mb(&d).unwrap(), 250);
        std::fs::write(d.join(SETTINGS_FILE), "keep_mb = -3\n").unwrap();
        assert!(keep_mb(&d).unwrap_err().contains("keep_mb"));
        let _ = std::fs::remove_dir_all(&d);
    }
}
