//! Run analysis: summary, report and figures computed from recorded data.
//!
//! Everything here reads a [`RunData`] only, so `msr-hil run` (straight after the run)
//! and `msr-hil report RUN.mcap` (from the file) produce the same outputs:
//!
//! * [`Summary`] (`summary.json`): the numbers of the run in SI units;
//! * [`report_markdown`] (`report.md`): the summary as tables, side by side with the
//!   paper's reported steady-state errors, the latency table and the figure list;
//! * [`write_figures`] (`figures/*.png`): the paper's Figs. 4–12 and a latency histogram.

pub mod compare;
pub mod figures;
pub mod report;
mod series;
pub mod summary;

pub use figures::{FIGURES, FigureInfo, write_figures};
pub use report::report_markdown;
pub use summary::{LatencyStats, LatencySummary, Summary, TopicCounts};

use crate::run_data::RunData;
use std::path::{Path, PathBuf};

/// File name of the summary inside the output folder.
pub const SUMMARY_FILE: &str = "summary.json";
/// File name of the Markdown report inside the output folder.
pub const REPORT_FILE: &str = "report.md";
/// Folder of the figures inside the output folder.
pub const FIGURES_DIR: &str = "figures";

/// Why an analysis step failed.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// The run carries no resolved scenario (the MCAP metadata record is missing).
    #[error(
        "the run has no scenario: the resolved scenario metadata is missing from the recording"
    )]
    MissingScenario,
    /// A topic the analysis needs holds no message.
    #[error("the run has no {what}: nothing to analyse")]
    MissingData {
        /// What is missing, e.g. "plant truth (/msr/plant)".
        what: &'static str,
    },
    /// A file or folder could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The summary could not be serialised.
    #[error("cannot serialise the summary: {0}")]
    Json(#[from] serde_json::Error),
    /// The embedded font could not be registered with plotters.
    #[error("cannot register the embedded plot font")]
    Font,
    /// Drawing a figure failed.
    #[error("cannot draw {figure}: {message}")]
    Plot {
        /// The figure's file name.
        figure: String,
        /// What the plotting library reported.
        message: String,
    },
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), AnalysisError> {
    std::fs::write(path, bytes).map_err(|source| AnalysisError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Computes the summary of `run` and writes `summary.json` (pretty-printed), `report.md`
/// and `figures/*.png` into `out_dir` (created if missing). Returns the summary.
pub fn write_outputs(
    run: &RunData,
    out_dir: &Path,
    on_phase: &mut dyn FnMut(&'static str),
) -> Result<Summary, AnalysisError> {
    // The series and latency histograms serve both; then the summary and the figures'
    // data are independent, computed at the same time.
    let sc = run
        .scenario
        .as_ref()
        .ok_or(AnalysisError::MissingScenario)?;
    let series = series::RunSeries::new(run, sc.controller.xmd, sc.controller.xrd2);
    let latencies = summary::Latencies::from_run(run);
    let (summary, plot) = std::thread::scope(|scope| {
        let plot = scope.spawn(|| figures::PlotData::from_parts(run, &series, latencies.clone()));
        let summary = Summary::from_parts(run, &series, &latencies);
        (summary, plot.join())
    });
    let summary = summary?;
    let plot = plot
        .map_err(|_| AnalysisError::Plot {
            figure: "(the plot data thread)".into(),
            message: "panicked".into(),
        })?
        .with_summary(&summary);
    on_phase("summary");
    std::fs::create_dir_all(out_dir).map_err(|source| AnalysisError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut json = summary.to_json_pretty()?;
    json.push('\n');
    write_file(&out_dir.join(SUMMARY_FILE), json.as_bytes())?;
    write_file(
        &out_dir.join(REPORT_FILE),
        report_markdown(&summary).as_bytes(),
    )?;
    on_phase("summary and report files");
    figures::write_figures_of(plot, &out_dir.join(FIGURES_DIR))?;
    on_phase("figures");
    Ok(summary)
}

#[cfg(test)]
pub(crate) mod testdata;
#[cfg(test)]
mod tests;
