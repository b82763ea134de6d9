//! Output files written whole or not at all.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// `path` with `.tmp` appended: where a file is written before it is renamed.
pub(crate) fn temporary(path: &Path) -> PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    PathBuf::from(tmp)
}

/// Write `bytes` to a temporary name beside `path`, then rename it to `path`, so
/// that a reader (or a resumed run after a kill) never sees a partial file.
pub(crate) fn write_atomic(path: &Path, bytes: impl AsRef<[u8]>) -> Result<()> {
    let tmp = Temporary::new(temporary(path));
    std::fs::write(tmp.path(), bytes).with_context(|| format!("writing {}", tmp.path().display()))?;
    tmp.commit(path)
}

/// A file being written under a temporary name: removed when dropped (an error
/// or an interruption on the way) unless [`Temporary::commit`] renamed it into place.
pub(crate) struct Temporary {
    path: PathBuf,
    committed: bool,
}

impl Temporary {
    pub(crate) fn new(path: PathBuf) -> Self {
        Self { path, committed: false }
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Rename the file to `to` (atomically, replacing any file there).
    pub(crate) fn commit(mut self, to: &Path) -> Result<()> {
        std::fs::rename(&self.path, to).with_context(|| format!("writing {}", to.display()))?;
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
