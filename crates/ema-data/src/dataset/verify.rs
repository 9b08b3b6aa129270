//! Manifests, verification and merging of shard files.

use super::table::{Digested, TableWriter, for_each_batch, hex};
use super::{DatasetError, FORMAT, Metadata, Shard, keys};
use ema_sim::N_FAULTS;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// `PATH.manifest.json`, the manifest beside a database file.
pub fn manifest_path(path: &Path) -> PathBuf {
    super::generate::sibling(path, ".manifest.json")
}

/// The manifest written beside every database file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// The database's file name (no directory).
    pub file: String,
    /// Rows in the file.
    pub rows: u64,
    /// Size in bytes.
    pub bytes: u64,
    /// SHA-256 of the file, lower-case hex.
    pub sha256: String,
    /// The file's `emaprog.*` metadata.
    pub metadata: BTreeMap<String, String>,
}

impl Manifest {
    pub(crate) fn new(path: &Path, meta: &Metadata, digest: &Digested) -> Self {
        Self {
            format: FORMAT.to_string(),
            file: path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            rows: meta.rows(),
            bytes: digest.bytes,
            sha256: digest.sha256.clone(),
            metadata: meta.to_map(),
        }
    }

    /// Pretty JSON with a trailing newline.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("a manifest always serialises");
        s.push('\n');
        s
    }

    /// Reads the manifest of the database at `path`.
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        let mpath = manifest_path(path);
        let err = |message: String| DatasetError::Manifest {
            path: path.display().to_string(),
            message,
        };
        let text = std::fs::read_to_string(&mpath)
            .map_err(|e| err(format!("cannot read {}: {e}", mpath.display())))?;
        serde_json::from_str(&text)
            .map_err(|e| err(format!("{} is not a valid manifest: {e}", mpath.display())))
    }
}

/// What a successful verification checked.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyReport {
    /// The file.
    pub path: String,
    /// Rows checked.
    pub rows: u64,
    /// Size in bytes.
    pub bytes: u64,
    /// SHA-256, matching the manifest.
    pub sha256: String,
}

pub(super) fn sha256_file(path: &Path) -> Result<(u64, String), DatasetError> {
    let mut file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = file.read(&mut buf).map_err(|e| DatasetError::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        bytes += n as u64;
    }
    Ok((bytes, hex(&hasher.finalize())))
}

/// Checks a database file completely: size and SHA-256 against its manifest, the schema, the
/// metadata (and that the manifest records the same), contiguous indices, every part and k
/// exactly the design's (hence inside the design's box), and every current finite.
pub fn verify(path: &Path) -> Result<VerifyReport, DatasetError> {
    let p = path.display().to_string();
    let manifest = Manifest::read(path)?;
    let actual_len = std::fs::metadata(path)
        .map_err(|e| DatasetError::io(path, e))?
        .len();
    if actual_len != manifest.bytes {
        return Err(DatasetError::Size {
            path: p,
            expected: manifest.bytes,
            actual: actual_len,
        });
    }
    let (bytes, sha256) = sha256_file(path)?;
    if sha256 != manifest.sha256 {
        return Err(DatasetError::Checksum {
            path: p,
            expected: manifest.sha256,
            actual: sha256,
        });
    }
    let mut sampler = None;
    let meta = for_each_batch(path, |meta, batch| {
        let sampler = sampler.get_or_insert_with(|| meta.design.sampler(meta.seed));
        let n = meta.signal_width();
        let mut expected = [0.0; N_FAULTS];
        for r in 0..batch.index.len() {
            let index = batch.start + r as u64;
            let row_err = |message: String| DatasetError::Row {
                path: p.clone(),
                index,
                message,
            };
            if batch.index[r] != index {
                return Err(row_err(format!(
                    "`index` column holds {}, expected {index}",
                    batch.index[r]
                )));
            }
            let part = sampler.point_into(index, &mut expected)?;
            if batch.parts[r] != Some(part) {
                return Err(row_err(format!("`part` is not {part}, the design's")));
            }
            for (f, &e) in expected.iter().enumerate() {
                let v = batch.k[r * N_FAULTS + f];
                if v.to_bits() != e.to_bits() {
                    return Err(row_err(format!(
                        "k{} = {v} but the design's point has {e}",
                        f + 1
                    )));
                }
            }
            if let Some(c) = batch.signals[r * n..(r + 1) * n]
                .iter()
                .position(|v| !v.is_finite())
            {
                return Err(row_err(format!("signal value {} is not finite", c + 1)));
            }
        }
        Ok(())
    })?;
    let merr = |message: String| DatasetError::Manifest {
        path: p.clone(),
        message,
    };
    if manifest.metadata != meta.to_map() {
        let key = meta
            .to_map()
            .iter()
            .find(|(k, v)| manifest.metadata.get(*k) != Some(v))
            .map(|(k, _)| k.clone())
            .unwrap_or_else(|| "(extra keys)".into());
        return Err(merr(format!(
            "its metadata differs from the file's at `{key}`"
        )));
    }
    if manifest.rows != meta.rows() {
        return Err(merr(format!(
            "records {} rows, the file has {}",
            manifest.rows,
            meta.rows()
        )));
    }
    if meta.params.hash() != meta.params_hash {
        return Err(DatasetError::Metadata {
            path: p,
            key: keys::PARAMS_HASH.into(),
            message: format!(
                "{} is not the hash of the recorded parameters ({})",
                meta.params_hash,
                meta.params.hash()
            ),
        });
    }
    Ok(VerifyReport {
        path: path.display().to_string(),
        rows: meta.rows(),
        bytes,
        sha256,
    })
}

/// What a merge wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MergeReport {
    /// The merged file.
    pub path: String,
    /// Rows.
    pub rows: u64,
    /// Size in bytes.
    pub bytes: u64,
    /// SHA-256.
    pub sha256: String,
    /// Shard files joined.
    pub shards: usize,
}

/// Joins shard files (any order) into the file a single, unsharded run would have written,
/// byte for byte. Every shard is verified first; they must share every setting and together
/// cover the whole design exactly once.
pub fn merge(out: &Path, shards: &[PathBuf], force: bool) -> Result<MergeReport, DatasetError> {
    let merr = |message: String| DatasetError::Merge { message };
    if shards.is_empty() {
        return Err(merr("no shard files given".into()));
    }
    if out.exists() && !force {
        return Err(DatasetError::Exists {
            path: out.display().to_string(),
            message: "merge never overwrites without --force".into(),
        });
    }
    let mut metas = Vec::with_capacity(shards.len());
    for path in shards {
        verify(path)?;
        let info = super::read_info(path)?;
        let meta = Metadata::from_map(&info.metadata, &path.display().to_string())?;
        metas.push((path.clone(), meta));
    }
    metas.sort_by_key(|(_, m)| m.index_start);
    let identity = |m: &Metadata| {
        let mut map = m.to_map();
        for key in [keys::SHARD, keys::INDEX_START, keys::INDEX_END] {
            map.remove(key);
        }
        map
    };
    let (first_path, first) = &metas[0];
    let reference = identity(first);
    let mut next = 0u64;
    for (path, meta) in &metas {
        let id = identity(meta);
        if id != reference {
            let key = reference
                .iter()
                .find(|(k, v)| id.get(*k) != Some(v))
                .map(|(k, _)| k.clone())
                .unwrap_or_default();
            return Err(merr(format!(
                "{} and {} differ in `{key}`: they are not shards of one database",
                path.display(),
                first_path.display()
            )));
        }
        if meta.index_start != next {
            return Err(merr(if meta.index_start > next {
                format!(
                    "rows {next}..{} are missing (no shard holds them)",
                    meta.index_start
                )
            } else {
                format!("{} overlaps the rows before index {next}", path.display())
            }));
        }
        next = meta.index_end;
    }
    let len = first.design.len();
    if next != len {
        return Err(merr(format!(
            "rows {next}..{len} are missing (no shard holds them)"
        )));
    }
    let mut full = first.clone();
    full.shard = Shard::FULL;
    full.index_start = 0;
    full.index_end = len;
    let mut writer = TableWriter::create(out, &full)?;
    for (path, _) in &metas {
        for_each_batch(path, |_, batch| writer.push(batch.start, &batch.signals))?;
    }
    let digest = writer.finish()?;
    Ok(MergeReport {
        path: out.display().to_string(),
        rows: len,
        bytes: digest.bytes,
        sha256: digest.sha256,
        shards: shards.len(),
    })
}
