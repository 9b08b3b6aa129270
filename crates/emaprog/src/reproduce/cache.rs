//! What makes a second run reuse the first one's work: every database and model is named by a
//! hash of everything it depends on, so a name that exists holds exactly what this run would make.

use crate::dataset::DatasetSpec;
use crate::network::{Network, NoiseAugmentation};
use crate::provenance::CODE_VERSION;
use crate::report::{ReportError, write_atomic};
use ema_nn::{HistorySummary, TrainConfig};
use ema_sim::{Channel, MODEL_VERSION};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The first 6 bytes of the SHA-256 of `parts` in hex; each part is NUL-terminated so that
/// `["ab", "c"]` and `["a", "bc"]` differ.
fn short_hash(parts: &[&str]) -> String {
    let mut hasher = Sha256::new();
    for part in parts {
        hasher.update(part.as_bytes());
        hasher.update([0u8]);
    }
    hasher.finalize()[..6]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The file of the database `spec` describes, under `out/data`: named by the design and the
/// sampling for the reader, and by a hash of the model version, parameters, command, sampling,
/// design, seed and (unless `i` alone) channels for the reuse.
pub(super) fn database_path(out: &Path, spec: &DatasetSpec) -> PathBuf {
    let (design, sampling) = (&spec.design, spec.sampling);
    let (params, command) = (spec.params.hash(), spec.command.label());
    let (design_json, seed) = (design.to_json(), spec.seed.to_string());
    let channels = Channel::join(&spec.channels);
    let mut parts = vec![
        MODEL_VERSION,
        &params,
        &command,
        sampling.as_str(),
        &design_json,
        &seed,
    ];
    // Databases of the current alone keep the names of the builds before channels.
    if spec.channels != [Channel::I] {
        parts.push(&channels);
    }
    let identity = short_hash(&parts);
    out.join("data")
        .join(format!("{}-{sampling}-{identity}.parquet", design.name()))
}

/// The seconds a database took to generate. A generated one's are `elapsed` (over every start
/// of an interrupted generation; `None` if an earlier start's are unknown), recorded in
/// `timing_path` beside it; a reused one's are read back from there, since the report shows
/// the cost of the study, not of this run. `None`: a time that was lost.
pub(super) fn generation_seconds(
    timing_path: &Path,
    reused: bool,
    elapsed: Option<f64>,
) -> Result<Option<f64>, ReportError> {
    if reused {
        let recorded = std::fs::read_to_string(timing_path)
            .ok()
            .and_then(|t| t.trim().parse::<f64>().ok());
        if let Some(seconds) = recorded {
            return Ok(seconds.is_finite().then_some(seconds));
        }
    }
    // A reused database without a time is one whose run was killed after the database was
    // complete but before its time was recorded: the time is lost. The file says so (NaN)
    // rather than staying missing, so the study's files are those of an uninterrupted run.
    let seconds = elapsed.filter(|_| !reused).unwrap_or(f64::NAN);
    write_atomic(timing_path, format!("{seconds}\n").as_bytes())?;
    Ok(seconds.is_finite().then_some(seconds))
}

/// How the noisy copies of a noise-trained network are split: with their clean signals
/// ([`ema_nn::augment`]).
const NOISY_COPIES_SPLIT: &str = "validation copies of their own";

/// The folder of the network `label`, under `out/models`: named by a hash of its database, its
/// training configuration, its noisy copies and the code version.
pub(super) fn model_dir(
    out: &Path,
    label: &str,
    database_sha256: &str,
    config: &TrainConfig,
    noise: Option<&NoiseAugmentation>,
) -> PathBuf {
    let config_json =
        serde_json::to_string(config).expect("a training configuration always serialises");
    let mut parts = vec![database_sha256, &config_json, CODE_VERSION];
    // Only a noise-trained network hashes its noise, so the others keep their folders. It also
    // hashes how its validation copies were made: builds before that split trained on copies of
    // their validation signals, and a results folder of theirs must retrain, not reuse, them.
    let noise_json = noise.map(|n| serde_json::to_string(n).expect("noise always serialises"));
    if let Some(json) = noise_json.as_deref() {
        parts.extend([json, NOISY_COPIES_SPLIT]);
    }
    let identity = short_hash(&parts);
    out.join("models").join(format!("N{label}-{identity}"))
}

/// The model in `dir` and how its training went, if it finished training with exactly `config`
/// on the database `database_sha256` and the noisy copies `noise`.
pub(super) fn finished_model(
    dir: &Path,
    config: &TrainConfig,
    database_sha256: &str,
    noise: Option<&NoiseAugmentation>,
) -> Option<(Network, HistorySummary)> {
    let net = Network::load(dir).ok()?;
    let info = net.model.training.as_ref()?;
    let same = info.config == *config
        && net.identity.dataset_sha256 == database_sha256
        && net.identity.noise_augmentation.as_ref() == noise;
    let summary = info.summary.clone();
    same.then_some((net, summary))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parts_of_a_hash_cannot_run_into_each_other() {
        assert_eq!(short_hash(&["ab", "c"]).len(), 12);
        assert_ne!(short_hash(&["ab", "c"]), short_hash(&["a", "bc"]));
    }

    #[test]
    fn a_database_time_is_kept_across_reuse_and_lost_only_when_never_written() {
        let dir = tempfile::tempdir().unwrap();
        let timing = dir.path().join("db.timing.json");
        // Generated: its time is written down, and a reuse reads it back.
        let generated = generation_seconds(&timing, false, Some(12.5)).unwrap();
        assert_eq!(generated, Some(12.5));
        assert_eq!(
            generation_seconds(&timing, true, Some(0.1)).unwrap(),
            Some(12.5)
        );
        // Reused with no time on file (its run was killed in between): lost, and says so.
        let lost = dir.path().join("lost.timing.json");
        assert_eq!(generation_seconds(&lost, true, Some(0.1)).unwrap(), None);
        assert_eq!(std::fs::read_to_string(&lost).unwrap(), "NaN\n");
        assert_eq!(generation_seconds(&lost, true, Some(0.1)).unwrap(), None);
        // Generated, but an earlier start's time is unknown: unknown too, and stays so.
        let unknown = dir.path().join("unknown.timing.json");
        assert_eq!(generation_seconds(&unknown, false, None).unwrap(), None);
        assert_eq!(generation_seconds(&unknown, true, Some(0.1)).unwrap(), None);
    }
}
