//! Helpers shared by the cross-process integration tests.
#![allow(dead_code)]

pub use msr_testkit::temp_dir::TempDir;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, RwLock, RwLockReadGuard, RwLockWriteGuard};
use std::time::{Duration, Instant};

/// The folder holding the workspace binaries (target/<profile>/).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test>-<hash>
    exe.parent()
        .and_then(|d| d.parent())
        .expect("target dir")
        .to_path_buf()
}

/// Path to a workspace binary, with a clear failure if it has not been built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is missing: run the tests with `cargo test --release --workspace` so every binary is built",
        p.display()
    );
    p
}

/// Which test file first asked for each name of [`instance`] and [`temp_dir`]: every module
/// of this binary runs in one process, so the names a test gives must be its file's own.
static NAMES: Mutex<BTreeMap<String, &'static str>> = Mutex::new(BTreeMap::new());

/// Panics if `name` (of kind `what`) was first asked for by another test file than `file`:
/// two tests of different files would share an instance or a folder. A file may ask for its
/// own names again (a test reading its instance's files, a test run again).
fn claim(what: &str, name: &str, file: &'static str) {
    let mut names = NAMES.lock().unwrap_or_else(|e| e.into_inner());
    let first = *names.entry(format!("{what} {name}")).or_insert(file);
    assert_eq!(
        first, file,
        "the {what} name {name:?} is used by two test files ({first} and {file}): \
         give each test a name of its own"
    );
}

/// The machine, shared by the tests of this binary, which run as threads of one process
/// (two at a time on a 2-core box): most tests run beside others ([`beside_others`]);
/// the few that need the machine to themselves take it ([`one_at_a_time`]).
static MACHINE: RwLock<()> = RwLock::new(());

/// The machine for this test alone, while no other test of the binary runs: the
/// networked benches (two bridges each, polling every 50 µs) and a standing daemon's
/// realtime controllers without RT settings, which another bench beside them on a 2-core
/// box starves into a stale-sensor stop or past the watchdog. Hold the guard for the
/// test's whole length (and never with [`beside_others`]: that would wait for itself).
pub fn one_at_a_time() -> RwLockWriteGuard<'static, ()> {
    MACHINE.write().unwrap_or_else(|e| e.into_inner())
}

/// The machine shared with other tests, but not with a test that needs it alone
/// ([`one_at_a_time`]): every other test holds this for its whole length.
pub fn beside_others() -> RwLockReadGuard<'static, ()> {
    MACHINE.read().unwrap_or_else(|e| e.into_inner())
}

/// A bench instance name unique to this test and process (the test's `test` is its own
/// across the binary's test files, which is checked).
#[track_caller]
pub fn instance(test: &str) -> String {
    claim("instance", test, std::panic::Location::caller().file());
    format!("t{}-{}", std::process::id(), test)
}

/// A fresh temporary folder for a test, `<temp dir>/msr-hil-test-<pid>-<test>`: removed
/// when the guard is dropped, kept (its path printed) when the test fails or with
/// `MSR_KEEP_TEST_DIRS=1` (see [`msr_testkit::temp_dir`]). `test` is the test's own across
/// the binary's test files (which is checked).
#[track_caller]
pub fn temp_dir(test: &str) -> TempDir {
    claim(
        "temporary folder",
        test,
        std::panic::Location::caller().file(),
    );
    TempDir::new(&format!("msr-hil-test-{}-{}", std::process::id(), test)).expect("temp dir")
}

/// Starts a binary with its output captured.
pub fn spawn(name: &str, args: &[&str]) -> Child {
    Command::new(bin(name))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {name}: {e}"))
}

/// Runs a binary to completion.
pub fn run(name: &str, args: &[&str]) -> Output {
    run_in(Path::new("."), name, args)
}

/// Runs a binary to completion in the folder `dir` (its current directory).
pub fn run_in(dir: &Path, name: &str, args: &[&str]) -> Output {
    Command::new(bin(name))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {name}: {e}"))
}

/// `exe run --no-rt --quiet --out OUT` and the `extra` options (`--mode`, `--duration`,
/// `--instance`, ...): the tests' bench, without real-time settings or progress bar.
/// `exe` is the msr-hil binary ([`bin`]) unless a test runs a copy of its own.
pub fn bench_command(exe: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(exe);
    c.args(["run", "--no-rt", "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .stdin(Stdio::null());
    c
}

/// Runs the tests' bench ([`bench_command`]) into `out` to completion.
pub fn run_bench(out: &Path, extra: &[&str]) -> Output {
    bench_command(&bin("msr-hil"), out, extra)
        .output()
        .unwrap_or_else(|e| panic!("cannot run msr-hil: {e}"))
}

/// Runs the paper scenario with the overrides `config` (TOML, e.g. `[[faults]]`) in
/// `mode` for `duration` s into a new `<temp_dir(test)>/run`; returns the test folder
/// (keep it alive while the run is read), that run folder and the output.
#[track_caller]
pub fn run_with(
    test: &str,
    mode: &str,
    duration: &str,
    config: &str,
) -> (TempDir, PathBuf, Output) {
    let dir = temp_dir(test);
    let cfg = dir.join("config.toml");
    std::fs::write(&cfg, config).unwrap();
    let out = dir.join("run");
    let o = run_bench(
        &out,
        &[
            "--scenario",
            "paper",
            "--mode",
            mode,
            "--duration",
            duration,
            "--config",
            cfg.to_str().unwrap(),
        ],
    );
    (dir, out, o)
}

/// Starts the tests' bench ([`bench_command`]) into `out`, its output captured.
pub fn spawn_bench(out: &Path, extra: &[&str]) -> Child {
    bench_command(&bin("msr-hil"), out, extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start msr-hil: {e}"))
}

/// Waits for a child with a timeout, killing it if it overstays.
pub fn wait_timeout(child: Child, timeout: Duration) -> Output {
    let start = Instant::now();
    let mut child = child;
    loop {
        if child.try_wait().expect("try_wait").is_some() {
            return child.wait_with_output().expect("output");
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "process did not end within {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Sends signal `sig` to process `pid`; true if it was delivered.
pub fn signal(pid: i32, sig: i32) -> bool {
    // SAFETY: kill(2) takes two integers and touches no memory of ours; the tests call it
    // only on processes they started.
    unsafe { libc::kill(pid, sig) == 0 }
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

/// A TOML file `<temp_dir(name)>/<name>.toml` holding `text`, removed with its folder
/// when dropped.
pub struct TomlFile {
    path: PathBuf,
    _dir: TempDir,
}

impl TomlFile {
    /// The file's path, as a command-line argument.
    pub fn path(&self) -> &str {
        self.path.to_str().expect("UTF-8 temp path")
    }
}

/// Writes `text` to a [`TomlFile`] named `name` (unique among the tests of a binary).
#[track_caller]
pub fn toml_file(name: &str, text: &str) -> TomlFile {
    let dir = temp_dir(name);
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    TomlFile { path, _dir: dir }
}

/// Calls `f` until it gives a value, sleeping `every` between calls; `None` once `timeout`
/// has passed without one.
pub fn poll<T>(timeout: Duration, every: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(every);
    }
}

/// Runs `msr-hil fault --instance INST ARGS...` until a running bench takes it (the
/// command fails while no plant listens), every 200 ms for up to `timeout`; its output
/// once it succeeded.
pub fn live_fault(inst: &str, args: &[&str], timeout: Duration) -> Option<Output> {
    poll(timeout, Duration::from_millis(200), || {
        let mut a = vec!["fault", "--instance", inst];
        a.extend_from_slice(args);
        let o = run("msr-hil", &a);
        o.status.success().then_some(o)
    })
}

/// The child pids of `pid` (its main thread's children: the bench spawns from there).
pub fn children_of(pid: u32) -> Vec<i32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The executable name of `pid` (`/proc/<pid>/comm`), if it still runs.
pub fn comm(pid: i32) -> Option<String> {
    std::fs::read_to_string(format!("/proc/{pid}/comm"))
        .ok()
        .map(|s| s.trim().to_string())
}

/// The child of `pid` named `name` (`plant-daemon`, `controller`: the bench's children
/// name their processes), if it runs.
pub fn child_named(pid: u32, name: &str) -> Option<i32> {
    children_of(pid)
        .into_iter()
        .find(|&p| comm(p).as_deref() == Some(name))
}

/// Whether `pid` is gone (or a zombie: it has exited and waits for its reaper).
pub fn exited(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        // "pid (comm) S ...": the state follows the last ')'.
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state == "Z" || state == "X"),
    }
}

/// Kills the processes left behind if a test fails half-way.
pub struct Reap(pub Vec<i32>);

impl Drop for Reap {
    fn drop(&mut self) {
        for &pid in &self.0 {
            if !exited(pid) {
                // SAFETY: kill(2) on a pid the test found among its bench's children.
                unsafe { libc::kill(pid, libc::SIGKILL) };
            }
        }
    }
}

/// A JSON file, parsed.
pub fn json_file(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

/// The `summary.json` of the run folder `dir`.
pub fn summary(dir: &Path) -> serde_json::Value {
    json_file(&dir.join("summary.json"))
}

/// The `run.mcap` of the run folder `dir`, read back.
pub fn recording(dir: &Path) -> msr_hil::recording::run_data::RunData {
    let p = dir.join("run.mcap");
    msr_hil::recording::mcap_io::reader::read_run(&p)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()))
}

/// Takes the automatic folder names `runs/<UTC timestamp>-<name>` for every second from
/// 2 s ago to 5 min ahead, each holding `file` with `marker` in it: a command started in
/// any of those seconds finds its name taken, whatever the test's timing.
pub fn take_folder_names(runs: &Path, name: &str, file: &str, marker: &str) {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs();
    for s in now.saturating_sub(2)..now + 300 {
        let d = runs.join(format!(
            "{}-{name}",
            msr_hil::machine::timestamp::utc_stamp(s)
        ));
        let f = d.join(file);
        std::fs::create_dir_all(f.parent().unwrap()).unwrap();
        std::fs::write(f, marker).unwrap();
    }
}

/// Checks that every name [`take_folder_names`] took still holds `file` with `marker` and
/// got no `output` (the file the command under test writes): nothing was overwritten.
pub fn assert_taken_folders_kept(runs: &Path, name: &str, file: &str, marker: &str, output: &str) {
    for e in std::fs::read_dir(runs).unwrap().flatten() {
        let folder = e.file_name().to_string_lossy().into_owned();
        if folder.ends_with(&format!("-{name}")) {
            assert_eq!(
                std::fs::read_to_string(e.path().join(file)).unwrap(),
                marker,
                "{folder} was overwritten"
            );
            assert!(!e.path().join(output).exists(), "{folder} was overwritten");
        }
    }
}

/// The folder a command printed after `prefix` (`run folder: `), checked to be an
/// automatic one under `runs/` whose taken name got a `-N` suffix (N ≥ 2).
pub fn suffixed_folder(o: &Output, prefix: &str) -> String {
    let stdout = String::from_utf8_lossy(&o.stdout);
    let folder = stdout
        .lines()
        .find_map(|l| l.strip_prefix(prefix))
        .unwrap_or_else(|| panic!("no {prefix:?} line: {}", text(o)))
        .to_string();
    assert!(folder.starts_with("runs/"), "{folder}");
    let suffix = folder.rsplit('-').next().unwrap();
    assert!(
        suffix.parse::<u32>().is_ok_and(|n| n >= 2),
        "a taken name gets a -N suffix: {folder}"
    );
    folder
}

/// Text of an output (exit status, stdout, stderr) for assertions and messages.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// An output's stdout and stderr, as text.
pub fn streams(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Overrides for the tests of a standing daemon (`plant-daemon --serve`), written to
/// `dir/lenient.toml` (its path returned): what they check is the daemon's life, not control
/// quality: a 1 s watchdog and 1 s of stale frames allowed (this loaded box stalls a
/// controller without RT settings for 0.2-0.5 s), and joint friction, so that an arm left
/// coasting by a controller settles instead of striking the mass for ever. `extra` is
/// appended (e.g. `[states.NAME]` tables).
pub fn lenient_config(dir: &Path, extra: &str) -> String {
    let p = dir.join("lenient.toml");
    std::fs::write(
        &p,
        format!(
            "[plant]\njoint_friction = [2.0, 2.0]\n[devices]\nwatchdog_timeout_s = 1.0\n\
             [controller.safety]\nstale_cycles = 2000\n{extra}"
        ),
    )
    .unwrap();
    p.display().to_string()
}

/// The options of a realtime process of a test bench without RT settings (a standing
/// daemon, with `--serve` before them, or a controller): its instance, scenario and
/// overrides file `cfg`.
pub fn realtime_args<'a>(inst: &'a str, scenario: &'a str, cfg: &'a str) -> Vec<&'a str> {
    vec![
        "--no-rt",
        "--mode",
        "realtime",
        "--instance",
        inst,
        "--scenario",
        scenario,
        "--config",
        cfg,
    ]
}
