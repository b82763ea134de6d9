//! The dataset card `README.md`: Hugging Face front matter, what the dataset holds,
//! its features, and how to load it with LeRobot, pyarrow and polars.

use std::fmt::Write;

use crate::design::{DesignClass, Split};
use crate::features::{Dtype, Feature};
use crate::meta::{BricklayMeta, Info};
use crate::tables::TaskRow;

/// Render the dataset card.
pub fn render(
    name: &str,
    license: &str,
    info: &Info,
    meta: &BricklayMeta,
    features: &[Feature],
    tasks: &[TaskRow],
) -> String {
    let mut s = summary(name, license, info, meta, tasks);
    s += &lineage_section(meta);
    s += &features_section(meta, features);
    s += &loading_section(name);
    s
}

/// The front matter, what the dataset holds and its design classes per split.
fn summary(name: &str, license: &str, info: &Info, meta: &BricklayMeta, tasks: &[TaskRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "---");
    let _ = writeln!(s, "license: {license}");
    let _ = writeln!(s, "task_categories:\n- robotics");
    let _ = writeln!(s, "tags:\n- LeRobot\n- bricklay\n- robotic-assembly\n- meta-imitation-learning\n- simulation");
    let _ = writeln!(s, "configs:\n- config_name: default\n  data_files: data/*/*.parquet");
    let _ = writeln!(s, "---\n");
    let _ = writeln!(s, "# {name}\n");
    let _ = writeln!(
        s,
        "Expert pick-and-place demonstrations of a simulated {} laying {} × {} × {} mm bricks into \
         parametric walls, written by {} {} (schema_version {}, dataset_version {}, seed {}). \
         The layout is LeRobot {} with GIF videos.\n",
        meta.robot.model,
        meta.brick.size_m[0] * 1000.0,
        meta.brick.size_m[1] * 1000.0,
        meta.brick.size_m[2] * 1000.0,
        meta.generator.name,
        meta.generator.version,
        meta.schema_version,
        meta.dataset_version,
        meta.seed,
        info.codebase_version,
    );
    let _ = writeln!(
        s,
        "- {} tasks (wall designs), {} episodes, {} frames at {} fps",
        info.total_tasks, info.total_episodes, info.total_frames, info.fps
    );
    for (split, range) in &info.splits {
        let _ = writeln!(s, "- split `{split}`: episodes {range}");
    }
    let _ = writeln!(s, "\n| design class | typology | train | val | test |\n|---|---|---|---|---|");
    for class in DesignClass::ALL {
        let count = |split| tasks.iter().filter(|t| t.design_class == class && t.split == split).count();
        let _ = writeln!(
            s,
            "| `{class}` | {} | {} | {} | {} |",
            class.typology(),
            count(Split::Train),
            count(Split::Val),
            count(Split::Test)
        );
    }
    s
}

/// Where a relabelled (DAgger) dataset came from, round by round.
fn lineage_section(meta: &BricklayMeta) -> String {
    let mut s = String::new();
    if meta.relabelled.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "\n## Lineage\n\nDAgger rounds: the states a policy visited in closed loop in the parent dataset, \
         labelled with the expert's corrective increments (the planner replanned from each state) and added \
         as episodes after each task's own.\n\n| round | parent dataset_version | parent content hash | \
         checkpoint SHA-256 | policy | split | episodes added | states | unrecoverable |\n|---|---|---|---|---|---|---|---|---|"
    );
    // The words and hashes come from the meta file: shown only as what they
    // should be (short words, hex digits), never as markup.
    let word = |v: &str| {
        let ok = !v.is_empty()
            && v.len() <= 64
            && v.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.');
        if ok {
            v.to_string()
        } else {
            "(not shown)".to_string()
        }
    };
    for r in &meta.relabelled {
        let _ = writeln!(
            s,
            "| {} | {} | `{}` | `{}` | {} | {} | {} | {} | {} |",
            r.round,
            word(&r.parent_dataset_version),
            word(&r.parent_content_hash),
            word(&r.checkpoint_sha256),
            word(&r.policy),
            word(&r.split),
            r.episodes.len(),
            r.states,
            r.unrecoverable.len()
        );
    }
    s
}

/// The features, the depth encoding and the tolerance settings.
fn features_section(meta: &BricklayMeta, features: &[Feature]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "\n## Features\n\n| feature | dtype | shape | entries |\n|---|---|---|---|");
    for f in features {
        let entries = match f.dtype {
            Dtype::Video => "GIF, one file per episode".to_string(),
            Dtype::Image => "16-bit greyscale PNG per frame in the data files, depth in mm".to_string(),
            _ => f.names.join(", "),
        };
        let _ = writeln!(s, "| `{}` | {} | {:?} | {} |", f.name, f.dtype.as_str(), f.shape, entries);
    }
    let q = &meta.camera.depth_quantisation;
    let _ = writeln!(
        s,
        "\nDepth is 8-bit: code 0 means no return, codes 1…255 map linearly to {}…{} m \
         (`z = {} + (code − 1) / 254 · {}`). Camera intrinsics and extrinsics, the robot's kinematics, \
         the gripper, the tolerances and the full generation config are in `meta/bricklay.json`. \
         Wall parameters per task and the split are in `meta/tasks.parquet`. Every file is listed in \
         `SHA256SUMS` (`sha256sum -c SHA256SUMS`).",
        q.near_m,
        q.far_m,
        q.near_m,
        q.far_m - q.near_m
    );
    if features.iter().any(|f| f.dtype == Dtype::Image) {
        let _ = writeln!(
            s,
            "\nLossless depth: `{}` holds each frame's depth as a 16-bit greyscale PNG inside the data \
             files (a LeRobot `image` feature with `is_depth_map`, `depth_unit` mm): the value is the depth \
             along the optical axis rounded to a millimetre, 0 means no depth (nothing hit, or beyond \
             65.535 m); no near/far window. LeRobot returns it as float32 millimetres, shape (1, H, W); \
             its statistics in `meta/stats.json` are in millimetres too.",
            crate::features::DEPTH_MM
        );
    }
    let _ = writeln!(s, "\n| tolerance | position (mm) | yaw (deg) |\n|---|---|---|");
    for t in &meta.tolerances {
        let _ = writeln!(s, "| {} | {} | {} |", t.name, t.position_mm, t.yaw_deg);
    }
    s
}

/// How to load it with LeRobot, pyarrow and polars.
fn loading_section(name: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "\n## Loading\n\nLeRobot (0.6):\n\n```python");
    let _ = writeln!(s, "from lerobot.datasets.lerobot_dataset import LeRobotDataset");
    let _ = writeln!(s, "ds = LeRobotDataset(\"local/{name}\", root=\"path/to/this/folder\")");
    let _ = writeln!(s, "frame = ds[0]  # dict of tensors, images decoded from the GIFs\n```\n");
    let _ = writeln!(s, "pyarrow:\n\n```python\nimport pyarrow.dataset as pads");
    let _ = writeln!(s, "frames = pads.dataset(\"data\", format=\"parquet\").to_table()");
    let _ = writeln!(s, "tasks = pads.dataset(\"meta/tasks.parquet\").to_table()\n```\n");
    let _ = writeln!(s, "polars:\n\n```python\nimport polars as pl");
    let _ = writeln!(s, "episodes = pl.read_parquet(\"meta/episodes/*/*.parquet\")");
    let _ = writeln!(s, "episodes.group_by(\"design_class\").agg(pl.col(\"length\").mean())\n```");
    s
}
