//! Stale resources: dead-node clean-up in one place, and removal of a domain's files.
//!
//! A process killed with SIGKILL leaves its node, its ports and their shared memory behind.
//! iceoryx2 can remove them, but fails when many processes clean up while others create
//! nodes (pitfall 8), so stages never clean up: only the supervisor (or a test harness) calls
//! [`cleanup_dead_nodes`], before it starts stages and whenever it reaps a dead one.

use std::path::PathBuf;

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use crate::domain::Domain;
use crate::ports::Svc;

/// What a clean-up pass found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Live nodes seen.
    pub alive: usize,
    /// Dead nodes whose resources were removed.
    pub removed: usize,
    /// Dead nodes that could not be removed (with the reason), e.g. another process is
    /// removing them.
    pub failed: Vec<String>,
    /// Nodes that could not be inspected.
    pub inaccessible: usize,
}

/// Removes the resources of every dead node of the domain.
pub fn cleanup_dead_nodes(domain: &Domain) -> Result<CleanupReport, String> {
    let config = domain.iceoryx_config(true);
    let mut report = CleanupReport::default();
    let mut dead = Vec::new();
    Node::<Svc>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => dead.push(view),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.inaccessible += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| format!("listing the nodes of domain {domain}: {e:?}"))?;
    for view in dead {
        let id = format!("{:?}", view.id());
        let name = view
            .details()
            .as_ref()
            .map(|d| d.name().to_string())
            .unwrap_or_default();
        match view.blocking_remove_stale_resources(std::time::Duration::from_secs(2)) {
            Ok(()) => {
                tracing::info!(node = %name, "removed the resources of a dead node");
                report.removed += 1;
            }
            Err(e) => report.failed.push(format!("{name} {id}: {e:?}")),
        }
    }
    Ok(report)
}

/// Number of live nodes in the domain.
pub fn alive_nodes(domain: &Domain) -> Result<usize, String> {
    let config = domain.iceoryx_config(false);
    let mut n = 0;
    Node::<Svc>::list(&config, |state| {
        if let NodeState::Alive(_) = state {
            n += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| format!("listing the nodes of domain {domain}: {e:?}"))?;
    Ok(n)
}

/// Files of the domain still present: shared-memory segments in `/dev/shm` with the domain's
/// prefix, and files below its root directory.
pub fn leftover_files(domain: &Domain) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let prefix = domain.prefix();
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                found.push(e.path());
            }
        }
    }
    collect_files(&domain.root_dir(), &mut found);
    found
}

fn collect_files(dir: &std::path::Path, out: &mut Vec<PathBuf>) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                collect_files(&p, out);
            } else {
                out.push(p);
            }
        }
    }
}

/// Removes every file of the domain. Only when no process of the domain runs any more (after
/// a test, or `ins clean`): removing the files of live nodes breaks them.
pub fn remove_domain_files(domain: &Domain) -> std::io::Result<usize> {
    let files = leftover_files(domain);
    let n = files.len();
    for f in files.iter().filter(|f| f.starts_with("/dev/shm")) {
        std::fs::remove_file(f)?;
    }
    let root = domain.root_dir();
    if root.exists() {
        std::fs::remove_dir_all(root)?;
    }
    Ok(n)
}
