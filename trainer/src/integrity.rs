//! Checking that the dataset files the trainer reads are the files its
//! `SHA256SUMS` lists.
//!
//! The dataset's content hash (the SHA-256 of `SHA256SUMS`) names the frame
//! cache and is recorded in checkpoints; it only means what it says if the files
//! read are the ones listed. So before a dataset is used, every file the
//! trainer reads from it — the meta files, the frame files and the videos
//! (whose decoded frames the cache holds, so they are checked on a warm cache
//! too) — is hashed and compared with its line in `SHA256SUMS`. A file that
//! differs or is not listed is refused, named. Hashing runs at about 1 GB/s per
//! core; the paper preset (186 MB) takes a fraction of a second.
//!
//! The check is against damage (a truncated copy, a flipped byte, a file
//! replaced by hand), not against a file changed while the trainer runs.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use bricklay_schema::checksums;
use rayon::prelude::*;

/// The listed SHA-256 of every file in a dataset's `SHA256SUMS`, and the
/// content hash (the SHA-256 of that file).
pub(crate) struct Listed {
    pub content_hash: String,
    hashes: HashMap<String, String>,
}

impl Listed {
    /// Read `root/SHA256SUMS`.
    pub fn read(root: &Path) -> Result<Self> {
        let path = root.join(bricklay_schema::paths::CHECKSUMS);
        let bytes = std::fs::read(&path).with_context(|| {
            format!("reading {} (the trainer checks every file it reads against it)", path.display())
        })?;
        let text = std::str::from_utf8(&bytes).with_context(|| format!("{}: not UTF-8 text", path.display()))?;
        let entries = checksums::parse(text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(Self { content_hash: checksums::sha256_bytes(&bytes), hashes: entries.into_iter().collect() })
    }

    /// Check the files `rel` (relative paths with `/`) of the dataset in `root`
    /// against their listed hashes, in parallel; the first failure, in the
    /// order given, names the file.
    pub fn verify(&self, root: &Path, rel: &[String]) -> Result<()> {
        let sums = root.join(bricklay_schema::paths::CHECKSUMS);
        let outcome: Vec<Result<()>> = rel
            .par_iter()
            .map(|r| {
                let path = root.join(r);
                let Some(listed) = self.hashes.get(r) else {
                    bail!(
                        "{}: not listed in {} (the dataset is incomplete or was changed)",
                        path.display(),
                        sums.display()
                    );
                };
                if !path.is_file() {
                    bail!("{}: listed in {} but missing", path.display(), sums.display());
                }
                let found = checksums::sha256_file(&path).with_context(|| format!("reading {}", path.display()))?;
                if &found != listed {
                    bail!(
                        "{}: SHA-256 {found} differs from {listed} in {} (the file is damaged or was changed; \
                         `dataset-gen validate` lists every problem)",
                        path.display(),
                        sums.display()
                    );
                }
                Ok(())
            })
            .collect();
        outcome.into_iter().collect()
    }
}
