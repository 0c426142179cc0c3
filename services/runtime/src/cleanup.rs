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
    cleanup_dead_nodes_where(domain, |_| true)
}

/// Removes the resources of the dead nodes of the processes `pids` only (a restarted stage's
/// successor that died before it was ready, while its predecessor's node must stay).
pub fn cleanup_dead_nodes_of(domain: &Domain, pids: &[u32]) -> Result<CleanupReport, String> {
    cleanup_dead_nodes_where(domain, |pid| pid.is_some_and(|p| pids.contains(&p)))
}

fn cleanup_dead_nodes_where(
    domain: &Domain,
    wanted: impl Fn(Option<u32>) -> bool,
) -> Result<CleanupReport, String> {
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
        let pid = view.id().pid::<Svc>().ok().map(|p| p.value() as u32);
        if !wanted(pid) {
            continue;
        }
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

/// A domain found on this machine (its root folder or shared memory under the current root).
#[derive(Debug, Clone, PartialEq)]
pub struct FoundDomain {
    /// The domain.
    pub domain: Domain,
    /// Its files (shared memory and the root folder's).
    pub files: Vec<PathBuf>,
    /// Live nodes in it.
    pub alive: usize,
    /// Seconds since its newest file changed.
    pub idle_s: f64,
}

/// The domain a shared-memory file belongs to: `ins_<domain>_<40 hex digits>_…`.
pub fn domain_of_shm_name(name: &str) -> Option<Domain> {
    let rest = name.strip_prefix("ins_")?;
    let mut end = 0;
    for part in rest.split('_') {
        if part.len() == 40 && part.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Domain::new(rest.get(..end.max(1) - 1)?).ok();
        }
        end += part.len() + 1;
    }
    None
}

fn newest_change(files: &[PathBuf], dir: &std::path::Path) -> std::time::SystemTime {
    let mut newest = std::time::UNIX_EPOCH;
    let mtime = |p: &std::path::Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    for f in files.iter().map(PathBuf::as_path).chain([dir]) {
        if let Some(t) = mtime(f) {
            newest = newest.max(t);
        }
    }
    newest
}

/// Every domain with files under the current iceoryx2 root (`INS_IOX2_ROOT`) or in
/// `/dev/shm`, with its live nodes.
pub fn find_domains() -> Vec<FoundDomain> {
    let mut names = std::collections::BTreeSet::new();
    let base = Domain::root_base();
    if let Ok(entries) = std::fs::read_dir(&base) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if let Some(d) = n.strip_prefix("ins_").and_then(|d| Domain::new(d).ok()) {
                names.insert(d.as_str().to_string());
            }
        }
    }
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if let Some(d) = domain_of_shm_name(&e.file_name().to_string_lossy()) {
                names.insert(d.as_str().to_string());
            }
        }
    }
    let now = std::time::SystemTime::now();
    names
        .into_iter()
        .filter_map(|n| Domain::new(&n).ok())
        .map(|domain| {
            let files = leftover_files(&domain)
                .into_iter()
                .filter(|f| {
                    // A file of a longer domain name starting the same way is not ours.
                    !f.starts_with("/dev/shm")
                        || f.file_name()
                            .and_then(|n| domain_of_shm_name(&n.to_string_lossy()))
                            .as_ref()
                            == Some(&domain)
                })
                .collect::<Vec<_>>();
            let idle_s = now
                .duration_since(newest_change(&files, &domain.root_dir()))
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0);
            let alive = alive_nodes(&domain).unwrap_or(1);
            FoundDomain {
                domain,
                files,
                alive,
                idle_s,
            }
        })
        .collect()
}

/// Removes what dead runs left: every domain without a live process whose files have not
/// changed for `min_idle` (so a run that is just creating its domain is left alone). Returns
/// the domains removed and their file counts; `dry_run` only lists them.
pub fn sweep_dead_domains(min_idle: std::time::Duration, dry_run: bool) -> Vec<(Domain, usize)> {
    let mut removed = Vec::new();
    for found in find_domains() {
        if found.alive > 0 || found.idle_s < min_idle.as_secs_f64() {
            continue;
        }
        if !dry_run {
            let _ = cleanup_dead_nodes(&found.domain);
            if let Err(e) = remove_domain_files(&found.domain) {
                tracing::warn!(domain = %found.domain, "removing the files of a dead run: {e}");
                continue;
            }
        }
        removed.push((found.domain, found.files.len()));
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_domain_of_a_shared_memory_name() {
        let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        let name = |d: &str| format!("ins_{d}_{hash}_node.0_10_0.global_mgmt");
        assert_eq!(
            domain_of_shm_name(&name("run42")).unwrap().as_str(),
            "run42"
        );
        assert_eq!(
            domain_of_shm_name(&name("t12_3_history")).unwrap().as_str(),
            "t12_3_history"
        );
        assert_eq!(domain_of_shm_name("ins_x_notahash_y"), None);
        assert_eq!(domain_of_shm_name("other_run42"), None);
    }
}
