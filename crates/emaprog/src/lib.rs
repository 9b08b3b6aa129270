//! `emaprog`: the application around the monitoring model — design of experiments, training
//! databases, evaluation, reports and plots. The `emaprog` binary is a thin CLI over this library.

pub mod dataset;
pub mod doe;
pub mod plot;
pub mod provenance;
