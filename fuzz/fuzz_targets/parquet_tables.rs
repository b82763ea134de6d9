//! The parquet readers behind `validate` and `Dataset::open`: the bytes as the
//! episodes table, the tasks table and one episode's frames (row group 0 of a
//! data file); and the visited-states reader behind `dataset-gen relabel`.
//! Any bytes give rows or an error, never a panic.
#![no_main]
use std::io::Write;

use bricklay_schema::frames_from_batch;
use bricklay_schema::parquet_io::{read_all_limited, Footers};
use bricklay_schema::{episodes_from_batch, tasks_from_batch};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The readers contain panics of the parquet decoder (catch_unwind, turned
    // into an error naming the file); libfuzzer-sys's panic hook would abort
    // before they can. The default hook prints and lets them unwind; a panic
    // anywhere else still unwinds into libfuzzer-sys, which reports it.
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let _ = std::panic::take_hook();
    });
    let mut file = tempfile_in_memory();
    file.as_file_mut().write_all(data).unwrap();
    let path = file.path().to_path_buf();
    if let Ok(batch) = read_all_limited(&path, 100_000) {
        let _ = episodes_from_batch(&batch, &path);
        let _ = tasks_from_batch(&batch, &path);
    }
    let _ = bricklay_schema::visited::read(&path);
    for rows in [1u64, 12, 57] {
        if let Ok(batch) = Footers::default().read_row_group(&path, 0, rows) {
            assert_eq!(batch.num_rows() as u64, rows);
            let _ = frames_from_batch(&batch, &path);
        }
    }
});

fn tempfile_in_memory() -> tempfile::NamedTempFile {
    let dir = std::env::var_os("BRICKLAY_FUZZ_TMP").map(std::path::PathBuf::from).unwrap_or_else(std::env::temp_dir);
    tempfile::NamedTempFile::new_in(dir).unwrap()
}
