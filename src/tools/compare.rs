//! `msr-hil compare RUN_A RUN_B`: two finished runs side by side. Every figure of each
//! run's summary.json, with the difference B − A where it is a number, and what each run's
//! configuration overrides were; and the paper's figures with both runs overlaid, drawn
//! from each run's run.mcap into `--out`.

/// Prints a line to stdout, ignoring a closed pipe (`| head`) instead of panicking.
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

use anyhow::{Context, bail};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The table's file inside the output folder.
pub const TABLE_FILE: &str = "compare.md";

/// Command line of `msr-hil compare`.
#[derive(Debug, clap::Args)]
pub struct CompareCli {
    /// The first run's folder (or its run.mcap).
    pub run_a: PathBuf,
    /// The second run's folder (or its run.mcap).
    pub run_b: PathBuf,
    /// Output folder for compare.md and the overlaid figures [default:
    /// compare-<A>-vs-<B> beside the first run's folder]. A folder that already holds
    /// files is refused unless --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write into an output folder that already holds files (replacing what is in it).
    #[arg(long)]
    pub force: bool,
}

/// A finished run folder: its summary and recording.
struct RunFolder {
    dir: PathBuf,
    summary: Value,
}

impl RunFolder {
    /// Opens `path` (a run folder, or its run.mcap) as a finished run: one whose
    /// recording and summary.json are there.
    fn open(path: &Path, which: &str) -> anyhow::Result<Self> {
        let dir = if path.is_file() {
            path.parent().unwrap_or(Path::new(".")).to_path_buf()
        } else {
            path.to_path_buf()
        };
        if !dir.is_dir() {
            bail!("{which} {}: no such run folder", path.display());
        }
        let summary_path = dir.join(crate::analysis::SUMMARY_FILE);
        let mcap = dir.join("run.mcap");
        if !summary_path.is_file() || !mcap.is_file() {
            let why = if dir.join(crate::machine::run::UNFINISHED_DIR).exists() {
                "the run did not finish (its summary is still in .unfinished/): \
                 `msr-hil recover` or `msr-hil report` finishes it"
            } else if mcap.is_file() {
                "it has run.mcap but no summary.json: `msr-hil report` writes it"
            } else {
                "it has no run.mcap and summary.json: not a run folder, or a run that \
                 never recorded"
            };
            bail!("{which} {}: not a finished run: {why}", dir.display());
        }
        let text = std::fs::read_to_string(&summary_path)
            .with_context(|| format!("cannot read {}", summary_path.display()))?;
        let summary: Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not valid JSON", summary_path.display()))?;
        Ok(Self { dir, summary })
    }

    /// The folder's name, for column heads and the default output folder.
    fn name(&self) -> String {
        self.dir
            .canonicalize()
            .unwrap_or_else(|_| self.dir.clone())
            .file_name()
            .map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned())
    }
}

/// Every leaf of a JSON value as `dotted.path[i]` → value, in document order.
fn leaves(v: &Value, prefix: &str, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(x, &p, out);
            }
        }
        Value::Array(a) if !a.is_empty() => {
            for (i, x) in a.iter().enumerate() {
                leaves(x, &format!("{prefix}[{i}]"), out);
            }
        }
        _ => out.push((prefix.to_string(), v.clone())),
    }
}

fn cell(v: Option<&Value>) -> String {
    match v {
        None => "(absent)".into(),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Null) => "none".into(),
        Some(x) => x.to_string(),
    }
}

/// The difference column: B − A for two numbers, else whether they are the same.
fn difference(a: Option<&Value>, b: Option<&Value>) -> String {
    match (a.and_then(Value::as_f64), b.and_then(Value::as_f64)) {
        (Some(x), Some(y))
            if a.is_some_and(Value::is_number) && b.is_some_and(Value::is_number) =>
        {
            let d = y - x;
            if d == 0.0 {
                "0".into()
            } else {
                format!("{d:+e}")
            }
        }
        _ if a == b => "same".into(),
        _ => "differs".into(),
    }
}

/// The table of summary figures (a markdown table: figure, A, B, B − A), every leaf of
/// either summary, in A's order then B's own.
pub fn summary_table(a: &Value, b: &Value, names: [&str; 2]) -> String {
    let (mut la, mut lb) = (Vec::new(), Vec::new());
    leaves(a, "", &mut la);
    leaves(b, "", &mut lb);
    let mut paths: Vec<&str> = la.iter().map(|(p, _)| p.as_str()).collect();
    for (p, _) in &lb {
        if !paths.contains(&p.as_str()) {
            paths.push(p);
        }
    }
    let get =
        |l: &[(String, Value)], p: &str| l.iter().find(|(q, _)| q == p).map(|(_, v)| v.clone());
    let esc = |s: String| s.replace('|', "\\|");
    let mut o = String::new();
    let _ = writeln!(
        o,
        "| figure | {} | {} | B − A |",
        esc(names[0].into()),
        esc(names[1].into())
    );
    let _ = writeln!(o, "|---|---|---|---|");
    for p in paths {
        let (va, vb) = (get(&la, p), get(&lb, p));
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} |",
            esc(p.to_string()),
            esc(cell(va.as_ref())),
            esc(cell(vb.as_ref())),
            difference(va.as_ref(), vb.as_ref())
        );
    }
    o
}

/// What a summary says its scenario's configuration overrides were, one line.
fn overrides_line(s: &Value) -> String {
    let o = &s["overridden"];
    if o.is_null() {
        return "none (the scenario as defined)".into();
    }
    let list = |v: &Value| {
        v.as_array()
            .map(|a| {
                a.iter()
                    .map(|x| cell(Some(x)))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_default()
    };
    format!(
        "on {}: {} (from {})",
        cell(Some(&o["base"])),
        list(&o["changes"]),
        list(&o["files"])
    )
}

/// Runs `msr-hil compare`; returns the exit code (0 written, 2 bad input or error).
pub fn main(cli: &CompareCli) -> u8 {
    match run_cli(cli) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!(
                "msr-hil compare: {}",
                msr_shared::errors::chain_text(e.as_ref())
            );
            2
        }
    }
}

fn run_cli(cli: &CompareCli) -> anyhow::Result<()> {
    let a = RunFolder::open(&cli.run_a, "RUN_A")?;
    let b = RunFolder::open(&cli.run_b, "RUN_B")?;
    let (na, nb) = (a.name(), b.name());
    let out = cli.out.clone().unwrap_or_else(|| {
        a.dir
            .parent()
            .unwrap_or(Path::new("."))
            .join(format!("compare-{na}-vs-{nb}"))
    });
    crate::machine::run::check_out_dir(&out, None, cli.force)?;
    let ra = crate::recording::mcap_io::reader::read_run(&a.dir.join("run.mcap"))?;
    let rb = crate::recording::mcap_io::reader::read_run(&b.dir.join("run.mcap"))?;
    let mut md = String::new();
    let _ = writeln!(md, "# {na} (A) beside {nb} (B)\n");
    let _ = writeln!(md, "- A: {}", a.dir.display());
    let _ = writeln!(md, "- B: {}", b.dir.display());
    let _ = writeln!(
        md,
        "- A's configuration overrides: {}",
        overrides_line(&a.summary)
    );
    let _ = writeln!(
        md,
        "- B's configuration overrides: {}\n",
        overrides_line(&b.summary)
    );
    md.push_str(&summary_table(&a.summary, &b.summary, ["A", "B"]));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let table = out.join(TABLE_FILE);
    std::fs::write(&table, &md).with_context(|| format!("cannot write {}", table.display()))?;
    say!("{}", md.trim_end());
    let figs = crate::analysis::overlay::write_overlays(&ra, &rb, ["A", "B"], &out)?;
    say!("wrote {}", table.display());
    for f in figs {
        say!("wrote {}", f.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_every_leaf_of_both_and_the_difference() {
        let a = serde_json::json!({"cycles": 10, "gains": {"k2": 0.5}, "safe_stop": null, "tau": [1.0, 2.0]});
        let b = serde_json::json!({"cycles": 10, "gains": {"k2": 0.75}, "safe_stop": "stale", "extra": true, "tau": [1.0, 2.5]});
        let t = summary_table(&a, &b, ["A", "B"]);
        assert!(t.contains("| cycles | 10 | 10 | 0 |"), "{t}");
        assert!(t.contains("| gains.k2 | 0.5 | 0.75 | +2.5e-1 |"), "{t}");
        assert!(t.contains("| safe_stop | none | stale | differs |"), "{t}");
        assert!(t.contains("| tau[1] | 2.0 | 2.5 | +5e-1 |"), "{t}");
        assert!(t.contains("| extra | (absent) | true | differs |"), "{t}");
    }
}
