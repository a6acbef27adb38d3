//! The paper's figures of two runs overlaid (`msr-hil compare`): each run's errors,
//! torques, trajectory and force, and the θdk estimate in the same panels, against plant
//! time, from each run's controller telemetry. Drawn with the panel, line and decimation
//! helpers of [`super::figures`].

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

/// A field of the controller's telemetry.
pub(super) type Pick = fn(&ControllerTelemetry) -> f64;

/// How a panel's values are shown.
#[derive(Debug, Clone, Copy)]
pub(super) enum Unit {
    /// Metres, shown in mm or µm (whichever reads best).
    Length,
    /// N·m.
    Torque,
    /// N.
    Force,
    /// No unit.
    Plain,
}

/// One panel: name, title, the telemetry field, its unit.
pub(super) type PanelSpec = (&'static str, &'static str, Pick, Unit);

/// One figure: file name, heading, panels.
struct FigureSpec {
    file: &'static str,
    heading: &'static str,
    panels: &'static [PanelSpec],
}

/// The overlaid figures, named as the report's figures they overlay.
const OVERLAYS: [FigureSpec; 5] = [
    FigureSpec {
        file: "fig04_errors.png",
        heading: "Fig. 4: errors (controller)",
        panels: &[
            ("er1", "(a) er1 = xrd1 − xr1", |c| c.er[0], Unit::Length),
            ("er2", "(b) er2 = xrd2 − xr2", |c| c.er[1], Unit::Length),
            ("em", "(c) em = xmd − xm", |c| c.em, Unit::Length),
        ],
    },
    FigureSpec {
        file: "fig06_torques_computed.png",
        heading: "Fig. 6: computed torques",
        panels: &[
            (
                "τ1",
                "(a) base motor τ1 computed",
                |c| c.tau_computed[0],
                Unit::Torque,
            ),
            (
                "τ2",
                "(b) second-link motor τ2 computed",
                |c| c.tau_computed[1],
                Unit::Torque,
            ),
        ],
    },
    FigureSpec {
        file: "fig07_torques_applied.png",
        heading: "Fig. 7: applied (saturated) torques",
        panels: &[
            (
                "τ1",
                "(a) base motor τ1 applied",
                |c| c.tau_applied[0],
                Unit::Torque,
            ),
            (
                "τ2",
                "(b) second-link motor τ2 applied",
                |c| c.tau_applied[1],
                Unit::Torque,
            ),
        ],
    },
    FigureSpec {
        file: "fig08_xr1_xm_force.png",
        heading: "Fig. 8: tip xr1, mass xm and contact force (controller)",
        panels: &[
            ("xr1", "(a) tip position xr1", |c| c.xr[0], Unit::Length),
            ("xm", "(b) mass position xm", |c| c.xm, Unit::Length),
            (
                "force",
                "(c) contact force (measured)",
                |c| c.contact,
                Unit::Force,
            ),
        ],
    },
    FigureSpec {
        file: "fig09_theta_dk.png",
        heading: "Fig. 9: θdk estimate",
        panels: &[("θ̂dk", "θdk = ks/KI estimate", |c| c.theta_dk, Unit::Plain)],
    },
];

/// The file names [`write_overlays`] writes.
pub fn overlay_files() -> impl Iterator<Item = &'static str> {
    OVERLAYS.iter().map(|f| f.file)
}

/// One telemetry field of a run against plant time, and the time span it covers.
fn series(run: &RunData, f: Pick) -> (Vec<(f64, f64)>, (f64, f64)) {
    let s = RunSeries::new(run);
    let pts: Vec<(f64, f64)> = s.ctrl(run, f).collect();
    let t0 = pts.first().map(|p| p.0).unwrap_or(0.0);
    let t1 = pts.last().map(|p| p.0).unwrap_or(1.0).max(t0 + 1e-3);
    (pts, (t0, t1))
}

/// The panels `what` with runs `a` and `b` (labelled `labels`) in each, over the time
/// span both cover; a length is shown in the unit that reads best for both runs.
pub(super) fn panels(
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
        .map(|((name, title, _, unit), (pa, pb))| {
            let da = decimate(pa, x.0, x.1, BUCKETS);
            let db = decimate(pb, x.0, x.1, BUCKETS);
            let (k, unit) = match unit {
                Unit::Length => {
                    let both: Vec<(f64, f64)> = da.iter().chain(&db).copied().collect();
                    length_unit(&both)
                }
                Unit::Torque => (1.0, "N·m"),
                Unit::Force => (1.0, "N"),
                Unit::Plain => (1.0, ""),
            };
            let y_label = if unit.is_empty() {
                name.to_string()
            } else {
                format!("{name} ({unit})")
            };
            Panel {
                title: title.to_string(),
                y_label,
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

/// Draws the overlaid figures of runs `a` and `b` (labelled `labels`) into `dir` (created
/// if missing). Returns the paths written.
pub fn write_overlays(
    a: &RunData,
    b: &RunData,
    labels: [&str; 2],
    dir: &Path,
) -> Result<Vec<PathBuf>, AnalysisError> {
    register_font()?;
    std::fs::create_dir_all(dir).map_err(|source| AnalysisError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut written = Vec::new();
    for fig in &OVERLAYS {
        let path = dir.join(fig.file);
        let plot_err = |message: String| AnalysisError::Plot {
            figure: fig.file.to_string(),
            message,
        };
        let (ps, x) = panels(a, b, labels, fig.panels);
        let heading = format!("{}: {} vs {}", fig.heading, labels[0], labels[1]);
        draw(&path, &heading, &ps, x).map_err(plot_err)?;
        written.push(path);
    }
    Ok(written)
}

/// Draws `ps` stacked into the PNG at `path` under `heading`, against plant time over `x`
/// (three panels or more in the taller size).
pub(super) fn draw(path: &Path, heading: &str, ps: &[Panel], x: (f64, f64)) -> Result<(), String> {
    let size = if ps.len() > 2 { SIZE_3 } else { SIZE_2 };
    let root = GlyphText(BitMapBackend::new(path, size)).into_drawing_area();
    draw_stack(&root, None, heading, x, "plant time (s)", ps)?;
    root.present().map_err(|e| e.to_string())
}
