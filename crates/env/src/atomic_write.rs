//! Atomic, durable file writes: the one writer behind every checkpoint, dataset, CSV and
//! summary resdock writes.
//!
//! [`write_atomic`] writes the bytes to a hidden temp file beside the destination
//! (`.<name>.<pid>.tmp`), `fsync`s it, renames it over the destination and `fsync`s the
//! directory. A reader — or a run resumed after the process was killed at any instant — sees
//! either the old file or the complete new one, never a prefix: the rename is atomic, and the
//! data is on disk before the name points at it (without the `fsync` a crash of the machine
//! could leave the new name on an empty or partial file). The directory `fsync` makes the
//! rename itself durable where the platform allows it (a file system that refuses it still
//! gets an atomic write, only its durability across a power cut is weaker).
//!
//! A failed write removes its temp file. A write killed before its rename leaves its temp
//! file; [`remove_stale_temps`] clears those of writers that no longer run.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A failed atomic write: the file (the temp file, the destination or its directory) and the
/// cause.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct AtomicWriteError {
    /// The file the failing operation was on.
    pub path: PathBuf,
    /// The cause.
    #[source]
    pub source: std::io::Error,
}

/// The temp file of a write of `path` by this process: `.<name>.<pid>.tmp` beside it.
fn temp_path(path: &Path) -> Result<PathBuf, AtomicWriteError> {
    let name = path.file_name().ok_or_else(|| AtomicWriteError {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name"),
    })?;
    let mut tmp = std::ffi::OsString::from(".");
    tmp.push(name);
    tmp.push(format!(".{}.tmp", std::process::id()));
    Ok(path.with_file_name(tmp))
}

/// Writes `bytes` to `path` atomically and durably (see the module docs); the directory must
/// exist. On error nothing of this write is left behind and the old file, if any, is
/// untouched.
///
/// Crash point (test builds of the pipeline, [`kill_point`](crate::kill_point)): site
/// `write`, key the destination path, hit after half of the bytes reached the temp file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AtomicWriteError> {
    let err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| AtomicWriteError { path: p, source }
    };
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    let tmp = temp_path(path)?;
    let result = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(err(&tmp))?;
        let (head, tail) = bytes.split_at(bytes.len() / 2);
        f.write_all(head).map_err(err(&tmp))?;
        crate::kill_point("write", &path.to_string_lossy());
        f.write_all(tail).map_err(err(&tmp))?;
        f.sync_all().map_err(err(&tmp))?;
        std::fs::rename(&tmp, path).map_err(err(path))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return result;
    }
    // Best effort: the write is already atomic; this makes the new name survive a power cut.
    if let Some(d) = dir {
        if let Ok(f) = std::fs::File::open(d) {
            let _ = f.sync_all();
        }
    }
    Ok(())
}

/// The writer's process id if `name` is a temp file name of [`write_atomic`].
fn temp_owner(name: &str) -> Option<u32> {
    let stem = name.strip_prefix('.')?.strip_suffix(".tmp")?;
    let (file, pid) = stem.rsplit_once('.')?;
    (!file.is_empty()).then_some(())?;
    pid.parse().ok()
}

/// Whether process `pid` is gone (Unix: `kill(pid, 0)` fails with `ESRCH`; elsewhere the
/// answer is never "gone").
fn process_is_gone(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else {
            return false;
        };
        // SAFETY: signal 0 only checks that the process exists; nothing is sent.
        let r = unsafe { libc::kill(pid, 0) };
        r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        false
    }
}

/// Removes, under `dir` (recursively), the temp files of [`write_atomic`] calls whose process
/// no longer runs — what a write killed before its rename leaves behind. Temp files of live
/// processes (another command writing into the same directory) are kept; where liveness cannot
/// be asked (not Unix) nothing is removed. Returns the files removed.
pub fn remove_stale_temps(dir: &Path) -> Result<Vec<PathBuf>, AtomicWriteError> {
    let mut removed = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = match std::fs::read_dir(&d) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(source) => return Err(AtomicWriteError { path: d, source }),
        };
        for entry in entries {
            let entry = entry.map_err(|source| AtomicWriteError {
                path: d.clone(),
                source,
            })?;
            let path = entry.path();
            let kind = entry.file_type().map_err(|source| AtomicWriteError {
                path: path.clone(),
                source,
            })?;
            if kind.is_dir() {
                stack.push(path);
            } else if let Some(pid) = entry.file_name().to_str().and_then(temp_owner) {
                if pid != std::process::id() && process_is_gone(pid) {
                    std::fs::remove_file(&path).map_err(|source| AtomicWriteError {
                        path: path.clone(),
                        source,
                    })?;
                    removed.push(path);
                }
            }
        }
    }
    removed.sort();
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("resdock-atomic-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A write replaces the file whole and leaves no temp file; a missing directory is an error.
    #[test]
    fn replaces_whole_file_and_leaves_no_temp() {
        let d = tmpdir("replace");
        assert!(write_atomic(&d.join("sub").join("a.csv"), b"x")
            .unwrap_err()
            .path
            .to_string_lossy()
            .contains("sub"));
        std::fs::create_dir_all(d.join("sub")).unwrap();
        let p = d.join("sub").join("a.csv");
        write_atomic(&p, b"old contents, longer").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(d.join("sub"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["a.csv"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// A failing write (the destination is a directory) is an error naming it, leaves the
    /// destination as it was and removes its temp file.
    #[test]
    fn failed_write_leaves_nothing() {
        let d = tmpdir("fail");
        std::fs::create_dir_all(d.join("x.csv").join("inner")).unwrap();
        let e = write_atomic(&d.join("x.csv"), b"data").unwrap_err();
        assert!(e.path.ends_with("x.csv"), "{e}");
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["x.csv"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// Law: only temp files of writers that are gone are swept; this process's, other files and
    /// names that merely look alike are kept.
    #[test]
    fn sweeps_only_dead_writers_temps() {
        assert_eq!(temp_owner(".final.safetensors.123.tmp"), Some(123));
        assert_eq!(temp_owner("final.safetensors.123.tmp"), None);
        assert_eq!(temp_owner("..123.tmp"), None);
        assert_eq!(temp_owner(".a.csv.tmp"), None);
        let d = tmpdir("sweep");
        // A pid above the kernel's maximum (4194304) never runs.
        let dead = d.join("ck").join(".iter_000001.safetensors.99999999.tmp");
        let mine = d.join(format!(".a.csv.{}.tmp", std::process::id()));
        let other = d.join("a.csv");
        for p in [&dead, &mine, &other] {
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"x").unwrap();
        }
        let removed = remove_stale_temps(&d).unwrap();
        if cfg!(unix) {
            assert_eq!(removed, std::slice::from_ref(&dead));
            assert!(!dead.exists());
        }
        assert!(mine.exists() && other.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
