//! The trajectory designer: presets, load and save, and every flat output's parameters.
//! Every edit recomputes the preview.

use super::preview::Preview;
use egui::{DragValue, Ui};
use pam_station::flatness::{Envelope, Form, Sinusoid, Trajectory};
use pam_station::vehicle::Vehicle;

/// One flat output as the operator edits it; angles in degrees where the label says so.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub offset: f64,
    pub amplitude: f64,
    pub omega: f64,
    pub phase_deg: f64,
}

pub struct Designer {
    pub name: String,
    pub form: Form,
    pub ramp: f64,
    pub duration: f64,
    /// x [m], z [m], then each link's absolute angle q [deg].
    pub rows: Vec<Row>,
    /// Labels of the rows: `x`, `z`, `q_1_1`, …
    pub labels: Vec<String>,
    /// The file to load from or save to.
    pub path: String,
    pub message: Option<(bool, String)>,
    pub preview: Preview,
    /// Set when an edit needs a new preview.
    pub dirty: bool,
}

fn link_labels(vehicle: &Vehicle) -> Vec<String> {
    let mut labels = vec!["x".to_string(), "z".to_string()];
    for (i, arm) in vehicle.arms.iter().enumerate() {
        for j in 0..arm.links.len() {
            labels.push(format!("q_{}_{}", i + 1, j + 1));
        }
    }
    labels
}

impl Designer {
    pub fn new(vehicle: &Vehicle, task: &Trajectory) -> Self {
        let mut d = Self {
            name: String::new(),
            form: Form::Base,
            ramp: 0.0,
            duration: 0.0,
            rows: Vec::new(),
            labels: link_labels(vehicle),
            path: String::new(),
            message: None,
            preview: Preview::default(),
            dirty: true,
        };
        d.set(task);
        d
    }

    /// Replaces every field with `task`'s.
    pub fn set(&mut self, task: &Trajectory) {
        self.name = task.name.clone();
        self.form = task.form;
        self.ramp = task.envelope.ramp;
        self.duration = task.envelope.duration;
        let row = |s: &Sinusoid, deg: bool| Row {
            offset: if deg { s.offset.to_degrees() } else { s.offset },
            amplitude: if deg {
                s.amplitude.to_degrees()
            } else {
                s.amplitude
            },
            omega: s.omega,
            phase_deg: s.phase.to_degrees(),
        };
        self.rows = vec![row(&task.x, false), row(&task.z, false)];
        self.rows.extend(task.q.iter().map(|q| row(q, true)));
        self.dirty = true;
    }

    /// The task the fields describe, in SI units and radians.
    pub fn task(&self) -> Trajectory {
        let s = |r: &Row, deg: bool| Sinusoid {
            offset: if deg { r.offset.to_radians() } else { r.offset },
            amplitude: if deg {
                r.amplitude.to_radians()
            } else {
                r.amplitude
            },
            omega: r.omega,
            phase: r.phase_deg.to_radians(),
        };
        Trajectory {
            name: self.name.clone(),
            form: self.form,
            envelope: Envelope {
                ramp: self.ramp,
                duration: self.duration,
            },
            x: s(&self.rows[0], false),
            z: s(&self.rows[1], false),
            q: self.rows[2..].iter().map(|r| s(r, true)).collect(),
        }
    }

    /// Loads a trajectory file or a preset name (`a`, `b`, `c`).
    pub fn load(&mut self, spec: &str, vehicle: &Vehicle) {
        match pam_station::station::load_trajectory(spec, vehicle) {
            Ok((t, source)) => {
                self.set(&t);
                self.message = Some((true, format!("loaded {}", source.name)));
            }
            Err(e) => self.message = Some((false, e.to_string())),
        }
    }

    /// Saves the fields to `self.path`; the file reads back with the same values.
    pub fn save(&mut self, vehicle: &Vehicle) {
        if self.path.trim().is_empty() {
            self.message = Some((false, "save: type a file name first".into()));
            return;
        }
        let text = self.task().to_toml(vehicle);
        let path = self.path.trim().to_string();
        self.message = Some(match std::fs::write(&path, text) {
            Ok(()) => (true, format!("saved {path}")),
            Err(e) => (false, format!("{path}: cannot write: {e}")),
        });
    }
}

/// The designer panel.
pub fn designer_ui(ui: &mut Ui, d: &mut Designer, vehicle: &Vehicle) {
    file_row_ui(ui, d, vehicle);
    if let Some((ok, m)) = &d.message {
        let color = if *ok {
            ui.visuals().text_color()
        } else {
            ui.visuals().error_fg_color
        };
        ui.colored_label(color, m);
    }
    let mut changed = envelope_row_ui(ui, d);
    ui.label(
        "Each output is offset + amplitude · e(t) · sin(ω t + phase), e the C⁴ ramp envelope.",
    );
    changed |= outputs_grid_ui(ui, d);
    if changed {
        d.dirty = true;
    }
}

/// The row of presets and the trajectory file with its Load and Save buttons.
fn file_row_ui(ui: &mut Ui, d: &mut Designer, vehicle: &Vehicle) {
    ui.horizontal(|ui| {
        ui.label("Preset:");
        for p in ["a", "b", "c"] {
            if ui
                .button(format!("({p})"))
                .on_hover_text(format!("Table I trajectory ({p})"))
                .clicked()
            {
                d.load(p, vehicle);
            }
        }
        ui.separator();
        ui.label("File:");
        ui.add(
            egui::TextEdit::singleline(&mut d.path)
                .desired_width(220.0)
                .hint_text("trajectory.toml"),
        )
        .accessible_name("Trajectory file");
        if ui.button("Load").clicked() {
            let p = d.path.trim().to_string();
            if p.is_empty() {
                d.message = Some((false, "load: type a file name first".into()));
            } else {
                d.load(&p, vehicle);
            }
        }
        if ui.button("Save").clicked() {
            d.save(vehicle);
        }
    });
}

/// The row of the task's name, what its outputs are, its ramp and its duration. True when
/// one of them was edited.
fn envelope_row_ui(ui: &mut Ui, d: &mut Designer) -> bool {
    let mut changed = false;
    ui.horizontal(|ui| {
        ui.label("Name");
        changed |= ui
            .add(egui::TextEdit::singleline(&mut d.name).desired_width(120.0))
            .accessible_name("Trajectory name")
            .changed();
        ui.label("Outputs are");
        egui::ComboBox::from_id_salt("form")
            .selected_text(match d.form {
                Form::Base => "P0 (VTOL CoM)",
                Form::EndEffector => "arm 1's end effector",
            })
            .show_ui(ui, |ui| {
                changed |= ui
                    .selectable_value(&mut d.form, Form::Base, "P0 (VTOL CoM)")
                    .changed();
                changed |= ui
                    .selectable_value(&mut d.form, Form::EndEffector, "arm 1's end effector")
                    .changed();
            })
            .response
            .accessible_name("Outputs are");
        let l = ui.label("Ramp [s]");
        changed |= ui
            .add(DragValue::new(&mut d.ramp).range(0.0..=30.0).speed(0.05))
            .labelled_by(l.id)
            .changed();
        let l = ui.label("Duration [s]");
        changed |= ui
            .add(
                DragValue::new(&mut d.duration)
                    .range(0.0..=600.0)
                    .speed(0.1),
            )
            .labelled_by(l.id)
            .changed();
    });
    changed
}

/// The grid of flat outputs: one row each, its offset, amplitude, ω and phase. True when a
/// value was edited.
fn outputs_grid_ui(ui: &mut Ui, d: &mut Designer) -> bool {
    let mut changed = false;
    egui::Grid::new("outputs")
        .striped(true)
        .num_columns(5)
        .show(ui, |ui| {
            ui.strong("output");
            ui.strong("offset");
            ui.strong("amplitude");
            ui.strong("ω [rad/s]");
            ui.strong("phase [deg]");
            ui.end_row();
            for (k, row) in d.rows.iter_mut().enumerate() {
                let (unit, label) = if k < 2 {
                    ("m", d.labels[k].clone())
                } else {
                    ("deg", d.labels[k].clone())
                };
                ui.label(&label);
                let speed = if k < 2 { 0.01 } else { 0.5 };
                for (name, v, s, u) in [
                    ("offset", &mut row.offset, speed, unit),
                    ("amplitude", &mut row.amplitude, speed, unit),
                    ("omega", &mut row.omega, 0.01, "rad/s"),
                    ("phase", &mut row.phase_deg, 1.0, "deg"),
                ] {
                    let r = ui
                        .add(
                            DragValue::new(v)
                                .speed(s)
                                .suffix(format!(" {u}"))
                                .max_decimals(4),
                        )
                        .accessible_name(format!("{label} {name} [{u}]"))
                        .on_hover_text(format!("{label} {name} [{u}]"));
                    changed |= r.changed();
                }
                ui.end_row();
            }
        });
    changed
}
