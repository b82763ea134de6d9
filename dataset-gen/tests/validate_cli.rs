//! `dataset-gen validate` on the sample and on damaged copies of it: each kind of
//! damage makes it exit non-zero with a message naming the damaged file.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float32Array, RecordBatch};
use arrow::datatypes::Schema;
use bricklay_dataset_gen::synthetic::{write_synthetic, SyntheticOptions};
use bricklay_schema::parquet_io::{read_all, write_batch};
use bricklay_schema::video::encode_rgb;

const DATA: &str = "data/chunk-000/file-000.parquet";
const RGB1: &str = "videos/observation.images.rgb/chunk-000/file-001.gif";
const DEPTH0: &str = "videos/observation.images.depth/chunk-000/file-000.gif";

fn sample() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), &SyntheticOptions::default()).unwrap();
    dir
}

/// Run `dataset-gen validate` and return (exit code, stdout, stderr).
fn validate(dir: &Path) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dataset-gen")).arg("validate").arg(dir).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Damage a fresh sample and check that validation names `file` with `reason`.
fn assert_detects(damage: impl FnOnce(&Path), file: &str, reason: &str) {
    let dir = sample();
    damage(dir.path());
    let (code, _, stderr) = validate(dir.path());
    assert_ne!(code, 0, "damage to {file} was not detected");
    let line = stderr.lines().find(|l| l.contains(file) && l.contains(reason));
    assert!(line.is_some(), "no problem naming {file} with `{reason}` in:\n{stderr}");
}

fn rewrite_parquet(path: &Path, edit: impl FnOnce(RecordBatch) -> RecordBatch) {
    let batch = read_all(path).unwrap();
    write_batch(path, &edit(batch)).unwrap();
}

#[test]
fn the_sample_is_valid() {
    let dir = sample();
    let (code, stdout, stderr) = validate(dir.path());
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("valid (6 episodes, 72 frames"), "{stdout}");
}

#[test]
fn truncated_parquet() {
    assert_detects(
        |d| {
            let p = d.join(DATA);
            let len = std::fs::metadata(&p).unwrap().len();
            std::fs::OpenOptions::new().write(true).open(&p).unwrap().set_len(len / 2).unwrap();
        },
        DATA,
        "parquet",
    );
}

#[test]
fn missing_gif() {
    assert_detects(|d| std::fs::remove_file(d.join(RGB1)).unwrap(), RGB1, "missing");
}

#[test]
fn stray_extra_file() {
    assert_detects(|d| std::fs::write(d.join("data/chunk-000/notes.txt"), "hi").unwrap(), "notes.txt", "stray");
}

#[test]
fn gif_with_the_wrong_frame_count() {
    assert_detects(
        |d| {
            let frame = vec![100u8; 128 * 72 * 3];
            let frames: Vec<&[u8]> = vec![&frame; 11];
            std::fs::write(d.join(RGB1), encode_rgb(128, 72, 10, &frames).unwrap().bytes).unwrap();
        },
        RGB1,
        "has 11 frames, episode 1 has 12",
    );
}

#[test]
fn one_flipped_byte() {
    assert_detects(
        |d| {
            let p = d.join(DEPTH0);
            let mut bytes = std::fs::read(&p).unwrap();
            let i = bytes.len() / 2;
            bytes[i] ^= 0x01;
            std::fs::write(&p, bytes).unwrap();
        },
        DEPTH0,
        "SHA-256",
    );
}

#[test]
fn bad_timestamps() {
    assert_detects(
        |d| {
            rewrite_parquet(&d.join(DATA), |batch| {
                let i = batch.schema().index_of("timestamp").unwrap();
                let ts = batch.column(i).as_any().downcast_ref::<Float32Array>().unwrap();
                let shifted: Float32Array = ts.iter().map(|t| t.map(|t| t + 0.001)).collect();
                let mut cols: Vec<ArrayRef> = batch.columns().to_vec();
                cols[i] = Arc::new(shifted);
                RecordBatch::try_new(batch.schema(), cols).unwrap()
            })
        },
        DATA,
        "is not frame_index / fps",
    );
}

#[test]
fn unknown_schema_major() {
    assert_detects(
        |d| {
            let p = d.join("meta/bricklay.json");
            let text = std::fs::read_to_string(&p).unwrap().replace("\"schema_version\": 1", "\"schema_version\": 2");
            std::fs::write(&p, text).unwrap();
        },
        "meta/bricklay.json",
        "schema_version 2 is not supported",
    );
}

#[test]
fn tasks_without_the_pandas_metadata() {
    assert_detects(
        |d| {
            rewrite_parquet(&d.join("meta/tasks.parquet"), |batch| {
                let schema = Arc::new(Schema::new(batch.schema().fields().clone()));
                RecordBatch::try_new(schema, batch.columns().to_vec()).unwrap()
            })
        },
        "meta/tasks.parquet",
        "pandas metadata",
    );
}

#[test]
fn missing_dataset_folder_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, stderr) = validate(&dir.path().join("nope"));
    assert_ne!(code, 0);
    assert!(stderr.contains("nope") && stderr.contains("not a directory"), "{stderr}");
}
