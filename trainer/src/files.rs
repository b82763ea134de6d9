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
    let tmp = temporary(path);
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}
