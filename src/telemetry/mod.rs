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
//!
//! The text record is the only sink on the telemetry thread's own path. Every Rerun sink (the
//! `.rrd` file and a live viewer) runs on its own thread behind its own bounded queue, so a slow
//! encoder can never make the record, or the loop's queue, fall behind: under the wall clock a
//! full `.rrd` queue drops the sample there and counts it ([`TelemetryStats::rerun_dropped`]).
//! Under the virtual clock ([`Sinks::rerun_lossless`]) the thread waits for the `.rrd` instead:
//! the loop waits for the telemetry thread there anyway, so both files keep every tick.

pub mod columns;
pub mod record;
pub mod rerun_sink;

pub use record::{read_record, read_record_file, Record, RecordWriter};
pub use rerun_sink::{spawn_viewer, RerunSink, LOOPBACK_VIEWER};

use crate::flight::Sample;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// The software that wrote a record: name, version and the git commit it was built from.
pub const SOFTWARE: &str = concat!(
    "pam-station ",
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("PAM_COMMIT"),
    ")"
);

/// What the telemetry thread did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TelemetryStats {
    pub written: u64,
    pub write_errors: u64,
    /// Rerun batches that could not be sent.
    pub rerun_errors: u64,
    /// Samples the live viewer's side dropped (it may; the record may not).
    pub live_dropped: u64,
    /// Samples the `.rrd` file did not get: its queue was full (its encoder fell behind), or it
    /// was still behind when the flight ended ([`RRD_SHUTDOWN`]).
    pub rerun_dropped: u64,
    /// Samples the GUI's live plots did not take (they may lose some).
    pub gui_dropped: u64,
    /// Ticks missing from the loop's stream (the loop dropped them on a full queue).
    pub loop_dropped: u64,
}

/// Counters the telemetry thread keeps up to date while it runs, for a status bar.
#[derive(Debug, Default)]
pub struct LiveCounters {
    pub written: AtomicU64,
    pub live_dropped: AtomicU64,
    pub rerun_dropped: AtomicU64,
    pub gui_dropped: AtomicU64,
    pub loop_dropped: AtomicU64,
    pub write_errors: AtomicU64,
}

impl LiveCounters {
    pub fn snapshot(&self) -> TelemetryStats {
        TelemetryStats {
            written: self.written.load(Ordering::Relaxed),
            write_errors: self.write_errors.load(Ordering::Relaxed),
            rerun_errors: 0,
            live_dropped: self.live_dropped.load(Ordering::Relaxed),
            rerun_dropped: self.rerun_dropped.load(Ordering::Relaxed),
            gui_dropped: self.gui_dropped.load(Ordering::Relaxed),
            loop_dropped: self.loop_dropped.load(Ordering::Relaxed),
        }
    }
}

/// The longest a live viewer may take to shut down at the end of a flight [s]: 2.
pub const LIVE_SHUTDOWN: std::time::Duration = std::time::Duration::from_secs(2);

/// How many samples the live viewer's queue holds (2 s at 500 Hz).
pub const LIVE_QUEUE: usize = 1000;

/// How many samples the `.rrd` file's queue holds (10 s at 500 Hz, as the loop's own queue): an
/// encoder that stalls for less than that loses nothing.
pub const RRD_QUEUE: usize = 5000;

/// How many samples the `.rrd` file's queue holds when the telemetry thread waits for it
/// ([`Sinks::rerun_lossless`]): 250 (0.5 s at 500 Hz). Small, so that what is left to write when
/// the flight ends takes well under [`RRD_SHUTDOWN`] even for an encoder ten times too slow.
pub const RRD_LOSSLESS_QUEUE: usize = 250;

/// The longest the `.rrd` file may take to write what is still queued at the end of a flight
/// [s]: 1.5. Then the rest is dropped (counted) and the file is finished; the sink is left behind
/// (one error) if even that takes until [`LIVE_SHUTDOWN`].
pub const RRD_SHUTDOWN: std::time::Duration = std::time::Duration::from_millis(1500);

/// Where the telemetry thread sends the samples.
#[derive(Default)]
pub struct Sinks {
    /// The lossless flight record.
    pub record: Option<RecordWriter>,
    /// The Rerun recording file, on its own thread behind a queue of [`RRD_QUEUE`] samples
    /// ([`RRD_LOSSLESS_QUEUE`] with `rerun_lossless`).
    pub rerun: Option<RerunSink>,
    /// Whether the telemetry thread waits for a full `.rrd` queue (true: the virtual clock, where
    /// the loop waits for the telemetry thread anyway, so the `.rrd` loses nothing) or drops the
    /// sample there and counts it (false: the wall clock; the text record never waits).
    pub rerun_lossless: bool,
    /// Test hook: the `.rrd` thread sleeps this long before each sample (an encoder that falls
    /// behind).
    pub rerun_delay: Option<std::time::Duration>,
    /// A live viewer from the start (lossy, on its own thread).
    pub live: Option<RerunSink>,
    /// A copy of every sample for the GUI's live plots; a full queue drops (counted).
    pub gui: Option<Sender<Sample>>,
    /// Live viewer sinks attached while the flight runs (the GUI's Rerun button); each one
    /// replaces the previous.
    pub attach: Option<Receiver<RerunSink>>,
    /// Shared counters, updated as the thread runs.
    pub counters: Option<Arc<LiveCounters>>,
    /// Test hook: the live viewer's thread stalls this long before it takes its first sample
    /// (a viewer that stopped reading).
    pub live_stall: Option<std::time::Duration>,
}

type Done = (TelemetryStats, Option<RecordWriter>);

/// A live viewer sink on its own thread behind a bounded queue.
struct LiveThread {
    tx: Sender<Sample>,
    join: std::thread::JoinHandle<u64>,
}

impl LiveThread {
    fn start(mut sink: RerunSink, stall: Option<std::time::Duration>) -> std::io::Result<Self> {
        let (tx, lrx) = crossbeam_channel::bounded::<Sample>(LIVE_QUEUE);
        let join = std::thread::Builder::new()
            .name("pam-live-viewer".into())
            .spawn(move || {
                if let Some(d) = stall {
                    std::thread::sleep(d);
                }
                while let Ok(s) = lrx.recv() {
                    sink.push(&s);
                }
                sink.finish()
            })?;
        Ok(Self { tx, join })
    }
    /// Closes its queue and waits up to [`LIVE_SHUTDOWN`] for it to flush to the viewer. A
    /// viewer that never answers is left behind, counted as one error: the record and the
    /// flight's end never wait for it longer than that.
    fn stop(self) -> u64 {
        Self::wait(self.close(), std::time::Instant::now() + LIVE_SHUTDOWN)
    }

    /// Closes its queue: the thread flushes what is queued and ends.
    fn close(self) -> std::thread::JoinHandle<u64> {
        drop(self.tx);
        self.join
    }

    /// Waits for a closed viewer thread until `deadline`; one error if it is not done by then.
    fn wait(join: std::thread::JoinHandle<u64>, deadline: std::time::Instant) -> u64 {
        while !join.is_finished() && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        if join.is_finished() {
            join.join().unwrap_or(1)
        } else {
            1
        }
    }
}

/// The `.rrd` file sink on its own thread behind a bounded queue.
struct RrdThread {
    tx: Sender<Sample>,
    /// Set at shutdown when the file is still behind: the thread drops the rest.
    abandon: Arc<std::sync::atomic::AtomicBool>,
    /// (errors, samples dropped at shutdown).
    join: std::thread::JoinHandle<(u64, u64)>,
    /// The virtual clock's lossless queue: shutdown waits for the file to take it all.
    lossless: bool,
}

impl RrdThread {
    fn start(
        mut sink: RerunSink,
        queue: usize,
        delay: Option<std::time::Duration>,
    ) -> std::io::Result<Self> {
        let (tx, rrx) = crossbeam_channel::bounded::<Sample>(queue);
        let abandon = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let give_up = abandon.clone();
        let join = std::thread::Builder::new()
            .name("pam-rrd".into())
            .spawn(move || {
                let mut dropped = 0;
                while let Ok(s) = rrx.recv() {
                    if give_up.load(Ordering::Relaxed) {
                        dropped += 1;
                        continue;
                    }
                    if let Some(d) = delay {
                        std::thread::sleep(d);
                    }
                    sink.push(&s);
                }
                (sink.finish(), dropped)
            })?;
        Ok(Self {
            tx,
            abandon,
            join,
            lossless: queue == RRD_LOSSLESS_QUEUE,
        })
    }

    /// Closes its queue and waits up to [`RRD_SHUTDOWN`] for the file to take what is queued;
    /// then the rest is dropped and the file finished, within [`LIVE_SHUTDOWN`] in all. A sink
    /// that does not finish by then is left behind, counted as one error. Returns (errors,
    /// samples dropped).
    fn stop(self) -> (u64, u64) {
        drop(self.tx);
        let start = std::time::Instant::now();
        let wait_until = |t: std::time::Duration| {
            while !self.join.is_finished() && start.elapsed() < t {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
        };
        // Lossless (the virtual clock): what is queued is at most RRD_LOSSLESS_QUEUE samples,
        // all of them the record's; the file takes them whatever the time (a loaded machine
        // once needed more than RRD_SHUTDOWN, and the .rrd lost 534 ticks).
        wait_until(if self.lossless {
            std::time::Duration::MAX
        } else {
            RRD_SHUTDOWN
        });
        if !self.join.is_finished() {
            self.abandon.store(true, Ordering::Relaxed);
            wait_until(LIVE_SHUTDOWN);
        }
        if self.join.is_finished() {
            self.join.join().unwrap_or((1, 0))
        } else {
            (1, 0)
        }
    }
}

/// Drains `rx` into the sinks until the loop closes the channel.
///
/// The text record is written on this thread, and nothing else runs here but queue copies:
/// the `.rrd` file and a live viewer each get their own thread and bounded queue, so a slow
/// encoder or an absent viewer drops samples there (counted) and never holds up the record or
/// the loop (the `.rrd` waits instead with [`Sinks::rerun_lossless`]). The GUI's copy is lossy
/// too.
pub fn spawn(rx: Receiver<Sample>, sinks: Sinks) -> std::io::Result<std::thread::JoinHandle<Done>> {
    let Sinks {
        record: mut writer,
        rerun,
        rerun_lossless,
        rerun_delay,
        live,
        gui,
        attach,
        counters,
        live_stall,
    } = sinks;
    let mut live = match live {
        Some(sink) => Some(LiveThread::start(sink, live_stall)?),
        None => None,
    };
    let mut rerun = match rerun {
        Some(sink) => {
            let queue = if rerun_lossless {
                RRD_LOSSLESS_QUEUE
            } else {
                RRD_QUEUE
            };
            Some(RrdThread::start(sink, queue, rerun_delay)?)
        }
        None => None,
    };
    let counters = counters.unwrap_or_default();
    std::thread::Builder::new()
        .name("pam-telemetry".into())
        .spawn(move || {
            let mut stats = TelemetryStats::default();
            let mut next_tick: Option<u64> = None;
            while let Ok(s) = rx.recv() {
                if let Some(expected) = next_tick {
                    if s.tick > expected {
                        stats.loop_dropped += s.tick - expected;
                        counters
                            .loop_dropped
                            .store(stats.loop_dropped, Ordering::Relaxed);
                    }
                }
                next_tick = Some(s.tick + 1);
                if let Some(w) = writer.as_mut() {
                    match w.row(&s) {
                        Ok(()) => stats.written += 1,
                        Err(_) => stats.write_errors += 1,
                    }
                    counters.written.store(stats.written, Ordering::Relaxed);
                    counters
                        .write_errors
                        .store(stats.write_errors, Ordering::Relaxed);
                }
                if let Some(r) = &rerun {
                    let sent = if rerun_lossless {
                        r.tx.send(s).is_ok()
                    } else {
                        r.tx.try_send(s).is_ok()
                    };
                    if !sent {
                        stats.rerun_dropped += 1;
                        counters
                            .rerun_dropped
                            .store(stats.rerun_dropped, Ordering::Relaxed);
                    }
                }
                if let Some(new) = attach.as_ref().and_then(|a| a.try_recv().ok()) {
                    if let Some(old) = live.take() {
                        stats.rerun_errors += old.stop();
                    }
                    match LiveThread::start(new, None) {
                        Ok(l) => live = Some(l),
                        Err(_) => stats.rerun_errors += 1,
                    }
                }
                if let Some(l) = &live {
                    if l.tx.try_send(s).is_err() {
                        stats.live_dropped += 1;
                        counters
                            .live_dropped
                            .store(stats.live_dropped, Ordering::Relaxed);
                    }
                }
                if let Some(g) = &gui {
                    if let Err(TrySendError::Full(_)) = g.try_send(s) {
                        stats.gui_dropped += 1;
                        counters
                            .gui_dropped
                            .store(stats.gui_dropped, Ordering::Relaxed);
                    }
                }
            }
            if let Some(w) = writer.as_mut() {
                let _ = w.flush();
            }
            // Both Rerun sinks finish at once, each within LIVE_SHUTDOWN.
            let closed = live
                .take()
                .map(|l| (l.close(), std::time::Instant::now() + LIVE_SHUTDOWN));
            if let Some(r) = rerun.take() {
                let (errors, dropped) = r.stop();
                stats.rerun_errors += errors;
                stats.rerun_dropped += dropped;
                counters
                    .rerun_dropped
                    .store(stats.rerun_dropped, Ordering::Relaxed);
            }
            if let Some((join, deadline)) = closed {
                stats.rerun_errors += LiveThread::wait(join, deadline);
            }
            (stats, writer)
        })
}
