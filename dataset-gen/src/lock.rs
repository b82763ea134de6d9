//! One writer per output folder, bound to its run.
//!
//! While `generate` (or `merge`) writes a folder it holds an exclusive advisory
//! lock on [`LOCK`] in it (`flock` on Unix, `LockFileEx` on Windows, through
//! `std::fs::File::try_lock`): a second writer is refused while the first runs,
//! and the operating system releases the lock when the process ends in any way
//! (a crash or SIGKILL included), so there is no stale lock to clean up — a lock
//! file whose lock nobody holds belongs to an interrupted run. The file holds
//! the writer's process id (for the message to a second writer) and the run's
//! identity — generator version, config (with the seed) and shard — so that
//! `--resume` continues only the run that was interrupted. It is removed when
//! the dataset is complete.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

/// The lock file in an output folder that is being written.
pub const LOCK: &str = ".bricklay.lock";

/// What a dataset is a function of: generator version, config (with the seed)
/// and shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    /// The generator and its version.
    pub generator: String,
    /// The shard, `k/n`, if any.
    pub shard: Option<String>,
    /// The whole generation config, with the seed.
    pub config: serde_json::Value,
}

#[derive(Debug, Serialize, Deserialize)]
struct LockRecord {
    pid: u32,
    run: Option<RunIdentity>,
}

/// The held lock of an output folder.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
}

/// Whether `dir` has a lock file whose lock another process holds; then its pid.
pub fn held_by_other(dir: &Path) -> Result<Option<u32>> {
    let path = dir.join(LOCK);
    let file = match std::fs::OpenOptions::new().read(true).write(true).open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot be opened", path.display())),
    };
    match file.try_lock() {
        Ok(()) => Ok(None),
        Err(std::fs::TryLockError::WouldBlock) => Ok(Some(read_record(&file).map(|r| r.pid).unwrap_or(0))),
        Err(std::fs::TryLockError::Error(e)) => Err(e).with_context(|| format!("{}: cannot be locked", path.display())),
    }
}

fn read_record(mut file: &File) -> Option<LockRecord> {
    let mut text = String::new();
    file.rewind().ok()?;
    file.take(1 << 24).read_to_string(&mut text).ok()?;
    serde_json::from_str(&text).ok()
}

fn busy(dir: &Path, pid: u32) -> anyhow::Error {
    let who = if pid == 0 { "another process".to_string() } else { format!("another process (pid {pid})") };
    anyhow::anyhow!(
        "{}: {who} is writing this folder; wait for it to finish or stop it (a second writer would corrupt it)",
        dir.display()
    )
}

impl RunLock {
    /// Take the lock of `dir` (created if missing), or refuse naming the process
    /// that holds it. Returns the lock and the identity recorded by the run that
    /// last held it, if any.
    pub fn acquire(dir: &Path) -> Result<(Self, Option<RunIdentity>)> {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot be created", dir.display()))?;
        let path = dir.join(LOCK);
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("{}: cannot be created", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(busy(dir, read_record(&file).map(|r| r.pid).unwrap_or(0)))
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("{}: cannot be locked", path.display()))
            }
        }
        let previous = read_record(&file).and_then(|r| r.run);
        let mut lock = Self { file, path };
        lock.record(previous.as_ref())?;
        Ok((lock, previous))
    }

    /// Record `run` (and this process) as the folder's writer.
    pub fn record(&mut self, run: Option<&RunIdentity>) -> Result<()> {
        let record = LockRecord { pid: std::process::id(), run: run.cloned() };
        let mut text = serde_json::to_vec_pretty(&record)?;
        text.push(b'\n');
        let write = |f: &mut File| -> std::io::Result<()> {
            f.set_len(0)?;
            f.rewind()?;
            f.write_all(&text)?;
            f.sync_data()
        };
        write(&mut self.file).with_context(|| format!("{}: cannot be written", self.path.display()))
    }

    /// The folder is complete: remove the lock file, then release the lock.
    pub fn release(self) -> Result<()> {
        std::fs::remove_file(&self.path).with_context(|| format!("{}: cannot be removed", self.path.display()))
    }
}

/// The differences between the identity a folder was started with and the
/// current one, as `field: started value vs now value` (empty if none).
pub fn differences(started: &RunIdentity, now: &RunIdentity) -> Vec<String> {
    let mut out = Vec::new();
    if started.generator != now.generator {
        out.push(format!("generator: {} (started) vs {} (now)", started.generator, now.generator));
    }
    if started.shard != now.shard {
        let s = |v: &Option<String>| v.clone().unwrap_or_else(|| "none".into());
        out.push(format!("--shard: {} (started) vs {} (now)", s(&started.shard), s(&now.shard)));
    }
    diff_json(&started.config, &now.config, "", &mut out);
    out
}

fn diff_json(a: &serde_json::Value, b: &serde_json::Value, path: &str, out: &mut Vec<String>) {
    use serde_json::Value;
    let join = |k: &str| if path.is_empty() { k.to_string() } else { format!("{path}.{k}") };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let missing = Value::String("(absent)".into());
                diff_json(x.get(k).unwrap_or(&missing), y.get(k).unwrap_or(&missing), &join(k), out);
            }
        }
        _ if a != b => {
            out.push(format!("{}: {a} (started) vs {b} (now)", if path.is_empty() { "config" } else { path }))
        }
        _ => {}
    }
}

/// Refuse a mismatch between the identity a folder was started with and now.
pub fn check_same_run(dir: &Path, started: &RunIdentity, now: &RunIdentity, what: &str) -> Result<()> {
    let diffs = differences(started, now);
    if !diffs.is_empty() {
        let shown: Vec<&str> = diffs.iter().take(8).map(String::as_str).collect();
        bail!(
            "{}: {what} was started with another run: {}{}; resume with the config, seed and shard it was started \
             with, or pass --force (without --resume) to start over",
            dir.display(),
            shown.join("; "),
            if diffs.len() > 8 { format!("; and {} more", diffs.len() - 8) } else { String::new() }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn identity(speed: f64, seed: u64) -> RunIdentity {
        RunIdentity {
            generator: "g 1".into(),
            shard: None,
            config: serde_json::json!({"seed": seed, "trial": {"speed_fraction": speed}}),
        }
    }

    #[test]
    fn a_second_writer_is_refused_until_the_first_releases() {
        let dir = tempfile::tempdir().unwrap();
        let (mut first, previous) = RunLock::acquire(dir.path()).unwrap();
        assert!(previous.is_none());
        first.record(Some(&identity(0.5, 0))).unwrap();
        // Another open file description of the same file: another writer.
        let e = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())) && e.contains("is writing"), "{e}");
        assert_eq!(held_by_other(dir.path()).unwrap(), Some(std::process::id()));
        // Dropped without release (a killed run): the identity stays for --resume.
        drop(first);
        assert_eq!(held_by_other(dir.path()).unwrap(), None);
        let (again, previous) = RunLock::acquire(dir.path()).unwrap();
        assert_eq!(previous, Some(identity(0.5, 0)));
        again.release().unwrap();
        assert!(!dir.path().join(LOCK).exists());
    }

    #[test]
    fn differences_name_the_field_and_both_values() {
        assert!(differences(&identity(0.5, 0), &identity(0.5, 0)).is_empty());
        let d = differences(&identity(0.5, 0), &identity(0.25, 5));
        assert_eq!(d, vec!["seed: 0 (started) vs 5 (now)", "trial.speed_fraction: 0.5 (started) vs 0.25 (now)"]);
    }
}
