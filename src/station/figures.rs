//! Figures from flight records and sweeps (`pam-station plot`, `sweep`; the GUI's inspector can
//! call the same functions): the paper's Fig. 5–7 style end-effector trajectory, reference
//! against flown in the x–z plane; the time series of the pitch, the joint angles and the
//! end-effector error; the three feed-forward modes side by side; a sweep's error and failure
//! rate against each varied parameter.
//!
//! Drawn with `plotters` into SVG or PNG in memory (no file is touched here). The text is set
//! in DejaVu Sans, built in (`assets/fonts/`, with its licence), so no system font library is
//! needed.

use super::sweep::Summary;
use crate::telemetry::Record;
use plotters::coord::Shift;
use plotters::prelude::*;

/// The built-in font (DejaVu Sans, Bitstream Vera licence: `assets/fonts/LICENSE-DejaVu.txt`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Which figure `plot` draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The end-effector trajectory in the x–z plane: reference against flown (Fig. 5–7).
    Ee,
    /// The time series: pitch, joint angles, end-effector error.
    Series,
    /// One end-effector panel per record, side by side (the three modes).
    Modes,
}

/// The image format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Svg,
    Png,
}

impl Format {
    /// The format a file's name asks for: `.svg` or `.png`, in any case; `None` otherwise.
    pub fn of_path(path: &std::path::Path) -> Option<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("svg") => Some(Self::Svg),
            Some("png") => Some(Self::Png),
            _ => None,
        }
    }
}

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// A record lacks a series the figure needs: the record's label and the series.
    #[error("{record}: no `{series}` series (needed for this figure)")]
    MissingSeries { record: String, series: String },
    /// The record has no rows to draw.
    #[error("{0}: no rows to draw")]
    Empty(String),
    #[error("drawing: {0}")]
    Draw(String),
}

fn draw_err<E: std::fmt::Debug>(e: E) -> FigureError {
    FigureError::Draw(format!("{e:?}"))
}

/// Every figure's legend: the same font, a see-through box, at `position`.
fn legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), FigureError>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .label_font((FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .position(position)
        .draw()
        .map_err(draw_err)
}

/// Registers the built-in font with plotters, once.
fn fonts() -> Result<(), FigureError> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok()
            && plotters::style::register_font(FAMILY, FontStyle::Bold, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(FigureError::Draw("the built-in font does not load".into()))
    }
}

/// A record to draw and how to name it (its file, in messages and legends).
pub struct Input<'a> {
    pub label: String,
    pub record: &'a Record,
}

/// One record's series, as the figures need them.
struct Series {
    label: String,
    /// Feed-forward mode, from the metadata.
    mode: String,
    t: Vec<f64>,
    tracked: Vec<bool>,
    ee_d: Vec<(f64, f64)>,
    /// Flown: ground truth when the record has it, otherwise the measured end effector.
    ee: Vec<(f64, f64)>,
    ee_is_truth: bool,
    pitch_d: Vec<f64>,
    pitch: Vec<f64>,
    joints: Vec<(String, Vec<f64>, Vec<f64>)>,
    ee_error: Vec<f64>,
}

fn column<'a>(input: &'a Input, name: &str) -> Result<&'a [f64], FigureError> {
    input
        .record
        .values(name)
        .ok_or_else(|| FigureError::MissingSeries {
            record: input.label.clone(),
            series: name.to_string(),
        })
}

/// Reads what `kind` needs from a record; a missing series is named.
fn series(input: &Input, kind: Kind) -> Result<Series, FigureError> {
    let r = input.record;
    if r.is_empty() {
        return Err(FigureError::Empty(input.label.clone()));
    }
    let t = column(input, "t")?.to_vec();
    let tracked: Vec<bool> = column(input, "tracked")?
        .iter()
        .map(|v| *v == 1.0)
        .collect();
    let mode = r.meta("feedforward").unwrap_or("?").to_string();
    let mut s = Series {
        label: input.label.clone(),
        mode,
        t,
        tracked,
        ee_d: Vec::new(),
        ee: Vec::new(),
        ee_is_truth: false,
        pitch_d: Vec::new(),
        pitch: Vec::new(),
        joints: Vec::new(),
        ee_error: Vec::new(),
    };
    let zip = |x: &[f64], z: &[f64]| x.iter().zip(z).map(|(a, b)| (*a, -*b)).collect::<Vec<_>>();
    if matches!(kind, Kind::Ee | Kind::Modes) {
        s.ee_d = zip(column(input, "ee_x_d_1")?, column(input, "ee_z_d_1")?);
        let truth = (r.values("true_ee_x_1"), r.values("true_ee_z_1"));
        match truth {
            (Some(x), Some(z)) if x.iter().chain(z).any(|v| v.is_finite()) => {
                s.ee = zip(x, z);
                s.ee_is_truth = true;
            }
            _ => s.ee = zip(column(input, "ee_x_1")?, column(input, "ee_z_1")?),
        }
    }
    if kind == Kind::Series {
        // The loop holds no reference before the rotors have spooled up, nor once the motors
        // are cut: its desired columns read 0 there, which is not a reference to draw.
        let referenced: Vec<bool> = (0..r.len())
            .map(|k| {
                !matches!(
                    r.text("phase", k),
                    Some("disarmed" | "spool-up" | "armed" | "cut" | "landed")
                )
            })
            .collect();
        let desired = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .zip(&referenced)
                .map(|(v, on)| if *on { v.to_degrees() } else { f64::NAN })
                .collect()
        };
        s.pitch_d = desired(column(input, "theta0_d")?);
        s.pitch = column(input, "theta0")?
            .iter()
            .map(|v| v.to_degrees())
            .collect();
        // The error is measured over the steady oscillation only (CONVENTIONS §3); the column
        // keeps its last value after it.
        s.ee_error = column(input, "ee_error_1")?
            .iter()
            .zip(&s.tracked)
            .map(|(v, on)| if *on { v * 1e3 } else { f64::NAN })
            .collect();
        let mut labels: Vec<String> = r
            .columns
            .iter()
            .filter_map(|c| c.strip_prefix("theta_d_").map(str::to_string))
            .collect();
        labels.dedup();
        if labels.is_empty() {
            return Err(FigureError::MissingSeries {
                record: input.label.clone(),
                series: "theta_d_1_1".into(),
            });
        }
        for l in labels {
            let d = column(input, &format!("theta_d_{l}"))?;
            let f = column(input, &format!("theta_{l}"))?;
            s.joints
                .push((l, desired(d), f.iter().map(|v| v.to_degrees()).collect()));
        }
    }
    Ok(s)
}

/// Colours for overlaid records: reference black, then these.
const COLOURS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// Limits of finite values with a margin; a flat range is widened.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-3);
    (lo - pad, hi + pad)
}

/// The most points a line is drawn with: a record's 500 Hz rows thinned evenly, so that an SVG
/// stays small enough to commit and embed (30 s of task: every 8th row).
const MAX_POINTS: usize = 2000;

/// Every `n / MAX_POINTS`-th point (rounded up), the last one kept.
fn thin(pts: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    let stride = pts.len().div_ceil(MAX_POINTS).max(1);
    if stride == 1 {
        return pts;
    }
    let last = pts.last().copied();
    let mut out: Vec<(f64, f64)> = pts.into_iter().step_by(stride).collect();
    if let (Some(l), Some(o)) = (last, out.last()) {
        if *o != l {
            out.push(l);
        }
    }
    out
}

/// Points of the steady oscillation only (the task's tracked rows), finite, thinned.
fn tracked_points(s: &Series, pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    thin(
        pts.iter()
            .zip(&s.tracked)
            .filter(|(p, k)| **k && p.0.is_finite() && p.1.is_finite())
            .map(|(p, _)| *p)
            .collect(),
    )
}

type Area<DB> = DrawingArea<DB, Shift>;

/// One x–z panel: the reference of the first record and each record's flown path.
fn ee_panel<DB: DrawingBackend>(
    area: &Area<DB>,
    title: &str,
    all: &[&Series],
    xr: (f64, f64),
    zr: (f64, f64),
) -> Result<(), FigureError> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xr.0..xr.1, zr.0..zr.1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("height −z [m]")
        .label_style((FAMILY, 15))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;
    if let Some(first) = all.first() {
        chart
            .draw_series(LineSeries::new(
                tracked_points(first, &first.ee_d),
                BLACK.stroke_width(2),
            ))
            .map_err(draw_err)?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], BLACK.stroke_width(2)));
    }
    for (k, s) in all.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let what = if s.ee_is_truth {
            "flown"
        } else {
            "flown (measured)"
        };
        // Each run's own mode, whatever the number of runs: a figure is read on its own.
        let label = format!("{what}: {}", s.mode);
        chart
            .draw_series(LineSeries::new(tracked_points(s, &s.ee), c.stroke_width(1)))
            .map_err(draw_err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

/// A time-series panel: for each record its (label, values) lines over t.
#[allow(clippy::type_complexity)]
fn time_panel<DB: DrawingBackend>(
    area: &Area<DB>,
    y_desc: &str,
    t_range: (f64, f64),
    lines: &[(String, &[f64], &[f64], ShapeStyle)],
) -> Result<(), FigureError> {
    let yr = span(lines.iter().flat_map(|(_, _, v, _)| v.iter().copied()));
    let mut chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(65)
        .build_cartesian_2d(t_range.0..t_range.1, yr.0..yr.1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;
    for (label, t, v, style) in lines {
        let style = *style;
        chart
            .draw_series(LineSeries::new(
                thin(
                    t.iter()
                        .zip(v.iter())
                        .filter(|(a, b)| a.is_finite() && b.is_finite())
                        .map(|(a, b)| (*a, *b))
                        .collect(),
                ),
                style,
            ))
            .map_err(draw_err)?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], style));
    }
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

fn draw_records<DB: DrawingBackend>(
    root: &Area<DB>,
    kind: Kind,
    all: &[Series],
) -> Result<(), FigureError> {
    root.fill(&WHITE).map_err(draw_err)?;
    match kind {
        Kind::Ee => {
            let refs: Vec<&Series> = all.iter().collect();
            let (xr, zr) = ee_ranges(&refs);
            let title = if all.len() == 1 {
                format!("end effector in the x–z plane ({})", all[0].mode)
            } else {
                "end effector in the x–z plane".to_string()
            };
            ee_panel(root, &title, &refs, xr, zr)?;
        }
        Kind::Modes => {
            let refs: Vec<&Series> = all.iter().collect();
            let (xr, zr) = ee_ranges(&refs);
            let panels = root.split_evenly((1, all.len()));
            for (p, s) in panels.iter().zip(all) {
                ee_panel(p, &s.mode, &[s], xr, zr)?;
            }
        }
        Kind::Series => {
            let t_range = span(all.iter().flat_map(|s| s.t.iter().copied()));
            let t_range = (t_range.0.max(0.0), t_range.1);
            let panels = root.split_evenly((3, 1));
            // Each run's own mode in every legend entry, one run or several.
            let name = |s: &Series, what: &str| format!("{what} ({})", s.mode);
            let mut pitch = Vec::new();
            let mut joints = Vec::new();
            let mut err = Vec::new();
            for (k, s) in all.iter().enumerate() {
                let c = COLOURS[k % COLOURS.len()];
                pitch.push((
                    name(s, "desired"),
                    &s.t[..],
                    &s.pitch_d[..],
                    BLACK.stroke_width(1),
                ));
                pitch.push((name(s, "flown"), &s.t[..], &s.pitch[..], c.stroke_width(1)));
                for (j, (l, d, f)) in s.joints.iter().enumerate() {
                    let jc = COLOURS[(k + j) % COLOURS.len()];
                    joints.push((
                        name(s, &format!("θ_{l} desired")),
                        &s.t[..],
                        &d[..],
                        jc.mix(0.45).stroke_width(1),
                    ));
                    joints.push((
                        name(s, &format!("θ_{l}")),
                        &s.t[..],
                        &f[..],
                        jc.stroke_width(1),
                    ));
                }
                err.push((
                    name(s, "EE error"),
                    &s.t[..],
                    &s.ee_error[..],
                    c.stroke_width(1),
                ));
            }
            time_panel(&panels[0], "pitch θ0 [deg]", t_range, &pitch)?;
            time_panel(&panels[1], "joint angle [deg]", t_range, &joints)?;
            time_panel(&panels[2], "EE error [mm]", t_range, &err)?;
        }
    }
    root.present().map_err(draw_err)
}

/// Common x–z ranges for the panels, over the steady oscillation, with equal scales.
fn ee_ranges(all: &[&Series]) -> ((f64, f64), (f64, f64)) {
    let pts: Vec<(f64, f64)> = all
        .iter()
        .flat_map(|s| {
            tracked_points(s, &s.ee_d)
                .into_iter()
                .chain(tracked_points(s, &s.ee))
        })
        .collect();
    let xr = span(pts.iter().map(|p| p.0));
    let zr = span(pts.iter().map(|p| p.1));
    // The same scale on both axes, as the paper's figures: widen the narrower one.
    let (wx, wz) = (xr.1 - xr.0, zr.1 - zr.0);
    let w = wx.max(wz);
    let mid = |r: (f64, f64)| 0.5 * (r.0 + r.1);
    (
        (mid(xr) - w / 2.0, mid(xr) + w / 2.0),
        (mid(zr) - w / 2.0, mid(zr) + w / 2.0),
    )
}

/// The size of a figure of `kind` for `n` records [px].
fn size(kind: Kind, n: usize) -> (u32, u32) {
    match kind {
        Kind::Ee => (720, 640),
        Kind::Series => (900, 820),
        Kind::Modes => (420 * n.max(1) as u32, 460),
    }
}

/// Draws `kind` from `records` as an SVG or PNG file's bytes. A record without a needed
/// series is named.
pub fn record_figure(
    kind: Kind,
    records: &[Input],
    format: Format,
) -> Result<Vec<u8>, FigureError> {
    fonts()?;
    let mut all: Vec<Series> = records
        .iter()
        .map(|r| series(r, kind))
        .collect::<Result<_, _>>()?;
    if kind == Kind::Modes {
        let order = |m: &str| {
            ["minimal", "static", "dynamic"]
                .iter()
                .position(|x| *x == m)
        };
        all.sort_by_key(|s| order(&s.mode).unwrap_or(3));
    }
    for s in &all {
        if matches!(kind, Kind::Ee | Kind::Modes) && !s.tracked.iter().any(|k| *k) {
            return Err(FigureError::MissingSeries {
                record: s.label.clone(),
                series: "tracked (the flight never reached the task's steady oscillation)".into(),
            });
        }
    }
    let dims = size(kind, all.len());
    match format {
        Format::Svg => {
            let mut s = String::new();
            {
                let root = SVGBackend::with_string(&mut s, dims).into_drawing_area();
                draw_records(&root, kind, &all)?;
            }
            Ok(s.into_bytes())
        }
        Format::Png => {
            let mut rgb = vec![0u8; (dims.0 * dims.1 * 3) as usize];
            {
                let root = BitMapBackend::with_buffer(&mut rgb, dims).into_drawing_area();
                draw_records(&root, kind, &all)?;
            }
            png(dims, rgb)
        }
    }
}

/// Encodes an RGB buffer as PNG.
fn png(dims: (u32, u32), rgb: Vec<u8>) -> Result<Vec<u8>, FigureError> {
    let img = image::RgbImage::from_raw(dims.0, dims.1, rgb)
        .ok_or_else(|| FigureError::Draw("the image buffer has the wrong size".into()))?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(draw_err)?;
    Ok(out.into_inner())
}

/// A sweep's figure: the end-effector error (median, and the 90th percentile) and the failure
/// rate against each varied parameter's bins (one row of panels each, at most three), as SVG.
pub fn sweep_figure(summary: &Summary) -> Result<String, FigureError> {
    let bytes = sweep_figure_of(&[(String::new(), summary)], Format::Svg)?;
    String::from_utf8(bytes).map_err(draw_err)
}

/// Several sweeps of the same parameter overlaid (a study's gains side by side), each with its
/// label.
pub fn sweep_figure_of(
    sweeps: &[(String, &Summary)],
    format: Format,
) -> Result<Vec<u8>, FigureError> {
    fonts()?;
    let rows = sweeps
        .first()
        .map_or(1, |(_, s)| s.by_parameter.len().clamp(1, MAX_SWEEP_ROWS));
    let dims = (960, 400 * rows as u32);
    match format {
        Format::Svg => {
            let mut s = String::new();
            {
                let root = SVGBackend::with_string(&mut s, dims).into_drawing_area();
                draw_sweeps(&root, sweeps, rows)?;
            }
            Ok(s.into_bytes())
        }
        Format::Png => {
            let mut rgb = vec![0u8; (dims.0 * dims.1 * 3) as usize];
            {
                let root = BitMapBackend::with_buffer(&mut rgb, dims).into_drawing_area();
                draw_sweeps(&root, sweeps, rows)?;
            }
            png(dims, rgb)
        }
    }
}

/// A sweep figure draws one row of panels per varied parameter, at most this many.
const MAX_SWEEP_ROWS: usize = 3;

/// A varied parameter's axis: its words with the unit, and the factor from the sweep's SI
/// value (`docs/sweeps.md`'s table). Gains keep their field's name.
pub fn parameter_axis(name: &str) -> (String, f64) {
    let (words, factor) = match name {
        "sim.state_latency" => ("measured-state latency [ms]", 1e3),
        "sim.servo_lag" => ("servo time constant [ms]", 1e3),
        "sim.rotor_lag" => ("rotor time constant [ms]", 1e3),
        "sim.mass_mismatch" => ("mass and inertia mismatch, half-width [%]", 100.0),
        "sim.offset" => ("attachment offset along +z0 [mm]", 1e3),
        "sim.noise_scale" => ("measurement noise [× the model's σ]", 1.0),
        "trajectory.amplitude_scale" => ("amplitude [× the trajectory's]", 1.0),
        "trajectory.omega" => ("ω [rad/s]", 1.0),
        other => return (format!("{other} [the gains file's unit]"), 1.0),
    };
    (words.to_string(), factor)
}

fn draw_sweeps<DB: DrawingBackend>(
    root: &Area<DB>,
    sweeps: &[(String, &Summary)],
    rows: usize,
) -> Result<(), FigureError> {
    root.fill(&WHITE).map_err(draw_err)?;
    let panels = root.split_evenly((rows, 2));
    for row in 0..rows {
        sweep_row(&panels[2 * row], &panels[2 * row + 1], sweeps, row)?;
    }
    root.present().map_err(draw_err)
}

/// The error and the failure rate against the `k`-th varied parameter's bins.
fn sweep_row<DB: DrawingBackend>(
    left: &Area<DB>,
    right: &Area<DB>,
    sweeps: &[(String, &Summary)],
    k: usize,
) -> Result<(), FigureError> {
    let name = sweeps
        .first()
        .and_then(|(_, s)| s.by_parameter.get(k))
        .map_or("run".to_string(), |p| p.parameter.clone());
    let (x_desc, factor) = parameter_axis(&name);
    let centre = |b: &super::sweep::Bin| 0.5 * (b.lo + b.hi) * factor;
    let bins = |s: &Summary| {
        s.by_parameter
            .iter()
            .find(|p| p.parameter == name)
            .map(|p| p.bins.clone())
            .unwrap_or_default()
    };
    let xr = span(
        sweeps
            .iter()
            .flat_map(|(_, s)| bins(s).iter().map(centre).collect::<Vec<_>>()),
    );
    let yr = span(sweeps.iter().flat_map(|(_, s)| {
        bins(s)
            .iter()
            .flat_map(|b| [b.stats.ee_error_p50_m, b.stats.ee_error_p90_m])
            .flatten()
            .map(|v| v * 1e3)
            .collect::<Vec<_>>()
    }));
    // Room above the lines for the legend.
    let yr = (yr.0.min(0.0), yr.1 + 0.45 * (yr.1 - yr.0.min(0.0)));
    let mut chart = ChartBuilder::on(left)
        .caption("end-effector error", (FAMILY, 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc.clone())
        .y_desc("EE error [mm]")
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;
    for (j, (label, s)) in sweeps.iter().enumerate() {
        let c = COLOURS[j % COLOURS.len()];
        let b = bins(s);
        let pts = |f: &dyn Fn(&super::sweep::Stats) -> Option<f64>| {
            b.iter()
                .filter_map(|bin| f(&bin.stats).map(|v| (centre(bin), v * 1e3)))
                .collect::<Vec<_>>()
        };
        let name = |what: &str| {
            if label.is_empty() {
                what.to_string()
            } else {
                format!("{what}, {label}")
            }
        };
        let p50 = pts(&|st| st.ee_error_p50_m);
        chart
            .draw_series(LineSeries::new(p50.clone(), c.stroke_width(2)))
            .map_err(draw_err)?
            .label(name("median"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(2)));
        chart
            .draw_series(p50.iter().map(|p| Circle::new(*p, 3, c.filled())))
            .map_err(draw_err)?;
        let dashed = c.mix(0.6).stroke_width(1);
        chart
            .draw_series(LineSeries::new(pts(&|st| st.ee_error_p90_m), dashed))
            .map_err(draw_err)?
            .label(name("90th percentile"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], dashed));
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;

    let mut chart = ChartBuilder::on(right)
        .caption("failure rate (failsafe or refused)", (FAMILY, 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xr.0..xr.1, 0.0..100.0)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc("failure rate [%]")
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 15))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(draw_err)?;
    for (j, (label, s)) in sweeps.iter().enumerate() {
        let c = COLOURS[j % COLOURS.len()];
        let pts: Vec<(f64, f64)> = bins(s)
            .iter()
            .map(|b| (centre(b), b.stats.failure_rate * 100.0))
            .collect();
        let series = chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
            .map_err(draw_err)?;
        if !label.is_empty() {
            series.label(label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(2))
            });
        }
        chart
            .draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))
            .map_err(draw_err)?;
    }
    if sweeps.iter().any(|(l, _)| !l.is_empty()) {
        legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    }
    Ok(())
}
