//! What keeps the files of long runs sound when a process is killed or two are started on
//! one folder:
//!
//! - [`seal_bytes`] / [`open_sealed`]: a checksummed envelope for the binary checkpoints
//!   (collector, PEARL): `MACAWSH1`, the SHA-256 of the payload (32 bytes), the payload.
//!   Opening checks the digest, so a flipped bit is an error that names the file.
//! - [`DirLock`]: one writer per run folder. A lock file created with `create_new` holds
//!   the owner's pid (and, on Linux, its start time, so a reused pid is not mistaken for
//!   the owner); a second writer is refused with a message naming that pid; a lock whose
//!   owner is gone is taken over.
//! - [`clean_stale_tmp`]: the `<name>.tmp-<pid>` files that [`super::format::write_atomic`]
//!   leaves when killed between creating and renaming them are removed by the next run in
//!   that folder, when no live process has that pid.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::DataError;

/// First bytes of a sealed payload.
pub const SEAL_MAGIC: &[u8; 8] = b"MACAWSH1";

/// `payload` behind [`SEAL_MAGIC`] and its SHA-256.
pub fn seal_bytes(payload: &[u8]) -> Vec<u8> {
    let digest = macaw_core::checkpoint::sha256(payload);
    let mut out = Vec::with_capacity(payload.len() + 40);
    out.extend_from_slice(SEAL_MAGIC);
    out.extend_from_slice(&digest);
    out.extend_from_slice(payload);
    out
}

/// Whether `bytes` start like [`seal_bytes`]'s output.
pub fn is_sealed(bytes: &[u8]) -> bool {
    bytes.starts_with(SEAL_MAGIC)
}

/// The payload of sealed bytes when its checksum matches (`Ok(None)`: the bytes are not
/// sealed at all; `Err`: sealed, but truncated or changed).
pub fn unseal(bytes: &[u8]) -> Result<Option<&[u8]>, String> {
    if !is_sealed(bytes) {
        return Ok(None);
    }
    if bytes.len() < 40 {
        return Err("truncated: shorter than its checksum".into());
    }
    let (stored, payload) = (&bytes[8..40], &bytes[40..]);
    if macaw_core::checkpoint::sha256(payload) != stored {
        return Err(format!(
            "checksum mismatch: the payload of {} bytes does not hash to the stored SHA-256; \
             the file is corrupt",
            payload.len()
        ));
    }
    Ok(Some(payload))
}

/// The checked payload of a sealed file's bytes; `what` says what the file is in errors,
/// which name `path`. Bytes without the envelope are refused (written before checkpoints
/// carried checksums: they cannot be told apart from damaged ones).
pub fn open_sealed<'a>(path: &Path, bytes: &'a [u8], what: &str) -> Result<&'a [u8], DataError> {
    let invalid = |message: String| DataError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    match unseal(bytes) {
        Ok(Some(payload)) => Ok(payload),
        Ok(None) => Err(invalid(format!(
            "{what} without a checksum: written before checkpoints carried one (or not by \
             macaw), so it cannot be told apart from a damaged file; it is refused (delete it \
             to start the run again)"
        ))),
        Err(e) => Err(invalid(format!("{what}: {e}"))),
    }
}

/// Syncs a folder, so that a rename inside it survives a power loss (a no-op where folders
/// cannot be opened, as on Windows).
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        std::fs::File::open(dir)?.sync_all()
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(())
    }
}

/// The start time of a process (clock ticks since boot, field 22 of `/proc/<pid>/stat`);
/// `None` where there is no `/proc` or no such process.
fn start_time(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// Whether a process with this pid is running (where that cannot be told, `true`, so that
/// nothing of a live process is taken).
pub fn pid_alive(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    if Path::new("/proc/self").exists() {
        return Path::new(&format!("/proc/{pid}")).exists();
    }
    #[cfg(unix)]
    {
        std::process::Command::new("kill")
            .args(["-0", &pid.to_string()])
            .stderr(std::process::Stdio::null())
            .status()
            .map_or(true, |s| s.success())
    }
    #[cfg(not(unix))]
    {
        true
    }
}

/// Removes the files `<name>.tmp-<pid>` of `dir` whose pid is not a live process (nor this
/// one); returns the paths removed. A folder that does not exist has none.
pub fn clean_stale_tmp(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return removed;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some((stem, pid)) = name.rsplit_once(".tmp-") else {
            continue;
        };
        let Ok(pid) = pid.parse::<u32>() else {
            continue;
        };
        let is_file = entry.file_type().is_ok_and(|t| t.is_file());
        if stem.is_empty() || !is_file || pid == std::process::id() || pid_alive(pid) {
            continue;
        }
        if std::fs::remove_file(entry.path()).is_ok() {
            removed.push(entry.path());
        }
    }
    removed
}

/// What a lock file says about its owner.
fn owner_token(pid: u32) -> String {
    match start_time(pid) {
        Some(t) => format!("pid {pid}\nstart {t}\n"),
        None => format!("pid {pid}\n"),
    }
}

/// The pid of a lock file's owner when that process still runs (the same start time,
/// where the file records one).
fn live_owner(text: &str) -> Option<u32> {
    let mut pid = None;
    let mut start = None;
    for line in text.lines() {
        match line.split_once(' ') {
            Some(("pid", v)) => pid = v.trim().parse::<u32>().ok(),
            Some(("start", v)) => start = v.trim().parse::<u64>().ok(),
            _ => {}
        }
    }
    let pid = pid?;
    if !pid_alive(pid) {
        return None;
    }
    match (start, start_time(pid)) {
        (Some(a), Some(b)) if a != b => None,
        _ => Some(pid),
    }
}

/// One writer of a folder: the lock file exists while this value lives (removed on drop,
/// if it is still ours).
#[derive(Debug)]
pub struct DirLock {
    path: PathBuf,
    token: String,
}

impl DirLock {
    /// Takes the lock file `path` (its folder is created), or says which live process holds
    /// it; `what` names the folder's use in that message ("run folder runs/x").
    pub fn acquire(path: &Path, what: &str) -> Result<Self, DataError> {
        let io = |source| DataError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io)?;
        }
        let token = owner_token(std::process::id());
        for _ in 0..5 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(path)
            {
                Ok(mut f) => {
                    f.write_all(token.as_bytes()).map_err(io)?;
                    f.sync_all().map_err(io)?;
                    return Ok(DirLock {
                        path: path.to_path_buf(),
                        token,
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let mut text = std::fs::read_to_string(path).unwrap_or_default();
                    if text.is_empty() {
                        // Its owner may be between creating and writing it.
                        std::thread::sleep(std::time::Duration::from_millis(100));
                        text = std::fs::read_to_string(path).unwrap_or_default();
                    }
                    if let Some(pid) = live_owner(&text) {
                        return Err(DataError::Invalid {
                            path: path.to_path_buf(),
                            message: format!(
                                "the {what} is in use by process {pid} (this lock file says \
                                 so): two writers would interleave their files; wait for it \
                                 to finish or stop it"
                            ),
                        });
                    }
                    // A stale lock: its owner is gone. (Two processes taking over the same
                    // stale lock in the same instant could both succeed; a new lock is only
                    // created with create_new, so that needs a removal between them.)
                    match std::fs::remove_file(path) {
                        Ok(()) => {}
                        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                        Err(e) => return Err(io(e)),
                    }
                }
                Err(e) => return Err(io(e)),
            }
        }
        Err(DataError::Invalid {
            path: path.to_path_buf(),
            message: format!("could not take the lock of the {what}"),
        })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        if std::fs::read_to_string(&self.path).is_ok_and(|t| t == self.token) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Tests only: sleeps for the milliseconds in the environment variable `var` (unset: no
/// pause), announcing it on stderr, so that a test can kill the process at a known point
/// (just before or after a checkpoint).
#[doc(hidden)]
pub fn test_pause(var: &str) {
    if let Some(ms) = std::env::var(var).ok().and_then(|v| v.parse::<u64>().ok()) {
        eprintln!("{var}: pausing {ms} ms");
        std::thread::sleep(std::time::Duration::from_millis(ms));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("macaw-durable-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A pid that is not running: a child that has exited and been reaped.
    fn dead_pid() -> u32 {
        let mut c = std::process::Command::new("true").spawn().unwrap();
        let pid = c.id();
        c.wait().unwrap();
        assert!(!pid_alive(pid));
        pid
    }

    #[test]
    fn sealed_bytes_round_trip_and_a_flipped_bit_is_caught() {
        let payload = b"some checkpoint payload".to_vec();
        let sealed = seal_bytes(&payload);
        assert_eq!(unseal(&sealed), Ok(Some(&payload[..])));
        assert_eq!(unseal(&payload), Ok(None));
        for at in [0, 9, 45, sealed.len() - 1] {
            let mut bad = sealed.clone();
            bad[at] ^= 0x10;
            let p = Path::new("x/ckpt");
            let res = open_sealed(p, &bad, "a collector checkpoint");
            let err = res.unwrap_err().to_string();
            assert!(err.contains("x/ckpt"), "{err}");
            assert!(
                err.contains("checksum") || err.contains("without a checksum"),
                "{err}"
            );
        }
        let err = open_sealed(Path::new("y"), &payload, "a checkpoint")
            .unwrap_err()
            .to_string();
        assert!(err.contains("without a checksum"), "{err}");
    }

    #[test]
    fn a_second_writer_is_refused_and_a_stale_lock_is_taken_over() {
        let d = tmp("lock");
        let lock = d.join("lock");
        let held = DirLock::acquire(&lock, "run folder").unwrap();
        let err = DirLock::acquire(&lock, "run folder")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("process {}", std::process::id())),
            "{err}"
        );
        drop(held);
        assert!(!lock.exists(), "released on drop");
        std::fs::write(&lock, format!("pid {}\n", dead_pid())).unwrap();
        let taken = DirLock::acquire(&lock, "run folder").unwrap();
        assert!(std::fs::read_to_string(&lock)
            .unwrap()
            .starts_with(&format!("pid {}\n", std::process::id())));
        drop(taken);
        // A live pid whose start time differs is a reused pid, not the owner.
        std::fs::write(&lock, format!("pid {}\nstart 1\n", std::process::id())).unwrap();
        if start_time(std::process::id()).is_some_and(|t| t != 1) {
            DirLock::acquire(&lock, "run folder").unwrap();
        }
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn stale_temporary_files_are_removed_live_ones_kept() {
        let d = tmp("clean");
        let dead = d.join(format!("checkpoint.safetensors.tmp-{}", dead_pid()));
        let live = d.join("steps.csv.tmp-1"); // pid 1 runs as long as the system does
        let own = d.join(format!("eval.csv.tmp-{}", std::process::id()));
        let other = d.join("notes.tmp-abc");
        for f in [&dead, &live, &own, &other] {
            std::fs::write(f, b"x").unwrap();
        }
        assert_eq!(clean_stale_tmp(&d), vec![dead.clone()]);
        assert!(!dead.exists() && live.exists() && own.exists() && other.exists());
        std::fs::remove_dir_all(&d).ok();
    }
}
