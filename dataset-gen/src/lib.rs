//! # bricklay-dataset-gen
//!
//! Writes and checks bricklay datasets. Today it holds the synthetic sample writer
//! (a small, valid dataset with made-up motion, used until the simulator-backed
//! generator lands) and the command-line front end of validation.

pub mod synthetic;
