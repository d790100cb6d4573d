//! What every plot of the window shares beyond `time_plot`: the line colours, the legend drawn
//! below the plot (never on its data), lines split at their gaps, and a y range with a minimum
//! span.

use egui::{Color32, Ui};
use egui_plot::{Line, PlotPoint, PlotPoints, PlotUi};
use std::collections::BTreeSet;

/// The colour of a plot's `i`-th line: egui_plot's own sequence (golden-ratio hues), so that
/// lines look as they always did, but known before the plot is drawn (its legend is drawn
/// outside it).
pub fn color(i: usize) -> Color32 {
    let golden_ratio = std::f32::consts::GOLDEN_RATIO - 1.0;
    let h = (i as f32 * golden_ratio).fract();
    egui::ecolor::Hsva::new(h, 0.85, 0.5, 1.0).into()
}

/// A legend entry: a line's name and colour, and whether it is dashed (a limit).
pub struct Entry<'a> {
    pub name: &'a str,
    pub color: Color32,
    pub dashed: bool,
}

/// The legend of a plot, as a wrapped row of small labels under it: it never covers the data.
/// With `hidden`, clicking a name hides its line (its name goes into the set) or shows it
/// again. Names that repeat (a line drawn in several pieces) get one entry.
pub fn legend_row_ui<'a>(
    ui: &mut Ui,
    entries: impl IntoIterator<Item = Entry<'a>>,
    mut hidden: Option<&mut BTreeSet<String>>,
) {
    ui.horizontal_wrapped(|ui| {
        ui.spacing_mut().item_spacing.x = 10.0;
        let mut seen: Vec<&str> = Vec::new();
        for e in entries {
            if e.name.is_empty() || seen.contains(&e.name) {
                continue;
            }
            seen.push(e.name);
            let off = hidden.as_ref().is_some_and(|h| h.contains(e.name));
            let r = entry_ui(ui, &e, off, hidden.is_some());
            if let Some(hidden) = hidden.as_deref_mut().filter(|_| r.clicked()) {
                if off {
                    hidden.remove(e.name);
                } else {
                    hidden.insert(e.name.to_string());
                }
            }
        }
    });
}

/// One legend entry, one widget (so that the row wraps between entries): a short stroke in
/// the line's colour (dashed for a dashed line), then its name; greyed when the line is
/// hidden. Clickable when `toggles`.
fn entry_ui(ui: &mut Ui, e: &Entry, off: bool, toggles: bool) -> egui::Response {
    let (swatch, text) = if off {
        (
            ui.visuals().weak_text_color(),
            ui.visuals().weak_text_color(),
        )
    } else {
        (e.color, ui.visuals().text_color())
    };
    let font = egui::TextStyle::Small.resolve(ui.style());
    let galley = ui.painter().layout_no_wrap(e.name.to_string(), font, text);
    let stroke_w = 18.0;
    let gap = 3.0;
    let size = egui::vec2(stroke_w + gap + galley.size().x, galley.size().y.max(10.0));
    let sense = if toggles {
        egui::Sense::click()
    } else {
        egui::Sense::hover()
    };
    let (rect, r) = ui.allocate_exact_size(size, sense);
    let y = rect.center().y;
    let ends = [
        egui::pos2(rect.left(), y),
        egui::pos2(rect.left() + stroke_w, y),
    ];
    let stroke = egui::Stroke::new(2.5, swatch);
    if e.dashed {
        ui.painter()
            .extend(egui::Shape::dashed_line(&ends, stroke, 4.0, 3.0));
    } else {
        ui.painter().line_segment(ends, stroke);
    }
    let text_pos = egui::pos2(
        rect.left() + stroke_w + gap,
        rect.center().y - 0.5 * galley.size().y,
    );
    ui.painter().galley(text_pos, galley, text);
    let name = e.name.to_string();
    r.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Label, true, &name));
    if !toggles {
        return r;
    }
    r.on_hover_text(if off {
        "Hidden: click to show"
    } else {
        "Click to hide this line"
    })
}

/// Draws `points` as one line per finite run: a gap (NaN, the end effector not tracked, a
/// rotor not at its limit) stays a gap instead of being bridged by a straight segment. The
/// pieces borrow `points`; nothing is copied.
pub fn gapped_line<'a>(
    pu: &mut PlotUi<'a>,
    name: &str,
    points: &'a [PlotPoint],
    style: impl Fn(Line<'a>) -> Line<'a>,
) {
    for run in points.split(|p| !(p.x.is_finite() && p.y.is_finite())) {
        if !run.is_empty() {
            pu.line(style(Line::new(name, PlotPoints::Borrowed(run))));
        }
    }
}

/// The y range a plot shows at least, around its data's middle: autoscale never blows a tenth
/// of a degree of encoder quantisation up to full scale.
#[derive(Debug, Clone, Copy)]
pub struct MinSpan(pub f64);

/// The y interval that holds every finite value of `ys` and spans at least `min` about their
/// middle; `None` without one.
pub fn y_range(ys: impl IntoIterator<Item = f64>, min: MinSpan) -> Option<(f64, f64)> {
    let (lo, hi) = ys
        .into_iter()
        .filter(|y| y.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), y| {
            (lo.min(y), hi.max(y))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let half = 0.5 * (hi - lo).max(min.0);
    Some((mid - half, mid + half))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tenth of a degree of quantisation shows on a 2° axis; a large swing keeps its range.
    #[test]
    fn autoscale_keeps_a_minimum_span() {
        let span = MinSpan(2.0);
        let (lo, hi) = y_range([10.0, 10.1], span).unwrap();
        assert!((hi - lo - 2.0).abs() < 1e-12 && (0.5 * (lo + hi) - 10.05).abs() < 1e-12);
        assert_eq!(
            y_range([10.0, 10.1, -30.0, 30.0, f64::NAN], span),
            Some((-30.0, 30.0))
        );
        assert_eq!(y_range([f64::NAN], span), None);
    }

    /// The colours are egui_plot's: the first is its first automatic colour.
    #[test]
    fn colours_follow_the_golden_ratio_and_differ() {
        assert_ne!(color(0), color(1));
        assert_ne!(color(1), color(2));
        assert_eq!(
            color(0),
            egui::ecolor::Hsva::new(0.0, 0.85, 0.5, 1.0).into()
        );
    }
}
