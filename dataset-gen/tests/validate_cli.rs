//! `dataset-gen validate` on the sample and on damaged copies of it: each kind of
//! damage makes it exit non-zero with a message naming the damaged file.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float32Array, RecordBatch};
use arrow::datatypes::Schema;
use bricklay_schema::depth_image::encode_png16;
use bricklay_schema::features::DEPTH_MM;
use bricklay_schema::parquet_io::{read_all, write_batch};
use bricklay_schema::synthetic::{write_synthetic, SyntheticOptions};
use bricklay_schema::video::encode_rgb;
use bricklay_schema::{image_array, images_from_batch};

const DATA: &str = "data/chunk-000/file-000.parquet";
const RGB1: &str = "videos/observation.images.rgb/chunk-000/file-001.gif";
const DEPTH0: &str = "videos/observation.images.depth/chunk-000/file-000.gif";

fn sample() -> tempfile::TempDir {
    sample_with(false)
}

fn sample_with(depth_png16: bool) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), &SyntheticOptions { depth_png16, ..SyntheticOptions::default() }).unwrap();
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
    assert_detects_in(sample(), damage, file, reason)
}

fn assert_detects_in(dir: tempfile::TempDir, damage: impl FnOnce(&Path), file: &str, reason: &str) {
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
    assert!(stderr.contains("nope: does not exist") && !stderr.contains("nope/."), "{stderr}");
}

/// Replace the depth image of row `row` of the first data file.
fn replace_depth_png(d: &Path, row: usize, png: &[u8]) {
    rewrite_parquet(&d.join(DATA), |batch| {
        let i = batch.schema().index_of(DEPTH_MM).unwrap();
        let mut pngs = images_from_batch(&batch, DEPTH_MM, Path::new(DATA)).unwrap();
        pngs[row] = png.to_vec();
        let mut cols: Vec<ArrayRef> = batch.columns().to_vec();
        cols[i] = image_array(&pngs);
        RecordBatch::try_new(batch.schema(), cols).unwrap()
    })
}

#[test]
fn the_sample_with_lossless_depth_is_valid() {
    let dir = sample_with(true);
    let (code, stdout, stderr) = validate(dir.path());
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("valid (6 episodes, 72 frames"), "{stdout}");
}

#[test]
fn corrupted_depth_png() {
    assert_detects_in(
        sample_with(true),
        |d| {
            let batch = read_all(&d.join(DATA)).unwrap();
            let mut png = images_from_batch(&batch, DEPTH_MM, Path::new(DATA)).unwrap()[5].clone();
            // Damage the compressed pixel data (IDAT), keep the header.
            let n = png.len();
            for b in &mut png[n / 2..n - 12] {
                *b = !*b;
            }
            replace_depth_png(d, 5, &png);
        },
        DATA,
        "row 5 (frame_index 5): `observation.images.depth_mm` is not a readable PNG",
    );
}

#[test]
fn depth_png_of_the_wrong_kind() {
    let eight_bit = {
        let img = image::GrayImage::from_pixel(128, 72, image::Luma([9]));
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        png
    };
    assert_detects_in(sample_with(true), |d| replace_depth_png(d, 3, &eight_bit), DATA, "expected 16-bit greyscale");
    let small = encode_png16(64, 72, &vec![1000; 64 * 72]).unwrap();
    assert_detects_in(sample_with(true), |d| replace_depth_png(d, 0, &small), DATA, "is 64x72, the camera 128x72");
}

#[test]
fn depth_column_present_iff_declared() {
    // Declared in info.json, column dropped from the data.
    assert_detects_in(
        sample_with(true),
        |d| {
            rewrite_parquet(&d.join(DATA), |batch| {
                let i = batch.schema().index_of(DEPTH_MM).unwrap();
                let mut b = batch.clone();
                b.remove_column(i);
                b
            })
        },
        DATA,
        "columns or dtypes differ",
    );
    // Column in the data, not declared in info.json.
    assert_detects_in(
        sample_with(true),
        |d| {
            let p = d.join("meta/info.json");
            let mut info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            info["features"].as_object_mut().unwrap().remove(DEPTH_MM);
            std::fs::write(&p, serde_json::to_string_pretty(&info).unwrap()).unwrap();
        },
        DATA,
        "columns or dtypes differ",
    );
}

#[test]
fn depth_stats_that_do_not_match_the_images() {
    assert_detects_in(
        sample_with(true),
        |d| {
            let p = d.join("meta/stats.json");
            let mut stats: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            // Stats scaled to [0, 1] as for RGB are wrong for a depth map.
            let max = stats[DEPTH_MM]["max"][0][0][0].as_f64().unwrap();
            stats[DEPTH_MM]["max"] = serde_json::json!([[[max / 65535.0]]]);
            std::fs::write(&p, serde_json::to_string_pretty(&stats).unwrap()).unwrap();
        },
        "meta/stats.json",
        "`observation.images.depth_mm`: `max`",
    );
}

/// A data file whose row groups claim more rows than the episodes table gives
/// it is reported without its rows being decoded (the counts decide allocations).
#[test]
fn row_groups_claiming_other_rows_than_the_episodes_table() {
    assert_detects(
        |d| {
            rewrite_parquet(&d.join(DATA), |batch| {
                arrow::compute::concat_batches(&batch.schema(), &[batch.clone(), batch.clone()]).unwrap()
            })
        },
        DATA,
        "row groups claim 144 rows, the episodes table 72 for this file",
    );
}
