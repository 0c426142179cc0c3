//! The processes of a running domain as the harnesses (`ins soak`, `ins bench`) see them:
//! their pids and instances, memory and CPU time, and the domain's shared memory.

use ins_runtime::Domain;

/// The processes of a domain: (pid, instance) of every stage.
pub fn stages_of(domain: &Domain) -> Vec<(u32, String)> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return found;
    };
    for e in entries.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|b| *b == 0)
            .filter(|a| !a.is_empty())
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let in_domain = args
            .windows(2)
            .any(|w| w[0] == "--domain" && w[1] == domain.as_str());
        let instance = args
            .windows(2)
            .find(|w| w[0] == "--instance")
            .map(|w| w[1].clone());
        if let (true, Some(i)) = (in_domain, instance) {
            found.push((pid, i));
        }
    }
    found
}

pub fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

pub fn shm_bytes(domain: &Domain) -> u64 {
    ins_runtime::cleanup::leftover_files(domain)
        .iter()
        .filter(|p| p.starts_with("/dev/shm"))
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum()
}

/// CPU time (user + system) of a process so far [s].
pub fn cpu_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf with a valid name has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz.max(1.0))
}
