//! Figures that compare two runs over the same frames (`msr-hil replay --config`): the
//! controller's errors and torques of the original and the replayed run in the same
//! panels. Drawn with the panel, line and decimation helpers of [`super::figures`].

use super::AnalysisError;
use super::figures::{
    BLUE, BUCKETS, GREY, GlyphText, Line, ORANGE, Panel, SIZE_2, SIZE_3, decimate, draw_stack,
    hline, length_unit, register_font, scaled,
};
use super::series::RunSeries;
use crate::recording::run_data::RunData;
use msr_shared::wire::ControllerTelemetry;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// File names of the comparison figures inside the output's `figures/`.
pub const COMPARISON_FIGURES: [&str; 2] = ["replay_errors.png", "replay_torques.png"];

type Pick = fn(&ControllerTelemetry) -> f64;
/// One panel: name, title, the telemetry field, and whether it is a length (else N·m).
type PanelSpec<'a> = (&'a str, &'a str, Pick, bool);
/// One figure: file, panels, size, heading.
type FigureSpec<'a> = (&'a str, &'a [PanelSpec<'a>], (u32, u32), &'a str);

pub(super) fn series(run: &RunData, f: Pick) -> (Vec<(f64, f64)>, (f64, f64)) {
    let s = RunSeries::new(run);
    let pts: Vec<(f64, f64)> = s.ctrl(run, f).collect();
    let t0 = pts.first().map(|p| p.0).unwrap_or(0.0);
    let t1 = pts.last().map(|p| p.0).unwrap_or(1.0).max(t0 + 1e-3);
    (pts, (t0, t1))
}

fn panels(
    a: &RunData,
    b: &RunData,
    labels: [&str; 2],
    what: &[PanelSpec],
) -> (Vec<Panel>, (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut raw = Vec::new();
    for (_, _, f, _) in what {
        let (pa, xa) = series(a, *f);
        let (pb, xb) = series(b, *f);
        x = (x.0.min(xa.0).min(xb.0), x.1.max(xa.1).max(xb.1));
        raw.push((pa, pb));
    }
    if !(x.0.is_finite() && x.1.is_finite()) {
        x = (0.0, 1.0);
    }
    let out = what
        .iter()
        .zip(raw)
        .map(|((name, title, _, length), (pa, pb))| {
            let da = decimate(pa, x.0, x.1, BUCKETS);
            let db = decimate(pb, x.0, x.1, BUCKETS);
            let (k, unit) = if *length {
                length_unit(&da)
            } else {
                (1.0, "N·m")
            };
            Panel {
                title: title.to_string(),
                y_label: format!("{name} ({unit})"),
                lines: vec![
                    hline("", GREY, 0.0, x).width(1),
                    Line::solid(format!("{name} {}", labels[0]), BLUE, scaled(&da, k)).width(4),
                    Line::solid(format!("{name} {}", labels[1]), ORANGE, scaled(&db, k)),
                ],
            }
        })
        .collect();
    (out, x)
}

/// Draws [`COMPARISON_FIGURES`] into `dir` (created if missing): the controller's errors
/// (er1, er2, em as measured) and the applied torques of `a` and `b`, labelled `labels`,
/// against plant time. Returns the paths written.
pub fn write_comparison(
    a: &RunData,
    b: &RunData,
    labels: [&str; 2],
    title: &str,
    dir: &Path,
) -> Result<Vec<PathBuf>, AnalysisError> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|source| AnalysisError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let errors: [PanelSpec; 3] = [
        (
            "er1",
            "(a) er1 = xrd1 − xr1 (controller)",
            |c| c.er[0],
            true,
        ),
        (
            "er2",
            "(b) er2 = xrd2 − xr2 (controller)",
            |c| c.er[1],
            true,
        ),
        ("em", "(c) em = xmd − xm (controller)", |c| c.em, true),
    ];
    let torques: [PanelSpec; 2] = [
        (
            "τ1",
            "(a) base motor τ1 applied",
            |c| c.tau_applied[0],
            false,
        ),
        (
            "τ2",
            "(b) second-link motor τ2 applied",
            |c| c.tau_applied[1],
            false,
        ),
    ];
    let figs: [FigureSpec; 2] = [
        (COMPARISON_FIGURES[0], &errors, SIZE_3, "Errors"),
        (COMPARISON_FIGURES[1], &torques, SIZE_2, "Applied torques"),
    ];
    let mut written = Vec::new();
    for (file, what, size, heading) in figs {
        let path = dir.join(file);
        let plot_err = |message: String| AnalysisError::Plot {
            figure: file.to_string(),
            message,
        };
        let (ps, x) = panels(a, b, labels, what);
        {
            let root = GlyphText(BitMapBackend::new(&path, size)).into_drawing_area();
            draw_stack(
                &root,
                None,
                &format!("{heading}: {} vs {} — {title}", labels[0], labels[1]),
                x,
                "plant time (s)",
                &ps,
            )
            .map_err(plot_err)?;
            root.present().map_err(|e| plot_err(e.to_string()))?;
        }
        written.push(path);
    }
    Ok(written)
}
