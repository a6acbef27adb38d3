//! `report.md`: the summary as Markdown tables, the steady-state errors side by side with
//! the paper's, the latency table and the figure list.

use super::degraded::Degraded;
use super::figures::FIGURES;
use super::paper::Comparison;
use super::summary::{LatencyStats, Summary};
use msr_shared::constants::{PAPER_EM_M, PAPER_ER1_M, PAPER_ER2_M};
use std::fmt::Write;

/// The unit for a line of lengths: the one that reads best for the largest of them (µm
/// below 1 mm, mm otherwise), so one line never switches units.
pub(super) fn unit_for(values: &[Option<f64>]) -> Unit {
    let largest = values
        .iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if largest >= 1e-3 { Unit::Mm } else { Unit::Um }
}

/// A length in `unit`, with at least three significant digits (a small value on a line
/// in mm keeps its digits: 5.77 µm is 0.00577 mm).
pub(super) fn in_unit(m: Option<f64>, unit: Unit) -> String {
    let Some(v) = m else {
        return "–".into();
    };
    if !v.is_finite() {
        return format!("{v}");
    }
    let (x, name, min_decimals) = match unit {
        Unit::Mm => (v * 1e3, "mm", 3usize),
        Unit::Um => (v * 1e6, "µm", 2usize),
    };
    let decimals = if x == 0.0 {
        min_decimals
    } else {
        (2 - x.abs().log10().floor() as i32).clamp(min_decimals as i32, 6) as usize
    };
    format!("{x:.decimals$} {name}")
}

#[derive(Clone, Copy)]
pub(super) enum Unit {
    Mm,
    Um,
}

fn opt_s(v: Option<f64>) -> String {
    v.map(|v| format!("{v:.4} s"))
        .unwrap_or_else(|| "none".into())
}

fn pair(v: [f64; 2], unit: &str) -> String {
    format!("{:.2}, {:.2} {unit}", v[0], v[1])
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn latency_row(out: &mut String, name: &str, l: &LatencyStats) {
    let _ = writeln!(
        out,
        "| {name} | {} | {} | {} | {} | {} | {} |",
        l.count,
        us(l.p50),
        us(l.p99),
        us(l.p999),
        us(l.max),
        format_args!("{:.1}", l.mean / 1e3),
    );
}

/// Renders the summary as Markdown: a key/value table, the steady-state errors against
/// the paper's reported values (Dupree et al. 2008: |er1| 0.212 mm, |er2| 5.77 µm,
/// |em| 2.72 µm), the latency table in µs and relative links to `figures/*.png`.
pub fn report_markdown(s: &Summary) -> String {
    let mut o = String::new();
    header(&mut o, s);
    degraded_section(&mut o, s);
    non_finite_section(&mut o, s);
    summary_section(&mut o, s);
    steady_state_section(&mut o, s);
    latency_section(&mut o, s);
    figures_section(&mut o);
    o
}

/// The title and the one-line description of the run.
fn header(o: &mut String, s: &Summary) {
    let _ = writeln!(o, "# Run report: `{}`\n", s.scenario);
    let _ = writeln!(
        o,
        "{} law, {} mode, {:.3} s of plant time, {} control cycles.\n",
        s.controller, s.mode, s.duration_s, s.cycles
    );
    if let Some(why) = &s.recording_incomplete {
        let _ = writeln!(o, "**The recording is incomplete:** {why}\n");
    }
    if let Some(over) = &s.overridden {
        let _ = writeln!(
            o,
            "**Overridden:** this is not the `{}` scenario as defined: {}.\n",
            over.base,
            over.text()
        );
    }
    if s.mode == "realtime" {
        let _ = writeln!(
            o,
            "The box at the start of the run (`msr-hil doctor`): {}.\n",
            s.box_readiness.as_deref().unwrap_or("not recorded")
        );
    }
}

/// `## Degraded timing`, first when a realtime run's timing did not hold
/// ([`Degraded::of`]).
fn degraded_section(o: &mut String, s: &Summary) {
    if let Some(d) = Degraded::of(s) {
        let _ = writeln!(o, "## Degraded timing\n");
        let _ = writeln!(o, "**Warning:** {}.\n", d.text());
    }
}

/// `## Values that were not finite`, first when the recording holds any: which fields,
/// in how many messages, from where (they are left out of the peaks and the figures).
fn non_finite_section(o: &mut String, s: &Summary) {
    if s.non_finite.is_empty() {
        return;
    }
    let _ = writeln!(
        o,
        "## Values that were not finite
"
    );
    let _ = writeln!(
        o,
        "The recording holds values that are not finite (NaN or infinite). They are left \
         out of the peaks and the figures below; a plant truth whose plant time is not \
         finite is left out of everything timed.\n"
    );
    let _ = writeln!(o, "| field | messages | first value | at seq |");
    let _ = writeln!(o, "|---|---|---|---|");
    for f in &s.non_finite {
        let _ = writeln!(
            o,
            "| `{}` | {} | {} | {} |",
            f.field, f.messages, f.first_value, f.first_seq
        );
    }
    let _ = writeln!(o);
}

/// One `| key | value |` row of the summary table.
fn row(o: &mut String, k: &str, v: String) {
    // A bare `|` would end the table cell.
    let _ = writeln!(
        o,
        "| {} | {} |",
        k.replace('|', "\\|"),
        v.replace('|', "\\|")
    );
}

/// `## Summary`: the key/value table, in the order of its groups of rows.
fn summary_section(o: &mut String, s: &Summary) {
    let _ = writeln!(o, "## Summary\n");
    let _ = writeln!(o, "| key | value |");
    let _ = writeln!(o, "|---|---|");
    run_rows(o, s);
    error_and_estimate_rows(o, s);
    effort_rows(o, s);
    timing_rows(o, s);
    outcome_rows(o, s);
}

/// What ran: scenario, mode, law, duration, rate, cycles and contact.
fn run_rows(o: &mut String, s: &Summary) {
    row(o, "scenario", format!("`{}`", s.scenario));
    row(o, "mode", s.mode.clone());
    row(o, "controller", s.controller.clone());
    row(
        o,
        "duration (recorded / planned)",
        format!("{:.4} s / {} s", s.duration_s, s.planned_duration_s),
    );
    row(
        o,
        "control rate (planned / achieved)",
        format!(
            "{} Hz / {}",
            s.control_rate_hz,
            s.achieved_control_rate_hz
                .map(|r| format!("{r:.1} Hz"))
                .unwrap_or_else(|| "–".into())
        ),
    );
    row(o, "cycles", s.cycles.to_string());
    row(o, "first contact", opt_s(s.first_contact_s));
    row(
        o,
        "contact fraction, last 2 s",
        format!("{:.1} %", 100.0 * s.contact_fraction_last_2s),
    );
}

/// The tracking errors (peak and final) and the final parameter estimates.
fn error_and_estimate_rows(o: &mut String, s: &Summary) {
    let one = |v: Option<f64>| in_unit(v, unit_for(&[v]));
    row(o, "peak |em|, last 2 s", one(s.em_peak_m));
    row(o, "peak |er1|, last 2 s", one(s.er1_peak_m));
    row(o, "peak |er2|, last 2 s", one(s.er2_peak_m));
    let finals = [s.em_final_m, s.er1_final_m, s.er2_final_m];
    let unit = unit_for(&finals);
    row(
        o,
        "final em / er1 / er2",
        finals.map(|v| in_unit(v, unit)).join(" / "),
    );
    row(
        o,
        "final θ̂dk (true ks/KI)",
        format!("{:.6} ({:.6})", s.theta_dk_final, s.theta_dk_true),
    );
    row(
        o,
        "final θ̂r / true θr (θr1 … θr10)",
        s.theta_r_final
            .iter()
            .zip(&s.theta_r_true)
            .map(|(e, t)| {
                if *t != 0.0 {
                    format!("{:.3}", e / t)
                } else {
                    format!("{e:.3e}")
                }
            })
            .collect::<Vec<_>>()
            .join(", "),
    );
}

/// Force and torque peaks and the share of saturated cycles.
fn effort_rows(o: &mut String, s: &Summary) {
    row(
        o,
        "peak impact force",
        format!("{:.1} N", s.impact_force_peak_n),
    );
    row(
        o,
        "peak |τ| computed (base, elbow)",
        pair(s.torque_computed_peak_nm, "N·m"),
    );
    row(
        o,
        "peak |τ| applied (base, elbow)",
        pair(s.torque_applied_peak_nm, "N·m"),
    );
    row(
        o,
        "peak |τ| delivered by the amplifiers",
        pair(s.amp_torque_peak_nm, "N·m"),
    );
    row(
        o,
        "cycles saturated",
        format!("{:.1} %", 100.0 * s.saturated_fraction),
    );
}

/// Deadline misses and the command and register-window counts.
fn timing_rows(o: &mut String, s: &Summary) {
    row(o, "deadline misses", s.deadline_misses.to_string());
    let t = &s.timing;
    row(
        o,
        "commands sent / acted (sensor to command measured on)",
        format!("{} / {}", t.commands_sent, t.commands_applied),
    );
    row(
        o,
        "late commands (acted at the plant's present, not their send instant)",
        t.late_commands.map_or("n/a".into(), |n| n.to_string()),
    );
    row(
        o,
        "commands lost before the plant (recorded, never acted: its queue overflowed)",
        t.commands_lost.map_or("n/a".into(), |n| n.to_string()),
    );
    if let Some(w) = t.windows {
        row(
            o,
            "register windows published / unread",
            format!("{w} / {}", t.unread_windows.unwrap_or(0)),
        );
    }
    row(
        o,
        "late reads (past the window) / old-window reads (held)",
        format!("{} / {}", t.late_reads, t.old_window_reads),
    );
}

/// How the run ended: controller status, safe stop, amplifier fault, recorder counts.
fn outcome_rows(o: &mut String, s: &Summary) {
    row(o, "final controller status", s.final_status.clone());
    row(
        o,
        "safe stop",
        s.safe_stop.clone().unwrap_or_else(|| "none".into()),
    );
    row(
        o,
        "amplifier fault",
        match (&s.amp_fault, s.amp_fault_s) {
            (Some(f), Some(t)) => format!("{f} at {t:.4} s"),
            _ => "none".into(),
        },
    );
    row(
        o,
        "messages recorded / dropped",
        format!("{} / {}", s.recorded_messages, s.dropped_messages),
    );
}

/// `## Steady-state errors versus the paper`: the validity warning, if any, and the
/// peak/RMS table next to the paper's values.
fn steady_state_section(o: &mut String, s: &Summary) {
    let _ = writeln!(o, "\n## Steady-state errors versus the paper\n");
    if let Some(note) = &s.steady_state_note {
        let _ = writeln!(
            o,
            "**Not valid: {note}.** The figures below are of that window all the same.\n"
        );
    }
    let _ = writeln!(
        o,
        "This run: peak and RMS over the last 2 s of plant time (from {:.3} s), true \
         states. Paper: the steady-state values reported by Dupree et al. (2008).\n",
        s.steady_window_start_s
    );
    let _ = writeln!(o, "| error | this run, peak | this run, RMS | paper |");
    let _ = writeln!(o, "|---|---|---|---|");
    for (name, peak, rms, paper) in [
        ("\\|er1\\|", s.er1_peak_m, s.er1_rms_m, PAPER_ER1_M),
        ("\\|er2\\|", s.er2_peak_m, s.er2_rms_m, PAPER_ER2_M),
        ("\\|em\\|", s.em_peak_m, s.em_rms_m, PAPER_EM_M),
    ] {
        let unit = unit_for(&[peak, rms, Some(paper)]);
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} |",
            in_unit(peak, unit),
            in_unit(rms, unit),
            in_unit(Some(paper), unit)
        );
    }
    let _ = writeln!(o, "\nWhat agrees with the paper, what does not, and why:\n");
    o.push_str(&Comparison::of(s).markdown());
}

/// `## Latency (µs)`: one row per latency, and the lockstep note on wake lateness.
fn latency_section(o: &mut String, s: &Summary) {
    let _ = writeln!(o, "\n## Latency (µs)\n");
    let _ = writeln!(o, "| latency | count | p50 | p99 | p99.9 | max | mean |");
    let _ = writeln!(o, "|---|---|---|---|---|---|---|");
    let l = &s.latency_ns;
    latency_row(o, "wake lateness", &l.wake_lateness);
    latency_row(o, "compute", &l.compute);
    latency_row(o, "sensor to command applied", &l.sensor_to_command);
    latency_row(o, "sample age at read", &l.sample_age);
    latency_row(
        o,
        "command pickup (plant wake − send)",
        &l.command_transport,
    );
    if s.mode == "lockstep" {
        let _ = writeln!(
            o,
            "\nLockstep: the controller does not sleep to a deadline, so wake lateness is 0."
        );
    }
    let _ = writeln!(
        o,
        "\nPage faults in the real-time loops after start-up (the goal is 0; each one is a wait for the kernel to map a page): {}.",
        s.page_faults.text()
    );
}

/// `## Figures`: a relative link and caption per figure.
fn figures_section(o: &mut String) {
    let _ = writeln!(o, "\n## Figures\n");
    for f in FIGURES {
        let _ = writeln!(o, "- [{}](figures/{}): {}", f.file, f.file, f.caption);
    }
}

impl Summary {
    /// A few lines for the console after a run: what ran, the steady-state errors next
    /// to the paper's, contact, peak force and torques, timing and the stop reason.
    pub fn brief(&self) -> String {
        let mut o = String::new();
        let _ = writeln!(
            o,
            "{} ({} law, {}): {:.3} s of plant time, {} cycles",
            self.scenario, self.controller, self.mode, self.duration_s, self.cycles
        );
        if let Some(over) = &self.overridden {
            let _ = writeln!(o, "overridden: {}", over.text());
        }
        let unit = unit_for(&[
            self.er1_peak_m,
            Some(PAPER_ER1_M),
            self.er2_peak_m,
            Some(PAPER_ER2_M),
            self.em_peak_m,
            Some(PAPER_EM_M),
        ]);
        if let Some(note) = &self.steady_state_note {
            let _ = writeln!(
                o,
                "warning: the steady-state figures below are NOT VALID: {note}"
            );
        }
        let _ = writeln!(
            o,
            "steady state (peak, last 2 s): |er1| {} vs paper {}, |er2| {} vs paper {}, |em| {} vs paper {}",
            in_unit(self.er1_peak_m, unit),
            in_unit(Some(PAPER_ER1_M), unit),
            in_unit(self.er2_peak_m, unit),
            in_unit(Some(PAPER_ER2_M), unit),
            in_unit(self.em_peak_m, unit),
            in_unit(Some(PAPER_EM_M), unit),
        );
        for line in Comparison::of(self).lines() {
            let _ = writeln!(o, "{line}");
        }
        let _ = writeln!(
            o,
            "first contact {}, in contact {:.0} % of the last 2 s, peak force {:.1} N, θ̂dk {:.5} (true {:.5})",
            opt_s(self.first_contact_s),
            100.0 * self.contact_fraction_last_2s,
            self.impact_force_peak_n,
            self.theta_dk_final,
            self.theta_dk_true
        );
        let _ = writeln!(
            o,
            "peak |τ| computed {}, applied {}",
            pair(self.torque_computed_peak_nm, "N·m"),
            pair(self.torque_applied_peak_nm, "N·m")
        );
        let l = &self.latency_ns;
        let _ = write!(
            o,
            "p99 latency: wake {} µs, compute {} µs, sample age {} µs, sensor to command {} µs \
             ({} of {} commands); {} late / {} lost commands, {} late / {} old-window reads; \
             {} deadline misses; page faults {}; {} messages, {} dropped; safe stop: {}",
            us(l.wake_lateness.p99),
            us(l.compute.p99),
            us(l.sample_age.p99),
            us(l.sensor_to_command.p99),
            self.timing.commands_applied,
            self.timing.commands_sent,
            self.timing.late_commands.unwrap_or(0),
            self.timing.commands_lost.unwrap_or(0),
            self.timing.late_reads,
            self.timing.old_window_reads,
            self.deadline_misses,
            self.page_faults.text(),
            self.recorded_messages,
            self.dropped_messages,
            self.safe_stop.as_deref().unwrap_or("none")
        );
        o
    }
}
