//! PNG figures of a run, after Figs. 4–12 of Dupree et al. (2008), plus a latency
//! histogram. Drawn with plotters' bitmap backend and an embedded font (no system font).
//!
//! Long series are decimated to the minimum and maximum of each of [`BUCKETS`] time
//! buckets (about two per horizontal pixel), so the drawn envelope is exact and a
//! 200 000-sample run draws as fast as a short one. The whole-run series come from the
//! analysis's envelopes ([`super::stream::Envelope`], up to 2048 buckets, decimated again
//! here); the 2 s zooms from every sample of those 2 s.

use super::AnalysisError;
use super::latencies::Latencies;
use super::stream::{Analysis, ErSample, PlantSample};
use super::summary::Summary;
pub(crate) use super::text::GlyphText;
use crate::recording::run_data::RunData;
use msr_shared::config::LawKind;
use msr_shared::histogram::Histogram;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Font family name the figures use (registered from the embedded Ubuntu Light face).
pub(crate) const FONT: &str = "sans-serif";
pub use super::envelope::BUCKETS;
/// Size of a figure with one or two panels, px.
pub(crate) const SIZE_2: (u32, u32) = (1300, 800);
/// Size of a figure with three panels, px.
pub(crate) const SIZE_3: (u32, u32) = (1300, 1000);
/// Size of the four-panel latency figure, px.
const SIZE_4: (u32, u32) = (1300, 1100);

pub(crate) const BLUE: RGBColor = RGBColor(31, 119, 180);
pub(crate) const ORANGE: RGBColor = RGBColor(255, 127, 14);
pub(crate) const GREEN: RGBColor = RGBColor(44, 160, 44);
pub(crate) const RED: RGBColor = RGBColor(214, 39, 40);
pub(crate) const PURPLE: RGBColor = RGBColor(148, 103, 189);
pub(crate) const GREY: RGBColor = RGBColor(90, 90, 90);
const PALETTE: [RGBColor; 4] = [BLUE, ORANGE, GREEN, PURPLE];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Errors,
    ErrorsFirst2s,
    ErrorsLast2s,
    TorquesComputed,
    TorquesApplied,
    Xrd1Force,
    ThetaDk,
    ThetaR,
    Latency,
}

/// One figure: its file name inside `figures/` and a one-line caption.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FigureInfo {
    /// File name, e.g. `fig04_errors.png`.
    pub file: &'static str,
    /// What it shows (used in `report.md`).
    pub caption: &'static str,
    kind: Kind,
}

/// Every figure [`write_figures`] draws, in order.
pub const FIGURES: [FigureInfo; 9] = [
    FigureInfo {
        file: "fig04_errors.png",
        caption: "Fig. 4: tip errors er1, er2 and mass error em over the whole run (true states)",
        kind: Kind::Errors,
    },
    FigureInfo {
        file: "fig05_errors_first2s.png",
        caption: "Fig. 5: the same errors during the first 2 s",
        kind: Kind::ErrorsFirst2s,
    },
    FigureInfo {
        file: "fig04b_errors_last2s.png",
        caption: "The same errors over the last 2 s (the steady-state window of the summary)",
        kind: Kind::ErrorsLast2s,
    },
    FigureInfo {
        file: "fig06_torques_computed.png",
        caption: "Fig. 6: computed torques τ = Jᵀ(q)F, base and second-link motor",
        kind: Kind::TorquesComputed,
    },
    FigureInfo {
        file: "fig07_torques_applied_vs_computed.png",
        caption: "Fig. 7: applied (saturated) versus computed torques per joint",
        kind: Kind::TorquesApplied,
    },
    FigureInfo {
        file: "fig08_xrd1_xr1_xm_force.png",
        caption: "Fig. 8: desired trajectory xrd1 with the true xr1 and xm, and the contact force",
        kind: Kind::Xrd1Force,
    },
    FigureInfo {
        file: "fig09_theta_dk.png",
        caption: "Fig. 9: estimate of θdk = ks/KI with its true value",
        kind: Kind::ThetaDk,
    },
    FigureInfo {
        file: "fig10_12_theta_r.png",
        caption: "Figs. 10–12: the ten θr estimates normalised by their true values",
        kind: Kind::ThetaR,
    },
    FigureInfo {
        file: "latency_histogram.png",
        caption: "Latency histograms: wake lateness, compute time, sensor to command, sample age",
        kind: Kind::Latency,
    },
];

pub(crate) fn register_font() -> Result<(), AnalysisError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        super::text::face_available()
            && plotters::style::register_font(
                FONT,
                FontStyle::Normal,
                epaint_default_fonts::UBUNTU_LIGHT,
            )
            .is_ok()
    });
    if ok { Ok(()) } else { Err(AnalysisError::Font) }
}

/// A line of a panel.
pub(crate) struct Line {
    label: String,
    color: RGBColor,
    width: u32,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

impl Line {
    pub(crate) fn solid(
        label: impl Into<String>,
        color: RGBColor,
        points: Vec<(f64, f64)>,
    ) -> Self {
        Line {
            label: label.into(),
            color,
            width: 2,
            dashed: false,
            points,
        }
    }
    fn dashed(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Line {
            dashed: true,
            ..Line::solid(label, color, points)
        }
    }
    pub(crate) fn width(mut self, w: u32) -> Self {
        self.width = w;
        self
    }
}

/// A horizontal reference line across the whole panel.
pub(crate) fn hline(label: impl Into<String>, color: RGBColor, y: f64, x: (f64, f64)) -> Line {
    Line::dashed(label, color, vec![(x.0, y), (x.1, y)])
}

/// One panel of a time plot.
pub(crate) struct Panel {
    pub(crate) title: String,
    pub(crate) y_label: String,
    pub(crate) lines: Vec<Line>,
}

/// Min/max decimation: keeps the samples with `x` in `[x0, x1]` and finite `y`; when
/// more than `2·buckets` remain, emits each time bucket's minimum and maximum in time
/// order. The envelope of the result equals that of the input.
pub(crate) fn decimate(
    pts: impl IntoIterator<Item = (f64, f64)> + Clone,
    x0: f64,
    x1: f64,
    buckets: usize,
) -> Vec<(f64, f64)> {
    let keep = move |&(x, y): &(f64, f64)| x >= x0 && x <= x1 && x.is_finite() && y.is_finite();
    let kept = pts.clone().into_iter().filter(keep).count();
    if kept <= 2 * buckets || x1 <= x0 || buckets == 0 {
        return pts.into_iter().filter(keep).collect();
    }
    let mut out = Vec::with_capacity(2 * buckets + 2);
    let width = (x1 - x0) / buckets as f64;
    let bucket_of = |x: f64| (((x - x0) / width) as usize).min(buckets - 1);
    let flush = |out: &mut Vec<(f64, f64)>, lo: (f64, f64), hi: (f64, f64)| {
        if lo == hi {
            out.push(lo);
        } else if lo.0 <= hi.0 {
            out.extend([lo, hi]);
        } else {
            out.extend([hi, lo]);
        }
    };
    let mut it = pts.into_iter().filter(keep);
    let Some(first) = it.next() else {
        return out;
    };
    let mut cur = bucket_of(first.0);
    let (mut lo, mut hi) = (first, first);
    for p in it {
        let b = bucket_of(p.0);
        if b != cur {
            flush(&mut out, lo, hi);
            cur = b;
            lo = p;
            hi = p;
        } else {
            if p.1 < lo.1 {
                lo = p;
            }
            if p.1 > hi.1 {
                hi = p;
            }
        }
    }
    flush(&mut out, lo, hi);
    out
}

/// Tick labels with as many decimals as the axis span needs.
fn tick_decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 2;
    }
    let step = span / 6.0;
    (-step.log10().floor()).clamp(0.0, 9.0) as usize
}

/// An axis range plotters can draw: both ends finite, and a span that is finite and wide
/// enough to divide into ticks (plotters' tick generation never ends on an infinite range
/// and panics on a NaN one). Anything else becomes a narrow range around its middle when
/// that is finite, else (−1, 1).
pub(crate) fn drawable((lo, hi): (f64, f64)) -> (f64, f64) {
    let scale = lo.abs().max(hi.abs());
    if lo.is_finite() && hi.is_finite() && (hi - lo).is_finite() && hi - lo > scale * 1e-12 {
        return (lo, hi);
    }
    let mid = 0.5 * lo + 0.5 * hi;
    if mid.is_finite() && mid.abs() < 1e300 {
        let pad = (mid.abs() * 1e-6).max(1e-9);
        return (mid - pad, mid + pad);
    }
    (-1.0, 1.0)
}

fn y_range(lines: &[Line]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for l in lines {
        for &(_, y) in &l.points {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    let pad = if span > 0.0 {
        0.06 * span
    } else {
        (0.05 * lo.abs()).max(1e-9)
    };
    (lo - pad, hi + pad)
}

pub(crate) type DrawResult = Result<(), String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Width of the legend column right of each panel, px.
const LEGEND_W: u32 = 250;

/// Pixel offsets of the copies that make a `width`-pixel line out of 1-pixel lines.
/// (plotters strokes wide polylines as polygons with unbounded miter joins, which throws
/// long spikes at the sharp turns of min/max-decimated data.)
fn brush(width: u32) -> Vec<(f64, f64)> {
    let w = width.max(1) as i32;
    let c = (w - 1) as f64 / 2.0;
    (0..w)
        .flat_map(|i| (0..w).map(move |j| (i as f64 - c, j as f64 - c)))
        .collect()
}

/// Draws a legend column: one line sample and label per entry.
fn draw_side_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    lines: &[&Line],
    top: i32,
) -> DrawResult {
    let mut y = top;
    for l in lines.iter().filter(|l| !l.label.is_empty()) {
        let style = l.color.stroke_width(l.width.clamp(2, 4));
        // plotters puts the baseline of ab_glyph text at y + size/2: centre the
        // sample on the lower-case letters.
        let mid = y + 4;
        if l.dashed {
            for x in [6, 22] {
                area.draw(&PathElement::new(vec![(x, mid), (x + 11, mid)], style))
                    .map_err(err)?;
            }
        } else {
            area.draw(&PathElement::new(vec![(6, mid), (40, mid)], style))
                .map_err(err)?;
        }
        area.draw(&Text::new(l.label.clone(), (48, y), (FONT, 18).into_font()))
            .map_err(err)?;
        y += 28;
    }
    Ok(())
}

/// A vertical marker across every panel of a time figure (the safe stop).
pub(crate) struct Marker {
    t: f64,
    label: String,
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x: (f64, f64),
    x_label: &str,
    p: &Panel,
    marker: Option<&Marker>,
) -> DrawResult {
    let (w, _) = area.dim_in_pixel();
    let (plot_area, legend_area) = area.split_horizontally(w.saturating_sub(LEGEND_W));
    let x = drawable(x);
    let (y0, y1) = drawable(y_range(&p.lines));
    let mut chart = ChartBuilder::on(&plot_area)
        .caption(&p.title, (FONT, 22))
        .margin(10)
        .margin_right(16)
        .x_label_area_size(48)
        .y_label_area_size(100)
        .build_cartesian_2d(x.0..x.1, y0..y1)
        .map_err(err)?;
    let xd = tick_decimals(x.1 - x.0);
    let yd = tick_decimals(y1 - y0);
    let xf = move |v: &f64| format!("{v:.xd$}");
    let yf = move |v: &f64| format!("{v:.yd$}");
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(&p.y_label)
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 19))
        .x_labels(12)
        .y_labels(7)
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(242, 242, 242))
        .draw()
        .map_err(err)?;
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let (dx, dy) = ((x.1 - x.0) / pw.max(1) as f64, (y1 - y0) / ph.max(1) as f64);
    let marker_line = marker
        .filter(|m| m.t >= x.0 && m.t <= x.1)
        .map(|m| Line::dashed(m.label.clone(), RED, vec![(m.t, y0), (m.t, y1)]).width(1));
    let lines: Vec<&Line> = p.lines.iter().chain(marker_line.as_ref()).collect();
    for l in lines.iter().copied() {
        if l.dashed {
            let style = l.color.stroke_width(l.width);
            chart
                .draw_series(DashedLineSeries::new(
                    l.points.iter().copied(),
                    12,
                    7,
                    style,
                ))
                .map_err(err)?;
        } else {
            for (ox, oy) in brush(l.width) {
                let pts = l.points.iter().map(|&(a, b)| (a + ox * dx, b + oy * dy));
                chart
                    .draw_series(LineSeries::new(pts, l.color.stroke_width(1)))
                    .map_err(err)?;
            }
        }
    }
    // Line samples line up with the top of the plotting area (below the caption).
    let top = chart.plotting_area().get_base_pixel().1 - plot_area.get_base_pixel().1;
    draw_side_legend(&legend_area, &lines, top + 4)
}

pub(crate) fn draw_stack<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    stop: Option<&Marker>,
    title: &str,
    x: (f64, f64),
    x_label: &str,
    panels: &[Panel],
) -> DrawResult {
    root.fill(&WHITE).map_err(err)?;
    let body = root.titled(title, (FONT, 28)).map_err(err)?;
    for (area, p) in body.split_evenly((panels.len(), 1)).iter().zip(panels) {
        draw_panel(area, x, x_label, p, stop)?;
    }
    Ok(())
}

/// Metres to the unit that reads best for the largest |value|: (scale, unit name).
pub(crate) fn length_unit(points: &[(f64, f64)]) -> (f64, &'static str) {
    let peak = points.iter().map(|p| p.1.abs()).fold(0.0, f64::max);
    if peak >= 1e-3 {
        (1e3, "mm")
    } else {
        (1e6, "µm")
    }
}

pub(crate) fn scaled(points: &[(f64, f64)], k: f64) -> Vec<(f64, f64)> {
    points.iter().map(|&(t, v)| (t, v * k)).collect()
}

/// What the figures draw, extracted from a run once.
pub(crate) struct PlotData {
    t0: f64,
    t1: f64,
    steady_start: f64,
    /// em, er1, er2 over the whole run (envelopes).
    errors: ErrorSeries,
    /// The same over the first 2 s, every sample.
    errors_head: ErrorSeries,
    /// The same over the last 2 s, every sample.
    errors_tail: ErrorSeries,
    tau_c: [Vec<(f64, f64)>; 2],
    tau_a: [Vec<(f64, f64)>; 2],
    saturation: Option<[f64; 2]>,
    xrd1: Vec<(f64, f64)>,
    xr1: Vec<(f64, f64)>,
    xm: Vec<(f64, f64)>,
    force: Vec<(f64, f64)>,
    theta_dk: Vec<(f64, f64)>,
    theta_dk_true: f64,
    theta_dk_bounds: Option<[f64; 2]>,
    theta_r: Vec<Vec<(f64, f64)>>,
    theta_r_true: [f64; 10],
    latencies: Latencies,
    lockstep: bool,
    /// The figure note for a law that does not adapt (its estimates stay configured).
    not_adapted: String,
    /// Whether the controller announced its law adapts (`None`: it did not say).
    announced_adapts: Option<bool>,
    scenario: String,
    /// Plant time of the last timed telemetry record.
    last_ctrl_t: Option<f64>,
    /// The safe stop: plant time of the last timed telemetry record and the reason.
    stop: Option<Marker>,
}

/// The three error series of one stretch of the run.
pub(crate) struct ErrorSeries {
    em: Vec<(f64, f64)>,
    er1: Vec<(f64, f64)>,
    er2: Vec<(f64, f64)>,
}

impl ErrorSeries {
    fn of<'a>(
        plant: impl Iterator<Item = &'a PlantSample>,
        er: impl Iterator<Item = &'a ErSample> + Clone,
    ) -> Self {
        ErrorSeries {
            em: plant.map(|s| (s.t, s.em)).collect(),
            er1: er.clone().map(|s| (s.t, s.er1)).collect(),
            er2: er.map(|s| (s.t, s.er2)).collect(),
        }
    }
}

impl PlotData {
    fn new(run: &RunData, summary: &Summary) -> Self {
        Self::from_analysis(&Analysis::of_run(run)).with_summary(summary)
    }

    /// Everything but what comes from the summary, which [`PlotData::with_summary`] adds
    /// (so the two can be computed at the same time).
    pub(crate) fn from_analysis(a: &Analysis) -> Self {
        let saturation = a.scenario.as_ref().map(|sc| sc.controller.saturation_nm());
        let t0 = a.plant.map_or(0.0, |p| p.first_t);
        let t1 = a.plant.map_or(1.0, |p| p.last_t).max(t0 + 1e-3);
        let e = &a.envelopes;
        let pts = |e: &super::stream::Envelope| e.points();
        PlotData {
            t0,
            t1,
            steady_start: t0,
            errors: ErrorSeries {
                em: pts(&e.em),
                er1: pts(&e.er1),
                er2: pts(&e.er2),
            },
            errors_head: ErrorSeries::of(a.plant_head.iter(), a.er_head.iter()),
            errors_tail: ErrorSeries::of(a.plant_tail.iter(), a.er_tail.iter()),
            tau_c: [0, 1].map(|j| pts(&e.tau_c[j])),
            tau_a: [0, 1].map(|j| pts(&e.tau_a[j])),
            saturation,
            xrd1: pts(&e.xrd1),
            xr1: pts(&e.xr1),
            xm: pts(&e.xm),
            force: pts(&e.force),
            theta_dk: pts(&e.theta_dk),
            theta_dk_true: f64::NAN,
            theta_dk_bounds: a.scenario.as_ref().map(|sc| sc.controller.theta_dk_bounds),
            theta_r: e.theta_r.iter().map(pts).collect(),
            theta_r_true: [f64::NAN; 10],
            latencies: a.latencies.clone(),
            lockstep: false,
            not_adapted: String::new(),
            announced_adapts: a.events.announced_law.as_ref().and_then(|l| l.1),
            scenario: String::new(),
            last_ctrl_t: a.timed.map(|t| t.last),
            stop: None,
        }
    }

    /// Adds the summary's part.
    pub(crate) fn with_summary(mut self, summary: &Summary) -> Self {
        self.steady_start = summary.steady_window_start_s;
        self.theta_dk_true = summary.theta_dk_true;
        self.theta_r_true = summary.theta_r_true;
        self.lockstep = summary.mode == "lockstep";
        // Whether the law adapts: as the controller announced it, else by the law table.
        let adapts = self.announced_adapts.unwrap_or_else(|| {
            LawKind::from_name(&summary.controller).is_none_or(|k| k.info().adapts)
        });
        self.not_adapted = if adapts {
            String::new()
        } else {
            format!(" ({} law: not adapted)", summary.controller.to_uppercase())
        };
        self.scenario = summary.scenario.clone();
        self.stop = summary.safe_stop.as_ref().and_then(|reason| {
            self.last_ctrl_t.map(|t| Marker {
                t,
                label: format!("safe stop: {reason}"),
            })
        });
        self
    }

    fn dec(&self, pts: &[(f64, f64)], x: (f64, f64)) -> Vec<(f64, f64)> {
        decimate(pts.iter().copied(), x.0, x.1, BUCKETS)
    }
}

const TIME_LABEL: &str = "plant time (s)";

fn error_panels(d: &PlotData, e: &ErrorSeries, x: (f64, f64)) -> Vec<Panel> {
    [
        (
            "er1",
            "(a) er1 = xrd1 − xr1: robot tip error along X1",
            &e.er1,
            BLUE,
        ),
        (
            "er2",
            "(b) er2 = xrd2 − xr2: robot tip error along X2",
            &e.er2,
            ORANGE,
        ),
        (
            "em",
            "(c) em = xmd − xm: mass–spring position error",
            &e.em,
            GREEN,
        ),
    ]
    .into_iter()
    .map(|(name, title, pts, color)| {
        let pts = d.dec(pts, x);
        let (k, unit) = length_unit(&pts);
        Panel {
            title: title.to_string(),
            y_label: format!("{name} ({unit})"),
            lines: vec![
                hline("", GREY, 0.0, x).width(1),
                Line::solid(name, color, scaled(&pts, k)),
            ],
        }
    })
    .collect()
}

fn torque_panels(d: &PlotData, x: (f64, f64), applied: bool) -> Vec<Panel> {
    let names = ["(a) base motor τ1", "(b) second-link motor τ2"];
    (0..2)
        .map(|j| {
            let mut lines = Vec::new();
            if applied {
                // Zoom on the saturation band: the computed torque can be 20× the limit
                // (Fig. 6 shows its full range), so clip it at 2.5× the band.
                let applied = d.dec(&d.tau_a[j], x);
                let band = d
                    .saturation
                    .map(|s| s[j])
                    .unwrap_or(0.0)
                    .max(applied.iter().map(|p| p.1.abs()).fold(0.0, f64::max));
                let clip = 2.5 * band;
                let computed = d.dec(&d.tau_c[j], x);
                let clipped = clip > 0.0 && computed.iter().any(|p| p.1.abs() > clip);
                let computed = if clipped {
                    computed
                        .into_iter()
                        .map(|(t, v)| (t, v.clamp(-clip, clip)))
                        .collect()
                } else {
                    computed
                };
                let label = if clipped {
                    format!("computed, clipped ±{clip:.0}")
                } else {
                    "computed".to_string()
                };
                lines.push(Line::solid(label, RGBColor(240, 150, 150), computed).width(4));
                lines.push(Line::solid("applied", BLUE, applied));
                if let Some(sat) = d.saturation {
                    lines.push(hline(format!("limit ±{} N·m", sat[j]), GREY, sat[j], x));
                    lines.push(hline("", GREY, -sat[j], x));
                }
            } else {
                lines.push(Line::solid(
                    format!("τ{} computed", j + 1),
                    RED,
                    d.dec(&d.tau_c[j], x),
                ));
            }
            Panel {
                title: names[j].to_string(),
                y_label: format!("τ{} (N·m)", j + 1),
                lines,
            }
        })
        .collect()
}

/// A time-series figure: its title (before " — scenario"), time range and panels, then
/// one stack of them.
fn render_time<DB: DrawingBackend>(
    kind: Kind,
    root: &DrawingArea<DB, Shift>,
    d: &PlotData,
) -> DrawResult {
    let full = (d.t0, d.t1);
    let note = d.not_adapted.as_str();
    let (title, x, panels) = match kind {
        Kind::Errors => (
            "Mass–spring and robot errors (true states)".to_string(),
            full,
            error_panels(d, &d.errors, full),
        ),
        Kind::ErrorsFirst2s => {
            let x = (d.t0, (d.t0 + 2.0).min(d.t1));
            let panels = error_panels(d, &d.errors_head, x);
            ("Errors during the first 2 s".to_string(), x, panels)
        }
        Kind::ErrorsLast2s => {
            let x = (d.steady_start.min(d.t1 - 1e-3), d.t1);
            let panels = error_panels(d, &d.errors_tail, x);
            (
                "Errors over the last 2 s (steady state)".to_string(),
                x,
                panels,
            )
        }
        Kind::TorquesComputed => (
            "Computed control torques τ = J(q)^T F".to_string(),
            full,
            torque_panels(d, full, false),
        ),
        Kind::TorquesApplied => (
            "Applied (saturated) vs computed torques".to_string(),
            full,
            torque_panels(d, full, true),
        ),
        Kind::Xrd1Force => (
            "Desired trajectory xrd1, tip, mass and contact force".to_string(),
            full,
            xrd1_force_panels(d, full),
        ),
        Kind::ThetaDk => (
            format!("Unitless parameter estimate θdk of (22){note}"),
            full,
            vec![theta_dk_panel(d, full)],
        ),
        Kind::ThetaR => (
            format!("θr estimates, each normalised by its true value{note}"),
            full,
            theta_r_panels(d, full),
        ),
        Kind::Latency => return draw_latency(root, d),
    };
    draw_stack(
        root,
        d.stop.as_ref(),
        &format!("{title} — {}", d.scenario),
        x,
        TIME_LABEL,
        &panels,
    )
}

/// The desired trajectory xrd1, the tip and the mass along X1, and the contact force.
fn xrd1_force_panels(d: &PlotData, x: (f64, f64)) -> Vec<Panel> {
    let mm = |p: &[(f64, f64)]| scaled(&d.dec(p, x), 1e3);
    vec![
        Panel {
            title: "(a) desired trajectory xrd1, true tip xr1 and mass xm".into(),
            y_label: "position along X1 (mm)".into(),
            lines: vec![
                // In contact the three agree to 0.2 mm: drawn widest first so that all
                // three stay visible, xrd1 on top.
                Line::solid("xm (mass, true)", GREEN, mm(&d.xm)).width(5),
                Line::solid("xr1 (tip, true)", BLUE, mm(&d.xr1)).width(3),
                Line::solid("xrd1 (desired)", RED, mm(&d.xrd1)),
            ],
        },
        Panel {
            title: "(b) contact force on the mass".into(),
            y_label: "Fm (N)".into(),
            lines: vec![Line::solid("Fm", PURPLE, d.dec(&d.force, x))],
        },
    ]
}

/// The θ̂dk estimate against its true value and projection bounds.
fn theta_dk_panel(d: &PlotData, x: (f64, f64)) -> Panel {
    let mut lines = Vec::new();
    if d.theta_dk_true.is_finite() {
        lines.push(hline(
            format!("true ks/KI = {}", d.theta_dk_true),
            RED,
            d.theta_dk_true,
            x,
        ));
    }
    if let Some([lo, hi]) = d.theta_dk_bounds {
        lines.push(hline(format!("projection bounds {lo}, {hi}"), GREY, lo, x).width(1));
        lines.push(hline("", GREY, hi, x).width(1));
    }
    lines.push(Line::solid("θdk estimate", BLUE, d.dec(&d.theta_dk, x)));
    Panel {
        title: "θdk estimate (dimensionless)".into(),
        y_label: "θdk (–)".into(),
        lines,
    }
}

/// Figs. 10–12: the θ̂r estimates in their three groups, each over its true value.
fn theta_r_panels(d: &PlotData, x: (f64, f64)) -> Vec<Panel> {
    let groups: [(&str, &[(usize, &str)]); 3] = [
        (
            "Fig. 10: KI-type parameters",
            &[
                (10, "θr10 = KI"),
                (4, "θr4 = KI·ms/m"),
                (1, "θr1 = KI·m1/m"),
                (7, "θr7 = KI·m2/m"),
            ],
        ),
        (
            "Fig. 11: ks-type parameters",
            &[
                (5, "θr5 = ks·ms/m"),
                (2, "θr2 = ks·m1/m"),
                (8, "θr8 = ks·m2/m"),
            ],
        ),
        (
            "Fig. 12: masses",
            &[(6, "θr6 = ms"), (3, "θr3 = m1"), (9, "θr9 = m2")],
        ),
    ];
    groups
        .iter()
        .map(|(title, members)| {
            let mut lines = vec![hline("true value", GREY, 1.0, x).width(1)];
            for (c, (i, name)) in members.iter().enumerate() {
                let truth = d.theta_r_true[i - 1];
                let k = if truth != 0.0 && truth.is_finite() {
                    1.0 / truth
                } else {
                    1.0
                };
                lines.push(Line::solid(
                    *name,
                    PALETTE[c % PALETTE.len()],
                    scaled(&d.dec(&d.theta_r[i - 1], x), k),
                ));
            }
            Panel {
                title: (*title).to_string(),
                y_label: "estimate / true value (–)".into(),
                lines,
            }
        })
        .collect()
}

/// Display bins of the latency histogram: this many per decade from 0.1 µs.
const BINS_PER_DECADE: f64 = 20.0;
const LAT_MIN_US: f64 = 0.1;

fn bin_edge(i: usize) -> f64 {
    LAT_MIN_US * 10f64.powf(i as f64 / BINS_PER_DECADE)
}

/// Re-bins a histogram into log-spaced µs bins: `(bin index, count)`, values below
/// 0.1 µs (zeros included) in bin 0.
fn rebin(h: &Histogram) -> Vec<(usize, u64)> {
    let mut bins: std::collections::BTreeMap<usize, u64> = std::collections::BTreeMap::new();
    for (lo_ns, c) in h.buckets() {
        let us = lo_ns as f64 / 1e3;
        let i = if us <= LAT_MIN_US {
            0
        } else {
            ((us / LAT_MIN_US).log10() * BINS_PER_DECADE).floor() as usize
        };
        *bins.entry(i).or_insert(0) += c;
    }
    bins.into_iter().collect()
}

/// Step outlines of a re-binned histogram, one polyline per run of adjacent bins, on a
/// log count axis whose floor is `floor`.
fn outlines(bins: &[(usize, u64)], floor: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut last: Option<usize> = None;
    for &(i, c) in bins {
        let (lo, hi) = (bin_edge(i), bin_edge(i + 1));
        let contiguous = last.is_some_and(|l| l + 1 == i);
        if !contiguous {
            if let Some(prev) = out.last_mut()
                && let Some(&(x, _)) = prev.last()
            {
                prev.push((x, floor));
            }
            out.push(vec![(lo, floor)]);
        }
        if let Some(cur) = out.last_mut() {
            cur.extend([(lo, c as f64), (hi, c as f64)]);
        }
        last = Some(i);
    }
    if let Some(prev) = out.last_mut()
        && let Some(&(x, _)) = prev.last()
    {
        prev.push((x, floor));
    }
    out
}

fn us(ns: u64) -> String {
    let v = ns as f64 / 1e3;
    if v >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

fn draw_latency<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, d: &PlotData) -> DrawResult {
    root.fill(&WHITE).map_err(err)?;
    let body = root
        .titled(&format!("Latency histograms — {}", d.scenario), (FONT, 28))
        .map_err(err)?;
    let l = &d.latencies;
    let wake_label = if d.lockstep {
        "wake lateness (lockstep: no deadline, always 0)"
    } else {
        "wake lateness (actual wake − deadline)"
    };
    let series: [(&str, &Histogram, RGBColor); 4] = [
        (wake_label, &l.wake_lateness, BLUE),
        ("compute (read to command sent)", &l.compute, ORANGE),
        (
            "sensor to command (sample to torque applied)",
            &l.sensor_to_command,
            GREEN,
        ),
        ("sample age at read", &l.sample_age, RED),
    ];
    draw_histogram_stack(&body, &series)
}

/// Draws one log-log histogram panel per series, stacked, on a shared latency axis, each
/// titled with its p50/p99/p99.9/max and marked at its p99 (also used by `msr-hil latency`).
pub(crate) fn draw_histogram_stack<DB: DrawingBackend>(
    body: &DrawingArea<DB, Shift>,
    series: &[(&str, &Histogram, RGBColor)],
) -> DrawResult {
    let floor = 0.6;
    // One shared x range so the panels compare at a glance.
    let mut max_us: f64 = 10.0;
    let mut max_count: f64 = 10.0;
    let mut binned = Vec::new();
    for &(name, h, color) in series {
        let bins = rebin(h);
        if let Some(b) = bins.last() {
            max_us = max_us.max(bin_edge(b.0 + 1));
        }
        max_count = max_count.max(bins.iter().map(|b| b.1).max().unwrap_or(1) as f64);
        binned.push((name, h, color, bins));
    }
    let x_range = (LAT_MIN_US..max_us * 1.5).log_scale();
    let y_range = (floor..max_count * 3.0).log_scale();
    let xf = |v: &f64| {
        if *v >= 1.0 {
            format!("{v:.0}")
        } else {
            format!("{v:.1}")
        }
    };
    let yf = |v: &f64| format!("{v:.0}");
    let rows = body.split_evenly((binned.len(), 1));
    for (i, (area, (name, h, color, bins))) in rows.iter().zip(&binned).enumerate() {
        let p = h.percentiles();
        let title = if p.count == 0 {
            format!("{name}: no samples")
        } else {
            format!(
                "{name}: p50 {} µs, p99 {} µs, p99.9 {} µs, max {} µs (n = {})",
                us(p.p50),
                us(p.p99),
                us(p.p999),
                us(p.max),
                p.count
            )
        };
        let last = i + 1 == binned.len();
        let mut chart = ChartBuilder::on(area)
            .caption(title, (FONT, 19))
            .margin(8)
            .margin_right(32)
            .x_label_area_size(if last { 52 } else { 28 })
            .y_label_area_size(90)
            .build_cartesian_2d(x_range.clone(), y_range.clone())
            .map_err(err)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc("count")
            .label_style((FONT, 15))
            .axis_desc_style((FONT, 18))
            .x_label_formatter(&xf)
            .y_label_formatter(&yf)
            .bold_line_style(RGBColor(215, 215, 215))
            .light_line_style(RGBColor(242, 242, 242));
        if last {
            mesh.x_desc(
                "latency (µs, log scale, 20 bins per decade; values below 0.1 µs in the first bin)",
            );
        }
        mesh.draw().map_err(err)?;
        chart
            .draw_series(bins.iter().map(|&(i, c)| {
                Rectangle::new(
                    [(bin_edge(i), floor), (bin_edge(i + 1), c as f64)],
                    color.mix(0.3).filled(),
                )
            }))
            .map_err(err)?;
        for pts in outlines(bins, floor) {
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(err)?;
        }
        if p.count > 0 {
            // The p99 as a dashed vertical line.
            let x99 = (p.p99 as f64 / 1e3).max(LAT_MIN_US);
            chart
                .draw_series(DashedLineSeries::new(
                    [(x99, floor), (x99, max_count * 3.0)],
                    8,
                    6,
                    BLACK.mix(0.6).stroke_width(1),
                ))
                .map_err(err)?;
        }
    }
    Ok(())
}

fn figure_size(kind: Kind) -> (u32, u32) {
    match kind {
        Kind::Errors | Kind::ErrorsFirst2s | Kind::ErrorsLast2s | Kind::ThetaR => SIZE_3,
        Kind::Latency => SIZE_4,
        _ => SIZE_2,
    }
}

/// Draws every figure of [`FIGURES`] into `dir` (created if missing) and returns the
/// paths written. Runs without adaptation (PD) still get flat estimate plots.
///
/// The figures are independent: they are drawn on up to [`FIGURE_THREADS`] threads, each
/// into its own RGB buffer, and encoded with a fast PNG setting (the plots are mostly flat
/// background, which compresses well with a fixed Paeth filter).
pub fn write_figures(
    run: &RunData,
    summary: &Summary,
    dir: &Path,
) -> Result<Vec<PathBuf>, AnalysisError> {
    write_figures_of(PlotData::new(run, summary), dir)
}

/// [`write_figures`] from prepared plot data.
pub(crate) fn write_figures_of(data: PlotData, dir: &Path) -> Result<Vec<PathBuf>, AnalysisError> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|source| AnalysisError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, FIGURE_THREADS);
    let results: Vec<Result<(), AnalysisError>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|w| {
                let data = &data;
                scope.spawn(move || {
                    // One pixel buffer per thread, reused: a fresh 4 MB buffer per figure
                    // is fresh pages from the kernel, and their faults cost more than
                    // drawing some figures.
                    let mut buf = Vec::new();
                    FIGURES
                        .iter()
                        .skip(w)
                        .step_by(threads)
                        .map(|fig| write_one(fig, data, dir, &mut buf))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|h| {
                h.join().unwrap_or_else(|_| {
                    vec![Err(AnalysisError::Plot {
                        figure: "(a drawing thread)".into(),
                        message: "panicked".into(),
                    })]
                })
            })
            .collect()
    });
    for r in results {
        r?;
    }
    Ok(FIGURES.iter().map(|f| dir.join(f.file)).collect())
}

/// Most threads that draw figures at once.
pub const FIGURE_THREADS: usize = 4;

/// Draws one figure into `buf` (resized; every figure starts by filling its whole area,
/// so what a previous figure left there is painted over) and writes it as PNG.
fn write_one(
    fig: &FigureInfo,
    data: &PlotData,
    dir: &Path,
    buf: &mut Vec<u8>,
) -> Result<(), AnalysisError> {
    let path = dir.join(fig.file);
    let plot_err = |message: String| AnalysisError::Plot {
        figure: fig.file.to_string(),
        message,
    };
    let (w, h) = figure_size(fig.kind);
    buf.resize((w as usize) * (h as usize) * 3, 0);
    {
        let root = GlyphText(BitMapBackend::with_buffer(buf, (w, h))).into_drawing_area();
        render_time(fig.kind, &root, data).map_err(plot_err)?;
        root.present().map_err(|e| plot_err(e.to_string()))?;
    }
    encode_png(&path, buf, (w, h)).map_err(|e| {
        // A figure cut short (a full disk) is not left behind.
        let _ = std::fs::remove_file(&path);
        match e {
            png::EncodingError::IoError(source) => AnalysisError::Io { path, source },
            e => plot_err(e.to_string()),
        }
    })
}

/// Writes an 8-bit RGB buffer as a PNG file, favouring speed over size.
fn encode_png(path: &Path, rgb: &[u8], (w, h): (u32, u32)) -> Result<(), png::EncodingError> {
    use std::io::Write;
    let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut enc = png::Encoder::new(&mut file, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    // Measured on the paper figures: Fast + Paeth writes all nine in ~18 ms of CPU at
    // 2.2 MB; the default deflate level takes ~10x the time for 0.7 MB.
    enc.set_compression(png::Compression::Fast);
    enc.set_filter(png::FilterType::Paeth);
    enc.set_adaptive_filter(png::AdaptiveFilterType::NonAdaptive);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    // The buffer's last bytes: a failure here (a full disk) must not pass unseen, as it
    // would when the buffer is dropped.
    file.flush()?;
    Ok(())
}

/// Renders one figure into an RGB buffer (tests inspect the pixels).
#[cfg(test)]
pub(crate) fn render_to_buffer(
    run: &RunData,
    summary: &Summary,
    index: usize,
) -> Result<(Vec<u8>, (u32, u32)), AnalysisError> {
    register_font()?;
    let fig = FIGURES[index];
    let data = PlotData::new(run, summary);
    let (w, h) = figure_size(fig.kind);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = GlyphText(BitMapBackend::with_buffer(&mut buf, (w, h))).into_drawing_area();
        render_time(fig.kind, &root, &data).map_err(|message| AnalysisError::Plot {
            figure: fig.file.to_string(),
            message,
        })?;
        root.present().map_err(|e| AnalysisError::Plot {
            figure: fig.file.to_string(),
            message: e.to_string(),
        })?;
    }
    Ok((buf, (w, h)))
}
