//! "Before the first flight": identifying the vehicle's mass properties (`pam-station
//! identify`, `docs/identification.md`) from the window.
//!
//! The identification flight is an ordinary flight of the session: the built-in excitation (a hover, then
//! the arm and the base excited inside the limits) on the vehicle file's values, armed from here
//! and flown from the Fly tab, so that its live plots, KILL and every failsafe are the usual
//! ones, on the simulated vehicle and on hardware alike. When it has landed, the least squares
//! run on a worker thread from its record; the window shows each estimate ± σ against the file
//! (and the simulated plant's truth), and the operator accepts the result (the
//! identified-parameters file is written beside the joint calibration, and flights fly its
//! values) or rejects it (nothing is written).

use crossbeam_channel::Receiver;
use egui::Ui;
use pam_station::station::identify as ident;
use pam_station::station::{self, LinkChoice, Source};
use pam_station::vehicle::{IdentifiedParams, Vehicle};
use std::path::{Path, PathBuf};

/// An identification that has run.
#[derive(Debug, Clone)]
pub struct Identified {
    /// The report: each estimate ± σ against the file and the truth.
    pub lines: Vec<String>,
    /// The file's contents when every quantity is identified; `None` otherwise.
    pub params: Option<IdentifiedParams>,
    /// What the data do not identify (then nothing can be accepted).
    pub missing: Vec<String>,
    /// Where accepting writes it.
    pub path: PathBuf,
}

/// What the panel asks the app to do.
#[derive(Debug, Clone, PartialEq)]
pub enum IdentifyAction {
    None,
    /// Arm the identification flight.
    Arm,
    /// Write these parameters to the path and fly them.
    Accept(Box<IdentifiedParams>, PathBuf),
    /// Fly the identified values or not (the checkbox).
    UseIdentified(bool),
}

#[derive(Default)]
pub struct IdentifyPanel {
    /// While the identification flight flies: what it is.
    pub flying: Option<Flying>,
    /// The identification running on its worker, from that record.
    working: Option<Receiver<Result<Identified, String>>>,
    /// The last result, until accepted or rejected.
    pub result: Option<Result<Identified, String>>,
    /// What became of the last one (written, rejected, refused).
    pub message: Option<(bool, String)>,
}

/// An identification flight in the air.
pub struct Flying {
    /// Its record.
    pub record: Option<PathBuf>,
    /// How many flights had ended when it armed (the session's count), to know its end from
    /// another's.
    pub ended_before: u64,
    /// The vehicle and link it flies, as they were at arming.
    pub inputs: Inputs,
}

/// What the identification of a record needs, taken from the app when the identification flight arms.
#[derive(Clone)]
pub struct Inputs {
    pub vehicle: Vehicle,
    pub vehicle_source: Source,
    pub choice: LinkChoice,
}

impl IdentifyPanel {
    /// Whether the identification flight is flying or being identified.
    pub fn busy(&self) -> bool {
        self.flying.is_some() || self.working.is_some()
    }

    /// The identification flight has ended with `record` (`None`: it left none) and `failsafe` (why
    /// it ended early, if it did): identify from the record on a worker thread. The GUI thread
    /// never waits for it ([`IdentifyPanel::poll`] collects the result).
    pub fn flight_ended(
        &mut self,
        record: Option<&Path>,
        failsafe: Option<String>,
        inputs: Inputs,
    ) {
        self.flying = None;
        self.message = None;
        if let Some(why) = failsafe {
            self.result = Some(Err(format!(
                "the identification flight ended in a failsafe ({why}): nothing identified"
            )));
            return;
        }
        let Some(record) = record else {
            self.result = Some(Err("the identification flight left no record".into()));
            return;
        };
        let rec_path = station::text_record_path(record);
        let (tx, rx) = crossbeam_channel::bounded(1);
        let spawned = std::thread::Builder::new()
            .name("pam-identify".into())
            .spawn(move || {
                let _ = tx.send(identify(&rec_path, &inputs));
            });
        match spawned {
            Ok(_) => self.working = Some(rx),
            Err(e) => {
                self.result = Some(Err(format!(
                    "cannot start the identification's thread: {e}"
                )))
            }
        }
    }

    /// Collects a finished identification, if any. Never blocks.
    pub fn poll(&mut self) {
        if let Some(rx) = &self.working {
            match rx.try_recv() {
                Ok(r) => {
                    self.result = Some(r);
                    self.working = None;
                }
                Err(crossbeam_channel::TryRecvError::Empty) => {}
                Err(crossbeam_channel::TryRecvError::Disconnected) => {
                    self.result = Some(Err("the identification's thread ended early".into()));
                    self.working = None;
                }
            }
        }
    }
}

/// Identifies `inputs.vehicle` from the identification flight's record at `rec_path`.
fn identify(rec_path: &Path, inputs: &Inputs) -> Result<Identified, String> {
    let rec = pam_station::telemetry::read_record_file(rec_path)
        .map_err(|e| format!("{}: {e}", rec_path.display()))?;
    let v = &inputs.vehicle;
    let flight_s = rec.values("t").map_or(0.0, |t| {
        t.last().copied().unwrap_or(0.0) - t.first().copied().unwrap_or(0.0)
    });
    let outcome = ident::identify_from_record(&rec, v, &inputs.choice, flight_s)
        .map_err(|e| e.to_string())?;
    let source = ident::link_source(&inputs.choice);
    let lines = ident::report_lines(v, &outcome, &source);
    let id = &outcome.identification;
    let params = ident::params_of(v, id, &source, &pam_station::telemetry::record::utc_now());
    Ok(Identified {
        lines,
        params,
        missing: id.properties.not_identified(),
        path: ident::identified_path(v, &inputs.vehicle_source),
    })
}

/// The panel, under "Before the first flight". `can_arm`: why the identification flight cannot be armed
/// now (`None`: it can); `used`: the identified file flights fly now, if any; `use_identified`:
/// the operator's choice to fly it.
pub fn identify_ui(
    ui: &mut Ui,
    p: &mut IdentifyPanel,
    can_arm: Option<&str>,
    used: Option<&str>,
    note: Option<&str>,
    use_identified: bool,
    flying: bool,
) -> IdentifyAction {
    let mut action = IdentifyAction::None;
    p.poll();
    ui.label(egui::RichText::new("Mass properties").strong());
    if arm_ui(ui, p, can_arm) {
        action = IdentifyAction::Arm;
    }
    progress_ui(ui, p);
    if let Some(accepted) = result_ui(ui, &p.result).and_then(|d| decide(p, d)) {
        action = accepted;
    }
    if let Some((ok, m)) = &p.message {
        if *ok {
            ui.label(m);
        } else {
            ui.colored_label(ui.visuals().error_fg_color, m);
        }
    }
    if let Some(on) = use_identified_ui(ui, used, use_identified, flying) {
        action = IdentifyAction::UseIdentified(on);
    }
    if let Some(n) = note {
        ui.colored_label(egui::Color32::from_rgb(220, 140, 0), n);
    }
    action
}

/// The button that arms the identification flight, disabled with the reason on hover while it
/// cannot be armed (or one is flying or being identified). True when it was clicked.
fn arm_ui(ui: &mut Ui, p: &IdentifyPanel, can_arm: Option<&str>) -> bool {
    let button = ui
        .add_enabled(
            can_arm.is_none() && !p.busy(),
            egui::Button::new("Identify: arm the identification flight"),
        )
        .on_hover_text(
            "A hover, then the arm and the base excited inside their limits (about 40 s of flight); \
             fly it from the Fly tab. The mass, the arm's attachment and each link's first moment \
             are then estimated from its record.",
        );
    if let Some(why) = can_arm.filter(|_| !p.busy()) {
        button.on_disabled_hover_text(why);
        false
    } else {
        button.clicked()
    }
}

/// Where the identification is: armed and waiting to be flown, or being identified on its
/// worker (a spinner, and a repaint until it is done).
fn progress_ui(ui: &mut Ui, p: &IdentifyPanel) {
    if p.flying.is_some() {
        ui.label("Calibration armed: take off and fly it in the Fly tab (Fly the whole plan); it is identified when it has landed.");
    }
    if p.working.is_some() {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label("identifying from the identification flight's record…");
        });
        ui.ctx()
            .request_repaint_after(std::time::Duration::from_millis(100));
    }
}

/// What the operator decided about the last result.
enum Decision {
    /// Write these parameters to the path and fly them.
    Accept(IdentifiedParams, PathBuf),
    /// Rejected or dismissed: nothing is written.
    Drop,
}

/// The last result: the report with Accept and Reject, or what was not identified, or the
/// error, with Dismiss. The operator's decision, if one was made this frame.
fn result_ui(ui: &mut Ui, result: &Option<Result<Identified, String>>) -> Option<Decision> {
    let mut decided = None;
    match result {
        Some(Ok(r)) => {
            for l in &r.lines {
                ui.monospace(l);
            }
            if !r.missing.is_empty() {
                ui.colored_label(
                    ui.visuals().error_fg_color,
                    format!(
                        "Not identified, nothing to accept: {}",
                        r.missing.join("; ")
                    ),
                );
                if ui.button("Dismiss").clicked() {
                    decided = Some(Decision::Drop);
                }
            } else if let Some(params) = &r.params {
                ui.horizontal(|ui| {
                    if ui
                        .button("Accept")
                        .on_hover_text(format!(
                            "Writes {} (the vehicle file is not changed) and flies its values",
                            r.path.display()
                        ))
                        .clicked()
                    {
                        decided = Some(Decision::Accept(params.clone(), r.path.clone()));
                    }
                    if ui.button("Reject").clicked() {
                        decided = Some(Decision::Drop);
                    }
                });
            }
        }
        Some(Err(e)) => {
            ui.colored_label(ui.visuals().error_fg_color, e);
            if ui.button("Dismiss").clicked() {
                decided = Some(Decision::Drop);
            }
        }
        None => {}
    }
    decided
}

/// Applies the operator's decision: the result goes either way; a rejected result that could
/// have been accepted says that nothing was written. The action for the app when accepted.
fn decide(p: &mut IdentifyPanel, d: Decision) -> Option<IdentifyAction> {
    match d {
        Decision::Accept(params, path) => {
            p.result = None;
            Some(IdentifyAction::Accept(Box::new(params), path))
        }
        Decision::Drop => {
            if matches!(&p.result, Some(Ok(r)) if r.missing.is_empty()) {
                p.message = Some((true, "rejected: nothing written".into()));
            }
            p.result = None;
            None
        }
    }
}

/// The switch between the identified values and the vehicle file's (fixed in flight), or that
/// nothing is identified on this link yet. The new choice when the operator changed it.
fn use_identified_ui(
    ui: &mut Ui,
    used: Option<&str>,
    use_identified: bool,
    flying: bool,
) -> Option<bool> {
    match used {
        Some(name) => {
            let mut on = use_identified;
            ui.add_enabled(
                !flying,
                egui::Checkbox::new(&mut on, format!("Fly the identified values of {name}")),
            )
            .on_hover_text("Off: fly the vehicle file's values (the file is never changed)")
            .on_disabled_hover_text("not in flight: the flying vehicle keeps its values")
            .changed()
            .then_some(on)
        }
        None if !use_identified => {
            let mut on = false;
            ui.add_enabled(
                !flying,
                egui::Checkbox::new(&mut on, "Fly identified values when there are some"),
            )
            .changed()
            .then_some(true)
        }
        None => {
            ui.weak("Flights fly the vehicle file's values: nothing identified on this link yet.");
            None
        }
    }
}
