//! `dataset-gen query`: polars SQL over the committed sample, checked against what
//! the schema crate's reader says about the same dataset.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

fn sample() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/sample")
}

fn query(sql: &str, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dataset-gen")).arg("query").arg(sample()).arg(sql).args(extra).output().unwrap()
}

fn csv(sql: &str) -> Vec<Vec<String>> {
    let out = query(sql, &["--format", "csv"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().lines().skip(1).map(|l| l.split(',').map(str::to_string).collect()).collect()
}

#[test]
fn mean_episode_length_per_class_matches_the_reader() {
    let ds = bricklay_schema::Dataset::open(sample()).unwrap();
    let mut want: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    for e in &ds.episodes {
        let s = want.entry(e.design_class.to_string()).or_default();
        s.0 += e.length;
        s.1 += 1;
    }
    let rows = csv(
        "SELECT design_class, AVG(length) AS mean_length FROM episodes GROUP BY design_class ORDER BY design_class",
    );
    assert_eq!(rows.len(), want.len());
    for (row, (class, (sum, n))) in rows.iter().zip(&want) {
        assert_eq!(&row[0], class);
        let got: f64 = row[1].parse().unwrap();
        assert!((got - *sum as f64 / *n as f64).abs() < 1e-9, "{class}: {got}");
    }
}

#[test]
fn frames_and_joins_cover_the_whole_dataset() {
    let ds = bricklay_schema::Dataset::open(sample()).unwrap();
    let rows = csv("SELECT COUNT(*) AS n, MAX(\"index\") AS last FROM frames");
    assert_eq!(rows[0][0].parse::<u64>().unwrap(), ds.info.total_frames);
    assert_eq!(rows[0][1].parse::<u64>().unwrap(), ds.info.total_frames - 1);
    let rows = csv("SELECT t.split, COUNT(*) AS episodes FROM episodes e JOIN tasks t ON e.task_index = t.task_index \
         GROUP BY t.split ORDER BY t.split");
    for row in rows {
        let split: bricklay_schema::Split = row[0].parse().unwrap();
        let want: usize = ds.tasks_in(split).map(|t| ds.episodes_of_task(t.task_index).count()).sum();
        assert_eq!(row[1].parse::<usize>().unwrap(), want, "{split}");
    }
}

#[test]
fn parquet_and_json_outputs_and_bad_sql() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("tasks.parquet");
    let out =
        query("SELECT task_index, spacing FROM tasks", &["--format", "parquet", "--output", file.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let batch = bricklay_schema::parquet_io::read_all(&file).unwrap();
    let ds = bricklay_schema::Dataset::open(sample()).unwrap();
    assert_eq!(batch.num_rows(), ds.tasks.len());
    let out = query("SELECT COUNT(*) AS n FROM tasks", &["--format", "json"]);
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json[0]["n"], serde_json::json!(ds.tasks.len()));
    let out = query("SELECT nope FROM episodes", &[]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope"));
}
