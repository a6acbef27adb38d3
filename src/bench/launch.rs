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
#[derive(Debug)]
pub struct ChildProc {
    /// Display name ("plant-daemon", "controller").
    pub name: &'static str,
    child: Child,
    /// Signals go to the child's process group ([`Program::group`]).
    group: bool,
    status: Option<ExitStatus>,
    /// A pidfd (Linux 5.3+) that becomes readable when the child ends, so the supervisor
    /// wakes at once instead of at its next poll; `None` where the kernel has none.
    pidfd: Option<OwnedFd>,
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
        let path = program.path.as_path();
        let err = |source| LaunchError::Spawn {
            name: name.into(),
            path: path.display().to_string(),
            source,
        };
        let out = std::fs::File::create(log).map_err(err)?;
        let errf = out.try_clone().map_err(err)?;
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
        if program.group {
            cmd.process_group(0);
        }
        // The bench's pid, taken before the fork: the child compares its parent with it.
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: the closure runs in the forked child before exec and only makes
        // async-signal-safe calls (fcntl, prctl, signal, getppid, raise); it allocates
        // nothing and touches no lock.
        unsafe {
            cmd.pre_exec(move || {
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
        Ok(Self {
            name,
            child,
            group: program.group,
            status: None,
            pidfd,
        })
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

    /// Sends a signal (SIGTERM, SIGKILL, SIGSTOP, SIGCONT) if the child still runs (to
    /// its process group, for a [`Program::group`] child).
    pub fn signal(&mut self, sig: i32) {
        if self.poll().is_none() {
            let pid = self.child.id() as i32;
            let target = if self.group { -pid } else { pid };
            // SAFETY: kill(2) on our own child's pid (or the group it leads); it has not
            // been reaped (poll is None), so the pid is still its own.
            unsafe { libc::kill(target, sig) };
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
    pub fn stop(&mut self, grace: Duration) -> Option<ExitStatus> {
        if let Some(s) = self.poll() {
            return Some(s);
        }
        self.signal(libc::SIGTERM);
        if let Some(s) = self.wait_for(grace) {
            return Some(s);
        }
        self.signal(libc::SIGKILL);
        self.wait_for(Duration::from_secs(5))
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
