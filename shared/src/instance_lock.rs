//! An instance name is owned: one bench (or one stand-alone plant daemon and one
//! stand-alone controller) per instance at a time.
//!
//! Two benches on one instance would share one set of services: the second controller
//! would drive the first bench's plant and both recordings would hold both controllers'
//! telemetry. So each instance has two lock files, one per role (the plant, the
//! controller), in `<iceoryx2 root>/msr-hil-locks/<instance>.<role>.lock`, each held with
//! `flock(LOCK_EX)`. The kernel drops a flock when the last file descriptor of its open
//! file goes away, so a process killed with SIGKILL never leaves a stale lock behind.
//!
//! - `msr-hil run` takes both roles ([`InstanceLock::bench`]) before it creates any
//!   iceoryx2 node, and passes each child the descriptor of its role's lock
//!   ([`InstanceLock::fd_for`], environment variable [`LOCK_FD_ENV`]).
//! - The plant daemon and the controller take their role ([`InstanceLock::process`]): a
//!   child of a bench adopts the descriptor it inherited (the same open file, so the same
//!   lock: its own bench never refuses it); a stand-alone one takes the role itself. So a
//!   stand-alone plant daemon and controller share an instance, as two terminals do, but a
//!   second plant daemon, a second controller or a bench on an instance in use is refused.
//! - A bench killed with SIGKILL leaves its children holding the locks while they stop
//!   (they get SIGTERM at once, see the bench's launcher); a new bench finds the recorded
//!   holder gone and waits up to [`ORPHAN_WAIT`] for them.
//! - A holder removes its file when it lets go; one that cannot (killed with SIGKILL)
//!   leaves a file no one holds, which the next process to take a lock removes
//!   ([`sweep`]), so the folder does not fill up with the files of finished runs.

use crate::services::{ServiceError, iox2_setup, validate_instance};
use std::fs::File;
use std::io::{Read, Seek, Write};
use std::os::fd::{AsRawFd, FromRawFd, IntoRawFd, RawFd};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Environment variable through which the bench tells a child the descriptor of the lock
/// it inherited.
pub const LOCK_FD_ENV: &str = "MSR_HIL_INSTANCE_LOCK_FD";
/// The folder of the lock files, inside the bench's iceoryx2 root folder.
pub const LOCKS_DIR: &str = "msr-hil-locks";
/// How long a new bench waits for the processes that a bench which is gone (killed with
/// SIGKILL) left holding its instance: they got SIGTERM when it died and normally end
/// within milliseconds.
pub const ORPHAN_WAIT: Duration = Duration::from_secs(5);

/// The part of a bench a lock is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The plant daemon.
    Plant,
    /// The controller.
    Controller,
}

impl Role {
    /// The program that plays the role.
    pub fn program(self) -> &'static str {
        match self {
            Role::Plant => "plant-daemon",
            Role::Controller => "controller",
        }
    }
    fn leaf(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Controller => "controller",
        }
    }
}

/// Why an instance could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// The instance name is not valid.
    #[error(transparent)]
    Instance(#[from] ServiceError),
    /// The lock folder cannot be used.
    #[error("{0}")]
    Folder(String),
    /// A lock file cannot be opened or locked.
    #[error("cannot use the instance lock {path}: {source}")]
    Io {
        /// The lock file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Another process holds the instance.
    #[error(
        "bench instance {instance:?} is in use: its {role} is held by {holder} (lock {path}); a second bench, plant daemon or controller on it would share its services (one plant driven by two controllers, both recordings mixed). Choose another --instance, or stop that one first"
    )]
    InUse {
        /// The instance.
        instance: String,
        /// The role that is taken.
        role: &'static str,
        /// Who holds it, as far as the lock file says.
        holder: String,
        /// The lock file.
        path: String,
    },
}

#[derive(Debug)]
struct Held {
    role: Role,
    file: File,
    path: PathBuf,
    /// Taken by this process (not inherited): it removes the file when it lets go.
    own: bool,
}

/// The roles of one instance this process holds; they are let go when it is dropped (or
/// the process ends, however it ends).
#[derive(Debug)]
pub struct InstanceLock {
    instance: String,
    held: Vec<Held>,
}

impl InstanceLock {
    /// The bench's lock: both roles of `instance`, taken for `program` (e.g. `msr-hil
    /// run`, recorded in the lock files for the message another process gets).
    pub fn bench(instance: &str, program: &str) -> Result<Self, LockError> {
        validate_instance(instance)?;
        let dir = locks_dir()?;
        sweep(&dir);
        let mut held = Vec::new();
        for role in [Role::Plant, Role::Controller] {
            held.push(take(&dir, instance, role, program)?);
        }
        Ok(Self {
            instance: instance.to_string(),
            held,
        })
    }

    /// The lock of a plant daemon or controller on `instance`: the descriptor its bench
    /// passed in [`LOCK_FD_ENV`] when that is this role's lock file of this instance,
    /// else the role taken by this process.
    pub fn process(instance: &str, role: Role) -> Result<Self, LockError> {
        validate_instance(instance)?;
        let dir = locks_dir()?;
        let path = lock_path(&dir, instance, role);
        let held = match inherited(&path) {
            Some(file) => Held {
                role,
                file,
                path,
                own: false,
            },
            None => {
                sweep(&dir);
                take(&dir, instance, role, role.program())?
            }
        };
        Ok(Self {
            instance: instance.to_string(),
            held: vec![held],
        })
    }

    /// The instance.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The descriptor of `role`'s lock, for a child started to play that role (the bench
    /// clears its close-on-exec flag in the child and names it in [`LOCK_FD_ENV`]).
    pub fn fd_for(&self, role: Role) -> Option<RawFd> {
        self.held
            .iter()
            .find(|h| h.role == role)
            .map(|h| h.file.as_raw_fd())
    }

    /// Whether this process took the locks itself (false: adopted from its bench).
    pub fn is_own(&self) -> bool {
        self.held.iter().all(|h| h.own)
    }
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        for h in &self.held {
            // Remove the file while still holding it (only if it is still ours), so the
            // folder does not fill with one pair per run; a process that opened it
            // meanwhile finds it unlinked after locking it and opens a new one.
            if h.own && same_file(&h.file, &h.path) {
                let _ = std::fs::remove_file(&h.path);
            }
        }
    }
}

/// `<iceoryx2 root>/msr-hil-locks/`, created (mode 700) if missing.
pub fn locks_dir() -> Result<PathBuf, LockError> {
    let setup = iox2_setup().map_err(|e| LockError::Folder(e.clone()))?;
    let dir = Path::new(&setup.root).join(LOCKS_DIR);
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&dir)
        .map_err(|e| LockError::Folder(format!("cannot create {}: {e}", dir.display())))?;
    Ok(dir)
}

/// `<locks dir>/NAME.scenario.toml`: the resolved scenario a standing plant daemon
/// (`plant-daemon --serve`) of instance NAME serves, written by it at start (after it took
/// the plant role) for `msr-hil run --attach`, which records its runs with it.
pub fn scenario_file(instance: &str) -> Result<PathBuf, LockError> {
    Ok(locks_dir()?.join(format!("{instance}.scenario.toml")))
}

/// A role of an instance that a running process holds, as the lock folder records it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HeldRole {
    /// The instance.
    pub instance: String,
    /// The role.
    pub role: Role,
    /// The process that took the lock (`msr-hil run`, `plant-daemon`, `controller`).
    pub program: String,
    /// Its pid.
    pub pid: i32,
}

/// Every role held on this box by this user's processes: the lock files whose recorded
/// holder still runs (a holder lets go by removing its file; a killed one leaves a file
/// whose holder is gone, which is skipped), sorted by instance, plant first. Looks only,
/// never locks (a check by locking would refuse a process starting at that moment).
pub fn held_roles() -> Result<Vec<HeldRole>, LockError> {
    let dir = locks_dir()?;
    let entries = std::fs::read_dir(&dir).map_err(|e| LockError::Io {
        path: dir.display().to_string(),
        source: e,
    })?;
    let mut held = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_suffix(".lock") else {
            continue;
        };
        let (instance, role) = if let Some(i) = stem.strip_suffix(".plant") {
            (i, Role::Plant)
        } else if let Some(i) = stem.strip_suffix(".controller") {
            (i, Role::Controller)
        } else {
            continue;
        };
        let Ok(file) = File::open(e.path()) else {
            continue;
        };
        if let Some(h) = Holder::read(&file)
            && h.alive()
        {
            held.push(HeldRole {
                instance: instance.to_string(),
                role,
                program: h.program,
                pid: h.pid,
            });
        }
    }
    held.sort_by(|a, b| {
        (a.instance.as_str(), a.role != Role::Plant)
            .cmp(&(b.instance.as_str(), b.role != Role::Plant))
    });
    Ok(held)
}

/// How old a lock file with no holder's name in it must be before [`sweep`] takes its
/// taker for dead (a taker writes its name microseconds after it creates the file).
const UNNAMED_GRACE: Duration = Duration::from_secs(2);

/// Removes the lock files in `dir` that no process holds and whose recorded holder is
/// gone: those of holders killed before they could remove their own (a holder holds its
/// flock for as long as it lives, and so do the children it passed the descriptor to; a
/// file whose holder has not written its name yet is being taken and is left alone, unless
/// it is older than [`UNNAMED_GRACE`]: its taker was killed between creating and naming it).
/// Each is removed while locked by this process, as a holder removes its own, so a
/// process opening it meanwhile finds it unlinked after locking it and opens a new one
/// ([`take`]; one that tries while it is locked here sees a gone holder and retries).
pub fn sweep(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if path.extension().is_none_or(|x| x != "lock") {
            continue;
        }
        let Ok(file) = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
        else {
            continue;
        };
        // A file with no name in it is being taken (its taker locks it, then writes),
        // unless it is older than a taker ever takes: its taker was killed in between.
        let gone = match Holder::read(&file) {
            Some(h) => !h.alive(),
            None => file
                .metadata()
                .and_then(|m| m.modified())
                .is_ok_and(|t| t.elapsed().is_ok_and(|age| age > UNNAMED_GRACE)),
        };
        if gone && try_flock(file.as_raw_fd()).unwrap_or(false) && same_file(&file, &path) {
            let _ = std::fs::remove_file(&path);
        }
    }
}

fn lock_path(dir: &Path, instance: &str, role: Role) -> PathBuf {
    dir.join(format!("{instance}.{}.lock", role.leaf()))
}

fn same_file(file: &File, path: &Path) -> bool {
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

fn try_flock(fd: RawFd) -> std::io::Result<bool> {
    // SAFETY: flock(2) on a descriptor this process has open.
    if unsafe { libc::flock(fd, libc::LOCK_EX | libc::LOCK_NB) } == 0 {
        return Ok(true);
    }
    let e = std::io::Error::last_os_error();
    if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
        Ok(false)
    } else {
        Err(e)
    }
}

/// The lock file its bench passed this process, if [`LOCK_FD_ENV`] names an open
/// descriptor of the file at `path` whose lock is (or can be) held through it.
fn inherited(path: &Path) -> Option<File> {
    let fd: RawFd = std::env::var(LOCK_FD_ENV).ok()?.trim().parse().ok()?;
    if fd < 3 {
        return None;
    }
    // SAFETY: libc::stat is plain old data; all zeroes is a valid value.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    // SAFETY: fstat(2) fills `st`; a closed or foreign descriptor only makes it fail.
    if unsafe { libc::fstat(fd, &mut st) } != 0 {
        return None;
    }
    let meta = std::fs::metadata(path).ok()?;
    if st.st_dev != meta.dev() || st.st_ino != meta.ino() {
        return None;
    }
    // It is this very lock file: the descriptor is ours to keep for the process's life.
    // SAFETY: `fd` is open (fstat succeeded) and nothing else in this process owns it.
    let file = unsafe { File::from_raw_fd(fd) };
    // Same open file as the bench's: the lock it holds is ours (flock on a descriptor of
    // the holding open file succeeds).
    if !try_flock(file.as_raw_fd()).unwrap_or(false) {
        // Not the holder's open file after all: leave the descriptor as it was.
        let _ = file.into_raw_fd();
        return None;
    }
    // SAFETY: fcntl(2) on our descriptor: keep it from any further exec.
    unsafe { libc::fcntl(file.as_raw_fd(), libc::F_SETFD, libc::FD_CLOEXEC) };
    Some(file)
}

/// Moves `file` to a descriptor ≥ 3 (close-on-exec), so a child's standard streams,
/// set up before its exec, can never land on it.
fn above_stdio(file: File) -> std::io::Result<File> {
    if file.as_raw_fd() >= 3 {
        return Ok(file);
    }
    // SAFETY: fcntl(2) F_DUPFD_CLOEXEC duplicates our open descriptor.
    let fd = unsafe { libc::fcntl(file.as_raw_fd(), libc::F_DUPFD_CLOEXEC, 3) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: the kernel just returned this new descriptor; nothing else owns it.
    Ok(unsafe { File::from_raw_fd(fd) })
}

/// Takes `role` of `instance`, or says who holds it.
fn take(dir: &Path, instance: &str, role: Role, program: &str) -> Result<Held, LockError> {
    let path = lock_path(dir, instance, role);
    let io = |source| LockError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut orphans_since: Option<Instant> = None;
    loop {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .open(&path)
            .and_then(above_stdio)
            .map_err(io)?;
        if try_flock(file.as_raw_fd()).map_err(io)? {
            if !same_file(&file, &path) {
                // Its holder let go and removed it between our open and our lock.
                continue;
            }
            let mut file = file;
            let me = Holder::me(program);
            file.set_len(0).map_err(io)?;
            file.write_all(me.to_line().as_bytes()).map_err(io)?;
            return Ok(Held {
                role,
                file,
                path,
                own: true,
            });
        }
        let holder = Holder::read(&file);
        let alive = holder.as_ref().is_none_or(Holder::alive);
        if alive {
            return Err(LockError::InUse {
                instance: instance.to_string(),
                role: role.leaf(),
                holder: holder.map_or_else(
                    || "a process that has not yet written its name".to_string(),
                    |h| h.describe(),
                ),
                path: path.display().to_string(),
            });
        }
        // The process that took the lock is gone, but descriptors of it live on: the
        // children of a killed bench, which are stopping. Give them a moment.
        let since = *orphans_since.get_or_insert_with(Instant::now);
        if since.elapsed() > ORPHAN_WAIT {
            let h = holder.map_or_else(String::new, |h| h.describe());
            return Err(LockError::InUse {
                instance: instance.to_string(),
                role: role.leaf(),
                holder: format!(
                    "processes left by {h}, which is gone; they did not let go within {} s (`fuser -v {}` names them)",
                    ORPHAN_WAIT.as_secs(),
                    path.display()
                ),
                path: path.display().to_string(),
            });
        }
        drop(file);
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Who took a lock, as written in its file: `pid=N start=TICKS program=NAME`.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Holder {
    pid: i32,
    /// Start time of the process (clock ticks after boot, `/proc/<pid>/stat` field 22),
    /// so a recycled pid is not taken for the holder.
    start: u64,
    program: String,
}

impl Holder {
    fn me(program: &str) -> Self {
        let pid = std::process::id() as i32;
        Self {
            pid,
            start: start_ticks(pid).unwrap_or(0),
            program: program.to_string(),
        }
    }
    fn to_line(&self) -> String {
        format!(
            "pid={} start={} program={}\n",
            self.pid, self.start, self.program
        )
    }
    fn parse(text: &str) -> Option<Self> {
        let line = text.lines().next()?;
        let mut pid = None;
        let mut start = None;
        let program = line.split_once("program=").map(|(_, p)| p.to_string())?;
        for kv in line.split_whitespace() {
            if let Some(v) = kv.strip_prefix("pid=") {
                pid = v.parse().ok();
            } else if let Some(v) = kv.strip_prefix("start=") {
                start = v.parse().ok();
            }
        }
        Some(Self {
            pid: pid?,
            start: start?,
            program,
        })
    }
    fn read(file: &File) -> Option<Self> {
        let mut f = file;
        let mut text = String::new();
        f.rewind().ok()?;
        f.take(4096).read_to_string(&mut text).ok()?;
        Self::parse(&text)
    }
    /// The holder still runs (not a zombie, same start time).
    fn alive(&self) -> bool {
        start_ticks(self.pid).is_some_and(|s| s == self.start || self.start == 0)
    }
    fn describe(&self) -> String {
        format!("{} (pid {})", self.program, self.pid)
    }
}

/// The start time of `pid` in clock ticks after boot, if it runs (a zombie does not).
fn start_ticks(pid: i32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // "pid (comm) S ppid ...": fields after the last ')' start at field 3 (the state).
    let rest = stat.rsplit_once(')')?.1;
    let mut fields = rest.split_whitespace();
    let state = fields.next()?;
    if state == "Z" || state == "X" {
        return None;
    }
    // Field 22 is the 20th after the state.
    fields.nth(18)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inst(tag: &str) -> String {
        format!("lock-{}-{tag}", std::process::id())
    }

    #[test]
    fn holder_lines_round_trip() {
        let h = Holder::me("msr-hil run");
        assert_eq!(h.pid, std::process::id() as i32);
        assert!(h.start > 0);
        assert_eq!(Holder::parse(&h.to_line()), Some(h.clone()));
        assert!(h.alive());
        assert_eq!(Holder::parse(""), None);
        let recycled = Holder {
            start: h.start + 1,
            ..h
        };
        assert!(
            !recycled.alive(),
            "a pid with another start time is not the holder"
        );
    }

    #[test]
    fn a_taken_instance_is_refused_and_free_again_when_let_go() {
        let i = inst("take");
        let bench = InstanceLock::bench(&i, "msr-hil run").unwrap();
        assert!(bench.fd_for(Role::Plant).is_some() && bench.fd_for(Role::Controller).is_some());
        // flock is per open file: a second open in this very process is refused too.
        let e = InstanceLock::bench(&i, "msr-hil run")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("{i:?} is in use"))
                && e.contains(&format!("msr-hil run (pid {})", std::process::id()))
                && e.contains("--instance"),
            "{e}"
        );
        let e = InstanceLock::process(&i, Role::Controller)
            .unwrap_err()
            .to_string();
        assert!(e.contains("its controller is held"), "{e}");
        let path = lock_path(&locks_dir().unwrap(), &i, Role::Plant);
        assert!(path.is_file());
        drop(bench);
        assert!(!path.exists(), "the lock file is removed when let go");
        // A stand-alone plant and controller share an instance; a second plant does not.
        let plant = InstanceLock::process(&i, Role::Plant).unwrap();
        let ctrl = InstanceLock::process(&i, Role::Controller).unwrap();
        assert!(plant.is_own() && ctrl.is_own());
        let e = InstanceLock::process(&i, Role::Plant)
            .unwrap_err()
            .to_string();
        assert!(e.contains("plant-daemon (pid"), "{e}");
        let e = InstanceLock::bench(&i, "msr-hil run")
            .unwrap_err()
            .to_string();
        assert!(e.contains("its plant is held"), "{e}");
        drop((plant, ctrl));
        InstanceLock::bench(&i, "msr-hil run").unwrap();
    }

    #[test]
    fn held_roles_lists_what_runs_and_forgets_what_was_let_go() {
        let i = inst("held");
        let mine = |i: &str| -> Vec<HeldRole> {
            held_roles()
                .unwrap()
                .into_iter()
                .filter(|h| h.instance == i)
                .collect()
        };
        assert!(mine(&i).is_empty());
        let ctrl = InstanceLock::process(&i, Role::Controller).unwrap();
        let plant = InstanceLock::process(&i, Role::Plant).unwrap();
        let held = mine(&i);
        assert_eq!(held.len(), 2, "{held:?}");
        assert_eq!(held[0].role, Role::Plant, "plant first: {held:?}");
        assert_eq!(held[0].program, "plant-daemon");
        assert_eq!(held[1].role, Role::Controller);
        assert_eq!(held[1].pid, std::process::id() as i32);
        drop(ctrl);
        let held = mine(&i);
        assert_eq!(held.len(), 1, "{held:?}");
        drop(plant);
        assert!(mine(&i).is_empty());
    }

    /// The file of a holder killed before it could remove it (no one holds it, its holder
    /// is gone) is removed by the next process that takes a lock; a held one, and one
    /// whose holder has not written its name yet, stay.
    #[test]
    fn the_next_lock_sweeps_the_files_of_killed_holders() {
        let dir = locks_dir().unwrap();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let stale = dir.join(format!("{}.controller.lock", inst("stale")));
        std::fs::write(&stale, format!("pid={dead} start=1 program=controller\n")).unwrap();
        let fresh = dir.join(format!("{}.plant.lock", inst("fresh")));
        std::fs::write(&fresh, "").unwrap();
        let held = InstanceLock::process(&inst("held"), Role::Controller).unwrap();
        let held_path = lock_path(&dir, &inst("held"), Role::Controller);
        assert!(!stale.exists(), "a killed holder's file is swept");
        assert!(fresh.exists() && held_path.exists());
        sweep(&dir);
        assert!(held_path.exists(), "a held lock stays");
        drop(held);
        assert!(!held_path.exists());
        // An unnamed file older than a taker takes: its taker was killed before naming it.
        let f = File::options().write(true).open(&fresh).unwrap();
        f.set_modified(std::time::SystemTime::now() - 2 * UNNAMED_GRACE)
            .unwrap();
        drop(f);
        sweep(&dir);
        assert!(!fresh.exists(), "an old unnamed file is swept");
    }

    #[test]
    fn bad_instance_names_are_refused() {
        let e = InstanceLock::bench("a/b", "x").unwrap_err().to_string();
        assert!(e.contains("[A-Za-z0-9_-]"), "{e}");
    }
}
