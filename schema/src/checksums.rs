//! `SHA256SUMS`: one `<hex>  <path>` line per file, sorted by path, in the format
//! `sha256sum -c` checks.

use std::io::Read;
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::error::{Result, SchemaError};
use crate::paths::CHECKSUMS;

/// SHA-256 of a file, as lowercase hex.
pub fn sha256_file(path: &Path) -> Result<String> {
    let mut file = crate::bounded::open_regular(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = file.read(&mut buf).map_err(|e| SchemaError::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

/// SHA-256 of bytes, as lowercase hex.
pub fn sha256_bytes(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Every regular file under `root` (relative paths with `/`, sorted), except
/// `SHA256SUMS` itself.
pub fn list_files(root: &Path) -> Result<Vec<String>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
        let entries = std::fs::read_dir(dir).map_err(|e| SchemaError::io(dir, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| SchemaError::io(dir, e))?;
            let path = entry.path();
            let kind = entry.file_type().map_err(|e| SchemaError::io(&path, e))?;
            if kind.is_dir() {
                walk(root, &path, out)?;
            } else {
                let rel = path.strip_prefix(root).expect("walked below root");
                out.push(rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(root, root, &mut out)?;
    out.retain(|p| p != CHECKSUMS);
    out.sort();
    Ok(out)
}

/// The text of `SHA256SUMS` for `(path, hex)` entries.
pub fn render(entries: &[(String, String)]) -> String {
    let mut sorted: Vec<&(String, String)> = entries.iter().collect();
    sorted.sort();
    sorted.iter().map(|(path, hash)| format!("{hash}  {path}\n")).collect()
}

/// A listed path must name a file inside the dataset: relative, without `..`,
/// `.` or empty components. Returns why not.
pub fn check_relative(path: &str) -> std::result::Result<(), &'static str> {
    if path.starts_with('/') || path.starts_with('\\') || path.get(1..2) == Some(":") {
        return Err("which is an absolute path; SHA256SUMS lists paths relative to the dataset folder");
    }
    if path.split(['/', '\\']).any(|c| c.is_empty() || c == "." || c == "..") {
        return Err("whose path has an empty, `.` or `..` component; only plain relative paths are allowed");
    }
    Ok(())
}

/// Parse `SHA256SUMS` text into `(path, hex)` entries.
pub fn parse(text: &str) -> std::result::Result<Vec<(String, String)>, String> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, line)| {
            let (hash, path) =
                line.split_once("  ").ok_or_else(|| format!("line {}: expected `<sha256>  <path>`", i + 1))?;
            if hash.len() != 64 || !hash.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(format!("line {}: `{hash}` is not a SHA-256", i + 1));
            }
            Ok((path.to_string(), hash.to_string()))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listed_paths_must_be_plain_relative_paths() {
        assert!(check_relative("meta/info.json").is_ok());
        assert!(check_relative("/etc/passwd").unwrap_err().contains("absolute"));
        assert!(check_relative("../x").unwrap_err().contains("`..`"));
        assert!(check_relative("meta//info.json").is_err());
        assert!(check_relative("./meta/info.json").is_err());
    }
}
