//! The vehicle and link panel: the vehicle and gains files, the link (the simulated vehicle or
//! two serial ports), connect and disconnect, the link's health, and the motor test, the joint
//! calibration and the arm scan: each behind a confirmation, in-process (`station::workflows`)
//! on a worker thread, its progress as lines, with a cancel button.

use super::session::{LinkChoice, Session};
use crossbeam_channel::Receiver;
use egui::{Color32, Ui};
use pam_station::link::serial::{available_ports, latency_timer_ms};
use pam_station::sim::ModelKind;
use pam_station::telemetry::TelemetryStats;
use std::path::Path;

/// A workflow the panel runs after a confirmation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Workflow {
    MotorTest,
    Calibrate,
    ArmScan,
}

impl Workflow {
    fn label(&self) -> &'static str {
        match self {
            Self::MotorTest => "Motor test",
            Self::Calibrate => "Joint calibration",
            Self::ArmScan => "Arm scan",
        }
    }
    fn warning(&self) -> &'static str {
        match self {
            Self::MotorTest => "Each rotor spins alone at low speed for 1 s. Propellers off or the vehicle tied down.",
            Self::Calibrate => "Hold the arm in the vehicle's rest pose (or, with motion capture ticked, anywhere the cameras see the links). The servos' zeros are written to the calibration file.",
            Self::ArmScan => "Pings every ID up to the highest below at every standard baud rate, Protocol 1.0 then 2.0; nothing is written, nothing moves. Each rate takes about 10 ms an ID.",
        }
    }
}

/// With no flight running, the estimator reads "idle" once no motion-capture pose has arrived
/// for this long [s].
pub const ESTIMATOR_IDLE_AFTER: f64 = 1.0;

pub struct VehiclePanel {
    pub vehicle_path: String,
    pub gains_path: String,
    pub serial: bool,
    pub model: ModelKind,
    pub seed: u64,
    pub vtol_port: String,
    pub arm_port: String,
    pub ports: Vec<String>,
    /// The state from motion capture (NatNet) + IMU, fused on the station.
    pub mocap: bool,
    /// The simulated vehicle's state from its simulated cameras and IMU through the UKF.
    /// The simulated vehicle flies on the mocap state path (its cameras and IMU through the UKF).
    pub sim_mocap: bool,
    pub natnet_server: String,
    /// The HIL's truth side channel (`truth: 127.0.0.1:Q`, as `fly --truth`); empty on real
    /// hardware, which has none.
    pub truth_addr: String,
    pub body: String,
    pub axes: pam_station::link::natnet::Axes,
    /// Poses counted at the last rate measurement, and when.
    rate_mark: Option<(u64, std::time::Instant)>,
    pub mocap_rate: f64,
    /// The motion-capture pose count and when it last changed.
    last_pose: Option<(u64, std::time::Instant)>,
    pub message: Option<(bool, String)>,
    pub confirm: Option<Workflow>,
    pub workflow_output: Vec<String>,
    workflow_rx: Option<Receiver<String>>,
    /// The arm scan's highest ID to ping (stock servos are all ID 1).
    pub scan_max_id: u8,
    /// Stops the running arm scan between two pings.
    workflow_cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// The servos the last arm scan found.
    pub scanned: Vec<pam_station::station::workflows::FoundServo>,
    scan_rx: Option<Receiver<pam_station::station::workflows::FoundServo>>,
}

/// What the panel asks the app to do.
#[derive(Debug, Clone, PartialEq)]
pub enum VehicleAction {
    None,
    /// Load these vehicle and gains files (empty gains: the file the vehicle names).
    Load {
        vehicle: String,
        gains: String,
    },
    Connect(LinkChoice),
    Disconnect,
}

impl VehiclePanel {
    pub fn new(vehicle_path: String, gains_path: String) -> Self {
        Self {
            vehicle_path,
            gains_path,
            serial: false,
            model: ModelKind::Realistic,
            seed: 1,
            vtol_port: String::new(),
            arm_port: String::new(),
            ports: available_ports(),
            mocap: false,
            sim_mocap: true,
            natnet_server: "127.0.0.1:1510".into(),
            truth_addr: String::new(),
            body: "pam".into(),
            axes: pam_station::link::natnet::Axes::YUp,
            rate_mark: None,
            mocap_rate: 0.0,
            last_pose: None,
            message: None,
            confirm: None,
            workflow_output: Vec::new(),
            workflow_rx: None,
            scan_max_id: 10,
            workflow_cancel: None,
            scanned: Vec::new(),
            scan_rx: None,
        }
    }

    pub fn choice(&self) -> LinkChoice {
        if self.serial {
            use pam_station::link::natnet::{BodySelector, ReceiverConfig};
            let mocap = self.mocap.then(|| {
                let server: Option<std::net::SocketAddr> = self.natnet_server.trim().parse().ok();
                let loopback = server.is_some_and(|a| a.ip().is_loopback());
                ReceiverConfig {
                    local: if loopback {
                        std::net::SocketAddr::from(([127, 0, 0, 1], 0))
                    } else {
                        std::net::SocketAddr::from(([0, 0, 0, 0], 0))
                    },
                    multicast: None,
                    server,
                    body: match self.body.trim().parse::<i32>() {
                        Ok(id) => BodySelector::Id(id),
                        Err(_) => BodySelector::Name(self.body.trim().to_string()),
                    },
                    axes: self.axes,
                    default_latency: 0.0,
                    plausibility: pam_station::link::natnet::Plausibility::default(),
                }
            });
            LinkChoice::Serial {
                vtol: self.vtol_port.trim().to_string(),
                // The ICRA-era board's second port is the vehicle file's `[vtol] aux_port`.
                vtol_aux: None,
                arm: self.arm_port.trim().to_string(),
                mocap,
                // Real hardware has no truth; the HIL serves it on its side channel.
                truth: self.truth_addr.trim().parse().ok(),
            }
        } else {
            LinkChoice::Sim {
                without: pam_station::sim::Imperfections::default(),
                physics_rate: None,
                model: self.model,
                seed: self.seed,
                state: if self.sim_mocap {
                    pam_station::link::StatePath::Mocap
                } else {
                    pam_station::link::StatePath::Sim
                },
            }
        }
    }

    /// Runs the motor test or the joint calibration in-process on a worker thread
    /// (`station::workflows`): its events as lines in the panel, a cancel token the panel's
    /// button sets, and its end by kind.
    fn run(&mut self, w: Workflow) {
        use pam_station::station::workflows::{self as wf, JointReference, WorkflowEvent};
        if w == Workflow::ArmScan {
            self.scan();
            return;
        }
        let path = self.vehicle_path.trim();
        let loaded =
            pam_station::station::load_vehicle((!path.is_empty()).then(|| Path::new(path)));
        let (vehicle, vsource) = match loaded {
            Ok(v) => v,
            Err(e) => {
                self.message = Some((false, format!("{}: {e}", w.label())));
                return;
            }
        };
        let (vtol, arm) = (
            self.vtol_port.trim().to_string(),
            self.arm_port.trim().to_string(),
        );
        let reference = match self.natnet_server.trim().parse() {
            Ok(server) if self.mocap => JointReference::Mocap {
                server,
                body: self.body.trim().to_string(),
                axes: self.axes,
            },
            _ => JointReference::RestPose,
        };
        let cancel = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop = cancel.clone();
        let (tx, rx) = crossbeam_channel::unbounded();
        let label = w.label();
        self.workflow_output = vec![format!("{label} started")];
        let spawned = std::thread::Builder::new()
            .name("pam-workflow".into())
            .spawn(move || {
                let line = |e: WorkflowEvent| {
                    let _ = tx.send(match e {
                        WorkflowEvent::Line(l) => l,
                        WorkflowEvent::Rotor(r) => r.text,
                    });
                };
                let end = match w {
                    Workflow::MotorTest => {
                        let speed = wf::MOTOR_TEST_SPEED.min(wf::motor_test_speed_limit(&vehicle));
                        wf::motor_test(&vehicle, &vtol, speed, &stop, line).map(|checks| {
                            let failed = checks.iter().filter(|c| !c.ok).count();
                            if failed == 0 {
                                format!(
                                    "all {} rotors in order and spinning the right way",
                                    checks.len()
                                )
                            } else {
                                format!(
                                    "{failed} of {} rotors failed: check the wiring before flying",
                                    checks.len()
                                )
                            }
                        })
                    }
                    _ => wf::calibrate_joints(&vehicle, &arm, &reference, &stop, line).and_then(
                        |done| {
                            let out =
                                wf::default_calibration_path(&vehicle, vsource.dir.as_deref());
                            done.write(&vehicle, &out)?;
                            Ok(format!("wrote {}", out.display()))
                        },
                    ),
                };
                let _ = tx.send(match end {
                    Ok(summary) => format!("{label} finished: {summary}"),
                    Err(wf::WorkflowError::Cancelled) => {
                        format!("{label} finished: cancelled, every motor stopped")
                    }
                    Err(wf::WorkflowError::BadInput(e)) => {
                        format!("{label} finished: refused: {e}")
                    }
                    Err(e) => format!("{label} finished: failed: {e}"),
                });
            });
        match spawned {
            Ok(_) => {
                self.workflow_rx = Some(rx);
                self.workflow_cancel = Some(cancel);
            }
            Err(e) => self.message = Some((false, format!("{label}: cannot start: {e}"))),
        }
    }
}

impl VehiclePanel {
    /// The arm scan, in-process on a worker: its progress as lines, the servos it finds, a
    /// cancel token the panel's button sets.
    fn scan(&mut self) {
        use pam_station::station::workflows::{scan, ScanEvent, ScanOptions};
        let port = match pam_station::link::serial::resolve_port(self.arm_port.trim()) {
            Ok(p) => p,
            Err(e) => {
                self.message = Some((false, format!("Arm scan: {e}")));
                return;
            }
        };
        let cancel = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (tx, rx) = crossbeam_channel::unbounded();
        let (found_tx, found_rx) = crossbeam_channel::unbounded();
        let options = ScanOptions {
            max_id: self.scan_max_id.min(252),
            ..ScanOptions::default()
        };
        let stop = cancel.clone();
        self.workflow_output = vec![format!(
            "Arm scan started on {port}: IDs 0 to {}, every standard rate, Protocol 1.0 then 2.0",
            options.max_id
        )];
        self.scanned.clear();
        let spawned = std::thread::Builder::new()
            .name("pam-arm-scan".into())
            .spawn(move || {
                let result = scan(&port, &options, &stop, |e| match e {
                    ScanEvent::Trying { protocol, baud } => {
                        let _ = tx.send(format!("trying Protocol {protocol} at {baud} bps"));
                    }
                    ScanEvent::Found(s) | ScanEvent::Changed(s) => {
                        let _ = tx.send(format!("found {}", s.describe()));
                        let _ = found_tx.send(s);
                    }
                });
                let _ = tx.send(match result {
                    Ok(v) if v.is_empty() => "Arm scan finished: no servo answered (the servos' power, the adapter, the port)".to_string(),
                    Ok(v) => format!("Arm scan finished: {} servo(s) found", v.len()),
                    Err(e) => format!("Arm scan finished: {e}"),
                });
            });
        match spawned {
            Ok(_) => {
                self.workflow_rx = Some(rx);
                self.scan_rx = Some(found_rx);
                self.workflow_cancel = Some(cancel);
            }
            Err(e) => self.message = Some((false, format!("Arm scan: cannot start: {e}"))),
        }
    }
}

fn health_line(ui: &mut Ui, name: &str, h: &pam_station::link::LinkHealth, now: f64) {
    let age = now - h.last_rx;
    let ok = !h.lost && age.is_finite() && age <= 0.1;
    let text = if h.lost {
        format!("{name}: LOST ({} frames, {} errors)", h.frames, h.errors)
    } else if age.is_finite() {
        format!(
            "{name}: last frame {:.0} ms ago, {} frames, {} errors",
            age * 1e3,
            h.frames,
            h.errors
        )
    } else {
        format!("{name}: no frame yet")
    };
    let color = if ok {
        ui.visuals().text_color()
    } else {
        ui.visuals().error_fg_color
    };
    ui.colored_label(color, text);
}

/// The board and its streams, as `fly --json`'s `"link"` has them: a stream under 80 % of its
/// rate (what arming refuses) in the error colour.
fn link_lines(ui: &mut Ui, c: &pam_station::link::LinkCounts) {
    ui.label(format!(
        "Board: {} {}, arm bus on Dynamixel Protocol {}",
        c.device, c.revision, c.arm_protocol
    ));
    for (name, s) in ["IMU", "Magnetometer", "Motors", "Battery"]
        .iter()
        .zip(&c.streams)
    {
        if s.requested_hz <= 0.0 {
            ui.weak(format!("{name}: off"));
            continue;
        }
        let text = format!(
            "{name}: {:.1} Hz of {:.0} Hz requested, {} lost",
            s.measured_hz, s.requested_hz, s.lost
        );
        // The battery is never rate-checked (issue 27's table).
        if *name != "Battery" && s.measured_hz < 0.8 * s.requested_hz {
            ui.colored_label(ui.visuals().error_fg_color, text);
        } else {
            ui.label(text);
        }
    }
    let d = &c.dropped;
    let layer = d.unknown_type + d.wrong_length + d.implausible + d.unexpected;
    let framing = d.aborted + d.restarted + d.overlong;
    ui.label(format!(
        "Dropped: {layer} messages, {framing} frames, {} bytes outside frames; {} duplicates",
        d.outside_bytes, c.duplicates
    ))
    .on_hover_text(format!(
        "unknown type {}, wrong length {}, implausible {}, unexpected {}; aborted {}, restarted {}, over-long {}",
        d.unknown_type, d.wrong_length, d.implausible, d.unexpected, d.aborted, d.restarted, d.overlong
    ));
}

pub fn vehicle_panel_ui(
    ui: &mut Ui,
    vp: &mut VehiclePanel,
    session: &Session,
    telemetry: Option<TelemetryStats>,
) -> VehicleAction {
    let mut action = files_section(ui, vp, session);
    if let Some(a) = link_section(ui, vp, session) {
        action = a;
    }
    health_section(ui, vp, session, telemetry);
    workflows_section(ui, vp, session.is_connected());
    action
}

/// The vehicle and gains files, and loading them.
fn files_section(ui: &mut Ui, vp: &mut VehiclePanel, session: &Session) -> VehicleAction {
    let mut action = VehicleAction::None;
    ui.heading("Vehicle");
    egui::Grid::new("files").num_columns(2).show(ui, |ui| {
        ui.label("Vehicle file");
        ui.add(egui::TextEdit::singleline(&mut vp.vehicle_path).desired_width(230.0))
            .accessible_name("Vehicle file");
        ui.end_row();
        ui.label("Gains file");
        ui.add(
            egui::TextEdit::singleline(&mut vp.gains_path)
                .desired_width(230.0)
                .hint_text("the vehicle's"),
        )
        .accessible_name("Gains file");
        ui.end_row();
    });
    if ui
        .add_enabled(!session.is_flying(), egui::Button::new("Load files"))
        .on_hover_text(
            "Loads these files and disconnects the link (it reconnects with the new vehicle)",
        )
        .clicked()
    {
        action = VehicleAction::Load {
            vehicle: vp.vehicle_path.clone(),
            gains: vp.gains_path.clone(),
        };
    }
    if session.is_connected() && !session.is_flying() {
        ui.weak("Loading disconnects the link; it reconnects with the new vehicle.");
    }
    if let Some((ok, m)) = &vp.message {
        if *ok {
            ui.label(m);
        } else {
            ui.colored_label(ui.visuals().error_fg_color, m);
        }
    }
    action
}

/// The link: the simulated vehicle or the serial ports, the state path, connect and disconnect.
fn link_section(ui: &mut Ui, vp: &mut VehiclePanel, session: &Session) -> Option<VehicleAction> {
    let mut action = None;
    ui.separator();
    ui.heading("Link");
    let connected = session.is_connected();
    ui.add_enabled_ui(!connected, |ui| {
        ui.radio_value(&mut vp.serial, false, "Simulated vehicle");
        ui.indent("sim", |ui| {
            ui.horizontal(|ui| {
                ui.radio_value(&mut vp.model, ModelKind::Realistic, "realistic");
                ui.radio_value(&mut vp.model, ModelKind::Ideal, "ideal");
            });
            ui.horizontal(|ui| {
                let l = ui.label("Seed");
                ui.add(egui::DragValue::new(&mut vp.seed)).labelled_by(l.id);
            });
            ui.checkbox(
                &mut vp.sim_mocap,
                "State from simulated mocap (120 Hz) + IMU (1 kHz) through the UKF",
            )
            .on_hover_text(
                "Off: the simulator's measured state (5 ms late, with noise), the stand-in for the estimator. \
                 On: the real chain, as with motion capture on hardware.",
            );
        });
        ui.radio_value(&mut vp.serial, true, "Serial ports (hardware or HIL)");
        ui.indent("serial", |ui| {
            if ui.button("Rescan ports").clicked() {
                vp.ports = available_ports();
            }
            for (label, port) in [("VTOL port", &mut vp.vtol_port), ("Arm port", &mut vp.arm_port)] {
                ui.horizontal(|ui| {
                    ui.label(label);
                    ui.add(egui::TextEdit::singleline(port).desired_width(150.0).hint_text("/dev/ttyUSB0"))
                        .accessible_name(format!("{label} path"));
                    egui::ComboBox::from_id_salt(format!("ports-{label}"))
                        .selected_text("ports")
                        .width(60.0)
                        .show_ui(ui, |ui| {
                            for p in &vp.ports {
                                ui.selectable_value(port, p.clone(), p);
                            }
                        })
                        .response
                        .accessible_name(format!("{label}s found"));
                });
                if let Some(ms) = latency_timer_ms(port.trim()).filter(|ms| *ms > 1) {
                    ui.colored_label(
                        Color32::from_rgb(220, 140, 0),
                        format!(
                            "{}: FTDI latency timer {ms} ms adds up to {ms} ms per frame; set it to 1 (echo 1 > /sys/bus/usb-serial/devices/{}/latency_timer)",
                            port.trim(),
                            std::path::Path::new(port.trim()).file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned())
                        ),
                    );
                }
            }
        });
    });
    ui.add_enabled_ui(!connected && vp.serial, |ui| state_path_ui(ui, vp));
    ui.horizontal(|ui| {
        if !connected {
            if ui.button("Connect").clicked() {
                action = Some(VehicleAction::Connect(vp.choice()));
            }
        } else if ui
            .add_enabled(!session.is_flying(), egui::Button::new("Disconnect"))
            .on_disabled_hover_text("land and disarm first")
            .clicked()
        {
            action = Some(VehicleAction::Disconnect);
        }
        if session.is_connecting() {
            ui.spinner();
        }
        ui.label(if session.is_flying() {
            "flying"
        } else if session.is_connecting() {
            "opening the ports and setting up the servos…"
        } else if connected {
            "connected"
        } else {
            "disconnected"
        });
    });
    if let Some(e) = &session.last_error {
        ui.colored_label(ui.visuals().error_fg_color, e);
    }
    for w in &session.warnings {
        ui.colored_label(Color32::from_rgb(220, 140, 0), w);
    }
    action
}

/// A serial link's truth side channel and motion capture: the HIL's truth address, and the
/// NatNet server, rigid body and axes when the state comes from motion capture.
fn state_path_ui(ui: &mut Ui, vp: &mut VehiclePanel) {
    ui.indent("mocap", |ui| {
        ui.horizontal(|ui| {
            ui.label("HIL truth");
            ui.add(
                egui::TextEdit::singleline(&mut vp.truth_addr)
                    .desired_width(140.0)
                    .hint_text("none (real hardware)"),
            )
            .accessible_name("HIL truth side channel address")
            .on_hover_text("The HIL's `truth: 127.0.0.1:Q`: errors measured against its truth, and without motion capture the state is its stand-in pose. Real hardware has none: leave it empty.");
        });
        if !vp.truth_addr.trim().is_empty()
            && vp.truth_addr.trim().parse::<std::net::SocketAddr>().is_err()
        {
            ui.colored_label(
                ui.visuals().error_fg_color,
                format!("HIL truth: `{}` is not an address such as 127.0.0.1:40123", vp.truth_addr.trim()),
            );
        }
        ui.checkbox(&mut vp.mocap, "State from motion capture (NatNet) + IMU");
        if vp.mocap {
            ui.horizontal(|ui| {
                ui.label("NatNet server");
                ui.add(egui::TextEdit::singleline(&mut vp.natnet_server).desired_width(140.0))
                    .accessible_name("NatNet server address");
            });
            ui.horizontal(|ui| {
                ui.label("Rigid body");
                ui.add(egui::TextEdit::singleline(&mut vp.body).desired_width(80.0))
                    .accessible_name("Rigid body name or ID");
                use pam_station::link::natnet::Axes;
                for (a, n) in [(Axes::YUp, "Y up"), (Axes::ZUp, "Z up"), (Axes::Ned, "NED")] {
                    ui.radio_value(&mut vp.axes, a, n);
                }
            });
        }
    });
}

/// The links' health, the board and its streams, the estimator, the telemetry and the last
/// flight.
fn health_section(
    ui: &mut Ui,
    vp: &mut VehiclePanel,
    session: &Session,
    telemetry: Option<TelemetryStats>,
) {
    let connected = session.is_connected();
    ui.separator();
    ui.heading("Health");
    if let Some(s) = session.latest.filter(|_| session.is_flying()) {
        let age = session
            .latest_at
            .map_or(f64::NAN, |t| t.elapsed().as_secs_f64());
        ui.label(format!(
            "Telemetry age: {:.0} ms (loop t = {:.2} s)",
            age * 1e3,
            s.t
        ));
        if let Some(c) = &s.link {
            link_lines(ui, c);
        }
    } else if connected {
        let h = &session.idle;
        health_line(ui, "VTOL link", &h.vtol, 0.0);
        health_line(ui, "Arm link", &h.arm, 0.0);
        ui.label(if h.have_state {
            "State: received"
        } else {
            "State: none yet"
        });
        if h.battery.is_finite() {
            ui.label(format!("Battery: {:.2} V", h.battery));
        }
        if let Some(c) = &h.link {
            link_lines(ui, c);
        }
    } else {
        ui.label("Not connected.");
    }
    estimator_health(ui, vp, session);
    if let Some(s) = session.latest.filter(|_| session.is_flying()) {
        if s.state_degraded {
            ui.colored_label(
                Color32::from_rgb(220, 140, 0),
                "State DEGRADED: no recent mocap pose, riding on the IMU",
            );
        }
        // The estimator's state is stamped at the tick itself: rounding may make it a hair
        // "younger" than the loop's clock.
        ui.label(format!("State age: {:.0} ms", (s.state_age * 1e3).max(0.0)));
    }
    if let Some(t) = telemetry {
        ui.label(format!(
            "Telemetry: {} written, drops: loop {}, viewer {}, plots {}",
            t.written, t.loop_dropped, t.live_dropped, t.gui_dropped
        ));
    }
    if let Some(f) = &session.last_flight {
        ui.label(format!(
            "Last flight: {:.1} s, {}, VTOL link {} frames / {} errors, arm link {} / {}",
            f.report.duration,
            f.outcome(),
            f.report.vtol_health.frames,
            f.report.vtol_health.errors,
            f.report.arm_health.frames,
            f.report.arm_health.errors
        ));
        if let Some(r) = &f.record {
            ui.label(format!("Recorded: {}", r.display()));
        }
    }
}

/// The estimator's health on the motion-capture chain: its verdict, the poses' rate, age and
/// latency, the innovation and the covariance.
fn estimator_health(ui: &mut Ui, vp: &mut VehiclePanel, session: &Session) {
    if let Some(st) = session.estimator.as_ref().and_then(|m| m.try_status()) {
        let now = std::time::Instant::now();
        match vp.rate_mark {
            Some((n, at)) if now.duration_since(at).as_secs_f64() >= 1.0 => {
                vp.mocap_rate = (st.mocap.poses.saturating_sub(n)) as f64
                    / now.duration_since(at).as_secs_f64();
                vp.rate_mark = Some((st.mocap.poses, now));
            }
            None => vp.rate_mark = Some((st.mocap.poses, now)),
            _ => {}
        }
        if vp.last_pose.is_none_or(|(n, _)| n != st.mocap.poses) {
            vp.last_pose = Some((st.mocap.poses, now));
        }
        let since_pose = vp
            .last_pose
            .map_or(0.0, |(_, at)| now.duration_since(at).as_secs_f64());
        if !session.is_flying() && since_pose > ESTIMATOR_IDLE_AFTER {
            // No flight and no poses: its last verdict is not a health to show as current.
            ui.label(format!(
                "Estimator: idle (no mocap pose for {since_pose:.0} s; {} at the last one)",
                st.health.as_str().to_uppercase()
            ));
        } else {
            let color = match st.health {
                pam_station::estimation::Health::Valid => ui.visuals().text_color(),
                pam_station::estimation::Health::Degraded => Color32::from_rgb(220, 140, 0),
                _ => ui.visuals().error_fg_color,
            };
            ui.colored_label(
                color,
                format!("Estimator: {}", st.health.as_str().to_uppercase()),
            );
        }
        let i = st.ukf.innovation;
        ui.label(format!(
            "Innovation: position ({:.1}, {:.1}, {:.1}) mm, attitude ({:.2}, {:.2}, {:.2})°, NIS {:.1}",
            i[0] * 1e3, i[1] * 1e3, i[2] * 1e3,
            i[3].to_degrees(), i[4].to_degrees(), i[5].to_degrees(),
            st.ukf.nis
        ));
        ui.label(format!(
            "Covariance: σ position {:.2} mm, σ attitude {:.3}°",
            st.sigma[0] * 1e3,
            st.sigma[1].to_degrees()
        ));
        ui.label(format!(
            "Poses: {} accepted, {} rejected (gated), {} stale, {} re-anchorings",
            st.ukf.poses_accepted, st.ukf.poses_rejected, st.ukf.poses_stale, st.ukf.reanchored
        ));
        ui.label(format!(
            "Mocap: {:.0} Hz, latency {:.1} ms, {} frames, {} dropped, {} out of order, {} implausibly far ahead, {} re-synchronised, {} undecodable",
            vp.mocap_rate,
            st.mocap.latency * 1e3,
            st.mocap.frames.received,
            st.mocap.frames.dropped,
            st.mocap.frames.out_of_order,
            st.mocap.frames.implausible,
            st.mocap.frames.resyncs,
            st.mocap.decode_errors
        ));
        let m = &st.mocap;
        let rejected =
            m.foreign + m.implausible_poses + m.bad_server_info + m.model_changes + m.nonfinite;
        let line = format!(
            "Rejected: {} from other senders, {} poses beyond the vehicle's reach, {} bad server info, {} model changes, {} non-finite poses",
            m.foreign, m.implausible_poses, m.bad_server_info, m.model_changes, m.nonfinite
        );
        if rejected > 0 {
            ui.colored_label(Color32::from_rgb(220, 140, 0), line);
        } else {
            ui.label(line);
        }
        // Live numbers while they move: in flight, or from a real receiver on the ground.
        if session.is_flying() || vp.serial {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(250));
        }
    }
}

/// The workflows before the first flight: each behind a confirmation, their lines, Cancel.
fn workflows_section(ui: &mut Ui, vp: &mut VehiclePanel, connected: bool) {
    ui.separator();
    ui.heading("Before the first flight");
    let can_run = vp.serial && !connected && vp.workflow_rx.is_none();
    ui.horizontal(|ui| {
        for w in [Workflow::MotorTest, Workflow::Calibrate, Workflow::ArmScan] {
            if ui
                .add_enabled(can_run, egui::Button::new(w.label()))
                .on_disabled_hover_text("serial ports, disconnected")
                .clicked()
            {
                vp.confirm = Some(w);
            }
        }
    });
    ui.horizontal(|ui| {
        let l = ui.label("Arm scan: IDs up to");
        ui.add(egui::DragValue::new(&mut vp.scan_max_id).range(0..=252))
            .labelled_by(l.id);
    });
    if let Some(w) = vp.confirm {
        ui.colored_label(Color32::from_rgb(220, 140, 0), w.warning());
        ui.horizontal(|ui| {
            if ui
                .button(format!("Confirm: run the {}", w.label().to_lowercase()))
                .clicked()
            {
                vp.confirm = None;
                vp.run(w);
            }
            if ui.button("Cancel").clicked() {
                vp.confirm = None;
            }
        });
    }
    if let Some(rx) = &vp.scan_rx {
        vp.scanned.extend(rx.try_iter());
    }
    if vp.workflow_cancel.is_some() && vp.workflow_rx.is_some() && ui.button("Cancel").clicked() {
        if let Some(c) = &vp.workflow_cancel {
            c.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
    if let Some(rx) = &vp.workflow_rx {
        let mut done = false;
        while let Ok(l) = rx.try_recv() {
            done |= l.contains(" finished: ");
            vp.workflow_output.push(l);
        }
        if done {
            vp.workflow_rx = None;
            vp.workflow_cancel = None;
            if let Some(rx) = vp.scan_rx.take() {
                vp.scanned.extend(rx.try_iter());
            }
        }
        ui.ctx()
            .request_repaint_after(std::time::Duration::from_millis(100));
    }
    for l in &vp.workflow_output {
        ui.monospace(l);
    }
    if !vp.scanned.is_empty() {
        egui::Grid::new("scanned-servos")
            .striped(true)
            .show(ui, |ui| {
                for h in ["ID", "model", "firmware", "protocol", "baud [bps]"] {
                    ui.strong(h);
                }
                ui.end_row();
                for s in &vp.scanned {
                    ui.label(s.id.to_string());
                    ui.label(pam_station::vehicle::describe_model_number(s.model_number));
                    ui.label(s.firmware.to_string());
                    ui.label(format!("Protocol {}", s.protocol));
                    ui.label(s.baud.to_string());
                    ui.end_row();
                }
            });
    }
}
