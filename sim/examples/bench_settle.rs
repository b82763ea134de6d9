//! Median wall-clock time of one `physics::settle`, for a few kinds of release.
//!
//! `cargo run --release -p bricklay-sim --example bench_settle [-- REPEATS]`

use std::time::Instant;

use bricklay_sim::lhs::sample_balanced;
use bricklay_sim::physics::{settle, PlacedMode, SettleConfig, SettleOutcome};
use bricklay_sim::wall::{BrickPose, BRICKS};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let repeats: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(20);
    let designs: Vec<[BrickPose; BRICKS]> = sample_balanced(3, 20).into_iter().map(|(_, w)| w.bricks()).collect();
    let up = |b: &BrickPose, dz: f64| Translation3::new(0.0, 0.0, dz) * b.isometry();
    let fixed = SettleConfig::default();
    let dynamic = SettleConfig { placed: PlacedMode::Dynamic, ..fixed };
    // Trial k: bricks 0..k placed, brick k released near its place.
    let cases: [(&str, &SettleConfig); 5] = [
        ("every trial, 2 mm above", &fixed),
        ("trial 14, 2 mm above", &fixed),
        ("trial 14, 10 cm above", &fixed),
        ("trial 14, 70 mm off", &fixed),
        ("trial 14, 2 mm, dynamic wall", &dynamic),
    ];
    println!("{:<30} {:>8} {:>12} {:>8} {:>8}", "case", "settles", "median ms", "steps", "stable");
    for (i, (name, config)) in cases.iter().enumerate() {
        let mut times = Vec::new();
        let mut steps = Vec::new();
        let mut stable = 0;
        let mut total = 0;
        for _ in 0..repeats {
            for bricks in &designs {
                let trials: Vec<usize> = if i == 0 { (0..BRICKS).collect() } else { vec![14] };
                for k in trials {
                    let target = &bricks[k];
                    let release = match i {
                        2 => up(target, 0.1),
                        3 => {
                            let off = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), target.yaw)
                                * Vector3::new(0.07, 0.0, 0.002);
                            Translation3::from(off) * target.isometry()
                        }
                        _ => up(target, 0.002),
                    };
                    let start = Instant::now();
                    let out: SettleOutcome = settle(&bricks[..k], &release, config).expect("valid input");
                    times.push(start.elapsed().as_secs_f64() * 1e3);
                    steps.push(out.steps as f64);
                    stable += usize::from(out.stable);
                    total += 1;
                }
            }
        }
        println!(
            "{:<30} {:>8} {:>12.3} {:>8} {:>7.0}%",
            name,
            total,
            median(times),
            median(steps),
            100.0 * stable as f64 / total as f64
        );
    }
}
