//! Run analysis: summary, report and figures computed from recorded data.
//!
//! Everything here is computed from an [`Analysis`]: the bounded state an [`Analyzer`]
//! keeps while it takes the run's messages one at a time ([`stream`]). `msr-hil run`
//! feeds it the messages as the recorder writes them, `msr-hil report RUN.mcap` the
//! messages of the file as it reads them; the result depends only on each topic's own
//! order, so both produce the same outputs, in memory that does not grow with the run:
//!
//! * [`Summary`] (`summary.json`): the numbers of the run in SI units;
//! * [`report_markdown`] (`report.md`): the summary as tables, side by side with the
//!   paper's reported steady-state errors, the latency table and the figure list;
//! * [`write_figures`] (`figures/*.png`): the paper's Figs. 4–12 and a latency histogram.

pub mod compare;
pub mod degraded;
mod envelope;
pub mod figures;
mod first_seen;
pub mod junit;
mod latencies;
pub mod non_finite;
pub mod overlay;
pub mod page_faults;
pub mod paper;
pub mod report;
mod series;
pub mod side_by_side;
pub mod stream;
pub mod summary;
mod text;

pub use figures::{FIGURES, FigureInfo, write_figures};
pub use page_faults::LoopPageFaults;
pub use report::report_markdown;
pub use stream::{Analysis, Analyzer};
pub use summary::{LatencyStats, LatencySummary, Summary, TopicCounts};

use std::path::{Path, PathBuf};

/// Length of the steady-state window at the end of the run, s.
pub const STEADY_WINDOW_S: f64 = 2.0;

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
    /// Every plant truth of the run has a plant time that is not finite (NaN or
    /// infinite): nothing can be placed in time.
    #[error(
        "the run's plant truth has no usable plant time: /msr/plant.time_s is not finite (NaN or infinite) in all {messages} of its messages; nothing to analyse"
    )]
    NoPlantTime {
        /// Plant truths whose plant time is not finite.
        messages: u64,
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

/// Analyses a run file as it reads it ([`crate::recording::mcap_io::reader::stream_run`]), in memory
/// bounded by one chunk and the [`Analysis`], whatever the run's length. The scenario
/// metadata record must come before the first message (the recorder writes it first).
pub fn analyse_file(path: &Path) -> Result<Analysis, crate::recording::mcap_io::McapReadError> {
    use crate::recording::mcap_io::{McapReadError, MetadataMap, SCENARIO_METADATA, reader};
    struct Sink<'p> {
        path: &'p Path,
        metadata: MetadataMap,
        analyzer: Option<Analyzer>,
    }
    impl Sink<'_> {
        fn analyzer(&mut self) -> Result<&mut Analyzer, McapReadError> {
            if self.analyzer.is_none() {
                let sc = reader::scenario_from_metadata(&self.metadata, self.path)?;
                self.analyzer = Some(Analyzer::new(sc));
            }
            Ok(self.analyzer.as_mut().expect("just made"))
        }
    }
    impl reader::RunSink for Sink<'_> {
        fn metadata(
            &mut self,
            name: String,
            entries: std::collections::BTreeMap<String, String>,
        ) -> Result<(), McapReadError> {
            if self.analyzer.is_some() && name == SCENARIO_METADATA {
                return Err(McapReadError::ScenarioAfterMessages {
                    path: self.path.to_path_buf(),
                });
            }
            self.metadata.insert(name, entries);
            Ok(())
        }

        fn message(
            &mut self,
            m: crate::recording::run_data::Message<'_>,
        ) -> Result<(), McapReadError> {
            self.analyzer()?.push(m);
            Ok(())
        }
    }
    let mut sink = Sink {
        path,
        metadata: MetadataMap::new(),
        analyzer: None,
    };
    reader::stream_run(path, &mut sink)?;
    // A file without messages still gets its (empty) analysis.
    sink.analyzer()?;
    Ok(sink.analyzer.take().expect("made above").finish())
}

/// Writes `bytes` to `path`; on failure removes what was written (a summary cut short
/// by a full disk must not look like one).
fn write_file(path: &Path, bytes: &[u8]) -> Result<(), AnalysisError> {
    std::fs::write(path, bytes).map_err(|source| {
        let _ = std::fs::remove_file(path);
        AnalysisError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

/// The outputs of [`write_outputs`].
#[derive(Debug)]
pub struct Outputs {
    /// The summary (also in `summary.json` unless `summary_failed`).
    pub summary: Summary,
    /// Whether `summary.json` could not be written (its error is in `failed`).
    pub summary_failed: bool,
    /// The files that could not be written, each with its error; every file is tried.
    pub failed: Vec<AnalysisError>,
}

/// Computes the summary of `analysis` and writes `summary.json` (pretty-printed),
/// `report.md` and `figures/*.png` into `out_dir` (created if missing). Fails only when
/// there is no summary; files that cannot be written are listed in
/// [`Outputs::failed`] (and removed, not left cut short).
pub fn write_outputs(
    analysis: &Analysis,
    out_dir: &Path,
    on_phase: &mut dyn FnMut(&'static str),
) -> Result<Outputs, AnalysisError> {
    let summary = Summary::from_analysis(analysis)?;
    let plot = figures::PlotData::from_analysis(analysis).with_summary(&summary);
    on_phase("summary");
    let mut failed = Vec::new();
    if let Err(source) = std::fs::create_dir_all(out_dir) {
        failed.push(AnalysisError::Io {
            path: out_dir.to_path_buf(),
            source,
        });
        return Ok(Outputs {
            summary,
            summary_failed: true,
            failed,
        });
    }
    let mut json = summary.to_json_pretty()?;
    json.push('\n');
    let summary_failed = match write_file(&out_dir.join(SUMMARY_FILE), json.as_bytes()) {
        Ok(()) => false,
        Err(e) => {
            failed.push(e);
            true
        }
    };
    if let Err(e) = write_file(
        &out_dir.join(REPORT_FILE),
        report_markdown(&summary).as_bytes(),
    ) {
        failed.push(e);
    }
    on_phase("summary and report files");
    if let Err(e) = figures::write_figures_of(plot, &out_dir.join(FIGURES_DIR)) {
        failed.push(e);
    }
    on_phase("figures");
    Ok(Outputs {
        summary,
        summary_failed,
        failed,
    })
}

#[cfg(test)]
pub(crate) mod testdata;
#[cfg(test)]
mod tests;
