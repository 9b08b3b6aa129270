//! `ema-data`: emaprog's data layer — the file-format contract between the simulator and
//! everything that reads its output. Designs of experiments ([`doe`]), the training databases
//! (Parquet, [`dataset`]), measured-signal files ([`signal`]) and what every artefact records
//! about where it came from ([`provenance`]). Arrow and Parquet live here and nowhere else.

pub mod dataset;
pub mod doe;
mod parquet_guard;
pub mod provenance;
pub mod signal;
