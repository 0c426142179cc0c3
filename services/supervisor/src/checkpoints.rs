//! The checkpoint keeper: the latest checkpoint of every stage, which outlives the stage, and
//! the state file its successor resumes from (README "Recovery").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ins_messages::Checkpoint;
use ins_runtime::state_file::{self, StateFileError};

/// Where the state files go: `DIR/state/` of the run's output, else a private temporary
/// folder removed at the end.
enum StateDir {
    Out(PathBuf),
    Temp(tempfile::TempDir),
}

/// Keeps the latest checkpoint of each stage instance.
pub struct CheckpointKeeper {
    latest: BTreeMap<String, Box<Checkpoint>>,
    dir: StateDir,
    received: u64,
}

impl CheckpointKeeper {
    /// A keeper writing its files under `out/state/` (or a temporary folder without `out`).
    pub fn new(out: Option<&Path>) -> std::io::Result<CheckpointKeeper> {
        let dir = match out {
            Some(o) => {
                let d = o.join("state");
                std::fs::create_dir_all(&d)?;
                StateDir::Out(d)
            }
            None => StateDir::Temp(tempfile::Builder::new().prefix("ins-state-").tempdir()?),
        };
        Ok(CheckpointKeeper {
            latest: BTreeMap::new(),
            dir,
            received: 0,
        })
    }

    /// The folder of the state files.
    pub fn dir(&self) -> &Path {
        match &self.dir {
            StateDir::Out(d) => d,
            StateDir::Temp(t) => t.path(),
        }
    }

    /// Takes a checkpoint; an older one than kept (a successor repeating itself) is ignored.
    pub fn on_checkpoint(&mut self, cp: &Checkpoint) {
        self.received += 1;
        let name = cp.instance_name().to_string();
        match self.latest.get_mut(&name) {
            Some(kept) if kept.header.imu_seq > cp.header.imu_seq => {}
            Some(kept) => **kept = *cp,
            None => {
                self.latest.insert(name, Box::new(*cp));
            }
        }
    }

    /// The latest checkpoint of `instance`.
    pub fn latest(&self, instance: &str) -> Option<&Checkpoint> {
        self.latest.get(instance).map(|b| &**b)
    }

    /// Checkpoints received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Writes the latest checkpoint of `instance` to its restore file and returns the path
    /// (`None`: no checkpoint yet, the successor starts fresh).
    pub fn restore_file(&self, instance: &str) -> Result<Option<PathBuf>, StateFileError> {
        let Some(cp) = self.latest(instance) else {
            return Ok(None);
        };
        let path = self.dir().join(format!("{instance}.restore"));
        state_file::write_checkpoint(&path, cp)?;
        Ok(Some(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cp(instance: &str, next: u64) -> Checkpoint {
        let mut c = Checkpoint::default();
        c.set_instance(instance);
        c.header.imu_seq = next;
        c.header.stage = ins_messages::StageId::Calibration as u16;
        c
    }

    #[test]
    fn keeps_the_newest_per_instance_and_writes_its_restore_file() {
        let mut k = CheckpointKeeper::new(None).unwrap();
        assert_eq!(k.restore_file("calibration").unwrap(), None);
        k.on_checkpoint(&cp("calibration", 200));
        k.on_checkpoint(&cp("calibration", 400));
        k.on_checkpoint(&cp("calibration", 200));
        k.on_checkpoint(&cp("health", 100));
        assert_eq!(k.latest("calibration").unwrap().header.imu_seq, 400);
        let path = k.restore_file("calibration").unwrap().unwrap();
        let back = state_file::read_checkpoint(&path).unwrap();
        assert_eq!(back.header.imu_seq, 400);
        assert_eq!(k.received(), 4);
    }
}
