//! Signals and the plots composed of them, shared by the live plots and the inspector: each
//! recorded signal with its unit, views of stacked plots (one unit per plot, their time axes
//! linked), the time cursors and what they read, the flight's phases as bands and its events
//! as marks.

use super::plots::{self, gapped_line, Entry};
use egui::{Color32, Ui};
use egui_plot::{PlotPoint, Span, Text, VLine};
use pam_station::telemetry::columns;
use std::collections::BTreeSet;

/// A record column as the window shows it: angles in degrees, tracking errors in millimetres,
/// everything else in the record's own SI unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    pub column: String,
    /// The unit on screen.
    pub unit: &'static str,
    /// Screen value = record value × `scale`.
    pub scale: f64,
}

impl Signal {
    pub fn of(column: &str) -> Self {
        let (unit, scale) = match columns::unit(column) {
            "rad" => ("deg", 180.0 / std::f64::consts::PI),
            "m" if column.starts_with("ee_error") || column == "com_error" => ("mm", 1e3),
            u => (u, 1.0),
        };
        Self {
            column: column.to_string(),
            unit,
            scale,
        }
    }

    /// Its name with its unit on screen: `theta0 [deg]`.
    pub fn label(&self) -> String {
        format!("{} [{}]", self.column, self.unit)
    }
}

/// The columns that are signals: every numeric column but the tick and the time.
pub fn is_signal(column: &str) -> bool {
    !matches!(column, "tick" | "t") && !columns::unit(column).is_empty()
}

/// One plot of a view: the signals of one unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub unit: &'static str,
    pub columns: Vec<String>,
}

/// A view: plots stacked under each other, one unit each, their time axes linked.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct View {
    pub name: String,
    pub axes: Vec<Axis>,
}

impl View {
    pub fn new(name: &str, columns: &[&str]) -> Self {
        let mut v = Self {
            name: name.to_string(),
            axes: Vec::new(),
        };
        for c in columns {
            v.add(c);
        }
        v
    }

    /// Puts `column` on the plot of its unit, or on a new plot stacked under the others when
    /// no plot has that unit: never two units on one axis.
    pub fn add(&mut self, column: &str) {
        if self.contains(column) {
            return;
        }
        let unit = Signal::of(column).unit;
        match self.axes.iter_mut().find(|a| a.unit == unit) {
            Some(a) => a.columns.push(column.to_string()),
            None => self.axes.push(Axis {
                unit,
                columns: vec![column.to_string()],
            }),
        }
    }

    /// Takes `column` off; a plot left empty goes.
    pub fn remove(&mut self, column: &str) {
        for a in &mut self.axes {
            a.columns.retain(|c| c != column);
        }
        self.axes.retain(|a| !a.columns.is_empty());
    }

    pub fn contains(&self, column: &str) -> bool {
        self.axes
            .iter()
            .any(|a| a.columns.iter().any(|c| c == column))
    }

    pub fn columns(&self) -> impl Iterator<Item = &str> {
        self.axes
            .iter()
            .flat_map(|a| a.columns.iter().map(String::as_str))
    }
}

/// Where a view's data comes from: the live telemetry (one run) or the open records (one run
/// each, shifted when aligned).
pub trait Source {
    fn runs(&self) -> usize;
    /// The run's name in legends (a record's file name and mode).
    fn run_name(&self, run: usize) -> String;
    /// The run's points of `column` on screen (times shifted, values scaled), at most a few
    /// thousand, into `out` (cleared first); a NaN value is a gap. False if it has no such
    /// column.
    fn points(&self, run: usize, signal: &Signal, out: &mut Vec<PlotPoint>) -> bool;
    /// The value of `column` on screen at time `t` (on the plots' time axis): linear between
    /// the two samples around it, `None` outside the run or where it has no value.
    fn value_at(&self, run: usize, signal: &Signal, t: f64) -> Option<f64>;
    /// The time every plot of a view spans [s].
    fn time_range(&self) -> Option<(f64, f64)>;
}

/// Linear interpolation of `v` over the sorted times `ts` at `t`; `None` outside them or next
/// to a NaN. Exact at a sample.
pub fn interpolate(ts: &[f64], v: &[f64], t: f64) -> Option<f64> {
    interpolate_with(ts.len().min(v.len()), |k| ts[k], |k| v[k], t)
}

/// [`interpolate`] over `n` samples given by index: their sorted times `t_of` and values
/// `v_of`.
pub fn interpolate_with(
    n: usize,
    t_of: impl Fn(usize) -> f64,
    v_of: impl Fn(usize) -> f64,
    t: f64,
) -> Option<f64> {
    if n == 0 || !(t_of(0)..=t_of(n - 1)).contains(&t) {
        return None;
    }
    // The first sample at or after t.
    let (mut lo, mut hi) = (0, n - 1);
    while lo < hi {
        let mid = (lo + hi) / 2;
        if t_of(mid) < t {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    let k = lo;
    if t_of(k) == t || k == 0 {
        return Some(v_of(k)).filter(|x| x.is_finite());
    }
    let (t0, t1, v0, v1) = (t_of(k - 1), t_of(k), v_of(k - 1), v_of(k));
    let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
    Some(v0 + f * (v1 - v0)).filter(|x| x.is_finite())
}

/// A flight phase as a band across every plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub from: f64,
    pub to: f64,
    pub name: String,
}

/// An event as a vertical mark across every plot: a gain change, a mode switch, an operator
/// command, an alarm.
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    pub t: f64,
    pub name: String,
    pub color: Color32,
}

/// What a view draws over its data.
#[derive(Default)]
pub struct Overlays<'a> {
    pub bands: &'a [Band],
    pub marks: &'a [Mark],
    /// The time cursors A and B [s], on the plots' time axis.
    pub cursors: [Option<f64>; 2],
}

/// A view's state between frames: the lines hidden from its legends, the point buffers it
/// refills every frame, and each plot's bounds and place as last drawn.
#[derive(Default)]
pub struct ViewState {
    pub hidden: BTreeSet<String>,
    pool: Vec<Vec<PlotPoint>>,
    pub drawn: Vec<(String, egui_plot::PlotBounds, egui::Rect)>,
}

/// A click on a view's plot: where in time, and whether it places cursor B (Shift + click or a
/// secondary click) rather than A.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Click {
    pub t: f64,
    pub second: bool,
}

/// The colours of the cursors A and B.
pub const CURSOR_COLORS: [Color32; 2] = [
    Color32::from_rgb(250, 210, 60),
    Color32::from_rgb(80, 210, 230),
];

/// A phase's band colour: faint, told apart by hue.
fn band_color(i: usize) -> Color32 {
    let c = plots::color(i + 3);
    Color32::from_rgba_unmultiplied(c.r(), c.g(), c.b(), 28)
}

/// Draws `view` as its plots stacked, each `height` tall, over the source's time range, with
/// the overlays and a legend under each plot. Returns the click that places a cursor, if any.
pub fn view_ui(
    ui: &mut Ui,
    id: &str,
    view: &View,
    source: &dyn Source,
    overlays: &Overlays,
    state: &mut ViewState,
    height: f32,
) -> Option<Click> {
    let group = ui.scope_id().with(id).with("time");
    let x = source.time_range();
    let runs = source.runs();
    let names: Vec<String> = (0..runs).map(|r| source.run_name(r)).collect();
    let mut click = None;
    state.drawn.clear();
    for (a, axis) in view.axes.iter().enumerate() {
        // Refill one buffer per line; the pool keeps their capacity from frame to frame.
        let signals: Vec<Signal> = axis.columns.iter().map(|c| Signal::of(c)).collect();
        let lines = signals.len() * runs;
        if state.pool.len() < lines {
            state.pool.resize_with(lines, Vec::new);
        }
        let mut legend: Vec<(String, Color32)> = Vec::with_capacity(lines);
        for (i, s) in signals.iter().enumerate() {
            for (r, run) in names.iter().enumerate() {
                let k = i * runs + r;
                source.points(r, s, &mut state.pool[k]);
                let name = if runs > 1 {
                    format!("{} · {run}", s.label())
                } else {
                    s.label()
                };
                legend.push((name, plots::color(k)));
            }
        }
        let y = axis_label(axis);
        let plot_id = format!("{id}-{a}-{}", axis.unit);
        let mut plot = super::time_plot(&plot_id, &y, height, group).y_axis_min_width(40.0);
        if let Some((t0, t1)) = x {
            plot = plot.include_x(t0).include_x(t1);
        }
        let hidden = &state.hidden;
        let pool = &state.pool[..lines];
        let legend_ref = &legend;
        // The marks' names go at the top of the data, never above it: a name placed at the
        // plot's top would widen the bounds it is placed by, frame after frame.
        let top = pool
            .iter()
            .flatten()
            .map(|p| p.y)
            .filter(|y| y.is_finite())
            .fold(f64::NEG_INFINITY, f64::max);
        let r = plot.show(ui, |pu| {
            overlays_ui(pu, overlays, top);
            for ((name, color), points) in legend_ref.iter().zip(pool) {
                if !hidden.contains(name) {
                    gapped_line(pu, name, points, |l| l.color(*color));
                }
            }
        });
        state
            .drawn
            .push((plot_id, *r.transform.bounds(), r.response.rect));
        if let Some(p) = r.response.interact_pointer_pos() {
            let second = r.response.secondary_clicked()
                || (r.response.clicked() && ui.input(|i| i.modifiers.shift));
            if r.response.clicked() || r.response.secondary_clicked() {
                click = Some(Click {
                    t: r.transform.value_from_position(p).x,
                    second,
                });
            }
        }
        let entries = legend.iter().map(|(name, color)| Entry {
            name,
            color: *color,
            dashed: false,
        });
        plots::legend_row_ui(ui, entries, Some(&mut state.hidden));
    }
    click
}

/// An axis's label: its signals' names (the first three) and its unit.
fn axis_label(axis: &Axis) -> String {
    let mut names: Vec<&str> = axis.columns.iter().take(3).map(String::as_str).collect();
    if axis.columns.len() > 3 {
        names.push("…");
    }
    format!("{} [{}]", names.join(", "), axis.unit)
}

/// The bands, the event marks with their names at `top` (when finite), and the cursors.
fn overlays_ui(pu: &mut egui_plot::PlotUi, o: &Overlays, top: f64) {
    let mut phases: Vec<&str> = Vec::new();
    for b in o.bands {
        let i = match phases.iter().position(|p| *p == b.name) {
            Some(i) => i,
            None => {
                phases.push(&b.name);
                phases.len() - 1
            }
        };
        pu.span(
            Span::new(b.name.as_str(), b.from..=b.to)
                .fill(band_color(i))
                .border_width(0.0),
        );
    }
    for m in o.marks {
        pu.vline(VLine::new(m.name.as_str(), m.t).color(m.color).width(1.0));
        if !top.is_finite() {
            continue;
        }
        pu.text(
            Text::new(
                m.name.as_str(),
                PlotPoint::new(m.t, top),
                egui::RichText::new(m.name.as_str()).small().color(m.color),
            )
            .anchor(egui::Align2::LEFT_TOP),
        );
    }
    for (c, name, color) in o
        .cursors
        .iter()
        .zip(["cursor A", "cursor B"])
        .zip(CURSOR_COLORS)
        .filter_map(|((c, n), col)| c.map(|c| (c, n, col)))
    {
        pu.vline(VLine::new(name, c).color(color).width(1.5));
    }
}

/// A value with four significant digits (at most six decimals), never "-0".
pub fn value_text(v: f64) -> String {
    if !v.is_finite() {
        return "—".into();
    }
    let decimals = if v == 0.0 {
        3
    } else {
        (3 - v.abs().log10().floor() as i32).clamp(0, 6) as usize
    };
    let s = format!("{v:.decimals$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

/// What the cursors read: Δt between them, then every plotted signal of every run at each
/// cursor and the change from A to B, in the signal's unit on screen.
pub fn readout_ui(ui: &mut Ui, view: &View, source: &dyn Source, cursors: [Option<f64>; 2]) {
    let [a, b] = cursors;
    ui.horizontal_wrapped(|ui| {
        if let Some(a) = a {
            ui.colored_label(CURSOR_COLORS[0], format!("A: t = {} s", value_text(a)));
        }
        if let Some(b) = b {
            ui.colored_label(CURSOR_COLORS[1], format!("B: t = {} s", value_text(b)));
        }
        if let (Some(a), Some(b)) = (a, b) {
            ui.strong(format!("Δt = {} s", value_text(b - a)));
        }
    });
    if a.is_none() && b.is_none() {
        return;
    }
    let runs = source.runs();
    egui::Grid::new(ui.scope_id().with("readout"))
        .striped(true)
        .show(ui, |ui| {
            for h in ["signal", "run", "at A", "at B", "Δ (B − A)"] {
                ui.strong(h);
            }
            ui.end_row();
            for column in view.columns() {
                let s = Signal::of(column);
                for r in 0..runs {
                    let at = |t: Option<f64>| t.and_then(|t| source.value_at(r, &s, t));
                    let (va, vb) = (at(a), at(b));
                    let with_unit = |v: Option<f64>| {
                        v.map_or("—".to_string(), |v| {
                            format!("{} {}", value_text(v), s.unit)
                        })
                    };
                    ui.label(s.label());
                    ui.label(source.run_name(r));
                    ui.label(with_unit(va));
                    ui.label(with_unit(vb));
                    ui.label(with_unit(va.zip(vb).map(|(a, b)| b - a)));
                    ui.end_row();
                }
            }
        });
}

/// Several views (tabs), the one shown, their states, and the browser's filter.
pub struct Composer {
    pub views: Vec<View>,
    pub current: usize,
    pub states: Vec<ViewState>,
    /// Only signals whose name contains this are listed.
    pub filter: String,
}

impl Composer {
    pub fn new(views: Vec<View>) -> Self {
        let states = views.iter().map(|_| ViewState::default()).collect();
        Self {
            views,
            current: 0,
            states,
            filter: String::new(),
        }
    }

    /// The view shown (a new empty one if there is none), and its state.
    pub fn view_mut(&mut self) -> (&mut View, &mut ViewState) {
        if self.views.is_empty() {
            self.add_view();
        }
        self.current = self.current.min(self.views.len() - 1);
        self.states
            .resize_with(self.views.len(), ViewState::default);
        (
            &mut self.views[self.current],
            &mut self.states[self.current],
        )
    }

    pub fn view(&self) -> Option<&View> {
        self.views.get(self.current)
    }

    /// A new empty view, shown.
    pub fn add_view(&mut self) {
        let n = (1..)
            .map(|k| format!("Plot {k}"))
            .find(|n| !self.views.iter().any(|v| &v.name == n))
            .unwrap_or_default();
        self.views.push(View::new(&n, &[]));
        self.states.push(ViewState::default());
        self.current = self.views.len() - 1;
    }

    /// Closes the view shown.
    pub fn close_view(&mut self) {
        if self.current < self.views.len() {
            self.views.remove(self.current);
            self.states.remove(self.current);
        }
        self.current = self.current.saturating_sub(1);
    }
}

/// The tabs of the composer's views, `New plot` and `Close plot`. `standard`, when given, is
/// a first tab of fixed plots before the composed ones (the live plots'), true while it is
/// the one shown.
pub fn tabs_ui(ui: &mut Ui, c: &mut Composer, mut standard: Option<&mut bool>) {
    ui.horizontal_wrapped(|ui| {
        if let Some(on) = standard.as_deref_mut() {
            if ui.selectable_label(*on, "Standard").clicked() {
                *on = true;
            }
        }
        let on_standard = standard.as_deref().copied().unwrap_or(false);
        let mut chosen = None;
        for (i, v) in c.views.iter().enumerate() {
            if ui
                .selectable_label(!on_standard && i == c.current, &v.name)
                .clicked()
            {
                chosen = Some(i);
            }
        }
        if let Some(i) = chosen {
            c.current = i;
            if let Some(on) = standard.as_deref_mut() {
                *on = false;
            }
        }
        if ui
            .button("New plot")
            .on_hover_text("A new tab of plots: add signals to it from the browser")
            .clicked()
        {
            c.add_view();
            if let Some(on) = standard {
                *on = false;
            }
        }
        if !on_standard
            && !c.views.is_empty()
            && ui
                .button("Close plot")
                .on_hover_text("Close this tab")
                .clicked()
        {
            c.close_view();
        }
    });
}

/// A sub-group of the browser (a link, an arm; `None`: the group's own signals) and its
/// columns.
type SubGroup<'a> = (Option<String>, Vec<&'a str>);

/// The browser's groups, in the order it lists them (`columns::group`'s names).
const GROUPS: [&str; 9] = [
    "base",
    "base inputs",
    "arms and links",
    "end effectors",
    "rotors",
    "tracking errors",
    "estimator",
    "links",
    "loop",
];

/// The signal browser: every signal of `columns`, with its unit, as a tree by group (base,
/// arms and links, end effectors, rotors, tracking errors, estimator, links, loop), each
/// ticked when on the view shown. Ticking one puts it on the plot of its unit, or on a new
/// plot stacked under the others.
pub fn browser_ui(ui: &mut Ui, columns: &[String], c: &mut Composer) {
    ui.strong("Signals");
    ui.add(
        egui::TextEdit::singleline(&mut c.filter)
            .hint_text("filter: theta, f_, ee…")
            .desired_width(f32::INFINITY),
    )
    .accessible_name("Filter signals");
    let filter = c.filter.trim().to_lowercase();
    let (view, _) = c.view_mut();
    // Each group with its sub-groups, each in the order of the record's columns.
    let mut groups: Vec<(&str, Vec<SubGroup>)> = Vec::new();
    for col in columns.iter().map(String::as_str).filter(|c| is_signal(c)) {
        if !filter.is_empty() && !col.to_lowercase().contains(&filter) {
            continue;
        }
        let (g, sub) = columns::group(col);
        let gi = match groups.iter().position(|(n, _)| *n == g) {
            Some(i) => i,
            None => {
                groups.push((g, Vec::new()));
                groups.len() - 1
            }
        };
        let subs = &mut groups[gi].1;
        match subs.iter_mut().find(|(s, _)| *s == sub) {
            Some((_, cols)) => cols.push(col),
            None => subs.push((sub, vec![col])),
        }
    }
    // Groups in a fixed order, the base first, the loop's own counters last.
    let rank = |g: &str| GROUPS.iter().position(|x| *x == g).unwrap_or(GROUPS.len());
    groups.sort_by_key(|(g, _)| rank(g));
    for (g, subs) in groups {
        let n: usize = subs.iter().map(|(_, c)| c.len()).sum();
        egui::CollapsingHeader::new(format!("{g} ({n})"))
            .id_salt(("signals", g))
            .default_open(g == "base" || !filter.is_empty())
            .show(ui, |ui| {
                for (sub, cols) in subs {
                    match sub {
                        Some(sub) => {
                            egui::CollapsingHeader::new(sub.as_str())
                                .id_salt(("signals", g, sub.as_str()))
                                .default_open(!filter.is_empty())
                                .show(ui, |ui| signal_rows_ui(ui, &cols, view));
                        }
                        None => signal_rows_ui(ui, &cols, view),
                    }
                }
            });
    }
}

/// One checkbox per signal, its unit in its label, ticked when on `view`.
fn signal_rows_ui(ui: &mut Ui, cols: &[&str], view: &mut View) {
    for col in cols {
        let mut on = view.contains(col);
        if ui.checkbox(&mut on, Signal::of(col).label()).changed() {
            if on {
                view.add(col);
            } else {
                view.remove(col);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A second unit gets its own plot; a signal of a unit already shown joins that plot.
    #[test]
    fn a_second_unit_stacks_a_plot_and_never_shares_an_axis() {
        let mut v = View::new("t", &["x0", "z0"]);
        assert_eq!(v.axes.len(), 1);
        v.add("theta0");
        assert_eq!(v.axes.len(), 2);
        assert_eq!(v.axes[1].unit, "deg");
        v.add("theta_1_1");
        assert_eq!(v.axes.len(), 2);
        assert_eq!(v.axes[1].columns, ["theta0", "theta_1_1"]);
        v.add("x0");
        assert_eq!(v.columns().count(), 4, "a signal is on a view once");
        v.remove("theta0");
        v.remove("theta_1_1");
        assert_eq!(v.axes.len(), 1, "an emptied plot goes");
        assert_eq!(Signal::of("ee_error_1").label(), "ee_error_1 [mm]");
    }

    /// Exact at a sample, linear between, nothing outside or next to a gap.
    #[test]
    fn interpolation_reads_the_samples_around_the_cursor() {
        let t = [0.0, 0.5, 1.0, 1.5];
        let v = [1.0, 2.0, 4.0, f64::NAN];
        assert_eq!(interpolate(&t, &v, 0.5), Some(2.0));
        assert_eq!(interpolate(&t, &v, 0.75), Some(3.0));
        assert_eq!(interpolate(&t, &v, 0.0), Some(1.0));
        assert_eq!(interpolate(&t, &v, -0.1), None);
        assert_eq!(interpolate(&t, &v, 1.2), None);
        assert_eq!(interpolate(&[], &[], 0.0), None);
    }

    #[test]
    fn values_keep_four_significant_digits() {
        assert_eq!(value_text(0.5), "0.5000");
        assert_eq!(value_text(12.345678), "12.35");
        assert_eq!(value_text(-0.00001), "-0.000010");
        assert_eq!(value_text(-0.0), "0.000");
        assert_eq!(value_text(f64::NAN), "—");
    }
}
