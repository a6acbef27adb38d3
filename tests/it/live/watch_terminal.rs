//! `msr-hil watch` on a real terminal: a pseudo-terminal made by `script` (util-linux).
//! The dashboard enters the alternate screen, draws what it waits for, and gives the
//! terminal back (cursor shown, alternate screen left, raw mode off) on an error and on `q`.

use crate::common::{bin, instance};
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Runs `shell` in a 12×80 pseudo-terminal; `keys` are typed after `delay`. Returns the
/// exit code and everything the terminal received.
fn in_terminal(shell: &str, keys: &[u8], delay: Duration) -> (i32, String) {
    let mut child = Command::new("script")
        .args([
            "-qfec",
            &format!("stty rows 12 cols 80; {shell}"),
            "/dev/null",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot run `script` (util-linux) for a pseudo-terminal");
    let mut stdin = child.stdin.take().expect("stdin");
    std::thread::sleep(delay);
    let _ = stdin.write_all(keys);
    let _ = stdin.flush();
    drop(stdin);
    let out = child.wait_with_output().expect("script");
    let mut text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.push_str(&String::from_utf8_lossy(&out.stderr));
    (out.status.code().unwrap_or(-1), text)
}

const ENTER_ALT: &str = "\x1b[?1049h";
const LEAVE_ALT: &str = "\x1b[?1049l";
const SHOW_CURSOR: &str = "\x1b[?25h";

/// The terminal after the dashboard: left the alternate screen with the cursor shown, and
/// `stty` (run after it) finds the line discipline cooked again.
fn assert_given_back(text: &str) {
    let enter = text
        .find(ENTER_ALT)
        .expect("never entered the alternate screen");
    let leave = text
        .rfind(LEAVE_ALT)
        .expect("never left the alternate screen");
    assert!(enter < leave);
    assert!(
        text[enter..leave + LEAVE_ALT.len()].contains(SHOW_CURSOR),
        "cursor hidden"
    );
    let after = &text[leave..];
    assert!(
        after.contains(" icanon") && after.contains(" echo "),
        "raw mode left on: {after:?}"
    );
}

#[test]
fn an_error_gives_the_terminal_back_before_the_message() {
    let _beside = crate::common::beside_others();
    let inst = instance("watch-tty-none");
    let watch = bin("msr-hil");
    let (code, text) = in_terminal(
        &format!(
            "{} watch --instance {inst} --wait 1; echo rc=$?; stty -a",
            watch.display()
        ),
        b"",
        Duration::ZERO,
    );
    assert_eq!(code, 0, "{text:?}");
    assert!(text.contains("rc=2"), "{text:?}");
    // The waiting screen said what it waited for.
    assert!(text.contains("Waiting for bench instance"), "{text:?}");
    assert!(
        text.contains(&format!("{inst}/view/{{controller-telemetry")),
        "{text:?}"
    );
    // The message comes after the screen is given back, so it stays readable.
    let leave = text.rfind(LEAVE_ALT).expect("left");
    let msg = text.find("no bench instance").expect("message");
    assert!(msg > leave, "{text:?}");
    assert_given_back(&text);
}

#[test]
fn q_quits_and_gives_the_terminal_back() {
    let _beside = crate::common::beside_others();
    let inst = instance("watch-tty-q");
    let watch = bin("msr-hil");
    let (code, text) = in_terminal(
        &format!(
            "{} watch --instance {inst} --wait 60; echo rc=$?; stty -a",
            watch.display()
        ),
        b"q",
        Duration::from_secs(3),
    );
    assert_eq!(code, 0, "{text:?}");
    assert!(text.contains("watch: interrupted"), "{text:?}");
    assert!(text.contains("rc=0"), "q is not an error: {text:?}");
    assert_given_back(&text);
}
