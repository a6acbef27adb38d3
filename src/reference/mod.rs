//! The book's reference pages, generated from the code: the command lines (clap), the
//! scenario keys ([`msr_shared::keys`] and the configuration types), the fault catalogue,
//! the exit codes (their enums), the MCAP topics and schemas, and the scenario's JSON
//! Schema. `msr-hil docs generate` writes them to `docs/src/reference/`; `msr-hil docs
//! check` (run by the tests) fails, naming the page and this command, when a committed
//! page differs from what the code generates.
//!
//! Every page is deterministic: help text is laid out at a fixed width, never the
//! terminal's, and nothing depends on the time, the machine or the build's features
//! beyond the default ones.

mod cli;
mod config;
mod exits;
mod faults;
mod mcap;

pub use exits::ExitTable;

use std::path::Path;

/// The folder of the generated pages, relative to the repository root.
pub const DIR: &str = "docs/src/reference";

/// The command that regenerates the pages, as the check names it.
pub const REGENERATE: &str = "cargo run --release -- docs generate";

/// The width help text is laid out at on the pages.
pub const HELP_WIDTH: usize = 100;

/// What the generator needs from the binaries: their command lines and exit codes.
pub struct Sources {
    /// `msr-hil`'s command line.
    pub msr_hil: clap::Command,
    /// `plant-daemon`'s command line.
    pub plant_daemon: clap::Command,
    /// `controller`'s command line.
    pub controller: clap::Command,
    /// The exit codes of the three binaries.
    pub exits: Vec<ExitTable>,
}

/// One generated page: its file name in [`DIR`] and its text.
pub struct Page {
    /// File name.
    pub name: &'static str,
    /// Contents.
    pub text: String,
}

/// Every generated page.
pub fn pages(src: Sources) -> Vec<Page> {
    vec![
        Page {
            name: "msr-hil.md",
            text: cli::page("msr-hil", src.msr_hil),
        },
        Page {
            name: "plant-daemon.md",
            text: cli::page("plant-daemon", src.plant_daemon),
        },
        Page {
            name: "controller.md",
            text: cli::page("controller", src.controller),
        },
        Page {
            name: "configuration.md",
            text: config::page(),
        },
        Page {
            name: "fault-catalogue.md",
            text: faults::page(),
        },
        Page {
            name: "exit-codes.md",
            text: exits::page(&src.exits),
        },
        Page {
            name: "mcap.md",
            text: mcap::page(),
        },
        Page {
            name: "scenario.schema.json",
            text: schema_text(),
        },
    ]
}

/// The scenario's JSON Schema, pretty-printed, with a final newline.
pub fn schema_text() -> String {
    let schema = msr_shared::schema::scenario_schema();
    let mut s = serde_json::to_string_pretty(&schema).unwrap_or_else(|e| format!("{e}"));
    s.push('\n');
    s
}

/// The header every generated Markdown page starts with.
fn generated_note() -> String {
    format!("<!-- Generated from the code by `{REGENERATE}`: do not edit by hand. -->\n\n")
}

/// Writes every page into `dir` (created if missing).
pub fn write(pages: &[Page], dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    for p in pages {
        std::fs::write(dir.join(p.name), &p.text)?;
    }
    Ok(())
}

/// The pages in `dir` that differ from `pages` (missing ones included), each with the
/// first line that differs.
pub fn check(pages: &[Page], dir: &Path) -> Vec<String> {
    let mut stale = Vec::new();
    for p in pages {
        let path = dir.join(p.name);
        match std::fs::read_to_string(&path) {
            Err(e) => stale.push(format!("{}: cannot read it ({e})", path.display())),
            Ok(text) if text != p.text => {
                let first = text
                    .lines()
                    .zip(p.text.lines())
                    .position(|(a, b)| a != b)
                    .unwrap_or_else(|| text.lines().count().min(p.text.lines().count()));
                let want = p.text.lines().nth(first).unwrap_or("(end of page)");
                let got = text.lines().nth(first).unwrap_or("(end of page)");
                stale.push(format!(
                    "{}: differs from the code at line {}:\n    committed: {got}\n    generated: {want}",
                    path.display(),
                    first + 1
                ));
            }
            Ok(_) => {}
        }
    }
    stale
}

/// A Markdown table cell: no newlines, `|` escaped.
fn cell(s: &str) -> String {
    s.replace('\n', " ").replace('|', "\\|").trim().to_string()
}
