//! Threads that outlive a flight's Rerun sinks, counted by name in /proc/self/task. The test
//! reruns itself alone in a child process of this binary, so that no other test's threads are
//! counted.
//!
//! `rerun::blueprint::Blueprint::send` (re_sdk 0.36.3, `blueprint/api.rs`, `to_log_msgs`)
//! builds the layout in a `.memory()` recording stream, and `MemorySinkStorage` holds a strong
//! `RecordingStream` to its own stream (`log_sink.rs`: `pub(crate) rec: RecordingStream`): a
//! reference cycle, so that stream's two threads (`ChunkBatcher::cmds_to_chunks`,
//! `RecordingStream::batcher_to_sink`) never end. They leaked per flight (two per sink). The
//! sinks now build the blueprint's messages once per process and replay them, so that pair is
//! left once per process, whatever the number of flights; every other thread ends.

use crate::common::*;
use pam_station::telemetry::RerunSink;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// The process's threads, counted by name (Linux truncates names to 15 bytes).
fn threads() -> BTreeMap<String, usize> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir("/proc/self/task").expect("/proc/self/task") {
        let comm = e.expect("a task").path().join("comm");
        if let Ok(name) = std::fs::read_to_string(comm) {
            *out.entry(name.trim().to_string()).or_insert(0) += 1;
        }
    }
    out
}

/// Waits up to 3 s for the threads to become `want`; returns what they are then.
fn settle(want: &BTreeMap<String, usize>) -> BTreeMap<String, usize> {
    let until = Instant::now() + Duration::from_secs(3);
    let mut now = threads();
    while &now != want && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
        now = threads();
    }
    now
}

/// Set in the child process that runs the test alone.
const ALONE: &str = "PAM_THREADS_ALONE";

/// Runs the test `name` of this binary alone, in a child process, and fails with its output
/// unless exactly that one test ran and passed.
fn run_alone(name: &str) {
    let exe = std::env::current_exe().expect("the test binary's path");
    let out = std::process::Command::new(exe)
        .args([name, "--exact", "--test-threads=1", "--nocapture"])
        .env(ALONE, "1")
        .output()
        .expect("run the test binary");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprint!("{stderr}");
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "{name}, alone in its own process:\n{stdout}\n{stderr}"
    );
}

#[test]
fn rerun_sinks_leave_no_thread_behind_per_flight() {
    if std::env::var_os(ALONE).is_none() {
        return run_alone("threads::rerun_sinks_leave_no_thread_behind_per_flight");
    }
    let v = paper();
    let dir = std::env::temp_dir().join(format!("pam-threads-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let before = threads();
    // A bare stream, no blueprint: every thread ends.
    let rec = rerun::RecordingStreamBuilder::new("bare")
        .save(dir.join("bare.rrd"))
        .expect("a file stream");
    drop(rec);
    assert_eq!(settle(&before), before, "a bare stream left threads");

    let flights = 3;
    for i in 0..flights {
        let file = RerunSink::to_file(&dir.join(format!("f{i}.rrd")), &v, &[]).expect("file");
        file.finish();
        // Nothing listens on port 9: the viewer that is not running.
        let live = RerunSink::to_viewer("rerun+http://127.0.0.1:9/proxy", &v, &[]).expect("viewer");
        live.finish();
    }
    let mut want = before.clone();
    *want.entry("ChunkBatcher::c".into()).or_insert(0) += 1;
    *want.entry("RecordingStream".into()).or_insert(0) += 1;
    let after = settle(&want);
    let mut left = after.clone();
    for (k, n) in &before {
        if let Some(m) = left.get_mut(k) {
            *m -= (*n).min(*m);
        }
    }
    left.retain(|_, n| *n > 0);
    eprintln!("left behind by {} sinks: {left:?}", 2 * flights);
    // At most the SDK's one blueprint stream for the whole process (if Rerun fixes the cycle,
    // nothing at all).
    for (name, n) in &left {
        assert!(
            (name == "ChunkBatcher::c" || name == "RecordingStream") && *n <= 1,
            "{name} × {n} left behind by {} sinks: {left:?}",
            2 * flights
        );
    }
}
