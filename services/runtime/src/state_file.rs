//! Crash-safe state files: the supervisor's copy of every stage's latest checkpoint on disk
//! (`DIR/state/`), which outlives a killed supervisor, and the file a restarted stage reads with
//! `--restore`.
//!
//! A file is a 40-byte header and a payload:
//!
//! | bytes | field |
//! |---|---|
//! | 0..8 | magic `INSSTATE` |
//! | 8..12 | format version (u32, little-endian), [`STATE_FILE_VERSION`] |
//! | 12..16 | kind (u32): 1 checkpoint, 2 supervisor state, 3 run plan |
//! | 16..24 | layout fingerprint (u64) of what the payload was made from |
//! | 24..32 | payload length in bytes (u64) |
//! | 32..40 | FNV-1a 64 checksum of the payload (u64) |
//!
//! It is written to a temporary file in the same folder, fsynced, renamed over the old one and
//! the folder fsynced, so a reader finds either the old file or the new one, whole. A torn,
//! truncated or foreign file is refused with an error naming it, never half-read.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use ins_messages::layout::{Layout, fnv1a_bytes};
use ins_messages::{Checkpoint, StageId};
use serde::{Deserialize, Serialize};

/// Version of the file format.
pub const STATE_FILE_VERSION: u32 = 1;
const MAGIC: &[u8; 8] = b"INSSTATE";
const HEADER_LEN: usize = 40;

/// What a state file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Kind {
    /// A stage's checkpoint.
    Checkpoint = 1,
    /// The supervisor's own state.
    Supervisor = 2,
    /// The run's plan and options.
    Plan = 3,
}

impl Kind {
    fn name(v: u32) -> String {
        match v {
            1 => "a stage checkpoint".into(),
            2 => "the supervisor's state".into(),
            3 => "a run plan".into(),
            o => format!("kind {o}"),
        }
    }
}

/// Why a state file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum StateFileError {
    /// Reading or writing failed.
    #[error("state file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not a state file of this project.
    #[error("state file {path}: not an ins state file (bad magic)")]
    BadMagic {
        /// The file.
        path: PathBuf,
    },
    /// Written by another version of the file format.
    #[error("state file {path}: format version {found}, this build reads {STATE_FILE_VERSION}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Its version.
        found: u32,
    },
    /// Holds something else.
    #[error("state file {path}: holds {found}, expected {expected}")]
    WrongKind {
        /// The file.
        path: PathBuf,
        /// What it holds.
        found: String,
        /// What was expected.
        expected: String,
    },
    /// Written by a build with other wire types.
    #[error(
        "state file {path}: written by a build with another layout (fingerprint {found:016x}, \
         this build {expected:016x}); it cannot be resumed with this version"
    )]
    Foreign {
        /// The file.
        path: PathBuf,
        /// Its fingerprint.
        found: u64,
        /// This build's.
        expected: u64,
    },
    /// Shorter or longer than its header says.
    #[error("state file {path}: torn ({found} payload bytes, the header says {expected})")]
    Torn {
        /// The file.
        path: PathBuf,
        /// Bytes found.
        found: usize,
        /// Bytes expected.
        expected: u64,
    },
    /// The payload does not match its checksum.
    #[error("state file {path}: checksum mismatch (the file is corrupted)")]
    Checksum {
        /// The file.
        path: PathBuf,
    },
    /// The payload cannot be decoded.
    #[error("state file {path}: cannot be decoded: {reason}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> StateFileError + '_ {
    move |source| StateFileError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `payload` to `path` crash-safely (temporary file, fsync, rename, fsync of the folder).
pub fn write(
    path: &Path,
    kind: Kind,
    fingerprint: u64,
    payload: &[u8],
) -> Result<(), StateFileError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let mut header = Vec::with_capacity(HEADER_LEN);
    header.extend_from_slice(MAGIC);
    header.extend_from_slice(&STATE_FILE_VERSION.to_le_bytes());
    header.extend_from_slice(&(kind as u32).to_le_bytes());
    header.extend_from_slice(&fingerprint.to_le_bytes());
    header.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    header.extend_from_slice(&fnv1a_bytes(payload).to_le_bytes());
    {
        let mut f = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&tmp)
            .map_err(io(&tmp))?;
        f.write_all(&header).map_err(io(&tmp))?;
        f.write_all(payload).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io(path))?;
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Reads the payload of a state file of `kind` written by a build with `fingerprint`.
pub fn read(path: &Path, kind: Kind, fingerprint: u64) -> Result<Vec<u8>, StateFileError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io(path))?;
    let p = || path.to_path_buf();
    if bytes.len() < HEADER_LEN || &bytes[..8] != MAGIC {
        return Err(StateFileError::BadMagic { path: p() });
    }
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
    let version = u32_at(8);
    if version != STATE_FILE_VERSION {
        return Err(StateFileError::Version {
            path: p(),
            found: version,
        });
    }
    if u32_at(12) != kind as u32 {
        return Err(StateFileError::WrongKind {
            path: p(),
            found: Kind::name(u32_at(12)),
            expected: Kind::name(kind as u32),
        });
    }
    if u64_at(16) != fingerprint {
        return Err(StateFileError::Foreign {
            path: p(),
            found: u64_at(16),
            expected: fingerprint,
        });
    }
    let payload = &bytes[HEADER_LEN..];
    if payload.len() as u64 != u64_at(24) {
        return Err(StateFileError::Torn {
            path: p(),
            found: payload.len(),
            expected: u64_at(24),
        });
    }
    if fnv1a_bytes(payload) != u64_at(32) {
        return Err(StateFileError::Checksum { path: p() });
    }
    Ok(payload.to_vec())
}

/// A checkpoint as stored on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct DiskCheckpoint {
    stage: u16,
    instance: String,
    format: u32,
    next_seq: u64,
    sensor_time_ns: i64,
    bytes: Vec<u8>,
}

/// A checkpoint as bytes (what [`write_checkpoint`] stores), to keep several in one file.
pub fn checkpoint_to_bytes(cp: &Checkpoint) -> Vec<u8> {
    let disk = DiskCheckpoint {
        stage: cp.header.stage,
        instance: cp.instance_name().to_string(),
        format: cp.format,
        next_seq: cp.header.imu_seq,
        sensor_time_ns: cp.header.sensor_time_ns,
        bytes: cp.bytes().to_vec(),
    };
    crate::checkpoint::to_bytes(&disk).unwrap_or_default()
}

/// Writes a checkpoint to `path` (see [`write`]).
pub fn write_checkpoint(path: &Path, cp: &Checkpoint) -> Result<(), StateFileError> {
    write(
        path,
        Kind::Checkpoint,
        Checkpoint::FINGERPRINT,
        &checkpoint_to_bytes(cp),
    )
}

/// Reads a checkpoint written by [`write_checkpoint`].
pub fn read_checkpoint(path: &Path) -> Result<Checkpoint, StateFileError> {
    let payload = read(path, Kind::Checkpoint, Checkpoint::FINGERPRINT)?;
    checkpoint_from_bytes(&payload, path)
}

/// A checkpoint from [`checkpoint_to_bytes`]; `path` names where it came from.
pub fn checkpoint_from_bytes(payload: &[u8], path: &Path) -> Result<Checkpoint, StateFileError> {
    let origin = path.display().to_string();
    let disk: DiskCheckpoint =
        crate::checkpoint::from_bytes(payload, &origin).map_err(|e| StateFileError::Decode {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    let mut cp = Checkpoint::default();
    cp.header.stage = disk.stage;
    cp.header.imu_seq = disk.next_seq;
    cp.header.sensor_time_ns = disk.sensor_time_ns;
    cp.format = disk.format;
    cp.set_instance(&disk.instance);
    if StageId::from_wire(disk.stage).is_none() || !cp.set_bytes(&disk.bytes) {
        return Err(StateFileError::Decode {
            path: path.to_path_buf(),
            reason: "not a checkpoint of this version".into(),
        });
    }
    Ok(cp)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checkpoint() -> Checkpoint {
        let mut cp = Checkpoint::default();
        cp.header.stage = StageId::Navigation as u16;
        cp.header.imu_seq = 1234;
        cp.header.sensor_time_ns = -5;
        cp.format = 2;
        cp.set_instance("navigation");
        assert!(cp.set_bytes(&[9, 8, 7, 6]));
        cp
    }

    #[test]
    fn round_trip_and_replace() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navigation.ckpt");
        write_checkpoint(&path, &checkpoint()).unwrap();
        let mut second = checkpoint();
        second.header.imu_seq = 2000;
        write_checkpoint(&path, &second).unwrap();
        let back = read_checkpoint(&path).unwrap();
        assert_eq!(back.header.imu_seq, 2000);
        assert_eq!(back.bytes(), &[9, 8, 7, 6]);
        assert_eq!(back.instance_name(), "navigation");
        // No temporary file is left.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn torn_corrupted_and_foreign_files_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.ckpt");
        write_checkpoint(&path, &checkpoint()).unwrap();
        let good = std::fs::read(&path).unwrap();
        let name = path.display().to_string();

        std::fs::write(&path, &good[..good.len() - 3]).unwrap();
        let e = read_checkpoint(&path).unwrap_err();
        assert!(matches!(e, StateFileError::Torn { .. }), "{e}");
        assert!(e.to_string().contains(&name));

        let mut bad = good.clone();
        *bad.last_mut().unwrap() ^= 0xff;
        std::fs::write(&path, &bad).unwrap();
        assert!(matches!(
            read_checkpoint(&path),
            Err(StateFileError::Checksum { .. })
        ));

        let mut foreign = good.clone();
        foreign[16] ^= 1;
        std::fs::write(&path, &foreign).unwrap();
        assert!(matches!(
            read_checkpoint(&path),
            Err(StateFileError::Foreign { .. })
        ));

        std::fs::write(&path, b"hello").unwrap();
        assert!(matches!(
            read_checkpoint(&path),
            Err(StateFileError::BadMagic { .. })
        ));

        std::fs::write(&path, &good).unwrap();
        assert!(matches!(
            read(&path, Kind::Plan, Checkpoint::FINGERPRINT),
            Err(StateFileError::WrongKind { .. })
        ));
        assert!(read_checkpoint(&path).is_ok());
    }
}
