//! Finding, starting, watching and stopping the child processes.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Errors while launching a child.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// The binary is not beside msr-hil.
    #[error(
        "cannot find `{name}` beside msr-hil (looked for {path}); build the workspace with `cargo build --release` so all three binaries sit in the same folder"
    )]
    Missing {
        /// Binary name.
        name: String,
        /// Where it was expected.
        path: String,
    },
    /// The OS refused to start it.
    #[error("cannot start {name} ({path}): {source}")]
    Spawn {
        /// Binary name.
        name: String,
        /// Path.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
}

/// The folder holding the running executable (where plant-daemon and controller live).
pub fn bin_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Path of a sibling binary, checked to exist. `MSR_HIL_BIN_DIR` overrides the folder.
pub fn sibling(name: &str) -> Result<PathBuf, LaunchError> {
    let dir = std::env::var_os("MSR_HIL_BIN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(bin_dir);
    let mut p = dir.join(name);
    if !p.is_file() {
        // Test binaries live in target/<profile>/deps; the real ones one level up.
        if let Some(up) = dir.parent().map(|d| d.join(name))
            && up.is_file()
        {
            p = up;
        } else {
            return Err(LaunchError::Missing {
                name: name.into(),
                path: p.display().to_string(),
            });
        }
    }
    Ok(p)
}

/// How to start one of the bench's own programs (`plant-daemon`, `controller`), or a
/// controller of the user's (`--controller CMD`: `sh -c CMD` in a process group of its
/// own, told its instance in the environment).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Program {
    /// The executable.
    pub path: PathBuf,
    /// The name it is started under (`argv[0]`); `msr-hil` runs as that program when
    /// started under the name `plant-daemon` or `controller`.
    pub arg0: Option<&'static str>,
    /// A descriptor the child inherits: its role's instance lock
    /// ([`msr_shared::instance_lock::InstanceLock::fd_for`]), named to it in
    /// [`msr_shared::instance_lock::LOCK_FD_ENV`], so its own bench's lock never refuses it.
    pub lock_fd: Option<RawFd>,
    /// Variables set in the child's environment.
    pub env: Vec<(String, String)>,
    /// The child leads a process group of its own, and every signal the bench sends it
    /// (the stop, the process faults) goes to the whole group: a shell command's
    /// processes are stopped, stalled and killed together.
    pub group: bool,
}

/// The program `name` as the bench starts it: by default this very `msr-hil` executable,
/// started under the name `name` (it then runs exactly as the `plant-daemon` or
/// `controller` binary would, in a process of its own), so `cargo run --release -- run`
/// needs nothing but `msr-hil` built and the three can never be of different builds.
/// `MSR_HIL_BIN_DIR=DIR` starts `DIR/name` instead (for example a controller build of
/// your own).
pub fn program(name: &'static str) -> Result<Program, LaunchError> {
    if std::env::var_os("MSR_HIL_BIN_DIR").is_some() {
        return Ok(Program {
            path: sibling(name)?,
            ..Program::default()
        });
    }
    let path = std::env::current_exe().map_err(|source| LaunchError::Spawn {
        name: name.into(),
        path: "/proc/self/exe".into(),
        source,
    })?;
    Ok(Program {
        path,
        arg0: Some(name),
        ..Program::default()
    })
}

/// The program `argv[0]` names, if it is one `msr-hil` can run as: `plant-daemon` or
/// `controller` (see [`program`]).
pub fn multicall_name(arg0: &std::ffi::OsStr) -> Option<&'static str> {
    let base = Path::new(arg0).file_name()?;
    ["plant-daemon", "controller"]
        .into_iter()
        .find(|n| base == std::ffi::OsStr::new(n))
}

/// Names this process `name` for `ps`, `top` and `/proc/<pid>/comm` (at most 15 bytes),
/// so the plant daemon and the controller that `msr-hil` runs as show under their names.
pub fn set_process_name(name: &'static std::ffi::CStr) {
    // SAFETY: PR_SET_NAME reads a NUL-terminated string from the pointer, which `name`
    // (a 'static CStr) provides; the other arguments are unused.
    unsafe {
        libc::prctl(libc::PR_SET_NAME, name.as_ptr() as libc::c_ulong, 0, 0, 0);
    }
}

/// A running child process with a display name.
///
/// Every process the bench starts is one (the plant daemon, the controller, the bridges,
/// the ping-pong peer, cyclictest, the command of `run --attach --controller`), so each
/// ends with the bench, however the bench ends: see [`ChildProc::spawn`] and, for a shell
/// command and whatever it starts, [`ChildProc::spawn_shell`].
#[derive(Debug)]
pub struct ChildProc {
    /// Display name ("plant-daemon", "controller").
    pub name: &'static str,
    child: Child,
    status: Option<ExitStatus>,
    /// A pidfd (Linux 5.3+) that becomes readable when the child ends, so the supervisor
    /// wakes at once instead of at its next poll; `None` where the kernel has none.
    pidfd: Option<OwnedFd>,
    /// A child in a process group of its own ([`Program::group`],
    /// [`ChildProc::spawn_shell`]): the group and its guard.
    group: Option<GroupGuard>,
    /// Where its standard error goes.
    stderr: PathBuf,
}

/// The process group of a [`ChildProc::spawn_shell`] child (its id is the child's pid)
/// and the guard that stops the whole group when the bench dies, even by SIGKILL: a
/// small `sh` (itself in the bench's group, deaf to SIGINT, SIGTERM and SIGHUP) that
/// blocks reading a pipe whose only writer is the bench. The kernel closes that pipe when
/// the bench ends, however it ends; the guard then sends the group SIGTERM and, a second
/// later, SIGKILL. (PR_SET_PDEATHSIG reaches only the shell itself: the processes a
/// compound command starts would otherwise run on, orphaned.)
#[derive(Debug)]
struct GroupGuard {
    pgid: libc::pid_t,
    guard: Option<Child>,
    /// The write end of the guard's pipe (close-on-exec: no other child inherits it).
    pipe: Option<OwnedFd>,
}

/// The guard's script; `$0` is the group id.
const GUARD_SCRIPT: &str = "trap '' INT TERM HUP; read x; kill -TERM -\"$0\" 2>/dev/null || exit 0; \
                            sleep 1; kill -KILL -\"$0\" 2>/dev/null; exit 0";

/// How long [`ChildProc::stop`] gives what is left of a group after its first process
/// ended, before SIGKILL.
const GROUP_GRACE: Duration = Duration::from_secs(2);

/// Sends `sig` to the process group `pgid`; true if some member got it.
fn signal_group(pgid: libc::pid_t, sig: i32) -> bool {
    // SAFETY: kill(2) with a negative pid signals the process group the bench made for
    // its own child; it touches no memory of ours.
    unsafe { libc::kill(-pgid, sig) == 0 }
}

impl GroupGuard {
    /// Starts the guard of group `pgid`.
    fn start(pgid: libc::pid_t) -> std::io::Result<Self> {
        let mut fds = [0 as libc::c_int; 2];
        // SAFETY: pipe2(2) fills the two descriptors of `fds`.
        if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: the kernel just returned these two descriptors; nothing else owns them.
        let (read, write) = unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) };
        let guard = Command::new("sh")
            .args(["-c", GUARD_SCRIPT, &pgid.to_string()])
            .stdin(Stdio::from(read))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?;
        Ok(Self {
            pgid,
            guard: Some(guard),
            pipe: Some(write),
        })
    }

    /// Whether some process of the group still runs.
    fn alive(&self) -> bool {
        signal_group(self.pgid, 0)
    }

    /// The group is empty: the guard is not needed any more (stopped and reaped).
    fn release(&mut self) {
        if let Some(mut g) = self.guard.take() {
            let _ = g.kill();
            let _ = g.wait();
        }
        self.pipe = None;
    }
}

impl Drop for GroupGuard {
    fn drop(&mut self) {
        if self.guard.is_some() && self.alive() {
            // Something of the group still runs: closing the pipe has the guard stop it,
            // as when the bench dies (the guard is reaped by whoever inherits it).
            self.pipe = None;
        } else {
            self.release();
        }
    }
}

fn pidfd_open(pid: u32) -> Option<OwnedFd> {
    // SAFETY: pidfd_open(2) takes a pid and flags and returns a new fd or -1.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
    if fd < 0 {
        return None;
    }
    // SAFETY: the kernel just returned this fd to us; nothing else owns it.
    Some(unsafe { OwnedFd::from_raw_fd(fd as RawFd) })
}

/// Sleeps until one of the still-running `children` ends, or `timeout` passes, whichever
/// comes first (without pidfds: sleeps `timeout`). Reaping is left to [`ChildProc::poll`].
pub fn wait_any(children: &[ChildProc], timeout: Duration) {
    let mut fds: Vec<libc::pollfd> = children
        .iter()
        .filter(|c| c.status.is_none())
        .filter_map(|c| c.pidfd.as_ref())
        .map(|fd| libc::pollfd {
            fd: fd.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    if fds.is_empty() {
        std::thread::sleep(timeout);
        return;
    }
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: `fds` is a valid array of `fds.len()` pollfd structs for the whole call.
    let r = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, ms) };
    if r < 0 {
        // EINTR (Ctrl-C) or worse: fall back to a short sleep so the loop cannot spin.
        std::thread::sleep(Duration::from_millis(1));
    }
}

impl ChildProc {
    /// The last line the child wrote to its standard error's file (what a program that
    /// ends on an error says last), if any.
    pub fn last_words(&self) -> Option<String> {
        let text = std::fs::read_to_string(&self.stderr).ok()?;
        let line = text.lines().rev().find(|l| !l.trim().is_empty())?;
        Some(line.trim().chars().take(400).collect())
    }

    /// Where its standard error went.
    pub fn stderr_path(&self) -> &Path {
        &self.stderr
    }

    /// Starts `path` with `args`, stdout/stderr to the given files.
    ///
    /// The child gets SIGTERM when the bench dies (PR_SET_PDEATHSIG), even by SIGKILL:
    /// the controller then safe-stops (zero torque, amplifiers disabled, exit 18) and the
    /// plant daemon ends, instead of both running on to the end of the scenario. The
    /// kernel sends that signal when the *thread* that forked the child ends, so call this
    /// from a thread that lives as long as the run: the bench calls it from its main
    /// thread (`run` → `ChildProc::spawn`, and the controller-restart fault from the
    /// supervisor loop, also on the main thread).
    pub fn spawn(
        name: &'static str,
        path: &Path,
        args: &[String],
        log: &Path,
    ) -> Result<Self, LaunchError> {
        Self::spawn_program(
            name,
            &Program {
                path: path.to_path_buf(),
                ..Program::default()
            },
            args,
            log,
        )
    }

    /// Starts `program` with `args`, stdout/stderr to `log`; the child inherits
    /// `program.lock_fd` (every other descriptor of the bench is close-on-exec).
    pub fn spawn_program(
        name: &'static str,
        program: &Program,
        args: &[String],
        log: &Path,
    ) -> Result<Self, LaunchError> {
        Self::start(name, program, args, log, log)
    }

    /// Like [`ChildProc::spawn`] (`path` may be a bare name, looked up in `PATH`), with
    /// stdout to `stdout` and stderr to `stderr`.
    pub fn spawn_split(
        name: &'static str,
        path: &Path,
        args: &[String],
        stdout: &Path,
        stderr: &Path,
    ) -> Result<Self, LaunchError> {
        let program = Program {
            path: path.to_path_buf(),
            ..Program::default()
        };
        Self::start(name, &program, args, stdout, stderr)
    }

    /// Runs the shell command `command` (`sh -c`), output to `log`, in a process group of
    /// its own: [`ChildProc::signal`] and [`ChildProc::stop`] reach every process it
    /// started (a compound command `A; B`, a pipeline, a background job), not only the
    /// shell, and when the bench dies, even by SIGKILL, a guard stops the group (see
    /// [`GroupGuard`]). The group is outside the terminal's: a Ctrl-C at the terminal
    /// reaches the bench, which stops the group itself.
    pub fn spawn_shell(name: &'static str, command: &str, log: &Path) -> Result<Self, LaunchError> {
        let program = Program {
            path: PathBuf::from("sh"),
            group: true,
            ..Program::default()
        };
        let args = ["-c".to_string(), command.to_string()];
        Self::start(name, &program, &args, log, log)
    }

    fn start(
        name: &'static str,
        program: &Program,
        args: &[String],
        stdout: &Path,
        stderr: &Path,
    ) -> Result<Self, LaunchError> {
        let own_group = program.group;
        let path = program.path.as_path();
        let err = |source| LaunchError::Spawn {
            name: name.into(),
            path: path.display().to_string(),
            source,
        };
        let out = std::fs::File::create(stdout).map_err(err)?;
        let errf = if stderr == stdout {
            out.try_clone().map_err(err)?
        } else {
            std::fs::File::create(stderr).map_err(err)?
        };
        let mut cmd = Command::new(path);
        if let Some(a0) = program.arg0 {
            use std::os::unix::process::CommandExt;
            cmd.arg0(a0);
        }
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(errf));
        let lock_fd = program.lock_fd.unwrap_or(-1);
        if lock_fd >= 0 {
            cmd.env(msr_shared::instance_lock::LOCK_FD_ENV, lock_fd.to_string());
        }
        cmd.envs(program.env.iter().map(|(k, v)| (k.as_str(), v.as_str())));
        // The bench's pid, taken before the fork: the child compares its parent with it.
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: the closure runs in the forked child before exec and only makes
        // async-signal-safe calls (setpgid, fcntl, prctl, signal, getppid, raise); it
        // allocates nothing and touches no lock.
        unsafe {
            cmd.pre_exec(move || {
                if own_group && libc::setpgid(0, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The lock descriptor survives the exec (in this child only: descriptor
                // flags belong to the process's own table).
                if lock_fd >= 0 && libc::fcntl(lock_fd, libc::F_SETFD, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGTERM as libc::c_ulong,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                ) != 0
                {
                    return Err(std::io::Error::last_os_error());
                }
                // The bench died between the fork and the prctl: nothing will send the
                // signal, so take it now. The bench's own SIGTERM handler (ctrlc) is still
                // installed in this not-yet-exec'd child: restore the default first.
                if libc::getppid() != parent {
                    libc::signal(libc::SIGTERM, libc::SIG_DFL);
                    libc::raise(libc::SIGTERM);
                }
                Ok(())
            });
        }
        let child = cmd.spawn().map_err(err)?;
        let pidfd = pidfd_open(child.id());
        let mut c = Self {
            name,
            child,
            status: None,
            pidfd,
            group: None,
            stderr: stderr.to_path_buf(),
        };
        if own_group {
            let pgid = c.child.id() as libc::pid_t;
            // The child made the group itself before its exec; setting it here too closes
            // the race with a signal sent before the child got that far.
            // SAFETY: setpgid(2) on our own child, not yet reaped.
            unsafe { libc::setpgid(pgid, pgid) };
            match GroupGuard::start(pgid) {
                Ok(g) => c.group = Some(g),
                Err(source) => {
                    signal_group(pgid, libc::SIGKILL);
                    let _ = c.child.wait();
                    return Err(LaunchError::Spawn {
                        name: format!("the guard of {name}"),
                        path: "sh".into(),
                        source,
                    });
                }
            }
        }
        Ok(c)
    }

    /// The OS process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The exit status if the child has ended (non-blocking).
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none()
            && let Ok(Some(s)) = self.child.try_wait()
        {
            self.status = Some(s);
        }
        self.status
    }

    /// Sends a signal (SIGTERM, SIGKILL, SIGSTOP, SIGCONT) if the child still runs; to
    /// every process of its group, for a child in a group of its own ([`Program::group`],
    /// [`ChildProc::spawn_shell`]).
    pub fn signal(&mut self, sig: i32) {
        if let Some(g) = &self.group {
            signal_group(g.pgid, sig);
            return;
        }
        if self.poll().is_none() {
            // SAFETY: kill(2) on our own child's pid; it has not been reaped (poll is None).
            unsafe { libc::kill(self.child.id() as i32, sig) };
        }
    }

    /// Waits up to `timeout` for the child to end.
    pub fn wait_for(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.poll() {
                return Some(s);
            }
            if Instant::now() >= end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Stops the child: SIGTERM, then SIGKILL after `grace`. Returns its exit status.
    /// A [`ChildProc::spawn_shell`] child's whole group is stopped, including what is
    /// left of it after the shell itself ended.
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        let status = match self.poll() {
            Some(s) => Some(s),
            None => {
                self.signal(libc::SIGTERM);
                match self.wait_for(grace) {
                    Some(s) => Some(s),
                    None => {
                        self.signal(libc::SIGKILL);
                        self.wait_for(Duration::from_secs(5))
                    }
                }
            }
        };
        self.end_group();
        status
    }

    /// A [`ChildProc::spawn_shell`] child whose shell has ended: stops what is left of its
    /// group (SIGTERM, SIGKILL after [`GROUP_GRACE`]) and lets its guard go. Returns
    /// whether anything was left. Nothing to do for other children.
    pub fn end_group(&mut self) -> bool {
        let Some(g) = &mut self.group else {
            return false;
        };
        let left = g.alive();
        if left {
            signal_group(g.pgid, libc::SIGTERM);
            let end = Instant::now() + GROUP_GRACE;
            while g.alive() && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(10));
            }
            signal_group(g.pgid, libc::SIGKILL);
        }
        if !g.alive() {
            g.release();
        }
        left
    }
}

/// "exit code 16" / "killed by signal 9 (SIGKILL)".
pub fn describe(status: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(s)) => format!("killed by signal {s} ({})", signal_name(s)),
        _ => "ended in an unknown way".into(),
    }
}

fn signal_name(s: i32) -> &'static str {
    match s {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        _ => "other",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group_alive(pgid: libc::pid_t) -> bool {
        // Zombies of the group (reaped by whoever inherited them) do not count.
        std::fs::read_dir("/proc").unwrap().flatten().any(|e| {
            let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
                return false;
            };
            let Some((_, rest)) = stat.rsplit_once(')') else {
                return false;
            };
            let f: Vec<&str> = rest.split_whitespace().collect();
            f.len() > 2 && f[2] == pgid.to_string() && f[0] != "Z" && f[0] != "X"
        })
    }

    fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
        let end = Instant::now() + Duration::from_secs(10);
        while !f() {
            assert!(Instant::now() < end, "{what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn a_shell_command_is_stopped_as_a_whole() {
        let dir = msr_testkit::temp_dir::TempDir::new("msr-launch-group-stop").unwrap();
        let log = dir.join("log");
        let mut c = ChildProc::spawn_shell("t", "sleep 30; sleep 31", &log).unwrap();
        let pgid = c.pid() as libc::pid_t;
        wait_until("the first sleep starts", || {
            group_alive(pgid) && {
                std::fs::read_to_string(format!("/proc/{pgid}/task/{pgid}/children"))
                    .is_ok_and(|s| !s.trim().is_empty())
            }
        });
        let st = c.stop(Duration::from_secs(5)).expect("it ended");
        assert!(!st.success());
        assert!(!group_alive(pgid), "the sleeps went with the shell");
        assert!(!c.end_group(), "nothing was left");
    }

    #[test]
    fn a_shell_command_left_behind_is_stopped_by_its_guard() {
        // Dropping the child unstopped closes the guard's pipe, as the bench's death does.
        let dir = msr_testkit::temp_dir::TempDir::new("msr-launch-group-guard").unwrap();
        let log = dir.join("log");
        let c = ChildProc::spawn_shell("t", "sleep 30; sleep 31", &log).unwrap();
        let pgid = c.pid() as libc::pid_t;
        wait_until("the group runs", || group_alive(pgid));
        drop(c);
        wait_until("the guard stops the group", || !group_alive(pgid));
    }

    #[test]
    fn what_a_shell_command_leaves_running_is_stopped_after_it() {
        let dir = msr_testkit::temp_dir::TempDir::new("msr-launch-group-left").unwrap();
        let log = dir.join("log");
        let mut c = ChildProc::spawn_shell("t", "sleep 30 & exit 0", &log).unwrap();
        let pgid = c.pid() as libc::pid_t;
        let st = c
            .wait_for(Duration::from_secs(10))
            .expect("the shell exits");
        assert!(st.success());
        assert!(group_alive(pgid), "its background sleep runs on");
        assert!(c.end_group(), "something was left");
        assert!(!group_alive(pgid));
    }
}
