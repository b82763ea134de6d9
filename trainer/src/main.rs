//! `trainer`: meta-imitation training and evaluation from bricklay datasets.
//!
//! The trainer reads datasets only through `bricklay-schema`. `train` meta-trains
//! a policy (see the library docs); `inspect` shows what the trainer sees of a
//! dataset; `tune` searches hyper-parameters over Table 1's ranges; `eval` scores
//! a run on held-out walls (open-loop, closed-loop, or whole walls).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use bricklay_eval_report::report::LoopMode;
use bricklay_schema::{Dataset, DesignClass, Split};
use bricklay_trainer::rollout::StepBudget;
use bricklay_trainer::PolicyInputs;
use bricklay_trainer::{EvalOptions, RunDir, SearchSpace, TrainConfig, TrainOptions, TuneOptions};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "trainer", version, about = "Meta-imitation training and evaluation from bricklay datasets")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Show a dataset's partitions as the trainer sees them: tasks and episodes per
    /// split and design class.
    Inspect {
        /// The dataset folder.
        #[arg(long)]
        dataset: PathBuf,
    },
    /// Meta-train a policy: writes RUN/metrics.csv, RUN/loss.png and a checkpoint
    /// (`.safetensors` + JSON sidecar) per epoch. Threads: RAYON_NUM_THREADS.
    Train(TrainArgs),
    /// Evaluate a run on held-out walls: adapt on `--shots` trials of each task,
    /// roll out `--rollouts` of the others, score at the dataset's tolerance
    /// settings. Writes eval.json, eval.md, eval-success.png and eval-errors.png (closed loop also frames-*.png and frames.md: the first rollout of each policy beside the recording).
    Eval(EvalArgs),
    /// Aggregate the eval.json of several training seeds of one config: per policy
    /// and setting the mean over seeds, each seed's value and a 95 % t interval;
    /// writes OUT/aggregate.json and OUT/aggregate.md.
    Aggregate {
        /// The eval.json files, one per seed.
        #[arg(required = true)]
        reports: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Two evaluations of one policy on the same tasks, paired task by task
    /// (other − base, with the 95 % task-level bootstrap interval): a DAgger
    /// round or a lever against its base. Prints a markdown table.
    Compare {
        /// The base's eval.json.
        base: PathBuf,
        /// The other's eval.json (same mode, split, shots, rollouts, seed,
        /// tolerances and tasks; the dataset may differ).
        other: PathBuf,
        /// The policy compared.
        #[arg(long, default_value = "maml")]
        policy: String,
    },
    /// Where an evaluation's rollouts end, per design class and course (row of
    /// the wall): one policy at one setting, the count of each ending and how
    /// close the rollouts that failed at the grasp came to the pick. The courses come
    /// from the dataset the evaluation ran on (its content hash must match).
    Failures {
        /// The evaluation (`eval.json`).
        eval: PathBuf,
        /// The dataset it was evaluated on.
        #[arg(long)]
        dataset: PathBuf,
        /// The policy.
        #[arg(long, default_value = "maml")]
        policy: String,
        /// The setting [default: the report's first].
        #[arg(long)]
        setting: Option<String>,
        /// Print the table as JSON instead of markdown.
        #[arg(long)]
        json: bool,
    },
    /// Draw the figures again, PNG and SVG, into OUT: an evaluation's
    /// eval-success and eval-errors from its eval.json (--eval), a run's loss
    /// figure from its last checkpoint's metrics (--run). Nothing is re-run.
    Plot {
        /// An eval.json.
        #[arg(long, required_unless_present = "run")]
        eval: Option<PathBuf>,
        /// A run folder.
        #[arg(long)]
        run: Option<PathBuf>,
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a markdown report (the pipeline's report.md) as one self-contained
    /// HTML page: tables, code and headings as HTML, every linked PNG/SVG/GIF
    /// figure inlined, so that the page needs no network and no files beside it.
    Html {
        /// The markdown file; image links are relative to its folder.
        report: PathBuf,
        /// The page to write (default: the report with `.html` for `.md`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The page's title (default: the report's first heading).
        #[arg(long)]
        title: Option<String>,
    },
    /// Hyper-parameter search over Table 1's ranges (meta-batch, inner steps, inner and
    /// outer learning rate, first order, pose weights): trains every trial into
    /// OUT/trial-NNN, scores it on the validation partition, writes OUT/results.csv
    /// (best first) and OUT/best.toml (a config for `train --config`).
    Tune(TuneArgs),
    /// Train and evaluate training seeds 0 … N−1 of one config, then aggregate
    /// them: OUT/seed-S/train (`--seed S`; with --baseline-config also
    /// OUT/seed-S/baseline, a multitask-bc run of the same seed), one
    /// evaluation per loop mode in OUT/seed-S/<mode> (the same --eval-seed for
    /// every training seed, so each is scored on the same shots and rollouts),
    /// and OUT/aggregate-<mode>/aggregate.{json,md} (as `trainer aggregate`). A
    /// run that has checkpoints is resumed (a finished one is kept), so an
    /// interrupted command continues where it stopped.
    Seeds(SeedsArgs),
    /// Print a config as TOML: the default one (Table 1's), or --from a file's,
    /// with --mode set if given (e.g. the multi-task BC baseline of a config).
    Config {
        /// A trainer TOML config to start from.
        #[arg(long)]
        from: Option<PathBuf>,
        /// Set the training algorithm (maml, multitask-bc or contextual).
        #[arg(long, value_parser = parse_mode)]
        mode: Option<bricklay_trainer::Mode>,
    },
    /// Write the main job's report of a pipeline work folder (scripts/pipeline.sh
    /// WORK): WORK/report.md and the same as one page, WORK/report.html — what
    /// was trained, each step's wall time, the dataset, the losses, both
    /// evaluations with their figures and the frame strips.
    Report {
        /// The pipeline's work folder.
        work: PathBuf,
    },
    /// Seconds per meta-step of a config on synthetic data of its shapes, through
    /// the training code path (bench/trainer_compare.sh compares with PyTorch).
    Bench(bricklay_trainer::bench::BenchArgs),
}

/// `trainer train`.
#[derive(clap::Args)]
struct TrainArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// The run folder.
    #[arg(long)]
    out: PathBuf,
    /// A TOML config (missing keys take the defaults; see `trainer config`)
    /// [default: the defaults, or with --resume the checkpoint's config].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the config's number of epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// [default: 0, or with --resume the checkpoint's seed]
    #[arg(long)]
    seed: Option<u64>,
    /// Continue from the last checkpoint in the run folder, with its config and
    /// seed (a different --config or --seed is refused; --epochs may raise the
    /// number of epochs).
    #[arg(long)]
    resume: bool,
    /// Decoded-frame cache folder [default: $XDG_CACHE_HOME/bricklay/trainer or
    /// ~/.cache/bricklay/trainer, else RUN/cache].
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Train on CUDA device 0 (a build with `--features cuda`).
    #[arg(long)]
    cuda: bool,
}

/// `trainer eval`.
#[derive(clap::Args)]
struct EvalArgs {
    /// The run folder (its last checkpoint unless --epoch).
    #[arg(long)]
    run: PathBuf,
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test", value_parser = parse_split)]
    split: Split,
    #[arg(long, value_enum, default_value_t = ModeArg::OpenLoop)]
    mode: ModeArg,
    /// Trials per task to adapt on.
    #[arg(long, default_value_t = 5)]
    shots: usize,
    /// Trials per task to roll out (of those not used as shots) [default: 5;
    /// not with `--mode wall`, which builds every brick of each wall].
    #[arg(long)]
    rollouts: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A multi-task behaviour-cloning run (`mode = "multitask-bc"`) to report beside.
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// The checkpoint epoch of --run [default: the last].
    #[arg(long)]
    epoch: Option<usize>,
    /// Output folder [default: the run folder].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Decoded-frame cache folder (as for train).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Require the run to have been trained with this held-out design class
    /// (`none`: the dataset's own partitions); refuse it otherwise.
    #[arg(long, value_parser = parse_holdout)]
    holdout_class: Option<HoldoutArg>,
    /// Require the run's policy inputs (all, no-design-params, no-design); refuse it otherwise.
    #[arg(long, value_parser = parse_inputs)]
    policy_inputs: Option<PolicyInputs>,
    /// `--mode wall`: stop a wall's build after its first faulty brick
    /// (default: go on from the world as it is).
    #[arg(long)]
    stop_on_failure: bool,
    /// Evaluate the expert's replay only (checks the simulated world; the
    /// run's checkpoint still sets the image size).
    #[arg(long)]
    expert_only: bool,
    /// Closed loop on train or val tasks: also write the states the run's
    /// policy visits (at the first setting) to this parquet file, for
    /// `dataset-gen relabel` (DAgger).
    #[arg(long)]
    record_states: Option<PathBuf>,
    /// Closed loop and wall: a rollout may take this many times its recorded
    /// trial's steps (1 ..= 4; default 1, the trial's own length).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    step_budget: f64,
    /// Closed loop: write every step of every rollout at the first setting,
    /// as each policy saw it (its inputs, the TCP, the brick in the tool
    /// frame, its increment), to this CSV file.
    #[arg(long)]
    log_steps: Option<PathBuf>,
    /// Adapt every adapted policy (maml, bc-finetuned) with this many SGD
    /// steps on the shots instead of the run's `inner_steps` (1 ..= 1000),
    /// e.g. a fine-tuning budget chosen on validation tasks.
    #[arg(long)]
    adapt_steps: Option<usize>,
    /// ... and this learning rate instead of the run's `inner_lr` (greater than 0, at most 1).
    #[arg(long, allow_negative_numbers = true)]
    adapt_lr: Option<f64>,
    /// Record, per task, each adapted policy's BC loss on the recorded frames
    /// of its rollout trials before and after adaptation (eval.json
    /// `adaptation_loss`; eval.md sums it up).
    #[arg(long)]
    adaptation_loss: bool,
}

/// `trainer seeds`.
#[derive(clap::Args)]
struct SeedsArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// The folder of every seed's runs and evaluations and the aggregates.
    #[arg(long)]
    out: PathBuf,
    /// Number of training seeds (0 … N−1).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=1000))]
    seeds: u64,
    /// The training config (as for train).
    #[arg(long)]
    config: Option<PathBuf>,
    /// A multitask-bc config: also train that baseline per seed and report it beside.
    #[arg(long)]
    baseline_config: Option<PathBuf>,
    /// The loop modes to evaluate, comma-separated.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [ModeArg::OpenLoop, ModeArg::ClosedLoop])]
    modes: Vec<ModeArg>,
    /// The evaluation seed of every training seed's evaluation.
    #[arg(long, default_value_t = 0)]
    eval_seed: u64,
    /// Trials per task to adapt on.
    #[arg(long, default_value_t = 5)]
    shots: usize,
    /// Trials per task to roll out in open and closed loop [default: 5; a wall
    /// builds every brick of its wall].
    #[arg(long)]
    rollouts: Option<usize>,
    /// Override the configs' number of epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Decoded-frame cache folder (as for train).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
}

/// `trainer tune`.
#[derive(clap::Args)]
struct TuneArgs {
    /// The dataset folder.
    #[arg(long)]
    dataset: PathBuf,
    /// The search folder.
    #[arg(long)]
    out: PathBuf,
    /// Number of trials (sampled as a Latin hypercube).
    #[arg(long, default_value_t = 16)]
    trials: usize,
    /// Epochs per trial [default: the base config's].
    #[arg(long)]
    epochs: Option<usize>,
    /// Seeds the sampler and every trial's training.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The base config (everything not searched; see `trainer config`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// A TOML search space overriding the Table 1 ranges, e.g. `inner_steps = [1, 3]`.
    #[arg(long)]
    space: Option<PathBuf>,
    /// Continue the search in the search folder (finished trials are kept).
    #[arg(long)]
    resume: bool,
    /// Decoded-frame cache folder [default: as for `train`].
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Train on CUDA device 0 (a build with `--features cuda`).
    #[arg(long)]
    cuda: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ModeArg {
    /// Recorded observations, the policy's own joint state (the paper's evaluation).
    OpenLoop,
    /// The simulator renders the policy's own motion, with collisions and physics.
    ClosedLoop,
    /// Closed loop, whole walls: each test wall built brick by brick from an
    /// empty scene, every brick kept where it settled.
    Wall,
}

fn loop_mode(mode: ModeArg) -> LoopMode {
    match mode {
        ModeArg::OpenLoop => LoopMode::OpenLoop,
        ModeArg::ClosedLoop => LoopMode::ClosedLoop,
        ModeArg::Wall => LoopMode::Wall,
    }
}

fn parse_split(s: &str) -> Result<Split, String> {
    Split::ALL
        .into_iter()
        .find(|x| x.to_string() == s)
        .ok_or_else(|| format!("`{s}` is not a partition (allowed: train, val, test)"))
}

/// `--holdout-class`: a class, or `none`.
#[derive(Clone, Copy)]
struct HoldoutArg(Option<DesignClass>);

fn parse_holdout(s: &str) -> Result<HoldoutArg, String> {
    if s == "none" {
        return Ok(HoldoutArg(None));
    }
    s.parse::<DesignClass>().map(|c| HoldoutArg(Some(c))).map_err(|_| {
        let all: Vec<&str> = DesignClass::ALL.iter().map(|c| c.as_str()).collect();
        format!("`{s}` is not a design class (allowed: none, {})", all.join(", "))
    })
}

fn parse_inputs(s: &str) -> Result<PolicyInputs, String> {
    PolicyInputs::ALL.into_iter().find(|x| x.as_str() == s).ok_or_else(|| {
        let all: Vec<&str> = PolicyInputs::ALL.iter().map(|x| x.as_str()).collect();
        format!("`{s}` is not a policy input set (allowed: {})", all.join(", "))
    })
}

fn aggregate(reports: Vec<PathBuf>, out: PathBuf) -> anyhow::Result<()> {
    let a = bricklay_eval_report::aggregate::write_aggregate(&reports, &out)?;
    print!("{}", bricklay_eval_report::aggregate::markdown(&a));
    println!("\nreport {} and {}", out.join("aggregate.json").display(), out.join("aggregate.md").display());
    Ok(())
}

fn failures(
    eval: PathBuf,
    dataset: PathBuf,
    policy: String,
    setting: Option<String>,
    json: bool,
) -> anyhow::Result<()> {
    let text = bricklay_schema::bounded::read_regular_text(&eval, bricklay_eval_report::aggregate::MAX_EVAL_BYTES)
        .with_context(|| format!("{}: an eval.json (a committed eval.json.gz: gunzip it first)", eval.display()))?;
    let report: bricklay_eval_report::report::EvalReport =
        serde_json::from_str(&text).with_context(|| format!("{}: not an eval.json", eval.display()))?;
    // The episodes table is checked against SHA256SUMS, as training and evaluation check it.
    let (ds, hash) = bricklay_trainer::open_checked(&dataset, None)?;
    if hash != report.dataset_content_hash {
        anyhow::bail!(
            "{}: evaluated on the dataset with content hash {}; {} has {hash} (allowed: the dataset it ran on)",
            eval.display(),
            report.dataset_content_hash,
            dataset.display()
        );
    }
    let setting = match setting {
        Some(s) => s,
        None => report.tolerances.first().map(|t| t.name.clone()).context("the report lists no settings")?,
    };
    let bricks: std::collections::HashMap<u64, (u64, u32)> =
        ds.episodes.iter().map(|e| (e.episode_index, (e.task_index, e.course))).collect();
    let table = bricklay_eval_report::failures::by_course(&report, &policy, &setting, |e| bricks.get(&e).copied())
        .with_context(|| format!("{}", eval.display()))?;
    let out = match json {
        true => serde_json::to_string_pretty(&table)? + "\n",
        false => bricklay_eval_report::failures::markdown(&table),
    };
    // Not print!: a full or closed stdout is an error to report, not a panic.
    let mut stdout = std::io::stdout().lock();
    std::io::Write::write_all(&mut stdout, out.as_bytes())
        .and_then(|()| std::io::Write::flush(&mut stdout))
        .context("writing the table to standard output")?;
    Ok(())
}

fn plot(eval: Option<PathBuf>, run: Option<PathBuf>, out: PathBuf) -> anyhow::Result<()> {
    bricklay_schema::files::refuse_inside_dataset(&out, "the plots (--out)")?;
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot be created", out.display()))?;
    if let Some(path) = eval {
        let text = bricklay_schema::bounded::read_regular_text(&path, bricklay_eval_report::aggregate::MAX_EVAL_BYTES)?;
        let report: bricklay_eval_report::report::EvalReport =
            serde_json::from_str(&text).with_context(|| format!("{}: not an eval.json", path.display()))?;
        bricklay_eval_report::plot::eval_plots(&out, &report)?;
        println!("wrote {0}/eval-success.png, {0}/eval-errors.png (and .svg)", out.display());
    }
    if let Some(run) = run {
        let run = RunDir::new(run);
        let meta = run.open(run.choose(None)?)?.meta;
        let col = |f: fn(&bricklay_trainer::EpochMetrics) -> f32| meta.metrics.iter().map(f).collect::<Vec<_>>();
        let png = out.join("loss.png");
        bricklay_eval_report::plot::loss_plot(
            &png,
            &col(|m| m.meta_loss),
            &col(|m| m.val_query_loss),
            &col(|m| m.support_loss),
            &col(|m| m.query_loss),
        )?;
        println!("wrote {} (and .svg)", png.display());
    }
    Ok(())
}

fn eval(opts: EvalOptions) -> anyhow::Result<()> {
    let out = opts.out.clone().unwrap_or_else(|| opts.run.clone());
    let report = bricklay_trainer::evaluate(&opts)?;
    let names: Vec<String> =
        report.tolerances.iter().map(|t| format!("{} {}mm/{}°", t.name, t.position_mm, t.yaw_deg)).collect();
    println!(
        "{} on {} {} tasks, {} shots, {} rollouts each",
        report.mode.as_str(),
        report.policies.first().map_or(0, |p| p.tasks.len()),
        report.split,
        report.shots,
        report.rollouts
    );
    print!("{:<14}", "policy");
    for n in &names {
        print!(" {n:>22}");
    }
    println!();
    for p in &report.policies {
        print!("{:<14}", p.name);
        for s in &p.settings {
            print!(" {:>22}", bricklay_eval_report::report::pct_interval(s.mean_success, &s.interval_95));
        }
        println!();
    }
    for p in &report.policies {
        if let Some(w) = &p.wall {
            let cells: Vec<String> = w
                .settings
                .iter()
                .map(|s| {
                    format!(
                        "{} {}/{} walls complete, {}/{} bricks",
                        s.tolerance, s.walls_completed, s.walls, s.bricks_placed, s.bricks
                    )
                })
                .collect();
            println!("{:<14} {}", p.name, cells.join("; "));
        }
    }
    println!("report {} and {}", out.join("eval.json").display(), out.join("eval.md").display());
    Ok(())
}

/// A TOML file given on the command line, read whole up to the config size limit.
fn read_small_text(path: &std::path::Path, flag: &str) -> anyhow::Result<String> {
    bricklay_schema::bounded::read_regular_text(path, bricklay_trainer::MAX_CONFIG_BYTES)
        .with_context(|| format!("reading {flag} {}", path.display()))
}

fn default_cache_dir(run: &std::path::Path) -> PathBuf {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")));
    match base {
        Some(b) => b.join("bricklay").join("trainer"),
        None => run.join("cache"),
    }
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let opts = train_options(args)?;
    prepare_threads(!opts.config.first_order);
    run_training(&opts)
}

/// The training's options from its command line: with `--resume`, what is not
/// given is the checkpoint's (the library refuses a difference).
fn train_options(args: TrainArgs) -> anyhow::Result<TrainOptions> {
    let TrainArgs { dataset, out, config, epochs, seed, resume, cache_dir, cuda } = args;
    let run = RunDir::new(&out);
    let checkpoint = match run.latest().filter(|_| resume) {
        Some(epoch) => Some(run.open(epoch)?.meta),
        None => None,
    };
    let mut cfg = match (&config, &checkpoint) {
        (None, Some(meta)) => meta.config.clone(),
        _ => read_config(config.as_deref())?,
    };
    // A value out of range names the file it came from (as `tune` does).
    if let (Some(path), Err(e)) = (&config, cfg.validate()) {
        anyhow::bail!("--config {}: {e}", path.display());
    }
    let seed = seed.or(checkpoint.as_ref().map(|m| m.seed)).unwrap_or(0);
    if let Some(e) = epochs {
        cfg.epochs = e;
        if let Err(err) = cfg.validate() {
            anyhow::bail!("--epochs {e}: {err}");
        }
    }
    let cache_dir = Some(cache_dir.unwrap_or_else(|| default_cache_dir(&out)));
    Ok(TrainOptions { dataset, out, config: cfg, seed, resume, cache_dir, progress: true, cuda })
}

/// Trains (the process prepared by [`prepare_threads`]) and prints the last epoch.
fn run_training(opts: &TrainOptions) -> anyhow::Result<()> {
    let summary = bricklay_trainer::train(opts)?;
    if let Some(m) = summary.metrics.last() {
        println!(
            "epoch {}: meta loss {:.5}, support {:.5}, query {:.5}, validation query {:.5} (before adaptation \
             {:.5}), {:.3} s/meta-step",
            m.epoch,
            m.meta_loss,
            m.support_loss,
            m.query_loss,
            m.val_query_loss,
            m.val_query_loss_unadapted,
            m.seconds_per_step
        );
    }
    if let Some(c) = summary.last_checkpoint {
        println!("checkpoint {}", c.display());
    }
    println!("metrics {}", opts.out.join("metrics.csv").display());
    Ok(())
}

/// One training seed of `trainer seeds`: its runs and evaluations.
struct SeedPlan {
    train: TrainOptions,
    baseline: Option<TrainOptions>,
    evals: Vec<EvalOptions>,
}

/// `trainer seeds`: every training run's and evaluation's options are checked
/// (against the dataset's tasks too) before the first run trains; an
/// interrupt stops it between steps.
fn seeds(mut args: SeedsArgs) -> anyhow::Result<()> {
    // A mode asked for twice is evaluated once.
    let mut unique: Vec<ModeArg> = Vec::new();
    for m in std::mem::take(&mut args.modes) {
        if !unique.contains(&m) {
            unique.push(m);
        }
    }
    args.modes = unique;
    let plans = plan_seeds(&args)?;
    let mut runs = plans.iter().flat_map(|p| [Some(&p.train), p.baseline.as_ref()]).flatten();
    prepare_threads(runs.any(|t| !t.config.first_order));
    let stopped = || -> anyhow::Result<()> {
        match bricklay_trainer::stop::requested() {
            true => Err(anyhow::anyhow!(
                "interrupted between steps: the finished runs and evaluations are kept (run the same command again \
                 to continue)"
            )),
            false => Ok(()),
        }
    };
    for (s, plan) in plans.iter().enumerate() {
        eprintln!("== seed {s}: train");
        run_training(&plan.train)?;
        if let Some(b) = &plan.baseline {
            eprintln!("== seed {s}: baseline");
            run_training(b)?;
        }
        for e in &plan.evals {
            stopped()?;
            eprintln!("== seed {s}: eval {}", e.mode.as_str());
            eval(e.clone())?;
        }
    }
    stopped()?;
    for &mode in &args.modes {
        let name = loop_mode(mode).as_str();
        let reports: Vec<PathBuf> =
            (0..args.seeds).map(|s| args.out.join(format!("seed-{s}")).join(name).join("eval.json")).collect();
        let agg = args.out.join(format!("aggregate-{name}"));
        let a = bricklay_eval_report::aggregate::write_aggregate_within(&reports, &agg, Some(&args.out))?;
        print!("{}", bricklay_eval_report::aggregate::markdown(&a));
        println!("\nreport {} and {}", agg.join("aggregate.json").display(), agg.join("aggregate.md").display());
    }
    Ok(())
}

/// Every seed's runs and evaluations, each checked as `train` and `eval`
/// would check it, and the shots and rollouts against the dataset's tasks.
fn plan_seeds(args: &SeedsArgs) -> anyhow::Result<Vec<SeedPlan>> {
    let training = |run: PathBuf, config: Option<PathBuf>, seed: u64| {
        let resume = RunDir::new(&run).latest().is_some();
        let args = TrainArgs {
            dataset: args.dataset.clone(),
            out: run,
            config,
            epochs: args.epochs,
            seed: Some(seed),
            resume,
            cache_dir: args.cache_dir.clone(),
            cuda: false,
        };
        train_options(args)
    };
    let mut plans = Vec::new();
    for s in 0..args.seeds {
        let dir = args.out.join(format!("seed-{s}"));
        let train = training(dir.join("train"), args.config.clone(), s)?;
        let baseline = match &args.baseline_config {
            Some(c) => {
                let b = training(dir.join("baseline"), Some(c.clone()), s)
                    .with_context(|| format!("--baseline-config {}", c.display()))?;
                if b.config.mode != bricklay_trainer::Mode::MultitaskBc {
                    anyhow::bail!(
                        "--baseline-config {}: mode = \"{}\" (allowed: \"multitask-bc\"; `trainer config --from {} \
                         --mode multitask-bc` writes one)",
                        c.display(),
                        b.config.mode.as_str(),
                        c.display()
                    );
                }
                if train.config.mode == bricklay_trainer::Mode::Contextual {
                    anyhow::bail!(
                        "--baseline-config {}: the --config run is contextual, evaluated alone (allowed: a maml or \
                         multitask-bc --config with a baseline)",
                        c.display()
                    );
                }
                if b.config.protocol() != train.config.protocol() {
                    anyhow::bail!(
                        "--baseline-config {}: trained under {}, the run under {} (a comparison needs one protocol)",
                        c.display(),
                        b.config.protocol(),
                        train.config.protocol()
                    );
                }
                Some(b)
            }
            None => None,
        };
        let mut evals = Vec::new();
        for &mode in &args.modes {
            let eval_args = EvalArgs {
                run: dir.join("train"),
                dataset: args.dataset.clone(),
                split: Split::Test,
                mode,
                shots: args.shots,
                // A wall builds every brick: --rollouts is the other modes'.
                rollouts: args.rollouts.filter(|_| mode != ModeArg::Wall),
                seed: args.eval_seed,
                baseline: baseline.as_ref().map(|b| b.out.clone()),
                epoch: None,
                out: Some(dir.join(loop_mode(mode).as_str())),
                cache_dir: args.cache_dir.clone(),
                holdout_class: None,
                policy_inputs: None,
                stop_on_failure: false,
                expert_only: false,
                record_states: None,
                step_budget: 1.0,
                log_steps: None,
                adapt_steps: None,
                adapt_lr: None,
                adaptation_loss: false,
            };
            evals.push(eval_options(eval_args).map_err(anyhow::Error::msg)?);
        }
        plans.push(SeedPlan { train, baseline, evals });
    }
    if let Some(first) = plans.first() {
        check_trial_counts(&args.dataset, first)?;
    }
    Ok(plans)
}

/// Every test task of the run's protocol has more trials than the shots, and
/// (open and closed loop) at least the shots and the rollouts; for a wall, a
/// trial of every brick.
fn check_trial_counts(dataset: &std::path::Path, plan: &SeedPlan) -> anyhow::Result<()> {
    let ds = Dataset::open(dataset)?;
    let holdout = plan.train.config.holdout_class;
    for task in &ds.tasks {
        let tested = match holdout {
            Some(class) => task.design_class == class,
            None => task.split == Split::Test,
        };
        if !tested {
            continue;
        }
        let trials = ds.episodes_of_task(task.task_index).count();
        let bricks: std::collections::BTreeSet<u32> =
            ds.episodes_of_task(task.task_index).map(|e| e.brick_index).collect();
        let all = bricklay_sim::wall::BRICKS;
        for e in &plan.evals {
            if e.mode == LoopMode::Wall && bricks.len() < all {
                anyhow::bail!(
                    "--modes wall: test task {} has trials of {} of its wall's {all} bricks (allowed: a dataset \
                     with a trial of every brick, trials_per_task = {all})",
                    task.task_index,
                    bricks.len()
                );
            }
            let rollouts = if e.mode == LoopMode::Wall { 1 } else { e.rollouts };
            if e.shots + rollouts > trials {
                anyhow::bail!(
                    "--shots {} --rollouts {}: test task {} has {trials} trials (allowed: shots + rollouts ≤ \
                     {trials}; a wall needs one trial more than the shots)",
                    e.shots,
                    e.rollouts,
                    task.task_index
                );
            }
        }
    }
    Ok(())
}

fn parse_mode(s: &str) -> Result<bricklay_trainer::Mode, String> {
    use bricklay_trainer::Mode;
    [Mode::Maml, Mode::MultitaskBc, Mode::Contextual]
        .into_iter()
        .find(|m| m.as_str() == s)
        .ok_or_else(|| format!("`{s}` is not a training mode (allowed: maml, multitask-bc, contextual)"))
}

fn config(from: Option<PathBuf>, mode: Option<bricklay_trainer::Mode>) -> anyhow::Result<()> {
    let mut cfg = read_config_flag(from.as_deref(), "--from")?;
    if let Some(m) = mode {
        cfg.mode = m;
        // The context width goes with the mode: a contextual policy needs one, the others none.
        match m {
            bricklay_trainer::Mode::Contextual if cfg.policy.context == 0 => cfg.policy.context = 32,
            bricklay_trainer::Mode::Contextual => {}
            _ => cfg.policy.context = 0,
        }
        if m == bricklay_trainer::Mode::Contextual {
            cfg.policy.bias_transformation = 0;
        }
    }
    if let (Some(path), Err(e)) = (&from, cfg.validate()) {
        anyhow::bail!("--from {}: {e}", path.display());
    }
    // Not print!: a full or closed stdout is an error to report, not a panic.
    let mut out = std::io::stdout().lock();
    std::io::Write::write_all(&mut out, cfg.to_toml().as_bytes())
        .and_then(|()| std::io::Write::flush(&mut out))
        .context("writing the config to standard output")?;
    Ok(())
}

fn report(work: PathBuf) -> anyhow::Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (md, html) = bricklay_eval_report::pipeline::write(&work, cores)?;
    println!("wrote {} and {}", md.display(), html.display());
    Ok(())
}

fn read_config(path: Option<&std::path::Path>) -> anyhow::Result<TrainConfig> {
    read_config_flag(path, "--config")
}

/// The config in `path` (given as `flag`), or the default one.
fn read_config_flag(path: Option<&std::path::Path>, flag: &str) -> anyhow::Result<TrainConfig> {
    match path {
        Some(path) => {
            let text = read_small_text(path, flag)?;
            TrainConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("{flag} {}: {e}", path.display()))
        }
        None => Ok(TrainConfig::default()),
    }
}

fn tune(args: TuneArgs) -> anyhow::Result<()> {
    let TuneArgs { dataset, out, trials, epochs, seed, config, space, resume, cache_dir, cuda } = args;
    let mut base = read_config(config.as_deref())?;
    if let Some(e) = epochs {
        base.epochs = e;
    }
    if let (Some(path), Err(e)) = (&config, base.validate()) {
        anyhow::bail!("--config {}: {e}", path.display());
    }
    let space = match &space {
        Some(path) => {
            let text = read_small_text(path, "--space")?;
            let space =
                SearchSpace::from_toml(&text).map_err(|e| anyhow::anyhow!("--space {}: {e}", path.display()))?;
            space.validate().map_err(|e| anyhow::anyhow!("--space {}: {e}", path.display()))?;
            space
        }
        None => SearchSpace::default(),
    };
    prepare_threads(space.first_order.contains(&false));
    let cache_dir = Some(cache_dir.unwrap_or_else(|| default_cache_dir(&out)));
    let opts =
        TuneOptions { dataset, out: out.clone(), base, space, trials, seed, resume, cache_dir, progress: true, cuda };
    let summary = bricklay_trainer::tune(&opts)?;
    print!("{}", bricklay_trainer::results_table(&summary.ranked));
    if summary.reused > 0 {
        println!("{} of {} trials reused from the previous run", summary.reused, summary.ranked.len());
    }
    println!("results {}", out.join("results.csv").display());
    println!("best config {}", out.join("best.toml").display());
    Ok(())
}

fn inspect(dir: PathBuf) -> anyhow::Result<()> {
    let ds = Dataset::open(&dir)?;
    println!(
        "{}: {} v{} (schema {}), {} tasks, {} episodes, {} frames at {} fps",
        dir.display(),
        ds.meta.generator.name,
        ds.meta.dataset_version,
        ds.meta.schema_version,
        ds.info.total_tasks,
        ds.info.total_episodes,
        ds.info.total_frames,
        ds.info.fps
    );
    println!("content hash {}", ds.content_hash()?);
    println!("{:<14} {:>6} {:>6} {:>6}", "class", "train", "val", "test");
    for class in DesignClass::ALL {
        let n = |s| ds.tasks_in(s).filter(|t| t.design_class == class).count();
        println!("{:<14} {:>6} {:>6} {:>6}", class.as_str(), n(Split::Train), n(Split::Val), n(Split::Test));
    }
    for split in Split::ALL {
        let episodes: usize = ds.tasks_in(split).map(|t| ds.episodes_of_task(t.task_index).count()).sum();
        println!("{split}: {} tasks, {episodes} episodes", ds.tasks_in(split).count());
    }
    Ok(())
}

/// On SIGINT or SIGTERM, ask the training to stop after its current meta-step
/// (it keeps its last checkpoint and removes its temporary files); a second
/// signal ends the process at once.
/// What `train` and `tune` set up once their configs are read and before
/// anything starts a thread (reading configs and checkpoint metadata does not):
/// second-order gradients for the process when the work may need them (candle
/// reads its switch from the environment), then the signal handler, whose
/// thread comes after the environment is final.
fn prepare_threads(second_order: bool) {
    if second_order {
        // SAFETY: the process has one thread here (see above).
        unsafe { bricklay_trainer::maml::enable_second_order_grads_for_process() };
    }
    stop_on_signals();
}

fn stop_on_signals() {
    let installed = ctrlc::set_handler(|| {
        if bricklay_trainer::stop::requested() {
            eprintln!("\nstopping now");
            std::process::exit(130);
        }
        eprintln!("\nstopping after the current meta-step or evaluation (interrupt again to stop at once) ...");
        bricklay_trainer::stop::request();
    });
    if let Err(e) = installed {
        eprintln!("warning: cannot handle SIGINT and SIGTERM ({e}): an interrupt ends the run at once");
    }
}

fn html(report: PathBuf, out: Option<PathBuf>, title: Option<String>) -> anyhow::Result<()> {
    let out = out.unwrap_or_else(|| report.with_extension("html"));
    bricklay_eval_report::html::write_page(&report, &out, title.as_deref())?;
    println!("wrote {}", out.display());
    Ok(())
}

/// `RAYON_NUM_THREADS` (the trainer's thread count) within 8 per core, at
/// least 16: a huge count only queues threads behind each other (and a pool of
/// 100,000 never finishes starting).
fn check_thread_count() -> Result<(), String> {
    let Some(v) = std::env::var_os("RAYON_NUM_THREADS") else { return Ok(()) };
    let v = v.to_string_lossy();
    let most = bricklay_schema::cli::max_threads();
    match v.trim().parse::<usize>() {
        Ok(n) if n <= most => Ok(()),
        _ => Err(format!(
            "RAYON_NUM_THREADS = {v}: out of range (allowed: 0 for one per core, or 1 to {most}: 8 per core of this \
             machine, at least 16)"
        )),
    }
}

/// The evaluation's options from its command line, or the usage error that
/// refuses them.
fn eval_options(args: EvalArgs) -> Result<EvalOptions, String> {
    let EvalArgs {
        run,
        dataset,
        split,
        mode,
        shots,
        rollouts,
        seed,
        baseline,
        epoch,
        out,
        cache_dir,
        holdout_class,
        policy_inputs,
        stop_on_failure,
        expert_only,
        record_states,
        step_budget,
        log_steps,
        adapt_steps,
        adapt_lr,
        adaptation_loss,
    } = args;
    let cache_dir = Some(cache_dir.unwrap_or_else(|| default_cache_dir(&run)));
    let mode = loop_mode(mode);
    if let (LoopMode::Wall, Some(n)) = (mode, rollouts) {
        return Err(format!(
            "--rollouts {n}: --mode wall builds every brick of each wall (allowed: --rollouts with open-loop or \
             closed-loop)"
        ));
    }
    if stop_on_failure && mode != LoopMode::Wall {
        return Err("--stop-on-failure applies to --mode wall only (allowed: with --mode wall)".into());
    }
    if shots == 0 {
        return Err("--shots 0: a task adapts on at least one trial (allowed: 1 or more)".into());
    }
    if rollouts == Some(0) {
        return Err("--rollouts 0: a task rolls out at least one trial (allowed: 1 or more)".into());
    }
    let rollouts = rollouts.unwrap_or(5);
    let step_budget = StepBudget::new(step_budget).map_err(|e| format!("--step-budget: {e}"))?;
    Ok(EvalOptions {
        run,
        dataset,
        split,
        mode,
        shots,
        rollouts,
        seed,
        baseline,
        epoch,
        out,
        cache_dir,
        progress: true,
        expect_holdout: holdout_class.map(|h| h.0),
        expect_inputs: policy_inputs,
        stop_on_failure,
        expert_only,
        record_states,
        step_budget,
        log_steps,
        adapt_steps,
        adapt_lr,
        adaptation_loss,
    })
}

fn main() -> ExitCode {
    bricklay_schema::cli::quiet_broken_pipes();
    if let Err(e) = check_thread_count() {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let command = Cli::parse().command;
    // The process-wide environment, set while this is the only thread.
    if let Command::Bench(args) = &command {
        bricklay_trainer::bench::set_process_env(args);
    }
    bricklay_trainer::runtime::prepare();
    let result = match command {
        Command::Inspect { dataset } => inspect(dataset),
        Command::Train(args) => train(args),
        Command::Aggregate { reports, out } => aggregate(reports, out),
        Command::Compare { base, other, policy } => {
            bricklay_eval_report::compare::compare_files(&base, &other, &policy)
                .map(|c| print!("{}", bricklay_eval_report::compare::markdown(&c)))
        }
        Command::Plot { eval, run, out } => plot(eval, run, out),
        Command::Failures { eval, dataset, policy, setting, json } => failures(eval, dataset, policy, setting, json),
        Command::Html { report, out, title } => html(report, out, title),
        Command::Eval(args) => match eval_options(args) {
            Ok(opts) => eval(opts),
            Err(usage) => {
                eprintln!("error: {usage}");
                return ExitCode::from(2);
            }
        },
        Command::Tune(args) => tune(args),
        Command::Seeds(args) => seeds(args),
        Command::Bench(args) => bricklay_trainer::bench::main(args),
        Command::Config { from, mode } => config(from, mode),
        Command::Report { work } => report(work),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if bricklay_schema::cli::caused_by_broken_pipe(e.chain()) => {
            ExitCode::from(bricklay_schema::cli::BROKEN_PIPE_EXIT as u8)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            // 128 + SIGINT, as a shell reports an interrupted command.
            let interrupted = e.downcast_ref::<bricklay_trainer::stop::Interrupted>().is_some()
                || bricklay_trainer::stop::requested();
            ExitCode::from(if interrupted { 130 } else { 2 })
        }
    }
}
