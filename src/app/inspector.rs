//! The inspector: recorded flights side by side. Plots of any series (runs overlaid, optionally
//! aligned at the task's start), the metrics table in Table II's layout, CSV export. It reads
//! records with the same reader and prints the same text as `pam-station inspect`.

use egui::Ui;
use egui_plot::{Line, Plot, PlotPoints};
use pam_station::station::load_record as load;
use pam_station::station::report::{comparison, comparison_row, describe};
use pam_station::telemetry::Record;
use std::path::{Path, PathBuf};

pub struct Loaded {
    pub path: PathBuf,
    pub record: Record,
    /// `inspect`'s text for this record.
    pub lines: Vec<String>,
    /// Time of the task's start [s], if the flight reached it.
    pub task_start: Option<f64>,
}

pub struct Inspector {
    /// Paths to open, separated by spaces or new lines.
    pub paths: String,
    pub loaded: Vec<Loaded>,
    /// The series plotted.
    pub series: String,
    pub align: bool,
    pub csv_out: String,
    pub message: Option<(bool, String)>,
    /// The folder the GUI records its flights into.
    pub flights_dir: PathBuf,
}

impl Inspector {
    pub fn new(flights_dir: PathBuf) -> Self {
        Self {
            paths: String::new(),
            loaded: Vec::new(),
            series: "x0".into(),
            align: true,
            csv_out: String::new(),
            message: None,
            flights_dir,
        }
    }

    /// Opens one record; a failure names the file and what is wrong with it.
    pub fn open(&mut self, path: &Path) {
        match load(path) {
            Ok(record) => {
                let lines = describe(path, &record);
                let task_start = (0..record.len())
                    .find(|&k| record.text("phase", k) == Some("task"))
                    .and_then(|k| record.values("t")?.get(k).copied());
                self.loaded.retain(|l| l.path != path);
                self.loaded.push(Loaded {
                    path: path.to_path_buf(),
                    record,
                    lines,
                    task_start,
                });
                self.message = Some((true, format!("opened {}", path.display())));
            }
            Err(e) => self.message = Some((false, e.to_string())),
        }
    }

    /// The flights folder's records, newest first.
    pub fn recent(&self) -> Vec<PathBuf> {
        let mut v: Vec<(std::time::SystemTime, PathBuf)> = std::fs::read_dir(&self.flights_dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "rec"))
            .filter_map(|p| Some((std::fs::metadata(&p).ok()?.modified().ok()?, p)))
            .collect();
        v.sort_by_key(|e| std::cmp::Reverse(e.0));
        v.into_iter().take(20).map(|(_, p)| p).collect()
    }

    fn export(&mut self) {
        let out = PathBuf::from(self.csv_out.trim());
        if self.csv_out.trim().is_empty() {
            self.message = Some((
                false,
                "CSV: type an output file (one record) or folder".into(),
            ));
            return;
        }
        let result = if self.loaded.len() == 1 {
            self.loaded[0]
                .record
                .export_csv(&out)
                .map(|_| format!("wrote {}", out.display()))
        } else {
            std::fs::create_dir_all(&out).and_then(|_| {
                for l in &self.loaded {
                    let name = l
                        .path
                        .file_stem()
                        .map_or("record".into(), |s| s.to_string_lossy().into_owned());
                    l.record.export_csv(&out.join(format!("{name}.csv")))?;
                }
                Ok(format!(
                    "wrote {} CSV files into {}",
                    self.loaded.len(),
                    out.display()
                ))
            })
        };
        self.message = Some(match result {
            Ok(m) => (true, m),
            Err(e) => (false, format!("{}: {e}", out.display())),
        });
    }
}

pub fn inspector_ui(ui: &mut Ui, ins: &mut Inspector) {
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
        if ui.button("Close all").clicked() {
            ins.loaded.clear();
        }
    });
    let recent = ins.recent();
    if !recent.is_empty() {
        ui.collapsing(
            format!("Recent flights in {}", ins.flights_dir.display()),
            |ui| {
                for p in recent {
                    let name = p
                        .file_name()
                        .map_or(String::new(), |n| n.to_string_lossy().into_owned());
                    if ui.link(name).clicked() {
                        ins.open(&p);
                    }
                }
            },
        );
    }
    if let Some((ok, m)) = &ins.message {
        if *ok {
            ui.label(m);
        } else {
            ui.colored_label(ui.visuals().error_fg_color, m);
        }
    }
    if ins.loaded.is_empty() {
        ui.label("No record open. Every GUI flight is recorded into the flights folder.");
        return;
    }
    ui.heading("Metrics");
    for l in &ins.loaded {
        for line in &l.lines {
            ui.monospace(line);
        }
    }
    if ins.loaded.len() > 1 {
        let table: Vec<(String, String, f64, f64)> = ins
            .loaded
            .iter()
            .map(|l| comparison_row(&l.record))
            .collect();
        for line in comparison(&table) {
            ui.monospace(line);
        }
    }
    ui.horizontal(|ui| {
        ui.label("CSV to");
        ui.add(egui::TextEdit::singleline(&mut ins.csv_out).desired_width(300.0))
            .accessible_name("CSV output");
        if ui.button("Export CSV").clicked() {
            ins.export();
        }
    });
    ui.separator();
    let columns: Vec<String> = ins.loaded[0]
        .record
        .columns
        .iter()
        .filter(|c| !matches!(c.as_str(), "phase" | "failsafe" | "t" | "tick"))
        .cloned()
        .collect();
    ui.horizontal(|ui| {
        ui.label("Series");
        egui::ComboBox::from_id_salt("series")
            .selected_text(ins.series.clone())
            .height(400.0)
            .show_ui(ui, |ui| {
                for c in &columns {
                    ui.selectable_value(&mut ins.series, c.clone(), c);
                }
            })
            .response
            .accessible_name("Series");
        ui.checkbox(&mut ins.align, "Align runs at the task's start");
    });
    let name = ins.series.clone();
    let align = ins.align;
    Plot::new("inspect-plot")
        .legend(super::legend())
        .x_axis_label(if align {
            "t − task start [s]"
        } else {
            "t [s]"
        })
        .y_axis_label(name.clone())
        .height((ui.available_height() - 10.0).max(200.0))
        .show(ui, |pu| {
            for l in &ins.loaded {
                let (Some(t), Some(v)) = (l.record.values("t"), l.record.values(&name)) else {
                    continue;
                };
                let shift = if align {
                    l.task_start.unwrap_or(0.0)
                } else {
                    0.0
                };
                let step = (l.record.len() / 4000).max(1);
                let pts: Vec<[f64; 2]> = t
                    .iter()
                    .zip(v)
                    .step_by(step)
                    .map(|(t, v)| [t - shift, *v])
                    .filter(|p| p[1].is_finite())
                    .collect();
                let label = l
                    .path
                    .file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().into_owned());
                pu.line(Line::new(label, PlotPoints::from(pts)));
            }
        });
}
