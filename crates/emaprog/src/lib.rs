//! `emaprog`: the application around the monitoring model — training studies, evaluation,
//! identification, reports and plots — over the data layer of `ema-data` (designs, databases,
//! signal files), re-exported here. The `emaprog` binary is a thin CLI over this library.

// The data layer lives in its own crate; its modules keep their `emaprog::` paths.
pub use ema_data::{dataset, doe, history, provenance, scenario, signal};

pub mod calibration;
pub mod document;
pub mod errors;
pub mod evaluate;
pub mod export;
pub mod fault_box;
pub mod folder_lock;
pub mod health;
pub mod identifiability;
pub mod identify;
pub mod model_based;
pub mod network;
pub mod plot;
pub mod prognosis;
pub mod report;
pub mod reproduce;
pub mod simulation;
pub mod stats;
pub mod training;
pub mod warnings;
