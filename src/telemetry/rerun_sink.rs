//! The Rerun sink: batches of samples logged with Rerun's columnar API (`send_columns`), on a
//! `tick` sequence timeline and a `time` duration timeline (the loop's clock), plus wall time.
//! Entity paths are documented in `docs/telemetry.md`.

use crate::flight::{Phase, Sample};
use crate::vehicle::Vehicle;

/// Samples per batch: 25 ticks, 50 ms at 500 Hz.
pub const BATCH: usize = 25;

// Each batch carries the tick, the loop's time and the wall time for every series.

type Extract = fn(&Sample, usize) -> f64;

/// One scalar series: its entity path, how to read it from a sample, and its batch buffer.
struct Series {
    path: String,
    extract: Extract,
    index: usize,
    values: Vec<f64>,
}

/// Logs samples to a Rerun recording stream (a file, or a viewer).
pub struct RerunSink {
    rec: rerun::RecordingStream,
    series: Vec<Series>,
    ticks: Vec<i64>,
    times: Vec<f64>,
    walls: Vec<f64>,
    last_phase: Option<Phase>,
    failsafe_logged: bool,
    /// Batches that could not be sent.
    pub errors: u64,
}

impl RerunSink {
    /// A sink writing an `.rrd` file, with the metadata as a static text document.
    pub fn to_file(
        path: &std::path::Path,
        vehicle: &Vehicle,
        metadata: &[(&str, &str)],
    ) -> Result<Self, String> {
        let rec = rerun::RecordingStreamBuilder::new("pam-station")
            .save(path)
            .map_err(|e| e.to_string())?;
        Ok(Self::new(rec, vehicle, metadata))
    }

    /// A sink streaming to a running viewer at `url` (e.g. `rerun+http://127.0.0.1:9876/proxy`,
    /// the default on loopback).
    pub fn to_viewer(
        url: &str,
        vehicle: &Vehicle,
        metadata: &[(&str, &str)],
    ) -> Result<Self, String> {
        let rec = rerun::RecordingStreamBuilder::new("pam-station")
            .connect_grpc_opts(url.to_string())
            .map_err(|e| e.to_string())?;
        Ok(Self::new(rec, vehicle, metadata))
    }

    fn new(rec: rerun::RecordingStream, vehicle: &Vehicle, metadata: &[(&str, &str)]) -> Self {
        let mut text = format!(
            "# Flight metadata\n\n- **software**: {}\n- **recorded**: {}\n",
            super::SOFTWARE,
            super::record::utc_now()
        );
        for (k, v) in metadata {
            if v.contains('\n') {
                text.push_str(&format!("## {k}\n\n```toml\n{v}\n```\n\n"));
            } else {
                text.push_str(&format!("- **{k}**: {v}\n"));
            }
        }
        let _ = rec.log_static("metadata", &rerun::TextDocument::from_markdown(text));
        let mut series = Vec::new();
        let mut add = |path: String, extract: Extract, index: usize| {
            series.push(Series {
                path,
                extract,
                index,
                values: Vec::with_capacity(BATCH),
            })
        };
        add("state/x0/reference".into(), |s, _| s.p0_d[0], 0);
        add("state/x0/measured".into(), |s, _| s.p0[0], 0);
        add("state/z0/reference".into(), |s, _| s.p0_d[2], 0);
        add("state/z0/measured".into(), |s, _| s.p0[2], 0);
        add("state/theta0/reference".into(), |s, _| s.theta0_d, 0);
        add("state/theta0/measured".into(), |s, _| s.theta0, 0);
        add("state/roll/measured".into(), |s, _| s.roll, 0);
        for (k, (i, j)) in vehicle.link_indices().enumerate() {
            let l = Vehicle::link_label(i, j);
            add(
                format!("joints/theta_{l}/reference"),
                |s, k| s.theta_d[k],
                k,
            );
            add(format!("joints/theta_{l}/measured"), |s, k| s.theta[k], k);
            add(format!("joints/q_{l}/reference"), |s, k| s.q_d[k], k);
            add(format!("inputs/tau_{l}/nominal"), |s, k| s.tau_d[k], k);
            add(
                format!("inputs/motor_{l}/command"),
                |s, k| s.motor_cmd[k],
                k,
            );
        }
        add("inputs/u_t/nominal".into(), |s, _| s.u_t_d, 0);
        add("inputs/u_t/commanded".into(), |s, _| s.u_t, 0);
        add("inputs/u_r/nominal".into(), |s, _| s.u_r_d, 0);
        add("inputs/u_r/commanded".into(), |s, _| s.u_r[1], 0);
        for k in 0..vehicle.rotors.count() {
            add(format!("rotors/{}/thrust", k + 1), |s, k| s.thrust[k], k);
            add(
                format!("rotors/{}/speed", k + 1),
                |s, k| s.rotor_speed[k],
                k,
            );
        }
        for (a, name) in ["thrust", "roll", "pitch", "yaw"].iter().enumerate() {
            add(format!("saturation/{name}"), |s, a| s.saturation.kept[a], a);
        }
        for a in 0..vehicle.arms.len().min(4) {
            add(format!("errors/ee_{}", a + 1), |s, a| s.ee_error[a], a);
        }
        add("errors/com".into(), |s, _| s.com_error, 0);
        add("errors/joint".into(), |s, _| s.joint_error, 0);
        add("loop/period_error_us".into(), |s, _| s.period_error_us, 0);
        add("loop/compute_us".into(), |s, _| s.compute_us, 0);
        Self {
            rec,
            series,
            ticks: Vec::with_capacity(BATCH),
            times: Vec::with_capacity(BATCH),
            walls: Vec::with_capacity(BATCH),
            last_phase: None,
            failsafe_logged: false,
            errors: 0,
        }
    }

    /// Adds a sample; sends the batch when it is full.
    pub fn push(&mut self, s: &Sample) {
        if self.last_phase != Some(s.phase) {
            self.text(s, &format!("phase: {}", s.phase), rerun::TextLogLevel::INFO);
            self.last_phase = Some(s.phase);
        }
        if let (Some(f), false) = (s.failsafe, self.failsafe_logged) {
            self.text(
                s,
                &format!("FAILSAFE {} at t = {:.3} s", f.reason.as_str(), f.t),
                rerun::TextLogLevel::ERROR,
            );
            self.failsafe_logged = true;
        }
        self.ticks.push(s.tick as i64);
        self.times.push(s.t);
        self.walls.push(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        );
        for series in &mut self.series {
            series.values.push((series.extract)(s, series.index));
        }
        if self.ticks.len() >= BATCH {
            self.send();
        }
    }

    fn text(&mut self, s: &Sample, text: &str, level: &str) {
        self.rec.set_time_sequence("tick", s.tick as i64);
        self.rec.set_duration_secs("time", s.t);
        if self
            .rec
            .log("events", &rerun::TextLog::new(text).with_level(level))
            .is_err()
        {
            self.errors += 1;
        }
    }

    /// Sends what is batched.
    pub fn send(&mut self) {
        if self.ticks.is_empty() {
            return;
        }
        for series in &mut self.series {
            let cols = || -> Result<(), rerun::RecordingStreamError> {
                let index = [
                    rerun::TimeColumn::new_sequence("tick", self.ticks.iter().copied()),
                    rerun::TimeColumn::new_duration_secs("time", self.times.iter().copied()),
                    rerun::TimeColumn::new_timestamp_secs_since_epoch(
                        "wall_time",
                        self.walls.iter().copied(),
                    ),
                ];
                let data = rerun::Scalars::new(series.values.iter().copied())
                    .columns_of_unit_batches()
                    .map_err(rerun::RecordingStreamError::from)?;
                self.rec.send_columns(series.path.as_str(), index, data)
            };
            if cols().is_err() {
                self.errors += 1;
            }
            series.values.clear();
        }
        self.ticks.clear();
        self.times.clear();
        self.walls.clear();
    }

    /// Sends the rest and flushes the file.
    pub fn finish(mut self) -> u64 {
        self.send();
        if self.rec.flush_blocking().is_err() {
            self.errors += 1;
        }
        self.errors
    }
}
