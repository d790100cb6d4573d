//! The flight record: write and read.

use crate::flight::stats::{Histogram, Running};
use crate::flight::Sample;
use crate::vehicle::Vehicle;
use std::io::{BufWriter, Write};

/// Writes a record as the samples arrive.
pub struct RecordWriter {
    out: BufWriter<std::fs::File>,
    line: String,
    n: usize,
    r: usize,
    arms: usize,
    rows: u64,
}

/// Today's date and time in UTC, ISO 8601, from the system clock.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn num(out: &mut String, v: f64) {
    use std::fmt::Write;
    let _ = write!(out, "{v:?}");
}

impl RecordWriter {
    /// Creates the record with its metadata: `(key, value)` pairs, multi-line values allowed.
    pub fn create(
        path: &std::path::Path,
        vehicle: &Vehicle,
        metadata: &[(&str, &str)],
    ) -> std::io::Result<Self> {
        let f = std::fs::File::create(path)?;
        let mut out = BufWriter::new(f);
        writeln!(out, "# pam-station flight record, format 1")?;
        writeln!(out, "# software: {}", super::SOFTWARE)?;
        writeln!(out, "# date: {}", utc_now())?;
        for (k, v) in metadata {
            for line in v.lines() {
                writeln!(out, "# {k}: {line}")?;
            }
        }
        let n = vehicle.link_count();
        let r = vehicle.rotors.count();
        let arms = vehicle.arms.len().min(4);
        let mut h = String::from(
            "tick,t,phase,plan_t,x0_d,z0_d,x0,z0,theta0_d,theta0,roll,u_t_d,u_r_d,u_t,u_rx,u_ry,u_rz",
        );
        for (i, j) in vehicle.link_indices() {
            let l = Vehicle::link_label(i, j);
            for c in ["q_d", "theta_d", "theta", "tau_d", "motor_cmd"] {
                h.push_str(&format!(",{c}_{l}"));
            }
        }
        for k in 1..=r {
            h.push_str(&format!(",f_{k},w_{k}"));
        }
        h.push_str(",kept_thrust,kept_roll,kept_pitch,kept_yaw,failsafe,failsafe_t,period_error_us,compute_us,tracked");
        for a in 1..=arms {
            h.push_str(&format!(",ee_error_{a}"));
        }
        h.push_str(",com_error,joint_error,overruns,vtol_age,arm_age,vtol_errors,arm_errors,state_age,state_degraded");
        for a in 1..=arms {
            h.push_str(&format!(",ee_x_d_{a},ee_z_d_{a},ee_x_{a},ee_z_{a}"));
        }
        h.push_str(",true_x0,true_z0,true_theta0");
        for (i, j) in vehicle.link_indices() {
            h.push_str(&format!(",true_theta_{}", Vehicle::link_label(i, j)));
        }
        for a in 1..=arms {
            h.push_str(&format!(",true_ee_x_{a},true_ee_z_{a}"));
        }
        writeln!(out, "{h}")?;
        Ok(Self {
            out,
            line: String::with_capacity(4096),
            n,
            r,
            arms,
            rows: 0,
        })
    }

    /// Appends one tick.
    pub fn row(&mut self, s: &Sample) -> std::io::Result<()> {
        let l = &mut self.line;
        l.clear();
        use std::fmt::Write as _;
        let _ = write!(l, "{},", s.tick);
        num(l, s.t);
        let _ = write!(l, ",{},", s.phase.as_str());
        for v in [
            s.plan_t, s.p0_d[0], s.p0_d[2], s.p0[0], s.p0[2], s.theta0_d, s.theta0, s.roll,
            s.u_t_d, s.u_r_d, s.u_t, s.u_r[0], s.u_r[1], s.u_r[2],
        ] {
            num(l, v);
            l.push(',');
        }
        for k in 0..self.n {
            for v in [
                s.q_d[k],
                s.theta_d[k],
                s.theta[k],
                s.tau_d[k],
                s.motor_cmd[k],
            ] {
                num(l, v);
                l.push(',');
            }
        }
        for k in 0..self.r {
            num(l, s.thrust[k]);
            l.push(',');
            num(l, s.rotor_speed[k]);
            l.push(',');
        }
        for v in s.saturation.kept {
            num(l, v);
            l.push(',');
        }
        match s.failsafe {
            Some(f) => {
                let _ = write!(l, "{},", f.reason.as_str());
                num(l, f.t);
            }
            None => l.push(','),
        }
        l.push(',');
        num(l, s.period_error_us);
        l.push(',');
        num(l, s.compute_us);
        let _ = write!(l, ",{}", s.tracked as u8);
        for a in 0..self.arms {
            l.push(',');
            num(l, s.ee_error[a]);
        }
        l.push(',');
        num(l, s.com_error);
        l.push(',');
        num(l, s.joint_error);
        let _ = write!(l, ",{},", s.overruns);
        num(l, s.vtol_age);
        l.push(',');
        num(l, s.arm_age);
        let _ = write!(l, ",{},{},", s.vtol_errors, s.arm_errors);
        num(l, s.state_age);
        let _ = write!(l, ",{}", s.state_degraded as u8);
        for a in 0..self.arms {
            for v in [s.ee_d[a][0], s.ee_d[a][1], s.ee[a][0], s.ee[a][1]] {
                l.push(',');
                num(l, v);
            }
        }
        for v in [s.true_p0[0], s.true_p0[2], s.true_theta0] {
            l.push(',');
            num(l, v);
        }
        for k in 0..self.n {
            l.push(',');
            num(l, s.true_theta[k]);
        }
        for a in 0..self.arms {
            for v in s.true_ee[a] {
                l.push(',');
                num(l, v);
            }
        }
        l.push('\n');
        self.out.write_all(l.as_bytes())?;
        self.rows += 1;
        // Flush every 25 ticks (50 ms at 500 Hz): a killed process loses at most that.
        if self.rows.is_multiple_of(25) {
            self.out.flush()?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().sync_data()
    }

    /// Appends the summary line (what only the loop knows) and syncs the file.
    pub fn finish(mut self, summary: &[(&str, String)]) -> std::io::Result<()> {
        let parts: Vec<String> = summary.iter().map(|(k, v)| format!("{k}={v}")).collect();
        writeln!(self.out, "# summary: {}", parts.join(" "))?;
        self.flush()
    }
}

/// A record read back.
#[derive(Debug, Clone, Default)]
pub struct Record {
    pub metadata: Vec<(String, String)>,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<String>>,
    pub summary: Vec<(String, String)>,
}

/// Why a record cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("line {line}: {reason}")]
pub struct RecordError {
    pub line: usize,
    pub reason: String,
}

/// Parses a record's text.
pub fn read_record(text: &str) -> Result<Record, RecordError> {
    let mut rec = Record::default();
    for (i, line) in text.lines().enumerate() {
        if let Some(meta) = line.strip_prefix("# ") {
            if let Some(s) = meta.strip_prefix("summary: ") {
                rec.summary = s
                    .split_whitespace()
                    .filter_map(|kv| kv.split_once('='))
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect();
            } else if let Some((k, v)) = meta.split_once(": ") {
                rec.metadata.push((k.to_string(), v.to_string()));
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        let fields: Vec<String> = line.split(',').map(String::from).collect();
        if rec.columns.is_empty() {
            rec.columns = fields;
        } else if fields.len() != rec.columns.len() {
            // A killed process may leave a half-written last line: stop there.
            if i + 1 == text.lines().count() {
                break;
            }
            return Err(RecordError {
                line: i + 1,
                reason: format!(
                    "{} fields, the header has {}",
                    fields.len(),
                    rec.columns.len()
                ),
            });
        } else {
            rec.rows.push(fields);
        }
    }
    if rec.columns.is_empty() {
        return Err(RecordError {
            line: 1,
            reason: "no header: not a pam-station record".into(),
        });
    }
    Ok(rec)
}

/// The metrics of `fly --json`, recomputed from a record.
#[derive(Debug, Clone, Default)]
pub struct RecordMetrics {
    pub ee: Running,
    pub com: Running,
    pub joint: Running,
    pub period_error: Histogram,
    pub ticks: u64,
    pub overruns: u64,
    pub failsafe: Option<(String, f64)>,
    pub phases: Vec<(f64, String)>,
}

impl Record {
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
    pub fn summary(&self, key: &str) -> Option<&str> {
        self.summary
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
    fn col(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// Recomputes the metrics in the same order as the loop, so they agree exactly.
    pub fn metrics(&self) -> RecordMetrics {
        let mut m = RecordMetrics {
            period_error: Histogram::new(),
            ..Default::default()
        };
        let get = |row: &Vec<String>, c: Option<usize>| -> f64 {
            c.and_then(|c| row.get(c))
                .and_then(|v| v.parse().ok())
                .unwrap_or(f64::NAN)
        };
        let (c_tr, c_ee, c_com, c_joint) = (
            self.col("tracked"),
            self.col("ee_error_1"),
            self.col("com_error"),
            self.col("joint_error"),
        );
        let (c_pe, c_ph, c_t, c_fs, c_fst) = (
            self.col("period_error_us"),
            self.col("phase"),
            self.col("t"),
            self.col("failsafe"),
            self.col("failsafe_t"),
        );
        let mut last_phase = String::new();
        for (k, row) in self.rows.iter().enumerate() {
            m.ticks += 1;
            if c_tr
                .and_then(|c| row.get(c))
                .map(|v| v == "1")
                .unwrap_or(false)
            {
                m.ee.push(get(row, c_ee));
                m.com.push(get(row, c_com));
                m.joint.push(get(row, c_joint));
            }
            if k > 0 {
                m.period_error.record(get(row, c_pe));
            }
            if let Some(p) = c_ph.and_then(|c| row.get(c)) {
                if *p != last_phase {
                    m.phases.push((get(row, c_t), p.clone()));
                    last_phase = p.clone();
                }
            }
            if m.failsafe.is_none() {
                if let Some(f) = c_fs.and_then(|c| row.get(c)).filter(|f| !f.is_empty()) {
                    m.failsafe = Some((f.clone(), get(row, c_fst)));
                }
            }
        }
        m.overruns = self
            .summary("overruns")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        m
    }

    /// The time series without the metadata, as plain CSV.
    pub fn to_csv(&self) -> String {
        let mut s = self.columns.join(",");
        s.push('\n');
        for r in &self.rows {
            s.push_str(&r.join(","));
            s.push('\n');
        }
        s
    }
}
