//! The inspector: recorded flights side by side. Plots of any series (runs overlaid, optionally
//! aligned at the task's start), the metrics table in Table II's layout, CSV export, and the
//! same figures as `pam-station plot` (SVG or PNG, drawn on a worker thread). It reads
//! records with the same reader and prints the same text as `pam-station inspect`.

use super::file_dialog::{Answer, FileDialog, Mode};
use super::signals::{self, Band, Composer, Mark, Overlays, Signal, Source, View};
use egui::Ui;
use egui_plot::PlotPoint;
use pam_station::station::figures::{self, Format, Kind};
use pam_station::station::load_record as load;
use pam_station::station::report::{comparison_row, describe, sorted_rows};
use pam_station::telemetry::Record;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub struct Loaded {
    pub path: PathBuf,
    /// Shared with the figure export's worker thread (records are tens of MB: never copied).
    pub record: Arc<Record>,
    /// `inspect`'s text for this record.
    pub lines: Vec<String>,
    /// Time of the task's start [s], if the flight reached it.
    pub task_start: Option<f64>,
    /// Its operator commands, gain changes and feed-forward switches, drawn on the time axis.
    pub events: Vec<pam_station::telemetry::record::RecordEvent>,
    /// Its flight phases, each from its first tick to the next phase's [s].
    pub phases: Vec<Band>,
    /// Its feed-forward mode and its model (or `serial`), as the metadata says.
    pub mode: String,
    pub model: String,
}

impl Loaded {
    /// The record's file name, as the comparison and the figures' legends name it.
    pub fn name(&self) -> String {
        self.path
            .file_name()
            .map_or(self.path.display().to_string(), |n| {
                n.to_string_lossy().into_owned()
            })
    }
}

/// A record being read on a worker thread.
pub struct Pending {
    pub path: PathBuf,
    pub bytes: u64,
    pub since: std::time::Instant,
    rx: crossbeam_channel::Receiver<Result<Loaded, String>>,
}

/// A figure being drawn and written on a worker thread.
pub struct FigureJob {
    pub out: PathBuf,
    pub since: std::time::Instant,
    rx: crossbeam_channel::Receiver<Result<String, String>>,
}

/// The figures the inspector exports, as `plot --kind` names them.
pub const FIGURE_KINDS: [(Kind, &str); 3] = [
    (Kind::Ee, "End effector in x–z (ee)"),
    (Kind::Series, "Pitch, joints, EE error over time (series)"),
    (Kind::Modes, "The modes side by side (modes)"),
];

pub struct Inspector {
    /// Paths to open, separated by spaces or new lines.
    pub paths: String,
    pub loaded: Vec<Loaded>,
    /// Records being read in the background (a 50 MB record takes a second or more; the
    /// window never waits for it).
    pub pending: Vec<Pending>,
    /// The plots, as tabs of signals (one plot per unit, stacked, their time axes linked), and
    /// whether the signal browser is shown beside them.
    pub composer: Composer,
    pub browser: bool,
    /// Runs overlaid with their times shifted so that each trajectory (the task) starts at 0.
    pub align: bool,
    /// The time cursors A and B, on the plots' time axis [s].
    pub cursors: [Option<f64>; 2],
    /// Whether the plots show the flight phases as bands and the events as marks.
    pub bands: bool,
    pub marks: bool,
    pub csv_out: String,
    pub message: Option<(bool, String)>,
    /// The CSV export's own result, shown beside its button.
    pub csv_message: Option<(bool, String)>,
    /// The figure export: which figure, to which `.svg`/`.png`, its job and its result.
    pub figure_kind: Kind,
    pub figure_out: String,
    pub figure_job: Option<FigureJob>,
    pub figure_message: Option<(bool, String)>,
    /// The folder the GUI records its flights into.
    pub flights_dir: PathBuf,
    /// The recent-flights list, re-read when the folder may have changed.
    pub recent: Vec<pam_station::station::flights::FlightEntry>,
    /// The folder's modification time when the list was last read (`None`: never read).
    recent_read: Option<Option<std::time::SystemTime>>,
    /// Retention: the folder is kept under this size [MB].
    pub keep_mb: u64,
    pub retention_message: Option<(bool, String)>,
    /// The file dialog, while one is open, and what its choice is for.
    pub dialog: Option<(Chosen, FileDialog)>,
}

/// What the file dialog's choice is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chosen {
    /// A record to open.
    Record,
    /// The CSV export's file (or folder, for several records).
    Csv,
    /// The figure's `.svg` or `.png`.
    Figure,
}

impl Inspector {
    pub fn new(flights_dir: PathBuf) -> Self {
        let (keep_mb, retention_message) =
            match pam_station::station::flights::keep_mb(&flights_dir) {
                Ok(mb) => (mb, None),
                Err(e) => (
                    pam_station::station::flights::DEFAULT_KEEP_MB,
                    Some((false, e)),
                ),
            };
        Self {
            paths: String::new(),
            loaded: Vec::new(),
            pending: Vec::new(),
            composer: Composer::new(vec![View::new("Plot 1", &["x0"])]),
            browser: true,
            align: true,
            cursors: [None, None],
            bands: true,
            marks: true,
            csv_out: String::new(),
            message: None,
            csv_message: None,
            figure_kind: Kind::Ee,
            figure_out: String::new(),
            figure_job: None,
            figure_message: None,
            flights_dir,
            recent: Vec::new(),
            recent_read: None,
            keep_mb,
            retention_message,
            dialog: None,
        }
    }

    /// Starts reading one record on a worker thread; it joins `loaded` when read, or its
    /// failure (naming the file and what is wrong with it) becomes the message.
    pub fn open(&mut self, path: &Path) {
        if self.pending.iter().any(|p| p.path == path) {
            return;
        }
        let (tx, rx) = crossbeam_channel::bounded(1);
        let p = path.to_path_buf();
        let bytes =
            std::fs::metadata(pam_station::station::text_record_path(path)).map_or(0, |m| m.len());
        let spawned = std::thread::Builder::new()
            .name("pam-inspect-load".into())
            .spawn(move || {
                let _ = tx.send(read(&p));
            });
        match spawned {
            Ok(_) => self.pending.push(Pending {
                path: path.to_path_buf(),
                bytes,
                since: std::time::Instant::now(),
                rx,
            }),
            Err(e) => self.message = Some((false, format!("cannot start reading: {e}"))),
        }
    }

    /// Draws the chosen figure of the open records into `figure_out` on a worker thread, as
    /// `pam-station plot --kind KIND --out FIG` would: the file is written beside its name and
    /// renamed when complete, and never replaces one of the open records.
    pub fn export_figure(&mut self) {
        if self.figure_job.is_some() {
            return;
        }
        let out = PathBuf::from(self.figure_out.trim());
        let refuse = |m: String| Some((false, m));
        if self.figure_out.trim().is_empty() {
            self.figure_message = refuse("type a figure file first: FIG.svg or FIG.png".into());
            return;
        }
        let Some(format) = Format::of_path(&out) else {
            self.figure_message = refuse(format!(
                "{}: the name must end in .svg or .png",
                out.display()
            ));
            return;
        };
        if self.figure_kind == Kind::Modes && self.loaded.len() > 6 {
            self.figure_message = refuse(format!(
                "the modes figure takes at most 6 records side by side ({} are open)",
                self.loaded.len()
            ));
            return;
        }
        let inputs = self.open_files();
        if let Err(e) = pam_station::station::refuse_overwrite("figure", &out, &inputs) {
            self.figure_message = refuse(e.to_string());
            return;
        }
        let records: Vec<(String, Arc<Record>)> = self
            .loaded
            .iter()
            .map(|l| (l.name(), Arc::clone(&l.record)))
            .collect();
        let kind = self.figure_kind;
        let (tx, rx) = crossbeam_channel::bounded(1);
        let target = out.clone();
        let spawned = std::thread::Builder::new()
            .name("pam-figure".into())
            .spawn(move || {
                let _ = tx.send(draw_figure(kind, &records, format, &target));
            });
        match spawned {
            Ok(_) => {
                self.figure_message = None;
                self.figure_job = Some(FigureJob {
                    out,
                    since: std::time::Instant::now(),
                    rx,
                });
            }
            Err(e) => self.figure_message = refuse(format!("cannot start drawing: {e}")),
        }
    }

    /// Takes in the figure export's result. True while it is still being drawn.
    pub fn poll_figure(&mut self) -> bool {
        let Some(job) = &self.figure_job else {
            return false;
        };
        let result = match job.rx.try_recv() {
            Ok(r) => r,
            Err(crossbeam_channel::TryRecvError::Empty) => return true,
            Err(crossbeam_channel::TryRecvError::Disconnected) => Err(format!(
                "{}: the figure's worker stopped without an answer",
                job.out.display()
            )),
        };
        self.figure_message = Some(match result {
            Ok(m) => (true, m),
            Err(m) => (false, m),
        });
        self.figure_job = None;
        false
    }

    /// Takes in the records read since the last frame. True while some are still being read.
    pub fn poll(&mut self) -> bool {
        let mut i = 0;
        while i < self.pending.len() {
            match self.pending[i].rx.try_recv() {
                Ok(result) => {
                    let p = self.pending.swap_remove(i);
                    match result {
                        Ok(l) => {
                            self.loaded.retain(|x| x.path != l.path);
                            self.message = Some((true, format!("opened {}", p.path.display())));
                            self.loaded.push(l);
                        }
                        Err(e) => self.message = Some((false, e)),
                    }
                }
                Err(crossbeam_channel::TryRecvError::Empty) => i += 1,
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    let p = self.pending.swap_remove(i);
                    self.message = Some((
                        false,
                        format!("{}: the reader stopped without an answer", p.path.display()),
                    ));
                }
            }
        }
        !self.pending.is_empty()
    }

    /// The flights folder's records, newest first. Each record is peeked at (its head and
    /// tail), so the list is re-read only when the folder changed (its modification time, one
    /// `stat` per frame), or when `force`d after a flight or a retention pass, never on a timer.
    pub fn refresh_recent(&mut self, force: bool) {
        let stamp = std::fs::metadata(&self.flights_dir)
            .and_then(|m| m.modified())
            .ok();
        if force || self.recent_read != Some(stamp) {
            self.recent = pam_station::station::flights::list(&self.flights_dir);
            self.recent_read = Some(stamp);
        }
    }

    /// Applies the retention size: removes the oldest flights until the folder fits, never the
    /// open ones nor `recording`, and says what went.
    pub fn apply_retention(&mut self, recording: Option<&Path>) {
        let mut keep: Vec<PathBuf> = self.loaded.iter().map(|l| l.path.clone()).collect();
        keep.extend(recording.map(Path::to_path_buf));
        match pam_station::station::flights::enforce_retention(
            &self.flights_dir,
            self.keep_mb.saturating_mul(1_000_000),
            &keep,
        ) {
            Ok(removed) if removed.is_empty() => {}
            Ok(removed) => {
                let bytes: u64 = removed.iter().map(|r| r.bytes).sum();
                self.retention_message = Some((
                    true,
                    format!(
                        "removed the {} oldest flight{} ({:.0} MB) to keep {} under {} MB",
                        removed.len(),
                        if removed.len() == 1 { "" } else { "s" },
                        bytes as f64 / 1e6,
                        self.flights_dir.display(),
                        self.keep_mb
                    ),
                ));
                self.refresh_recent(true);
            }
            Err(e) => self.retention_message = Some((false, e)),
        }
    }

    /// The open records' files (each record and its text companion): what an export must
    /// never write over.
    fn open_files(&self) -> Vec<PathBuf> {
        self.loaded
            .iter()
            .flat_map(|l| {
                [
                    l.path.clone(),
                    pam_station::station::text_record_path(&l.path),
                ]
            })
            .collect()
    }

    /// Exports the open records as CSV, each column's unit in its header. One record, or a name
    /// ending in `.csv`, makes that one file (several records one after another, each row
    /// starting with its record's name, when their columns agree); another name is a folder
    /// with one file per record. It never writes over an open record.
    fn export(&mut self) {
        let out = PathBuf::from(self.csv_out.trim());
        if self.csv_out.trim().is_empty() {
            self.csv_message = Some((
                false,
                "choose the CSV file (CSV file…) or type one: export.csv".into(),
            ));
            return;
        }
        let inputs = self.open_files();
        let one_file = self.loaded.len() == 1
            || out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
        let result = if one_file {
            pam_station::station::refuse_overwrite("CSV", &out, &inputs)
                .map_err(std::io::Error::other)
                .and_then(|_| self.export_one_file(&out))
        } else {
            self.export_folder(&out)
        };
        self.csv_message = Some(match result {
            Ok(m) => (true, m),
            Err(e) => (false, format!("{}: {e}", out.display())),
        });
    }

    /// Every open record into the one CSV file `out`.
    fn export_one_file(&self, out: &Path) -> std::io::Result<String> {
        use std::io::Write;
        if let [l] = &self.loaded[..] {
            l.record.export_csv_with_units(out)?;
            return Ok(format!("wrote {} (units in its header)", out.display()));
        }
        let columns = &self.loaded[0].record.columns;
        if let Some(other) = self.loaded.iter().find(|l| &l.record.columns != columns) {
            return Err(std::io::Error::other(format!(
                "{} has other columns than {}: choose a folder (a name without .csv) for one file each",
                other.name(),
                self.loaded[0].name()
            )));
        }
        let mut w = std::io::BufWriter::new(std::fs::File::create(out)?);
        for (k, l) in self.loaded.iter().enumerate() {
            let mut rows = Vec::new();
            l.record.write_csv_with_units(&mut rows, Some(&l.name()))?;
            // The header once, at the top.
            let skip = if k == 0 {
                0
            } else {
                rows.iter()
                    .position(|b| *b == b'\n')
                    .map_or(rows.len(), |i| i + 1)
            };
            w.write_all(&rows[skip..])?;
        }
        w.flush()?;
        Ok(format!(
            "wrote {} records into {} (a record column first, units in the header)",
            self.loaded.len(),
            out.display()
        ))
    }

    /// One CSV file per open record into the folder `out`.
    fn export_folder(&self, out: &Path) -> std::io::Result<String> {
        std::fs::create_dir_all(out)?;
        for l in &self.loaded {
            let name = l
                .path
                .file_stem()
                .map_or("record".into(), |s| s.to_string_lossy().into_owned());
            l.record
                .export_csv_with_units(&out.join(format!("{name}.csv")))?;
        }
        Ok(format!(
            "wrote {} CSV files into {} (units in their headers)",
            self.loaded.len(),
            out.display()
        ))
    }

    /// Opens the file dialog for `what`, in the folder of what was chosen last.
    pub fn choose(&mut self, what: Chosen) {
        let (title, mode, current, exts): (&str, Mode, &str, &[&'static str]) = match what {
            Chosen::Record => ("Open a record", Mode::Open, "", &["rec", "rrd"]),
            Chosen::Csv => ("Export CSV to", Mode::Save, self.csv_out.trim(), &["csv"]),
            Chosen::Figure => (
                "Export the figure to",
                Mode::Save,
                self.figure_out.trim(),
                &["svg", "png"],
            ),
        };
        let current = Path::new(current);
        let dir = current
            .parent()
            .filter(|d| d.is_dir())
            .map_or(self.flights_dir.clone(), Path::to_path_buf);
        let name = current
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        let name = match (what, name.is_empty()) {
            (Chosen::Csv, true) => "export.csv".to_string(),
            (Chosen::Figure, true) => "figure.svg".to_string(),
            _ => name,
        };
        self.dialog = Some((what, FileDialog::new(title, mode, &dir, &name, exts)));
    }

    /// Shows the file dialog while one is open, and acts on its choice: opens the record, or
    /// sets the export's file and exports.
    fn dialog_ui(&mut self, ctx: &egui::Context) {
        let Some((what, dialog)) = &mut self.dialog else {
            return;
        };
        let what = *what;
        let Some(answer) = dialog.show(ctx) else {
            return;
        };
        self.dialog = None;
        let Answer::Chosen(path) = answer else {
            return;
        };
        match what {
            Chosen::Record => self.open(&path),
            Chosen::Csv => {
                self.csv_out = path.display().to_string();
                self.export();
            }
            Chosen::Figure => {
                self.figure_out = path.display().to_string();
                self.export_figure();
            }
        }
    }
}

/// Reads a record and what `inspect` prints of it (on the worker thread).
fn read(path: &Path) -> Result<Loaded, String> {
    let record = load(path).map_err(|e| e.to_string())?;
    let lines = describe(path, &record);
    let task_start = (0..record.len())
        .find(|&k| record.text("phase", k) == Some("task"))
        .and_then(|k| record.values("t")?.get(k).copied());
    let events = record.events();
    let phases = phase_bands(&record);
    let meta = pam_station::station::setup::RecordedMeta::from_record(&record);
    let mode = own_mode(meta.feedforward.as_deref(), &events, task_start);
    Ok(Loaded {
        path: path.to_path_buf(),
        lines,
        task_start,
        events,
        phases,
        mode,
        model: meta.model_or_link().to_string(),
        record: Arc::new(record),
    })
}

/// The mode a run flew its task in: the one it was armed with, or the last it was switched to
/// before the task began, then each switch during it (`static → dynamic`).
fn own_mode(
    armed: Option<&str>,
    events: &[pam_station::telemetry::record::RecordEvent],
    task_start: Option<f64>,
) -> String {
    let mut mode = armed.unwrap_or("?").to_string();
    for e in events.iter().filter(|e| e.kind == "feedforward") {
        if task_start.is_some_and(|t| e.t > t) {
            mode.push_str(" → ");
        } else {
            mode.clear();
        }
        mode.push_str(&e.detail);
    }
    mode
}

/// The record's phases as bands: each from the time of its first tick to the next phase's
/// first, the last to the record's end.
fn phase_bands(record: &Record) -> Vec<Band> {
    let t = record.values("t").unwrap_or(&[]);
    let mut out: Vec<Band> = Vec::new();
    for (k, t) in t.iter().enumerate() {
        let Some(p) = record.text("phase", k) else {
            continue;
        };
        match out.last_mut() {
            Some(b) if b.name == p => b.to = *t,
            last => {
                if let Some(b) = last {
                    b.to = *t;
                }
                out.push(Band {
                    from: *t,
                    to: *t,
                    name: p.to_string(),
                });
            }
        }
    }
    out
}

/// The figure export's work (on its worker thread): draws, then writes `out` beside its name
/// and renames it, so a failure never leaves half a figure.
fn draw_figure(
    kind: Kind,
    records: &[(String, Arc<Record>)],
    format: Format,
    out: &Path,
) -> Result<String, String> {
    let inputs: Vec<figures::Input> = records
        .iter()
        .map(|(label, r)| figures::Input {
            label: label.clone(),
            record: r,
        })
        .collect();
    let bytes = figures::record_figure(kind, &inputs, format).map_err(|e| e.to_string())?;
    let mut partial = out.as_os_str().to_owned();
    partial.push(".partial");
    let partial = PathBuf::from(partial);
    std::fs::write(&partial, &bytes)
        .and_then(|_| std::fs::rename(&partial, out))
        .map_err(|e| {
            let _ = std::fs::remove_file(&partial);
            format!("{}: {e}", out.display())
        })?;
    Ok(format!(
        "wrote {} ({:.0} kB)",
        out.display(),
        bytes.len() as f64 / 1e3
    ))
}

fn message_ui(ui: &mut Ui, m: &Option<(bool, String)>) {
    if let Some((ok, m)) = m {
        if *ok {
            ui.label(m.as_str());
        } else {
            ui.colored_label(ui.visuals().error_fg_color, m.as_str());
        }
    }
}

/// The inspector tab: the records to open and those being read, the recent flights, the
/// exports, then the open records' plots, metrics and comparison.
pub fn inspector_ui(ui: &mut Ui, ins: &mut Inspector) {
    if ins.poll() | ins.poll_figure() {
        ui.ctx()
            .request_repaint_after(std::time::Duration::from_millis(100));
    }
    ins.refresh_recent(false);
    ins.dialog_ui(ui.ctx());
    open_row_ui(ui, ins);
    pending_ui(ui, &ins.pending);
    message_ui(ui, &ins.message);
    egui::CollapsingHeader::new(format!(
        "Recent flights in {} ({})",
        ins.flights_dir.display(),
        ins.recent.len()
    ))
    .default_open(ins.loaded.is_empty())
    .show(ui, |ui| {
        retention_ui(ui, ins);
        recent_ui(ui, ins);
    });
    if ins.loaded.is_empty() {
        ui.label("No record open. Every GUI flight is recorded into the flights folder.");
        return;
    }
    // The exports stay in view above the page that scrolls.
    csv_ui(ui, ins);
    figure_ui(ui, ins);
    ui.separator();
    egui::ScrollArea::vertical().show(ui, |ui| {
        plots_ui(ui, ins);
        egui::CollapsingHeader::new("Metrics")
            .default_open(true)
            .show(ui, |ui| metrics_ui(ui, &ins.loaded));
        if ins.loaded.len() > 1 {
            egui::CollapsingHeader::new("Comparison: one row per record")
                .default_open(true)
                .show(ui, |ui| comparison_ui(ui, ins));
        }
    });
}

/// The row of records to open: their paths, Open, and Close all.
fn open_row_ui(ui: &mut Ui, ins: &mut Inspector) {
    ui.horizontal(|ui| {
        ui.label("Records:");
        ui.add(
            egui::TextEdit::singleline(&mut ins.paths)
                .desired_width(420.0)
                .hint_text("flight.rec other.rrd …"),
        )
        .accessible_name("Records to open");
        if ui.button("Open").clicked() {
            let paths: Vec<PathBuf> = ins.paths.split_whitespace().map(PathBuf::from).collect();
            for p in paths {
                ins.open(&p);
            }
        }
        if ui
            .button("Browse…")
            .on_hover_text("Choose a record in a file dialog")
            .clicked()
        {
            ins.choose(Chosen::Record);
        }
        if ui.button("Close all").clicked() {
            ins.loaded.clear();
        }
    });
}

/// One spinner line per record still being read: its path, size and how long it has taken.
fn pending_ui(ui: &mut Ui, pending: &[Pending]) {
    for p in pending {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(format!(
                "reading {} ({:.1} MB, {:.1} s)…",
                p.path.display(),
                p.bytes as f64 / 1e6,
                p.since.elapsed().as_secs_f64()
            ));
        });
    }
}

/// The flights folder's retention: the size to keep it under (applied when edited), its size
/// now, and what the last pass removed.
fn retention_ui(ui: &mut Ui, ins: &mut Inspector) {
    ui.horizontal(|ui| {
        let l = ui.label("Keep the folder under");
        let r = ui
            .add(
                egui::DragValue::new(&mut ins.keep_mb)
                    .range(10..=1_000_000)
                    .suffix(" MB"),
            )
            .labelled_by(l.id)
            .on_hover_text("The oldest flights are removed first; open records and the flight being recorded stay");
        if r.drag_stopped() || r.lost_focus() {
            match pam_station::station::flights::set_keep_mb(&ins.flights_dir, ins.keep_mb) {
                Ok(()) => ins.apply_retention(None),
                Err(e) => ins.retention_message = Some((false, e)),
            }
        }
        let total: u64 = ins.recent.iter().map(|f| f.bytes).sum();
        ui.label(format!("(now {:.0} MB)", total as f64 / 1e6));
    });
    message_ui(ui, &ins.retention_message);
}

/// The grid of the 20 most recent flights, each record's name a link that opens it.
fn recent_ui(ui: &mut Ui, ins: &mut Inspector) {
    let recent = ins.recent.iter().take(20).cloned().collect::<Vec<_>>();
    egui::Grid::new("recent").striped(true).show(ui, |ui| {
        for h in ["record", "trajectory", "mode", "duration", "outcome"] {
            ui.strong(h);
        }
        ui.end_row();
        for f in recent {
            let name = f
                .path
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned());
            if ui.link(name).clicked() {
                ins.open(&f.path);
            }
            ui.label(f.trajectory.as_deref().unwrap_or("?"));
            ui.label(f.feedforward.as_deref().unwrap_or("?"));
            ui.label(f.duration_s.map_or("?".into(), |d| format!("{d:.1} s")));
            ui.label(&f.outcome);
            ui.end_row();
        }
    });
}

/// `inspect`'s text of every open record, in monospace.
fn metrics_ui(ui: &mut Ui, loaded: &[Loaded]) {
    for l in loaded {
        for line in &l.lines {
            ui.monospace(line);
        }
    }
}

/// The CSV export row: where to, the button, and its result beside it.
fn csv_ui(ui: &mut Ui, ins: &mut Inspector) {
    ui.horizontal(|ui| {
        ui.label("CSV to");
        ui.add(
            egui::TextEdit::singleline(&mut ins.csv_out)
                .desired_width(300.0)
                .hint_text("export.csv (or a folder for one file per record)"),
        )
        .accessible_name("CSV output");
        if ui
            .button("CSV file…")
            .on_hover_text("Choose the CSV file in a file dialog, then export")
            .clicked()
        {
            ins.choose(Chosen::Csv);
        }
        if ui.button("Export CSV").clicked() {
            ins.export();
        }
        message_ui(ui, &ins.csv_message);
    });
}

/// The figure export row: which figure, where, and its result beside the button.
fn figure_ui(ui: &mut Ui, ins: &mut Inspector) {
    ui.horizontal(|ui| {
        let l = ui.label("Figure");
        let name = FIGURE_KINDS
            .iter()
            .find(|(k, _)| *k == ins.figure_kind)
            .map_or("", |(_, n)| *n);
        egui::ComboBox::from_id_salt("figure-kind")
            .selected_text(name)
            .show_ui(ui, |ui| {
                for (k, n) in FIGURE_KINDS {
                    ui.selectable_value(&mut ins.figure_kind, k, n);
                }
            })
            .response
            .labelled_by(l.id);
        ui.label("to");
        ui.add(
            egui::TextEdit::singleline(&mut ins.figure_out)
                .desired_width(260.0)
                .hint_text("figure.svg or figure.png"),
        )
        .accessible_name("Figure output");
        let busy = ins.figure_job.is_some();
        if ui
            .add_enabled(!busy, egui::Button::new("Figure file…"))
            .on_hover_text("Choose the figure's file in a file dialog, then export")
            .clicked()
        {
            ins.choose(Chosen::Figure);
        }
        if ui
            .add_enabled(!busy, egui::Button::new("Export figure"))
            .on_hover_text("The same figure as `pam-station plot --kind …`, of every open record")
            .clicked()
        {
            ins.export_figure();
        }
        if let Some(job) = &ins.figure_job {
            ui.spinner();
            ui.label(format!(
                "drawing {} ({:.1} s)…",
                job.out.display(),
                job.since.elapsed().as_secs_f64()
            ));
        }
        message_ui(ui, &ins.figure_message);
    });
}

/// The comparison grid: every record its own row, grouped by trajectory and mode.
fn comparison_ui(ui: &mut Ui, ins: &Inspector) {
    let rows: Vec<_> = ins
        .loaded
        .iter()
        .map(|l| comparison_row(&l.name(), &l.record))
        .collect();
    // The row's own record (two records may share a file name).
    let model = |r: &pam_station::station::report::ComparisonRow| {
        rows.iter()
            .position(|x| std::ptr::eq(x, r))
            .and_then(|i| ins.loaded.get(i))
            .map_or("?", |l| l.model.as_str())
    };
    egui::Grid::new("comparison").striped(true).show(ui, |ui| {
        for h in [
            "trajectory",
            "mode",
            "model",
            "EE error [mm], mean (std)",
            "P0 error [mm]",
            "outcome",
            "record",
        ] {
            ui.strong(h);
        }
        ui.end_row();
        for r in sorted_rows(&rows) {
            ui.label(&r.trajectory);
            ui.label(&r.feedforward);
            ui.label(model(r));
            ui.label(format!(
                "{:.1} ({:.1})",
                r.ee_mean_m * 1e3,
                r.ee_std_m * 1e3
            ));
            ui.label(format!("{:.1}", r.com_mean_m * 1e3));
            ui.label(&r.outcome);
            ui.label(&r.name);
            ui.end_row();
        }
    });
}

/// The open records as a view's source: one run each, its times shifted to the task's start
/// when aligned.
pub struct Records<'a> {
    pub loaded: &'a [Loaded],
    pub align: bool,
}

/// Most points drawn per run and line: a 10-minute record is 300 000 ticks.
const MAX_POINTS: usize = 4000;

impl Records<'_> {
    /// The time shift of run `run` [s]: its task's start when aligned (0 if it never got there).
    fn shift(&self, run: usize) -> f64 {
        match self.loaded.get(run) {
            Some(l) if self.align => l.task_start.unwrap_or(0.0),
            _ => 0.0,
        }
    }
}

impl Source for Records<'_> {
    fn runs(&self) -> usize {
        self.loaded.len()
    }
    fn run_name(&self, run: usize) -> String {
        self.loaded
            .get(run)
            .map_or(String::new(), |l| format!("{} ({})", l.name(), l.mode))
    }
    fn points(&self, run: usize, signal: &Signal, out: &mut Vec<PlotPoint>) -> bool {
        out.clear();
        let Some(l) = self.loaded.get(run) else {
            return false;
        };
        let (Some(t), Some(v)) = (l.record.values("t"), l.record.values(&signal.column)) else {
            return false;
        };
        let shift = self.shift(run);
        let step = l.record.len().div_ceil(MAX_POINTS).max(1);
        out.extend(
            t.iter()
                .zip(v)
                .step_by(step)
                .map(|(t, v)| PlotPoint::new(t - shift, v * signal.scale)),
        );
        true
    }
    fn value_at(&self, run: usize, signal: &Signal, t: f64) -> Option<f64> {
        let l = self.loaded.get(run)?;
        let ts = l.record.values("t")?;
        let v = l.record.values(&signal.column)?;
        signals::interpolate(ts, v, t + self.shift(run)).map(|v| v * signal.scale)
    }
    fn time_range(&self) -> Option<(f64, f64)> {
        (0..self.loaded.len())
            .filter_map(|r| {
                let t = self.loaded[r].record.values("t")?;
                Some((t.first()? - self.shift(r), t.last()? - self.shift(r)))
            })
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    }
}

/// The events of every record as marks on the time axis (gain changes, mode switches,
/// operator commands, targets, alarms), shifted as its run.
fn event_marks(src: &Records) -> Vec<Mark> {
    let mut out = Vec::new();
    for (r, l) in src.loaded.iter().enumerate() {
        let shift = src.shift(r);
        for e in &l.events {
            let (name, color) = match e.kind.as_str() {
                "gains" => (
                    "gains changed".to_string(),
                    egui::Color32::from_rgb(60, 120, 220),
                ),
                "feedforward" => (
                    format!("feed-forward → {}", e.detail),
                    egui::Color32::from_rgb(160, 80, 200),
                ),
                "command" => (format!("command: {}", e.detail), egui::Color32::GRAY),
                kind => (
                    format!("{kind}: {}", e.detail),
                    egui::Color32::from_rgb(60, 170, 90),
                ),
            };
            out.push(Mark {
                t: e.t - shift,
                name,
                color,
            });
        }
        for (kind, t, _) in l.record.alarms() {
            out.push(Mark {
                t: t - shift,
                name: format!("alarm: {kind}"),
                color: egui::Color32::from_rgb(230, 60, 60),
            });
        }
    }
    out
}

/// The tabs of plots, how runs, phases and events are drawn, the cursors; then the signal
/// browser beside the plots of the tab shown (one per unit, runs overlaid, time axes linked);
/// then what the cursors read.
fn plots_ui(ui: &mut Ui, ins: &mut Inspector) {
    signals::tabs_ui(ui, &mut ins.composer, None);
    options_row_ui(ui, ins);
    cursor_row_ui(ui, ins);
    let columns = ins.loaded[0].record.columns.clone();
    let src = Records {
        loaded: &ins.loaded,
        align: ins.align,
    };
    // The first record's phases, shifted as its run: the others' differ by their alignment.
    let shift = src.shift(0);
    let bands: Vec<Band> = match (ins.bands, ins.loaded.first()) {
        (true, Some(l)) => l
            .phases
            .iter()
            .map(|b| Band {
                from: b.from - shift,
                to: b.to - shift,
                name: b.name.clone(),
            })
            .collect(),
        _ => Vec::new(),
    };
    let marks = if ins.marks {
        event_marks(&src)
    } else {
        Vec::new()
    };
    let overlays = Overlays {
        bands: &bands,
        marks: &marks,
        cursors: ins.cursors,
    };
    let composer = &mut ins.composer;
    let mut click = None;
    ui.horizontal_top(|ui| {
        if ins.browser {
            ui.vertical(|ui| {
                ui.set_width(230.0);
                egui::ScrollArea::vertical()
                    .id_salt("inspect-browser")
                    .max_height(480.0)
                    .show(ui, |ui| signals::browser_ui(ui, &columns, composer));
            });
        }
        ui.vertical(|ui| {
            let (view, state) = composer.view_mut();
            let n = view.axes.len().max(1) as f32;
            let height = ((ui.available_height() - 80.0) / n).clamp(160.0, 300.0);
            if view.axes.is_empty() {
                ui.label("No signal on this plot: tick some in the browser.");
            }
            click = signals::view_ui(ui, "inspect", view, &src, &overlays, state, height);
        });
    });
    if let Some(c) = click {
        ins.cursors[usize::from(c.second)] = Some(c.t);
    }
    if let Some(view) = ins.composer.view() {
        let src = Records {
            loaded: &ins.loaded,
            align: ins.align,
        };
        signals::readout_ui(ui, view, &src, ins.cursors);
    }
}

/// Whether the browser is shown, and how the runs and the flight's phases and events are
/// drawn.
fn options_row_ui(ui: &mut Ui, ins: &mut Inspector) {
    ui.horizontal_wrapped(|ui| {
        ui.checkbox(&mut ins.browser, "Signal browser")
            .on_hover_text("Every recorded signal with its unit, by group: tick one to plot it");
        ui.checkbox(&mut ins.align, "Align runs at the trajectory's start")
            .on_hover_text("Each run's time is shifted so that its task starts at t = 0");
        ui.checkbox(&mut ins.bands, "Phases")
            .on_hover_text("The first record's flight phases as bands");
        ui.checkbox(&mut ins.marks, "Events")
            .on_hover_text("Gain changes, mode switches, commands and alarms as marks");
    });
}

/// The cursors: each one's time (click a plot for A, Shift + click or right-click for B, or
/// type it), and Clear.
fn cursor_row_ui(ui: &mut Ui, ins: &mut Inspector) {
    ui.horizontal_wrapped(|ui| {
        for (i, name) in ["Cursor A t [s]", "Cursor B t [s]"].into_iter().enumerate() {
            let l = ui.colored_label(signals::CURSOR_COLORS[i], name);
            match &mut ins.cursors[i] {
                Some(t) => {
                    ui.add(egui::DragValue::new(t).speed(0.01).suffix(" s"))
                        .labelled_by(l.id);
                }
                None => {
                    if ui.small_button("place").labelled_by(l.id).clicked() {
                        let mid = Records {
                            loaded: &ins.loaded,
                            align: ins.align,
                        }
                        .time_range()
                        .map_or(0.0, |(a, b)| 0.5 * (a + b));
                        ins.cursors[i] = Some(mid);
                    }
                }
            }
        }
        if ui.button("Clear cursors").clicked() {
            ins.cursors = [None, None];
        }
        ui.weak(
            "click a plot: A · Shift + click or right-click: B · drag: pan · Ctrl + wheel: zoom",
        );
    });
}
