//! Telemetry off the real-time thread: a thread drains the loop's bounded queue of fixed-size
//! samples and writes every one of them to the flight record. The loop never waits for it: if the
//! queue were ever full the loop would drop and count, and the record's summary says so.
//!
//! The record is a columnar CSV (`docs/telemetry.md`): `#` lines of metadata (what is needed to
//! reproduce the flight), a header, one row per tick, and a `# summary` line at the end. It is
//! flushed every 25 ticks (50 ms), so a killed process loses at most that. The Rerun sink (live
//! viewer and `.rrd`) is the next step of issue 6.

pub mod record;

pub use record::{read_record, Record, RecordWriter};

use crate::flight::Sample;
use crossbeam_channel::Receiver;

/// What the telemetry thread did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TelemetryStats {
    pub written: u64,
    pub write_errors: u64,
}

/// Drains `rx` into `writer` until the loop closes the channel.
pub fn spawn(
    rx: Receiver<Sample>,
    mut writer: Option<RecordWriter>,
) -> std::io::Result<std::thread::JoinHandle<(TelemetryStats, Option<RecordWriter>)>> {
    std::thread::Builder::new()
        .name("pam-telemetry".into())
        .spawn(move || {
            let mut stats = TelemetryStats::default();
            while let Ok(s) = rx.recv() {
                if let Some(w) = writer.as_mut() {
                    match w.row(&s) {
                        Ok(()) => stats.written += 1,
                        Err(_) => stats.write_errors += 1,
                    }
                }
            }
            if let Some(w) = writer.as_mut() {
                let _ = w.flush();
            }
            (stats, writer)
        })
}
