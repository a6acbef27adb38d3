//! Spreading the fault campaign over machines: `msr-hil faults --shard K/N` runs every
//! N-th entry (from the K-th), and `msr-hil faults --merge DIR...` joins the shards'
//! tables into one, in catalogue order. Any job engine that can start N commands (a CI
//! matrix, Slurm array jobs, GNU parallel) runs the shards; there is no scheduler here.
//!
//! Each campaign folder holds, beside `faults.md` and `faults.json`, a `campaign.json`
//! ([`CampaignHeader`]): the whole entry list the campaign was cut from, the shard, the
//! entry length and whether RT was on. A merge takes only folders of one campaign (same
//! list, same length, same RT), refuses an entry found twice, and names the entries no
//! folder holds.

use super::row::Row;
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file in a campaign folder that says what the campaign was.
pub const CAMPAIGN_FILE: &str = "campaign.json";

/// One shard of a campaign: the `index`-th (1-based) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which shard, 1 ..= count.
    pub index: usize,
    /// How many shards.
    pub count: usize,
}

impl Shard {
    /// The whole campaign as one shard.
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    /// The positions in a list of `len` entries that this shard runs: every `count`-th
    /// from `index − 1`, so realtime and lockstep entries spread evenly over the shards.
    pub fn pick(self, len: usize) -> Vec<usize> {
        (self.index - 1..len).step_by(self.count).collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || format!("takes K/N with 1 <= K <= N (e.g. 3/8), got {s:?}");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = k.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// What a campaign folder holds (its `campaign.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CampaignHeader {
    /// Every entry of the campaign the shard was cut from, in catalogue order.
    pub entries: Vec<String>,
    /// The shard this folder ran.
    pub shard: Shard,
    /// Run length of each entry, s.
    pub duration_s: f64,
    /// The scenario's RT settings were applied (`--rt`).
    pub rt: bool,
}

impl CampaignHeader {
    /// Writes `campaign.json` into `dir`.
    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        let path = dir.join(CAMPAIGN_FILE);
        std::fs::write(&path, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("cannot write {}", path.display()))
    }

    fn read(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join(CAMPAIGN_FILE);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {}: --merge takes folders written by msr-hil faults",
                path.display()
            )
        })?;
        serde_json::from_str(&text).with_context(|| format!("{} is not valid", path.display()))
    }
}

/// The merged table, and the entries of the campaign that no folder held.
#[derive(Debug)]
pub struct Merged {
    /// What the merged folders were cut from (shard = 1/1).
    pub header: CampaignHeader,
    /// Rows of every folder, in the campaign's entry order.
    pub rows: Vec<Row>,
    /// Entries of the campaign that no folder held (a shard not run, or interrupted).
    pub missing: Vec<String>,
}

/// Reads the tables of `dirs` and joins them. Errors name the folder and what is wrong:
/// not a campaign folder, folders of different campaigns, an entry found twice.
pub fn merge(dirs: &[PathBuf]) -> anyhow::Result<Merged> {
    let Some(first) = dirs.first() else {
        bail!("--merge needs at least one campaign folder");
    };
    let header = CampaignHeader::read(first)?;
    let mut found: Vec<Option<(Row, &Path)>> = vec![None; header.entries.len()];
    for dir in dirs {
        let h = CampaignHeader::read(dir)?;
        if h.entries != header.entries || h.duration_s != header.duration_s || h.rt != header.rt {
            bail!(
                "{} and {} are shards of different campaigns (entries, --duration or --rt \
                 differ: {} entries of {} s{} vs {} entries of {} s{}); merge the shards of \
                 one campaign",
                first.display(),
                dir.display(),
                header.entries.len(),
                header.duration_s,
                if header.rt { ", RT" } else { "" },
                h.entries.len(),
                h.duration_s,
                if h.rt { ", RT" } else { "" },
            );
        }
        let path = dir.join("faults.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let rows: Vec<Row> = serde_json::from_str(&text)
            .with_context(|| format!("{} is not valid", path.display()))?;
        for row in rows {
            let Some(i) = header.entries.iter().position(|e| *e == row.fault) else {
                bail!(
                    "{} holds {:?}, which is not an entry of the campaign",
                    path.display(),
                    row.fault
                );
            };
            if let Some((_, other)) = &found[i] {
                bail!(
                    "entry {} is in both {} and {}: each entry must come from one shard",
                    row.fault,
                    other.display(),
                    dir.display()
                );
            }
            found[i] = Some((row, dir.as_path()));
        }
    }
    let mut rows = Vec::new();
    let mut missing = Vec::new();
    for (name, slot) in header.entries.iter().zip(found) {
        match slot {
            Some((row, _)) => rows.push(row),
            None => missing.push(name.clone()),
        }
    }
    Ok(Merged {
        header: CampaignHeader {
            shard: Shard::ALL,
            ..header
        },
        rows,
        missing,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_are_parsed_and_bad_ones_named() {
        assert_eq!("3/8".parse::<Shard>(), Ok(Shard { index: 3, count: 8 }));
        for bad in ["0/2", "3/2", "1/0", "2", "a/b", "1/2/3", ""] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains("K/N") && e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn the_shards_of_a_campaign_run_each_entry_exactly_once() {
        for len in [0, 1, 7, 29] {
            for count in 1..=9 {
                let mut seen = vec![0; len];
                for index in 1..=count {
                    for i in (Shard { index, count }).pick(len) {
                        seen[i] += 1;
                    }
                }
                assert!(
                    seen.iter().all(|&n| n == 1),
                    "{len} entries, {count} shards"
                );
            }
        }
        // Round-robin, not blocks: the first shard of 4 gets entries 0, 4, 8, ...
        assert_eq!(Shard { index: 1, count: 4 }.pick(10), vec![0, 4, 8]);
    }
}
