//! `ema-data`: emaprog's data layer — the file-format contract between the simulator and
//! everything that reads its output. Designs of experiments ([`doe`]), the training databases
//! (Parquet, [`dataset`]), measured-signal files ([`signal`]), degradation scenarios with known
//! truth ([`scenario`]), one actuator's history of flights ([`history`]), and what every artefact
//! records about where it came from ([`provenance`]). Arrow and Parquet live here alone.

pub mod dataset;
pub mod doe;
pub mod history;
mod parquet_guard;
pub mod provenance;
pub mod scenario;
pub mod signal;
