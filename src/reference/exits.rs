//! The exit codes page, from the binaries' exit enums.

use super::{cell, generated_note};

/// One binary's exit codes.
pub struct ExitTable {
    /// The binary (`msr-hil`, `plant-daemon`, `controller`).
    pub binary: &'static str,
    /// Code and meaning, in code order.
    pub codes: Vec<(u8, String)>,
}

/// The page.
pub fn page(tables: &[ExitTable]) -> String {
    let mut out = generated_note();
    out.push_str(
        "# Exit codes\n\n\
         Each binary's exit codes, from the enums its `--help` prints them from. \
         The subcommands `tune`, `status`, `reset`, `replay`, `watch`, `live`, `fault` and `conform` \
         say theirs in their own help ([`msr-hil`](msr-hil.md)); all of them use 2 for bad \
         input.\n",
    );
    for t in tables {
        out.push_str(&format!(
            "\n## `{}`\n\n| code | meaning |\n| ---: | --- |\n",
            t.binary
        ));
        for (code, text) in &t.codes {
            out.push_str(&format!("| {code} | {} |\n", cell(text)));
        }
    }
    out
}
