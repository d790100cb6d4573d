//! Flight controls: arm behind a slide-to-confirm (QGroundControl's way), take off, start the
//! task, stop back to hover, land, disarm, and the kill switch with its banner.

use super::session::Session;
use egui::{Color32, Key, KeyboardShortcut, Modifiers, RichText, Ui};
use pam_station::flatness::SegmentKind;
use pam_station::flight::{OperatorCommand, Phase};

/// The kill switch's shortcut: works from every panel, also while a text field has focus, and
/// is not a key that typing or dismissing a dialog presses by accident.
pub const KILL_SHORTCUT: KeyboardShortcut =
    KeyboardShortcut::new(Modifiers::CTRL.plus(Modifiers::SHIFT), Key::K);

/// How far the confirmation slider must go (of 100).
const CONFIRM_AT: f64 = 100.0;

#[derive(Default)]
pub struct FlightControls {
    /// The slide-to-confirm is showing.
    pub confirming: bool,
    /// Its position, 0–100.
    pub slide: f64,
    /// What the operator asked for last, with the loop's answer.
    pub message: Option<String>,
    /// The armed flight flies click to fly's targets: Start task reads "Go".
    pub goto: bool,
}

/// What the panel wants the app to do (the app owns the flight setup).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightAction {
    None,
    Arm,
}

/// The loop's phase as the GUI knows it: from the latest sample of a running flight.
pub fn current_phase(session: &Session) -> Phase {
    if session.is_flying() {
        session.latest.map_or(Phase::Disarmed, |s| s.phase)
    } else {
        Phase::Disarmed
    }
}

/// True while the loop holds at the task's start (the end of the unfold) for Start task: the
/// loop reports that hold as the unfold, with its plan clock stopped.
pub fn holding_before_task(session: &Session) -> bool {
    let mut last = session.history.iter().rev();
    match (last.next(), last.next()) {
        (Some(a), Some(b)) => {
            a.phase == Phase::Plan(SegmentKind::Unfold)
                && b.phase == a.phase
                && a.plan_t == b.plan_t
        }
        _ => false,
    }
}

/// The phase banner, and a failsafe banner when one fired.
pub fn banner_ui(ui: &mut Ui, session: &Session) {
    let phase = current_phase(session);
    let (text, color) = match phase {
        Phase::Disarmed if !session.is_connected() => ("DISCONNECTED".to_string(), Color32::GRAY),
        Phase::Disarmed => ("DISARMED".to_string(), Color32::GRAY),
        Phase::Cut => ("MOTORS CUT".to_string(), Color32::RED),
        Phase::Plan(SegmentKind::Unfold) if holding_before_task(session) => {
            ("HOLD".to_string(), Color32::from_rgb(40, 170, 70))
        }
        Phase::BlindDescent | Phase::EmergencyLand => (
            phase.as_str().to_uppercase(),
            Color32::from_rgb(230, 120, 0),
        ),
        p => (p.as_str().to_uppercase(), Color32::from_rgb(40, 170, 70)),
    };
    ui.label(
        RichText::new(format!("Phase: {text}"))
            .strong()
            .color(color)
            .size(16.0),
    );
    let failsafe = session
        .latest
        .filter(|_| session.is_flying())
        .and_then(|s| s.failsafe)
        .or_else(|| {
            session
                .last_flight
                .as_ref()
                .filter(|_| !session.is_flying())
                .and_then(|f| f.report.failsafe)
        });
    if let Some(f) = failsafe {
        ui.label(
            RichText::new(format!(
                "FAILSAFE: {} at t = {:.2} s",
                f.reason.as_str(),
                f.t
            ))
            .strong()
            .color(Color32::WHITE)
            .background_color(Color32::from_rgb(190, 30, 30))
            .size(16.0),
        );
    }
}

/// The alarm banner's colour.
pub const ALARM_RED: Color32 = Color32::from_rgb(190, 30, 30);

/// The banner of a flight that ended in a failsafe, a kill or a crash: what happened and an
/// Acknowledge button. True when the operator acknowledged it.
pub fn alarm_banner_ui(ui: &mut Ui, alarm: &str) -> bool {
    red_banner_ui(
        ui,
        "I have read what happened: allow arming again",
        &format!("Last flight {alarm}."),
        "Acknowledge before arming again.",
    )
}

/// The banner of a divergence alarm in flight ("ALARM at t = 47.20 s: pitch oscillation growing
/// …"), with an Acknowledge button; it stays until acknowledged or a newer alarm replaces it.
/// True when the operator acknowledged it.
pub fn flight_alarm_banner_ui(ui: &mut Ui, alarm: &str) -> bool {
    red_banner_ui(
        ui,
        "I have read the alarm: hide it until the next one",
        alarm,
        "Stop, Land and Kill work as always.",
    )
}

/// An Acknowledge button (with `hover`), the `headline` and a `note`, in white for a red
/// panel. True when the button was clicked.
fn red_banner_ui(ui: &mut Ui, hover: &str, headline: &str, note: &str) -> bool {
    ui.horizontal_wrapped(|ui| {
        let ack = ui
            .add(egui::Button::new(
                RichText::new("Acknowledge").strong().size(15.0),
            ))
            .on_hover_text(hover)
            .clicked();
        ui.label(
            RichText::new(headline)
                .strong()
                .color(Color32::WHITE)
                .size(16.0),
        );
        ui.label(RichText::new(note).color(Color32::WHITE).size(14.0));
        ack
    })
    .inner
}

/// The kill button: always shown, red, with its shortcut on it.
pub fn kill_button_ui(ui: &mut Ui, session: &Session) -> bool {
    let label = format!("KILL ({})", ui.ctx().format_shortcut(&KILL_SHORTCUT));
    let b = egui::Button::new(
        RichText::new(label)
            .strong()
            .color(Color32::WHITE)
            .size(16.0),
    )
    .fill(Color32::from_rgb(200, 20, 20));
    ui.add_enabled(true, b)
        .on_hover_text("Cuts the motors at once, whatever the phase. The vehicle falls.")
        .clicked()
        && session.is_flying()
}

/// How far the rotors have spooled up, 0–1, while the loop is in its spool-up (the phase's
/// run at the end of the telemetry, over the loop's spool-up time).
pub fn spool_up_progress(session: &Session) -> Option<f64> {
    let last = session.latest.filter(|_| session.is_flying())?;
    if last.phase != Phase::SpoolUp {
        return None;
    }
    let start = session
        .history
        .iter()
        .rev()
        .take_while(|s| s.phase == Phase::SpoolUp)
        .last()
        .map_or(last.t, |s| s.t);
    let spool = pam_station::flight::FlightConfig::default().spool_up;
    Some(((last.t - start) / spool).clamp(0.0, 1.0))
}

/// The flight bar's buttons, in one row that never scrolls: Arm (behind a slide), Take off,
/// Start task, Stop, Land, Disarm. `not_ready` lists why arming is refused (empty: ready); the
/// first reason shows beside a disabled Arm, the whole list in the vehicle panel.
pub fn flight_bar_ui(
    ui: &mut Ui,
    fc: &mut FlightControls,
    session: &Session,
    not_ready: &[String],
) -> FlightAction {
    let mut action = FlightAction::None;
    let flying = session.is_flying();
    if !flying {
        if arm_ui(ui, fc, not_ready.is_empty()) {
            action = FlightAction::Arm;
        }
    } else {
        // Kept in its place, so that the buttons after it never move.
        ui.add_enabled(false, egui::Button::new(RichText::new("Arm").size(15.0)))
            .on_disabled_hover_text("armed: the loop is running");
    }
    commands_ui(ui, fc, session);
    if !flying {
        not_ready_ui(ui, not_ready);
    } else if let Some(m) = &fc.message {
        ui.add(egui::Label::new(m.as_str()).truncate());
    }
    action
}

/// On the ground: the Arm button, or once clicked the slide that confirms it with its Cancel.
/// True when the slide reached its end while `ready`.
fn arm_ui(ui: &mut Ui, fc: &mut FlightControls, ready: bool) -> bool {
    let mut armed = false;
    if !fc.confirming {
        let arm = ui
            .add_enabled(ready, egui::Button::new(RichText::new("Arm").size(15.0)))
            .on_disabled_hover_text("not ready: see the list in the vehicle panel");
        if arm.clicked() {
            fc.confirming = true;
            fc.slide = 0.0;
        }
    } else {
        let l = ui.label("Slide to arm >>");
        let r = ui
            .add(
                egui::Slider::new(&mut fc.slide, 0.0..=CONFIRM_AT)
                    .show_value(false)
                    .step_by(10.0),
            )
            .labelled_by(l.id)
            .on_hover_text("Slide to the end to confirm: the rotors will spin.");
        if fc.slide >= CONFIRM_AT {
            fc.confirming = false;
            fc.slide = 0.0;
            armed = ready;
        } else if r.drag_stopped() {
            // Let go before the end: no arming.
            fc.slide = 0.0;
        }
        if ui.button("Cancel").clicked() || !ready {
            fc.confirming = false;
            fc.slide = 0.0;
        }
    }
    armed
}

/// The flight's commands, each a button enabled in the phases it applies to (all disabled on
/// the ground): Take off, Start task, Stop, Land, Disarm. The loop's answer becomes the message.
fn commands_ui(ui: &mut Ui, fc: &mut FlightControls, session: &Session) {
    let phase = current_phase(session);
    let flying = session.is_flying();
    for (enabled, label, cmd, hint) in [
        (
            phase == Phase::Armed,
            "Take off",
            OperatorCommand::TakeOff,
            "Climb, unfold the arm, hold at the task's start",
        ),
        if fc.goto {
            (
                phase == Phase::Plan(SegmentKind::Unfold),
                "Go",
                OperatorCommand::StartTask,
                "Fly the transfers to the targets from the hover, then hold the last pose until Land",
            )
        } else {
            (
                phase == Phase::Plan(SegmentKind::Unfold),
                "Start task",
                OperatorCommand::StartTask,
                "Fly the trajectory from its start pose",
            )
        },
        if fc.goto {
            (
                phase == Phase::Plan(SegmentKind::Transfer),
                "Hold",
                OperatorCommand::Stop,
                "Esc: brake along a C⁴ from the current reference, short of the target, and \
                 hold there; Land then returns to the last target, folds and lands",
            )
        } else {
            (
                phase == Phase::Plan(SegmentKind::Task),
                "Stop",
                OperatorCommand::Stop,
                "Esc: return to the task's rest pose through a C⁴ transition, then hover",
            )
        },
        // On the ground there is nothing to land: Disarm is the button.
        (
            phase.airborne_control() && phase != Phase::Landed,
            "Land",
            OperatorCommand::Land,
            "Fold the arm and land",
        ),
        (
            matches!(
                phase,
                Phase::Armed | Phase::SpoolUp | Phase::Landed | Phase::Cut
            ),
            "Disarm",
            OperatorCommand::Disarm,
            "Motors off (on the ground only)",
        ),
    ] {
        // Esc is the stop's key (Stop, or Hold in a transfer), wherever the focus is.
        let key =
            matches!(cmd, OperatorCommand::Stop) && ui.input(|i| i.key_pressed(egui::Key::Escape));
        let clicked = ui
            .add_enabled(
                flying && enabled,
                egui::Button::new(RichText::new(label).size(15.0)),
            )
            .on_hover_text(hint)
            .clicked();
        if clicked || (flying && enabled && key) {
            fc.message = Some(if session.send(cmd) {
                format!("{label}: sent")
            } else {
                format!("{label}: the loop did not take it (ended or busy)")
            });
        }
    }
}

/// On the ground, after the buttons: "Ready to arm.", or the first reason arming is refused
/// (truncated to the bar; the whole list on hover and in the vehicle panel).
fn not_ready_ui(ui: &mut Ui, not_ready: &[String]) {
    match not_ready.first() {
        None => {
            ui.colored_label(Color32::from_rgb(40, 160, 60), "Ready to arm.");
        }
        Some(first) => {
            let more = not_ready.len() - 1;
            let text = if more > 0 {
                format!("Not ready: {first} (+{more} more)")
            } else {
                format!("Not ready: {first}")
            };
            // Truncated to the bar; the whole list is in the vehicle panel.
            ui.add(
                egui::Label::new(RichText::new(text).color(ui.visuals().error_fg_color)).truncate(),
            )
            .on_hover_text(not_ready.join("\n"));
        }
    }
}

/// The readiness list under the vehicle panel: why arming is refused, or that it is not, and
/// the loop's answer to the last command.
pub fn readiness_ui(ui: &mut Ui, fc: &FlightControls, session: &Session, not_ready: &[String]) {
    ui.heading("Flight");
    if !session.is_flying() {
        if not_ready.is_empty() {
            ui.colored_label(Color32::from_rgb(40, 160, 60), "Ready to arm.");
        } else {
            ui.label(RichText::new("Not ready because:").strong());
            for why in not_ready {
                ui.colored_label(ui.visuals().error_fg_color, format!("• {why}"));
            }
        }
    } else {
        ui.label("Flying: the controls are in the bar at the top.");
    }
    if let Some(m) = &fc.message {
        ui.label(m);
    }
}

/// The online thrust estimate (Fly tab): the switch for the next flight, and the running
/// flight's estimate of the effective mass with its σ and the correction of the thrust
/// feed-forward (`docs/control.md`, "Online thrust estimate").
/// `vehicle`: what flights fly (`identified`: with identified values), whose mass the estimate
/// starts from.
pub fn thrust_estimate_ui(
    ui: &mut Ui,
    session: &mut Session,
    vehicle: &pam_station::vehicle::Vehicle,
    identified: bool,
) {
    ui.heading("Thrust estimate");
    let flying = session.is_flying();
    // In flight the switch shows and sets the loop's own (the command is in the record);
    // on the ground, the next flight's.
    let mut on = match session.latest.filter(|_| flying) {
        Some(s) => s.thrust_on,
        None => session.thrust_estimator,
    };
    let changed = ui
        .checkbox(
            &mut on,
            "Correct the thrust feed-forward with the estimated mass",
        )
        .on_hover_text(
            "Estimates the vehicle's effective mass from its vertical acceleration against the \
             commanded thrust, and moves the thrust feed-forward toward it by at most 10 % of \
             the weight per second (switching it in flight moves at the same rate). Off: \
             estimated and recorded, not applied.",
        )
        .changed();
    if changed {
        session.thrust_estimator = on;
        if flying {
            session.send(OperatorCommand::ThrustEstimator(on));
        }
    }
    let file = vehicle.total_mass();
    let whose = if identified { "identified" } else { "file's" };
    match session.latest.filter(|_| flying) {
        Some(s) if s.thrust_mass.is_finite() => {
            ui.label(format!(
                "Mass {:.3} kg ± {:.3} kg (σ); the {whose} {file:.3} kg",
                s.thrust_mass, s.thrust_mass_std
            ));
            ui.label(format!(
                "Correction of the thrust feed-forward: {:+.1} %{}",
                s.thrust_correction * 100.0,
                if s.thrust_on { "" } else { " (off)" }
            ));
        }
        _ => {
            ui.label(format!(
                "Mass: no estimate until a flight; the {whose} {file:.3} kg"
            ));
        }
    }
    // What the loop leads (docs/control.md, "Lag compensation"): the link's default.
    let lag = session.choice.lag_compensation();
    ui.label(format!("Lag compensation: {lag}")).on_hover_text(
        "servo: each velocity servo's command leads its speed response by τ_s θ̈ (the vehicle \
         file's actuator time constant); none on the ideal model, which has no lags, and on the \
         motion-capture + IMU chain, where no part helped (docs/control.md). `fly \
         --lag-compensation` sets the parts (servo, rotor, latency).",
    );
}
