//! Benchmark of the expert motion: plans every trial (all 15 bricks) of `N`
//! sampled designs (balanced across classes) and prints the median time per
//! trial and per IK call, the frame counts and any failures.
//!
//! ```text
//! cargo run --release -p bricklay-sim --example bench_trial -- [N] [seed] [corners]
//! ```
//!
//! With `corners`, the 256 corners of the design box are planned as well.

use std::time::Instant;

use bricklay_schema::robot::RobotDescription;
use bricklay_sim::ik::IkSolver;
use bricklay_sim::lhs::sample_balanced;
use bricklay_sim::scene::SceneLayout;
use bricklay_sim::trial::{run_trial, TrialConfig};
use bricklay_sim::wall::BRICKS;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(20, |a| a.parse().expect("N"));
    let seed: u64 = args.next().map_or(7, |a| a.parse().expect("seed"));
    let layout = SceneLayout::default();
    let model = RobotDescription::irb2600_12_185();
    let config = TrialConfig::default();
    let mut designs = sample_balanced(seed, n);
    if args.next().as_deref() == Some("corners") {
        use bricklay_sim::wall::{Param, WallParams};
        for mask in 0..(1u32 << Param::ALL.len()) {
            let mut w = WallParams::from_array([0.0; 8]);
            for (i, p) in Param::ALL.iter().enumerate() {
                let r = p.range();
                w.set(*p, if mask & (1 << i) != 0 { r.max } else { r.min });
            }
            designs.push((bricklay_schema::DesignClass::WaveRotated, w));
        }
    }
    let mut times = Vec::new();
    let mut frames = Vec::new();
    let mut attempts_over_1 = 0;
    let mut rrt_used = 0;
    let mut checks = Vec::new();
    let mut failures = Vec::new();
    for (task, (class, wall)) in designs.iter().enumerate() {
        for k in 0..BRICKS {
            let start = Instant::now();
            let result = run_trial(&layout, &model, wall, k, seed, task as u64, &config);
            times.push(start.elapsed().as_secs_f64());
            match result {
                Ok(trial) => {
                    frames.push(trial.frames.len() as f64);
                    attempts_over_1 += usize::from(trial.stats.attempts > 1);
                    rrt_used += usize::from(trial.stats.plan.iterations > 0);
                    checks.push(trial.stats.checks as f64);
                }
                Err(e) => failures.push(format!(
                    "task {task} ({class:?}, min gap {:.4} m, spacing {:.3}) brick {k}: {e}",
                    wall.clearance().min_gap,
                    wall.spacing
                )),
            }
        }
    }
    // IK alone: the nearest solution for each target pose.
    let robot = layout.robot(model.clone());
    let ik = IkSolver::new(&robot);
    let poses: Vec<_> = designs.iter().flat_map(|(_, w)| w.bricks()).map(|b| SceneLayout::place_pose(&b)).collect();
    let current = [0.0, 0.3, 0.0, 0.0, 1.2, 0.0];
    let mut ik_times = Vec::new();
    let mut sink = 0.0;
    for _ in 0..20 {
        let start = Instant::now();
        for p in &poses {
            if let Ok(q) = ik.nearest(p, &current) {
                sink += q[0];
            }
        }
        ik_times.push(start.elapsed().as_secs_f64() / poses.len() as f64);
    }
    let home = bricklay_sim::trial::home_configuration(&layout, &robot, &config).expect("home");
    println!("home (deg): {:?}", home.map(|v| (v.to_degrees() * 10.0).round() / 10.0));
    let trials = times.len();
    println!("designs {n}, trials {trials}, succeeded {}, failed {}", trials - failures.len(), failures.len());
    println!(
        "median time per trial: {:.3} ms (max {:.3} ms)",
        median(&mut times.clone()) * 1e3,
        times.iter().cloned().fold(0.0, f64::max) * 1e3
    );
    println!("median time per IK call (nearest): {:.3} µs ({sink:.1})", median(&mut ik_times) * 1e6);
    let min_f = frames.iter().cloned().fold(f64::INFINITY, f64::min);
    let max_f = frames.iter().cloned().fold(0.0, f64::max);
    println!("frames per trial: median {}, min {min_f}, max {max_f}", median(&mut frames));
    println!("trials needing more than one planning attempt: {attempts_over_1}");
    println!("trials whose transfer needed the RRT (direct edge blocked): {rrt_used}");
    println!("collision checks per trial: median {}", median(&mut checks));
    for f in failures.iter().take(std::env::var("BENCH_SHOW").ok().and_then(|v| v.parse().ok()).unwrap_or(30)) {
        println!("FAIL {f}");
    }
}
