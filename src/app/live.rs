//! Live plots while flying: the reference against the measurement, the end-effector error, the
//! inputs and the rotors' saturation, over a sliding window of the telemetry the session keeps.

use super::session::Session;
use egui::{Color32, Ui};
use egui_plot::{HLine, Line, PlotPoints};
use pam_station::flight::Sample;
use pam_station::vehicle::Vehicle;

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
    /// Whether each plot shows its legend (they can cover the data).
    pub legends: bool,
}

impl Default for LivePlots {
    fn default() -> Self {
        Self {
            window: 10.0,
            paused: false,
            frozen: Vec::new(),
            shown: 0,
            legends: true,
        }
    }
}

fn window_of(session: &Session, window: f64) -> Vec<Sample> {
    let Some(last) = session.history.back() else {
        return Vec::new();
    };
    let from = last.t - window;
    let start = session.history.partition_point(|s| s.t < from);
    let n = session.history.len() - start;
    let step = (n / MAX_POINTS).max(1);
    session
        .history
        .range(start..)
        .step_by(step)
        .copied()
        .collect()
}

/// A named series of (t, y) points, its non-finite values left out.
struct Series {
    name: String,
    points: Vec<[f64; 2]>,
    color: Option<Color32>,
    width: Option<f32>,
}

fn series(name: &str, data: &[Sample], f: impl Fn(&Sample) -> f64) -> Series {
    Series {
        name: name.to_string(),
        points: data
            .iter()
            .map(|s| [s.t, f(s)])
            .filter(|p| p[1].is_finite())
            .collect(),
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

/// The y range a plot shows at least, around its data's middle: autoscale never blows a tenth
/// of a degree of encoder quantisation up to full scale.
#[derive(Debug, Clone, Copy)]
pub struct MinSpan(pub f64);

/// The smallest y span of each live plot, in its own unit.
pub const POSITION_SPAN: MinSpan = MinSpan(0.05); // m
pub const ANGLE_SPAN: MinSpan = MinSpan(2.0); // deg
pub const EE_SPAN: MinSpan = MinSpan(5.0); // mm
pub const THRUST_SPAN: MinSpan = MinSpan(1.0); // N
pub const TORQUE_SPAN: MinSpan = MinSpan(0.05); // N m

/// The y interval that holds every point and spans at least `min` about their middle.
pub fn y_range(lines: &[&[[f64; 2]]], min: MinSpan) -> Option<(f64, f64)> {
    let (lo, hi) = lines
        .iter()
        .flat_map(|l| l.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let half = 0.5 * (hi - lo).max(min.0);
    Some((mid - half, mid + half))
}

/// Height of one legend row, and the legend's margins [points] (small text).
const LEGEND_ROW: f64 = 13.0;
const LEGEND_MARGIN: f64 = 12.0;

/// The top of a y range `lo..hi` that leaves room for a legend of `entries` rows at the top
/// of a plot `height` points tall, so that the legend never sits on the data (at most 60 % of
/// the plot goes to it).
pub fn legend_headroom(lo: f64, hi: f64, entries: usize, height: f32) -> f64 {
    if entries == 0 {
        return hi;
    }
    let f = ((entries as f64 * LEGEND_ROW + LEGEND_MARGIN) / f64::from(height.max(1.0))).min(0.6);
    lo + (hi - lo) / (1.0 - f)
}

/// The fraction of a rotor's maximum thrust the feasibility warnings speak of.
pub const HEADROOM: f64 = 0.9;

/// The Fly tab's live plots: the window and pause controls, a status line, then the plots of
/// the reference against the measurement and of the inputs, in two columns.
pub fn live_plots_ui(ui: &mut Ui, lp: &mut LivePlots, session: &Session, vehicle: &Vehicle) {
    controls_ui(ui, lp, session);
    let data = if lp.paused {
        lp.frozen.clone()
    } else {
        window_of(session, lp.window)
    };
    lp.shown = data.len();
    status_ui(ui, &data, lp.paused);
    let n = vehicle.link_count();
    let f = PlotFrame {
        height: ((ui.available_height() - 30.0) / 4.0).clamp(90.0, 240.0),
        group: ui.scope_id().with("live-time"),
        legends: lp.legends,
    };
    ui.columns(2, |cols| {
        f.plot(
            &mut cols[0],
            "live-pos",
            "x0, altitude −z0 [m]",
            POSITION_SPAN,
            vec![
                series("x0 ref [m]", &data, |s| s.p0_d[0]),
                series("x0 [m]", &data, |s| s.p0[0]),
                series("altitude ref [m]", &data, |s| -s.p0_d[2]),
                series("altitude [m]", &data, |s| -s.p0[2]),
            ],
            vec![],
        );
        f.plot(
            &mut cols[1],
            "live-pitch",
            "pitch θ0 [deg]",
            ANGLE_SPAN,
            vec![
                series("θ0 ref [deg]", &data, |s| s.theta0_d.to_degrees()),
                series("θ0 [deg]", &data, |s| s.theta0.to_degrees()),
            ],
            vec![],
        );
        joints_plot_ui(&mut cols[0], &f, &data, n);
        ee_plot_ui(&mut cols[1], &f, &data, vehicle.arms.len());
        f.plot(
            &mut cols[0],
            "live-thrust",
            "total thrust u_t [N]",
            THRUST_SPAN,
            vec![
                series("u_t nominal [N]", &data, |s| s.u_t_d),
                series("u_t commanded [N]", &data, |s| s.u_t),
            ],
            vec![],
        );
        rotors_plot_ui(&mut cols[1], &f, &data, vehicle);
        torques_plot_ui(&mut cols[0], &f, &data, n);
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
                lp.frozen = window_of(session, lp.window);
            }
        }
        ui.checkbox(&mut lp.legends, "Legends")
            .on_hover_text("Show each plot's legend (click a name to hide its line)");
    });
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

/// What every live plot shares: its height, the group that links the time axes, and whether
/// legends are shown.
struct PlotFrame {
    height: f32,
    group: egui::Id,
    legends: bool,
}

impl PlotFrame {
    /// One live plot: its lines, horizontal marks, at least `span` tall, its x axis shared with
    /// every other live plot, its legend shown or not.
    fn plot(
        &self,
        ui: &mut Ui,
        id: &str,
        y: &str,
        span: MinSpan,
        lines: Vec<Series>,
        hlines: Vec<HLine>,
    ) {
        // Ticks at 1, 5, 25… (and 0.2, 0.04…): short plots still get three or four labels.
        let mut plot = super::time_plot(id, y, self.height, self.group)
            .y_axis_min_width(36.0)
            .auto_bounds([true, true]);
        if self.legends {
            plot = plot.legend(super::legend());
        }
        let points: Vec<&[[f64; 2]]> = lines.iter().map(|l| l.points.as_slice()).collect();
        if let Some((lo, hi)) = y_range(&points, span) {
            // The legend sits in the plot's top rows: the data stays below it.
            let entries = if self.legends {
                lines.len() + hlines.len()
            } else {
                0
            };
            plot = plot
                .include_y(lo)
                .include_y(legend_headroom(lo, hi, entries, self.height));
        }
        plot.show(ui, |pu| {
            for l in lines {
                let mut line = Line::new(l.name, PlotPoints::from(l.points));
                if let Some(c) = l.color {
                    line = line.color(c);
                }
                if let Some(w) = l.width {
                    line = line.width(w);
                }
                pu.line(line);
            }
            for h in hlines {
                pu.hline(h);
            }
        });
    }
}

/// The joint angles θ_k, each reference against its measurement [deg].
fn joints_plot_ui(ui: &mut Ui, f: &PlotFrame, data: &[Sample], n: usize) {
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

/// Each arm's end-effector error [mm], left out while the end effector is not tracked.
fn ee_plot_ui(ui: &mut Ui, f: &PlotFrame, data: &[Sample], arms: usize) {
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
fn rotors_plot_ui(ui: &mut Ui, f: &PlotFrame, data: &[Sample], vehicle: &Vehicle) {
    let red = Color32::from_rgb(230, 60, 60);
    let amber = Color32::from_rgb(230, 150, 30);
    let r = vehicle.rotors.count();
    let mut rotors: Vec<Series> = (0..r)
        .map(|k| series(&format!("f_{} [N]", k + 1), data, move |s| s.thrust[k]))
        .collect();
    // Saturation drawn on the thrust axis: a thick mark at the limit a rotor is at, while
    // it lasts and the controller flies (on the ground the rotors idle by design).
    let max = vehicle.rotors.thrust_max;
    let min = vehicle.rotors.thrust_min;
    rotors.push(
        series("saturated (at the limit)", data, move |s| {
            saturation_mark(s, r, min, max)
        })
        .color(red)
        .width(4.0),
    );
    f.plot(
        ui,
        "live-rotors",
        "rotor thrust f [N]",
        THRUST_SPAN,
        rotors,
        vec![
            HLine::new(format!("max {max:.2} N"), max).color(red),
            HLine::new(format!("{:.0} % of max", HEADROOM * 100.0), HEADROOM * max)
                .color(amber)
                .style(egui_plot::LineStyle::dashed_loose()),
            HLine::new(
                format!("min {:.2} N", vehicle.rotors.thrust_min),
                vehicle.rotors.thrust_min,
            )
            .color(red),
        ],
    );
}

/// The torques: the base's nominal and commanded pitch torque, each joint's nominal τ_k.
fn torques_plot_ui(ui: &mut Ui, f: &PlotFrame, data: &[Sample], n: usize) {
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
/// its `r` rotors is at while the controller flies; NaN (no mark) otherwise.
fn saturation_mark(s: &Sample, r: usize, min: f64, max: f64) -> f64 {
    let tol = 1e-6 * max.abs().max(1.0);
    let thrust = &s.thrust[..r.min(s.thrust.len())];
    if !s.phase.airborne_control() {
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

    /// Tick labels at a 0.05 step read 0.05 apart, and zero never reads "-0".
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
    }

    /// The legend's rows get their share of the plot: 5 rows on 200 points take 0.385 of it.
    #[test]
    fn the_legend_headroom_keeps_the_data_below_the_legend() {
        let hi = legend_headroom(0.0, 1.0, 5, 200.0);
        let f = (5.0 * LEGEND_ROW + LEGEND_MARGIN) / 200.0;
        assert!((1.0 / hi - (1.0 - f)).abs() < 1e-12, "{hi}");
        assert_eq!(legend_headroom(0.0, 1.0, 0, 200.0), 1.0);
        // Never more than 60 % of the plot.
        assert!((legend_headroom(0.0, 1.0, 100, 100.0) - 2.5).abs() < 1e-12);
    }

    /// Issue 30: after touchdown the rotors idle at 3.65 N and no mark is drawn at the limit;
    /// in flight the mark sits at the limit the rotor is at.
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
    }

    /// A tenth of a degree of quantisation shows on a 2° axis; a large swing keeps its range.
    #[test]
    fn autoscale_keeps_a_minimum_span() {
        let flat = [[0.0, 10.0], [1.0, 10.1]];
        let (lo, hi) = y_range(&[&flat], ANGLE_SPAN).unwrap();
        assert!((hi - lo - 2.0).abs() < 1e-12 && (0.5 * (lo + hi) - 10.05).abs() < 1e-12);
        let wide = [[0.0, -30.0], [1.0, 30.0]];
        assert_eq!(y_range(&[&flat, &wide], ANGLE_SPAN), Some((-30.0, 30.0)));
        assert_eq!(y_range(&[&[]], ANGLE_SPAN), None);
    }
}
