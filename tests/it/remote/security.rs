//! Who may link a bridge, on this host's loopback (no root needed; the same over network
//! namespaces, with an intruder's namespace, is `tests/it/remote/controller.rs`):
//! - plain TCP beyond loopback is refused before anything starts, naming what to give;
//! - `msr-hil bridge --make-credentials` writes owner-only keys and the lines to pass;
//! - a loopback run over mutual TLS runs to its end and records how its link was secured;
//! - a bridge refuses, and counts, a peer without credentials, with another CA's, and a
//!   second peer with good ones, while its one peer stays linked;
//! - the far side (even with the link's credentials) touches only the link's keys, and a
//!   peer with the wrong side's certificate touches nothing.
#![cfg(feature = "remote")]

use crate::common;

use msr_hil::tools::bridge::Side;
use msr_hil::tools::bridge::keys::Keys;
use msr_hil::tools::bridge::link;
use msr_hil::tools::bridge::security::{Credentials, Security};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use zenoh::Wait;

/// `msr-hil bridge --make-credentials DIR`.
fn make_credentials(dir: &Path) -> std::process::Output {
    common::run(
        "msr-hil",
        &["bridge", "--make-credentials", dir.to_str().unwrap()],
    )
}

/// A bridge with its output in `log`.
fn bridge(args: &[&str], log: &Path) -> Child {
    let out = std::fs::File::create(log).expect("log");
    Command::new(common::bin("msr-hil"))
        .arg("bridge")
        .args(args)
        .stdin(Stdio::null())
        .stdout(out.try_clone().expect("log"))
        .stderr(out)
        .spawn()
        .expect("msr-hil bridge")
}

fn log_text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_default()
}

fn wait_for(log: &Path, text: &str) {
    let seen = common::poll(Duration::from_secs(30), Duration::from_millis(20), || {
        log_text(log).contains(text).then_some(())
    });
    assert!(seen.is_some(), "{text:?} never came:\n{}", log_text(log));
}

#[test]
fn plain_tcp_beyond_loopback_is_refused_before_anything_starts() {
    let _beside = crate::common::beside_others();
    let inst = common::instance("sec-plain");
    let o = common::run(
        "msr-hil",
        &[
            "bridge",
            "--side",
            "controller",
            "--instance",
            &inst,
            "--listen",
            "tcp/10.203.0.2:7447",
        ],
    );
    let text = common::text(&o);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("tcp/10.203.0.2:7447 is not a loopback address")
            && text.contains("--tls DIR")
            && text.contains("--make-credentials")
            && text.contains("tls/10.203.0.2:7447")
            && text.contains("--insecure"),
        "{text}"
    );
    // A TLS endpoint without credentials, and credentials that are not there: refused too.
    let o = common::run(
        "msr-hil",
        &[
            "bridge",
            "--side",
            "plant",
            "--instance",
            &inst,
            "--connect",
            "tls/10.0.0.9:7447",
        ],
    );
    assert_eq!(o.status.code(), Some(2), "{}", common::text(&o));
    assert!(common::text(&o).contains("give --tls DIR"));
    // The run: refused before its folder is made, naming run's own flags.
    let dir = common::temp_dir("sec-plain");
    let out = dir.join("run");
    let o = common::run_bench(&out, &["--remote-controller", "tcp/10.203.0.2:7447"]);
    let text = common::text(&o);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(
        text.contains("--remote-tls DIR") && text.contains("--remote-insecure"),
        "{text}"
    );
    assert!(!out.exists(), "a refused run made its folder");
}

#[test]
fn make_credentials_writes_owner_only_keys_and_the_lines_to_pass() {
    let _beside = crate::common::beside_others();
    use std::os::unix::fs::MetadataExt;
    let dir = common::temp_dir("sec-make");
    let creds = dir.join("creds");
    let o = make_credentials(&creds);
    let text = common::text(&o);
    assert_eq!(o.status.code(), Some(0), "{text}");
    let c = creds.display();
    assert!(
        text.contains(&format!("--tls {c}/controller --listen tls/"))
            && text.contains(&format!("--remote-tls {c}/plant")),
        "{text}"
    );
    let mode = |p: &Path| std::fs::metadata(p).unwrap().mode() & 0o777;
    assert_eq!(mode(&creds), 0o700);
    for side in ["plant", "controller"] {
        assert_eq!(mode(&creds.join(side)), 0o700);
        assert_eq!(mode(&creds.join(side).join("key.pem")), 0o600);
        for f in ["ca.pem", "cert.pem", "link.json"] {
            assert!(creds.join(side).join(f).is_file(), "{side}/{f}");
        }
    }
    // Never over existing keys.
    let o = make_credentials(&creds);
    assert_eq!(o.status.code(), Some(2), "{}", common::text(&o));
    assert!(common::text(&o).contains("holds files already"));
}

/// The loopback run over mutual TLS (`--remote-controller loopback --remote-tls DIR`):
/// to its end, every stream recorded, and the link's security in bridge.json and the
/// events.
#[test]
fn a_loopback_run_over_mutual_tls_runs_to_the_end_and_records_its_security() {
    let _one = common::one_at_a_time();
    let dir = common::temp_dir("sec-tls-run");
    let creds = dir.join("creds");
    assert!(make_credentials(&creds).status.success());
    let out = dir.join("run");
    let mut c = Command::new(common::bin("msr-hil"));
    c.args(["run", "--quiet", "--out"])
        .arg(&out)
        .args(["--scenario", "paper", "--duration", "2"])
        .args(["--remote-controller", "loopback", "--remote-tls"])
        .arg(&creds)
        .arg("--instance")
        .arg(common::instance("sectls"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let o = common::wait_timeout(c.spawn().expect("msr-hil run"), Duration::from_secs(90));
    let text = common::text(&o);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{text}\n{}",
        log_text(&out.join("bridge.log"))
    );
    let b = common::json_file(&out.join("bridge.json"));
    assert_eq!(b["security"]["mode"], "mutual-tls", "{b:#}");
    assert_eq!(b["security"]["insecure"], false);
    assert_eq!(b["admission"]["refused_second_peers"], 0, "{b:#}");
    let rec = common::recording(&out);
    assert!(rec.command.len() > 3800, "{} commands", rec.command.len());
    let sec = rec
        .events
        .iter()
        .find(|e| e["source"] == "bridge" && e["kind"] == "link-security")
        .expect("the link's security is recorded");
    assert_eq!(sec["security"], "mutual-tls");
    assert_eq!(sec["insecure"], false);
    println!(
        "loopback over mutual TLS: {} commands; command one-way p50 {} / p99 {} ns",
        rec.command.len(),
        b["streams"]["command"]["one_way_ns"]["p50"],
        b["streams"]["command"]["one_way_ns"]["p99"]
    );
}

/// A controller-side bridge listening with the link's credentials, linked to a plant-side
/// bridge; three more plant-side bridges try it: plain TCP, another CA's certificate, and
/// the link's own credentials a second time. Each is refused and counted; the one peer
/// stays linked.
#[test]
fn a_bridge_refuses_and_counts_peers_without_credentials_and_a_second_peer() {
    let _one = common::one_at_a_time();
    let dir = common::temp_dir("sec-admit");
    let (creds, other) = (dir.join("creds"), dir.join("other"));
    assert!(make_credentials(&creds).status.success());
    assert!(make_credentials(&other).status.success());
    let port = common::free_port();
    let tls_ep = format!("tls/127.0.0.1:{port}");
    let tcp_ep = format!("tcp/127.0.0.1:{port}");
    let link = format!("a{}", std::process::id());
    let c_log = dir.join("controller-bridge.log");
    let c_stats = dir.join("controller-bridge.json");
    let ci = common::instance("sec-admit-c");
    let mut ctl = common::Reap(vec![]);
    let mut c = bridge(
        &[
            "--side",
            "controller",
            "--instance",
            &ci,
            "--link",
            &link,
            "--no-rt",
            "--tls",
            creds.to_str().unwrap(),
            "--listen",
            &tls_ep,
            "--peer-timeout",
            "60",
            "--stats",
            c_stats.to_str().unwrap(),
        ],
        &c_log,
    );
    ctl.0.push(c.id() as i32);
    wait_for(&c_log, "waiting for the plant side");
    let p_log = dir.join("plant-bridge.log");
    let pi = common::instance("sec-admit-p");
    let mut p = bridge(
        &[
            "--side",
            "plant",
            "--instance",
            &pi,
            "--link",
            &link,
            "--no-rt",
            "--tls",
            creds.to_str().unwrap(),
            "--connect",
            &tls_ep,
            "--peer-timeout",
            "60",
        ],
        &p_log,
    );
    ctl.0.push(p.id() as i32);
    wait_for(&c_log, "the plant side is linked");
    // The intruders, each a plant-side bridge that gives up after 3 s.
    let intruders: Vec<(&str, Vec<String>)> = vec![
        ("plain TCP", vec!["--connect".into(), tcp_ep.clone()]),
        (
            "another CA",
            vec![
                "--tls".into(),
                other.display().to_string(),
                "--connect".into(),
                tls_ep.clone(),
            ],
        ),
        (
            "a second peer",
            vec![
                "--tls".into(),
                creds.display().to_string(),
                "--connect".into(),
                tls_ep.clone(),
            ],
        ),
    ];
    for (i, (what, extra)) in intruders.iter().enumerate() {
        let log = dir.join(format!("intruder-{i}.log"));
        let inst = common::instance(&format!("sec-intruder{i}"));
        let mut a: Vec<&str> = vec![
            "--side",
            "plant",
            "--instance",
            &inst,
            "--link",
            &link,
            "--no-rt",
            "--peer-timeout",
            "3",
        ];
        a.extend(extra.iter().map(String::as_str));
        let o = common::wait_timeout(
            {
                let mut c = Command::new(common::bin("msr-hil"));
                c.arg("bridge")
                    .args(&a)
                    .stdin(Stdio::null())
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped());
                c.spawn().expect("intruder")
            },
            Duration::from_secs(30),
        );
        let text = common::text(&o);
        std::fs::write(&log, &text).ok();
        assert_eq!(o.status.code(), Some(1), "{what}: {text}");
        assert!(!text.contains("is linked"), "{what} linked: {text}");
    }
    // The controller side is still linked to its one peer; it reports what it refused.
    assert!(
        !log_text(&c_log).contains("link is gone"),
        "{}",
        log_text(&c_log)
    );
    // Both stopped together, as a user stops them: the far side going while this side
    // stops ends the session and is not a lost link.
    for pid in &ctl.0 {
        common::signal(*pid, libc::SIGTERM);
    }
    for child in [&mut c, &mut p] {
        let ended = common::poll(Duration::from_secs(20), Duration::from_millis(50), || {
            child.try_wait().ok().flatten()
        });
        assert!(ended.is_some(), "a bridge did not end on SIGTERM");
    }
    assert!(c_stats.is_file(), "no report:\n{}", log_text(&c_log));
    let r = common::json_file(&c_stats);
    let adm = &r["admission"];
    assert_eq!(adm["counted"], true, "{r:#}");
    assert!(
        adm["refused_handshakes"].as_u64().unwrap_or(0) >= 2,
        "plain TCP and another CA: {adm:#}\n{}",
        log_text(&c_log)
    );
    assert!(
        adm["refused_second_peers"].as_u64().unwrap_or(0) >= 1,
        "a second peer: {adm:#}\n{}",
        log_text(&c_log)
    );
    assert_eq!(r["links_lost"], 0, "{r:#}");
    let details: Vec<&str> = adm["refusals"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x["detail"].as_str())
        .collect();
    // Another CA's peer refuses this side's certificate (its alert names the CA) before
    // this side gets to refuse its own.
    assert!(
        details
            .iter()
            .any(|d| d.contains("UnknownCA") || d.contains("UnknownIssuer")),
        "another CA's certificate is named: {details:?}"
    );
    let c_text = log_text(&c_log);
    assert!(c_text.contains("bridge: refused a second peer"), "{c_text}");
    println!("refused: {details:?}");
}

/// Two Zenoh sessions over mutual TLS on loopback: `a` is a bridge's (its access
/// control), `b` a peer with the far side's credentials but no access control of its
/// own (a stolen key, or another program). `b` gets only what `a` publishes under the
/// link's keys, and `a` gets only what `b` publishes there; with the wrong side's
/// certificate `b` gets nothing at all.
#[test]
fn the_far_side_touches_only_the_links_keys_and_the_wrong_side_nothing() {
    let _beside = crate::common::beside_others();
    let dir = common::temp_dir("sec-acl");
    let creds = dir.join("creds");
    assert!(make_credentials(&creds).status.success());
    let keys = Keys::new("acl").unwrap();
    let port = common::free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let plant = Security::Tls(Credentials::load(&creds, Side::Plant).unwrap());
    let a = link::open(std::slice::from_ref(&ep), &[], &plant, &keys).expect("a");
    let received = |who: Side| {
        let far = Security::Tls(Credentials::load(&creds, who).unwrap());
        let mut c = link::config(&[], std::slice::from_ref(&ep), &far, &keys).unwrap();
        c.insert_json5("access_control/enabled", "false").unwrap();
        let b = zenoh::open(c).wait().expect("b");
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let mut subs = Vec::new();
        for k in [
            "msr-hil/acl/served",
            "other/served",
            "msr-hil/another-link/served",
        ] {
            let tx = tx.clone();
            subs.push(
                b.declare_subscriber(k)
                    .callback(move |s| {
                        let _ = tx.send(format!("b got {}", s.key_expr()));
                    })
                    .wait()
                    .unwrap(),
            );
        }
        for k in ["msr-hil/acl/accepted", "other/accepted"] {
            let tx = tx.clone();
            subs.push(
                a.declare_subscriber(k)
                    .callback(move |s| {
                        let _ = tx.send(format!("a got {}", s.key_expr()));
                    })
                    .wait()
                    .unwrap(),
            );
        }
        std::thread::sleep(Duration::from_millis(1500));
        for _ in 0..20 {
            for k in [
                "msr-hil/acl/served",
                "other/served",
                "msr-hil/another-link/served",
            ] {
                a.put(k, "x").wait().unwrap();
            }
            for k in ["msr-hil/acl/accepted", "other/accepted"] {
                b.put(k, "x").wait().unwrap();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_millis(300));
        drop(subs);
        let _ = b.close().wait();
        let mut got: Vec<String> = rx.try_iter().collect();
        got.sort();
        got.dedup();
        got
    };
    assert_eq!(
        received(Side::Controller),
        ["a got msr-hil/acl/accepted", "b got msr-hil/acl/served"]
    );
    // The plant's own certificate on the far end: the link's CA signed it, but it is not
    // the far side's name.
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(received(Side::Plant), Vec::<String>::new());
    let _ = a.close().wait();
}
