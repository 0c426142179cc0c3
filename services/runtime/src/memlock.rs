//! `runtime.mlock = true`: lock all of a stage's memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`),
//! so that no page of its code, stack, heap or shared memory is paged out under a real-time
//! load.
//!
//! Locking is applied only where it cannot break the stage: with `MCL_FUTURE` every later
//! mapping (a heap allocation, an iceoryx2 segment) must fit into `RLIMIT_MEMLOCK`, and a
//! mapping beyond it fails — an allocation failure aborts the process. So with a finite limit
//! and no `CAP_IPC_LOCK`, memory is not locked and a warning says which limit to raise.

/// Why memory was not locked: the setting, the limit and what to do, for a warning.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MemlockRefusal {
    /// `RLIMIT_MEMLOCK` is finite and the process may not exceed it.
    #[error(
        "runtime.mlock: memory not locked: RLIMIT_MEMLOCK is {limit_kib} KiB, too low to lock \
         all present and future memory; raise it to unlimited (LimitMEMLOCK=infinity in the \
         systemd unit, `ulimit -l unlimited`, or memlock in /etc/security/limits.conf) or grant \
         CAP_IPC_LOCK; the run goes on unlocked"
    )]
    LimitTooLow {
        /// The soft limit [KiB].
        limit_kib: u64,
    },
    /// `mlockall` failed.
    #[error(
        "runtime.mlock: mlockall(MCL_CURRENT|MCL_FUTURE) failed: {reason} (RLIMIT_MEMLOCK {limit}); \
         raise LimitMEMLOCK (systemd) or `ulimit -l`, or grant CAP_IPC_LOCK; the run goes on \
         unlocked"
    )]
    Failed {
        /// The system's error.
        reason: String,
        /// The soft limit, as text.
        limit: String,
    },
}

/// A resource limit's soft value (`None`: unlimited).
pub fn soft_limit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit(2) writes the struct we own.
    let rc = unsafe { libc::getrlimit(resource, &mut r) };
    (rc == 0 && r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur)
}

/// Whether the process has capability `cap` in its effective set (`/proc/self/status`).
pub fn has_capability(cap: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|bits| bits & (1u64 << cap) != 0)
}

/// `CAP_IPC_LOCK` (linux/capability.h).
pub const CAP_IPC_LOCK: u32 = 14;
/// `CAP_SYS_NICE` (linux/capability.h).
pub const CAP_SYS_NICE: u32 = 23;

/// Whether locking all memory is safe with this limit (`None`: unlimited) and capability.
pub fn may_lock_all(limit: Option<u64>, cap_ipc_lock: bool) -> Result<(), MemlockRefusal> {
    match limit {
        Some(bytes) if !cap_ipc_lock => Err(MemlockRefusal::LimitTooLow {
            limit_kib: bytes / 1024,
        }),
        _ => Ok(()),
    }
}

/// Locks all present and future memory of the process, or says why not.
pub fn lock_all_memory() -> Result<(), MemlockRefusal> {
    let limit = soft_limit(libc::RLIMIT_MEMLOCK);
    may_lock_all(limit, has_capability(CAP_IPC_LOCK))?;
    // SAFETY: mlockall(2) has no memory-safety preconditions.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(MemlockRefusal::Failed {
            reason: std::io::Error::last_os_error().to_string(),
            limit: limit.map_or("unlimited".into(), |b| format!("{} KiB", b / 1024)),
        });
    }
    Ok(())
}

/// Locks memory and logs a warning when it cannot (the stage goes on).
pub fn lock_all_memory_or_warn() {
    match lock_all_memory() {
        Ok(()) => tracing::debug!("memory locked (mlockall)"),
        Err(e) => tracing::warn!("{e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_finite_limit_without_the_capability_is_refused_with_the_limit_named() {
        let e = may_lock_all(Some(8 << 20), false).unwrap_err();
        assert_eq!(e, MemlockRefusal::LimitTooLow { limit_kib: 8192 });
        let text = e.to_string();
        assert!(
            text.contains("runtime.mlock") && text.contains("8192 KiB"),
            "{text}"
        );
        assert!(text.contains("LimitMEMLOCK=infinity"), "{text}");
        assert!(may_lock_all(None, false).is_ok());
        assert!(may_lock_all(Some(8 << 20), true).is_ok());
    }

    #[test]
    fn the_limit_of_this_process_is_read() {
        let mut r = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: as above.
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut r) }, 0);
        let want = (r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur);
        assert_eq!(soft_limit(libc::RLIMIT_MEMLOCK), want);
    }
}
