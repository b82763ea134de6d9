//! Files written whole or not at all, for every crate of the workspace.
//!
//! A file is written under its temporary name beside the final one
//! ([`crate::paths::temporary`]: `NAME.partial`) and renamed into place when
//! complete, so that a reader — or a run resumed after a kill — never sees a
//! partial file. [`Temporary`] removes the temporary file if it is dropped
//! before [`Temporary::commit`] (an error or a panic on the way), so a failed
//! write leaves nothing behind either; [`write_atomic`] does both for bytes in
//! memory.

use std::path::{Path, PathBuf};

use crate::error::{Result, SchemaError};
use crate::paths::temporary;

/// A file being written under a temporary name: removed when dropped unless
/// [`Temporary::commit`] renamed it into place.
#[derive(Debug)]
pub struct Temporary {
    path: PathBuf,
    committed: bool,
}

impl Temporary {
    /// A temporary file at `path` itself (a name of the caller's choosing,
    /// which the caller may have created already).
    pub fn new(path: PathBuf) -> Self {
        Self { path, committed: false }
    }

    /// The temporary file of `target`: [`temporary`]`(target)`. Whatever is
    /// there already — a file left by a killed writer, or a link or FIFO put
    /// there — is removed first (a link itself, not what it points at), so
    /// that the write creates a new file of its own.
    pub fn beside(target: &Path) -> Self {
        let path = temporary(target);
        if std::fs::symlink_metadata(&path).is_ok_and(|m| !m.is_dir()) {
            let _ = std::fs::remove_file(&path);
        }
        Self::new(path)
    }

    /// Where to write.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rename the file to `to` (atomically, replacing any file there).
    pub fn commit(mut self, to: &Path) -> Result<()> {
        std::fs::rename(&self.path, to).map_err(|e| SchemaError::io(to, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Write `bytes` to `path` whole or not at all: under its temporary name, then
/// renamed. On failure neither name holds a partial file (an earlier file at
/// `path` is left as it was); the error names the file that failed.
pub fn write_atomic(path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    use std::io::Write as _;
    let tmp = Temporary::beside(path);
    // A new file only: never through a link or into another file's inode.
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(tmp.path())
        .map_err(|e| SchemaError::io(tmp.path(), e))?;
    file.write_all(bytes.as_ref()).map_err(|e| SchemaError::io(tmp.path(), e))?;
    drop(file);
    tmp.commit(path)
}

/// Whether `dir` holds a dataset: its `meta/info.json` or `meta/bricklay.json`
/// exists (whatever else is there).
pub fn is_dataset(dir: &Path) -> bool {
    dir.join(crate::paths::INFO).exists() || dir.join(crate::paths::BRICKLAY).exists()
}

/// The dataset that `path` would be written in: `path` itself or the nearest
/// folder above it that holds a dataset ([`is_dataset`]), found after
/// resolving `..` and symbolic links of the part of `path` that exists (so a
/// link into a dataset, or `DS/meta/../x`, is seen for what it is).
pub fn dataset_containing(path: &Path) -> Option<PathBuf> {
    let absolute = if path.is_absolute() { path.to_path_buf() } else { std::env::current_dir().ok()?.join(path) };
    // Component by component: what exists is resolved (links followed), what
    // does not is taken as written (`..` then undoes the part before it).
    let mut resolved = PathBuf::new();
    for part in absolute.components() {
        match part {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                resolved.pop();
            }
            other => {
                resolved.push(other);
                if let Ok(real) = resolved.canonicalize() {
                    resolved = real;
                }
            }
        }
    }
    resolved.ancestors().find(|d| is_dataset(d)).map(Path::to_path_buf)
}

/// Refuse to write `what` at `path` when it lies inside a dataset (or is
/// one): a dataset is written only by the commands whose job that is.
pub fn refuse_inside_dataset(path: &Path, what: &str) -> Result<()> {
    match dataset_containing(path) {
        Some(ds) => Err(SchemaError::input(
            path.display().to_string(),
            format!(
                "{what} would be written inside the dataset {}; a dataset is written only by generate and merge — \
                 choose a folder outside it",
                ds.display()
            ),
        )),
        None => Ok(()),
    }
}

/// Refuse to replace `path` unless it is missing or a regular file (not a
/// link, a device, a FIFO or a socket, which a rename would replace).
pub fn refuse_non_regular(path: &Path) -> Result<()> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => Err(SchemaError::input(
            path.display().to_string(),
            "is a symbolic link; name the file itself (links are not replaced)",
        )),
        Ok(m) if !m.is_file() => Err(SchemaError::input(
            path.display().to_string(),
            "is not a regular file (a device, FIFO, socket or folder); only regular files are replaced",
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_inside_a_dataset_is_found_through_links_and_dots() {
        let dir = tempfile::tempdir().unwrap();
        let ds = dir.path().join("ds");
        std::fs::create_dir_all(ds.join("meta")).unwrap();
        std::fs::write(ds.join("meta/info.json"), b"{}").unwrap();
        let ds = ds.canonicalize().unwrap();
        assert_eq!(dataset_containing(&ds), Some(ds.clone()));
        assert_eq!(dataset_containing(&ds.join("meta/sub/x")), Some(ds.clone()));
        assert_eq!(dataset_containing(&ds.join("nothing/../meta")), Some(ds.clone()));
        assert_eq!(dataset_containing(&dir.path().join("other/x")), None);
        assert_eq!(dataset_containing(&ds.join("meta/../../other")), None);
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(ds.join("meta"), dir.path().join("link")).unwrap();
            assert_eq!(dataset_containing(&dir.path().join("link/new")), Some(ds.clone()));
        }
        let e = refuse_inside_dataset(&ds.join("data"), "the run").unwrap_err().to_string();
        assert!(e.contains("inside the dataset"), "{e}");
        #[cfg(unix)]
        {
            let e = refuse_non_regular(Path::new("/dev/null")).unwrap_err().to_string();
            assert!(e.contains("symbolic link") || e.contains("not a regular file"), "{e}");
        }
        assert!(refuse_non_regular(&dir.path().join("new")).is_ok());
    }

    #[test]
    fn a_write_replaces_the_file_whole_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        std::fs::write(&path, b"old").unwrap();
        write_atomic(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("a.json")]);
    }

    #[test]
    fn a_failed_write_names_the_file_and_leaves_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no-such-folder").join("a.json");
        let e = write_atomic(&missing, b"x").unwrap_err().to_string();
        assert!(e.contains("a.json.partial"), "{e}");
        // A temporary dropped before commit is removed.
        let tmp = Temporary::beside(&dir.path().join("b.bin"));
        std::fs::write(tmp.path(), b"half").unwrap();
        let written = tmp.path().to_path_buf();
        drop(tmp);
        assert!(!written.exists());
    }

    /// A temporary name already taken — a link to a file elsewhere, a hard
    /// link, a FIFO — is not written through: the file elsewhere keeps its
    /// bytes and the target becomes a regular file of its own.
    #[cfg(unix)]
    #[test]
    fn a_taken_temporary_name_is_not_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let outside = dir.path().join("outside.txt");
        for (i, make) in ["symlink", "hardlink", "fifo"].iter().enumerate() {
            std::fs::write(&outside, b"keep").unwrap();
            let target = dir.path().join(format!("report-{i}.md"));
            let tmp = temporary(&target);
            match *make {
                "symlink" => std::os::unix::fs::symlink(&outside, &tmp).unwrap(),
                "hardlink" => std::fs::hard_link(&outside, &tmp).unwrap(),
                _ => assert!(std::process::Command::new("mkfifo").arg(&tmp).status().unwrap().success()),
            }
            write_atomic(&target, b"new").unwrap();
            assert_eq!(std::fs::read(&outside).unwrap(), b"keep", "{make}: the file elsewhere is untouched");
            let meta = std::fs::symlink_metadata(&target).unwrap();
            assert!(meta.file_type().is_file(), "{make}: the target is a regular file");
            assert_eq!(std::fs::read(&target).unwrap(), b"new");
        }
    }
}
