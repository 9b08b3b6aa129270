//! What every artefact records about where it came from.

/// This program's version, recorded in every dataset, model and report. Every crate of the
/// workspace shares one version, so the name is the project's, not this crate's.
pub const CODE_VERSION: &str = concat!("emaprog ", env!("CARGO_PKG_VERSION"));

/// The machine's CPU model (from /proc/cpuinfo), for benchmark reports.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}
