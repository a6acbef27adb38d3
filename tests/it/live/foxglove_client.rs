//! The live server driven by Foxglove's own client: `@foxglove/ws-protocol`'s
//! `FoxgloveClient` under node, decoding the CDR with `@foxglove/rosmsg2-serialization`
//! (tests/foxglove-client/client.mjs; `.ci/run` installs it with `npm ci`). Real benches,
//! real sockets, the recorded run.mcap as the reference.
//!
//! The client is installed by the tests themselves, from its lock file (`npm ci`), into the
//! test build's own folder (`CARGO_TARGET_TMPDIR`), once per build of the client's files.
//! Where node and npm were not found when the tests were built, these tests are reported
//! as ignored, with that reason (the probe is `build.rs`).

use crate::common::{
    free_port, instance, recording, run, signal, spawn_bench, streams, temp_dir, wait_timeout,
};
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

/// The client's sources in the repository.
fn client_sources() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove-client")
}

/// The installed client: its sources copied into the test build's folder and `npm ci` run
/// there from the lock file, once (a file lock keeps two test processes from installing
/// at once; the lock file's hash decides whether an earlier install is still current).
fn client_dir() -> PathBuf {
    static INSTALLED: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    INSTALLED
        .get_or_init(install_client)
        .clone()
        .unwrap_or_else(|e| panic!("Foxglove's client could not be installed: {e}"))
}

fn install_client() -> Result<PathBuf, String> {
    let src = client_sources();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("foxglove-client");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let lock = std::fs::File::create(dir.join(".install-lock"))
        .map_err(|e| format!("{}: {e}", dir.display()))?;
    // SAFETY: flock(2) on a descriptor this function owns; released when `lock` is closed.
    if unsafe { libc::flock(std::os::fd::AsRawFd::as_raw_fd(&lock), libc::LOCK_EX) } != 0 {
        return Err(format!("cannot lock {}", dir.display()));
    }
    for f in ["client.mjs", "package.json", "package-lock.json"] {
        std::fs::copy(src.join(f), dir.join(f)).map_err(|e| format!("copy {f}: {e}"))?;
    }
    let want = std::fs::read(src.join("package-lock.json")).map_err(|e| e.to_string())?;
    let stamp = dir.join("node_modules/.installed-from-lock");
    let current = std::fs::read(&stamp).is_ok_and(|had| had == want)
        && dir.join("node_modules/@foxglove/ws-protocol").is_dir();
    if !current {
        let o = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
            .current_dir(&dir)
            .stdin(Stdio::null())
            .output()
            .map_err(|e| format!("cannot run npm: {e}"))?;
        if !o.status.success() {
            return Err(format!(
                "`npm ci` in {} failed ({}): {}",
                dir.display(),
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            ));
        }
        std::fs::write(&stamp, &want).map_err(|e| e.to_string())?;
    }
    Ok(dir)
}

/// Starts the node client (`client.mjs MODE ws://127.0.0.1:PORT ARGS...`).
fn node_client(mode: &str, port: u16, args: &[&str]) -> Child {
    Command::new("node")
        .arg(client_dir().join("client.mjs"))
        .arg(mode)
        .arg(format!("ws://127.0.0.1:{port}"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cannot start node")
}

/// The client's one-line JSON report.
fn report(o: &Output) -> Value {
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "the node client failed: {out}\n{err}");
    serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("no report ({e}): {out}\n{err}"))
}

fn topic<'a>(r: &'a Value, name: &str) -> &'a Value {
    let t = &r["topics"][name];
    assert!(t.is_object(), "no topic {name} in {r}");
    t
}

/// Every decoded message of a topic: decoded without error, nothing left over, the frame's
/// timestamp equal to the message's stamp.
fn assert_clean(r: &Value, name: &str) {
    let t = topic(r, name);
    for k in ["decodeErrors", "trailingBytes", "stampMismatch"] {
        assert_eq!(t[k].as_u64(), Some(0), "{name}: {k} in {t}");
    }
    assert!(t.get("schemaError").is_none(), "{name}: {t}");
}

#[test]
#[cfg_attr(not(msr_node), ignore = "needs node and npm (Foxglove's own client)")]
fn foxglove_client_gets_a_whole_lockstep_run_and_the_close_code() {
    let _beside = crate::common::beside_others();
    let inst = instance("fgstream");
    let dir = temp_dir("fgstream");
    let out = dir.join("run");
    let port = free_port();
    // The client first: it retries until the server listens, then subscribes to every
    // channel; the run waits for that subscription (--live-wait's default) and so streams
    // from its first cycle. The client stays until the server closes at the run's end.
    let client = node_client(
        "stream",
        port,
        &["--close", "server", "--max-seconds", "120"],
    );
    let bench = spawn_bench(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "3",
            "--instance",
            &inst,
            "--live",
            &port.to_string(),
        ],
    );
    let b = wait_timeout(bench, Duration::from_secs(120));
    let (bout, berr) = streams(&b);
    assert_eq!(b.status.code(), Some(0), "{bout}\n{berr}");
    assert!(
        bout.contains("waiting up to 30 s for a client to subscribe"),
        "{bout}"
    );
    assert!(bout.contains("live: a client subscribed after"), "{bout}");
    let r = report(&wait_timeout(client, Duration::from_secs(60)));
    eprintln!("client report: {r}");
    assert_eq!(r["protocol"], "foxglove.websocket.v1", "{r}");
    let caps = r["serverInfo"]["capabilities"].to_string();
    assert!(caps.contains("\"parameters\""), "{caps}");

    // Every recorded telemetry and plant message reached the client, decoded by Foxglove's
    // own CDR reader without an error.
    let data = recording(&out);
    assert_clean(&r, "/msr/controller");
    assert_clean(&r, "/msr/plant");
    let ctrl = topic(&r, "/msr/controller");
    assert_eq!(
        ctrl["received"].as_u64(),
        Some(data.controller.len() as u64),
        "telemetry: {ctrl}"
    );
    assert_eq!(
        topic(&r, "/msr/plant")["received"].as_u64(),
        Some(data.plant.len() as u64),
        "plant truth"
    );
    assert_eq!(
        ctrl["first"]["seq"].as_u64(),
        Some(data.controller[0].header.seq)
    );
    let last = data.controller.last().expect("telemetry");
    assert_eq!(ctrl["last"]["seq"].as_u64(), Some(last.header.seq));
    assert_eq!(
        ctrl["last"]["status"].as_u64(),
        Some(u64::from(last.status))
    );
    // The events after the subscription (the children's start, their exits).
    let events = topic(&r, "/msr/events");
    assert!(events["received"].as_u64() > Some(0), "{events}");
    assert_eq!(events["decodeErrors"].as_u64(), Some(0), "{events}");
    assert!(bout.contains("0 messages dropped"), "{bout}");

    // The server closed at the run's end with a clean close handshake.
    assert_eq!(r["close"]["code"].as_u64(), Some(1000), "{r}");
    assert_eq!(r["close"]["reason"], "the run has ended", "{r}");
}

#[test]
#[cfg_attr(not(msr_node), ignore = "needs node and npm (Foxglove's own client)")]
fn foxglove_client_sets_parameters_through_live_tuning_and_closes_promptly() {
    let _beside = crate::common::beside_others();
    let inst = instance("fgparams");
    let dir = temp_dir("fgparams");
    let out = dir.join("run");
    let port = free_port();
    let port_s = port.to_string();
    let bench = spawn_bench(
        &out,
        &[
            "--mode",
            "lockstep",
            "--duration",
            "600",
            "--instance",
            &inst,
            "--live",
            &port_s,
            "--live-wait",
            "0",
        ],
    );
    // The controller is up once `tune get` answers.
    let g = run("msr-hil", &["tune", "--instance", &inst, "get"]);
    assert!(g.status.success(), "{:?}", streams(&g));

    // A client that closes by itself (code 1000) once it has 200 messages of each CDR
    // channel: the server answers its close at once, echoing its code.
    let streamer = node_client(
        "stream",
        port,
        &["--close", "client", "--min", "200", "--close-code", "1000"],
    );
    let params = node_client(
        "params",
        port,
        &["k2", "0.8", "limit[0]", "500", "--max-seconds", "60"],
    );
    let s = report(&wait_timeout(streamer, Duration::from_secs(60)));
    let p = report(&wait_timeout(params, Duration::from_secs(90)));
    signal(bench.id() as i32, libc::SIGINT);
    let b = wait_timeout(bench, Duration::from_secs(60));
    let (bout, berr) = streams(&b);
    assert!(berr.contains("interrupted by Ctrl-C"), "{bout}\n{berr}");
    eprintln!("stream client: {s}\nparameters client: {p}");

    assert_clean(&s, "/msr/controller");
    assert_clean(&s, "/msr/plant");
    assert_eq!(s["close"]["code"].as_u64(), Some(1000), "{s}");
    let after = s["close"]["after_ask_ms"].as_f64().expect("close time");
    eprintln!("close handshake: {after} ms after the client's close()");
    // Unanswered, the client's close ends after its own time-out with code 1006.
    assert!(after < 5000.0, "{s}");

    // Parameters: every gain and limit, with the values in force.
    let caps = p["serverInfo"]["capabilities"].to_string();
    assert!(caps.contains("parametersSubscribe"), "{caps}");
    let answers = p["parameterValues"].as_array().expect("answers");
    let by_id = |id: &str| -> &Value {
        answers
            .iter()
            .find(|a| a["id"] == id)
            .unwrap_or_else(|| panic!("no answer {id}: {p}"))
    };
    let value = |a: &Value, name: &str| -> Option<f64> {
        a["parameters"]
            .as_array()?
            .iter()
            .find(|x| x["name"] == name)?["value"]
            .as_f64()
    };
    let all = by_id("get-all");
    assert_eq!(
        all["parameters"].as_array().map(Vec::len),
        Some(msr_shared::tuning::PARAMS.len()),
        "{all}"
    );
    for name in msr_shared::tuning::PARAMS {
        assert!(value(all, name).is_some(), "{name} missing: {all}");
    }
    assert_eq!(value(all, "k2"), Some(0.9));
    assert_eq!(value(all, "limit[0]"), Some(60.0));
    assert_eq!(all["parameters"][0]["type"], "float64");
    // The valid set: its new value back, and the cycle it took effect at.
    assert_eq!(value(by_id("set-good"), "k2"), Some(0.8));
    let statuses = p["statuses"].as_array().expect("statuses");
    let ok = statuses
        .iter()
        .find(|s| s["level"] == 0)
        .unwrap_or_else(|| panic!("no info status: {p}"));
    let msg = ok["message"].as_str().unwrap_or("");
    let cycle: u64 = msg
        .rsplit("applied at cycle ")
        .next()
        .and_then(|c| c.trim().parse().ok())
        .unwrap_or_else(|| panic!("no cycle in {msg:?}"));
    assert!(msg.starts_with("k2 = 0.8"), "{msg}");
    // The refused set: an error naming the parameter and the allowed range; nothing
    // changed.
    let err = statuses
        .iter()
        .find(|s| s["level"] == 2)
        .unwrap_or_else(|| panic!("no error status: {p}"));
    let emsg = err["message"].as_str().unwrap_or("");
    assert!(
        emsg.contains("refused limit[0] = 500, nothing changed")
            && emsg.contains("limit[0]")
            && emsg.contains("(0, 60]"),
        "{emsg}"
    );
    assert_eq!(value(by_id("set-bad"), "limit[0]"), Some(60.0));
    let now = by_id("get-after");
    assert_eq!(
        (value(now, "k2"), value(now, "limit[0]")),
        (Some(0.8), Some(60.0))
    );
    // The subscription to updates saw the change (from the recorded tuning event).
    assert!(
        answers
            .iter()
            .any(|a| a.get("id").is_none() && value(a, "k2") == Some(0.8)),
        "no parameter update: {p}"
    );
    // FoxgloveClient.close() sends a close frame without a code: the server's answer has
    // none either, which the socket reports as 1005 ("no status code"), not 1006.
    assert_eq!(p["close"]["code"].as_u64(), Some(1005), "{p}");

    // The change is the same recorded `tuning` event as `msr-hil tune`'s, at that cycle.
    let data = recording(&out);
    let tunings: Vec<&Value> = data
        .events
        .iter()
        .filter(|e| e["kind"] == "tuning")
        .collect();
    assert_eq!(tunings.len(), 1, "{tunings:?}");
    assert_eq!(tunings[0]["source"], "controller");
    assert_eq!(tunings[0]["cycle"].as_u64(), Some(cycle));
    assert_eq!(
        tunings[0]["changes"],
        serde_json::json!({"k2": 0.8}),
        "{tunings:?}"
    );
    // And the law ran with it from that cycle on: the replay with the recorded tuning
    // matches bit for bit.
    let mcap = out.join("run.mcap").display().to_string();
    let r = run("msr-hil", &["replay", &mcap]);
    let (rout, rerr) = streams(&r);
    assert!(r.status.success(), "{rout}\n{rerr}");
    assert!(
        rout.contains("1 recorded tuning change(s) applied"),
        "{rout}"
    );
}

#[test]
fn live_says_what_it_waits_for_and_announces_only_a_found_bench() {
    let _beside = crate::common::beside_others();
    let port = free_port();
    let o = run(
        "msr-hil",
        &[
            "live",
            "--instance",
            &instance("nobench"),
            "--port",
            &port.to_string(),
            "--wait",
            "0.5",
        ],
    );
    let (out, err) = streams(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(
        out.contains("live: waiting up to 0.5 s for bench instance"),
        "{out}"
    );
    assert!(
        !out.contains("ws://"),
        "announced before the bench was found: {out}"
    );
    assert!(err.contains("no bench instance"), "{err}");
    let o = run("msr-hil", &["live", "--instance", "x", "--wait", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        streams(&o).1.contains("invalid value for `--wait`"),
        "{:?}",
        streams(&o)
    );
}
