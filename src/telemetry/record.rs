//! The flight record: write and read.

use crate::flight::stats::{Histogram, Running};
use crate::flight::Sample;
use crate::vehicle::Vehicle;
use flate2::write::GzEncoder;
use std::io::{BufWriter, Write};

/// Writes a record as the samples arrive: the text, gzip-compressed as it is written (a
/// minute at 500 Hz is about 31 MB of text, 13 MB on disk). Each flush is a deflate
/// sync flush, so that what was flushed decodes even if the station is killed. The summary
/// line is a gzip member of its own, so that listing a folder finds it in the file's tail.
pub struct RecordWriter {
    out: GzEncoder<BufWriter<std::fs::File>>,
    line: String,
    n: usize,
    r: usize,
    arms: usize,
    rows: u64,
    /// Divergence alarms written so far (a sample whose count is higher carries a new one).
    alarms: u32,
    /// The gains and feed-forward mode of the last row: a change is written as an event line.
    last_gains: Option<crate::flight::GainsEcho>,
    last_mode: Option<crate::flatness::FeedForwardMode>,
    /// Operator commands written so far.
    commands: u32,
    /// A goto flight's targets: each transfer's start [s] after the first's, and its words.
    targets: Vec<(f64, String)>,
    /// Targets written so far, and the plan time of the first transfer's first row [s].
    targets_written: usize,
    first_transfer: Option<f64>,
}

/// The key of a record's event lines, written before the row of the tick that changed it:
/// `# event: gains TICK T k_p0_p=[x,y,z] k_p0_d=[…] k_r0_p=[…] k_r0_d=[…] k_p=[…] k_d=[…]` and
/// `# event: feedforward TICK T MODE`, and every operator command (`# event: command TICK T
/// takeoff`, …; `CommandEcho::name`) (`docs/telemetry.md`). With them a flight can be flown
/// again as it was (`pam-station replay RECORD`).
pub const EVENT_KEY: &str = "event";

/// A gain change or feed-forward switch read back from a record.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordEvent {
    /// `gains`, `feedforward`, `command` or `target`.
    pub kind: String,
    /// The tick it took effect at, and its time [s].
    pub tick: u64,
    pub t: f64,
    /// As written: the new values (`k_p0_p=[…] …`), the mode's name, the command, or the
    /// target's number and words.
    pub detail: String,
}

fn write_list(out: &mut String, name: &str, v: &[f64]) {
    use std::fmt::Write;
    let _ = write!(out, " {name}=[");
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let _ = write!(out, "{x:?}");
    }
    out.push(']');
}

/// The key of a record's alarm lines: `# alarm: KIND T DETAIL`, written before the row of the
/// tick that raised it (`docs/telemetry.md`).
pub const ALARM_KEY: &str = "alarm";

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

/// The record's header for `vehicle`: every column's name, in order (`docs/telemetry.md`).
pub fn header(vehicle: &Vehicle) -> String {
    let r = vehicle.rotors.count();
    let arms = vehicle.arms.len().min(crate::vehicle::MAX_ARMS);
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
    // Last, so that readers of older records (which end before them) find every other
    // column where it was.
    h.push_str(",thrust_mass_kg,thrust_mass_std_kg,thrust_correction");
    h
}

impl RecordWriter {
    /// Creates the record with its metadata: `(key, value)` pairs, multi-line values allowed.
    pub fn create(
        path: &std::path::Path,
        vehicle: &Vehicle,
        metadata: &[(&str, &str)],
    ) -> std::io::Result<Self> {
        let f = std::fs::File::create(path)?;
        let mut out = GzEncoder::new(BufWriter::new(f), RECORD_COMPRESSION);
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
        let arms = vehicle.arms.len().min(crate::vehicle::MAX_ARMS);
        let h = header(vehicle);
        writeln!(out, "{h}")?;
        Ok(Self {
            out,
            line: String::with_capacity(4096),
            n,
            r,
            arms,
            rows: 0,
            alarms: 0,
            last_gains: None,
            last_mode: None,
            commands: 0,
            targets: Vec::new(),
            targets_written: 0,
            first_transfer: None,
        })
    }

    /// A goto flight's targets, each `(start, words)`: the transfer's start [s] of plan time
    /// after the first transfer's, and what it flies to. Each is written as a `target` event
    /// before the row its transfer starts at.
    pub fn with_targets(mut self, targets: Vec<(f64, String)>) -> Self {
        self.targets = targets;
        self
    }

    /// The `target` events due at `s`: its transfer has begun.
    fn target_events(&mut self, s: &Sample) -> std::io::Result<()> {
        use crate::flatness::SegmentKind;
        use crate::flight::Phase;
        if self.targets_written == self.targets.len()
            || s.phase != Phase::Plan(SegmentKind::Transfer)
            || !s.plan_t.is_finite()
        {
            return Ok(());
        }
        let first = *self.first_transfer.get_or_insert(s.plan_t);
        while let Some((start, words)) = self.targets.get(self.targets_written) {
            // Half a microsecond of slack: the plan's clock adds up its ticks.
            if s.plan_t < first + start - 5e-7 {
                break;
            }
            self.targets_written += 1;
            writeln!(
                self.out,
                "# {EVENT_KEY}: target {} {:?} {}. {words}",
                s.tick, s.t, self.targets_written
            )?;
        }
        Ok(())
    }

    /// Appends one tick, after its alarm line if it raised one.
    pub fn row(&mut self, s: &Sample) -> std::io::Result<()> {
        if s.alarms > self.alarms {
            self.alarms = s.alarms;
            if let Some(a) = s.alarm {
                writeln!(
                    self.out,
                    "# {ALARM_KEY}: {} {:?} {}",
                    a.kind(),
                    a.t,
                    a.detail()
                )?;
            }
        }
        // A gain change or a feed-forward switch takes effect at this tick: its event line
        // goes before the row (the first row sets what the flight started with).
        if self.last_gains.is_some_and(|g| g != s.gains) {
            let l = &mut self.line;
            l.clear();
            let g = &s.gains;
            for (name, v) in [
                ("k_p0_p", &g.vtol.k_p0_p),
                ("k_p0_d", &g.vtol.k_p0_d),
                ("k_r0_p", &g.vtol.k_r0_p),
                ("k_r0_d", &g.vtol.k_r0_d),
            ] {
                write_list(l, name, v);
            }
            write_list(l, "k_p", &g.k_p[..self.n]);
            write_list(l, "k_d", &g.k_d[..self.n]);
            writeln!(self.out, "# {EVENT_KEY}: gains {} {:?}{l}", s.tick, s.t)?;
        }
        self.target_events(s)?;
        if self.last_mode.is_some_and(|m| m != s.mode) {
            writeln!(
                self.out,
                "# {EVENT_KEY}: feedforward {} {:?} {}",
                s.tick,
                s.t,
                s.mode.as_str()
            )?;
        }
        if s.commands != self.commands {
            self.commands = s.commands;
            if let Some(c) = s.command {
                writeln!(
                    self.out,
                    "# {EVENT_KEY}: command {} {:?} {}",
                    s.tick,
                    s.t,
                    c.name()
                )?;
            }
        }
        self.last_gains = Some(s.gains);
        self.last_mode = Some(s.mode);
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
        for v in [s.thrust_mass, s.thrust_mass_std, s.thrust_correction] {
            l.push(',');
            num(l, v);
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

    /// Writes out everything so far (a deflate sync flush) and syncs the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().get_ref().sync_data()
    }

    /// Ends the rows' gzip member, appends the summary line (what only the loop knows) as a
    /// member of its own, and syncs the file.
    pub fn finish(self, summary: &[(&str, String)]) -> std::io::Result<()> {
        let parts: Vec<String> = summary.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let file = self.out.finish()?;
        let mut tail = GzEncoder::new(file, RECORD_COMPRESSION);
        writeln!(tail, "# summary: {}", parts.join(" "))?;
        let mut file = tail.finish()?;
        file.flush()?;
        file.get_ref().sync_data()
    }
}

/// Level 1 of 9: a flight of (c) on the realistic model, 29.9 MB of text, is 13.0 MB (2.3 times
/// smaller); level 6 gives 2.6 times at about 3.4 times the CPU (GNU gzip -1 against -6 on the
/// same text: 0.69 s against 2.37 s), on the telemetry thread.
const RECORD_COMPRESSION: flate2::Compression = flate2::Compression::fast();

/// The first bytes of a gzip member (RFC 1952): a record that starts with them is compressed.
pub const GZIP_MAGIC: [u8; 3] = [0x1f, 0x8b, 0x08];

/// A reader that ends where a gzip stream was cut short (the station killed while writing): the
/// lines before the cut stand, as in a cut plain-text record.
struct EndsAtCut<R>(R);

impl<R: std::io::Read> std::io::Read for EndsAtCut<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self.0.read(buf) {
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Ok(0),
            r => r,
        }
    }
}

/// Opens a record's text for reading: a gzip-compressed record (this version's) through its
/// decoder, a plain-text one (earlier versions') as it is.
pub fn open_text(path: &std::path::Path) -> std::io::Result<Box<dyn std::io::BufRead>> {
    use std::io::BufRead;
    let mut f = std::io::BufReader::with_capacity(1 << 16, std::fs::File::open(path)?);
    let compressed = f.fill_buf()?.starts_with(&GZIP_MAGIC);
    Ok(if compressed {
        let gz = flate2::bufread::MultiGzDecoder::new(f);
        Box::new(std::io::BufReader::with_capacity(1 << 16, EndsAtCut(gz)))
    } else {
        Box::new(f)
    })
}

/// A record file's whole text, compressed or not (for tools and tests; readers of a flight
/// use [`read_record_file`], which never holds the text whole).
pub fn read_text(path: &std::path::Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut text = String::new();
    open_text(path)?.read_to_string(&mut text)?;
    Ok(text)
}

/// The summary line's text (after `# summary: `) from a record file's `tail` bytes: the last
/// line of plain text, or the last gzip member of a compressed record.
pub fn summary_in_tail(tail: &[u8]) -> Option<String> {
    use std::io::Read;
    let find = |text: &str| {
        text.lines()
            .rev()
            .find_map(|l| l.strip_prefix("# summary: "))
            .map(String::from)
    };
    if let Some(s) = find(&String::from_utf8_lossy(tail)) {
        return Some(s);
    }
    // The summary's member is the last one: try each gzip header from the end.
    let starts = (0..tail.len().saturating_sub(GZIP_MAGIC.len()))
        .rev()
        .filter(|&i| tail[i..].starts_with(&GZIP_MAGIC));
    for i in starts {
        let mut text = String::new();
        let mut gz = flate2::read::GzDecoder::new(&tail[i..]);
        if gz.read_to_string(&mut text).is_ok() {
            if let Some(s) = find(&text) {
                return Some(s);
            }
        }
    }
    None
}

/// The record's text columns; every other column is a number (an empty field reads as NaN).
pub const TEXT_COLUMNS: [&str; 2] = ["phase", "failsafe"];

/// One column of a record read back.
#[derive(Debug, Clone)]
pub enum Series {
    Num(Vec<f64>),
    /// Text, as indices into `labels` (a phase or failsafe name repeats on every tick).
    Text {
        codes: Vec<u32>,
        labels: Vec<String>,
    },
}

/// Writes `out` through `OUT.partial`, renamed onto `out` once complete: a failure leaves
/// whatever was at `out` as it was, and no partial file behind.
pub fn write_replacing(
    out: &std::path::Path,
    body: impl FnOnce(&mut BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut partial = out.as_os_str().to_owned();
    partial.push(".partial");
    let partial = std::path::PathBuf::from(partial);
    let done = (|| {
        let mut w = BufWriter::new(std::fs::File::create(&partial)?);
        body(&mut w)?;
        w.flush()?;
        w.get_ref().sync_all()?;
        drop(w);
        std::fs::rename(&partial, out)
    })();
    if done.is_err() {
        let _ = std::fs::remove_file(&partial);
    }
    done
}

/// A record read back, column by column: 8 bytes per number, so an hour at 500 Hz (1.8 million
/// rows of 65 columns) takes under 1 GB.
#[derive(Debug, Clone, Default)]
pub struct Record {
    pub metadata: Vec<(String, String)>,
    pub columns: Vec<String>,
    pub summary: Vec<(String, String)>,
    series: Vec<Series>,
    len: usize,
    /// The file it was read from (CSV export streams the rows from there, exactly as written).
    source: Option<std::path::PathBuf>,
}

/// Why a record cannot be read: on which line (0: the file itself), and why.
#[derive(Debug, thiserror::Error)]
pub struct RecordError {
    pub line: usize,
    pub reason: String,
}

impl std::fmt::Display for RecordError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            0 => f.write_str(&self.reason),
            n => write!(f, "line {n}: {}", self.reason),
        }
    }
}

/// Parses a record's text.
pub fn read_record(text: &str) -> Result<Record, RecordError> {
    read_lines(text.as_bytes())
}

/// Reads a record file line by line (the file is never held whole in memory).
pub fn read_record_file(path: &std::path::Path) -> Result<Record, RecordError> {
    let f = open_text(path).map_err(|e| RecordError {
        line: 0,
        reason: format!("cannot read: {e}"),
    })?;
    let mut rec = read_lines(f)?;
    rec.source = Some(path.to_path_buf());
    Ok(rec)
}

/// The first line of every record: the format, checked before anything else is read.
pub const FORMAT_LINE: &str = "# pam-station flight record, format 1";

/// The longest line a record may have [bytes]: a row of 64 links and 16 rotors is under 8 kB,
/// and metadata lines (a whole vehicle file is one line per file line) are shorter still.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// Reads one line of at most [`MAX_LINE_BYTES`] into `buf` (without its `\n`); `Ok(false)` at
/// the end of the input.
fn read_bounded_line(
    input: &mut impl std::io::BufRead,
    buf: &mut Vec<u8>,
    line: usize,
) -> Result<bool, RecordError> {
    use std::io::{BufRead, Read};
    buf.clear();
    let limit = MAX_LINE_BYTES as u64 + 1;
    let n = input
        .by_ref()
        .take(limit)
        .read_until(b'\n', buf)
        .map_err(|e| RecordError {
            line,
            reason: format!("cannot read: {e}"),
        })?;
    if n == 0 {
        return Ok(false);
    }
    if buf.last() == Some(&b'\n') {
        buf.pop();
        if buf.last() == Some(&b'\r') {
            buf.pop();
        }
    } else if n as u64 == limit {
        return Err(RecordError {
            line,
            reason: format!("longer than {MAX_LINE_BYTES} bytes: not a pam-station record"),
        });
    }
    Ok(true)
}

fn read_lines(mut input: impl std::io::BufRead) -> Result<Record, RecordError> {
    let mut rec = Record::default();
    // A bad row is an error only if another line follows it: a killed process may leave a
    // half-written last line, and the rows before it stand.
    let mut pending: Option<RecordError> = None;
    let mut nums: Vec<f64> = Vec::new();
    // The time column, which every row must have finite.
    let mut t_col = None;
    // Each text column's labels by name, so that a row's lookup does not grow with them.
    let mut codes_of: Vec<std::collections::HashMap<String, u32>> = Vec::new();
    let mut buf = Vec::new();
    let mut i = 0;
    loop {
        let more = read_bounded_line(&mut input, &mut buf, i + 1)?;
        if !more {
            break;
        }
        let line = std::str::from_utf8(&buf).map_err(|_| RecordError {
            line: i + 1,
            reason: "not UTF-8 text: not a pam-station record".into(),
        })?;
        i += 1;
        if i == 1 {
            if line != FORMAT_LINE {
                let shown: String = line.chars().take(60).collect();
                return Err(RecordError {
                    line: 1,
                    reason: format!(
                        "not a pam-station record: the first line must be `{FORMAT_LINE}` (got `{shown}`)"
                    ),
                });
            }
            continue;
        }
        let i = i - 1;
        if let Some(e) = pending.take() {
            return Err(e);
        }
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
        if rec.columns.is_empty() {
            rec.columns = line.split(',').map(String::from).collect();
            t_col = rec.columns.iter().position(|c| c == "t");
            rec.series = rec
                .columns
                .iter()
                .map(|c| {
                    if TEXT_COLUMNS.contains(&c.as_str()) {
                        Series::Text {
                            codes: Vec::new(),
                            labels: Vec::new(),
                        }
                    } else {
                        Series::Num(Vec::new())
                    }
                })
                .collect();
            codes_of = rec
                .series
                .iter()
                .filter(|s| matches!(s, Series::Text { .. }))
                .map(|_| std::collections::HashMap::new())
                .collect();
            continue;
        }
        let fields = line.split(',').count();
        if fields != rec.columns.len() {
            pending = Some(RecordError {
                line: i + 1,
                reason: format!("{fields} fields, the header has {}", rec.columns.len()),
            });
            continue;
        }
        // Parse the whole row before storing any of it.
        nums.clear();
        let mut bad = None;
        for (c, f) in line.split(',').enumerate() {
            if let Series::Num(_) = rec.series[c] {
                let v = if f.is_empty() && Some(c) != t_col {
                    f64::NAN
                } else {
                    match f.parse::<f64>() {
                        Ok(v) if Some(c) == t_col && !v.is_finite() => {
                            bad = Some(RecordError {
                                line: i + 1,
                                reason: format!("column `t`: `{f}` is not a finite time"),
                            });
                            break;
                        }
                        Ok(v) => v,
                        Err(_) => {
                            bad = Some(RecordError {
                                line: i + 1,
                                reason: format!(
                                    "column `{}`: `{f}` is not a number",
                                    rec.columns[c]
                                ),
                            });
                            break;
                        }
                    }
                };
                nums.push(v);
            }
        }
        if let Some(e) = bad {
            pending = Some(e);
            continue;
        }
        let (mut k, mut t) = (0, 0);
        for (series, f) in rec.series.iter_mut().zip(line.split(',')) {
            match series {
                Series::Num(v) => {
                    v.push(nums[k]);
                    k += 1;
                }
                Series::Text { codes, labels } => {
                    let map = &mut codes_of[t];
                    let code = match map.get(f) {
                        Some(c) => *c,
                        None => {
                            let c = u32::try_from(labels.len()).unwrap_or(u32::MAX);
                            labels.push(f.to_string());
                            map.insert(f.to_string(), c);
                            c
                        }
                    };
                    codes.push(code);
                    t += 1;
                }
            }
        }
        rec.len += 1;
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
    /// The record's divergence alarms, in order: (kind, t [s], detail).
    pub fn alarms(&self) -> Vec<(String, f64, String)> {
        self.metadata
            .iter()
            .filter(|(k, _)| k == ALARM_KEY)
            .filter_map(|(_, v)| {
                let mut parts = v.splitn(3, ' ');
                let kind = parts.next()?.to_string();
                let t = parts.next()?.parse().ok()?;
                Some((kind, t, parts.next().unwrap_or("").to_string()))
            })
            .collect()
    }

    /// The record's gain changes and feed-forward switches, in order.
    pub fn events(&self) -> Vec<RecordEvent> {
        self.metadata
            .iter()
            .filter(|(k, _)| k == EVENT_KEY)
            .filter_map(|(_, v)| {
                let mut parts = v.splitn(4, ' ');
                let kind = parts.next()?.to_string();
                let tick = parts.next()?.parse().ok()?;
                let t = parts.next()?.parse().ok()?;
                Some(RecordEvent {
                    kind,
                    tick,
                    t,
                    detail: parts.next().unwrap_or("").trim().to_string(),
                })
            })
            .collect()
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

    /// Rows (ticks) read.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// A numeric column's values, one per row (NaN where the field was empty).
    pub fn values(&self, name: &str) -> Option<&[f64]> {
        match self.series.get(self.col(name)?)? {
            Series::Num(v) => Some(v),
            Series::Text { .. } => None,
        }
    }

    /// A text column's field on row `row`.
    pub fn text(&self, name: &str, row: usize) -> Option<&str> {
        let (codes, labels) = self.text_series(name)?;
        labels.get(*codes.get(row)? as usize).map(String::as_str)
    }

    fn text_series(&self, name: &str) -> Option<(&[u32], &[String])> {
        match self.series.get(self.col(name)?)? {
            Series::Text { codes, labels } => Some((codes, labels)),
            Series::Num(_) => None,
        }
    }

    /// Recomputes the metrics in the same order as the loop, so they agree exactly.
    pub fn metrics(&self) -> RecordMetrics {
        let mut m = RecordMetrics {
            period_error: Histogram::new(),
            ..Default::default()
        };
        let col = |name: &str| self.values(name).unwrap_or(&[]);
        let get = |c: &[f64], k: usize| c.get(k).copied().unwrap_or(f64::NAN);
        let (tracked, ee, com, joint) = (
            col("tracked"),
            col("ee_error_1"),
            col("com_error"),
            col("joint_error"),
        );
        let (pe, t, fst) = (col("period_error_us"), col("t"), col("failsafe_t"));
        let text = |name: &str| self.text_series(name).unwrap_or((&[], &[]));
        fn field<'a>((codes, labels): (&'a [u32], &'a [String]), k: usize) -> Option<&'a str> {
            codes
                .get(k)
                .and_then(|c| labels.get(*c as usize))
                .map(String::as_str)
        }
        let (phase, failsafe) = (text("phase"), text("failsafe"));
        let mut last_phase = "";
        for k in 0..self.len {
            m.ticks += 1;
            if get(tracked, k) == 1.0 {
                m.ee.push(get(ee, k));
                m.com.push(get(com, k));
                m.joint.push(get(joint, k));
            }
            if k > 0 {
                m.period_error.record(get(pe, k));
            }
            if let Some(p) = field(phase, k) {
                if p != last_phase {
                    m.phases.push((get(t, k), p.to_string()));
                    last_phase = p;
                }
            }
            if m.failsafe.is_none() {
                if let Some(f) = field(failsafe, k).filter(|f| !f.is_empty()) {
                    m.failsafe = Some((f.to_string(), get(fst, k)));
                }
            }
        }
        m.overruns = self
            .summary("overruns")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        m
    }

    /// Writes the time series without the metadata, as plain CSV: the header and the rows read,
    /// copied from the record file as written (exact), a line at a time.
    pub fn export_csv(&self, out: &std::path::Path) -> std::io::Result<()> {
        write_replacing(out, |w| self.each_line(|_, line| writeln!(w, "{line}")))
    }

    /// The same CSV with every column's unit in its header (`x0 [m]`, `t [s]`,
    /// [`super::columns::with_unit`]); the rows as written.
    pub fn export_csv_with_units(&self, out: &std::path::Path) -> std::io::Result<()> {
        write_replacing(out, |w| self.write_csv_with_units(w, None))
    }

    /// Writes the header with units and the rows as written to `w`. With `record`, each line
    /// starts with that column: `record` in the header, the record's name in each row (several
    /// records in one file).
    pub fn write_csv_with_units(
        &self,
        w: &mut impl Write,
        record: Option<&str>,
    ) -> std::io::Result<()> {
        self.each_line(|header, line| {
            match (record, header) {
                (Some(_), true) => write!(w, "record,")?,
                (Some(name), false) => write!(w, "{name},")?,
                (None, _) => {}
            }
            if header {
                let names: Vec<String> = line.split(',').map(super::columns::with_unit).collect();
                writeln!(w, "{}", names.join(","))
            } else {
                writeln!(w, "{line}")
            }
        })
    }

    /// Calls `f(is_header, line)` for the header and each row read, from the record file as
    /// written, a line at a time.
    fn each_line(
        &self,
        mut f: impl FnMut(bool, &str) -> std::io::Result<()>,
    ) -> std::io::Result<()> {
        use std::io::BufRead;
        let Some(src) = &self.source else {
            return Err(std::io::Error::other(
                "this record was not read from a file",
            ));
        };
        let input = open_text(src)?;
        let mut rows = 0usize;
        let mut header = false;
        for line in input.lines() {
            let line = line?;
            if line.starts_with("# ") || line.is_empty() {
                continue;
            }
            if header {
                if rows == self.len {
                    break;
                }
                rows += 1;
            }
            f(!header, &line)?;
            header = true;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "# pam-station flight record, format 1\n# trajectory: b\n\
        tick,t,phase,x0,failsafe,failsafe_t,tracked,ee_error_1,period_error_us\n\
        0,0.0,idle,0.5,,,0,NaN,0.0\n\
        1,0.002,task,0.25,,,1,0.001,3.5\n\
        2,0.004,task,1e-7,state-stale,0.004,1,0.003,4.0\n";

    #[test]
    fn columns_read_back_as_numbers_and_labels() {
        let r = read_record(TEXT).unwrap();
        assert_eq!(r.len(), 3);
        assert_eq!(r.meta("trajectory"), Some("b"));
        assert_eq!(r.values("x0").unwrap(), &[0.5, 0.25, 1e-7]);
        assert!(r.values("failsafe_t").unwrap()[0].is_nan(), "empty is NaN");
        assert_eq!(r.text("phase", 1), Some("task"));
        assert_eq!(r.text("failsafe", 2), Some("state-stale"));
        assert!(r.values("phase").is_none() && r.text("x0", 0).is_none());
        let m = r.metrics();
        assert_eq!(m.ticks, 3);
        assert_eq!(m.ee.count(), 2);
        assert!((m.ee.mean() - 0.002).abs() < 1e-15);
        assert_eq!(
            m.phases,
            vec![(0.0, "idle".to_string()), (0.002, "task".to_string())]
        );
        assert_eq!(m.failsafe, Some(("state-stale".to_string(), 0.004)));
    }

    #[test]
    fn a_half_written_last_line_is_dropped_a_bad_middle_line_is_an_error() {
        let cut = &TEXT[..TEXT.len() - 12];
        let r = read_record(cut).unwrap();
        assert_eq!(r.len(), 2, "the rows before the cut stand");
        let bad = TEXT.replace("0.25", "0.2x5");
        let e = read_record(&bad).unwrap_err().to_string();
        assert_eq!(e, "line 5: column `x0`: `0.2x5` is not a number");
        let short = TEXT.replace("1,0.002,task,0.25,,,", "1,0.002,task,0.25,,");
        let e = read_record(&short).unwrap_err().to_string();
        assert_eq!(e, "line 5: 8 fields, the header has 9");
        assert!(read_record("# only metadata\n").is_err());
    }

    #[test]
    fn csv_export_copies_the_rows_read_exactly() {
        let dir = std::env::temp_dir().join(format!("pam-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let src = dir.join("cut.rec");
        std::fs::write(&src, &TEXT[..TEXT.len() - 12]).unwrap();
        let r = read_record_file(&src).unwrap();
        let out = dir.join("cut.csv");
        r.export_csv(&out).unwrap();
        let csv = std::fs::read_to_string(&out).unwrap();
        let expected: Vec<&str> = TEXT.lines().skip(2).take(3).collect();
        assert_eq!(csv.lines().collect::<Vec<_>>(), expected);
        assert!(read_record(TEXT).unwrap().export_csv(&out).is_err());
        // With units: the header says them, the rows are the same.
        r.export_csv_with_units(&out).unwrap();
        let csv = std::fs::read_to_string(&out).unwrap();
        let mut lines = csv.lines();
        assert_eq!(
            lines.next(),
            Some("tick [-],t [s],phase,x0 [m],failsafe,failsafe_t [s],tracked [-],ee_error_1 [m],period_error_us [µs]")
        );
        assert_eq!(lines.collect::<Vec<_>>(), expected[1..]);
        let mut both = Vec::new();
        r.write_csv_with_units(&mut both, Some("cut")).unwrap();
        let both = String::from_utf8(both).unwrap();
        assert!(both.starts_with("record,tick [-],"), "{both}");
        assert!(
            both.lines().nth(1).unwrap().starts_with("cut,0,0.0,"),
            "{both}"
        );
        let e = read_record_file(&dir.join("absent.rec")).unwrap_err();
        assert!(e.to_string().starts_with("cannot read: "), "{e}");
    }

    /// The record is written gzip-compressed: it reads back to the digit, a standard gzip
    /// reader sees its whole text with the summary last, the summary is found in the file's
    /// tail, and a record cut after a flush (the station killed) keeps every flushed row.
    #[test]
    fn a_compressed_record_reads_back_exactly_and_survives_a_cut() {
        use std::io::Read;
        let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
        let dir = std::env::temp_dir().join(format!("pam-record-gz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("gz.rec");
        let mut w = RecordWriter::create(&path, &v, &[("trajectory", "b")]).unwrap();
        let mut s = Sample::empty();
        let rows = 1000;
        for k in 0..rows {
            s.tick = k;
            s.t = k as f64 / 500.0;
            // Digits that a rounding would lose.
            s.p0[0] = (k as f64 * 0.1).sin() / 3.0;
            s.theta0 = 1e-300 * (k as f64 + 0.5);
            w.row(&s).unwrap();
        }
        w.flush().unwrap();
        let flushed = std::fs::read(&path).unwrap();
        w.finish(&[("ticks", rows.to_string())]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(&GZIP_MAGIC));
        let r = read_record_file(&path).unwrap();
        assert_eq!(r.len(), rows as usize);
        assert_eq!(r.meta("trajectory"), Some("b"));
        assert_eq!(r.summary, [("ticks".to_string(), rows.to_string())]);
        let x0 = r.values("x0").unwrap();
        let th = r.values("theta0").unwrap();
        for k in 0..rows as usize {
            assert_eq!(x0[k], (k as f64 * 0.1).sin() / 3.0);
            assert_eq!(th[k], 1e-300 * (k as f64 + 0.5));
        }
        let mut text = String::new();
        flate2::read::MultiGzDecoder::new(&bytes[..])
            .read_to_string(&mut text)
            .unwrap();
        assert!(text.starts_with(FORMAT_LINE));
        assert_eq!(text.lines().last(), Some("# summary: ticks=1000"));
        assert_eq!(read_text(&path).unwrap(), text);
        // At least twice smaller than the text (3 times on a real flight's varied columns).
        assert!(
            bytes.len() * 2 < text.len(),
            "{} of {}",
            bytes.len(),
            text.len()
        );
        let tail = &bytes[bytes.len().saturating_sub(16 * 1024)..];
        assert_eq!(summary_in_tail(tail).as_deref(), Some("ticks=1000"));

        // Killed after the flush: no gzip trailer, maybe a half-written block after it.
        let cut = dir.join("cut.rec");
        for extra in [0, 7] {
            let mut b = flushed.clone();
            b.extend(&bytes[flushed.len()..(flushed.len() + extra).min(bytes.len())]);
            std::fs::write(&cut, &b).unwrap();
            let r = read_record_file(&cut).unwrap();
            assert_eq!(r.len(), rows as usize, "cut with {extra} bytes more");
            assert!(r.summary.is_empty());
            assert_eq!(summary_in_tail(&b), None);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_csv_is_not_a_record() {
        let csv = TEXT.lines().skip(2).collect::<Vec<_>>().join("\n");
        let e = read_record(&csv).unwrap_err().to_string();
        assert!(
            e.starts_with("line 1: not a pam-station record: the first line must be `# pam-station flight record, format 1` (got `tick,t,phase"),
            "{e}"
        );
        let later = TEXT.replace("format 1", "format 2");
        assert!(read_record(&later).is_err());
        assert!(read_record("").is_err());
    }

    #[test]
    fn an_endless_line_stops_at_the_bound() {
        // `/dev/zero`: no newline ever. The reader stops after MAX_LINE_BYTES + 1 bytes.
        let zeros = std::io::Read::take(std::io::repeat(0), 1 << 40);
        let e = read_lines(std::io::BufReader::new(zeros)).unwrap_err();
        assert_eq!(e.line, 1);
        assert!(e.reason.contains("longer than 1048576 bytes"), "{e}");
        let mut long = format!("{FORMAT_LINE}\n# note: ");
        long.push_str(&"x".repeat(MAX_LINE_BYTES));
        let e = read_record(&long).unwrap_err();
        assert_eq!(e.line, 2, "{e}");
        let e = read_record_file(std::path::Path::new("/dev/zero")).unwrap_err();
        assert!(e.reason.contains("not a pam-station record"), "{e}");
    }

    #[test]
    fn many_distinct_labels_read_in_linear_time() {
        // 100k rows, each with its own label: the lookup is a hash, not a scan of the labels.
        let mut text = String::from(FORMAT_LINE);
        text.push_str("\ntick,phase\n");
        let rows = 100_000;
        for k in 0..rows {
            text.push_str(&format!("{k},p{k}\n"));
        }
        let start = std::time::Instant::now();
        let r = read_record(&text).unwrap();
        let took = start.elapsed();
        assert_eq!(r.len(), rows);
        assert_eq!(r.text("phase", 76_543), Some("p76543"));
        assert_eq!(r.text("phase", 0), Some("p0"));
        assert!(took.as_secs_f64() < 2.0, "took {took:?}");
    }
}
