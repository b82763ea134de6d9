//! # bricklay-dataset-gen
//!
//! Generates bricklay datasets: samples wall designs per class (Latin hypercubes),
//! plans and records the expert trials in the simulator, renders RGB-D frames and
//! writes them through `bricklay-schema`'s writer — in parallel over tasks, yet
//! byte-identical for any thread count, resumable after a kill, and shardable
//! across machines ([`generate`], [`merge`]). The synthetic sample writer is
//! `bricklay_schema::synthetic`.
#![deny(missing_docs)]

pub mod bench;
pub mod config;
pub mod generate;
pub mod lock;
pub mod merge;
pub mod preview;
pub mod query;
pub mod record;
pub mod relabel;
pub mod scheduler;
pub mod summary;
