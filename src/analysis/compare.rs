//! Figures that compare two runs over the same frames (`msr-hil replay --config`): the
//! controller's errors and torques of the original and the replayed run in the same
//! panels. Drawn with the panel, line and decimation helpers of [`super::figures`].

use super::AnalysisError;
use super::figures::register_font;
use super::overlay::{PanelSpec, Unit, draw, panels};
use crate::recording::run_data::RunData;
use std::path::{Path, PathBuf};

/// File names of the comparison figures inside the output's `figures/`.
pub const COMPARISON_FIGURES: [&str; 2] = ["replay_errors.png", "replay_torques.png"];

/// The errors as the controller measured them.
const ERRORS: [PanelSpec; 3] = [
    (
        "er1",
        "(a) er1 = xrd1 − xr1 (controller)",
        |c| c.er[0],
        Unit::Length,
    ),
    (
        "er2",
        "(b) er2 = xrd2 − xr2 (controller)",
        |c| c.er[1],
        Unit::Length,
    ),
    (
        "em",
        "(c) em = xmd − xm (controller)",
        |c| c.em,
        Unit::Length,
    ),
];

/// The torques applied.
const TORQUES: [PanelSpec; 2] = [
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
];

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
    let figs: [(&str, &[PanelSpec], &str); 2] = [
        (COMPARISON_FIGURES[0], &ERRORS, "Errors"),
        (COMPARISON_FIGURES[1], &TORQUES, "Applied torques"),
    ];
    let mut written = Vec::new();
    for (file, what, heading) in figs {
        let path = dir.join(file);
        let (ps, x) = panels(a, b, labels, what);
        let heading = format!("{heading}: {} vs {} — {title}", labels[0], labels[1]);
        draw(&path, &heading, &ps, x).map_err(|message| AnalysisError::Plot {
            figure: file.to_string(),
            message,
        })?;
        written.push(path);
    }
    Ok(written)
}
