//! What a flight reports: one [`RunSummary`], from a finished run or read back from its record,
//! serialised to JSON (the `fly --json` contract of CONVENTIONS §4, which `inspect --json`
//! reproduces exactly) and to text.

use super::setup::RecordedMeta;
use crate::flatness::FeedForwardMode;
use crate::flight::runner::RunReport;
use crate::telemetry::Record;
use serde::Serialize;

/// The fields of `fly --json` (CONVENTIONS §4), in their order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub trajectory: String,
    pub feedforward: String,
    /// The simulation model, or `serial` for a flight over the serial links.
    pub model: String,
    /// Flight time [s].
    pub duration_s: f64,
    /// End-effector error of arm 1 over the steady oscillation, from ground truth [m].
    pub ee_error_mean_m: f64,
    pub ee_error_std_m: f64,
    /// P0 (the VTOL CoM) error [m].
    pub com_error_mean_m: f64,
    /// Mean absolute relative joint-angle error [rad].
    pub joint_error_mean_rad: f64,
    /// What the errors above were measured against: `truth` (the simulator's, or the HIL's
    /// side channel) or `estimate` (the station's own state: a real rig has no truth). `None`
    /// for a record that ended without its summary.
    pub error_source: Option<String>,
    #[serde(rename = "loop")]
    pub loop_stats: LoopSummary,
    pub telemetry: TelemetrySummary,
    pub failsafe: Option<FailsafeSummary>,
    pub links: LinksSummary,
    /// The divergence alarms, in order (`docs/safety.md`); empty when none.
    pub alarms: Vec<AlarmSummary>,
    /// Whether the online thrust estimate corrected the feed-forward at the start (`on`,
    /// `off`; `docs/control.md`), and which lags the commands led (`none`, `servo`, …).
    pub thrust_estimator: String,
    pub lag_compensation: String,
    /// A hardware link's board and bus: device, revision, arm protocol, each stream's rates
    /// and losses, duplicates and drops by cause; `None` in simulation.
    pub link: Option<LinkSummary>,
}

/// `fly --json`'s `"link"` (CONVENTIONS §4, issue 27).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct LinkSummary {
    pub device: String,
    pub revision: f64,
    pub arm_protocol: String,
    pub streams: StreamsSummary,
    pub duplicates: u64,
    pub dropped: DroppedSummary,
}

/// The board's streams, each `{"requested_hz", "measured_hz", "lost"}`.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct StreamsSummary {
    pub imu: StreamSummary,
    pub mag: StreamSummary,
    pub motor: StreamSummary,
    pub battery: StreamSummary,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct StreamSummary {
    pub requested_hz: f64,
    /// At the end of the flight (the running median of §6.1; 0 after 10 silent periods).
    pub measured_hz: f64,
    pub lost: u64,
}

/// What was dropped, by cause: the message layer's, then the framing's.
pub type DroppedSummary = crate::link::DropCounts;

impl LinkSummary {
    pub fn from_counts(c: &crate::link::LinkCounts) -> Self {
        let s = |k: usize| StreamSummary {
            requested_hz: c.streams[k].requested_hz,
            measured_hz: c.streams[k].measured_hz,
            lost: c.streams[k].lost,
        };
        Self {
            device: c.device.to_string(),
            revision: c.revision,
            arm_protocol: c.arm_protocol.to_string(),
            streams: StreamsSummary {
                imu: s(0),
                mag: s(1),
                motor: s(2),
                battery: s(3),
            },
            duplicates: c.duplicates,
            dropped: c.dropped,
        }
    }

    /// The record's summary value: compact JSON (no spaces, so it is one `key=value`).
    pub fn to_record_value(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|_| "null".into())
    }

    /// Read back from a record's summary value; `None` for `null` or what does not parse.
    pub fn from_record_value(v: &str) -> Option<Self> {
        serde_json::from_str(v).ok()
    }

    /// The end-of-flight text: "link: mkfl 1.8, arm on Protocol 1.0; imu 1000/999.8 Hz …".
    pub fn text(&self) -> String {
        let st = |name: &str, s: &StreamSummary| {
            if s.requested_hz > 0.0 {
                format!(
                    "{name} {:.0}/{:.1} Hz (lost {})",
                    s.requested_hz, s.measured_hz, s.lost
                )
            } else {
                format!("{name} off")
            }
        };
        let d = &self.dropped;
        format!(
            "link: {} {}, arm on Protocol {}; streams requested/measured: {}, {}, {}, {}; {} duplicates; dropped: {} unknown type, {} wrong length, {} implausible, {} unexpected, {} aborted, {} restarted, {} over-long frames, {} bytes outside frames",
            self.device,
            self.revision,
            self.arm_protocol,
            st("imu", &self.streams.imu),
            st("mag", &self.streams.mag),
            st("motor", &self.streams.motor),
            st("battery", &self.streams.battery),
            self.duplicates,
            d.unknown_type,
            d.wrong_length,
            d.implausible,
            d.unexpected,
            d.aborted,
            d.restarted,
            d.overlong,
            d.outside_bytes
        )
    }
}

/// One divergence alarm: `{"kind": "oscillation" | "saturation", "t_s", "detail"}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlarmSummary {
    pub kind: String,
    /// Since the start of the flight [s].
    pub t_s: f64,
    /// In plain words with units, and what the loop did.
    pub detail: String,
}

impl AlarmSummary {
    pub fn from_alarm(a: &crate::flight::Alarm) -> Self {
        Self {
            kind: a.kind().to_string(),
            t_s: a.t,
            detail: a.detail(),
        }
    }

    /// "ALARM: oscillation at t = 47.20 s: pitch oscillation growing …".
    pub fn text(&self) -> String {
        format!(
            "ALARM: {} at t = {:.2} s: {}",
            self.kind, self.t_s, self.detail
        )
    }
}

/// The real-time loop's statistics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopSummary {
    pub ticks: u64,
    /// Lateness of the tick's start against its deadline [µs] (wall clock; 0 under the virtual).
    pub period_error_p50_us: f64,
    pub period_error_p99_us: f64,
    pub period_error_max_us: f64,
    pub overruns: u64,
    /// Heap allocations by the real-time thread after start-up; `None` when not counted.
    pub allocations: Option<u64>,
}

/// Samples the loop handed to the telemetry queue, and those it dropped on a full queue.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TelemetrySummary {
    pub sent: Option<u64>,
    pub dropped: Option<u64>,
}

/// The failsafe that ended the flight.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailsafeSummary {
    pub reason: String,
    /// Since the start of the flight [s].
    pub t_s: f64,
}

/// The serial links' frame counts (zero for the in-process vehicle).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinksSummary {
    pub vtol_frames: Option<u64>,
    pub vtol_errors: Option<u64>,
    pub arm_frames: Option<u64>,
    pub arm_errors: Option<u64>,
}

impl RunSummary {
    /// The summary of a finished run of `trajectory` in `mode`, on `model` (or `serial`).
    pub fn from_report(
        report: &RunReport,
        trajectory: &str,
        mode: FeedForwardMode,
        model: &str,
    ) -> Self {
        let ee = report.tracking.ee.first().copied().unwrap_or_default();
        Self {
            trajectory: trajectory.to_string(),
            feedforward: mode.as_str().to_string(),
            model: model.to_string(),
            duration_s: report.duration,
            ee_error_mean_m: ee.mean(),
            ee_error_std_m: ee.std(),
            com_error_mean_m: report.tracking.com.mean(),
            joint_error_mean_rad: report.tracking.joint.mean(),
            error_source: Some(report.error_source.to_string()),
            loop_stats: LoopSummary {
                ticks: report.ticks,
                period_error_p50_us: report.period_error.quantile(0.5),
                period_error_p99_us: report.period_error.quantile(0.99),
                period_error_max_us: report.period_error.max(),
                overruns: report.overruns,
                allocations: report.allocations,
            },
            telemetry: TelemetrySummary {
                sent: Some(report.telemetry_sent),
                dropped: Some(report.telemetry_dropped),
            },
            failsafe: report.failsafe.map(|f| FailsafeSummary {
                reason: f.reason.as_str().to_string(),
                t_s: f.t,
            }),
            links: LinksSummary {
                vtol_frames: Some(report.vtol_health.frames),
                vtol_errors: Some(report.vtol_health.errors),
                arm_frames: Some(report.arm_health.frames),
                arm_errors: Some(report.arm_health.errors),
            },
            thrust_estimator: super::on_off(report.thrust_estimator).to_string(),
            lag_compensation: report.lag_compensation.to_string(),
            link: report.link.as_ref().map(LinkSummary::from_counts),
            alarms: report.alarms.iter().map(AlarmSummary::from_alarm).collect(),
        }
    }

    /// The same summary, recomputed from a record's rows (in the loop's order, so the numbers
    /// agree exactly) and its summary line (absent when the recording process ended abruptly:
    /// those fields are then `None`).
    pub fn from_record(record: &Record) -> Self {
        let m = record.metrics();
        let meta = RecordedMeta::from_record(record);
        let count = |k: &str| record.summary(k).and_then(|v| v.parse::<u64>().ok());
        Self {
            trajectory: meta.trajectory.clone().unwrap_or_else(|| "?".into()),
            feedforward: meta.feedforward.clone().unwrap_or_else(|| "?".into()),
            model: meta.model_or_link().to_string(),
            duration_s: m.ticks as f64 * record_period(record),
            ee_error_mean_m: m.ee.mean(),
            ee_error_std_m: m.ee.std(),
            com_error_mean_m: m.com.mean(),
            joint_error_mean_rad: m.joint.mean(),
            // Records from before the key was written measured against truth (the simulator's
            // or the HIL's): no serial flight without truth was recorded before it.
            error_source: record
                .summary("error_source")
                .map(|s| s.to_string())
                .or_else(|| record.summary("ticks").map(|_| "truth".to_string())),
            loop_stats: LoopSummary {
                ticks: m.ticks,
                period_error_p50_us: m.period_error.quantile(0.5),
                period_error_p99_us: m.period_error.quantile(0.99),
                period_error_max_us: m.period_error.max(),
                overruns: m.overruns,
                allocations: count("allocations"),
            },
            telemetry: TelemetrySummary {
                sent: count("telemetry_sent"),
                dropped: count("telemetry_dropped"),
            },
            failsafe: m.failsafe.as_ref().map(|(r, t)| FailsafeSummary {
                reason: r.clone(),
                t_s: *t,
            }),
            links: LinksSummary {
                vtol_frames: count("vtol_frames"),
                vtol_errors: count("vtol_errors"),
                arm_frames: count("arm_frames"),
                arm_errors: count("arm_errors"),
            },
            alarms: record
                .alarms()
                .into_iter()
                .map(|(kind, t_s, detail)| AlarmSummary { kind, t_s, detail })
                .collect(),
            thrust_estimator: meta.thrust_estimator_or_before().to_string(),
            lag_compensation: meta.lag_compensation_or_before().to_string(),
            link: record
                .summary("link")
                .and_then(LinkSummary::from_record_value),
        }
    }

    /// One line of JSON: `{"trajectory": "c", …}`, numbers in their shortest round-trip form,
    /// non-finite numbers as `null`.
    pub fn to_json(&self) -> String {
        to_json_line(self)
    }

    /// The tracking line of the text report: "end-effector error: mean … mm, …".
    pub fn tracking_line(&self) -> String {
        format!(
            "end-effector error: mean {:.2} mm, std {:.2} mm; P0 error {:.2} mm; joint error {:.3} deg",
            self.ee_error_mean_m * 1e3,
            self.ee_error_std_m * 1e3,
            self.com_error_mean_m * 1e3,
            self.joint_error_mean_rad.to_degrees()
        ) + if self.error_source.as_deref() == Some("estimate") {
            " (against the station's own estimate: no ground truth)"
        } else {
            ""
        }
    }
}

/// The period of a record's ticks [s], from its first two rows (500 Hz when it has fewer).
pub fn record_period(record: &Record) -> f64 {
    match record.values("t") {
        Some([a, b, ..]) => b - a,
        _ => 0.002,
    }
}

/// Serialises `value` on one line in the station's JSON style: `", "` between members,
/// `": "` after keys, numbers in Rust's shortest round-trip form (`{:?}`), non-finite
/// numbers as `null`. Strings are escaped, so any name stays valid JSON.
pub fn to_json_line<T: Serialize>(value: &T) -> String {
    let mut out = Vec::with_capacity(512);
    let mut ser = serde_json::Serializer::with_formatter(&mut out, Spaced);
    match value.serialize(&mut ser) {
        Ok(()) => String::from_utf8(out).unwrap_or_default(),
        // Our summaries have string keys and plain values: serialising them cannot fail.
        Err(e) => format!("{{\"error\": \"{e}\"}}"),
    }
}

/// `", "` before every member but the first.
fn separator<W: ?Sized + std::io::Write>(writer: &mut W, first: bool) -> std::io::Result<()> {
    if first {
        Ok(())
    } else {
        writer.write_all(b", ")
    }
}

/// serde_json's compact form with a space after each `:` and `,`, and f64 in Rust's `{:?}`.
struct Spaced;

impl serde_json::ser::Formatter for Spaced {
    fn begin_object_key<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        separator(writer, first)
    }

    fn begin_object_value<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
    ) -> std::io::Result<()> {
        writer.write_all(b": ")
    }

    fn begin_array_value<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
        first: bool,
    ) -> std::io::Result<()> {
        separator(writer, first)
    }

    fn write_f64<W: ?Sized + std::io::Write>(
        &mut self,
        writer: &mut W,
        value: f64,
    ) -> std::io::Result<()> {
        // Only finite values get here: serde_json writes non-finite ones as null.
        write!(writer, "{value:?}")
    }
}

/// The text `inspect` prints for one record: what flew, the metrics, the phases, any failsafe.
pub fn describe(path: &std::path::Path, rec: &Record) -> Vec<String> {
    let m = rec.metrics();
    let meta = RecordedMeta::from_record(rec);
    let q = |v: &Option<String>| v.clone().unwrap_or_else(|| "?".into());
    let duration = m.ticks as f64 * record_period(rec);
    let summary = |k: &str| rec.summary(k).unwrap_or("null").to_string();
    let mut out = Vec::new();
    out.push(format!("{}:", path.display()));
    out.push(format!(
        "  flight of `{}` ({} feed-forward, {} {}{}, seed {}), recorded {} by {}",
        q(&meta.trajectory),
        q(&meta.feedforward),
        q(&meta.link),
        q(&meta.model),
        match meta.state.as_deref() {
            Some("mocap") => ", state from mocap + IMU (UKF)",
            _ => "",
        },
        q(&meta.seed),
        q(&meta.date),
        q(&meta.software)
    ));
    // Older records have no `outcome` key: their end phase and first failsafe row say it.
    let outcome = rec
        .summary("outcome")
        .and_then(outcome_from_key)
        .unwrap_or_else(|| {
            let end = rec.summary("end_phase").unwrap_or("?");
            outcome_text(end, m.failsafe.as_ref().map(|(r, t)| (r.as_str(), *t)))
        });
    out.push(format!(
        "  {:.1} s, {} ticks, {}",
        duration, m.ticks, outcome
    ));
    if m.ee.count() > 0 {
        out.push(format!(
            "  {}",
            RunSummary::from_record(rec).tracking_line()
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
    for a in RunSummary::from_record(rec).alarms {
        out.push(format!("  {}", a.text()));
    }
    for e in rec.events() {
        out.push(match e.kind.as_str() {
            "feedforward" => format!(
                "  event at t = {:.3} s (tick {}): feed-forward switched to {}",
                e.t, e.tick, e.detail
            ),
            "command" => format!(
                "  event at t = {:.3} s (tick {}): operator command {}",
                e.t, e.tick, e.detail
            ),
            "target" => format!(
                "  event at t = {:.3} s (tick {}): transfer to target {}",
                e.t, e.tick, e.detail
            ),
            _ => format!(
                "  event at t = {:.3} s (tick {}): gains changed to {}",
                e.t, e.tick, e.detail
            ),
        });
    }
    out.push(format!("  replay: pam-station replay {}", path.display()));
    if let Some((r, t)) = &m.failsafe {
        out.push(format!("  FAILSAFE: {r} at t = {t:.3} s"));
    }
    if rec.summary.is_empty() {
        out.push("  (no summary: the recording process ended abruptly; the rows up to then are complete)".to_string());
    }
    out
}

/// How a flight ended, as the operator reads it: "ended in failsafe: kill at t = 23.86 s" when a
/// failsafe fired (whatever phase the loop ended in), otherwise "ended disarmed on the ground"
/// or "ended <end phase>".
///
/// ```
/// use pam_station::station::report::outcome_text;
/// assert_eq!(outcome_text("disarmed", Some(("kill", 23.8612))), "ended in failsafe: kill at t = 23.86 s");
/// assert_eq!(outcome_text("disarmed", None), "ended disarmed on the ground");
/// ```
pub fn outcome_text(end_phase: &str, failsafe: Option<(&str, f64)>) -> String {
    match failsafe {
        Some((reason, t)) => format!("ended in failsafe: {reason} at t = {t:.2} s"),
        None if end_phase == "disarmed" => "ended disarmed on the ground".to_string(),
        None => format!("ended {end_phase}"),
    }
}

/// The `outcome` value of a record's summary line, without spaces (the line is `key=value`
/// pairs): `failsafe:kill@23.860` or the end phase (`disarmed`, …).
///
/// ```
/// use pam_station::station::report::{outcome_from_key, outcome_key};
/// let k = outcome_key("disarmed", Some(("tilt", 64.93)));
/// assert_eq!(k, "failsafe:tilt@64.930");
/// assert_eq!(outcome_from_key(&k).unwrap(), "ended in failsafe: tilt at t = 64.93 s");
/// ```
pub fn outcome_key(end_phase: &str, failsafe: Option<(&str, f64)>) -> String {
    match failsafe {
        Some((reason, t)) => format!("failsafe:{reason}@{t:.3}"),
        None => end_phase.to_string(),
    }
}

/// The `alarms` value of a record's summary line, without spaces: `none`, or each alarm's
/// kind and time, `oscillation@47.200,saturation@50.130`.
///
/// ```
/// use pam_station::station::report::alarms_key;
/// assert_eq!(alarms_key(&[]), "none");
/// ```
pub fn alarms_key(alarms: &[crate::flight::Alarm]) -> String {
    if alarms.is_empty() {
        return "none".to_string();
    }
    let parts: Vec<String> = alarms
        .iter()
        .map(|a| format!("{}@{:.3}", a.kind(), a.t))
        .collect();
    parts.join(",")
}

/// [`outcome_text`] from an [`outcome_key`] value; `None` when it does not parse.
pub fn outcome_from_key(key: &str) -> Option<String> {
    match key.strip_prefix("failsafe:") {
        Some(rest) => {
            let (reason, t) = rest.split_once('@')?;
            Some(outcome_text("", Some((reason, t.parse().ok()?))))
        }
        None if key.is_empty() => None,
        None => Some(outcome_text(key, None)),
    }
}

/// One record's row of a comparison: what it flew and how well.
#[derive(Debug, Clone, PartialEq)]
pub struct ComparisonRow {
    /// The record's file name.
    pub name: String,
    pub trajectory: String,
    pub feedforward: String,
    /// End-effector error over the steady oscillation [m].
    pub ee_mean_m: f64,
    pub ee_std_m: f64,
    /// P0 error [m].
    pub com_mean_m: f64,
    /// How the flight ended, in words.
    pub outcome: String,
}

/// A record's comparison row.
pub fn comparison_row(name: &str, record: &Record) -> ComparisonRow {
    let summary = RunSummary::from_record(record);
    let outcome = record
        .summary("outcome")
        .and_then(outcome_from_key)
        .unwrap_or_else(|| {
            outcome_text(
                record.summary("end_phase").unwrap_or("?"),
                summary
                    .failsafe
                    .as_ref()
                    .map(|f| (f.reason.as_str(), f.t_s)),
            )
        });
    ComparisonRow {
        name: name.to_string(),
        trajectory: summary.trajectory,
        feedforward: summary.feedforward,
        ee_mean_m: summary.ee_error_mean_m,
        ee_std_m: summary.ee_error_std_m,
        com_mean_m: summary.com_error_mean_m,
        outcome,
    }
}

/// The rows sorted for a comparison: by trajectory, then by mode (minimal, static, dynamic),
/// then by name; every record keeps its own row (three flights of (c) are three rows).
pub fn sorted_rows(rows: &[ComparisonRow]) -> Vec<&ComparisonRow> {
    let rank = |m: &str| match m {
        "minimal" => 0,
        "static" => 1,
        "dynamic" => 2,
        _ => 3,
    };
    let mut v: Vec<&ComparisonRow> = rows.iter().collect();
    v.sort_by(|a, b| {
        (a.trajectory.as_str(), rank(&a.feedforward), a.name.as_str()).cmp(&(
            b.trajectory.as_str(),
            rank(&b.feedforward),
            b.name.as_str(),
        ))
    });
    v
}

/// A comparison of records, Table II's quantities: one row per record, grouped by trajectory
/// and feed-forward mode, with the end-effector error's mean (std) and the P0 error in mm.
pub fn comparison(rows: &[ComparisonRow]) -> Vec<String> {
    let mut out = vec![
        "end-effector tracking error [mm], mean (std), one row per record:".to_string(),
        format!(
            "{:<12}{:<10}{:>16}{:>12}  {:<40}  record",
            "trajectory", "mode", "EE [mm]", "P0 [mm]", "outcome"
        ),
    ];
    let mut last: Option<(&str, &str)> = None;
    for r in sorted_rows(rows) {
        let group = (r.trajectory.as_str(), r.feedforward.as_str());
        let (t, m) = if last == Some(group) { ("", "") } else { group };
        last = Some(group);
        let ee = format!("{:.1} ({:.1})", r.ee_mean_m * 1e3, r.ee_std_m * 1e3);
        out.push(format!(
            "{t:<12}{m:<10}{ee:>16}{:>12.1}  {:<40}  {}",
            r.com_mean_m * 1e3,
            r.outcome,
            r.name
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Row<'a> {
        name: &'a str,
        x: f64,
        n: u64,
        none: Option<u64>,
        list: Vec<f64>,
    }

    #[test]
    fn json_lines_are_spaced_round_trip_and_escape_names() {
        let s = to_json_line(&Row {
            name: "a \"quoted\" name",
            x: 0.1 + 0.2,
            n: 7,
            none: None,
            list: vec![1.0, f64::NAN, 1e-7],
        });
        assert_eq!(
            s,
            r#"{"name": "a \"quoted\" name", "x": 0.30000000000000004, "n": 7, "none": null, "list": [1.0, null, 1e-7]}"#
        );
    }

    /// Three flights of (c) in one mode are three rows, grouped; modes in Table II's order.
    #[test]
    fn the_comparison_keeps_every_record() {
        let row = |name: &str, t: &str, m: &str, ee: f64| ComparisonRow {
            name: name.into(),
            trajectory: t.into(),
            feedforward: m.into(),
            ee_mean_m: ee,
            ee_std_m: 0.001,
            com_mean_m: 0.002,
            outcome: "ended disarmed on the ground".into(),
        };
        let rows = vec![
            row("c3.rec", "c", "dynamic", 0.013),
            row("c1.rec", "c", "dynamic", 0.011),
            row("a.rec", "a", "static", 0.020),
            row("c2.rec", "c", "minimal", 0.040),
            row("c4.rec", "c", "dynamic", 0.012),
        ];
        let lines = comparison(&rows);
        assert_eq!(lines.len(), 2 + rows.len(), "{lines:#?}");
        let order: Vec<&str> = lines[2..]
            .iter()
            .map(|l| l.rsplit(' ').next().unwrap())
            .collect();
        assert_eq!(order, ["a.rec", "c2.rec", "c1.rec", "c3.rec", "c4.rec"]);
        for ee in ["11.0", "12.0", "13.0"] {
            assert!(lines.iter().any(|l| l.contains(ee)), "{ee}: {lines:#?}");
        }
        // A group's name is written once.
        assert!(lines[5].starts_with(' ') && lines[4].starts_with('c'));
    }
}
