//! Temporary folders for the tests of every crate: a guard that removes its folder when
//! dropped, so a test run leaves nothing behind in the temp dir.
//!
//! A folder is kept when the test failed (the guard is dropped while the thread panics)
//! or when [`KEEP_ENV`]`=1` is set; either way its path is printed on stderr (which the
//! test harness shows with the failure).

use std::path::{Path, PathBuf};

/// Set to `1` to keep every test folder (each guard prints its path when dropped).
pub const KEEP_ENV: &str = "MSR_KEEP_TEST_DIRS";

/// A folder that is removed, with everything in it, when this guard is dropped (see the
/// module documentation for when it is kept). Dereferences to its [`Path`].
#[derive(Debug)]
pub struct TempDir {
    path: PathBuf,
}

impl TempDir {
    /// Creates the empty folder `<temp dir>/<name>` (a folder of that name left by an
    /// earlier run is removed first). Put the process id in `name` where tests of several
    /// processes may run at once.
    pub fn new(name: &str) -> std::io::Result<Self> {
        let path = std::env::temp_dir().join(name);
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path)?;
        Ok(Self { path })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether [`KEEP_ENV`] asks to keep the folders.
    pub fn keep_requested() -> bool {
        std::env::var(KEEP_ENV).is_ok_and(|v| v == "1")
    }
}

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "test folder kept (the test failed): {}",
                self.path.display()
            );
        } else if Self::keep_requested() {
            eprintln!("test folder kept ({KEEP_ENV}=1): {}", self.path.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_folder_goes_when_the_guard_goes_and_stays_when_the_test_fails() {
        let name = format!("msr-tempdir-{}", std::process::id());
        let d = TempDir::new(&name).unwrap();
        std::fs::write(d.join("f"), "x").unwrap();
        let path = d.path().to_path_buf();
        assert!(path.join("f").is_file());
        drop(d);
        if TempDir::keep_requested() {
            assert!(path.is_dir());
            std::fs::remove_dir_all(&path).unwrap();
        } else {
            assert!(!path.exists(), "{} left behind", path.display());
        }

        let failed = format!("{name}-failed");
        let r = std::thread::spawn(move || {
            let _d = TempDir::new(&failed).unwrap();
            panic!("a failing test");
        })
        .join();
        assert!(r.is_err());
        let kept = std::env::temp_dir().join(format!("{name}-failed"));
        assert!(kept.is_dir(), "a failed test's folder is kept");
        std::fs::remove_dir_all(&kept).unwrap();
    }
}
