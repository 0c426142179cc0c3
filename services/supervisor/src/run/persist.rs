//! Surviving the supervisor (README "Recovery"): with `--out DIR` the supervisor persists, about
//! once a second, a consistent cut of the whole run to `DIR/state/`, and `ins run --resume DIR`
//! continues from it.
//!
//! A cut is a sample K flagged [`HEADER_CUT`](ins_messages::HEADER_CUT): every stage publishes
//! its checkpoint after processing it, and the supervisor takes a snapshot of its own state
//! after writing its row. A cut is complete once every stage active at K has checkpointed it
//! (attitude and navigation only after the navigation's start, the alignment only when the run
//! aligns). The newest complete cut is written as one file, `DIR/state/resume.state`
//! (crash-safe: temporary file, fsync, rename), after `solution.csv` has been made durable up
//! to the bytes the snapshot covers. The run's plan and options are in `DIR/state/run.plan`.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ins_messages::Checkpoint;
use ins_messages::layout::{Layout, fnv1a, from_bytes, to_bytes};
use ins_runtime::InputPosition;
use ins_runtime::checkpoint::{from_bytes as decode, to_bytes as encode};
use ins_runtime::state_file::{self, Kind, StateFileError};
use serde::{Deserialize, Serialize};

use super::event_loop::Carried;
use crate::accounting::Accounting;
use crate::output::WriterState;
use crate::sequencer::SequencerState;

/// Fingerprint of the formats of this module's files.
const FORMAT: u64 = fnv1a("ins::supervisor-state/v1");
/// Shortest time between two persisted cuts.
const PERSIST_EVERY: Duration = Duration::from_secs(1);
/// Cuts kept in memory while waiting for the stages' checkpoints.
const KEEP: usize = 64;
/// Checkpoints kept per stage for the cuts (see [`CutStore`]'s `history`).
const KEEP_CHECKPOINTS: usize = 512;

/// A wire value inside a serde state (its bytes; same build, see the file's fingerprint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pod(Vec<u8>);

impl Pod {
    /// The bytes of `v`.
    pub fn of<T: Layout + Copy>(v: &T) -> Pod {
        Pod(to_bytes(v))
    }

    /// The value back.
    pub fn get<T: Layout + Copy>(&self) -> Option<T> {
        from_bytes(&self.0)
    }
}

/// The supervisor's own state after the row of a cut sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The sample after the cut (the stages' checkpoints of this cut resume there).
    pub next_seq: u64,
    pub writer: WriterState,
    pub sequencer: SequencerState,
    pub last_checkpoint: Option<Pod>,
    pub navigate_report: Option<Pod>,
    pub alignment_done: bool,
    pub alignment_last_seq: Option<u64>,
    pub answers: Vec<(u64, Pod)>,
    pub nav_start: Option<u64>,
    pub nav_command: Option<Pod>,
    pub nav_first: Option<Pod>,
    pub nav_last: Option<Pod>,
    pub truth_at_start: Option<Pod>,
    pub truth_last: Option<Pod>,
    pub accounting: Accounting,
    pub carried: Vec<(String, Carried)>,
    pub last_command_id: u64,
    pub last_command: Option<Pod>,
    pub stream_error: bool,
    /// Positions of the supervisor's ordered inputs.
    pub positions: Vec<(String, Option<InputPosition>)>,
}

/// What `resume.state` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResumeState {
    /// The run completed: nothing to resume.
    pub complete: bool,
    pub snapshot: Option<Snapshot>,
    /// Instance and checkpoint bytes of every active stage at the cut.
    pub checkpoints: Vec<(String, Vec<u8>)>,
}

/// The run's plan and options, as `ins run` was given them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredRun {
    /// Where the launch plan came from (for messages).
    pub origin: String,
    /// The launch file's text.
    pub text: String,
    /// The folder relative paths of the launch file are resolved against.
    pub base: PathBuf,
    /// The `--set` overrides (those the command line made included).
    pub set: Vec<String>,
    /// `--initial-attitude`.
    pub initial_attitude: Option<[f64; 3]>,
    /// `--initial-velocity`.
    pub initial_velocity: [f64; 3],
}

fn to_err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// The file names in `DIR/state/`.
pub fn plan_path(state_dir: &Path) -> PathBuf {
    state_dir.join("run.plan")
}

/// See [`plan_path`].
pub fn resume_path(state_dir: &Path) -> PathBuf {
    state_dir.join("resume.state")
}

/// Writes the run's plan.
pub fn write_plan(state_dir: &Path, run: &StoredRun) -> Result<(), String> {
    let bytes = encode(run).map_err(to_err)?;
    state_file::write(&plan_path(state_dir), Kind::Plan, FORMAT, &bytes).map_err(to_err)
}

/// Reads the run's plan.
pub fn read_plan(state_dir: &Path) -> Result<StoredRun, StateFileError> {
    let path = plan_path(state_dir);
    let bytes = state_file::read(&path, Kind::Plan, FORMAT)?;
    decode(&bytes, &path.display().to_string()).map_err(|e| StateFileError::Decode {
        path,
        reason: e.to_string(),
    })
}

/// Reads the persisted cut.
pub fn read_resume(state_dir: &Path) -> Result<ResumeState, StateFileError> {
    let path = resume_path(state_dir);
    let bytes = state_file::read(&path, Kind::Supervisor, FORMAT)?;
    decode(&bytes, &path.display().to_string()).map_err(|e| StateFileError::Decode {
        path,
        reason: e.to_string(),
    })
}

/// The checkpoints of a persisted cut, by instance.
pub fn cut_checkpoints(
    state: &ResumeState,
    state_dir: &Path,
) -> Result<BTreeMap<String, Checkpoint>, StateFileError> {
    let path = resume_path(state_dir);
    state
        .checkpoints
        .iter()
        .map(|(name, bytes)| {
            Ok((
                name.clone(),
                state_file::checkpoint_from_bytes(bytes, &path)?,
            ))
        })
        .collect()
}

fn write_resume(state_dir: &Path, state: &ResumeState) -> Result<(), String> {
    let bytes = encode(state).map_err(to_err)?;
    state_file::write(&resume_path(state_dir), Kind::Supervisor, FORMAT, &bytes).map_err(to_err)
}

/// The recent cuts and checkpoints, and the persisting of the newest complete one.
pub struct CutStore {
    dir: PathBuf,
    snapshots: VecDeque<Snapshot>,
    /// Per stage, the newest checkpoints as the state file holds them (`imu_seq`, bytes):
    /// compact, so that the window covers how far the driver runs ahead of the supervisor's
    /// rows at full speed (thousands of samples, hundreds of cuts at 0.25 s).
    history: BTreeMap<String, VecDeque<(u64, Vec<u8>)>>,
    last_persist: Option<Instant>,
    persisted: Option<u64>,
}

impl CutStore {
    /// Persists into `state_dir`.
    pub fn new(state_dir: &Path) -> CutStore {
        CutStore {
            dir: state_dir.to_path_buf(),
            snapshots: VecDeque::new(),
            history: BTreeMap::new(),
            last_persist: None,
            persisted: None,
        }
    }

    /// A stage's checkpoint.
    pub fn on_checkpoint(&mut self, cp: &Checkpoint) {
        let h = self
            .history
            .entry(cp.instance_name().to_string())
            .or_default();
        h.push_back((cp.header.imu_seq, state_file::checkpoint_to_bytes(cp)));
        if h.len() > KEEP_CHECKPOINTS {
            h.pop_front();
        }
    }

    /// The supervisor's snapshot of a cut.
    pub fn on_snapshot(&mut self, s: Snapshot) {
        self.snapshots.push_back(s);
        if self.snapshots.len() > KEEP {
            self.snapshots.pop_front();
        }
    }

    /// Persists the newest complete cut if the last one is a second old. `active(next)`: the
    /// stages that must have checkpointed the cut resuming at `next`; `sync` makes the
    /// solution durable first (its error names the file).
    pub fn maybe_persist(
        &mut self,
        active: impl Fn(u64) -> Vec<String>,
        sync: impl FnOnce() -> std::io::Result<()>,
    ) -> Result<(), String> {
        if self
            .last_persist
            .is_some_and(|t| t.elapsed() < PERSIST_EVERY)
        {
            return Ok(());
        }
        let complete = self.snapshots.iter().rev().find(|s| {
            active(s.next_seq).iter().all(|name| {
                self.history
                    .get(name)
                    .is_some_and(|h| h.iter().any(|(seq, _)| *seq == s.next_seq))
            })
        });
        let Some(snap) = complete.cloned() else {
            return Ok(());
        };
        if self.persisted == Some(snap.next_seq) {
            return Ok(());
        }
        sync().map_err(|e| e.to_string())?;
        let checkpoints = active(snap.next_seq)
            .into_iter()
            .filter_map(|name| {
                let (_, bytes) = self
                    .history
                    .get(&name)?
                    .iter()
                    .find(|(seq, _)| *seq == snap.next_seq)?;
                Some((name, bytes.clone()))
            })
            .collect();
        let next = snap.next_seq;
        write_resume(
            &self.dir,
            &ResumeState {
                complete: false,
                snapshot: Some(snap),
                checkpoints,
            },
        )?;
        self.persisted = Some(next);
        self.last_persist = Some(Instant::now());
        self.snapshots.retain(|s| s.next_seq > next);
        for h in self.history.values_mut() {
            while h.len() > 1 && h.front().is_some_and(|(seq, _)| *seq < next) {
                h.pop_front();
            }
        }
        Ok(())
    }

    /// The sample the last persisted cut resumes at (`ins run --resume`), if one was.
    pub fn persisted(&self) -> Option<u64> {
        self.persisted
    }

    /// Marks the run complete: `--resume` has nothing to do.
    pub fn complete(&self) -> Result<(), String> {
        write_resume(
            &self.dir,
            &ResumeState {
                complete: true,
                snapshot: None,
                checkpoints: Vec::new(),
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wire_value_survives_the_pod_round_trip() {
        let mut n = ins_messages::NavSolution {
            lat: 0.7,
            ..Default::default()
        };
        n.header.imu_seq = 99;
        n.state[3][4] = -1.5e-9;
        let back: ins_messages::NavSolution = Pod::of(&n).get().unwrap();
        assert_eq!(back, n);
        assert!(Pod(vec![1, 2]).get::<ins_messages::NavSolution>().is_none());
    }
}
