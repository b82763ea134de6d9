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
    /// A temporary file at `path` itself (a name of the caller's choosing).
    pub fn new(path: PathBuf) -> Self {
        Self { path, committed: false }
    }

    /// The temporary file of `target`: [`temporary`]`(target)`.
    pub fn beside(target: &Path) -> Self {
        Self::new(temporary(target))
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
    let tmp = Temporary::beside(path);
    std::fs::write(tmp.path(), bytes).map_err(|e| SchemaError::io(tmp.path(), e))?;
    tmp.commit(path)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
