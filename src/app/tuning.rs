//! Gain tuning: every gain of Table I and the feed-forward mode, editable while flying (the loop
//! applies a change bumplessly at its next tick), bounded, reset to the file's values, saved to a
//! gains file. The vehicle file is never written.

use super::session::Session;
use egui::{DragValue, Ui};
use pam_station::analysis::step::{self as step_model, StepMetrics, StepResponse, StepSpec};
use pam_station::analysis::{self, Analysis, GainBound, ModeKind};
use pam_station::flatness::FeedForwardMode;
use pam_station::flight::OperatorCommand;
use pam_station::link::StatePath;
use pam_station::sim::ModelKind;
use pam_station::station::stability;
use pam_station::vehicle::{Gains, Vehicle};
use std::sync::mpsc;

/// Until the analysis has bounded a gain: up to this many times its file value (or [`FLOOR`]
/// when the file has 0). A yaw gain, which the planar analysis does not see, keeps this bound.
pub const BOUND_FACTOR: f64 = 5.0;
pub const FLOOR: f64 = 1.0;
/// The edit range reaches this far past the largest stable value, so that an unstable edit is
/// possible but must be confirmed.
pub const PAST_STABLE: f64 = 1.5;

/// The closed-loop analysis of the gains being edited, on the model the flight flies.
pub struct Margins {
    pub model: (ModelKind, StatePath),
    /// The gains the result is for.
    pub for_gains: Option<Gains>,
    pub result: Option<Result<Analysis, String>>,
    /// How long the last analysis took [ms].
    pub took_ms: f64,
    /// Stable intervals of each planar gain, computed on a worker for `bounds_for`.
    pub bounds: Vec<GainBound>,
    bounds_for: Option<Gains>,
    worker: Option<mpsc::Receiver<(Gains, Vec<GainBound>)>>,
    /// When the analysed gains last changed.
    changed_at: std::time::Instant,
}

/// How long the gains must rest before their stable intervals are recomputed.
pub const BOUNDS_DEBOUNCE: std::time::Duration = std::time::Duration::from_millis(500);

impl Margins {
    pub fn new(model: (ModelKind, StatePath)) -> Self {
        Self {
            model,
            for_gains: None,
            result: None,
            took_ms: 0.0,
            bounds: Vec::new(),
            bounds_for: None,
            worker: None,
            changed_at: std::time::Instant::now(),
        }
    }

    /// Re-analyses when the gains changed: a few ms, so on every edit. The stable intervals
    /// are recomputed only on the ground (`flying` false), once the gains have rested for
    /// [`BOUNDS_DEBOUNCE`]: a second of arithmetic on the other core must not crowd the loop's
    /// (a kittest saw a 9 ms tick while it ran in flight); in flight the ranges stay those of
    /// the gains the flight armed with, and every edit is still analysed in full before it goes.
    pub fn update(&mut self, vehicle: &Vehicle, gains: &Gains, flying: bool) {
        if self.for_gains.as_ref() != Some(gains) {
            let t0 = std::time::Instant::now();
            self.result = Some(
                stability::analyse_hover(vehicle, gains, self.model.0, self.model.1, None)
                    .map(|(a, _, _)| a)
                    .map_err(|e| e.to_string()),
            );
            self.took_ms = t0.elapsed().as_secs_f64() * 1e3;
            self.for_gains = Some(gains.clone());
            self.changed_at = std::time::Instant::now();
        }
        // The bounds take a second: a worker computes them, the window never waits.
        if let Some(rx) = &self.worker {
            match rx.try_recv() {
                Ok((g, b)) => {
                    self.bounds = b;
                    self.bounds_for = Some(g);
                    self.worker = None;
                }
                Err(mpsc::TryRecvError::Empty) => return,
                Err(mpsc::TryRecvError::Disconnected) => self.worker = None,
            }
        }
        let rested = self.changed_at.elapsed() >= BOUNDS_DEBOUNCE;
        if !flying && rested && self.bounds_for.as_ref() != Some(gains) && self.worker.is_none() {
            let (tx, rx) = mpsc::channel();
            let (v, g, model) = (vehicle.clone(), gains.clone(), self.model);
            let spawned = std::thread::Builder::new()
                .name("gain-bounds".into())
                .spawn(move || {
                    // Lowest priority: a second of arithmetic must not crowd the loop or the
                    // window (on Linux this nices only the calling thread).
                    // SAFETY: setpriority has no memory effects; a failure leaves the priority.
                    unsafe {
                        libc::setpriority(libc::PRIO_PROCESS, 0, 19);
                    }
                    let cfg = stability::loop_config(&v, model.0, model.1);
                    let b = stability::hover_point(&v, None, FeedForwardMode::Dynamic)
                        .and_then(|op| analysis::gain_bounds(&v, &g, &cfg, &op))
                        .unwrap_or_default();
                    let _ = tx.send((g, b));
                });
            if spawned.is_ok() {
                self.worker = Some(rx);
            }
        }
    }

    /// True when the stable intervals are those of `gains` (computed, or found not to exist).
    pub fn bounds_ready(&self, gains: &Gains) -> bool {
        self.bounds_for.as_ref() == Some(gains)
    }

    /// The stable interval of a gains-file field, if known.
    pub fn bound(&self, field: &str) -> Option<&GainBound> {
        self.bounds.iter().find(|b| b.field == field)
    }

    /// Why an edit must be confirmed in flight: a mode unstable or barely damped.
    pub fn warning(&self) -> Option<String> {
        let a = self.result.as_ref()?.as_ref().ok()?;
        let m = a.least_damped()?;
        if !a.stable {
            Some(format!(
                "the {} mode would be unstable (ζ = {:.3} at {:.2} Hz)",
                m.name, m.damping, m.frequency_hz
            ))
        } else if m.damping < stability::MIN_SAFE_DAMPING {
            Some(format!(
                "the {} mode would be barely damped (ζ = {:.3} at {:.2} Hz)",
                m.name, m.damping, m.frequency_hz
            ))
        } else {
            None
        }
    }
}

/// The field an analysis bound is for: roll and y take pitch's and x's (the planar analysis
/// sees the x–z plane; the loaded roll and pitch inertias are alike).
fn planar_field(name: &str, axis: usize) -> Option<String> {
    let axis = match (name, axis) {
        ("k_r0_p" | "k_r0_d", 0) => 1,
        ("k_r0_p" | "k_r0_d", 2) => return None, // yaw
        ("k_p0_p" | "k_p0_d", 1) => 0,
        _ => axis,
    };
    Some(format!("vtol.{name}[{axis}]"))
}

pub struct Tuning {
    /// The gains file's values.
    pub file: Gains,
    /// What the operator set.
    pub edit: Gains,
    pub mode: FeedForwardMode,
    pub save_path: String,
    pub message: Option<(bool, String)>,
    pub step: StepTest,
    pub margins: Margins,
    /// An edit held back in flight until the operator confirms it (the reason names the mode).
    pub pending: Option<(Gains, String)>,
    /// The gains the loop was last sent (or armed with), and when they went out.
    pub sent: Option<Gains>,
    pub sent_at: Option<std::time::Instant>,
}

impl Tuning {
    pub fn new(gains: Gains, mode: FeedForwardMode, save_path: String) -> Self {
        Self {
            file: gains.clone(),
            edit: gains,
            mode,
            save_path,
            message: None,
            step: StepTest::default(),
            margins: Margins::new((ModelKind::Realistic, StatePath::Sim)),
            pending: None,
            sent: None,
            sent_at: None,
        }
    }

    /// Keeps the closed-loop analysis and the stable intervals current for the gains being
    /// edited, on the model the session flies: every frame, whatever tab is open, so that the
    /// bounds are there whenever a gain can be edited (arming waits for them).
    pub fn update_margins(&mut self, session: &Session, vehicle: &Vehicle) {
        self.margins.model = session.choice.analysis_model();
        self.margins
            .update(vehicle, &self.edit, session.is_flying());
    }

    pub fn bound(file_value: f64) -> f64 {
        if file_value > 0.0 {
            file_value * BOUND_FACTOR
        } else {
            FLOOR
        }
    }

    /// The gains as a gains file, through the one writer beside its parser.
    pub fn to_toml(g: &Gains, vehicle: &Vehicle) -> String {
        g.to_toml(
            vehicle,
            &["Controller gains (Table I), saved by pam-station's tuning panel.".to_string()],
        )
    }
}

/// The fraction of a gain that its − and + buttons step by.
pub const GAIN_STEP: f64 = 0.1;

/// One gain's field with its − and + buttons. Returns true when an edit is *committed*: Enter or
/// leaving the field after typing, the end of a drag, a button. A value being typed or dragged
/// is never reported, so it never reaches the loop. `computing`: the stable intervals are
/// being computed for these gains (the range shown until then is not one).
fn gain(
    ui: &mut Ui,
    name: &str,
    v: &mut f64,
    file: f64,
    bound: Option<&GainBound>,
    computing: bool,
) -> bool {
    let (hi, hint) = match bound {
        Some(b) => {
            let hi = (b.max * PAST_STABLE).max(*v).max(1e-3);
            (
                hi,
                format!(
                    "{name}: stable from {:.4} to {:.4} with the other gains as they are (file value {file}); beyond, an edit in flight asks first",
                    b.min, b.max
                ),
            )
        }
        None if computing => {
            let hi = Tuning::bound(file).max(*v);
            (
                hi,
                format!("{name}: its stable interval is being computed (file value {file})"),
            )
        }
        None => {
            let hi = Tuning::bound(file).max(*v);
            (
                hi,
                format!(
                    "{name}: 0 to {hi}, no stable interval from the planar analysis (file value {file})"
                ),
            )
        }
    };
    // An edited gain stands out against the file's values (a blue field, the file's value on
    // hover), so the operator sees at a glance what the flight flies differently.
    let edited = (*v - file).abs() > 1e-12 * file.abs().max(1.0);
    let step = GAIN_STEP * v.abs().max(file.abs()).max(1e-3);
    let mut committed = false;
    ui.horizontal(|ui| {
        ui.spacing_mut().item_spacing.x = 2.0;
        let mut r = ui
            .scope(|ui| {
                if edited {
                    let w = &mut ui.visuals_mut().widgets;
                    let tint = egui::Color32::from_rgb(40, 80, 150);
                    w.inactive.bg_fill = tint;
                    w.inactive.weak_bg_fill = tint;
                }
                ui.add(
                    DragValue::new(v)
                        .range(0.0..=hi)
                        .speed((hi / 500.0).max(1e-4))
                        .max_decimals(4)
                        // Typed text becomes the value on Enter or when the field is left.
                        .update_while_editing(false),
                )
            })
            .inner
            .accessible_name(name.to_string())
            .on_hover_text(if edited {
                format!("{hint}; EDITED: the file has {file}")
            } else {
                hint
            });
        if let Some(b) = bound {
            if *v > b.max || *v < b.min {
                r = r.highlight();
            }
        }
        committed = (r.changed() && !r.dragged()) || r.drag_stopped();
        for (label, sign) in [("−", -1.0), ("+", 1.0)] {
            if ui
                .small_button(label)
                .accessible_name(format!("{name} {label}"))
                .on_hover_text(format!("{label}{:.0} %", GAIN_STEP * 100.0))
                .clicked()
            {
                *v = (*v + sign * step).clamp(0.0, hi);
                committed = true;
            }
        }
    });
    committed
}

/// The tuning panel; sends changed gains and mode to a running flight.
pub fn tuning_ui(ui: &mut Ui, t: &mut Tuning, session: &Session, vehicle: &Vehicle) {
    follow_loop(t, session);
    t.update_margins(session, vehicle);
    let computing = !t.margins.bounds_ready(&t.edit) && !session.is_flying();
    ui.heading("Gains (eq. 3, 6, 7, 8)");
    ui.label(
        "Each gain's range comes from the closed-loop analysis (hover over a field for its stable interval). Changes apply at the loop's next tick, bumplessly.",
    );
    margins_ui(ui, &t.margins);
    let ranges = Ranges {
        file: &t.file,
        margins: &t.margins,
        computing,
    };
    let mut changed = vtol_gains_ui(ui, &mut t.edit.vtol, &ranges);
    changed |= joint_gains_ui(ui, &mut t.edit.arms, vehicle, &ranges);
    ui.horizontal(|ui| {
        ui.label("Feed-forward");
        for m in FeedForwardMode::ALL {
            if ui.selectable_value(&mut t.mode, m, m.as_str()).changed() && session.is_flying() {
                session.send(OperatorCommand::FeedForward(m));
            }
        }
    });
    changed |= file_row_ui(ui, t, vehicle);
    if changed && session.is_flying() {
        // The analysis of the new gains runs now (a few ms), before anything is sent.
        t.margins.update(vehicle, &t.edit, session.is_flying());
        match t.margins.warning() {
            Some(why) => t.pending = Some((t.edit.clone(), why)),
            None => {
                t.pending = None;
                send_gains(t, session);
            }
        }
    }
    if !session.is_flying() {
        t.pending = None;
    }
    pending_ui(ui, t, session);
    if let Some((ok, m)) = &t.message {
        if *ok {
            ui.label(m);
        } else {
            ui.colored_label(ui.visuals().error_fg_color, m);
        }
    }
    if let Some(s) = session.latest.filter(|_| session.is_flying()) {
        let g = s.gains.vtol;
        ui.label(format!(
            "Controller reports (tick {}): K^P_p0 = [{}, {}, {}] N/m, k^P_1 = {}",
            s.tick, g.k_p0_p[0], g.k_p0_p[1], g.k_p0_p[2], s.gains.k_p[0]
        ));
    }
}

/// Keeps the panel on what the loop flies: the armed gains until an edit is sent, and after
/// the divergence alarm reverted the gains, the loop's gains in place of the edit.
fn follow_loop(t: &mut Tuning, session: &Session) {
    // What the loop flies: the armed gains until an edit is sent.
    if !session.is_flying() {
        t.sent = None;
    } else if t.sent.is_none() {
        t.sent = Some(t.edit.clone());
    }
    // After the alarm reverted the gains, the panel shows what the loop flies.
    if let Some(s) = session.latest.filter(|_| session.is_flying()) {
        let reverted = s
            .alarm
            .as_ref()
            .is_some_and(|a| a.action == pam_station::flight::AlarmAction::RevertedGains);
        if reverted && s.gains.vtol != t.edit.vtol {
            t.edit.vtol = s.gains.vtol;
            let mut k = 0;
            for arm in &mut t.edit.arms {
                for j in 0..arm.k_p.len() {
                    arm.k_p[j] = s.gains.k_p[k];
                    arm.k_d[j] = s.gains.k_d[k];
                    k += 1;
                }
            }
            t.sent = Some(t.edit.clone());
            t.pending = None;
            t.message = Some((
                false,
                "the divergence alarm reverted the gains: the panel shows the loop's".into(),
            ));
        }
    }
}

/// What the gain grids bound their fields by: the file's values, the stable intervals, and
/// whether those are still being computed.
struct Ranges<'a> {
    file: &'a Gains,
    margins: &'a Margins,
    computing: bool,
}

/// The VTOL's gains, one row per gain and a column per axis. True when an edit was committed.
fn vtol_gains_ui(ui: &mut Ui, e: &mut pam_station::vehicle::VtolGains, r: &Ranges) -> bool {
    let mut changed = false;
    egui::Grid::new("vtol-gains").striped(true).show(ui, |ui| {
        ui.strong("VTOL");
        for axis in ["x", "y", "z"] {
            ui.strong(axis);
        }
        ui.end_row();
        let f = r.file.vtol;
        for (label, field, unit, v, fv) in [
            ("K^P_p0", "k_p0_p", "N/m", &mut e.k_p0_p, f.k_p0_p),
            ("K^D_p0", "k_p0_d", "N s/m", &mut e.k_p0_d, f.k_p0_d),
            ("K^P_R0", "k_r0_p", "N m/rad", &mut e.k_r0_p, f.k_r0_p),
            ("K^D_R0", "k_r0_d", "N m s/rad", &mut e.k_r0_d, f.k_r0_d),
        ] {
            ui.label(format!("{label} [{unit}]"));
            for (k, axis) in ["x", "y", "z"].iter().enumerate() {
                let b = planar_field(field, k).and_then(|n| r.margins.bound(&n));
                changed |= gain(
                    ui,
                    &format!("{label} {axis} [{unit}]"),
                    &mut v[k],
                    fv[k],
                    b,
                    r.computing,
                );
            }
            ui.end_row();
        }
    });
    changed
}

/// The joints' gains, one row per link of each arm of `vehicle`: k^P (its unit by the
/// actuator's kind) and k^D. True when an edit was committed.
fn joint_gains_ui(
    ui: &mut Ui,
    edit: &mut [pam_station::vehicle::ArmGains],
    vehicle: &Vehicle,
    r: &Ranges,
) -> bool {
    let mut changed = false;
    egui::Grid::new("joint-gains").striped(true).show(ui, |ui| {
        ui.strong("joint");
        ui.strong("k^P");
        ui.strong("k^D [N m s/rad]");
        ui.end_row();
        for (i, (arm, (ea, fa))) in vehicle
            .arms
            .iter()
            .zip(edit.iter_mut().zip(&r.file.arms))
            .enumerate()
        {
            for (j, link) in arm.links.iter().enumerate() {
                let unit = match link.actuator.kind {
                    pam_station::vehicle::ActuatorKind::Torque => "N m/rad",
                    pam_station::vehicle::ActuatorKind::Velocity => "1/s",
                };
                ui.label(format!("{} {} [{unit}]", arm.name, j + 1));
                changed |= gain(
                    ui,
                    &format!("k^P {}_{} [{unit}]", i + 1, j + 1),
                    &mut ea.k_p[j],
                    fa.k_p[j],
                    r.margins.bound(&format!("arms[{i}].k_p[{j}]")),
                    r.computing,
                );
                changed |= gain(
                    ui,
                    &format!("k^D {}_{} [N m s/rad]", i + 1, j + 1),
                    &mut ea.k_d[j],
                    fa.k_d[j],
                    r.margins.bound(&format!("arms[{i}].k_d[{j}]")),
                    r.computing,
                );
                ui.end_row();
            }
        }
    });
    changed
}

/// Reset to file, and the gains file to save to with its Save button (the gains are checked
/// first). True when the reset changed the edit.
fn file_row_ui(ui: &mut Ui, t: &mut Tuning, vehicle: &Vehicle) -> bool {
    let mut changed = false;
    ui.horizontal(|ui| {
        if ui.button("Reset to file").clicked() {
            t.edit = t.file.clone();
            changed = true;
        }
        ui.add(egui::TextEdit::singleline(&mut t.save_path).desired_width(240.0))
            .accessible_name("Gains file to save");
        if ui.button("Save gains").clicked() {
            let path = t.save_path.trim().to_string();
            let mut check = t.edit.clone();
            t.message = Some(match check.validate(vehicle) {
                Err(e) => (false, format!("gains: {e}")),
                Ok(()) => match std::fs::write(&path, Tuning::to_toml(&t.edit, vehicle)) {
                    Ok(()) => (true, format!("saved {path}")),
                    Err(e) => (false, format!("{path}: cannot write: {e}")),
                },
            });
        }
    });
    changed
}

/// An edit held back in flight: why, Send anyway, and Undo the edit (back to what the loop
/// was last sent).
fn pending_ui(ui: &mut Ui, t: &mut Tuning, session: &Session) {
    if let Some((_, why)) = t.pending.clone() {
        ui.colored_label(
            ui.visuals().warn_fg_color,
            format!("Not sent: {why}. The loop keeps its current gains."),
        );
        ui.horizontal(|ui| {
            if ui
                .button(format!("Send anyway: {why}"))
                .on_hover_text(
                    "The divergence alarm watches the flight; Stop, Land and KILL still work.",
                )
                .clicked()
            {
                t.pending = None;
                send_gains(t, session);
            }
            if ui.button("Undo the edit").clicked() {
                if let Some(g) = t.sent.clone() {
                    t.edit = g;
                }
                t.pending = None;
            }
        });
    }
}

fn send_gains(t: &mut Tuning, session: &Session) {
    let ok = session.send(OperatorCommand::Gains(Box::new(t.edit.clone())));
    if ok {
        t.sent = Some(t.edit.clone());
        t.sent_at = Some(std::time::Instant::now());
    }
    t.message = Some((
        ok,
        if ok {
            "gains sent".into()
        } else {
            "the loop did not take the gains".into()
        },
    ));
}

/// The current gains' dominant modes and delay margin, in one or two lines.
pub fn margins_ui(ui: &mut Ui, m: &Margins) {
    let (model, state) = m.model;
    let on = format!(
        "{model} model{}",
        if model == ModelKind::Realistic {
            match state {
                StatePath::Sim => ", 5 ms state latency",
                StatePath::Mocap => ", mocap 8 ms latency",
            }
        } else {
            ""
        }
    );
    match &m.result {
        None => {
            ui.label("Closed loop: not analysed yet");
        }
        Some(Err(e)) => {
            ui.colored_label(ui.visuals().error_fg_color, format!("Closed loop: {e}"));
        }
        Some(Ok(a)) => {
            let modes: Vec<String> = a
                .modes
                .iter()
                .filter(|x| x.kind == ModeKind::Plant && x.frequency_hz > 0.0)
                .take(3)
                .map(|x| format!("{} {:.2} Hz ζ = {:.3}", x.name, x.frequency_hz, x.damping))
                .collect();
            let margin = if !a.stable {
                "UNSTABLE".to_string()
            } else if a.delay_margin.is_finite() {
                format!("delay margin {:.0} ms", a.delay_margin * 1e3)
            } else {
                "no latency destabilises it".to_string()
            };
            let text = format!(
                "Closed loop in hover ({on}): {}; {margin} (analysed in {:.1} ms)",
                modes.join(", "),
                m.took_ms
            );
            let least = a.least_damped().map(|x| x.damping).unwrap_or(1.0);
            if !a.stable || least < stability::MIN_SAFE_DAMPING {
                ui.colored_label(ui.visuals().error_fg_color, text);
            } else if least < 0.3 || a.delay_margin < 0.03 {
                ui.colored_label(ui.visuals().warn_fg_color, text);
            } else {
                ui.label(text);
            }
        }
    }
}

/// How far the window's prediction of a step test reaches [s].
pub const PREDICTION_S: f64 = 5.0;

/// What a prediction was computed for: the output, the step [SI], the gains, the model, and
/// the hover pose (P0's altitude and the links' absolute angles).
type PredictedFor = (usize, f64, Gains, (ModelKind, StatePath), f64, Vec<f64>);

/// The step test's settings and the response collected so far.
pub struct StepTest {
    /// 0 = x, 1 = z, 2 + k = link k's absolute angle.
    pub output: usize,
    /// The step [m] for x and z, [deg] for a link angle.
    pub delta: f64,
    /// The C⁴ transition's length [s]; 0: a reference step (what the prediction is for).
    pub duration: f64,
    pub check: Option<Result<(), String>>,
    /// Loop time of the step's start [s] and the output's reference just before it.
    pub started: Option<(f64, f64)>,
    pub t: Vec<f64>,
    pub y: Vec<f64>,
    pub y_ref: Vec<f64>,
    pub last_tick: u64,
    /// The stepped output's reference on the last sample before the step test.
    before: Option<f64>,
    /// The linearised loop's response to a reference step of this size, for the gains on
    /// screen on the session's model, delay included (`analysis::step`).
    pub prediction: Option<Result<StepResponse, String>>,
    predicted_for: Option<PredictedFor>,
}

impl Default for StepTest {
    fn default() -> Self {
        Self {
            output: 1,
            delta: 0.1,
            duration: 2.0,
            check: None,
            started: None,
            t: Vec::new(),
            y: Vec::new(),
            y_ref: Vec::new(),
            last_tick: 0,
            before: None,
            prediction: None,
            predicted_for: None,
        }
    }
}

impl StepTest {
    /// The step in SI units (radians for link angles).
    pub fn delta_si(&self) -> f64 {
        if self.output >= 2 {
            self.delta.to_radians()
        } else {
            self.delta
        }
    }

    /// Whether the step is a reference step (duration 0), the one the prediction is for.
    pub fn is_reference_step(&self) -> bool {
        self.duration == 0.0
    }

    /// The measured response's metrics, on its change since the step (`None` before a step).
    pub fn measured_metrics(&self) -> Option<StepMetrics> {
        let (_, y0) = self.started?;
        let dy: Vec<f64> = self.y.iter().map(|v| v - y0).collect();
        Some(step_model::metrics(&self.t, &dy, self.delta_si()))
    }

    /// The prediction's metrics, when there is one.
    pub fn predicted_metrics(&self) -> Option<StepMetrics> {
        let p = self.prediction.as_ref()?.as_ref().ok()?;
        Some(step_model::metrics(&p.t, &p.y, self.delta_si()))
    }

    /// Keeps the prediction on the step, the gains on screen, the model and the hover pose
    /// (`task`'s rest pose): recomputed (a few ms) only when one of them changed.
    fn predict(
        &mut self,
        vehicle: &Vehicle,
        gains: &Gains,
        model: (ModelKind, StatePath),
        task: &pam_station::flatness::Trajectory,
    ) {
        let z0 = task.z.offset;
        let q: Vec<f64> = task.q.iter().map(|s| s.offset).collect();
        let key = (self.output, self.delta_si(), gains.clone(), model, z0, q);
        if self.predicted_for.as_ref() == Some(&key) {
            return;
        }
        let cfg = stability::loop_config(vehicle, model.0, model.1);
        let spec = StepSpec {
            z0,
            q: key.5.clone(),
            output: self.output,
            delta: key.1,
        };
        self.prediction = Some(
            step_model::predict(vehicle, gains, &cfg, &spec, PREDICTION_S)
                .map_err(|e| e.to_string()),
        );
        self.predicted_for = Some(key);
    }

    /// Collects the response from the samples that arrived since the last frame: those of the
    /// step test, timed from the step's start.
    fn collect(&mut self, session: &Session, vehicle: &Vehicle) {
        let since = self.last_tick;
        for s in session.history.iter().filter(|s| s.tick > since) {
            self.last_tick = s.tick;
            let (y, r) = output_of(vehicle, s, self.output);
            if s.phase != pam_station::flight::Phase::StepTest {
                // The reference before the step: where a reference step starts from (its first
                // sample already has the stepped reference).
                self.before = Some(r);
            } else {
                let y0 = self.before.unwrap_or(r);
                let (t0, _) = *self.started.get_or_insert((s.t, y0));
                self.t.push(s.t - t0);
                self.y.push(y);
                self.y_ref.push(r);
            }
        }
    }
}

/// Measured and reference value of flat output `output` in a sample: x0, z0, or link k's
/// absolute angle (the pitch plus the relative angles of its arm up to k).
pub fn output_of(vehicle: &Vehicle, s: &pam_station::flight::Sample, output: usize) -> (f64, f64) {
    match output {
        0 => (s.p0[0], s.p0_d[0]),
        1 => (s.p0[2], s.p0_d[2]),
        o => {
            // The measured absolute link angle q_k = θ0 + Σ θ (CONVENTIONS §1).
            let k = o - 2;
            let n = vehicle.link_count();
            if k >= n {
                return (f64::NAN, f64::NAN);
            }
            let mut q = [0.0; pam_station::vehicle::MAX_LINKS];
            vehicle.absolute_from_relative(s.theta0, &s.theta[..n], &mut q[..n]);
            (q[k], s.q_d[k])
        }
    }
}

/// The step test panel: choose, check, step, and the response with its rise time and overshoot.
pub fn step_test_ui(
    ui: &mut Ui,
    st: &mut StepTest,
    session: &Session,
    vehicle: &Vehicle,
    task: &pam_station::flatness::Trajectory,
    (gains, model): (&Gains, (ModelKind, StatePath)),
) {
    ui.heading("Step test (in hover)");
    let mut names = vec!["x [m]".to_string(), "z [m]".to_string()];
    for (i, arm) in vehicle.arms.iter().enumerate() {
        for j in 0..arm.links.len() {
            names.push(format!("q_{}_{} [deg]", i + 1, j + 1));
        }
    }
    let changed = step_settings_ui(ui, st, &names);
    if changed || st.check.is_none() {
        st.check = Some(pam_station::flight::check_step(
            vehicle,
            task,
            st.output,
            st.delta_si(),
            st.duration,
        ));
    }
    st.predict(vehicle, gains, model, task);
    match &st.check {
        Some(Ok(())) if st.is_reference_step() => {
            ui.label(
                "A reference step: the reference jumps, the feedback alone moves the vehicle (the step is feasible in hover).",
            );
        }
        Some(Ok(())) => {
            ui.label("The smoothed (C⁴) step is feasible.");
        }
        Some(Err(e)) => {
            ui.colored_label(ui.visuals().error_fg_color, format!("Step infeasible: {e}"));
        }
        None => {}
    }
    step_buttons_ui(ui, st, session);
    st.collect(session, vehicle);
    step_response_ui(ui, st, &names);
}

/// The step's settings in one row: which output, the step, its duration. True when one of
/// them was edited.
fn step_settings_ui(ui: &mut Ui, st: &mut StepTest, names: &[String]) -> bool {
    let mut changed = false;
    ui.horizontal(|ui| {
        ui.label("Output");
        egui::ComboBox::from_id_salt("step-output")
            .selected_text(names[st.output.min(names.len() - 1)].clone())
            .show_ui(ui, |ui| {
                for (k, n) in names.iter().enumerate() {
                    changed |= ui.selectable_value(&mut st.output, k, n).changed();
                }
            })
            .response
            .accessible_name("Step output");
        let unit = if st.output >= 2 { "deg" } else { "m" };
        let l = ui.label(format!("Step [{unit}]"));
        changed |= ui
            .add(
                DragValue::new(&mut st.delta)
                    .speed(0.01)
                    .range(-45.0..=45.0),
            )
            .labelled_by(l.id)
            .changed();
        let l = ui.label("Duration [s]");
        changed |= ui
            .add(
                DragValue::new(&mut st.duration)
                    .speed(0.05)
                    .range(0.0..=10.0),
            )
            .labelled_by(l.id)
            .on_hover_text("0: a reference step, the one the prediction is for; otherwise a C⁴ transition at least 0.5 s long")
            .changed();
        if st.duration > 0.0 && st.duration < 0.5 {
            st.duration = 0.5;
        }
    });
    changed
}

/// Step (while holding in hover, a feasible step) and Step back (during the step test). A
/// step that goes out starts a new response.
fn step_buttons_ui(ui: &mut Ui, st: &mut StepTest, session: &Session) {
    use pam_station::flatness::SegmentKind;
    use pam_station::flight::Phase;
    let phase = session
        .latest
        .filter(|_| session.is_flying())
        .map(|s| s.phase);
    let in_hover = phase == Some(Phase::Plan(SegmentKind::Hover));
    let feasible = matches!(st.check, Some(Ok(())));
    ui.horizontal(|ui| {
        if ui
            .add_enabled(in_hover && feasible, egui::Button::new("Step"))
            .on_disabled_hover_text("holding in hover after the task, and a feasible step")
            .clicked()
        {
            let ok = session.send(pam_station::flight::OperatorCommand::Step {
                output: st.output,
                delta: st.delta_si(),
                duration: st.duration,
            });
            if ok {
                st.started = None;
                st.t.clear();
                st.y.clear();
                st.y_ref.clear();
                st.last_tick = session.latest.map_or(0, |s| s.tick);
            }
        }
        if ui
            .add_enabled(
                phase == Some(Phase::StepTest),
                egui::Button::new("Step back"),
            )
            .on_hover_text("Return to the hover pose (C⁴)")
            .clicked()
        {
            session.send(pam_station::flight::OperatorCommand::Stop);
        }
    });
}

/// The prediction's metrics (a reference step) and, once a response has started, the measured
/// ones against them (or against the reference's, for a smoothed step), with a disagreement
/// in words; the plot of the change since the step (`names`: the outputs' axis labels).
fn step_response_ui(ui: &mut Ui, st: &StepTest, names: &[String]) {
    let text = |m: &StepMetrics| {
        let time = |t: Option<f64>| t.map_or("–".to_string(), |t| format!("{t:.2} s"));
        format!(
            "rise time (10–90 %) {}, overshoot {:.1} %, settling (±{:.0} %) {}",
            time(m.rise_time),
            m.overshoot * 100.0,
            step_model::SETTLING_BAND * 100.0,
            time(m.settling_time)
        )
    };
    let predicted = if st.is_reference_step() {
        match &st.prediction {
            Some(Ok(_)) => st.predicted_metrics(),
            Some(Err(e)) => {
                ui.colored_label(ui.visuals().warn_fg_color, format!("No prediction: {e}"));
                None
            }
            None => None,
        }
    } else {
        ui.label("The prediction is for a reference step (duration 0).");
        None
    };
    if let Some(p) = &predicted {
        ui.label(format!("Predicted: {}", text(p)));
    }
    let measured = st.measured_metrics();
    if let (Some(m), Some((_, y0))) = (&measured, st.started) {
        let dref: Vec<f64> = st.y_ref.iter().map(|v| v - y0).collect();
        let r = step_model::metrics(&st.t, &dref, st.delta_si());
        ui.label(format!(
            "Response: {} (reference rise {})",
            text(m),
            r.rise_time.map_or("–".into(), |t| format!("{t:.2} s"))
        ));
        if let Some(p) = &predicted {
            match step_model::disagreement(p, m) {
                Some(d) if st.t.last().is_some_and(|t| *t >= PREDICTION_S) => {
                    ui.colored_label(ui.visuals().warn_fg_color, d);
                }
                Some(_) => {
                    ui.label(format!(
                        "Measuring: {PREDICTION_S:.0} s of response are compared."
                    ));
                }
                None => {
                    ui.label("The flight agrees with the prediction.");
                }
            }
        }
    }
    if predicted.is_some() || measured.is_some() {
        step_plot_ui(ui, st, names, predicted.is_some(), measured.is_some());
    }
}

/// The step test's plot: the change since the step of the reference and the measured response
/// (once `measured`), and of the prediction (when `predicted`), with the legend under it.
fn step_plot_ui(ui: &mut Ui, st: &StepTest, names: &[String], predicted: bool, measured: bool) {
    let scale = if st.output >= 2 {
        180.0 / std::f64::consts::PI
    } else {
        1.0
    };
    let y0 = st.started.map_or(0.0, |(_, y0)| y0);
    let pts = |t: &[f64], v: &[f64], base: f64| -> egui_plot::PlotPoints<'static> {
        t.iter()
            .zip(v)
            .map(|(t, y)| [*t, (y - base) * scale])
            .collect::<Vec<_>>()
            .into()
    };
    let shown = |name: &str| match name {
        "predicted" => predicted,
        _ => measured,
    };
    let lines: Vec<(&str, egui::Color32)> = ["reference", "measured", "predicted"]
        .into_iter()
        .enumerate()
        .filter(|(_, n)| shown(n))
        .map(|(i, n)| (n, super::plots::color(i)))
        .collect();
    egui_plot::Plot::new("step-response")
        .height(180.0)
        .x_axis_label("t − step start [s]")
        .y_axis_label(format!("change of {}", names[st.output]))
        .show(ui, |pu| {
            for (name, color) in &lines {
                let points = match *name {
                    "reference" => pts(&st.t, &st.y_ref, y0),
                    "measured" => pts(&st.t, &st.y, y0),
                    _ => match &st.prediction {
                        Some(Ok(p)) => pts(&p.t, &p.y, 0.0),
                        _ => continue,
                    },
                };
                pu.line(egui_plot::Line::new(*name, points).color(*color));
            }
        });
    // The legend under the plot, never on its data.
    super::plots::legend_row_ui(
        ui,
        lines.iter().map(|(name, color)| super::plots::Entry {
            name,
            color: *color,
            dashed: false,
        }),
        None,
    );
}
