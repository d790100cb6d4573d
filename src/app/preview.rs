//! The preview of the whole flight plan: the nominal inputs against the vehicle's limits, the
//! feasibility verdict, and a 2D drawing of the vehicle that scrubs along the plan.

use super::plots::{self, Entry};
use egui::{Color32, Pos2, Stroke, Ui};
use egui_plot::{HLine, Line, PlotPoints, VLine};
use pam_station::flatness::feasibility::THRUST_HEADROOM_WARNING as HEADROOM;
use pam_station::flatness::feasibility::{motor_rates_and_torques, Check, Limit};
use pam_station::flatness::{
    sweep, FeasibilityReport, FeedForwardMode, Plan, PlanParams, Pose, Trajectory, Workspace,
};
use pam_station::vehicle::{rotate_xz, Site, Vehicle};
use std::time::Instant;

/// Preview sample rate [Hz]: fine enough for the plots, cheap enough to recompute per edit.
pub const PREVIEW_RATE: f64 = 100.0;

/// The nominal of the whole plan, as plot series.
#[derive(Default)]
pub struct Preview {
    pub t: Vec<f64>,
    pub theta0: Vec<f64>,
    pub u_t: Vec<f64>,
    pub u_r: Vec<f64>,
    /// Per joint.
    pub tau: Vec<Vec<f64>>,
    /// Per rotor [N].
    pub thrust: Vec<Vec<f64>>,
    /// Per motor: speed [rad/s] and torque [N m].
    pub motor_speed: Vec<Vec<f64>>,
    pub motor_torque: Vec<Vec<f64>>,
    /// For the drawing: P0 (x, z) and each link's absolute angle.
    pub p0: Vec<[f64; 2]>,
    pub q: Vec<Vec<f64>>,
    /// Each joint's relative angle θ [rad] (what the joint limits bound).
    pub theta: Vec<Vec<f64>>,
    /// The problem list is unfolded past its first lines.
    pub show_all_problems: bool,
    pub report: Option<FeasibilityReport>,
    pub leaves_geofence_at: Option<f64>,
    pub error: Option<String>,
    pub segments: Vec<(f64, &'static str)>,
    pub compute_ms: f64,
    /// The scrubbed time [s].
    pub scrub: f64,
    /// The closed loop at the task's least damped instant, with the gains being tuned: a line,
    /// and whether it is unsafe (a mode unstable or ζ < 0.05).
    pub margins: Option<(String, bool)>,
}

/// The closed loop's margins at the task's least damped instant (frozen-time linearisation at
/// eight instants over one period), as one line for the preview.
pub fn worst_instant_line(
    vehicle: &Vehicle,
    task: &Trajectory,
    gains: &pam_station::vehicle::Gains,
    model: (pam_station::sim::ModelKind, pam_station::link::StatePath),
) -> (String, bool) {
    use pam_station::station::stability;
    let cfg = stability::loop_config(vehicle, model.0, model.1);
    let plan = Plan::task_only(task.clone());
    match stability::worst_instant(
        vehicle,
        gains,
        &cfg,
        &plan,
        pam_station::flatness::FeedForwardMode::Dynamic,
    ) {
        Ok((t, a)) => match a.least_damped() {
            Some(m) => {
                let unsafe_ = !a.stable || m.damping < stability::MIN_SAFE_DAMPING;
                let margin = if !a.stable {
                    "unstable there".to_string()
                } else if a.delay_margin.is_finite() {
                    format!("delay margin {:.0} ms", a.delay_margin * 1e3)
                } else {
                    "no latency destabilises it".to_string()
                };
                (
                    format!(
                        "Closed loop at the task's least damped instant (t = {t:.2} s of the task, {} model): the {} mode, {:.2} Hz, ζ = {:.3}; {margin}",
                        model.0, m.name, m.frequency_hz, m.damping
                    ),
                    unsafe_,
                )
            }
            None => ("Closed loop: no modes".into(), true),
        },
        Err(e) => (format!("Closed loop: cannot analyse the task: {e}"), true),
    }
}

impl Preview {
    /// Recomputes the preview of `task` flown from the rest pose at the origin.
    pub fn compute(vehicle: &Vehicle, task: &Trajectory, site: &Site) -> Self {
        let started = Instant::now();
        let mut p = Preview::default();
        let mut ground = Pose::rest(vehicle, 0.0);
        ground.z0 = vehicle.rest.z0;
        let plan = match Plan::flight(vehicle, task.clone(), &ground, &PlanParams::default()) {
            Ok(plan) => plan,
            Err(e) => {
                p.error = Some(format!("trajectory `{}`: {e}", task.name));
                return p;
            }
        };
        p.segments = plan
            .segments()
            .iter()
            .map(|s| (s.t0, s.kind.as_str()))
            .collect();
        let n = vehicle.link_count();
        let r = vehicle.rotors.count();
        p.tau = vec![Vec::new(); n];
        p.q = vec![Vec::new(); n];
        p.theta = vec![Vec::new(); n];
        p.motor_speed = vec![Vec::new(); n];
        p.motor_torque = vec![Vec::new(); n];
        p.thrust = vec![Vec::new(); r];
        let (mut speed, mut torque) = (vec![0.0; n], vec![0.0; n]);
        let mut ws = Workspace::new(vehicle);
        let mut outside = None;
        let result = sweep(
            vehicle,
            &plan,
            FeedForwardMode::Dynamic,
            PREVIEW_RATE,
            &mut ws,
            |nom, ws| {
                p.t.push(nom.t);
                p.theta0.push(nom.theta0);
                p.u_t.push(nom.u_t);
                p.u_r.push(nom.u_r);
                p.p0.push(nom.p0);
                motor_rates_and_torques(vehicle, &ws.links, &mut speed, &mut torque);
                for (k, l) in ws.links.iter().enumerate() {
                    p.tau[k].push(l.tau);
                    p.q[k].push(l.q);
                    p.theta[k].push(l.theta);
                    p.motor_speed[k].push(speed[k]);
                    p.motor_torque[k].push(torque[k]);
                }
                for (k, f) in ws.thrusts_dynamic.iter().enumerate() {
                    p.thrust[k].push(*f);
                }
                if outside.is_none() && !site.contains([nom.p0[0], 0.0, nom.p0[1]]) {
                    outside = Some(nom.t);
                }
            },
        );
        match result {
            Ok(report) => p.report = Some(report),
            Err(e) => p.error = Some(format!("trajectory `{}`: {e}", task.name)),
        }
        p.leaves_geofence_at = outside;
        p.compute_ms = started.elapsed().as_secs_f64() * 1e3;
        p
    }

    pub fn duration(&self) -> f64 {
        self.t.last().copied().unwrap_or(0.0)
    }

    /// Feasible and inside the geofence.
    pub fn is_feasible(&self) -> bool {
        self.error.is_none()
            && self.leaves_geofence_at.is_none()
            && self.report.as_ref().is_some_and(|r| r.is_feasible())
    }

    /// One line per problem in plain words, the root cause first: a plan that cannot be made,
    /// then the geofence (a 100 m amplitude is a geofence problem before it is sixteen thrust
    /// problems), then each violated limit in the order it is first exceeded.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(e) = &self.error {
            out.push(e.clone());
        }
        if let Some(t) = self.leaves_geofence_at {
            out.push(format!("P0 leaves the site's geofence at t = {t:.2} s"));
        }
        if let Some(r) = &self.report {
            let mut v: Vec<&Check> = r.violations().collect();
            v.sort_by(|a, b| {
                a.first_violation_t
                    .unwrap_or(f64::INFINITY)
                    .total_cmp(&b.first_violation_t.unwrap_or(f64::INFINITY))
            });
            out.extend(v.into_iter().map(Check::plain));
        }
        out
    }

    /// Each violated limit's intervals on the plan's time axis, by the plot that shows it.
    pub fn violation_intervals(&self) -> Vec<(PlotKind, f64, f64)> {
        let Some(r) = &self.report else {
            return Vec::new();
        };
        let mut out = Vec::new();
        let mut nth = std::collections::HashMap::new();
        for c in &r.checks {
            let k = nth.entry(c.limit.infeasible_name()).or_insert(0usize);
            let index = *k;
            *k += 1;
            if !c.violated() || c.limit == Limit::ThrustHeadroom {
                continue;
            }
            let (plot, y) = match c.limit {
                Limit::ThrustHigh | Limit::ThrustLow => (PlotKind::Thrust, self.thrust.get(index)),
                Limit::JointTorque => (PlotKind::MotorTorque, self.motor_torque.get(index)),
                Limit::JointVelocity => (PlotKind::MotorSpeed, self.motor_speed.get(index)),
                Limit::Pitch => (PlotKind::Pitch, Some(&self.theta0)),
                Limit::JointAngle => (PlotKind::Joint, self.theta.get(index)),
                Limit::ThrustHeadroom => continue,
            };
            if let Some(y) = y {
                out.extend(
                    intervals(&self.t, y, c.lo, c.hi)
                        .into_iter()
                        .map(|(a, b)| (plot, a, b)),
                );
            }
        }
        out
    }

    /// Times at which a limit is first exceeded, for the plot markers.
    fn violation_times(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self
            .report
            .iter()
            .flat_map(|r| r.violations().filter_map(|c| c.first_violation_t))
            .collect();
        v.extend(self.leaves_geofence_at);
        v
    }
}

/// The plots of the preview that can carry a violated interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PlotKind {
    Pitch,
    Thrust,
    Joint,
    MotorSpeed,
    MotorTorque,
}

/// The intervals of `t` where `y` leaves [lo, hi].
pub fn intervals(t: &[f64], y: &[f64], lo: f64, hi: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start = None;
    for (t, y) in t.iter().zip(y) {
        let bad = !(lo..=hi).contains(y);
        match (bad, start) {
            (true, None) => start = Some(*t),
            (false, Some(a)) => {
                out.push((a, *t));
                start = None;
            }
            _ => {}
        }
    }
    if let (Some(a), Some(b)) = (start, t.last()) {
        out.push((a, *b));
    }
    out
}

fn series(t: &[f64], y: &[f64], scale: f64) -> PlotPoints<'static> {
    // At most ~2000 points per line: the plots stay cheap whatever the plan's length.
    let step = (t.len() / 2000).max(1);
    t.iter()
        .zip(y)
        .step_by(step)
        .map(|(t, y)| [*t, y * scale])
        .collect::<Vec<_>>()
        .into()
}

/// The verdict and the plots.
pub fn preview_ui(ui: &mut Ui, p: &mut Preview, vehicle: &Vehicle) {
    let problems = p.problems();
    if p.is_feasible() {
        feasible_ui(ui, p.report.as_ref());
    } else {
        problems_ui(ui, &problems, &mut p.show_all_problems);
    }
    if let Some((line, bad)) = &p.margins {
        if *bad {
            ui.colored_label(ui.visuals().error_fg_color, line);
        } else {
            ui.label(line);
        }
    }
    ui.label(format!(
        "Plan {:.1} s: {}. Computed in {:.1} ms at {PREVIEW_RATE:.0} Hz.",
        p.duration(),
        p.segments
            .iter()
            .map(|(t, k)| format!("{k} {t:.1} s"))
            .collect::<Vec<_>>()
            .join(", "),
        p.compute_ms
    ));
    if p.t.is_empty() {
        return;
    }
    let p: &Preview = p;
    // The Design tab scrolls: fixed heights read better than squeezing into the window.
    let kit = PlotKit {
        p,
        marks: p.violation_times(),
        shaded: p.violation_intervals(),
        height: 190.0,
        group: ui.scope_id().with("preview-time"),
    };
    let deg = 180.0 / std::f64::consts::PI;
    let named = |n: usize, name: &dyn Fn(usize) -> String| -> Vec<Legend> {
        (0..n).map(|k| (name(k), plots::color(k), false)).collect()
    };
    ui.columns(2, |cols| {
        pitch_plot_ui(&mut cols[0], &kit, vehicle);
        let ut = named(1, &|_| "u_t [N]".into());
        kit.show(&mut cols[1], "pv-ut", "total thrust u_t [N]", &ut, |pu| {
            pu.line(Line::new("u_t [N]", series(&p.t, &p.u_t, 1.0)).color(plots::color(0)));
        });
        rotor_thrust_plot_ui(&mut cols[0], &kit, vehicle);
        let ur = named(1, &|_| "u_r [N m]".into());
        kit.show(&mut cols[1], "pv-ur", "base torque u_r [N m]", &ur, |pu| {
            pu.line(Line::new("u_r [N m]", series(&p.t, &p.u_r, 1.0)).color(plots::color(0)));
        });
        let theta = |k: usize| format!("θ_{} [deg]", k + 1);
        let joints = (&mut cols[0], "pv-joint", "joint angle θ [deg]");
        kit.items_ui(joints, &p.theta, deg, &theta, Some(PlotKind::Joint));
        let tau = |k: usize| format!("τ_{} [N m]", k + 1);
        let torques = (&mut cols[1], "pv-tau", "joint torque τ [N m]");
        kit.items_ui(torques, &p.tau, 1.0, &tau, None);
        motor_plot_ui(&mut cols[0], &kit, vehicle, Motor::Speed);
        motor_plot_ui(&mut cols[1], &kit, vehicle, Motor::Torque);
    });
}

/// The feasible verdict, and a warning for each limit left with little headroom for feedback.
fn feasible_ui(ui: &mut Ui, report: Option<&FeasibilityReport>) {
    ui.colored_label(Color32::from_rgb(40, 160, 60), "Verdict: feasible");
    if let Some(r) = report {
        for w in r.warnings() {
            ui.colored_label(
                Color32::from_rgb(200, 140, 0),
                format!("Warning: {}: little headroom left for feedback", w.plain()),
            );
        }
    }
}

/// The infeasible verdict with its problems, root cause first: the first three, and a button
/// that unfolds (`show_all`) or folds the rest.
fn problems_ui(ui: &mut Ui, problems: &[String], show_all: &mut bool) {
    let err = ui.visuals().error_fg_color;
    ui.colored_label(
        err,
        format!(
            "Verdict: infeasible, {} problem{} (root cause first; shaded on the plots)",
            problems.len(),
            if problems.len() == 1 { "" } else { "s" }
        ),
    );
    const FIRST: usize = 3;
    let shown = if *show_all { problems.len() } else { FIRST };
    for m in problems.iter().take(shown) {
        ui.colored_label(err, format!("• {m}"));
    }
    if problems.len() > FIRST {
        let label = if *show_all {
            "Show the first 3 only".to_string()
        } else {
            format!("Show {} more", problems.len() - FIRST)
        };
        if ui.small_button(label).clicked() {
            *show_all = !*show_all;
        }
    }
}

/// What every plot of the preview shares: the series, the times a limit is first exceeded and
/// the scrubbed time (marked on each), the violated intervals (shaded), the plots' height and
/// the group that links their time axes.
struct PlotKit<'a> {
    p: &'a Preview,
    marks: Vec<f64>,
    shaded: Vec<(PlotKind, f64, f64)>,
    height: f32,
    group: egui::Id,
}

/// A legend entry of the preview: a line's name, its colour, and whether it is dashed.
type Legend = (String, Color32, bool);

impl PlotKit<'_> {
    /// A time plot of the preview drawn by `draw`, with the marks every plot carries, and its
    /// legend under it (the plot's `legend`, then the limit-exceeded mark if there is one).
    fn show<'b>(
        &'b self,
        ui: &mut Ui,
        id: &str,
        y: &str,
        legend: &[Legend],
        draw: impl FnOnce(&mut egui_plot::PlotUi<'b>) + 'b,
    ) {
        super::time_plot(id, y, self.height, self.group).show(ui, |pu| {
            draw(pu);
            self.add_marks(pu);
        });
        let exceeded = (!self.marks.is_empty()).then_some(Entry {
            name: "limit exceeded",
            color: Color32::RED,
            dashed: false,
        });
        let entries = legend.iter().map(|(name, color, dashed)| Entry {
            name,
            color: *color,
            dashed: *dashed,
        });
        plots::legend_row_ui(ui, entries.chain(exceeded), None);
    }

    /// The marks every plot carries: where a limit is first exceeded, and the scrubbed time.
    fn add_marks(&self, pu: &mut egui_plot::PlotUi) {
        for t in &self.marks {
            pu.vline(
                VLine::new("limit exceeded", *t)
                    .color(Color32::RED)
                    .width(1.5),
            );
        }
        pu.vline(VLine::new("", self.p.scrub).color(Color32::GRAY));
    }

    /// The plot (in `ui`, with its id and y axis) of one line per item (joint angle, torque),
    /// scaled by `scale`, named by `label`, their violations of `shade` shaded.
    fn items_ui(
        &self,
        (ui, id, y): (&mut Ui, &str, &str),
        items: &[Vec<f64>],
        scale: f64,
        label: &dyn Fn(usize) -> String,
        shade: Option<PlotKind>,
    ) {
        let legend: Vec<Legend> = (0..items.len())
            .map(|k| (label(k), plots::color(k), false))
            .collect();
        self.show(ui, id, y, &legend, |pu| {
            self.lines(pu, items, scale, label);
            if let Some(kind) = shade {
                let (lo, hi) = value_range(items, scale);
                self.shade(pu, kind, lo, hi);
            }
        });
    }

    /// One line per item (rotor, joint, motor), scaled by `scale`, named by `label`.
    fn lines(
        &self,
        pu: &mut egui_plot::PlotUi,
        items: &[Vec<f64>],
        scale: f64,
        label: &dyn Fn(usize) -> String,
    ) {
        for (k, y) in items.iter().enumerate() {
            pu.line(Line::new(label(k), series(&self.p.t, y, scale)).color(plots::color(k)));
        }
    }

    /// Each violated interval of the quantity `kind` plots, shaded from `lo` to `hi`.
    fn shade(&self, pu: &mut egui_plot::PlotUi, kind: PlotKind, lo: f64, hi: f64) {
        for (_, a, b) in self.shaded.iter().filter(|(k, _, _)| *k == kind) {
            pu.polygon(
                egui_plot::Polygon::new(
                    "limit exceeded",
                    PlotPoints::from(vec![[*a, lo], [*b, lo], [*b, hi], [*a, hi]]),
                )
                .fill_color(Color32::from_rgba_unmultiplied(230, 40, 40, 50))
                .stroke(Stroke::NONE),
            );
        }
    }
}

/// The smallest and largest finite value of `items`, times `scale`.
fn value_range(items: &[Vec<f64>], scale: f64) -> (f64, f64) {
    items
        .iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v * scale), hi.max(v * scale))
        })
}

/// The pitch θ0 against the vehicle's ± limit, its violations shaded.
fn pitch_plot_ui(ui: &mut Ui, kit: &PlotKit, vehicle: &Vehicle) {
    let p = kit.p;
    let deg = 180.0 / std::f64::consts::PI;
    let lim = vehicle.max_pitch.to_degrees();
    let name = format!("±{lim:.0}° limit");
    let legend = [
        ("θ0 [deg]".to_string(), plots::color(0), false),
        (name.clone(), Color32::RED, false),
    ];
    kit.show(ui, "pv-theta", "pitch θ0 [deg]", &legend, |pu| {
        pu.line(Line::new("θ0 [deg]", series(&p.t, &p.theta0, deg)).color(plots::color(0)));
        pu.hline(HLine::new(name.as_str(), lim).color(Color32::RED));
        pu.hline(HLine::new(name.as_str(), -lim).color(Color32::RED));
        let (lo, hi) = value_range(std::slice::from_ref(&p.theta0), deg);
        kit.shade(pu, PlotKind::Pitch, lo.min(-lim), hi.max(lim));
    });
}

/// Each rotor's thrust against the rotors' maximum, 90 % of it and their minimum, the
/// violations shaded.
fn rotor_thrust_plot_ui(ui: &mut Ui, kit: &PlotKit, vehicle: &Vehicle) {
    let p = kit.p;
    let f = |k: usize| format!("f_{} [N]", k + 1);
    let max = vehicle.rotors.thrust_max;
    let min = vehicle.rotors.thrust_min;
    let amber = Color32::from_rgb(230, 150, 30);
    let (max_name, min_name) = (format!("max {max:.2} N"), format!("min {min:.2} N"));
    let headroom = format!("{:.0} % of max", HEADROOM * 100.0);
    let mut legend: Vec<Legend> = (0..p.thrust.len())
        .map(|k| (f(k), plots::color(k), false))
        .collect();
    legend.extend([
        (max_name.clone(), Color32::RED, false),
        (headroom.clone(), amber, true),
        (min_name.clone(), Color32::RED, false),
    ]);
    kit.show(ui, "pv-thrust", "rotor thrust [N]", &legend, |pu| {
        kit.lines(pu, &p.thrust, 1.0, &f);
        pu.hline(HLine::new(max_name, max).color(Color32::RED));
        pu.hline(
            HLine::new(headroom, HEADROOM * max)
                .color(amber)
                .style(egui_plot::LineStyle::dashed_loose()),
        );
        pu.hline(HLine::new(min_name, min).color(Color32::RED));
        let (lo, hi) = value_range(&p.thrust, 1.0);
        kit.shade(
            pu,
            PlotKind::Thrust,
            lo.min(vehicle.rotors.thrust_min),
            hi.max(max),
        );
    });
}

/// The two plots of the joints' motors, drawn alike: each motor's speed, or its torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Motor {
    Speed,
    Torque,
}

/// Each motor's speed or torque against the symmetric limit of the tightest of the joints'
/// actuators (all motors are drawn against it), the violations shaded.
fn motor_plot_ui(ui: &mut Ui, kit: &PlotKit, vehicle: &Vehicle, motor: Motor) {
    let p = kit.p;
    // The plot's id and y axis, the unit in its lines' names, its limit's name.
    let (id, y, unit, limit_name) = match motor {
        Motor::Speed => (
            "pv-motor-speed",
            "motor speed [rad/s]",
            "rad/s",
            "speed limit",
        ),
        Motor::Torque => (
            "pv-motor-torque",
            "motor torque [N m]",
            "N m",
            "torque limit",
        ),
    };
    let (items, kind) = match motor {
        Motor::Speed => (&p.motor_speed, PlotKind::MotorSpeed),
        Motor::Torque => (&p.motor_torque, PlotKind::MotorTorque),
    };
    let limit = |a: &pam_station::vehicle::Actuator| match motor {
        Motor::Speed => a.velocity_limit,
        Motor::Torque => a.torque_limit,
    };
    let name = |k: usize| format!("motor {} [{unit}]", k + 1);
    let lim = vehicle
        .arms
        .iter()
        .flat_map(|a| a.links.iter())
        .map(|l| limit(&l.actuator))
        .reduce(f64::min);
    let mut legend: Vec<Legend> = (0..items.len())
        .map(|k| (name(k), plots::color(k), false))
        .collect();
    legend.extend(lim.map(|_| (limit_name.to_string(), Color32::RED, false)));
    kit.show(ui, id, y, &legend, |pu| {
        kit.lines(pu, items, 1.0, &name);
        if let Some(lim) = lim {
            pu.hline(HLine::new(limit_name, lim).color(Color32::RED));
            pu.hline(HLine::new(limit_name, -lim).color(Color32::RED));
        }
        let (lo, hi) = value_range(items, 1.0);
        let l = lim.unwrap_or(0.0);
        kit.shade(pu, kind, lo.min(-l), hi.max(l));
    });
}

/// The scrub slider and the 2D drawing of the vehicle at the scrubbed time.
pub fn drawing_ui(ui: &mut Ui, p: &mut Preview, vehicle: &Vehicle) {
    if p.t.is_empty() {
        return;
    }
    let dur = p.duration();
    ui.horizontal(|ui| {
        let l = ui.label("Scrub t [s]");
        ui.add(egui::Slider::new(&mut p.scrub, 0.0..=dur).suffix(" s"))
            .labelled_by(l.id);
    });
    let i = ((p.scrub * PREVIEW_RATE).round() as usize).min(p.t.len() - 1);
    let q: Vec<f64> = p.q.iter().map(|q| q[i]).collect();
    draw_vehicle(ui, vehicle, p.p0[i], p.theta0[i], &q, 220.0);
}

/// A side view (x right, up = −z) of the vehicle at P0 = `p0`, pitch `theta0` and absolute link
/// angles `q`: the body and rotors, each arm as a polyline, the ground.
pub fn draw_vehicle(ui: &mut Ui, vehicle: &Vehicle, p0: [f64; 2], theta0: f64, q: &[f64], h: f32) {
    let (rect, _) = ui.allocate_exact_size(
        egui::vec2(ui.available_width().min(420.0), h),
        egui::Sense::hover(),
    );
    let painter = ui.painter_at(rect);
    painter.rect_filled(rect, 4.0, ui.visuals().extreme_bg_color);
    // 2.4 m across, centred on P0's x, ground near the bottom.
    let scale = rect.width() as f64 / 2.4;
    let origin_x = rect.center().x as f64 - p0[0] * scale;
    let ground_y = rect.bottom() as f64 - 12.0;
    let to =
        |x: f64, z: f64| Pos2::new((origin_x + x * scale) as f32, (ground_y + z * scale) as f32);
    painter.line_segment(
        [
            Pos2::new(rect.left(), ground_y as f32),
            Pos2::new(rect.right(), ground_y as f32),
        ],
        Stroke::new(2.0, Color32::from_rgb(120, 100, 80)),
    );
    let span = super::goto::half_span(vehicle);
    let a = rotate_xz(theta0, [-span, 0.0]);
    let b = rotate_xz(theta0, [span, 0.0]);
    let body = Stroke::new(4.0, Color32::from_rgb(70, 130, 200));
    painter.line_segment(
        [
            to(p0[0] + a[0], p0[1] + a[1]),
            to(p0[0] + b[0], p0[1] + b[1]),
        ],
        body,
    );
    for end in [a, b] {
        let c = to(p0[0] + end[0], p0[1] + end[1] - 0.03);
        painter.line_segment(
            [
                c - egui::vec2(0.1 * scale as f32, 0.0),
                c + egui::vec2(0.1 * scale as f32, 0.0),
            ],
            Stroke::new(2.0, Color32::LIGHT_GRAY),
        );
    }
    let mut k = 0;
    for arm in &vehicle.arms {
        let mut joints = vec![[0.0; 2]; arm.links.len() + 1];
        let q_arm = q.get(k..).unwrap_or(&[]);
        arm.joint_positions(p0, theta0, arm.attachment, q_arm, &mut joints);
        k += arm.links.len();
        let pts: Vec<_> = joints.iter().map(|p| to(p[0], p[1])).collect();
        painter.add(egui::Shape::line(
            pts.clone(),
            Stroke::new(3.0, Color32::from_rgb(220, 120, 40)),
        ));
        for pt in pts {
            painter.circle_filled(pt, 3.0, Color32::WHITE);
        }
    }
    painter.text(
        rect.left_top() + egui::vec2(6.0, 4.0),
        egui::Align2::LEFT_TOP,
        format!(
            "x0 {:.2} m  z0 {:.2} m  θ0 {:.1}°",
            p0[0],
            p0[1],
            theta0.to_degrees()
        ),
        egui::FontId::monospace(12.0),
        ui.visuals().text_color(),
    );
}
