//! Process supervision: start the stages, watch them, restart them per policy with backoff,
//! shut them down and reap them.

use std::collections::VecDeque;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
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

/// Whether the restart policy restarts a stage that exited (`success`: with status 0).
/// Nothing is restarted once the run is ending; a stage that finished successfully is
/// restarted only under `always`.
pub fn wants_restart(policy: RestartPolicy, success: bool, run_ending: bool) -> bool {
    if run_ending {
        return false;
    }
    match policy {
        RestartPolicy::Never => false,
        RestartPolicy::OnFailure => !success,
        RestartPolicy::Always => true,
    }
}

/// The driver's exit statuses that mean bad input or an unusable configuration (10–17 the
/// replay and sensor input, 20 the simulation parameters, 21–29 the aiding inputs): a restart
/// would meet the same input again, so the driver is not restarted and the run ends on it.
pub const DRIVER_INPUT_ERRORS: std::ops::Range<i32> = 10..30;

/// Whether a stage's exit status is one that a restart would only repeat.
pub fn repeats_on_restart(stage: &str, status: ExitStatus) -> bool {
    stage == "driver"
        && status
            .code()
            .is_some_and(|c| DRIVER_INPUT_ERRORS.contains(&c))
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
    /// Whether the refusal of its real-time settings was reported (once, not at each restart).
    realtime_reported: bool,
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
            realtime_reported: false,
        }
    }

    /// The full command line, for logs.
    pub fn command_line(&self) -> String {
        std::iter::once(self.exe.display().to_string())
            .chain(self.args.iter().cloned())
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Starts the process with `extra` arguments after its own (a restart's `--restore`).
    pub fn start_with(&mut self, extra: &[String]) -> std::io::Result<u32> {
        let mut cmd = Command::new(&self.exe);
        cmd.args(&self.args)
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::inherit())
            .stderr(Stdio::inherit());
        for var in crate::notify::NOTIFY_ENV {
            // Only the supervisor speaks to the service manager.
            cmd.env_remove(var);
        }
        if std::env::var_os("RUST_LOG").is_none() {
            // The stages log warnings and errors unless the user asks for more.
            cmd.env("RUST_LOG", "warn");
        }
        let realtime = &self.plan.realtime;
        let prepared = match realtime.is_empty() {
            true => None,
            false => Some(Arc::new(realtime.prepare()?)),
        };
        let in_child = prepared.clone();
        // SAFETY: only async-signal-safe calls between fork and exec: the child gets SIGTERM
        // when the supervisor dies (no orphans), and its own process group, so a terminal's
        // Ctrl-C reaches the supervisor, which shuts the stages down in order; then its CPU
        // affinity and SCHED_FIFO priority (system calls only, see `realtime`).
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                libc::setpgid(0, 0);
                if let Some(p) = &in_child {
                    p.apply_in_child();
                }
                Ok(())
            });
        }
        let child = cmd.spawn()?;
        drop(cmd);
        if let Some(p) = prepared.and_then(Arc::into_inner) {
            for warning in p.refusals(&self.plan.name, realtime) {
                if !self.realtime_reported {
                    eprintln!("ins: warning: {warning}");
                }
            }
            self.realtime_reported = true;
        }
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

    /// Checks for an exit and schedules the restart its policy asks for. `run_ending`: the data
    /// has ended, so nothing is restarted any more.
    pub fn poll(&mut self, run_ending: bool) -> Vec<ChildEvent> {
        let mut events = Vec::new();
        if let Some(child) = &mut self.child
            && let Ok(Some(status)) = child.try_wait()
        {
            self.child = None;
            let success = status.success();
            self.last_exit = Some(describe(status));
            self.last_success = Some(success);
            let wants = wants_restart(self.plan.restart, success, run_ending)
                && !repeats_on_restart(&self.plan.name, status);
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
        events
    }

    /// The backoff before the next restart, or None when the window's maximum is reached.
    fn next_backoff(&mut self) -> Option<Duration> {
        next_backoff(&self.plan, &mut self.restarts, Instant::now())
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

    /// Whether a pending restart is due at `now`.
    pub fn restart_due(&self, now: Instant) -> bool {
        self.child.is_none() && self.restart_at.is_some_and(|at| now >= at)
    }

    /// Restarts the process with `extra` arguments; on failure it is given up.
    pub fn restart(&mut self, extra: &[String]) -> Option<ChildEvent> {
        match self.start_with(extra) {
            Ok(pid) => {
                self.restart_count += 1;
                Some(ChildEvent::Restarted {
                    name: self.plan.name.clone(),
                    pid,
                })
            }
            Err(e) => {
                tracing::error!(stage = %self.plan.name, "restart failed: {e}");
                eprintln!("ins: stage {} could not be restarted: {e}", self.plan.name);
                self.restart_at = None;
                self.gave_up = true;
                None
            }
        }
    }
}

/// The backoff before a restart at `now`, given the earlier restarts (kept within the policy's
/// window, and appended to): `backoff_ms · 2^n` for the n-th restart in the window, or None
/// when the window's maximum is reached.
pub fn next_backoff(
    plan: &StagePlan,
    restarts: &mut VecDeque<Instant>,
    now: Instant,
) -> Option<Duration> {
    let window = Duration::from_secs_f64(plan.window_s);
    while restarts
        .front()
        .is_some_and(|t| now.duration_since(*t) > window)
    {
        restarts.pop_front();
    }
    if restarts.len() as u32 >= plan.max_restarts {
        return None;
    }
    let n = restarts.len() as u32;
    restarts.push_back(now);
    Some(Duration::from_millis(
        plan.backoff_ms.saturating_mul(1 << n.min(16)),
    ))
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

/// The supervised stages of a run, in start order.
pub struct Children {
    list: Vec<Supervised>,
}

impl Children {
    /// Starts `exe args first` for each stage, in order (`first`: arguments of this first start
    /// only, e.g. a resumed run's `--restore`); on a failure the ones started are shut down
    /// and the error names the stage and its command line.
    pub fn start(stages: Vec<(StagePlan, Vec<String>, Vec<String>)>) -> Result<Children, String> {
        let mut children = Children { list: Vec::new() };
        for (plan, args, first) in stages {
            let name = plan.name.clone();
            let mut c = Supervised::new(plan, args);
            tracing::debug!(stage = %name, "starting {} {}", c.command_line(), first.join(" "));
            if let Err(e) = c.start_with(&first) {
                let line = c.command_line();
                children.shutdown(Duration::from_secs(2));
                return Err(format!("cannot start stage {name} ({line}): {e}"));
            }
            children.list.push(c);
        }
        Ok(children)
    }

    /// The stages.
    pub fn iter(&self) -> impl Iterator<Item = &Supervised> {
        self.list.iter()
    }

    /// The stage named `name`.
    pub fn get(&self, name: &str) -> Option<&Supervised> {
        self.list.iter().find(|c| c.plan.name == name)
    }

    /// The stage named `name`, to restart it.
    pub fn get_mut(&mut self, name: &str) -> Option<&mut Supervised> {
        self.list.iter_mut().find(|c| c.plan.name == name)
    }

    /// The stages whose restart is due now.
    pub fn due_restarts(&self) -> Vec<String> {
        let now = Instant::now();
        self.list
            .iter()
            .filter(|c| c.restart_due(now))
            .map(|c| c.plan.name.clone())
            .collect()
    }

    /// Polls every stage for exits (restarts are the caller's, see [`Children::due_restarts`]).
    pub fn poll(&mut self, run_ending: bool) -> Vec<ChildEvent> {
        self.list
            .iter_mut()
            .flat_map(|c| c.poll(run_ending))
            .collect()
    }

    /// The names of the stages still running.
    pub fn running(&self) -> Vec<&str> {
        self.list
            .iter()
            .filter(|c| c.is_running())
            .map(|c| c.plan.name.as_str())
            .collect()
    }

    /// Shuts every stage down and reaps it (see [`shutdown`]).
    pub fn shutdown(&mut self, grace: Duration) {
        shutdown(&mut self.list, grace);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(max_restarts: u32, backoff_ms: u64) -> StagePlan {
        StagePlan {
            name: "navigation".into(),
            exe: PathBuf::from("/bin/true"),
            args: Vec::new(),
            restart: RestartPolicy::OnFailure,
            max_restarts,
            window_s: 10.0,
            backoff_ms,
            realtime: Default::default(),
        }
    }

    #[test]
    fn restart_policy() {
        use RestartPolicy::*;
        assert!(!wants_restart(Never, false, false));
        assert!(wants_restart(OnFailure, false, false));
        assert!(!wants_restart(OnFailure, true, false));
        assert!(wants_restart(Always, true, false));
        for p in [Never, OnFailure, Always] {
            assert!(!wants_restart(p, false, true), "{p:?} while the run ends");
        }
    }

    #[test]
    fn backoff_doubles_within_the_window_and_stops_at_the_maximum() {
        let p = plan(3, 100);
        let t0 = Instant::now();
        let mut r = VecDeque::new();
        let ms = |d: Option<Duration>| d.map(|d| d.as_millis());
        assert_eq!(ms(next_backoff(&p, &mut r, t0)), Some(100));
        assert_eq!(ms(next_backoff(&p, &mut r, t0)), Some(200));
        assert_eq!(ms(next_backoff(&p, &mut r, t0)), Some(400));
        assert_eq!(next_backoff(&p, &mut r, t0), None);
        // Past the window the count starts again.
        let later = t0 + Duration::from_secs(11);
        assert_eq!(ms(next_backoff(&p, &mut r, later)), Some(100));
    }
}
