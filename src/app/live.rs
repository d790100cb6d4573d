//! Live plots while flying: the reference against the measurement, the end-effector error, the
//! inputs and the rotors' saturation, over a sliding window of the telemetry the session keeps.
//!
//! The plots sit in a scrolling page: the mouse wheel scrolls the page, never a plot (drag to
//! pan, Ctrl + wheel to zoom, double-click to reset). Every plot shows the same time window, its
//! legend below it, and lines break where their signal has a gap.

use super::plots::{self, gapped_line, y_range, Entry, MinSpan};
use super::session::Session;
use super::signals::{self, Composer, Overlays, Signal, Source};
use egui::{Color32, Ui};
use egui_plot::{HLine, PlotPoint};
use pam_station::flatness::feasibility::THRUST_HEADROOM_WARNING as HEADROOM;
use pam_station::flight::Sample;
use pam_station::telemetry::columns::Field;
use pam_station::vehicle::Vehicle;
use std::collections::BTreeSet;

/// Most points drawn per line: the frame time stays flat whatever the window.
const MAX_POINTS: usize = 600;

pub struct LivePlots {
    /// Sliding window [s].
    pub window: f64,
    pub paused: bool,
    /// The window as it was when paused.
    frozen: Vec<Sample>,
    /// Samples in the window last drawn (for the status line and tests).
    pub shown: usize,
    /// Whether each plot shows its legend (a row under it).
    pub legends: bool,
    /// The lines hidden by a click on their legend entry, by name.
    pub hidden: BTreeSet<String>,
    /// The window's samples, refilled every frame into the same buffer.
    data: Vec<Sample>,
    /// The page's scroll offset [points], and each plot's bounds and place on the screen, as
    /// last drawn (for tests).
    pub scroll: f32,
    pub bounds: Vec<(&'static str, egui_plot::PlotBounds, egui::Rect)>,
    /// The standard plots are shown (else the composed tab of `composer`).
    pub standard: bool,
    /// The operator's own tabs of signals, composed in the signal browser.
    pub composer: Composer,
    /// The vehicle's record columns and each numeric one's field in a sample, resolved when
    /// the vehicle's shape changes (`fields_for`), not per frame.
    pub columns: Vec<String>,
    fields: Vec<(String, Field)>,
    fields_for: Option<Vec<usize>>,
}

impl Default for LivePlots {
    fn default() -> Self {
        Self {
            window: 10.0,
            paused: false,
            frozen: Vec::new(),
            shown: 0,
            legends: true,
            hidden: BTreeSet::new(),
            data: Vec::with_capacity(MAX_POINTS + 1),
            scroll: 0.0,
            bounds: Vec::new(),
            standard: true,
            composer: Composer::new(Vec::new()),
            columns: Vec::new(),
            fields: Vec::new(),
            fields_for: None,
        }
    }
}

/// The last `window` seconds of the session's telemetry, at most [`MAX_POINTS`] of them evenly
/// spaced, into `out` (cleared first; its capacity is reused).
fn window_of(session: &Session, window: f64, out: &mut Vec<Sample>) {
    out.clear();
    let Some(last) = session.history.back() else {
        return;
    };
    let from = last.t - window;
    let start = session.history.partition_point(|s| s.t < from);
    let n = session.history.len() - start;
    let step = n.div_ceil(MAX_POINTS).max(1);
    out.extend(session.history.range(start..).step_by(step).copied());
}

/// A named series of (t, y) points; a non-finite y is a gap.
struct Series {
    name: String,
    points: Vec<PlotPoint>,
    color: Option<Color32>,
    width: Option<f32>,
}

fn series(name: &str, data: &[Sample], f: impl Fn(&Sample) -> f64) -> Series {
    Series {
        name: name.to_string(),
        points: data.iter().map(|s| PlotPoint::new(s.t, f(s))).collect(),
        color: None,
        width: None,
    }
}

impl Series {
    fn color(mut self, c: Color32) -> Self {
        self.color = Some(c);
        self
    }
    fn width(mut self, w: f32) -> Self {
        self.width = Some(w);
        self
    }
}

/// A horizontal mark across a plot: a limit, drawn and named in the legend.
struct Mark {
    name: String,
    y: f64,
    color: Color32,
    dashed: bool,
}

/// The smallest y span of each live plot, in its own unit.
pub const POSITION_SPAN: MinSpan = MinSpan(0.05); // m
pub const ANGLE_SPAN: MinSpan = MinSpan(2.0); // deg
pub const EE_SPAN: MinSpan = MinSpan(5.0); // mm
pub const THRUST_SPAN: MinSpan = MinSpan(1.0); // N
pub const TORQUE_SPAN: MinSpan = MinSpan(0.05); // N m

/// The smallest height of one live plot [points]: short enough for two rows at 720p, tall
/// enough for four tick labels.
const MIN_HEIGHT: f32 = 150.0;

/// The Fly tab's live plots: the window and pause controls, a status line, then the plots of
/// the reference against the measurement and of the inputs, in two columns of a scrolling page.
pub fn live_plots_ui(ui: &mut Ui, lp: &mut LivePlots, session: &Session, vehicle: &Vehicle) {
    controls_ui(ui, lp, session);
    signals::tabs_ui(ui, &mut lp.composer, Some(&mut lp.standard));
    resolve_fields(lp, vehicle);
    let LivePlots {
        paused,
        frozen,
        shown,
        legends,
        hidden,
        data,
        scroll,
        bounds,
        window,
        standard,
        composer,
        columns,
        fields,
        fields_for: _,
    } = lp;
    let data: &[Sample] = if *paused {
        frozen
    } else {
        window_of(session, *window, data);
        data
    };
    *shown = data.len();
    status_ui(ui, data, *paused);
    if !*standard {
        let src = Live {
            data,
            fields,
            window: *window,
        };
        composed_ui(ui, composer, columns, &src);
        return;
    }
    bounds.clear();
    // Every plot spans the same window, whatever its own data covers (the end-effector error
    // has none outside the task): the time axes line up without relying on a link.
    let x = match (data.first(), data.last()) {
        (Some(a), Some(b)) => Some((a.t.min(b.t - *window), b.t)),
        _ => None,
    };
    let mut f = PlotFrame {
        height: ((ui.available_height() - 60.0) / 4.0).clamp(MIN_HEIGHT, 260.0),
        group: ui.scope_id().with("live-time"),
        legends: *legends,
        x,
        hidden,
        bounds,
    };
    let out = egui::ScrollArea::vertical()
        .id_salt("live-page")
        .auto_shrink([false, false])
        .show(ui, |ui| {
            ui.columns(2, |cols| page_ui(cols, &mut f, data, vehicle));
        });
    *scroll = out.state.clamped_offset().y;
}

/// The live plots' page, in two columns: position, pitch, joints, end effector, thrust, rotors
/// and torques.
fn page_ui(cols: &mut [Ui], f: &mut PlotFrame<'_>, data: &[Sample], vehicle: &Vehicle) {
    let n = vehicle.link_count();
    f.plot(
        &mut cols[0],
        "live-pos",
        "x0, altitude −z0 [m]",
        POSITION_SPAN,
        vec![
            series("x0 ref [m]", data, |s| s.p0_d[0]),
            series("x0 [m]", data, |s| s.p0[0]),
            series("altitude ref [m]", data, |s| -s.p0_d[2]),
            series("altitude [m]", data, |s| -s.p0[2]),
        ],
        vec![],
    );
    f.plot(
        &mut cols[1],
        "live-pitch",
        "pitch θ0 [deg]",
        ANGLE_SPAN,
        vec![
            series("θ0 ref [deg]", data, |s| s.theta0_d.to_degrees()),
            series("θ0 [deg]", data, |s| s.theta0.to_degrees()),
        ],
        vec![],
    );
    joints_plot_ui(&mut cols[0], f, data, n);
    ee_plot_ui(&mut cols[1], f, data, vehicle.arms.len());
    f.plot(
        &mut cols[0],
        "live-thrust",
        "total thrust u_t [N]",
        THRUST_SPAN,
        vec![
            series("u_t nominal [N]", data, |s| s.u_t_d),
            series("u_t commanded [N]", data, |s| s.u_t),
        ],
        vec![],
    );
    rotors_plot_ui(&mut cols[1], f, data, vehicle);
    torques_plot_ui(&mut cols[0], f, data, n);
}

/// The record columns of `vehicle` and their fields, resolved again only when the vehicle's
/// shape (links per arm, rotors) changed.
fn resolve_fields(lp: &mut LivePlots, vehicle: &Vehicle) {
    let shape_matches = lp.fields_for.as_ref().is_some_and(|s| {
        s.len() == vehicle.arms.len() + 1
            && s[0] == vehicle.rotors.count()
            && s[1..]
                .iter()
                .zip(&vehicle.arms)
                .all(|(n, a)| *n == a.links.len())
    });
    if shape_matches {
        return;
    }
    let mut shape = vec![vehicle.rotors.count()];
    shape.extend(vehicle.arms.iter().map(|a| a.links.len()));
    lp.fields_for = Some(shape);
    lp.columns = pam_station::telemetry::record::header(vehicle)
        .split(',')
        .map(String::from)
        .collect();
    lp.fields = lp
        .columns
        .iter()
        .filter_map(|c| Field::of(c, vehicle).map(|f| (c.clone(), f)))
        .collect();
}

/// The live telemetry's window as a view's source: one run.
struct Live<'a> {
    data: &'a [Sample],
    fields: &'a [(String, Field)],
    window: f64,
}

impl Live<'_> {
    fn field(&self, column: &str) -> Option<Field> {
        self.fields
            .iter()
            .find(|(c, _)| c == column)
            .map(|(_, f)| *f)
    }
}

impl Source for Live<'_> {
    fn runs(&self) -> usize {
        1
    }
    fn run_name(&self, _: usize) -> String {
        "live".into()
    }
    fn points(&self, _: usize, signal: &Signal, out: &mut Vec<PlotPoint>) -> bool {
        out.clear();
        let Some(f) = self.field(&signal.column) else {
            return false;
        };
        out.extend(
            self.data
                .iter()
                .map(|s| PlotPoint::new(s.t, f.get(s) * signal.scale)),
        );
        true
    }
    fn value_at(&self, _: usize, signal: &Signal, t: f64) -> Option<f64> {
        let f = self.field(&signal.column)?;
        let d = self.data;
        signals::interpolate_with(d.len(), |k| d[k].t, |k| f.get(&d[k]), t)
            .map(|v| v * signal.scale)
    }
    fn time_range(&self) -> Option<(f64, f64)> {
        let last = self.data.last()?.t;
        Some((last - self.window, last))
    }
}

/// The composed tab shown: the signal browser beside its plots, stacked one per unit, over
/// the live window.
fn composed_ui(ui: &mut Ui, composer: &mut Composer, columns: &[String], src: &Live) {
    ui.horizontal_top(|ui| {
        ui.vertical(|ui| {
            ui.set_width(230.0);
            egui::ScrollArea::vertical()
                .id_salt("live-browser")
                .show(ui, |ui| signals::browser_ui(ui, columns, composer));
        });
        ui.vertical(|ui| {
            egui::ScrollArea::vertical()
                .id_salt("live-composed")
                .auto_shrink([false, false])
                .show(ui, |ui| {
                    let (view, state) = composer.view_mut();
                    if view.axes.is_empty() {
                        ui.label("No signal on this plot: tick some in the browser.");
                    }
                    let n = view.axes.len().max(1) as f32;
                    let height = ((ui.available_height() - 40.0) / n).clamp(MIN_HEIGHT, 320.0);
                    let none = Overlays::default();
                    signals::view_ui(ui, "live-view", view, src, &none, state, height);
                });
        });
    });
}

/// The row above the plots: the sliding window's length, Pause/Resume (pausing freezes the
/// window as it is), and whether the plots show their legends.
fn controls_ui(ui: &mut Ui, lp: &mut LivePlots, session: &Session) {
    ui.horizontal(|ui| {
        let l = ui.label("Window [s]");
        ui.add(
            egui::DragValue::new(&mut lp.window)
                .range(1.0..=60.0)
                .suffix(" s"),
        )
        .labelled_by(l.id);
        let label = if lp.paused { "Resume" } else { "Pause" };
        if ui.button(label).clicked() {
            lp.paused = !lp.paused;
            if lp.paused {
                window_of(session, lp.window, &mut lp.frozen);
            }
        }
        ui.checkbox(&mut lp.legends, "Legends")
            .on_hover_text("Show each plot's legend under it (click a name to hide its line)");
    })
    .response
    .on_hover_text("Wheel: scroll the page · drag: pan · Ctrl + wheel: zoom · double-click: reset");
}

/// The status line: how many samples are drawn, the latest time and phase, or that there is
/// no telemetry yet.
fn status_ui(ui: &mut Ui, data: &[Sample], paused: bool) {
    match data.last() {
        Some(s) => ui.label(format!(
            "Live: {} samples drawn, latest t = {:.2} s, phase {}{} · altitude is −z (NED: z points down)",
            data.len(),
            s.t,
            s.phase,
            if paused { " (paused)" } else { "" }
        )),
        None => ui.label("Live: no telemetry yet (arm to start the loop)"),
    };
}

/// What every live plot shares: its height, the group that links the time axes, whether
/// legends are shown, the time window every plot spans, the lines hidden from the legends, and
/// where each plot's bounds are reported.
struct PlotFrame<'a> {
    height: f32,
    group: egui::Id,
    legends: bool,
    x: Option<(f64, f64)>,
    hidden: &'a mut BTreeSet<String>,
    bounds: &'a mut Vec<(&'static str, egui_plot::PlotBounds, egui::Rect)>,
}

impl PlotFrame<'_> {
    /// One live plot: its lines, horizontal marks, at least `span` tall, over the frame's time
    /// window, its legend under it.
    fn plot(
        &mut self,
        ui: &mut Ui,
        id: &'static str,
        y: &str,
        span: MinSpan,
        lines: Vec<Series>,
        marks: Vec<Mark>,
    ) {
        let mut plot = super::time_plot(id, y, self.height, self.group)
            .y_axis_min_width(36.0)
            .auto_bounds([true, true]);
        if let Some((a, b)) = self.x {
            plot = plot.include_x(a).include_x(b);
        }
        let shown = |name: &str| !self.hidden.contains(name);
        let ys = lines
            .iter()
            .filter(|l| shown(&l.name))
            .flat_map(|l| l.points.iter().map(|p| p.y));
        if let Some((lo, hi)) = y_range(ys, span) {
            plot = plot.include_y(lo).include_y(hi);
        }
        let colors: Vec<Color32> = lines
            .iter()
            .enumerate()
            .map(|(i, l)| l.color.unwrap_or_else(|| plots::color(i)))
            .collect();
        let hidden = &*self.hidden;
        let r = plot.show(ui, |pu| {
            for (l, c) in lines.iter().zip(&colors) {
                if hidden.contains(&l.name) {
                    continue;
                }
                gapped_line(pu, &l.name, &l.points, |line| {
                    let line = line.color(*c);
                    match l.width {
                        Some(w) => line.width(w),
                        None => line,
                    }
                });
            }
            for m in marks.iter().filter(|m| !hidden.contains(&m.name)) {
                let mut h = HLine::new(m.name.as_str(), m.y).color(m.color);
                if m.dashed {
                    h = h.style(egui_plot::LineStyle::dashed_loose());
                }
                pu.hline(h);
            }
        });
        self.bounds
            .push((id, *r.transform.bounds(), r.response.rect));
        if self.legends {
            let entries = lines
                .iter()
                .zip(&colors)
                .map(|(l, c)| Entry {
                    name: &l.name,
                    color: *c,
                    dashed: false,
                })
                .chain(marks.iter().map(|m| Entry {
                    name: &m.name,
                    color: m.color,
                    dashed: m.dashed,
                }));
            plots::legend_row_ui(ui, entries, Some(self.hidden));
        }
    }
}

/// The joint angles θ_k, each reference against its measurement [deg].
fn joints_plot_ui(ui: &mut Ui, f: &mut PlotFrame, data: &[Sample], n: usize) {
    let mut joints = Vec::new();
    for k in 0..n {
        joints.push(series(&format!("θ_{} ref [deg]", k + 1), data, move |s| {
            s.theta_d[k].to_degrees()
        }));
        joints.push(series(&format!("θ_{} [deg]", k + 1), data, move |s| {
            s.theta[k].to_degrees()
        }));
    }
    f.plot(
        ui,
        "live-joints",
        "joint angle θ [deg]",
        ANGLE_SPAN,
        joints,
        vec![],
    );
}

/// Each arm's end-effector error [mm], a gap while the end effector is not tracked.
fn ee_plot_ui(ui: &mut Ui, f: &mut PlotFrame, data: &[Sample], arms: usize) {
    let ee = (0..arms.min(pam_station::vehicle::MAX_ARMS))
        .map(|a| {
            series(&format!("EE {} error [mm]", a + 1), data, move |s| {
                if s.tracked {
                    s.ee_error[a] * 1e3
                } else {
                    f64::NAN
                }
            })
        })
        .collect();
    f.plot(
        ui,
        "live-ee",
        "end-effector error [mm]",
        EE_SPAN,
        ee,
        vec![],
    );
}

/// Each rotor's thrust against its limits and the headroom line, with the saturation mark.
fn rotors_plot_ui(ui: &mut Ui, f: &mut PlotFrame, data: &[Sample], vehicle: &Vehicle) {
    let red = Color32::from_rgb(230, 60, 60);
    let amber = Color32::from_rgb(230, 150, 30);
    let r = vehicle.rotors.count();
    let mut rotors: Vec<Series> = (0..r)
        .map(|k| series(&format!("f_{} [N]", k + 1), data, move |s| s.thrust[k]))
        .collect();
    // Saturation drawn on the thrust axis: a thick mark at the limit a rotor is at, only while
    // it is there and the vehicle flies under the controller (on the ground the rotors idle
    // by design). The mark breaks where the saturation ends.
    let max = vehicle.rotors.thrust_max;
    let min = vehicle.rotors.thrust_min;
    rotors.push(
        series("saturated (at the limit)", data, move |s| {
            saturation_mark(s, r, min, max)
        })
        .color(red)
        .width(4.0),
    );
    let limit = |name: String, y: f64, color: Color32, dashed: bool| Mark {
        name,
        y,
        color,
        dashed,
    };
    f.plot(
        ui,
        "live-rotors",
        "rotor thrust f [N]",
        THRUST_SPAN,
        rotors,
        vec![
            limit(format!("max {max:.2} N"), max, red, false),
            limit(
                format!("{:.0} % of max", HEADROOM * 100.0),
                HEADROOM * max,
                amber,
                true,
            ),
            limit(format!("min {min:.2} N"), min, red, false),
        ],
    );
}

/// The torques: the base's nominal and commanded pitch torque, each joint's nominal τ_k.
fn torques_plot_ui(ui: &mut Ui, f: &mut PlotFrame, data: &[Sample], n: usize) {
    let mut torques = vec![
        series("u_r nominal [N m]", data, |s| s.u_r_d),
        series("u_r pitch commanded [N m]", data, |s| s.u_r[1]),
    ];
    for k in 0..n {
        torques.push(series(
            &format!("τ_{} nominal [N m]", k + 1),
            data,
            move |s| s.tau_d[k],
        ));
    }
    f.plot(
        ui,
        "live-torques",
        "torques u_r, τ [N m]",
        TORQUE_SPAN,
        torques,
        vec![],
    );
}

/// Where the saturation mark goes for sample `s`: at the limit (max, else min) that one of
/// its `r` rotors is at while the controller flies the vehicle; NaN (no mark) otherwise. On
/// the ground (landed, armed, spooling up, disarmed, cut) there is none, whatever the rotors
/// read.
fn saturation_mark(s: &Sample, r: usize, min: f64, max: f64) -> f64 {
    use pam_station::flight::Phase;
    let tol = 1e-6 * max.abs().max(1.0);
    let thrust = &s.thrust[..r.min(s.thrust.len())];
    if !s.phase.airborne_control() || s.phase == Phase::Landed {
        f64::NAN
    } else if thrust.iter().any(|f| *f >= max - tol) {
        max
    } else if thrust.iter().any(|f| *f <= min + tol) {
        min
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tick labels at a 0.05 step read 0.05 apart, and zero never reads "-0"; a 5-based grid's
    /// steps (0.25, 0.0016) keep every digit they need.
    #[test]
    fn tick_labels_never_repeat_and_zero_has_no_sign() {
        let label = |value: f64, step_size: f64| {
            super::super::tick_label(egui_plot::GridMark { value, step_size }, &(0.0..=1.0))
        };
        let ticks: Vec<String> = [0.0, -0.05, -0.1, -0.15]
            .iter()
            .map(|v| label(*v, 0.05))
            .collect();
        assert_eq!(ticks, ["0.00", "-0.05", "-0.10", "-0.15"]);
        assert_eq!(label(-1e-17, 0.1), "0.0");
        assert_eq!(label(-0.0, 1.0), "0");
        assert_eq!(label(25.0, 25.0), "25");
        let fine: Vec<String> = [0.0016, 0.0032, 0.0048]
            .iter()
            .map(|v| label(*v, 0.0016))
            .collect();
        assert_eq!(fine, ["0.0016", "0.0032", "0.0048"]);
        assert_eq!(label(-0.25, 0.25), "-0.25");
        assert_eq!(label(-0.2, 5f64.powi(-1)), "-0.2");
    }

    /// Issue 30: after touchdown the rotors idle at 3.65 N and no mark is drawn at the limit;
    /// in flight the mark sits at the limit the rotor is at; landed, even a rotor at its
    /// minimum draws none.
    #[test]
    fn saturation_mark_only_at_the_limit_a_rotor_is_at_in_flight() {
        use pam_station::flatness::SegmentKind;
        use pam_station::flight::Phase;
        let mut s = Sample::empty();
        s.thrust[..4].copy_from_slice(&[3.65; 4]);
        s.saturation.kept[0] = 0.5;
        s.phase = Phase::Disarmed;
        assert!(saturation_mark(&s, 4, 0.2, 5.26).is_nan());
        s.phase = Phase::Plan(SegmentKind::Task);
        assert!(saturation_mark(&s, 4, 0.2, 5.26).is_nan());
        s.thrust[2] = 5.26;
        assert_eq!(saturation_mark(&s, 4, 0.2, 5.26), 5.26);
        s.thrust[2] = 0.2;
        assert_eq!(saturation_mark(&s, 4, 0.2, 5.26), 0.2);
        s.phase = Phase::Landed;
        assert!(saturation_mark(&s, 4, 0.2, 5.26).is_nan());
    }

    /// Issue 30: two saturations ten seconds apart are two marks, not one bar along the limit
    /// line between them.
    #[test]
    fn a_mark_breaks_where_the_saturation_ends() {
        use pam_station::flatness::SegmentKind;
        use pam_station::flight::Phase;
        let data: Vec<Sample> = (0..30)
            .map(|k| {
                let mut s = Sample::empty();
                s.t = k as f64;
                s.phase = Phase::Plan(SegmentKind::Task);
                s.thrust[..4].copy_from_slice(&[3.65; 4]);
                if !(3..=25).contains(&k) {
                    s.thrust[0] = 5.26;
                }
                s
            })
            .collect();
        let mark = series("saturated", &data, |s| saturation_mark(s, 4, 0.2, 5.26));
        let runs: Vec<usize> = mark
            .points
            .split(|p| !p.y.is_finite())
            .filter(|r| !r.is_empty())
            .map(<[PlotPoint]>::len)
            .collect();
        assert_eq!(runs, [3, 4]);
    }
}
