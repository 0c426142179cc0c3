//! Real-time settings of a stage (launch file `stages.NAME.cpus`, `stages.NAME.rt_priority`),
//! applied in the child between fork and exec, so the stage runs with them from its first
//! instruction (both survive `execve`; `runtime.mlock` does not, so the stage runtime applies
//! that one itself, see `ins_runtime::memlock`).
//!
//! The system may refuse: a CPU that is not there or not allowed (`EINVAL`), `SCHED_FIFO`
//! without `CAP_SYS_NICE` above `RLIMIT_RTPRIO` (`EPERM`). The child then goes on without the
//! setting and reports the refusal through a pipe (only `write(2)` between fork and exec); the
//! supervisor prints a warning naming the setting and the limit to raise, and the run goes on.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};

/// Highest SCHED_FIFO priority (`sched_get_priority_max(SCHED_FIFO)` on Linux).
pub const RT_PRIORITY_MAX: i64 = 99;
/// CPUs a launch file may name: 0..CPU_SETSIZE.
pub const MAX_CPUS: usize = 1024;

/// A stage's real-time settings.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StageRealtime {
    /// CPU affinity (empty: any CPU).
    pub cpus: Vec<usize>,
    /// SCHED_FIFO priority 1..=99 (None: the normal scheduler).
    pub rt_priority: Option<i32>,
}

/// Which setting a refusal concerns (the record's first word on the pipe).
const AFFINITY: u32 = 1;
const PRIORITY: u32 = 2;

impl StageRealtime {
    /// Whether there is anything to apply.
    pub fn is_empty(&self) -> bool {
        self.cpus.is_empty() && self.rt_priority.is_none()
    }

    /// What the child applies: the CPU set is built before the fork (no allocation after).
    pub fn prepare(&self) -> std::io::Result<Prepared> {
        let cpuset = (!self.cpus.is_empty()).then(|| {
            // SAFETY: cpu_set_t is plain data; all-zero is the empty set.
            let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
            for &c in &self.cpus {
                // SAFETY: c < MAX_CPUS = CPU_SETSIZE (checked by the launch file).
                unsafe { libc::CPU_SET(c, &mut set) };
            }
            set
        });
        let (read, write) = pipe()?;
        Ok(Prepared {
            cpuset,
            rt_priority: self.rt_priority,
            read,
            write,
        })
    }
}

/// A stage's settings ready for the child, and the pipe its refusals come back through.
pub struct Prepared {
    cpuset: Option<libc::cpu_set_t>,
    rt_priority: Option<i32>,
    read: OwnedFd,
    write: OwnedFd,
}

impl Prepared {
    /// Applies the settings to the calling process. Called in the child between fork and
    /// exec: only system calls, no allocation; a refusal is written to the pipe.
    pub fn apply_in_child(&self) {
        let report = |what: u32| {
            let errno = std::io::Error::last_os_error().raw_os_error().unwrap_or(0) as u32;
            let mut rec = [0u8; 8];
            rec[..4].copy_from_slice(&what.to_ne_bytes());
            rec[4..].copy_from_slice(&errno.to_ne_bytes());
            // SAFETY: write(2) of a buffer we own to the pipe we own.
            unsafe { libc::write(self.write.as_raw_fd(), rec.as_ptr().cast(), rec.len()) };
        };
        if let Some(set) = &self.cpuset {
            // SAFETY: sched_setaffinity(2) on this process with a valid cpu_set_t.
            let rc =
                unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) };
            if rc != 0 {
                report(AFFINITY);
            }
        }
        if let Some(p) = self.rt_priority {
            let param = libc::sched_param { sched_priority: p };
            // SAFETY: sched_setscheduler(2) on this process with a valid sched_param.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
                report(PRIORITY);
            }
        }
    }

    /// After the spawn (the child has exec'd or failed): the warnings for what it refused, each
    /// naming the setting of stage `stage` and the limit to raise.
    pub fn refusals(self, stage: &str, settings: &StageRealtime) -> Vec<String> {
        drop(self.write);
        let mut bytes = Vec::new();
        let mut file = std::fs::File::from(self.read);
        // The child's copy of the write end closes at exec (close-on-exec): this ends.
        let _ = std::io::Read::read_to_end(&mut file, &mut bytes);
        bytes
            .chunks_exact(8)
            .map(|r| {
                let what = u32::from_ne_bytes([r[0], r[1], r[2], r[3]]);
                let errno = u32::from_ne_bytes([r[4], r[5], r[6], r[7]]) as i32;
                refusal_message(stage, settings, what, errno)
            })
            .collect()
    }
}

/// The warning for a refused setting.
fn refusal_message(stage: &str, s: &StageRealtime, what: u32, errno: i32) -> String {
    let why = std::io::Error::from_raw_os_error(errno);
    if what == AFFINITY {
        let cpus: Vec<String> = s.cpus.iter().map(usize::to_string).collect();
        return format!(
            "stages.{stage}.cpus = [{}] refused ({why}): the CPUs this process may use are {}; \
             name CPUs from that list (see `nproc`, `taskset -p $$`, the unit's \
             CPUAffinity=); the stage runs on any CPU",
            cpus.join(", "),
            allowed_cpus().unwrap_or_else(|| "unknown".into())
        );
    }
    let p = s.rt_priority.unwrap_or(0);
    let limit = match ins_runtime::memlock::soft_limit(libc::RLIMIT_RTPRIO) {
        Some(l) => l.to_string(),
        None => "unlimited".into(),
    };
    format!(
        "stages.{stage}.rt_priority = {p} refused (SCHED_FIFO: {why}): RLIMIT_RTPRIO is {limit}; \
         raise it to at least {p} (LimitRTPRIO={p} in the systemd unit, `ulimit -r {p}`, rtprio \
         in /etc/security/limits.conf) or grant CAP_SYS_NICE; the stage runs at normal priority"
    )
}

/// `Cpus_allowed_list` of this process.
fn allowed_cpus() -> Option<String> {
    std::fs::read_to_string("/proc/self/status")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .map(|v| v.trim().to_string())
}

/// A pipe whose ends close on exec.
fn pipe() -> std::io::Result<(OwnedFd, OwnedFd)> {
    let mut fds = [0; 2];
    // SAFETY: pipe2(2) fills the array we own.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: both descriptors are fresh and owned only here.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_name_the_setting_and_the_limit() {
        let s = StageRealtime {
            cpus: vec![0, 7],
            rt_priority: Some(80),
        };
        let m = refusal_message("navigation", &s, PRIORITY, libc::EPERM);
        assert!(
            m.starts_with("stages.navigation.rt_priority = 80 refused"),
            "{m}"
        );
        assert!(
            m.contains("RLIMIT_RTPRIO is") && m.contains("LimitRTPRIO=80"),
            "{m}"
        );
        let m = refusal_message("driver", &s, AFFINITY, libc::EINVAL);
        assert!(m.starts_with("stages.driver.cpus = [0, 7] refused"), "{m}");
        assert!(m.contains(&allowed_cpus().unwrap()), "{m}");
    }

    #[test]
    fn settings_applied_in_a_child_and_refusals_come_back() {
        // The child is this test's own fork: a CPU far beyond any machine's is refused, and the
        // refusal comes back through the pipe.
        let s = StageRealtime {
            cpus: vec![MAX_CPUS - 1],
            rt_priority: None,
        };
        let prepared = s.prepare().unwrap();
        let mut cmd = std::process::Command::new("/bin/true");
        let handle = std::sync::Arc::new(prepared);
        let in_child = handle.clone();
        // SAFETY: apply_in_child makes only async-signal-safe system calls.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut cmd, move || {
                in_child.apply_in_child();
                Ok(())
            })
        };
        let status = cmd.status().unwrap();
        assert!(status.success());
        drop(cmd);
        let prepared = std::sync::Arc::into_inner(handle).unwrap();
        let got = prepared.refusals("driver", &s);
        assert_eq!(got.len(), 1, "{got:?}");
        assert!(
            got[0].contains("stages.driver.cpus = [1023] refused"),
            "{got:?}"
        );
    }
}
