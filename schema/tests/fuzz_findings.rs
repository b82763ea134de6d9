//! Inputs the fuzz targets (fuzz/) found crashing a reader, kept as regression
//! tests: each must now give an error that names the file, never a panic.

use std::path::Path;

use bricklay_schema::parquet_io::{read_all_limited, Footers};

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

/// `parquet_tables`: a footer whose column chunk has a negative offset or size
/// made the parquet crate's reader assert (`column start and length should not
/// be negative`) and abort. (The file is the fuzzer's input, minimised.)
#[test]
fn a_column_chunk_with_a_negative_offset_is_an_error() {
    let path = fixture("fuzz-negative-column-chunk.parquet");
    let e = read_all_limited(&path, 100_000).unwrap_err().to_string();
    assert!(e.contains("fuzz-negative-column-chunk.parquet") && e.contains("column chunks"), "{e}");
    for rows in [1u64, 12, 57] {
        let e = Footers::default().read_row_group(&path, 0, rows).unwrap_err().to_string();
        assert!(e.contains("fuzz-negative-column-chunk.parquet"), "{e}");
    }
}

/// `parquet_tables`, after the fix above: a data page whose RLE run header is a
/// varint of more than 10 bytes makes the parquet crate's
/// `BitReader::get_vlq_int` assert ("Num of bytes exceed MAX_VLQ_BYTE_LEN"; in
/// the fuzz build, with overflow checks, a shift overflow first) — a panic on
/// bad input inside parquet 60.2.0. The readers now turn a decoder panic into an
/// error naming the file. (The file is the fuzzer's input, minimised.)
/// The second file is a later finding of the same decoder (in the repetition
/// levels, not minimised).
#[test]
fn an_overlong_rle_varint_is_an_error() {
    for name in ["fuzz-bit-reader-shift-overflow.parquet", "fuzz-rep-level-varint-overflow.parquet"] {
        let path = fixture(name);
        let e = read_all_limited(&path, 100_000).unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
        for rows in [1u64, 12, 57] {
            match Footers::default().read_row_group(&path, 0, rows) {
                Ok(batch) => assert_eq!(batch.num_rows() as u64, rows),
                Err(e) => assert!(e.to_string().contains(name), "{e}"),
            }
        }
    }
    let e = read_all_limited(&fixture("fuzz-bit-reader-shift-overflow.parquet"), 100_000).unwrap_err().to_string();
    assert!(e.contains("parquet decoder failed"), "{e}");
}
