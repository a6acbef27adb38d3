//! Two runs' outcomes side by side: the summary's figures of a recorded run and of its
//! re-simulation (a what-if with other gains), one row per figure, for the console.

use super::report::{in_unit, unit_for};
use super::summary::Summary;
use std::fmt::Write;

/// The figures compared, each as a name and one value per run.
fn rows(a: &Summary, b: &Summary) -> Vec<(&'static str, [String; 2])> {
    let both = |f: &dyn Fn(&Summary) -> String| [f(a), f(b)];
    // One unit per row, the one that reads best for both runs.
    let length = |f: &dyn Fn(&Summary) -> Option<f64>| {
        let unit = unit_for(&[f(a), f(b)]);
        [in_unit(f(a), unit), in_unit(f(b), unit)]
    };
    vec![
        ("scenario", both(&|s| s.scenario.clone())),
        ("cycles", both(&|s| s.cycles.to_string())),
        ("steady |er1| (peak, last 2 s)", length(&|s| s.er1_peak_m)),
        ("steady |er2| (peak, last 2 s)", length(&|s| s.er2_peak_m)),
        ("steady |em| (peak, last 2 s)", length(&|s| s.em_peak_m)),
        (
            "first contact",
            both(&|s| {
                s.first_contact_s
                    .map_or("never".into(), |t| format!("{t:.4} s"))
            }),
        ),
        (
            "in contact, last 2 s",
            both(&|s| format!("{:.0} %", 100.0 * s.contact_fraction_last_2s)),
        ),
        (
            "peak force",
            both(&|s| format!("{:.1} N", s.impact_force_peak_n)),
        ),
        (
            "θ̂dk at the end",
            both(&|s| format!("{:.5}", s.theta_dk_final)),
        ),
        (
            "peak |τ| applied",
            both(&|s| {
                format!(
                    "{:.2}, {:.2} N·m",
                    s.torque_applied_peak_nm[0], s.torque_applied_peak_nm[1]
                )
            }),
        ),
        (
            "safe stop",
            both(&|s| s.safe_stop.clone().unwrap_or("none".into())),
        ),
    ]
}

/// Characters that take no column of their own (combining marks, as in θ̂).
fn zero_width(s: &str) -> usize {
    s.chars()
        .filter(|c| ('\u{300}'..='\u{36f}').contains(c))
        .count()
}

/// `a` and `b` side by side under the column names `names`, one line per figure (columns
/// at least two spaces apart), with a note when a run's steady-state figures are not
/// valid.
pub fn side_by_side(a: &Summary, b: &Summary, names: [&str; 2]) -> String {
    let rows = rows(a, b);
    let wa = rows
        .iter()
        .map(|(_, [v, _])| v.chars().count())
        .chain([names[0].chars().count()])
        .max()
        .unwrap_or(0);
    let mut o = String::new();
    let _ = writeln!(o, "  {:<30}  {:<wa$}   {}", "", names[0], names[1]);
    for (name, [va, vb]) in &rows {
        let wn = 30 + zero_width(name);
        let _ = writeln!(o, "  {name:<wn$}  {va:<wa$}   {vb}");
    }
    for (n, s) in names.iter().zip([a, b]) {
        if let Some(note) = &s.steady_state_note {
            let _ = writeln!(o, "  {n}: its steady-state figures are NOT VALID: {note}");
        }
    }
    o
}
