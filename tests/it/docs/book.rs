//! The documentation against the code: the generated reference pages are what the code
//! generates, the scenario's JSON Schema accepts every built-in scenario and refuses what
//! the loader refuses (checked with a real JSON-Schema validator), every TOML example of the
//! book is a valid scenario, and every shell example of the book runs and prints what the
//! book says (the rules are in docs/src/contributing.md, "The book's examples").

use crate::common;

use msr_shared::Scenario;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The repository root.
fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn reference_pages_match_the_code() {
    let _beside = crate::common::beside_others();
    let dir = root().join("docs/src/reference");
    let out = Command::new(common::bin("msr-hil"))
        .args(["docs", "check", "--dir"])
        .arg(&dir)
        .env("COLUMNS", "40")
        .output()
        .expect("msr-hil docs check");
    assert!(
        out.status.success(),
        "the reference pages differ from the code:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The schema `msr-hil scenarios --schema` prints, compiled.
fn schema() -> jsonschema::Validator {
    let out = Command::new(common::bin("msr-hil"))
        .args(["scenarios", "--schema"])
        .output()
        .expect("msr-hil scenarios --schema");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let schema: Value = serde_json::from_slice(&out.stdout).expect("the schema is JSON");
    assert_eq!(
        schema["$schema"], "https://json-schema.org/draft/2020-12/schema",
        "a draft 2020-12 schema"
    );
    jsonschema::validator_for(&schema).expect("the schema compiles")
}

/// A TOML document as the JSON value editors validate.
fn as_json(toml_text: &str) -> Value {
    let v: toml::Value = toml::from_str(toml_text).expect("TOML");
    serde_json::to_value(v).expect("JSON")
}

/// The validator's errors for `toml_text`, as text ("" when valid).
fn schema_errors(v: &jsonschema::Validator, toml_text: &str) -> String {
    let doc = as_json(toml_text);
    v.iter_errors(&doc)
        .map(|e| format!("{} at {}", e, e.instance_path))
        .collect::<Vec<_>>()
        .join("; ")
}

#[test]
fn the_scenario_schema_accepts_every_builtin_scenario_and_refuses_what_the_loader_refuses() {
    let _beside = crate::common::beside_others();
    let v = schema();
    for name in msr_shared::config::BUILTIN_SCENARIOS {
        let text = Scenario::builtin(name).unwrap().to_toml();
        let e = schema_errors(&v, &text);
        assert!(e.is_empty(), "built-in {name} against the schema: {e}");
    }
    // Files as users write them: partial tables, a named state, faults of the catalogue.
    for ok in [
        "",
        "[plant]\nki = 6.0e5\n",
        "mode = \"lockstep\"\n[controller]\nlaw = \"pd\"\n[controller.pd]\nkp = [1.0, 2.0]\n",
        "[states.contact]\nxr = [0.23215, 0.370]\nxm = 0.232\n",
        "[[faults]]\nkind = \"resolver-stuck\"\njoint = 1\nstart = \"first-contact\"\n",
        "[[faults]]\nkind = \"lvdt-open\"\nrail = \"low\"\nstart = 0.5\nduration_s = 1.0\n",
        "[rt.controller]\npriority = 0\ncpu = 1\n",
    ] {
        Scenario::default()
            .with_overrides(ok, "t")
            .unwrap_or_else(|e| panic!("{ok:?} should load: {e}"));
        let e = schema_errors(&v, ok);
        assert!(e.is_empty(), "{ok:?} against the schema: {e}");
    }
    // What the loader refuses, the schema refuses too.
    for bad in [
        "[controller.gains]\nk2 = -3.0\n",
        "[plant]\nnope = 1.0\n",
        "mode = \"fast\"\n",
        "duration_s = 0.0\n",
        "[plant]\nm1 = 0.0\n",
        "[controller]\ntorque_limit_nm = [240.0, 25.0]\n",
        "[controller.safety]\nstale_cycles = 0\n",
        "[rt.plant]\npriority = 120\n",
        "[[faults]]\nkind = \"nope\"\n",
        "[[faults]]\nkind = \"lvdt-open\"\njoint = 1\n",
        "[[faults]]\nkind = \"resolver-stuck\"\njoint = 3\n",
        "[[faults]]\nkind = \"lvdt-open\"\nrail = \"middle\"\n",
        "[states.contact]\ndq = [500.0, 0.0]\nxr = [0.2, 0.2]\n",
    ] {
        assert!(
            Scenario::default().with_overrides(bad, "t").is_err(),
            "{bad:?} should be refused by the loader"
        );
        assert!(
            !schema_errors(&v, bad).is_empty(),
            "{bad:?} should be refused by the schema"
        );
    }
}

// ---- the book ----------------------------------------------------------------------

/// How a block runs.
#[derive(Debug, Clone, PartialEq)]
enum Marker {
    /// In the default test.
    Run,
    /// Only with `MSR_HIL_BOOK_CI=1`.
    Ci,
    /// Never (its command lines are parsed only).
    NotRun,
    /// A TOML example of what is refused: the loader and the schema must refuse it.
    Refused,
}

/// One fenced block of a page.
#[derive(Debug)]
struct Block {
    /// Page and line, for the messages.
    at: String,
    /// Its info string's first word.
    lang: String,
    marker: Marker,
    /// `<!-- file: NAME -->`: also written to NAME.
    file: Option<String>,
    /// Its lines, without the fence's indentation.
    lines: Vec<String>,
}

/// Every `.md` file under `dir`, sorted.
fn pages(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "md") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The fenced blocks of a page, with the markers on the lines before each.
fn blocks(page: &Path) -> Vec<Block> {
    let text = std::fs::read_to_string(page).unwrap();
    let name = page
        .strip_prefix(root())
        .unwrap_or(page)
        .display()
        .to_string();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let l = lines[i];
        let indent = l.len() - l.trim_start().len();
        let Some(info) = l.trim_start().strip_prefix("```") else {
            i += 1;
            continue;
        };
        let lang = info.split([',', ' ']).next().unwrap_or("").to_string();
        let (mut marker, mut file) = (Marker::Run, None);
        let mut k = i;
        while k > 0 && lines[k - 1].trim_start().starts_with("<!--") {
            k -= 1;
            let m = lines[k].trim();
            if let Some(rest) = m.strip_prefix("<!-- example:") {
                let rest = rest.trim_end_matches("-->").trim();
                marker = if rest.starts_with("ci") {
                    Marker::Ci
                } else if rest.starts_with("not-run") {
                    Marker::NotRun
                } else if rest.starts_with("refused") {
                    Marker::Refused
                } else {
                    panic!("{name}:{}: unknown example marker {m:?}", k + 1)
                };
                assert!(
                    rest.contains(':'),
                    "{name}:{}: a marker says why: {m:?}",
                    k + 1
                );
            } else if let Some(rest) = m.strip_prefix("<!-- file:") {
                file = Some(rest.trim_end_matches("-->").trim().to_string());
            }
        }
        let start = i + 1;
        let mut j = start;
        while j < lines.len() && !lines[j].trim_start().starts_with("```") {
            j += 1;
        }
        let body = lines[start..j.min(lines.len())]
            .iter()
            .map(|b| {
                let cut = b.len() - b.trim_start().len();
                b[cut.min(indent)..].to_string()
            })
            .collect();
        out.push(Block {
            at: format!("{name}:{}", i + 1),
            lang,
            marker,
            file,
            lines: body,
        });
        i = j + 1;
    }
    out
}

/// One command of a block and what it should print.
#[derive(Debug)]
struct Cmd {
    text: String,
    /// Expected output lines (`None`: not compared, an `sh` block).
    expect: Option<Vec<String>>,
    /// The exit codes allowed (`(exit 1)`, `(exit 0 or 1)`).
    exit: Vec<i32>,
    background: bool,
}

/// The commands of a shell block.
fn commands(b: &Block) -> Vec<Cmd> {
    let mut out: Vec<Cmd> = Vec::new();
    let mut it = b.lines.iter().peekable();
    let console = b.lang == "console";
    while let Some(l) = it.next() {
        let first = if console {
            match l.strip_prefix("$ ") {
                Some(c) => c.to_string(),
                None => {
                    let last = out.last_mut().unwrap_or_else(|| {
                        panic!("{}: output before any `$ ` command: {l:?}", b.at)
                    });
                    last.expect.get_or_insert_with(Vec::new).push(l.clone());
                    continue;
                }
            }
        } else {
            let t = l.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            l.clone()
        };
        let mut text = first;
        while text.trim_end().ends_with('\\') {
            let Some(next) = it.next() else { break };
            text = format!("{}\n{next}", text.trim_end());
        }
        let background = text.trim_end().ends_with('&') && !text.trim_end().ends_with("&&");
        out.push(Cmd {
            text,
            expect: console.then(Vec::new),
            exit: vec![0],
            background,
        });
    }
    for c in &mut out {
        if let Some(e) = &mut c.expect {
            while e.last().is_some_and(|l| l.trim().is_empty()) {
                e.pop();
            }
            let codes: Option<Vec<i32>> = e
                .last()
                .and_then(|l| l.strip_prefix("(exit "))
                .and_then(|l| l.strip_suffix(')'))
                .and_then(|n| n.split(" or ").map(|x| x.trim().parse().ok()).collect());
            if let Some(codes) = codes {
                c.exit = codes;
                e.pop();
            }
        }
    }
    out
}

/// True when the line `got` matches `want`, where `[..]` stands for any text.
fn line_matches(want: &str, got: &str) -> bool {
    let parts: Vec<&str> = want.split("[..]").collect();
    if parts.len() == 1 {
        return want == got;
    }
    let Some(mut rest) = got.strip_prefix(parts[0]) else {
        return false;
    };
    let last = parts[parts.len() - 1];
    for p in &parts[1..parts.len() - 1] {
        match rest.find(p) {
            Some(i) => rest = &rest[i + p.len()..],
            None => return false,
        }
    }
    rest.ends_with(last) && rest.len() >= last.len()
}

/// True when the lines `got` match `want`, where a line `...` stands for any lines.
fn lines_match(want: &[String], got: &[&str]) -> bool {
    match want.first() {
        None => got.is_empty(),
        Some(w) if w.trim() == "..." => {
            (0..=got.len()).any(|skip| lines_match(&want[1..], &got[skip..]))
        }
        Some(w) => {
            !got.is_empty()
                && line_matches(w.trim_end(), got[0])
                && lines_match(&want[1..], &got[1..])
        }
    }
}

/// Splits a command line into words (quotes and backslash-newlines as a shell does, well
/// enough for the examples), stopping at a comment.
fn words(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quote: Option<char> = None;
    let mut chars = text.chars().peekable();
    let mut in_word = false;
    while let Some(c) = chars.next() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => cur.push(c),
            (None, '\'' | '"') => {
                quote = Some(c);
                in_word = true;
            }
            (None, '\\') => {
                if chars.peek() == Some(&'\n') {
                    chars.next();
                } else if let Some(n) = chars.next() {
                    cur.push(n);
                    in_word = true;
                }
            }
            (None, '#') if !in_word => break,
            (None, c) if c.is_whitespace() => {
                if in_word {
                    out.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            (None, c) => {
                cur.push(c);
                in_word = true;
            }
        }
    }
    if in_word {
        out.push(cur);
    }
    out
}

const PROGRAMS: [&str; 3] = ["msr-hil", "plant-daemon", "controller"];

/// The invocations of our programs in a command line: program and arguments.
fn invocations(text: &str) -> Vec<(String, Vec<String>)> {
    let w = words(text);
    let mut out = Vec::new();
    let mut i = 0;
    while i < w.len() {
        let base = w[i].rsplit('/').next().unwrap_or("");
        let at_command = i == 0
            || ["|", "||", "&&", ";", "&", "exec", "sudo", "nice"].contains(&w[i - 1].as_str())
            || (i >= 2 && w[i - 2] == "nice" && w[i - 1] == "-n")
            || (i >= 3 && w[i - 3] == "nice" && w[i - 2] == "-n")
            || (i >= 3 && w[i - 3] == "netns" && w[i - 2] == "exec");
        if PROGRAMS.contains(&base) && at_command {
            let mut args = Vec::new();
            let mut j = i + 1;
            while j < w.len() {
                let a = &w[j];
                if ["|", "||", "&&", ";", "&"].contains(&a.as_str())
                    || a.starts_with('>')
                    || a.starts_with("2>")
                    || a.starts_with('<')
                {
                    break;
                }
                args.push(a.clone());
                j += 1;
            }
            out.push((base.to_string(), args));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// A folder with `msr-hil`, `plant-daemon` and `controller`, all the bench's binary (it is
/// each of them under that name).
fn bin_folder(dir: &Path) -> PathBuf {
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    for p in PROGRAMS {
        let link = bin.join(p);
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(common::bin("msr-hil"), &link).unwrap();
    }
    bin
}

/// The book's instance names (`bench1`, ...) made unique to this test run, and back.
fn unique_instances(text: &str, tag: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(i) = rest.find("bench") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 5..];
        let digits: String = after.chars().take_while(|c| c.is_ascii_digit()).collect();
        let word = |c: char| c.is_alphanumeric() || c == '-' || c == '_';
        let before_ok = i == 0 || !rest[..i].ends_with(word);
        let after_ok = !after[digits.len()..].starts_with(word);
        if !digits.is_empty() && before_ok && after_ok {
            out.push_str(&format!("bench{digits}-{tag}"));
        } else {
            out.push_str("bench");
            out.push_str(&digits);
        }
        rest = &after[digits.len()..];
    }
    out.push_str(rest);
    out
}

/// Runs one page's examples in `dir`; the failures, as text.
fn run_page(blocks: &[Block], dir: &Path, path_var: &str, tag: &str, ci: bool) -> Vec<String> {
    let mut failures = Vec::new();
    let mut background: Vec<(String, Child)> = Vec::new();
    'blocks: for b in blocks {
        let runs = match b.marker {
            Marker::Run => true,
            Marker::Ci => ci,
            Marker::NotRun | Marker::Refused => false,
        };
        if b.lang == "toml" {
            if let Some(name) = &b.file {
                std::fs::write(dir.join(name), b.lines.join("\n") + "\n").unwrap();
            }
            continue;
        }
        if !runs || !matches!(b.lang.as_str(), "console" | "sh") {
            continue;
        }
        for c in commands(b) {
            let text = unique_instances(&c.text, tag);
            let mut cmd = Command::new("sh");
            cmd.current_dir(dir)
                .env("PATH", path_var)
                .env("COLUMNS", "100")
                .env_remove("MSR_HIL_BIN_DIR")
                .stdin(Stdio::null());
            if c.background {
                let t = text.trim_end().trim_end_matches('&');
                cmd.arg("-c").arg(format!("exec {t}"));
                cmd.stdout(Stdio::null()).stderr(Stdio::null());
                match cmd.spawn() {
                    Ok(child) => background.push((c.text.clone(), child)),
                    Err(e) => failures.push(format!("{}: cannot start {:?}: {e}", b.at, c.text)),
                }
                continue;
            }
            cmd.arg("-c").arg(format!("exec 2>&1\n{text}"));
            cmd.stdout(Stdio::piped());
            let start = Instant::now();
            let mut child = cmd.spawn().unwrap();
            let limit = if ci {
                Duration::from_secs(1200)
            } else {
                Duration::from_secs(240)
            };
            let status = loop {
                if let Some(s) = child.try_wait().unwrap() {
                    break Some(s);
                }
                if start.elapsed() > limit {
                    let _ = child.kill();
                    break None;
                }
                std::thread::sleep(Duration::from_millis(20));
            };
            let out = child.wait_with_output().unwrap();
            let got = String::from_utf8_lossy(&out.stdout).to_string();
            let got = got.replace(&format!("-{tag}"), "");
            let got_lines: Vec<&str> = got.lines().map(str::trim_end).collect();
            let code = status.and_then(|s| s.code());
            let mut wrong = Vec::new();
            if !code.is_some_and(|code| c.exit.contains(&code)) {
                wrong.push(format!(
                    "exit {} (expected {:?})",
                    code.map_or("none (killed: too slow)".into(), |c| c.to_string()),
                    c.exit
                ));
            }
            if let Some(want) = &c.expect
                && !lines_match(want, &got_lines)
            {
                wrong.push(format!(
                    "its output differs from the book's.\n  --- the book:\n{}\n  --- printed:\n{}",
                    want.join("\n"),
                    got_lines.join("\n")
                ));
            }
            if !wrong.is_empty() {
                failures.push(format!(
                    "{}: `{}`: {}\n  (output: {})",
                    b.at,
                    c.text,
                    wrong.join("; "),
                    got.trim_end()
                ));
                continue 'blocks;
            }
        }
    }
    for (text, mut child) in background {
        // SIGTERM, as Ctrl-C would; then SIGKILL if it lingers.
        // SAFETY: kill(2) on the pid of a child we started and have not reaped.
        unsafe {
            libc::kill(child.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline && child.try_wait().ok().flatten().is_none() {
            std::thread::sleep(Duration::from_millis(20));
        }
        if child.try_wait().ok().flatten().is_none() {
            let _ = child.kill();
            failures.push(format!("`{text}` did not stop on SIGTERM within 10 s"));
        }
        let _ = child.wait();
    }
    failures
}

/// Every block of the book.
fn book() -> Vec<(PathBuf, Vec<Block>)> {
    pages(&root().join("docs/src"))
        .into_iter()
        .map(|p| {
            let b = blocks(&p);
            (p, b)
        })
        .collect()
}

#[test]
fn every_toml_example_of_the_book_is_a_valid_scenario() {
    let _beside = crate::common::beside_others();
    let v = schema();
    let mut n = 0;
    for (_, blocks) in book() {
        for b in blocks.iter().filter(|b| b.lang == "toml") {
            let text = b.lines.join("\n");
            if b.marker == Marker::Refused {
                assert!(
                    Scenario::default().with_overrides(&text, &b.at).is_err(),
                    "{}: marked refused, but the loader takes it",
                    b.at
                );
                assert!(
                    !schema_errors(&v, &text).is_empty(),
                    "{}: marked refused, but the schema takes it",
                    b.at
                );
                n += 1;
                continue;
            }
            if let Err(e) = Scenario::default().with_overrides(&text, &b.at) {
                panic!("{}: not a valid scenario: {e}", b.at);
            }
            let e = schema_errors(&v, &text);
            assert!(e.is_empty(), "{}: refused by the schema: {e}", b.at);
            n += 1;
        }
    }
    assert!(n >= 8, "the book has TOML examples ({n} found)");
    println!("{n} TOML examples checked");
}

#[test]
fn every_command_line_of_the_book_parses() {
    let _beside = crate::common::beside_others();
    let mut n = 0;
    let mut failures = Vec::new();
    for (_, blocks) in book() {
        for b in &blocks {
            if matches!(b.lang.as_str(), "bash" | "shell") {
                failures.push(format!(
                    "{}: use ```console or ```sh for shell examples",
                    b.at
                ));
            }
            if !matches!(b.lang.as_str(), "console" | "sh") {
                continue;
            }
            for c in commands(b) {
                // A refusal of clap's own (`error: invalid value ...`, exit 2) is shown
                // on purpose: the example runner checks that it is refused so.
                let refused_by_clap = c.exit == [2]
                    && c.expect
                        .as_ref()
                        .is_some_and(|e| e.first().is_some_and(|l| l.starts_with("error: ")));
                if refused_by_clap {
                    continue;
                }
                for (program, args) in invocations(&c.text) {
                    n += 1;
                    let out = Command::new(common::bin("msr-hil"))
                        .args(["docs", "parse", &program])
                        .args(&args)
                        .output()
                        .unwrap();
                    if !out.status.success() {
                        failures.push(format!(
                            "{}: `{program} {}` does not parse: {}",
                            b.at,
                            args.join(" "),
                            String::from_utf8_lossy(&out.stderr).trim()
                        ));
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(n >= 40, "the book has command lines ({n} found)");
    println!("{n} command lines parsed");
}

/// Runs the book's examples (with `MSR_HIL_BOOK_CI=1` also those marked `ci`).
#[test]
fn every_shell_example_of_the_book_runs_and_prints_what_the_book_says() {
    let _beside = crate::common::beside_others();
    let ci = std::env::var("MSR_HIL_BOOK_CI").is_ok_and(|v| v == "1");
    let tmp = common::temp_dir("book");
    let bin = bin_folder(tmp.path());
    let path_var = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let tag = format!("d{}", std::process::id());
    let (mut failures, mut ran, mut skipped) = (Vec::new(), 0, 0);
    for (page, blocks) in book() {
        let runs = |b: &Block| {
            matches!(b.lang.as_str(), "console" | "sh")
                && (b.marker == Marker::Run || (ci && b.marker == Marker::Ci))
        };
        let n: usize = blocks
            .iter()
            .filter(|b| runs(b))
            .map(|b| commands(b).len())
            .sum();
        skipped += blocks
            .iter()
            .filter(|b| matches!(b.lang.as_str(), "console" | "sh") && !runs(b))
            .count();
        if n == 0 {
            continue;
        }
        let name = page.file_stem().unwrap().to_string_lossy().to_string();
        let dir = tmp.path().join(format!("{}-{name}", ran));
        std::fs::create_dir_all(&dir).unwrap();
        let start = Instant::now();
        let f = run_page(&blocks, &dir, &path_var, &tag, ci);
        println!(
            "{}: {n} commands in {:.1} s{}",
            page.strip_prefix(root()).unwrap_or(&page).display(),
            start.elapsed().as_secs_f64(),
            if f.is_empty() { "" } else { ", FAILED" }
        );
        failures.extend(f);
        ran += n;
    }
    println!("{ran} commands run, {skipped} blocks not run here (marked ci or not-run)");
    assert!(failures.is_empty(), "\n{}", failures.join("\n\n"));
    assert!(ran >= 20, "the book has runnable examples ({ran} found)");
}

#[test]
fn the_matcher_takes_wildcards_and_nothing_else() {
    let _beside = crate::common::beside_others();
    let w = |s: &[&str]| s.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    assert!(lines_match(&w(&["a", "...", "c"]), &["a", "b", "b", "c"]));
    assert!(lines_match(&w(&["a", "...", "c"]), &["a", "c"]));
    assert!(!lines_match(&w(&["a", "c"]), &["a", "b", "c"]));
    assert!(line_matches("x [..] y", "x 12 µs y"));
    assert!(!line_matches("x [..] y", "x 12 µs z"));
    assert!(line_matches("[..]end", "the end"));
    let b = Block {
        at: "t".into(),
        lang: "console".into(),
        marker: Marker::Run,
        file: None,
        lines: w(&[
            "$ a \\",
            "  b",
            "out",
            "(exit 0 or 1)",
            "$ c &",
            "$ d",
            "(exit 2)",
        ]),
    };
    let c = commands(&b);
    assert_eq!(c.len(), 3);
    assert_eq!(
        (c[0].text.as_str(), c[0].exit.as_slice()),
        ("a \\\n  b", &[0, 1][..])
    );
    assert_eq!(c[0].expect, Some(w(&["out"])));
    assert!(c[1].background && !c[2].background);
    assert_eq!(c[2].exit, vec![2]);
    assert!(!line_matches("a[..]a", "a"));
    assert_eq!(
        unique_instances("--instance bench1 --link bench x-bench2", "t"),
        "--instance bench1-t --link bench x-bench2"
    );
    assert_eq!(
        invocations("ip netns exec msr-c controller --scenario paper > x.log 2>&1 &"),
        vec![("controller".to_string(), w(&["--scenario", "paper"]))]
    );
    assert!(invocations("install -m 755 target/release/plant-daemon /usr/local/bin/").is_empty());
    assert_eq!(
        invocations("nice -n 19 msr-hil scenarios"),
        vec![("msr-hil".to_string(), w(&["scenarios"]))]
    );
    assert_eq!(
        invocations("msr-hil tune --instance b get   # gains"),
        vec![(
            "msr-hil".to_string(),
            w(&["tune", "--instance", "b", "get"])
        )]
    );
}
