//! Child processes: start, watch, restart per policy, shut down, reap.

use std::collections::VecDeque;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::launch::{RestartPolicy, StagePlan};

/// What happened to a child since the last poll.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChildEvent {
    /// It exited; `restart_in` is set when the policy restarts it.
    Exited {
        /// Stage name.
        name: String,
        /// Exit status as text (`exit 0`, `signal 9`).
        status: String,
        /// Whether it succeeded.
        success: bool,
        /// Delay before the restart, if any.
        restart_in: Option<Duration>,
    },
    /// It was started again.
    Restarted {
        /// Stage name.
        name: String,
        /// New pid.
        pid: u32,
    },
}

/// One supervised stage.
pub struct Supervised {
    /// The stage's plan.
    pub plan: StagePlan,
    exe: PathBuf,
    args: Vec<String>,
    child: Option<Child>,
    restarts: VecDeque<Instant>,
    restart_at: Option<Instant>,
    /// Restarts done.
    pub restart_count: u32,
    /// Last exit status, as text.
    pub last_exit: Option<String>,
    /// Whether the last exit was a success.
    pub last_success: Option<bool>,
    /// Whether it is given up (exited and not restarted).
    pub gave_up: bool,
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => "unknown status".into(),
    }
}

impl Supervised {
    /// A stage to run `exe args…`.
    pub fn new(plan: StagePlan, args: Vec<String>) -> Self {
        Supervised {
            exe: plan.exe.clone(),
            plan,
            args,
            child: None,
            restarts: VecDeque::new(),
            restart_at: None,
            restart_count: 0,
            last_exit: None,
            last_success: None,
            gave_up: false,
        }
    }

    /// The full command line, for logs.
    pub fn command_line(&self) -> String {
        std::iter::once(self.exe.display().to_string())
            .chain(self.args.iter().cloned())
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Starts the process.
    pub fn start(&mut self) -> std::io::Result<u32> {
        let mut cmd = Command::new(&self.exe);
        cmd.args(&self.args)
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
        if std::env::var_os("RUST_LOG").is_none() {
            // The stages log warnings and errors unless the user asks for more.
            cmd.env("RUST_LOG", "warn");
        }
        // SAFETY: only async-signal-safe calls between fork and exec: the child gets SIGTERM
        // when the supervisor dies (no orphans), and its own process group, so a terminal's
        // Ctrl-C reaches the supervisor, which shuts the stages down in order.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                libc::setpgid(0, 0);
                Ok(())
            });
        }
        let child = cmd.spawn()?;
        let pid = child.id();
        self.child = Some(child);
        self.restart_at = None;
        Ok(pid)
    }

    /// The pid, if running.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Whether the process runs.
    pub fn is_running(&self) -> bool {
        self.child.is_some()
    }

    /// Checks for an exit and for a due restart. `run_ending`: the data has ended, so nothing
    /// is restarted any more.
    pub fn poll(&mut self, run_ending: bool) -> Vec<ChildEvent> {
        let mut events = Vec::new();
        if let Some(child) = &mut self.child
            && let Ok(Some(status)) = child.try_wait()
        {
            self.child = None;
            let success = status.success();
            self.last_exit = Some(describe(status));
            self.last_success = Some(success);
            let wants = match self.plan.restart {
                RestartPolicy::Never => false,
                RestartPolicy::OnFailure => !success,
                RestartPolicy::Always => !run_ending,
            } && !run_ending
                && !(success && self.plan.restart != RestartPolicy::Always);
            let restart_in = if wants { self.next_backoff() } else { None };
            match restart_in {
                Some(d) => self.restart_at = Some(Instant::now() + d),
                None => self.gave_up = true,
            }
            events.push(ChildEvent::Exited {
                name: self.plan.name.clone(),
                status: describe(status),
                success,
                restart_in,
            });
        }
        if self.child.is_none()
            && let Some(at) = self.restart_at
            && Instant::now() >= at
        {
            match self.start() {
                Ok(pid) => {
                    self.restart_count += 1;
                    events.push(ChildEvent::Restarted {
                        name: self.plan.name.clone(),
                        pid,
                    });
                }
                Err(e) => {
                    tracing::error!(stage = %self.plan.name, "restart failed: {e}");
                    self.restart_at = None;
                    self.gave_up = true;
                }
            }
        }
        events
    }

    /// The backoff before the next restart, or None when the window's maximum is reached.
    fn next_backoff(&mut self) -> Option<Duration> {
        let now = Instant::now();
        let window = Duration::from_secs_f64(self.plan.window_s);
        while self
            .restarts
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            self.restarts.pop_front();
        }
        if self.restarts.len() as u32 >= self.plan.max_restarts {
            return None;
        }
        let n = self.restarts.len() as u32;
        self.restarts.push_back(now);
        Some(Duration::from_millis(
            self.plan.backoff_ms.saturating_mul(1 << n.min(16)),
        ))
    }

    /// Sends a signal to the process.
    pub fn signal(&self, sig: i32) {
        if let Some(c) = &self.child {
            // SAFETY: kill(2) on our own child, not yet reaped.
            unsafe {
                libc::kill(c.id() as i32, sig);
            }
        }
    }

    /// Whether a restart is pending.
    pub fn restart_pending(&self) -> bool {
        self.restart_at.is_some()
    }
}

/// Shuts the children down: SIGTERM, up to `grace` for them to exit, then SIGKILL; reaps all.
pub fn shutdown(children: &mut [Supervised], grace: Duration) {
    for c in children.iter_mut() {
        c.restart_at = None;
        c.signal(libc::SIGTERM);
    }
    let deadline = Instant::now() + grace;
    loop {
        for c in children.iter_mut() {
            let _ = c.poll(true);
        }
        if children.iter().all(|c| !c.is_running()) || Instant::now() >= deadline {
            break;
        }
        // Bounded poll of the exit statuses during the grace period.
        std::thread::sleep(Duration::from_millis(10));
    }
    for c in children.iter_mut() {
        if let Some(mut child) = c.child.take() {
            let _ = child.kill();
            if let Ok(status) = child.wait() {
                c.last_exit = Some(describe(status));
                c.last_success = Some(false);
            }
        }
    }
}
