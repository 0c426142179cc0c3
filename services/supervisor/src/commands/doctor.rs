//! `ins doctor`: checks the machine for what a run on the vehicle needs, and explains each
//! finding with what to do: the shared-memory file system, shared memory that dead runs left,
//! the real-time limits the launch file needs, the iceoryx2 root folder and the sensor's
//! serial device.
//!
//! Each check is a pure function of what was measured (tested without the machine), and the
//! gathering is kept apart. Exit status 0 when every check is ok, 1 otherwise.

use std::io::Write;
use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::Failure;
use crate::launch::LaunchPlan;

/// Options of `ins doctor`.
#[derive(Debug, clap::Args)]
pub struct DoctorArgs {
    /// The launch file to check the machine for (default: the built-in one): its real-time
    /// settings and its serial source.
    pub launch: Option<PathBuf>,
    /// Override a value, as with `ins run --set`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The sensor's serial device (else the launch file's `[source] path` when `kind =
    /// "serial"`).
    #[arg(long, value_name = "PATH")]
    pub serial: Option<PathBuf>,
    /// Print the checks as JSON.
    #[arg(long)]
    pub json: bool,
}

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    /// All well.
    Ok,
    /// A run works, but not as configured or not for long.
    Warn,
    /// A run will fail.
    Fail,
}

/// One finding.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Check {
    /// What was checked.
    pub name: &'static str,
    /// The outcome.
    pub level: Level,
    /// What was found.
    pub detail: String,
    /// What to do about it (empty when ok).
    #[serde(skip_serializing_if = "String::is_empty")]
    pub fix: String,
}

fn check(name: &'static str, level: Level, detail: String, fix: impl Into<String>) -> Check {
    Check {
        name,
        level,
        detail,
        fix: fix.into(),
    }
}

/// Shared memory one run maps (measured: 81 files, 78 MB apparent size, for the six stages and
/// the supervisor; pages are touched as the queues and histories fill).
pub const RUN_SHM_BYTES: u64 = 80 << 20;

const MIB: f64 = (1u64 << 20) as f64;

/// `/dev/shm` of `total` bytes with `free` bytes available.
pub fn shm_check(total: u64, free: u64) -> Check {
    let detail = format!(
        "/dev/shm: {:.0} MiB, {:.0} MiB free; a run maps up to {:.0} MiB",
        total as f64 / MIB,
        free as f64 / MIB,
        RUN_SHM_BYTES as f64 / MIB
    );
    let fix = "enlarge /dev/shm (e.g. `mount -o remount,size=1G /dev/shm`, or the size= of its \
               /etc/fstab line; for a container --shm-size=1g) or free it (`ins clean`)";
    if free < RUN_SHM_BYTES {
        check("shm_space", Level::Fail, detail, fix)
    } else if free < 4 * RUN_SHM_BYTES {
        check(
            "shm_space",
            Level::Warn,
            detail + " (less than four runs' worth)",
            fix,
        )
    } else {
        check("shm_space", Level::Ok, detail, "")
    }
}

/// A domain found on the machine: its name, files, live nodes and idle time [s].
pub struct DomainSeen<'a> {
    /// The domain name.
    pub name: &'a str,
    /// Its files.
    pub files: usize,
    /// Live nodes.
    pub alive: usize,
    /// Seconds since its newest file changed.
    pub idle_s: f64,
}

/// Shared memory of the project that no live process uses (idle for at least 2 s: a run just
/// being created is not counted).
pub fn stale_check(domains: &[DomainSeen<'_>]) -> Check {
    let stale: Vec<String> = domains
        .iter()
        .filter(|d| d.alive == 0 && d.idle_s >= 2.0)
        .map(|d| format!("{} ({} files)", d.name, d.files))
        .collect();
    let live = domains.iter().filter(|d| d.alive > 0).count();
    if stale.is_empty() {
        return check(
            "stale_shm",
            Level::Ok,
            format!("no shared memory left by dead runs ({live} live domain(s))"),
            "",
        );
    }
    check(
        "stale_shm",
        Level::Warn,
        format!(
            "{} domain(s) left by dead runs: {}",
            stale.len(),
            stale.join(", ")
        ),
        "run `ins clean` (any `ins run` also removes them first); they take /dev/shm space",
    )
}

fn limit_text(limit: Option<u64>) -> String {
    limit.map_or("unlimited".into(), |l| l.to_string())
}

/// `RLIMIT_RTPRIO` (`None`: unlimited) against the highest `rt_priority` of the launch file.
pub fn rtprio_check(limit: Option<u64>, cap_sys_nice: bool, needed: Option<i32>) -> Check {
    let have = match (cap_sys_nice, limit) {
        (true, _) => "CAP_SYS_NICE (any priority)".to_string(),
        (false, l) => format!("RLIMIT_RTPRIO {}", limit_text(l)),
    };
    let allowed = |p: i32| cap_sys_nice || limit.is_none_or(|l| l >= p as u64);
    match needed {
        None => check(
            "rtprio",
            Level::Ok,
            format!("{have}; the launch file sets no rt_priority"),
            "",
        ),
        Some(p) if allowed(p) => check(
            "rtprio",
            Level::Ok,
            format!("{have}: SCHED_FIFO {p} of the launch file is allowed"),
            "",
        ),
        Some(p) => check(
            "rtprio",
            Level::Warn,
            format!(
                "{have}: SCHED_FIFO {p} of the launch file will be refused (the stages run at \
                 normal priority)"
            ),
            format!(
                "raise the limit to at least {p}: LimitRTPRIO={p} in the systemd unit, `ulimit -r \
                 {p}`, or an rtprio line in /etc/security/limits.conf"
            ),
        ),
    }
}

/// `RLIMIT_MEMLOCK` (`None`: unlimited) against `runtime.mlock`.
pub fn memlock_check(limit: Option<u64>, cap_ipc_lock: bool, needed: bool) -> Check {
    let have = match (cap_ipc_lock, limit) {
        (true, _) => "CAP_IPC_LOCK (no limit)".to_string(),
        (false, None) => "RLIMIT_MEMLOCK unlimited".to_string(),
        (false, Some(b)) => format!("RLIMIT_MEMLOCK {} KiB", b / 1024),
    };
    let refused = ins_runtime::memlock::may_lock_all(limit, cap_ipc_lock).is_err();
    match (needed, refused) {
        (false, _) => check(
            "memlock",
            Level::Ok,
            format!("{have}; the launch file does not lock memory (runtime.mlock)"),
            "",
        ),
        (true, false) => check(
            "memlock",
            Level::Ok,
            format!("{have}: runtime.mlock can lock all memory"),
            "",
        ),
        (true, true) => check(
            "memlock",
            Level::Warn,
            format!(
                "{have}: too low for runtime.mlock, which locks all present and future memory \
                 (about {:.0} MiB per stage); memory stays unlocked",
                RUN_SHM_BYTES as f64 / MIB * 1.5
            ),
            "LimitMEMLOCK=infinity in the systemd unit, `ulimit -l unlimited`, or a memlock line \
             in /etc/security/limits.conf",
        ),
    }
}

/// What was found at the serial device's path.
pub enum DeviceSeen {
    /// Nothing there.
    Missing,
    /// Not a character device.
    NotCharDevice,
    /// A character device; `access` whether this user may read and write it; its owner,
    /// group (name if known) and mode bits.
    CharDevice {
        /// Read and write allowed to this process.
        access: bool,
        /// Owner uid.
        uid: u32,
        /// Group, as `name (gid N)` or `gid N`.
        group: String,
        /// Permission bits.
        mode: u32,
    },
}

/// The serial device at `path`.
pub fn serial_check(path: Option<&Path>, seen: &DeviceSeen) -> Check {
    let Some(path) = path else {
        return check(
            "serial",
            Level::Ok,
            "no serial source (neither --serial nor a launch file with [source] kind = \
             \"serial\")"
                .into(),
            "",
        );
    };
    let p = path.display();
    match seen {
        DeviceSeen::Missing => check(
            "serial",
            Level::Fail,
            format!("{p} does not exist"),
            "plug the sensor in and check the path (`ls -l /dev/serial/by-id/`, `dmesg | tail`); \
             prefer a /dev/serial/by-id/ name, which does not change between boots",
        ),
        DeviceSeen::NotCharDevice => check(
            "serial",
            Level::Fail,
            format!("{p} is not a character device (not a serial port)"),
            "give the device node of the port, e.g. /dev/ttyUSB0 or /dev/serial/by-id/…",
        ),
        DeviceSeen::CharDevice {
            access: true,
            mode,
            group,
            ..
        } => check(
            "serial",
            Level::Ok,
            format!(
                "{p}: a character device, readable and writable (mode {mode:o}, group {group})"
            ),
            "",
        ),
        DeviceSeen::CharDevice {
            access: false,
            uid,
            group,
            mode,
        } => check(
            "serial",
            Level::Fail,
            format!(
                "{p}: no read and write permission for this user (owner uid {uid}, group {group}, mode {mode:o})"
            ),
            format!(
                "add the service's user to the device's group ({group}): `usermod -aG <group> ins`, \
                 or SupplementaryGroups= in the systemd unit, or a udev rule giving the port to \
                 that group"
            ),
        ),
    }
}

/// The iceoryx2 root folder (`INS_IOX2_ROOT`): it must exist, or be creatable, and be writable.
pub fn root_check(base: &Path, exists: bool, writable: bool) -> Check {
    let b = base.display();
    match (exists, writable) {
        (_, true) => check(
            "iox2_root",
            Level::Ok,
            format!("iceoryx2 root {b} is writable"),
            "",
        ),
        (true, false) => check(
            "iox2_root",
            Level::Fail,
            format!("iceoryx2 root {b} is not writable by this user"),
            "give it to the service's user (ins.tmpfiles.conf: `d /run/ins 0750 ins ins -`) or \
             set INS_IOX2_ROOT to a folder it owns",
        ),
        (false, false) => check(
            "iox2_root",
            Level::Fail,
            format!("iceoryx2 root {b} does not exist and cannot be created here"),
            "create it (`systemd-tmpfiles --create` with ins.tmpfiles.conf) or set INS_IOX2_ROOT",
        ),
    }
}

// ---- gathering ----

fn statvfs(path: &str) -> std::io::Result<(u64, u64)> {
    let c = std::ffi::CString::new(path).map_err(std::io::Error::other)?;
    // SAFETY: statvfs(3) fills the struct we own; all-zero is a valid initial value.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    let frsize = s.f_frsize as u64;
    Ok((s.f_blocks as u64 * frsize, s.f_bavail as u64 * frsize))
}

fn access(path: &Path, mode: i32) -> bool {
    let Ok(c) = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    // SAFETY: access(2) on a NUL-terminated path.
    unsafe { libc::access(c.as_ptr(), mode) == 0 }
}

fn group_name(gid: u32) -> String {
    let name = std::fs::read_to_string("/etc/group").ok().and_then(|g| {
        g.lines().find_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            (f.len() >= 3 && f[2].parse() == Ok(gid)).then(|| f[0].to_string())
        })
    });
    match name {
        Some(n) => format!("{n} (gid {gid})"),
        None => format!("gid {gid}"),
    }
}

fn device_seen(path: &Path) -> DeviceSeen {
    match std::fs::metadata(path) {
        Err(_) => DeviceSeen::Missing,
        Ok(m) if !m.file_type().is_char_device() => DeviceSeen::NotCharDevice,
        Ok(m) => DeviceSeen::CharDevice {
            access: access(path, libc::R_OK | libc::W_OK),
            uid: m.uid(),
            group: group_name(m.gid()),
            mode: m.permissions().mode() & 0o7777,
        },
    }
}

/// The checks of this machine for `plan`, with the serial device at `serial`.
pub fn gather(plan: &LaunchPlan, serial: Option<&Path>) -> Vec<Check> {
    use ins_runtime::memlock::{CAP_IPC_LOCK, CAP_SYS_NICE, has_capability, soft_limit};
    let mut checks = Vec::new();
    checks.push(match statvfs("/dev/shm") {
        Ok((total, free)) => shm_check(total, free),
        Err(e) => check(
            "shm_space",
            Level::Fail,
            format!("/dev/shm: {e}"),
            "mount a tmpfs on /dev/shm (iceoryx2 keeps its shared memory there)",
        ),
    });
    let found = ins_runtime::cleanup::find_domains();
    let seen: Vec<DomainSeen<'_>> = found
        .iter()
        .map(|f| DomainSeen {
            name: f.domain.as_str(),
            files: f.files.len(),
            alive: f.alive,
            idle_s: f.idle_s,
        })
        .collect();
    checks.push(stale_check(&seen));
    let needed = plan
        .stages
        .values()
        .filter_map(|s| s.realtime.rt_priority)
        .max();
    checks.push(rtprio_check(
        soft_limit(libc::RLIMIT_RTPRIO),
        has_capability(CAP_SYS_NICE),
        needed,
    ));
    checks.push(memlock_check(
        soft_limit(libc::RLIMIT_MEMLOCK),
        has_capability(CAP_IPC_LOCK),
        plan.runtime.mlock,
    ));
    let base = ins_runtime::Domain::root_base();
    let probe = if base.exists() {
        base.clone()
    } else {
        base.parent().map(Path::to_path_buf).unwrap_or_default()
    };
    checks.push(root_check(
        &base,
        base.exists(),
        access(&probe, libc::W_OK | libc::X_OK),
    ));
    checks.push(serial_check(
        serial,
        &serial.map_or(DeviceSeen::Missing, device_seen),
    ));
    checks
}

/// Runs `ins doctor`.
pub fn doctor(args: DoctorArgs) -> Result<(), Failure> {
    let plan = crate::launch::load(args.launch.as_deref(), &args.set)
        .map_err(|e| Failure::from(e.to_string()))?;
    let serial = args.serial.clone().or_else(|| serial_of_launch(&args));
    let checks = gather(&plan, serial.as_deref());
    let worst = checks.iter().map(|c| c.level).max().unwrap_or(Level::Ok);
    // Written with errors ignored: a closed pipe (`ins doctor | head`) is not a failure.
    let mut out = std::io::stdout().lock();
    if args.json {
        let v = serde_json::json!({ "ok": worst == Level::Ok, "worst": worst, "checks": checks });
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&v).unwrap_or_default()
        );
    } else {
        for c in &checks {
            let tag = match c.level {
                Level::Ok => "ok  ",
                Level::Warn => "WARN",
                Level::Fail => "FAIL",
            };
            let _ = writeln!(out, "{tag} {:<10} {}", c.name, c.detail);
            if !c.fix.is_empty() {
                let _ = writeln!(out, "     {:<10} what to do: {}", "", c.fix);
            }
        }
    }
    match worst {
        Level::Ok => Ok(()),
        _ => Err(Failure {
            status: 1,
            message: format!(
                "{} of {} checks are not ok (see above)",
                checks.iter().filter(|c| c.level != Level::Ok).count(),
                checks.len()
            ),
        }),
    }
}

/// `[source] path` of the launch file when its `kind` is `"serial"` (read from the raw TOML,
/// so this works whatever the launch schema's serial support is).
fn serial_of_launch(args: &DoctorArgs) -> Option<PathBuf> {
    let (origin, text, base) = crate::launch::read(args.launch.as_deref()).ok()?;
    let text = crate::launch::apply_overrides(&text, &origin, &args.set).ok()?;
    let doc: toml::Table = toml::from_str(&text).ok()?;
    let source = doc.get("source")?.as_table()?;
    if source.get("kind")?.as_str()? != "serial" {
        return None;
    }
    let p = PathBuf::from(source.get("path")?.as_str()?);
    Some(if p.is_absolute() { p } else { base.join(p) })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MI: u64 = 1 << 20;

    #[test]
    fn shm_space_levels() {
        assert_eq!(shm_check(1024 * MI, 1000 * MI).level, Level::Ok);
        let w = shm_check(1024 * MI, 200 * MI);
        assert_eq!(w.level, Level::Warn);
        assert!(w.detail.contains("200 MiB free"), "{}", w.detail);
        let f = shm_check(64 * MI, 50 * MI);
        assert_eq!(f.level, Level::Fail);
        assert!(f.fix.contains("/dev/shm"), "{}", f.fix);
    }

    #[test]
    fn stale_domains_are_named_and_live_or_new_ones_not() {
        let d = |name, alive, idle_s| DomainSeen {
            name,
            files: 3,
            alive,
            idle_s,
        };
        assert_eq!(stale_check(&[d("run1", 2, 100.0)]).level, Level::Ok);
        // Being created (idle under 2 s) is not stale.
        assert_eq!(stale_check(&[d("run2", 0, 0.5)]).level, Level::Ok);
        let c = stale_check(&[d("run1", 2, 9.0), d("run3", 0, 9.0)]);
        assert_eq!(c.level, Level::Warn);
        assert!(c.detail.contains("run3 (3 files)") && !c.detail.contains("run1"));
        assert!(c.fix.contains("ins clean"));
    }

    #[test]
    fn rtprio_against_what_the_launch_file_needs() {
        assert_eq!(rtprio_check(Some(0), false, None).level, Level::Ok);
        assert_eq!(rtprio_check(Some(90), false, Some(80)).level, Level::Ok);
        assert_eq!(rtprio_check(None, false, Some(99)).level, Level::Ok);
        assert_eq!(rtprio_check(Some(0), true, Some(99)).level, Level::Ok);
        let c = rtprio_check(Some(10), false, Some(80));
        assert_eq!(c.level, Level::Warn);
        assert!(c.detail.contains("RLIMIT_RTPRIO 10"), "{}", c.detail);
        assert!(c.fix.contains("LimitRTPRIO=80"), "{}", c.fix);
    }

    #[test]
    fn memlock_against_runtime_mlock() {
        assert_eq!(memlock_check(Some(8 * MI), false, false).level, Level::Ok);
        assert_eq!(memlock_check(None, false, true).level, Level::Ok);
        assert_eq!(memlock_check(Some(8 * MI), true, true).level, Level::Ok);
        let c = memlock_check(Some(8 * MI), false, true);
        assert_eq!(c.level, Level::Warn);
        assert!(c.detail.contains("8192 KiB") && c.fix.contains("LimitMEMLOCK=infinity"));
    }

    #[test]
    fn serial_device_findings() {
        let p = Path::new("/dev/ttyUSB0");
        assert_eq!(serial_check(None, &DeviceSeen::Missing).level, Level::Ok);
        assert_eq!(
            serial_check(Some(p), &DeviceSeen::Missing).level,
            Level::Fail
        );
        assert_eq!(
            serial_check(Some(p), &DeviceSeen::NotCharDevice).level,
            Level::Fail
        );
        let denied = DeviceSeen::CharDevice {
            access: false,
            uid: 0,
            group: "dialout (gid 20)".into(),
            mode: 0o660,
        };
        let c = serial_check(Some(p), &denied);
        assert_eq!(c.level, Level::Fail);
        assert!(c.detail.contains("mode 660") && c.fix.contains("dialout (gid 20)"));
        let ok = DeviceSeen::CharDevice {
            access: true,
            uid: 0,
            group: "dialout (gid 20)".into(),
            mode: 0o660,
        };
        assert_eq!(serial_check(Some(p), &ok).level, Level::Ok);
    }

    #[test]
    fn the_shm_figures_are_those_of_statvfs() {
        let (total, free) = statvfs("/dev/shm").unwrap();
        assert!(total > 0 && free <= total);
        assert!(statvfs("/no/such/dir").is_err());
    }
}
