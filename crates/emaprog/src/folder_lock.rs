//! One writer per output folder. A training or a study writes checkpoints, logs and models into
//! its folder over hours; a second run started on the same folder would interleave its writes
//! with the first one's (each file stays whole, being replaced atomically, but which run's
//! checkpoint survives would be chance). So each run holds an exclusive lock on a file in its
//! folder for as long as it writes there, and a second run is refused with a message saying why.
//! The lock is the operating system's (`flock`): it goes with the process, so a run that was
//! killed leaves nothing to clean up.

use std::fs::{File, OpenOptions, TryLockError};
use std::path::Path;

/// The lock file's name inside a locked folder.
pub const LOCK_FILE: &str = ".emaprog.lock";

/// Why a folder could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another run holds the folder.
    #[error(
        "{folder} is in use by another emaprog run (it holds {lock}): wait for that run to end or choose another folder"
    )]
    Busy {
        /// The folder.
        folder: String,
        /// Its lock file.
        lock: String,
    },
    /// The lock file could not be opened or locked.
    #[error("cannot lock {lock}: {source}")]
    Io {
        /// Its lock file.
        lock: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// The exclusive hold of a folder, released when dropped.
#[derive(Debug)]
pub struct FolderLock {
    _file: Option<File>,
}

impl FolderLock {
    /// Makes `folder` if it does not exist and locks it, or says which run holds it. On a file
    /// system without locks the folder is used unlocked.
    pub fn acquire(folder: &Path) -> Result<Self, LockError> {
        let path = folder.join(LOCK_FILE);
        let io = |source| LockError::Io {
            lock: path.display().to_string(),
            source,
        };
        std::fs::create_dir_all(folder).map_err(io)?;
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => Ok(Self { _file: Some(file) }),
            Err(TryLockError::WouldBlock) => Err(LockError::Busy {
                folder: folder.display().to_string(),
                lock: path.display().to_string(),
            }),
            Err(TryLockError::Error(e)) if e.kind() == std::io::ErrorKind::Unsupported => {
                Ok(Self { _file: None })
            }
            Err(TryLockError::Error(e)) => Err(io(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_folder_is_refused_until_its_holder_lets_go() {
        let root = tempfile::tempdir().unwrap();
        let run = root.path().join("run");
        // The folder is made by the first run.
        let first = FolderLock::acquire(&run).unwrap();
        assert!(run.join(LOCK_FILE).is_file());
        let err = FolderLock::acquire(&run).unwrap_err();
        assert!(matches!(err, LockError::Busy { .. }), "{err}");
        assert!(
            err.to_string().contains("in use by another emaprog run"),
            "{err}"
        );
        drop(first);
        let _again = FolderLock::acquire(&run).unwrap();
        // Another folder is another lock.
        let _other = FolderLock::acquire(root.path()).unwrap();
    }
}
