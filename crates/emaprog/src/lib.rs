//! `emaprog`: the application around the monitoring model — design of experiments, training
//! databases, evaluation, reports and plots. The `emaprog` binary is a thin CLI over this library.

pub mod dataset;
pub mod document;
pub mod doe;
pub mod errors;
pub mod evaluate;
pub mod fault_box;
pub mod health;
pub mod identifiability;
pub mod identify;
pub mod model_based;
pub mod network;
mod parquet_guard;
pub mod plot;
pub mod provenance;
pub mod report;
pub mod reproduce;
pub mod signal;
pub mod simulate;
pub mod stats;
pub mod training;
pub mod warnings;
