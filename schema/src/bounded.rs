//! Reading files whose sizes are not trusted. A dataset may come from anywhere,
//! so nothing read from it decides an allocation on its own: a file is read only
//! when it is a regular file (a FIFO or a device in its place would block or
//! never end) and only up to a limit, and every size a file claims (a GIF's
//! screen, a parquet row group's rows) is checked against what the dataset's
//! metadata says before memory is set aside for it.

use std::fs::File;
use std::io::Read;
use std::path::Path;

use crate::error::{Result, SchemaError};

/// The largest JSON meta file read (`info.json`, `stats.json`, `bricklay.json`).
/// The paper preset's are a few hundred kB.
pub const MAX_JSON_BYTES: u64 = 64 << 20;

/// The largest single video file read (one episode's GIF). The paper preset's
/// are about 15 kB.
pub const MAX_VIDEO_BYTES: u64 = 1 << 30;

/// The most frames one episode may have: 33 minutes at 10 fps (3 min 20 s at
/// 100 fps); the presets' episodes have about 60.
pub const MAX_EPISODE_FRAMES: u64 = 20_000;

/// The most tasks a dataset may have (as many as a generation config allows).
pub const MAX_TASKS: u64 = 100_000;

/// The most episodes a dataset may have: 15 trials (bricks) of each task.
pub const MAX_EPISODES: u64 = MAX_TASKS * 15;

/// `n` bytes, readably (`12.3 MB`).
pub fn human_bytes(n: u64) -> String {
    const UNITS: [&str; 5] = ["bytes", "kB", "MB", "GB", "TB"];
    let mut v = n as f64;
    let mut unit = 0;
    while v >= 1000.0 && unit + 1 < UNITS.len() {
        v /= 1000.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{n} bytes")
    } else {
        format!("{v:.1} {}", UNITS[unit])
    }
}

pub use crate::error::io_reason;

/// Open `path` for reading if it is a regular file (symbolic links followed),
/// so that a FIFO, a socket or a device in its place is refused instead of
/// blocking or reading forever.
pub fn open_regular(path: &Path) -> Result<File> {
    let meta = std::fs::metadata(path).map_err(|e| SchemaError::io(path, e))?;
    if !meta.is_file() {
        return Err(not_regular(path, &meta));
    }
    let file = File::open(path).map_err(|e| SchemaError::io(path, e))?;
    // The path may have been replaced between the two calls.
    let meta = file.metadata().map_err(|e| SchemaError::io(path, e))?;
    if !meta.is_file() {
        return Err(not_regular(path, &meta));
    }
    Ok(file)
}

fn not_regular(path: &Path, meta: &std::fs::Metadata) -> SchemaError {
    SchemaError::input(path.display().to_string(), format!("is {}, not a regular file", kind(meta)))
}

fn kind(meta: &std::fs::Metadata) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() || t.is_block_device() {
            return "a device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if meta.is_dir() {
        "a directory"
    } else {
        "a special file"
    }
}

/// Read a regular file of at most `max_bytes` bytes.
pub fn read_regular(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    let file = open_regular(path)?;
    let len = file.metadata().map_err(|e| SchemaError::io(path, e))?.len();
    let too_big = |n: u64| {
        SchemaError::input(
            path.display().to_string(),
            format!("is {}; at most {} allowed", human_bytes(n), human_bytes(max_bytes)),
        )
    };
    if len > max_bytes {
        return Err(too_big(len));
    }
    // The file may grow while it is read: never read past the limit.
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes + 1).read_to_end(&mut bytes).map_err(|e| SchemaError::io(path, e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Read a regular UTF-8 text file of at most `max_bytes` bytes.
pub fn read_regular_text(path: &Path, max_bytes: u64) -> Result<String> {
    String::from_utf8(read_regular(path, max_bytes)?)
        .map_err(|_| SchemaError::input(path.display().to_string(), "is not UTF-8 text"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_capped_and_special_files_refused() {
        let dir = tempfile::tempdir().unwrap();
        let small = dir.path().join("small.json");
        std::fs::write(&small, b"{}").unwrap();
        assert_eq!(read_regular(&small, 2).unwrap(), b"{}");
        let e = read_regular(&small, 1).unwrap_err().to_string();
        assert!(e.contains("small.json") && e.contains("2 bytes") && e.contains("at most 1 bytes"), "{e}");
        let e = read_regular(dir.path(), 10).unwrap_err().to_string();
        assert!(e.contains("a directory, not a regular file"), "{e}");
        #[cfg(unix)]
        {
            // A character device that never ends, and one behind a symbolic link.
            let e = read_regular(Path::new("/dev/zero"), 10).unwrap_err().to_string();
            assert!(e.contains("a device"), "{e}");
            let link = dir.path().join("info.json");
            std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
            assert!(read_regular(&link, 10).unwrap_err().to_string().contains("a device"));
        }
    }

    #[test]
    fn readable_sizes_and_io_reasons() {
        assert_eq!(human_bytes(999), "999 bytes");
        assert_eq!(human_bytes(64 << 20), "67.1 MB");
        let e = std::io::Error::from_raw_os_error(2);
        assert!(e.to_string().contains("(os error 2)"));
        assert!(!io_reason(&e).contains("os error"), "{}", io_reason(&e));
        assert!(!io_reason(&e).is_empty());
    }
}
