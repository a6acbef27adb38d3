//! Bad input is refused at once, with exit 2 and a message that names what is wrong and
//! what is allowed; nothing is silently changed. Each test is an attack that once got
//! through (a panic, a value dropped or defaulted without a word, a fault never injected),
//! kept here so it stays found.

use crate::common::*;
use std::process::Output;

/// The options of `bin [sub]` that take a number of seconds: those its `--help` shows as
/// `--NAME <SECONDS>` (every duration option is, the binaries' own tests check that).
fn duration_options(bin: &str, sub: Option<&str>) -> Vec<String> {
    let mut args: Vec<&str> = sub.into_iter().collect();
    args.push("--help");
    let o = run(bin, &args);
    assert_eq!(o.status.code(), Some(0), "{bin} {args:?}: {}", text(&o));
    let help = String::from_utf8_lossy(&o.stdout).into_owned();
    let mut found = Vec::new();
    for word in help.split_whitespace().collect::<Vec<_>>().windows(2) {
        if word[1] == "<SECONDS>"
            && let Some(name) = word[0].strip_prefix("--")
        {
            found.push(format!("--{name}"));
        }
    }
    found.dedup();
    found
}

/// The subcommands `msr-hil --help` lists (but `help`).
fn subcommands() -> Vec<String> {
    let o = run("msr-hil", &["--help"]);
    let help = String::from_utf8_lossy(&o.stdout).into_owned();
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        // A name is indented by two; a description's wrapped lines by more.
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .filter(|s| s != "help")
        .collect()
}

/// Asserts that `o` is a refusal: exit 2, no panic, and stderr holds every one of
/// `needles`.
fn assert_refused(o: &Output, what: &str, needles: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{what}: {}", text(o));
    assert!(!err.contains("panicked"), "{what}: {err}");
    for n in needles {
        assert!(err.contains(n), "{what}: stderr lacks {n:?}: {err}");
    }
}

/// A short lockstep run into `out` with the options `extra` (e.g. `--config FILE`).
fn lockstep_run(out: &std::path::Path, extra: &[&str]) -> Output {
    let mut args = extra.to_vec();
    args.extend(["--mode", "lockstep", "--duration", "0.05"]);
    run_bench(out, &args)
}

/// A duration too large for a `Duration` (1e20 s) given to any duration option of any
/// binary is refused naming the option and its range; it used to panic (exit 101) in
/// `tune --timeout`, `watch --wait`, `live --wait`, `run --live-wait` and `controller
/// --startup-timeout`. So are a negative one, NaN and infinity.
#[test]
fn every_duration_option_refuses_what_a_duration_cannot_hold() {
    let _beside = crate::common::beside_others();
    let mut cases: Vec<(&str, Option<String>, String)> = Vec::new();
    for sub in subcommands() {
        for opt in duration_options("msr-hil", Some(&sub)) {
            cases.push(("msr-hil", Some(sub.clone()), opt));
        }
    }
    for bin in ["plant-daemon", "controller"] {
        for opt in duration_options(bin, None) {
            cases.push((bin, None, opt));
        }
    }
    let named = |bin: &str, sub: Option<&str>, opt: &str| {
        cases
            .iter()
            .any(|(b, s, o)| *b == bin && s.as_deref() == sub && o == opt)
    };
    // The options the attack found panicking, and a few more: all are in the help.
    for (bin, sub, opt) in [
        ("msr-hil", Some("tune"), "--timeout"),
        ("msr-hil", Some("watch"), "--wait"),
        ("msr-hil", Some("watch"), "--interval"),
        ("msr-hil", Some("live"), "--wait"),
        ("msr-hil", Some("run"), "--live-wait"),
        ("msr-hil", Some("run"), "--duration"),
        ("msr-hil", Some("faults"), "--duration"),
        ("msr-hil", Some("bridge"), "--peer-timeout"),
        ("controller", None, "--startup-timeout"),
        ("controller", None, "--duration"),
        ("plant-daemon", None, "--startup-timeout"),
    ] {
        assert!(
            named(bin, sub, opt),
            "{bin} {sub:?} {opt} not found: {cases:?}"
        );
    }
    for (bin, sub, opt) in &cases {
        for bad in ["1e20", "-1", "nan", "inf"] {
            let mut args: Vec<&str> = sub.iter().map(String::as_str).collect();
            args.extend([opt.as_str(), bad]);
            let o = run(bin, &args);
            assert_refused(
                &o,
                &format!("{bin} {args:?}"),
                &[
                    &format!("invalid value for `{opt}`: {bad}"),
                    "allowed: a number of seconds in ",
                ],
            );
        }
    }
    // `run --live-wait` with the `--live` it requires: refused before the run starts.
    let dir = temp_dir("huge-live-wait");
    let o = run_in(
        &dir,
        "msr-hil",
        &["run", "--live", "0", "--live-wait", "1e20", "--no-rt"],
    );
    assert_refused(&o, "run --live-wait", &["`--live-wait`: 1e20"]);
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "nothing written"
    );
}

/// A scenario file whose `[rt.controller]` names only `cpu` runs the controller with the
/// other defaults of that table (SCHED_FIFO 80, memory locked, cpu_dma_latency held), as
/// the same table given with `--config` does; it once ran it at SCHED_OTHER without its
/// RT settings. The resolved scenario the run wrote says so.
#[test]
fn a_partial_table_in_a_scenario_file_keeps_the_defaults_it_does_not_name() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("partial-table");
    let partial = "mode = \"lockstep\"\n[rt.controller]\ncpu = 1\n[rt.plant]\npriority = 50\n";
    let file = dir.join("partial.toml");
    std::fs::write(&file, partial).unwrap();
    let mut resolved = Vec::new();
    for (name, how) in [("file", "--scenario"), ("config", "--config")] {
        let out = dir.join(name);
        let o = lockstep_run(&out, &[how, file.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(0), "{how}: {}", text(&o));
        // The file as written (read as TOML, not as a scenario, which has defaults).
        let text = std::fs::read_to_string(out.join("scenario.toml")).unwrap();
        let t: toml::Table = toml::from_str(&text).unwrap();
        let rt = |side: &str, key: &str| t["rt"][side].get(key).cloned();
        let d = msr_shared::config::RtSettings::default();
        let int = |v: i64| Some(toml::Value::Integer(v));
        let yes = Some(toml::Value::Boolean(true));
        assert_eq!(
            rt("controller", "priority"),
            int(d.controller.priority.into()),
            "{how}"
        );
        assert_eq!(rt("controller", "lock_memory"), yes, "{how}");
        assert_eq!(rt("controller", "dma_latency"), yes, "{how}");
        assert_eq!(rt("controller", "cpu"), int(1), "{how}");
        assert_eq!(rt("plant", "priority"), int(50), "{how}");
        assert_eq!(
            rt("plant", "cpu"),
            int(d.plant.cpu.unwrap() as i64),
            "{how}"
        );
        let sc = msr_shared::Scenario::from_toml_str(&text, "scenario.toml").unwrap();
        assert_eq!(sc.controller, msr_shared::Scenario::default().controller);
        resolved.push(t["rt"].clone());
    }
    assert_eq!(resolved[0], resolved[1], "a file and --config agree");
}

/// An array longer (or shorter) than its field is refused, in a scenario file as with
/// `--config`, naming the field and the length; a scenario file once dropped the elements
/// past the length and ran.
#[test]
fn an_over_long_array_is_refused_in_a_scenario_file_as_with_config() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("over-long");
    for (doc, field, n) in [
        (
            "[controller.gains]\nk3 = [185, 170, 1]\n",
            "controller.gains.k3",
            2,
        ),
        ("[plant]\nxr0 = [0.008, 0.481, 0.0]\n", "plant.xr0", 2),
        (
            "[controller]\ntheta_r0 = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n",
            "controller.theta_r0",
            10,
        ),
    ] {
        let file = dir.join("long.toml");
        std::fs::write(&file, doc).unwrap();
        for how in ["--scenario", "--config"] {
            let out = dir.join("run");
            let o = lockstep_run(&out, &[how, file.to_str().unwrap()]);
            assert_refused(
                &o,
                &format!("{how} {doc}"),
                &[
                    &format!("`{field}`"),
                    &format!("an array of exactly {n} elements"),
                ],
            );
            assert!(!out.exists(), "{how} {doc}: no run folder");
        }
    }
}

/// The bench's process and CPU faults act on the wall clock, which a lockstep run does
/// not follow: declared in a lockstep run, each is refused naming the fault and the mode
/// (they were accepted, and a fault due at 0.35 s of the bench's clock was injected
/// wherever the faster-than-real-time loop then was, or not at all once it had ended).
#[test]
fn a_bench_fault_in_a_lockstep_run_is_refused_naming_fault_and_mode() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("bench-fault-lockstep");
    for kind in ["controller-kill", "plant-stall", "cpu-hog"] {
        let file = dir.join(format!("{kind}.toml"));
        std::fs::write(
            &file,
            format!("[[faults]]\nkind = \"{kind}\"\nstart = 0.35\nduration_s = 0.1\n"),
        )
        .unwrap();
        let out = dir.join("run");
        let o = run_bench(
            &out,
            &[
                "--config",
                file.to_str().unwrap(),
                "--mode",
                "lockstep",
                "--duration",
                "1",
            ],
        );
        assert_refused(
            &o,
            kind,
            &[
                "faults[0].kind",
                &format!("{kind} in a lockstep run"),
                "--mode realtime",
            ],
        );
        assert!(!out.exists(), "{kind}: no run folder");
    }
}

/// `msr-hil faults --duration` 0 or NaN is refused before anything runs (every entry used
/// to run and be reported "the run failed ... run.mcap unreadable"); a run too short for
/// its fault to start says that the fault never activated (it was reported "rode
/// through").
#[test]
fn a_campaign_too_short_for_its_fault_says_it_never_activated() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("campaign-short");
    let out = dir.join("faults");
    for bad in ["0", "nan", "-1"] {
        let o = run(
            "msr-hil",
            &[
                "faults",
                "--only",
                "lvdt-open",
                "--duration",
                bad,
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert_refused(
            &o,
            bad,
            &[&format!("invalid value for `--duration`: {bad}")],
        );
        assert!(!out.exists(), "--duration {bad}: nothing ran");
    }
    // lvdt-open starts 50 ms after first contact (≈ 0.30 s): a 0.1 s run ends first.
    let o = run(
        "msr-hil",
        &[
            "faults",
            "--only",
            "lvdt-open",
            "--duration",
            "0.1",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let rows = json_file(&out.join("faults.json"));
    let row = &rows[0];
    assert_eq!(row["fault"], "lvdt-open", "{rows}");
    assert!(
        row["active_s"].is_null() && row["detected"] == false,
        "{row}"
    );
    let response = row["response"].as_str().unwrap();
    assert!(
        response.starts_with("NEVER ACTIVATED: the run ended at 0.100 s"),
        "{response}"
    );
    assert!(!response.contains("rode through"), "{response}");
}

/// `run --attach` records the standing daemon's own scenario and the controller's own
/// run: every option of a run of its own is refused by name, `--scenario paper` (the
/// default's name) and the remote controller's options included, which got through and
/// were ignored.
#[test]
fn attach_refuses_every_option_of_a_run_of_its_own_by_name() {
    let _beside = crate::common::beside_others();
    let inst = instance("attach-opts");
    for (extra, flags) in [
        (vec!["--scenario", "paper"], vec!["--scenario"]),
        (vec!["--mode", "realtime"], vec!["--mode"]),
        (
            vec!["--remote-controller", "loopback"],
            vec!["--remote-controller"],
        ),
        (
            vec!["--remote-controller", "loopback", "--network-outage", "1:1"],
            vec!["--remote-controller", "--network-outage"],
        ),
        (
            vec![
                "--remote-controller",
                "tcp/127.0.0.1:7447",
                "--remote-listen",
            ],
            vec!["--remote-controller", "--remote-listen"],
        ),
    ] {
        let mut args = vec!["run", "--attach", &inst, "--quiet"];
        args.extend(&extra);
        let o = run("msr-hil", &args);
        let given = flags.join(", ");
        assert_refused(
            &o,
            &format!("{extra:?}"),
            &[&format!("{given} cannot be given with it")],
        );
    }
}

/// Smaller refusals, each once let through: `tune set` naming a parameter twice (the
/// last value was kept), a live fault's start (accepted and ignored: it started at once),
/// `latency --pings 0` (ran one ping).
#[test]
fn what_would_be_ignored_is_refused() {
    let _beside = crate::common::beside_others();
    let o = run(
        "msr-hil",
        &[
            "tune",
            "--instance",
            "nobody-here",
            "set",
            "k2=0.5",
            "k2=0.6",
        ],
    );
    assert_refused(&o, "tune set k2 twice", &["k2 is given twice"]);
    let o = run(
        "msr-hil",
        &[
            "fault",
            "--instance",
            "nobody-here",
            "lvdt-open",
            "start=first-contact",
        ],
    );
    assert_refused(
        &o,
        "fault start=",
        &["start is not a parameter of a live lvdt-open", "--duration"],
    );
    let o = run(
        "msr-hil",
        &[
            "fault",
            "--instance",
            "nobody-here",
            "resolver-stuck",
            "joint=1",
            "joint=2",
        ],
    );
    assert_refused(&o, "fault joint twice", &["joint is given twice"]);
    let dir = temp_dir("pings-0");
    let o = run_in(&dir, "msr-hil", &["latency", "--pings", "0"]);
    assert_refused(&o, "latency --pings 0", &["--pings"]);
    assert!(!dir.join("runs").exists(), "nothing measured, no folder");
}

/// A command refused for its options leaves nothing behind: `latency
/// --remote-controller` with a bad endpoint made an empty folder, `run --live` on a busy
/// port left run.mcap and scenario.toml.
#[test]
fn a_refused_command_leaves_no_folder() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("refused-no-folder");
    let out = dir.join("out");
    let o = run_in(
        &dir,
        "msr-hil",
        &[
            "latency",
            "--remote-controller",
            "nonsense",
            "--duration",
            "1",
        ],
    );
    assert_refused(&o, "latency bad endpoint", &["nonsense"]);
    let o = run_in(
        &dir,
        "msr-hil",
        &[
            "latency",
            "--remote-controller",
            "nonsense",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_refused(&o, "latency bad endpoint --out", &["nonsense"]);
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port().to_string();
    let o = run_bench(
        &out,
        &["--live", &port, "--mode", "lockstep", "--duration", "0.1"],
    );
    assert_refused(&o, "run --live busy", &["--live", &port]);
    assert!(
        !out.exists(),
        "no run folder: {:?}",
        std::fs::read_dir(&out).ok().map(|d| d.count())
    );
    assert!(!dir.join("runs").exists(), "no automatic folder");
}

/// `replay --out` and `recover -o` refuse to write over what is there unless --force (they
/// wrote over it); a replay's error says its cause once (it said it twice).
#[test]
fn replay_and_recover_never_write_over_without_force() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("no-overwrite");
    let runf = dir.join("run");
    let o = run_bench(&runf, &["--mode", "lockstep", "--duration", "0.2"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let mcap = runf.join("run.mcap");
    let cfg = dir.join("k2.toml");
    std::fs::write(&cfg, "[controller.gains]\nk2 = 0.5\n").unwrap();
    let what_if = dir.join("what-if");
    let replay = |extra: &[&str]| {
        let mut a = vec![
            "replay",
            mcap.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            what_if.to_str().unwrap(),
        ];
        a.extend(extra);
        run("msr-hil", &a)
    };
    let o = replay(&[]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let written = std::fs::metadata(what_if.join("replay.mcap"))
        .unwrap()
        .modified()
        .unwrap();
    let o = replay(&[]);
    assert_refused(
        &o,
        "replay over",
        &["already holds files", "replay.mcap", "--force"],
    );
    let now = std::fs::metadata(what_if.join("replay.mcap"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(written, now, "replay.mcap untouched");
    let o = replay(&["--force"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    let fixed = dir.join("fixed.mcap");
    std::fs::write(&fixed, "keep me").unwrap();
    let o = run(
        "msr-hil",
        &[
            "recover",
            mcap.to_str().unwrap(),
            "-o",
            fixed.to_str().unwrap(),
        ],
    );
    assert_refused(&o, "recover over", &["fixed.mcap exists", "--force"]);
    assert_eq!(std::fs::read_to_string(&fixed).unwrap(), "keep me");
    let o = run(
        "msr-hil",
        &[
            "recover",
            mcap.to_str().unwrap(),
            "-o",
            fixed.to_str().unwrap(),
            "--force",
        ],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));

    let missing = dir.join("missing.mcap");
    let o = run("msr-hil", &["replay", missing.to_str().unwrap()]);
    assert_refused(&o, "replay missing", &["missing.mcap"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}

/// A lock file a killed process left in the bench's iceoryx2 folder (its holder could
/// not remove it) is removed by the next process that takes a lock: the folder does not
/// fill up with the files of finished runs.
#[test]
fn a_killed_holders_lock_file_does_not_stay() {
    let _beside = crate::common::beside_others();
    let dir = temp_dir("stale-locks");
    let root = format!("{}/", dir.join("iox2").display());
    let env = [(msr_shared::services::IOX2_ROOT_ENV, root.as_str())];
    let locks = dir.join("iox2").join(msr_shared::instance_lock::LOCKS_DIR);
    let spawn = |inst: &str| {
        std::process::Command::new(bin("controller"))
            .args(["--instance", inst, "--no-rt", "--startup-timeout", "60"])
            .envs(env)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap()
    };
    let killed = instance("killed");
    let mut c = spawn(&killed);
    let file = locks.join(format!("{killed}.controller.lock"));
    assert!(
        poll(
            std::time::Duration::from_secs(20),
            std::time::Duration::from_millis(20),
            // Named: its pid written (the moment between creating the file and naming
            // its holder is another case, an old unnamed file, swept by age).
            || {
                std::fs::read_to_string(&file)
                    .is_ok_and(|t| t.starts_with("pid="))
                    .then_some(())
            }
        )
        .is_some(),
        "the controller took its lock"
    );
    c.kill().unwrap();
    c.wait().unwrap();
    assert!(file.exists(), "SIGKILL leaves the file");
    let o = std::process::Command::new(bin("controller"))
        .args([
            "--instance",
            &instance("next"),
            "--no-rt",
            "--startup-timeout",
            "0.2",
        ])
        .envs(env)
        .output()
        .unwrap();
    assert!(o.status.code().is_some(), "{}", text(&o));
    assert!(
        !file.exists(),
        "the next controller's lock removed the stale file"
    );
    let left: Vec<_> = std::fs::read_dir(&locks)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert!(left.is_empty(), "{left:?}");
}
