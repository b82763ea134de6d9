//! The contract's own round trip, with no simulator: the synthetic dataset
//! written by schema's writer, read back by its reader, judged by its validator
//! — and a damaged copy refused by the validator, naming the file.

use bricklay_schema::synthetic::{write_synthetic, SyntheticOptions};
use bricklay_schema::{validate, Dataset, Split};

fn small() -> SyntheticOptions {
    SyntheticOptions { tasks: 4, trials_per_task: 2, frames_per_trial: 6, width: 16, height: 12, ..Default::default() }
}

#[test]
fn what_the_writer_writes_the_reader_reads_and_the_validator_accepts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let summary = write_synthetic(&out, &small()).unwrap();
    let report = validate(&out);
    assert!(report.is_valid(), "{report:?}");
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.tasks.len(), 4);
    let episodes: Vec<_> = ds.episodes.to_vec();
    assert_eq!(episodes.len(), 8);
    assert_eq!(summary.episodes as usize, episodes.len());
    for e in &episodes {
        let frames = ds.read_frames(e.episode_index).unwrap();
        assert_eq!(frames.frames.len(), 6, "episode {}", e.episode_index);
    }
    let splits: Vec<Split> = ds.tasks.iter().map(|t| t.split).collect();
    assert!(splits.contains(&Split::Train), "{splits:?}");
    // Typed statistics of every low-dimensional feature read back.
    let s = ds.feature_stats("observation.state").unwrap();
    assert_eq!(s.mean.len(), 6);
    assert_eq!(s.count as usize, 8 * 6);
}

#[test]
fn a_damaged_file_is_reported_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    write_synthetic(&out, &small()).unwrap();
    let data = out.join("data/chunk-000/file-000.parquet");
    let mut bytes = std::fs::read(&data).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    std::fs::write(&data, bytes).unwrap();
    let report = validate(&out);
    assert!(!report.is_valid());
    let text = format!("{report:?}");
    assert!(text.contains("data/chunk-000/file-000.parquet"), "{text}");
}
