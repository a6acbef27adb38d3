//! How a run says it was overridden: a scenario changed by a `--config` file is named
//! `BASE+STEM` (`paper+k2` for `--config k2.toml`), unless the file names it itself, and
//! carries what changed ([`Overridden`]: the base scenario, the files, and each changed
//! field as `path = value`). The run folder, the figure titles, `report.md` and
//! `summary.json` all show that name, so an overridden run never passes for its base.

use crate::config::{ConfigError, Scenario};
pub use crate::overridden::{MAX_NAME_LEN, MAX_VALUE_CHARS, NAME_PUNCTUATION, Overridden};
use std::path::Path;

/// `base+stem` for an overrides file `path`, cut to [`MAX_NAME_LEN`]: the file's stem
/// with every character a name may not hold replaced by `-`.
pub fn overridden_name(base: &str, path: &Path) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "config".into());
    let stem: String = stem
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect();
    let mut name = format!("{base}+{stem}");
    name.truncate(MAX_NAME_LEN);
    name
}

/// The fields that differ between `before` and `after`, as `dotted.path = value`, sorted
/// by path (their name, description and override record left out).
pub fn changed_fields(before: &Scenario, after: &Scenario) -> Vec<String> {
    let table = |s: &Scenario| toml::Table::try_from(s).unwrap_or_default();
    let (mut a, mut b) = (table(before), table(after));
    for t in [&mut a, &mut b] {
        for k in ["name", "description", "overridden"] {
            t.remove(k);
        }
    }
    let mut out = Vec::new();
    diff("", &a, &b, &mut out);
    out
}

fn diff(prefix: &str, a: &toml::Table, b: &toml::Table, out: &mut Vec<String>) {
    for (k, vb) in b {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (a.get(k), vb) {
            (Some(toml::Value::Table(ta)), toml::Value::Table(tb)) => diff(&path, ta, tb, out),
            (Some(va), vb) if va == vb => {}
            (_, toml::Value::Table(tb)) => diff(&path, &toml::Table::new(), tb, out),
            (_, vb) => out.push(format!("{path} = {}", shown(vb))),
        }
    }
    for k in a.keys().filter(|k| !b.contains_key(*k)) {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        out.push(format!("{path} removed"));
    }
}

/// A value as TOML, cut to [`MAX_VALUE_CHARS`].
fn shown(v: &toml::Value) -> String {
    let s = v.to_string();
    if s.chars().count() <= MAX_VALUE_CHARS {
        s
    } else {
        let cut: String = s.chars().take(MAX_VALUE_CHARS).collect();
        format!("{cut}…")
    }
}

impl Scenario {
    /// This scenario with the overrides file `path` (its text `text`) applied (see
    /// [`Scenario::with_overrides`]), named and marked as overridden: named
    /// `NAME+STEM` unless the file sets `name` itself, and [`Scenario::overridden`]
    /// records the base, the file and what it changed. A file that changes no field of
    /// the run (at most its description) and sets no name keeps the scenario's name.
    pub fn overridden_by(&self, text: &str, path: &Path) -> Result<Scenario, ConfigError> {
        let origin = path.display().to_string();
        let mut sc = self.with_overrides(text, &origin)?;
        let names_itself = toml::from_str::<toml::Table>(text)
            .map(|t| t.contains_key("name"))
            .unwrap_or(false);
        let now = changed_fields(self, &sc);
        if now.is_empty() && !names_itself {
            return Ok(sc);
        }
        let mut record = self.overridden.clone().unwrap_or(Overridden {
            base: self.name.clone(),
            files: Vec::new(),
            changes: Vec::new(),
        });
        record.files.push(origin);
        // Changes against the original base: a field set back to its base value is no
        // change any more.
        record.changes = match Scenario::builtin(&record.base) {
            Ok(base) if self.overridden.is_some() => changed_fields(&base, &sc),
            _ if self.overridden.is_some() => merge_changes(&record.changes, &now),
            _ => now,
        };
        if !names_itself {
            sc.name = overridden_name(&self.name, path);
        }
        sc.overridden = Some(record);
        sc.validate()?;
        Ok(sc)
    }

    /// The scenario's name, and when it was overridden, from what:
    /// `paper+k2 (paper overridden by k2.toml: controller.gains.k2 = 0.5)`.
    pub fn label(&self) -> String {
        match &self.overridden {
            Some(o) => format!("{} ({})", self.name, o.text()),
            None => self.name.clone(),
        }
    }
}

/// `old` with each field of `new` replacing its earlier entry (or appended).
fn merge_changes(old: &[String], new: &[String]) -> Vec<String> {
    let key = |c: &str| {
        c.split_once(" = ")
            .map(|(k, _)| k)
            .unwrap_or(c.trim_end_matches(" removed"))
            .to_string()
    };
    let mut out: Vec<String> = old.to_vec();
    for n in new {
        match out.iter().position(|o| key(o) == key(n)) {
            Some(i) => out[i] = n.clone(),
            None => out.push(n.clone()),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_overridden_scenario_is_named_for_its_file_and_lists_what_changed() {
        let paper = Scenario::builtin("paper").unwrap();
        let sc = paper
            .overridden_by("[controller.gains]\nk2 = 0.5\n", Path::new("runs/k2.toml"))
            .unwrap();
        assert_eq!(sc.name, "paper+k2");
        assert_eq!(sc.controller.gains.k2, 0.5);
        let o = sc.overridden.as_ref().unwrap();
        assert_eq!(o.base, "paper");
        assert_eq!(o.files, ["runs/k2.toml"]);
        assert_eq!(o.changes, ["controller.gains.k2 = 0.5"]);
        assert_eq!(
            sc.label(),
            "paper+k2 (paper overridden by runs/k2.toml: controller.gains.k2 = 0.5)"
        );
        // It round-trips through the scenario file the run writes and the children read.
        let back = Scenario::from_toml_str(&sc.to_toml(), "run").unwrap();
        assert_eq!(back, sc);
        // A second file: both files, the changes of both against the base.
        let twice = sc
            .overridden_by("duration_s = 2.0\n", Path::new("short run.toml"))
            .unwrap();
        assert_eq!(twice.name, "paper+k2+short-run");
        let o = twice.overridden.as_ref().unwrap();
        assert_eq!(o.files, ["runs/k2.toml", "short run.toml"]);
        assert_eq!(
            o.changes,
            ["controller.gains.k2 = 0.5", "duration_s = 2.0"],
            "sorted by path"
        );
    }

    #[test]
    fn a_file_that_names_the_run_or_changes_nothing_keeps_that_name() {
        let paper = Scenario::builtin("paper").unwrap();
        let sc = paper
            .overridden_by(
                "name = \"stiff\"\n[plant]\nks = 2000.0\n",
                Path::new("s.toml"),
            )
            .unwrap();
        assert_eq!(sc.name, "stiff");
        assert_eq!(
            sc.overridden.unwrap().changes,
            ["plant.ks = 2000.0"],
            "the name itself is not a change"
        );
        // The same values as the scenario's: nothing to say.
        let same = paper
            .overridden_by("[controller.gains]\nk2 = 0.9\n", Path::new("same.toml"))
            .unwrap();
        assert_eq!(same, paper);
        // A long value is cut; a name stays within the limit.
        let long = paper
            .overridden_by(
                &format!("description = \"{}\"\n", "x".repeat(300)),
                Path::new(&format!("{}.toml", "y".repeat(100))),
            )
            .unwrap();
        assert!(
            long.name == "paper" && long.overridden.is_none(),
            "the description is no change of the run"
        );
        let n = overridden_name("paper", Path::new(&format!("{}.toml", "y".repeat(100))));
        assert_eq!(n.len(), MAX_NAME_LEN);
        let faults = paper
            .overridden_by(
                "[[faults]]\nkind = \"lvdt-open\"\nstart = 0.5\n",
                Path::new("f.toml"),
            )
            .unwrap();
        let c = &faults.overridden.unwrap().changes;
        assert!(
            c.len() == 1 && c[0].starts_with("faults = [") && c[0].contains("lvdt-open"),
            "{c:?}"
        );
    }
}
