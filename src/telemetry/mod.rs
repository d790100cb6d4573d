//! Telemetry off the real-time thread: a thread drains the loop's bounded queue of fixed-size
//! samples and writes every one of them to the flight record. The loop never waits for it under
//! the wall clock: if the queue were ever full the loop would drop and count, and the record's
//! summary says so.
//!
//! The record is a columnar text file (`docs/telemetry.md`): `#` lines of metadata (what is
//! needed to reproduce the flight), a header, one row per tick, and a `# summary` line at the end.
//! It is flushed every 25 ticks (50 ms), so a killed process loses at most that. With a `.rrd`
//! path the same samples also go to Rerun, batched with `send_columns` (`rerun_sink`), and the
//! text record is written beside it as its companion (`inspect` reads that one).

pub mod record;
pub mod rerun_sink;

pub use record::{read_record, Record, RecordWriter};
pub use rerun_sink::RerunSink;

use crate::flight::Sample;
use crossbeam_channel::Receiver;

/// What the telemetry thread did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TelemetryStats {
    pub written: u64,
    pub write_errors: u64,
    /// Rerun batches that could not be sent.
    pub rerun_errors: u64,
    /// Samples the live viewer's side dropped (it may; the record may not).
    pub live_dropped: u64,
}

/// How many samples the live viewer's queue holds (2 s at 500 Hz).
pub const LIVE_QUEUE: usize = 1000;

type Done = (TelemetryStats, Option<RecordWriter>);

/// Drains `rx` into the record and the Rerun sinks until the loop closes the channel.
///
/// A live viewer sink gets its own thread and a bounded queue: a slow or absent viewer drops
/// samples there (counted) and never holds up the record or the loop.
pub fn spawn(
    rx: Receiver<Sample>,
    mut writer: Option<RecordWriter>,
    mut rerun: Option<RerunSink>,
    live: Option<RerunSink>,
) -> std::io::Result<std::thread::JoinHandle<Done>> {
    let mut live = match live {
        Some(mut sink) => {
            let (tx, lrx) = crossbeam_channel::bounded::<Sample>(LIVE_QUEUE);
            let join = std::thread::Builder::new()
                .name("pam-live-viewer".into())
                .spawn(move || {
                    while let Ok(s) = lrx.recv() {
                        sink.push(&s);
                    }
                    sink.finish()
                })?;
            Some((tx, join))
        }
        None => None,
    };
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
                if let Some(r) = rerun.as_mut() {
                    r.push(&s);
                }
                if let Some((tx, _)) = &live {
                    if tx.try_send(s).is_err() {
                        stats.live_dropped += 1;
                    }
                }
            }
            if let Some(w) = writer.as_mut() {
                let _ = w.flush();
            }
            if let Some(r) = rerun.take() {
                stats.rerun_errors = r.finish();
            }
            if let Some((tx, join)) = live.take() {
                drop(tx);
                stats.rerun_errors += join.join().unwrap_or(0);
            }
            (stats, writer)
        })
}
