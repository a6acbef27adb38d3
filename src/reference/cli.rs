//! The command-line reference: every (visible) subcommand's long help, at a fixed width.

use super::{HELP_WIDTH, generated_note};
use clap::Command;

/// Sets the help width of `cmd` and of all its subcommands.
fn fixed_width(cmd: Command) -> Command {
    let names: Vec<String> = cmd
        .get_subcommands()
        .map(|s| s.get_name().to_string())
        .collect();
    let mut cmd = cmd.term_width(HELP_WIDTH).max_term_width(HELP_WIDTH);
    for n in names {
        cmd = cmd.mut_subcommand(n, fixed_width);
    }
    cmd
}

/// The reference page of the binary `name`.
pub fn page(name: &str, cmd: Command) -> String {
    let mut cmd = fixed_width(cmd.bin_name(name));
    cmd.build();
    let mut out = generated_note();
    out.push_str(&format!("# `{name}`\n\n"));
    out.push_str(&format!(
        "Every option of `{name}`, as `{name} --help` prints it"
    ));
    let subs: Vec<&Command> = cmd
        .get_subcommands()
        .filter(|s| !s.is_hide_set() && s.get_name() != "help")
        .collect();
    if subs.is_empty() {
        out.push_str(".\n\n");
    } else {
        out.push_str(" and, for each subcommand, `");
        out.push_str(name);
        out.push_str(" SUBCOMMAND --help`:\n\n");
        for s in &subs {
            let about = s.get_about().map(|a| a.to_string()).unwrap_or_default();
            out.push_str(&format!(
                "- [`{name} {}`](#{name}-{}): {}\n",
                s.get_name(),
                s.get_name(),
                super::cell(&about)
            ));
        }
        out.push('\n');
    }
    out.push_str(&section(&format!("`{name}`"), &mut cmd.clone()));
    let names: Vec<String> = subs.iter().map(|s| s.get_name().to_string()).collect();
    for n in names {
        if let Some(s) = cmd.find_subcommand_mut(&n) {
            out.push_str(&section(&format!("`{name} {n}`"), s));
        }
    }
    out
}

/// One command's heading and help text.
fn section(title: &str, cmd: &mut Command) -> String {
    let help = cmd.render_long_help().to_string();
    let help: Vec<&str> = help.lines().map(str::trim_end).collect();
    format!(
        "## {title}\n\n```text\n{}\n```\n\n",
        help.join("\n").trim_end()
    )
}
