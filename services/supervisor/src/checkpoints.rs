//! The checkpoint keeper: the recent checkpoints of every stage, which outlive the stage, and
//! the state file its successor resumes from (README "Recovery").
//!
//! A successor resumes from its predecessor's newest checkpoint that is not ahead of any of
//! its consumers' newest ones: a consumer that dies later resumes at its own checkpoint and
//! needs everything after it from this stage's resend history, which a successor rebuilds
//! only from where it resumes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ins_messages::Checkpoint;
use ins_runtime::state_file::{self, StateFileError};

/// Checkpoints kept per stage: far more cuts than a consumer can lag behind its producer.
const KEEP: usize = 64;

/// Where the state files go: `DIR/state/` of the run's output, else a private temporary
/// folder removed at the end.
enum StateDir {
    Out(PathBuf),
    Temp(tempfile::TempDir),
}

/// Keeps the latest checkpoint of each stage instance.
pub struct CheckpointKeeper {
    kept: BTreeMap<String, std::collections::VecDeque<Box<Checkpoint>>>,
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
            kept: BTreeMap::new(),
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

    /// Takes a checkpoint; one not newer than the newest kept (a successor repeating
    /// itself) is ignored.
    pub fn on_checkpoint(&mut self, cp: &Checkpoint) {
        self.received += 1;
        let kept = self.kept.entry(cp.instance_name().to_string()).or_default();
        if kept
            .back()
            .is_some_and(|k| k.header.imu_seq >= cp.header.imu_seq)
        {
            if let Some(k) = kept
                .back_mut()
                .filter(|k| k.header.imu_seq == cp.header.imu_seq)
            {
                **k = *cp;
            }
            return;
        }
        kept.push_back(Box::new(*cp));
        if kept.len() > KEEP {
            kept.pop_front();
        }
    }

    /// The latest checkpoint of `instance`.
    pub fn latest(&self, instance: &str) -> Option<&Checkpoint> {
        self.kept.get(instance).and_then(|k| k.back()).map(|b| &**b)
    }

    /// The newest checkpoint of `instance` resuming at or before sample `limit` (the oldest
    /// kept if none is that old; `None`: no checkpoint).
    pub fn at_most(&self, instance: &str, limit: u64) -> Option<&Checkpoint> {
        let kept = self.kept.get(instance)?;
        kept.iter()
            .rev()
            .find(|c| c.header.imu_seq <= limit)
            .or(kept.front())
            .map(|b| &**b)
    }

    /// Checkpoints received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Writes the checkpoint `instance` resumes from, its newest resuming at or before
    /// `limit` (see the module docs), to its restore file and returns the path (`None`: no
    /// checkpoint yet, the successor starts fresh).
    pub fn restore_file(
        &self,
        instance: &str,
        limit: Option<u64>,
    ) -> Result<Option<PathBuf>, StateFileError> {
        let cp = match limit {
            Some(l) => self.at_most(instance, l),
            None => self.latest(instance),
        };
        let Some(cp) = cp else {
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
        assert_eq!(k.restore_file("calibration", None).unwrap(), None);
        k.on_checkpoint(&cp("calibration", 200));
        k.on_checkpoint(&cp("calibration", 400));
        k.on_checkpoint(&cp("calibration", 200));
        k.on_checkpoint(&cp("health", 100));
        assert_eq!(k.latest("calibration").unwrap().header.imu_seq, 400);
        let path = k.restore_file("calibration", None).unwrap().unwrap();
        let back = state_file::read_checkpoint(&path).unwrap();
        assert_eq!(back.header.imu_seq, 400);
        // Not ahead of a consumer that resumes at 300: the one at 200.
        let path = k.restore_file("calibration", Some(300)).unwrap().unwrap();
        assert_eq!(
            state_file::read_checkpoint(&path).unwrap().header.imu_seq,
            200
        );
        assert_eq!(k.at_most("calibration", 100).unwrap().header.imu_seq, 200);
        assert_eq!(k.received(), 4);
    }
}
