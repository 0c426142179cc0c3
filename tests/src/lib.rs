//! Harness for the multi-process tests: unique domains, child processes that are always
//! killed and reaped, bounded waits, and the domain's clean-up check.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ins_runtime::Domain;

/// A domain no other test (in this or another process) uses: pid, a counter and the first
/// 8 characters of the test's tag (at most 20 characters, see `MAX_DOMAIN_LEN`).
pub fn unique_domain(test: &str) -> Domain {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let short: String = test
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(8)
        .collect();
    Domain::new(&format!("t{}_{}_{}", std::process::id(), n, short)).expect("valid domain")
}

/// A child process that is killed (SIGKILL) and reaped when dropped, also when a test fails.
pub struct Proc {
    name: String,
    child: Option<Child>,
    lines: Option<mpsc::Receiver<String>>,
}

impl Proc {
    /// Spawns `cmd` with stdout captured line by line; stderr goes to the test's stderr.
    pub fn spawn(name: &str, mut cmd: Command) -> Proc {
        cmd.stdout(Stdio::piped()).stderr(Stdio::inherit());
        let mut child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let stdout = child.stdout.take().expect("stdout is piped");
        Proc {
            name: name.to_string(),
            child: Some(child),
            lines: Some(line_reader(stdout)),
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }

    /// Waits up to `timeout` for a stdout line satisfying `pred`; returns it.
    pub fn wait_line(&mut self, timeout: Duration, pred: impl Fn(&str) -> bool) -> String {
        let rx = self.lines.as_ref().expect("stdout reader");
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(line) if pred(&line) => return line,
                Ok(_) => continue,
                Err(_) => panic!("{}: no matching output line within {timeout:?}", self.name),
            }
        }
    }

    /// Waits up to `timeout` for the process to exit; returns its status and every stdout
    /// line not yet consumed. Panics (after killing it) on timeout.
    pub fn wait_exit(&mut self, timeout: Duration) -> (ExitStatus, Vec<String>) {
        let child = self.child.as_mut().expect("running child");
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                break status;
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                panic!("{} did not exit within {timeout:?}", self.name);
            }
            // Bounded poll of the exit status; the process itself is not being waited on.
            std::thread::sleep(Duration::from_millis(5));
        };
        self.child = None;
        let rx = self.lines.take().expect("stdout reader");
        // The reader thread ends when the pipe closes, which it does at exit.
        let mut lines = Vec::new();
        while let Ok(line) = rx.recv_timeout(Duration::from_secs(5)) {
            lines.push(line);
        }
        (status, lines)
    }

    /// Sends a signal.
    pub fn signal(&self, sig: i32) {
        if let Some(c) = &self.child {
            // SAFETY: kill(2) on the pid of a child we have not reaped yet.
            unsafe {
                libc::kill(c.id() as i32, sig);
            }
        }
    }

    /// SIGKILL and reap now.
    pub fn kill(&mut self) -> ExitStatus {
        let mut child = self.child.take().expect("running child");
        let _ = child.kill();
        child.wait().expect("reap")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn line_reader(stdout: ChildStdout) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            match line {
                Ok(l) => {
                    if tx.send(l).is_err() {
                        break;
                    }
                }
                Err(_) => break,
            }
        }
    });
    rx
}

/// Removes the domain's files when dropped (after the processes are gone), so a failed test
/// leaves nothing behind either.
pub struct DomainGuard(pub Domain);

impl Drop for DomainGuard {
    fn drop(&mut self) {
        let _ = ins_runtime::cleanup::remove_domain_files(&self.0);
    }
}

/// The last stdout line that parses as a JSON object.
pub fn last_json(lines: &[String]) -> serde_json::Value {
    lines
        .iter()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .unwrap_or_else(|| panic!("no JSON report in output: {lines:?}"))
}

/// A command for one of this package's binaries, with the domain set.
pub fn probe(exe: &Path, domain: &Domain, args: &[&str]) -> Command {
    let mut cmd = Command::new(exe);
    cmd.args(args).arg("--domain").arg(domain.as_str());
    cmd
}

/// Live processes whose command line has the domain's name as an argument (`--domain NAME`):
/// `(pid, argv)`. Zombies have an empty command line and are not listed.
pub fn processes_in_domain(domain: &Domain) -> Vec<(u32, Vec<String>)> {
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
        if args.iter().any(|a| a == domain.as_str()) {
            found.push((pid, args));
        }
    }
    found
}
