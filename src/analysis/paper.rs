//! Whether a run reproduces the paper: its steady-state errors next to the values Dupree
//! et al. (2008) report, each with what agrees, what does not and why, derived from the
//! run's own numbers (the ratio to the paper's value, whether the error still shrinks over
//! the steady-state window) and linked to the section of the model's documentation that
//! explains it.

use super::summary::Summary;
use msr_shared::config::LawKind;
use msr_shared::constants::{PAPER_EM_M, PAPER_ER1_M, PAPER_ER2_M};

/// Where the model's documentation lives, relative to the repository root: every link
/// of the comparison starts here (change it here when the documentation moves).
pub const MODEL_DOC: &str = "docs/model.md";

/// A section of [`MODEL_DOC`] the comparison points to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Section {
    /// Its number, as the text names it, e.g. `§5`.
    pub number: &'static str,
    /// What it explains, in a few words.
    pub title: &'static str,
    /// Its anchor inside [`MODEL_DOC`] (the heading as GitHub and mdBook make it).
    pub anchor: &'static str,
}

impl Section {
    /// The link: [`MODEL_DOC`]`#anchor`.
    pub fn link(&self) -> String {
        format!("{MODEL_DOC}#{}", self.anchor)
    }

    /// For a terminal: `docs/model.md §5, "why er2 converges slowly"`.
    pub fn text(&self) -> String {
        format!("{MODEL_DOC} {}, \"{}\"", self.number, self.title)
    }

    /// For Markdown: a link named by the section.
    pub fn markdown(&self) -> String {
        format!(
            "[{MODEL_DOC} {}: {}]({})",
            self.number,
            self.title,
            self.link()
        )
    }
}

/// Why er2 converges slowly on the paper's gains (a quasi-static residual removed at a
/// rate ∝ b²).
pub const WHY_ER2_SLOW: Section = Section {
    number: "§5",
    title: "why er2 converges slowly",
    anchor: "5-analysis-the-papers-gains-on-the-papers-model",
};

/// Why the paper's steady |er1| = 0.212 mm cannot hold in a model-matched plant.
pub const WHY_ER1_VANISHES: Section = Section {
    number: "§6, decision 11",
    title: "the paper's 0.212 mm is Yd·θ̂dk, not er1",
    anchor: "6-decisions-the-paper-leaves-them-open",
};

/// How the paper's gains damp the mass in contact (its slow modes).
pub const CONTACT_DAMPING: Section = Section {
    number: "§5",
    title: "in contact, the paper's gains leave the mass almost undamped",
    anchor: "5-analysis-the-papers-gains-on-the-papers-model",
};

/// A run's error and the paper's agree when they are within this factor of each other
/// (the same order of magnitude: the paper gives one figure per error, of one run on a
/// real robot).
pub const AGREE_FACTOR: f64 = 3.0;

/// The mean |e| of the second half of the steady window against the first: changed by
/// less than this fraction, the error has settled.
pub const SETTLED_CHANGE: f64 = 0.2;

/// The contact the paper's steady state has: the mass pushed throughout the window.
pub const STEADY_CONTACT: f64 = 0.99;

/// How one error compares with the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Within [`AGREE_FACTOR`] of the paper's value (or below it where smaller is what
    /// the paper reports as good).
    Agrees,
    /// Differs from the paper's value, as the model explains.
    DiffersAsExplained,
    /// Differs, and the model does not explain it.
    Differs,
}

impl Outcome {
    /// One word for the table.
    pub fn word(self) -> &'static str {
        match self {
            Self::Agrees => "agrees",
            Self::DiffersAsExplained => "differs, as the model explains",
            Self::Differs => "DIFFERS",
        }
    }
}

/// How an error evolved over the steady-state window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trend {
    /// Mean |e| changed by less than [`SETTLED_CHANGE`].
    Settled(f64),
    /// Mean |e| fell by more.
    Shrinking(f64),
    /// Mean |e| grew by more.
    Growing(f64),
}

impl Trend {
    /// From the mean |e| of the window's two halves.
    pub fn of(halves: [f64; 2]) -> Option<Self> {
        let [a, b] = halves;
        if !(a.is_finite() && b.is_finite() && a > 0.0) {
            return None;
        }
        let change = b / a - 1.0;
        Some(if change.abs() < SETTLED_CHANGE {
            Trend::Settled(change)
        } else if change < 0.0 {
            Trend::Shrinking(change)
        } else {
            Trend::Growing(change)
        })
    }

    /// `settled (mean |er2| +1 % from the first 1 s of the window to the last 1 s)`.
    fn text(self, name: &str, half_s: f64) -> String {
        let (word, change) = match self {
            Trend::Settled(c) => ("settled", c),
            Trend::Shrinking(c) => ("still shrinking", c),
            Trend::Growing(c) => ("GROWING", c),
        };
        let half = msr_shared::clock::secs_text(half_s);
        format!(
            "{word} (mean |{name}| {:+.0} % from the first {half} s of the window to the last \
             {half} s)",
            100.0 * change
        )
    }
}

/// One error of the run against the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorComparison {
    /// `er1`, `er2` or `em`.
    pub name: &'static str,
    /// The run's peak |e| over the steady-state window, m.
    pub run_m: Option<f64>,
    /// The paper's value, m.
    pub paper_m: f64,
    /// How they compare.
    pub outcome: Outcome,
    /// What that means, from the numbers: the ratio, the trend, the reason.
    pub why: String,
    /// The section that explains it, if one does.
    pub section: Option<Section>,
}

/// The run against the paper.
#[derive(Debug, Clone, PartialEq)]
pub enum Comparison {
    /// The run's steady state is not the paper's kind: why (no error is compared).
    NotComparable(String),
    /// Each error: er1, er2, em.
    Errors(Vec<ErrorComparison>),
}

/// `18× smaller than`, `3.5× larger than`, `1.3× (within a factor of 3 of)`.
fn relation(r: f64) -> String {
    if r < 1.0 / AGREE_FACTOR {
        format!("{:.0}× smaller than the paper's", 1.0 / r)
    } else if r > AGREE_FACTOR {
        format!("{r:.1}× the paper's")
    } else {
        format!("{r:.2}× the paper's, within a factor of {AGREE_FACTOR:.0}")
    }
}

impl Comparison {
    /// Compares the run's steady state with the paper's, from the summary's numbers.
    pub fn of(s: &Summary) -> Comparison {
        if let Some(note) = &s.steady_state_note {
            return Comparison::NotComparable(format!("no steady state to compare: {note}"));
        }
        if let Some(k) = LawKind::from_name(&s.controller)
            && k != LawKind::Adaptive
        {
            return Comparison::NotComparable(format!(
                "the paper's values are of its adaptive law; this run's law is {}",
                k.name()
            ));
        }
        if s.contact_fraction_last_2s < STEADY_CONTACT {
            return Comparison::NotComparable(format!(
                "the paper's steady state holds the mass in contact; this run's was in \
                 contact {:.0} % of the window (the mass bounces: no steady contact)",
                100.0 * s.contact_fraction_last_2s
            ));
        }
        let half_s = 0.5 * (s.duration_s.min(super::STEADY_WINDOW_S));
        let h = &s.steady_halves_m;
        Comparison::Errors(vec![
            er1(s.er1_peak_m, s.yd_theta_dk_final_m),
            er2(s.er2_peak_m, h.er2.and_then(Trend::of), half_s),
            em(s.em_peak_m, h.em.and_then(Trend::of), half_s),
        ])
    }

    /// The comparison for a terminal: one indented line per error (or the reason there
    /// is none).
    pub fn lines(&self) -> Vec<String> {
        match self {
            Comparison::NotComparable(why) => vec![format!("  not compared with the paper: {why}")],
            Comparison::Errors(list) => list
                .iter()
                .map(|e| {
                    let see = e
                        .section
                        .map(|s| format!(" (see {})", s.text()))
                        .unwrap_or_default();
                    format!("  |{}| {}: {}{see}", e.name, e.outcome.word(), e.why)
                })
                .collect(),
        }
    }

    /// The comparison for `report.md`: a list, each with its link.
    pub fn markdown(&self) -> String {
        match self {
            Comparison::NotComparable(why) => format!("Not compared with the paper: {why}.\n"),
            Comparison::Errors(list) => {
                let mut o = String::new();
                for e in list {
                    let see = e
                        .section
                        .map(|s| format!(" See {}.", s.markdown()))
                        .unwrap_or_default();
                    o.push_str(&format!(
                        "- **\\|{}\\| {}**: {}.{see}\n",
                        e.name,
                        e.outcome.word(),
                        e.why
                    ));
                }
                o
            }
        }
    }
}

fn missing(name: &'static str, paper_m: f64) -> ErrorComparison {
    ErrorComparison {
        name,
        run_m: None,
        paper_m,
        outcome: Outcome::Differs,
        why: "no samples in the steady-state window".into(),
        section: None,
    }
}

/// er1: the model says it goes to 0 in a model-matched plant, and the paper's figure is
/// the size of Yd·θ̂dk.
fn er1(peak: Option<f64>, yd_theta: Option<f64>) -> ErrorComparison {
    let Some(v) = peak else {
        return missing("er1", PAPER_ER1_M);
    };
    let r = v / PAPER_ER1_M;
    let yd = yd_theta
        .map(|y| format!(" (here {:.3} mm)", y * 1e3))
        .unwrap_or_default();
    let (outcome, why) = if r < 1.0 / AGREE_FACTOR {
        (
            Outcome::DiffersAsExplained,
            format!(
                "{}, as expected: in a model-matched plant er1 → 0; the paper attributes its \
                 0.212 mm to Yd·θ̂dk, which in this model is the contact penetration built \
                 into xrd1{yd}, not a tracking error",
                relation(r)
            ),
        )
    } else if r <= AGREE_FACTOR {
        (
            Outcome::Agrees,
            format!(
                "{}; a model-matched plant would drive er1 towards 0, so something this run \
                 has (saturation, timing, a changed plant) holds it there",
                relation(r)
            ),
        )
    } else {
        (
            Outcome::Differs,
            format!(
                "{}: larger than the paper's, where a model-matched plant drives er1 → 0",
                relation(r)
            ),
        )
    };
    ErrorComparison {
        name: "er1",
        run_m: Some(v),
        paper_m: PAPER_ER1_M,
        outcome,
        why,
        section: Some(WHY_ER1_VANISHES),
    }
}

/// er2: a quasi-static residual that adaptation removes slowly on the paper's gains.
fn er2(peak: Option<f64>, trend: Option<Trend>, half_s: f64) -> ErrorComparison {
    let Some(v) = peak else {
        return missing("er2", PAPER_ER2_M);
    };
    let r = v / PAPER_ER2_M;
    let trend_text = trend
        .map(|t| format!("; {}", t.text("er2", half_s)))
        .unwrap_or_default();
    let (outcome, why, section) = if r <= AGREE_FACTOR {
        (
            Outcome::Agrees,
            format!("{}{trend_text}", relation(r)),
            None,
        )
    } else if matches!(trend, Some(Trend::Growing(_))) {
        (
            Outcome::Differs,
            format!(
                "{}{trend_text}: not the slow convergence of the paper's gains",
                relation(r)
            ),
            Some(WHY_ER2_SLOW),
        )
    } else {
        (
            Outcome::DiffersAsExplained,
            format!(
                "{}{trend_text}: on the paper's gains er2 keeps a quasi-static residual of \
                 tens of µm that adaptation removes only at a rate ∝ b², b ≈ −0.005, far \
                 slower than the run",
                relation(r)
            ),
            Some(WHY_ER2_SLOW),
        )
    };
    ErrorComparison {
        name: "er2",
        run_m: Some(v),
        paper_m: PAPER_ER2_M,
        outcome,
        why,
        section,
    }
}

/// em: the mass settles slowly in contact on the paper's gains.
fn em(peak: Option<f64>, trend: Option<Trend>, half_s: f64) -> ErrorComparison {
    let Some(v) = peak else {
        return missing("em", PAPER_EM_M);
    };
    let r = v / PAPER_EM_M;
    let trend_text = trend
        .map(|t| format!("; {}", t.text("em", half_s)))
        .unwrap_or_default();
    let (outcome, why, section) = if r <= AGREE_FACTOR {
        (
            Outcome::Agrees,
            format!("{}{trend_text}", relation(r)),
            None,
        )
    } else if matches!(trend, Some(Trend::Shrinking(_))) {
        (
            Outcome::DiffersAsExplained,
            format!(
                "{}{trend_text}: not settled yet, the paper's gains damp the mass in contact \
                 slowly and a longer --duration lets it settle further",
                relation(r)
            ),
            Some(CONTACT_DAMPING),
        )
    } else {
        (
            Outcome::Differs,
            format!("{}{trend_text}", relation(r)),
            Some(CONTACT_DAMPING),
        )
    };
    ErrorComparison {
        name: "em",
        run_m: Some(v),
        paper_m: PAPER_EM_M,
        outcome,
        why,
        section,
    }
}
