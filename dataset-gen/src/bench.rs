//! `bench`: the performance numbers of the README, measured in one run — IK
//! calls, trial planning without rendering, RGB-D rendering per core, settling,
//! and a fixed generation workload end to end. Medians of repeated batches, since
//! shared machines are noisy.

use std::time::Instant;

use anyhow::Result;
use bricklay_schema::depth_image::{depth_to_mm, encode_png16};
use bricklay_schema::kinematics::Joints;
use bricklay_sim::ik::IkSolver;
use bricklay_sim::links::robot_boxes;
use bricklay_sim::physics::settle;
use bricklay_sim::render::Renderer;
use bricklay_sim::scene::{brick_box, SceneLayout};
use bricklay_sim::shapes::Material;
use bricklay_sim::trial::{home_configuration, run_trial};

use crate::config::{GenerationConfig, Preset};
use crate::generate::{plan, run, RunOptions};
use crate::record::{PlannedTask, Recorder};

/// The median of `repeats` timings of `f`, each divided by `per` (seconds).
fn median_of(repeats: usize, per: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() / per as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Peak resident set size of this process (bytes), where the OS reports it.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// One benchmark result line.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Measurement {
    /// What was measured.
    pub name: String,
    /// The measured value.
    pub value: f64,
    /// Its unit (e.g. `episodes/s`).
    pub unit: String,
}

fn m(name: &str, value: f64, unit: &str) -> Measurement {
    Measurement { name: name.into(), value, unit: unit.into() }
}

/// Run the benchmarks; `generation_tasks` sets the size of the end-to-end
/// workload (tasks × 15 trials, with `depth_png16` the lossless depth images too),
/// written under `scratch`.
pub fn bench(
    generation_tasks: usize,
    jobs: usize,
    depth_png16: bool,
    scratch: &std::path::Path,
) -> Result<Vec<Measurement>> {
    let mut config = Preset::Small.config();
    config.image.depth_png16 = depth_png16;
    let recorder = Recorder::new(&config);
    let tasks = plan(&config);
    let mut out = Vec::new();

    // IK: nearest solution to the home configuration, for every brick of 20 designs.
    let ik = IkSolver::new(&recorder.robot);
    let home = home_configuration(&recorder.layout, &recorder.robot, &recorder.trial)?;
    let targets: Vec<_> =
        tasks.iter().take(20).flat_map(|t| t.wall.bricks().map(|b| SceneLayout::place_pose(&b))).collect();
    let ik_time = median_of(31, targets.len() * 10, || {
        for _ in 0..10 {
            for t in &targets {
                std::hint::black_box(ik.nearest(t, &home).ok());
            }
        }
    });
    out.push(m("IK (nearest solution)", ik_time * 1e6, "µs/call"));

    out.extend(bench_trials(&config, &recorder, &tasks));
    out.extend(bench_rendering(&recorder, &tasks, &home));
    out.extend(bench_generation(&config, generation_tasks, jobs, scratch)?);
    if let Some(rss) = peak_rss_bytes() {
        out.push(m("peak RSS of the benchmark process", rss as f64 / 1e6, "MB"));
    }
    Ok(out)
}

/// Trial planning without rendering, 60 trials over 20 designs, and the
/// settling of each released brick: medians.
fn bench_trials(config: &GenerationConfig, recorder: &Recorder, tasks: &[PlannedTask]) -> Vec<Measurement> {
    let mut out = Vec::new();
    let mut trial_times = Vec::new();
    for (i, t) in tasks.iter().take(20).enumerate() {
        for k in [i % 5, 5 + i % 5, 10 + i % 5] {
            let start = Instant::now();
            let trial = run_trial(
                &recorder.layout,
                &recorder.robot,
                &t.wall,
                k,
                config.seed,
                t.generation_index,
                &recorder.trial,
            );
            let planned = start.elapsed().as_secs_f64();
            if let Ok(trial) = trial {
                let bricks = t.wall.bricks();
                let release = trial.release_frame().unwrap_or(trial.frames.len() - 1);
                let f = &trial.frames[release.saturating_sub(1)];
                let pose = nalgebra::Isometry3::from_parts(
                    nalgebra::Translation3::new(f.tcp_xyz[0], f.tcp_xyz[1], f.tcp_xyz[2]),
                    nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::z_axis(), trial.place_yaw),
                );
                let s = Instant::now();
                let _ = settle(&bricks[..k], &pose, &recorder.settle);
                trial_times.push((planned, s.elapsed().as_secs_f64()));
            }
        }
    }
    let mut plan_t: Vec<f64> = trial_times.iter().map(|t| t.0).collect();
    let mut settle_t: Vec<f64> = trial_times.iter().map(|t| t.1).collect();
    plan_t.sort_by(f64::total_cmp);
    settle_t.sort_by(f64::total_cmp);
    out.push(m("trial planning (plan, smooth, time-parameterise)", plan_t[plan_t.len() / 2] * 1e3, "ms/trial"));
    out.push(m("settling a released brick (rapier3d)", settle_t[settle_t.len() / 2] * 1e3, "ms/settle"));
    out.push(m(
        "full trial without rendering",
        (plan_t[plan_t.len() / 2] + settle_t[settle_t.len() / 2]) * 1e3,
        "ms/trial",
    ));

    out
}

/// RGB-D rendering of a 15-brick wall with the robot at `home`, and its
/// lossless depth PNG, one core.
fn bench_rendering(recorder: &Recorder, tasks: &[PlannedTask], home: &Joints) -> Vec<Measurement> {
    let mut out = Vec::new();
    // Rendering: 15 bricks, robot, gripper, floor, feeder at 128 × 72, one core.
    let wall = tasks[0].wall.bricks();
    let mut scene = recorder.layout.static_boxes().to_vec();
    scene.extend(wall.iter().map(|b| brick_box(b, Material::PlacedBrick)));
    scene.extend(robot_boxes(&recorder.robot, &recorder.gripper, home));
    let (w, h) = (recorder.camera.intrinsics.width, recorder.camera.intrinsics.height);
    let mut r = Renderer::new(w, h);
    let render = median_of(31, 200, || {
        for _ in 0..200 {
            r.render(&recorder.camera, &scene);
            std::hint::black_box(r.depth_codes(&recorder.depth));
        }
    });
    out.push(m(&format!("RGB-D rendering {w}×{h}, {} boxes, one core", scene.len()), 1.0 / render, "frames/s"));
    // The lossless depth of that frame as a 16-bit PNG (`--depth-png16`).
    let mm: Vec<u16> = r.depth().iter().map(|&z| depth_to_mm(z)).collect();
    let png = median_of(31, 200, || {
        for _ in 0..200 {
            std::hint::black_box(encode_png16(w, h, &mm).ok());
        }
    });
    out.push(m(&format!("16-bit depth PNG encoding {w}×{h}, one core"), 1.0 / png, "frames/s"));

    out
}

/// End to end: a fixed workload (`tasks` × 15 trials) through the whole generator, under `scratch`.
fn bench_generation(
    config: &GenerationConfig,
    tasks: usize,
    jobs: usize,
    scratch: &std::path::Path,
) -> Result<Vec<Measurement>> {
    let mut out = Vec::new();
    // End to end: a fixed workload through the whole generator.
    let mut workload: GenerationConfig = config.clone();
    workload.tasks = tasks;
    let dir = scratch.join("bench-dataset");
    let report = run(
        &workload,
        &RunOptions {
            out: dir.clone(),
            jobs,
            shard: None,
            resume: false,
            force: true,
            progress: false,
            report: scratch.join("bench-dataset.run.json"),
            stop: None,
        },
    )?;
    out.push(m(
        &format!("generation, {} episodes, --jobs {jobs}", report.episodes),
        report.episodes_per_second,
        "episodes/s",
    ));
    out.push(m("generation frames", report.frames_per_second, "frames/s"));
    out.push(m("generation output", report.megabytes_per_second, "MB/s"));
    out.push(m("bytes per episode", report.bytes as f64 / report.episodes.max(1) as f64, "bytes"));
    out.push(m("paper preset (6,000 episodes) at this rate", 6000.0 / report.episodes_per_second, "s"));
    std::fs::remove_dir_all(&dir).ok();
    Ok(out)
}
