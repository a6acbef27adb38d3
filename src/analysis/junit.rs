//! JUnit XML, the report format CI systems read (GitHub Actions' test reporters, GitLab,
//! Jenkins): `msr-hil faults --junit FILE` writes one test case per campaign entry,
//! `msr-hil run --junit FILE` one per check of the run.
//!
//! The shape is the common one (Jenkins' and Ant's schema, which junitparser and the CI
//! readers take): `<testsuites>` holding one `<testsuite>`, each `<testcase>` passed,
//! failed (`<failure message=… type=…>` with the evidence as its text) or skipped, its
//! evidence also in `<system-out>`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A JUnit file that cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum JunitError {
    /// The path is a folder.
    #[error("--junit {}: is a folder; give a file name, e.g. {}", .0.display(), .0.join("junit.xml").display())]
    Folder(PathBuf),
    /// The file's folder cannot be made: a file stands where a folder on its path
    /// would be.
    #[error("--junit {}: {} is a file, not a folder: the JUnit file's folder cannot be made there", .path.display(), .blocker.display())]
    NotAFolder {
        /// The file.
        path: PathBuf,
        /// The file standing in the way.
        blocker: PathBuf,
    },
    /// Writing failed.
    #[error("cannot write the JUnit file {}: {source}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Checks, before any work, that a suite can be written to `path`: not a folder, and its
/// folder either there or one that can be made (no file stands on its path). A folder not
/// there yet (`--junit ci/run.xml --out ci`: the run makes it) is made when the suite is
/// written ([`Suite::write`]).
pub fn check_file(path: &Path) -> Result<(), JunitError> {
    if path.is_dir() {
        return Err(JunitError::Folder(path.to_path_buf()));
    }
    let blocker = path
        .ancestors()
        .skip(1)
        .filter(|a| !a.as_os_str().is_empty())
        .find(|a| a.exists())
        .filter(|a| !a.is_dir());
    if let Some(b) = blocker {
        return Err(JunitError::NotAFolder {
            path: path.to_path_buf(),
            blocker: b.to_path_buf(),
        });
    }
    Ok(())
}

/// How a test case came out.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// As expected.
    Passed,
    /// Not as expected: a one-line message and its kind (`type`).
    Failed {
        /// One line: what was expected and what happened.
        message: String,
        /// The kind of failure, e.g. `unexpected-response`, `data-missing`.
        kind: String,
    },
    /// Not run, and why.
    Skipped(String),
}

/// One test case.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    /// Its name (a fault kind, a check).
    pub name: String,
    /// Its group, dotted (`msr-hil.faults.sensor`).
    pub classname: String,
    /// Seconds it took.
    pub time_s: f64,
    /// How it came out.
    pub outcome: Outcome,
    /// The evidence: what was measured, as text.
    pub evidence: String,
}

/// A suite of cases, written as one JUnit document.
#[derive(Debug, Clone, PartialEq)]
pub struct Suite {
    /// The suite's name (`msr-hil faults`, `msr-hil run paper`).
    pub name: String,
    /// When it started, ISO 8601 (UTC).
    pub timestamp: String,
    /// Its cases, in order.
    pub cases: Vec<Case>,
}

impl Suite {
    /// Cases that failed.
    pub fn failures(&self) -> usize {
        self.cases
            .iter()
            .filter(|c| matches!(c.outcome, Outcome::Failed { .. }))
            .count()
    }

    /// Cases that were skipped.
    pub fn skipped(&self) -> usize {
        self.cases
            .iter()
            .filter(|c| matches!(c.outcome, Outcome::Skipped(_)))
            .count()
    }

    /// Writes the JUnit XML document to `path`, making its folder if it is not there.
    pub fn write(&self, path: &Path) -> Result<(), JunitError> {
        let err = |source| JunitError::Write {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        std::fs::write(path, self.xml()).map_err(err)
    }

    /// The JUnit XML document.
    pub fn xml(&self) -> String {
        let time: f64 = self.cases.iter().map(|c| c.time_s).sum();
        let (n, f, s) = (self.cases.len(), self.failures(), self.skipped());
        let mut o = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        let _ = writeln!(
            o,
            "<testsuites name=\"{}\" tests=\"{n}\" failures=\"{f}\" errors=\"0\" skipped=\"{s}\" time=\"{time:.3}\">",
            esc(&self.name)
        );
        let _ = writeln!(
            o,
            "  <testsuite name=\"{}\" tests=\"{n}\" failures=\"{f}\" errors=\"0\" skipped=\"{s}\" time=\"{time:.3}\" timestamp=\"{}\">",
            esc(&self.name),
            esc(&self.timestamp)
        );
        for c in &self.cases {
            let _ = write!(
                o,
                "    <testcase name=\"{}\" classname=\"{}\" time=\"{:.3}\">",
                esc(&c.name),
                esc(&c.classname),
                c.time_s
            );
            match &c.outcome {
                Outcome::Passed => {}
                Outcome::Failed { message, kind } => {
                    let _ = write!(
                        o,
                        "\n      <failure message=\"{}\" type=\"{}\">{}</failure>",
                        esc(message),
                        esc(kind),
                        esc(&c.evidence)
                    );
                }
                Outcome::Skipped(why) => {
                    let _ = write!(o, "\n      <skipped message=\"{}\"/>", esc(why));
                }
            }
            if !c.evidence.is_empty() {
                let _ = write!(o, "\n      <system-out>{}</system-out>", esc(&c.evidence));
            }
            if c.outcome != Outcome::Passed || !c.evidence.is_empty() {
                o.push_str("\n    ");
            }
            o.push_str("</testcase>\n");
        }
        o.push_str("  </testsuite>\n</testsuites>\n");
        o
    }
}

/// `s` escaped for XML text and attribute values; characters XML 1.0 does not allow
/// (control characters other than tab, newline and carriage return) are dropped.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            '\t' | '\n' | '\r' => o.push(ch),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => {}
            c => o.push(c),
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn suite() -> Suite {
        Suite {
            name: "msr-hil faults".into(),
            timestamp: "2026-12-24T06:00:00Z".into(),
            cases: vec![
                Case {
                    name: "lvdt-open".into(),
                    classname: "msr-hil.faults.sensor".into(),
                    time_s: 2.5,
                    outcome: Outcome::Passed,
                    evidence: "safe stop invalid-input after 3 cycles".into(),
                },
                Case {
                    name: "amp-trip <&\"'>".into(),
                    classname: "msr-hil.faults.amplifier".into(),
                    time_s: 1.25,
                    outcome: Outcome::Failed {
                        message: "expected a safe stop, it rode through".into(),
                        kind: "unexpected-response".into(),
                    },
                    evidence: "peak force 923.3 N\u{1}".into(),
                },
                Case {
                    name: "network-outage".into(),
                    classname: "msr-hil.faults.network".into(),
                    time_s: 0.0,
                    outcome: Outcome::Skipped("needs --rt".into()),
                    evidence: String::new(),
                },
            ],
        }
    }

    #[test]
    fn counts_escapes_and_outcomes_are_written() {
        let x = suite().xml();
        assert!(
            x.contains("tests=\"3\" failures=\"1\" errors=\"0\" skipped=\"1\" time=\"3.750\""),
            "{x}"
        );
        assert!(
            x.contains("name=\"amp-trip &lt;&amp;&quot;&apos;&gt;\""),
            "{x}"
        );
        assert!(x.contains("<failure message=\"expected a safe stop, it rode through\" type=\"unexpected-response\">peak force 923.3 N</failure>"), "{x}");
        assert!(x.contains("<skipped message=\"needs --rt\"/>"), "{x}");
        assert!(!x.contains('\u{1}'));
        assert!(x.contains("<testcase name=\"lvdt-open\" classname=\"msr-hil.faults.sensor\" time=\"2.500\">\n      <system-out>safe stop invalid-input after 3 cycles</system-out>\n    </testcase>"), "{x}");
    }

    /// A file in a folder not made yet (`--junit ci/run.xml --out ci`: the run makes
    /// it) is taken, and writing makes the folder; a file standing where a folder of the
    /// path would be is refused, naming it.
    #[test]
    fn a_file_in_a_folder_not_made_yet_is_taken_and_written() {
        let dir = msr_testkit::temp_dir::TempDir::new("junit-folder").expect("temp dir");
        let path = dir.path().join("ci/nested/run.xml");
        check_file(&path).expect("a folder that can be made");
        suite().write(&path).expect("written, its folder made");
        assert!(std::fs::read_to_string(&path).unwrap().starts_with("<?xml"));
        let file = dir.path().join("plain");
        std::fs::write(&file, "x").unwrap();
        let e = check_file(&file.join("run.xml")).unwrap_err().to_string();
        assert!(e.contains("is a file, not a folder"), "{e}");
        assert!(matches!(check_file(dir.path()), Err(JunitError::Folder(_))));
    }
}
