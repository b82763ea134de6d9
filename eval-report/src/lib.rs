//! What an evaluation reports, apart from how it is computed: the types of
//! `eval.json` and their markdown (`eval.md`), the 95 % intervals they carry,
//! the aggregate of several seeds' reports, the figures drawn from them and the
//! self-contained HTML page of a pipeline run.
//!
//! The trainer fills these types (its `eval` runs the policies, its `wall` mode
//! builds walls, its bootstrap computes the task-level intervals); everything
//! here reads, combines and draws results and never needs candle, a dataset or
//! a checkpoint — so a report can be read, aggregated or re-plotted by anyone
//! holding the JSON files.
//!
//! * [`report`] — [`report::EvalReport`] and its parts, the training
//!   algorithm a policy came from ([`report::Mode`]), the rollouts'
//!   results, wall summaries, and [`report::markdown`].
//! * [`interval`] — the [`interval::Interval`] type and Student's t interval
//!   over seeds.
//! * [`aggregate`] — several seeds' `eval.json` into one table with intervals.
//! * [`compare`] — one policy in two evaluations of the same tasks, paired.
//! * [`failures`] — one policy's endings per design class and course (the
//!   caller maps episodes to courses).
//! * [`plot`] — loss curves, per-task success and error figures (PNG + SVG).
//! * [`markdown`] — text from data escaped for markdown, in one place.
//! * [`html`] — a markdown report as one page with its figures inlined; raw
//!   HTML shown as text, a policy that forbids scripts and remote loads.
//! * [`pipeline`] — the main job's report (`report.md` and `report.html`) from
//!   a pipeline work folder.
#![deny(missing_docs)]

pub mod aggregate;
pub mod compare;
pub mod failures;
pub mod html;
pub mod interval;
pub mod markdown;
pub mod pipeline;
pub mod plot;
pub mod report;
