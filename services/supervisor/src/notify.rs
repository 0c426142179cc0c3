//! systemd service notifications of `ins run` (`sd_notify(3)`), through the `sd-notify` crate.
//!
//! When `NOTIFY_SOCKET` is set (a `Type=notify` unit), the supervisor tells the service manager:
//!
//! - `READY=1` once every stage has reported ready in its heartbeat (sent once);
//! - `STATUS=mode …; health …` with `READY=1` and whenever the mode in force changes (shown by
//!   `systemctl status`);
//! - `WATCHDOG=1` every half of `WATCHDOG_USEC` (`WatchdogSec=`), but only while the health is
//!   ok: no fault in the run, and a health status from `ins-health` no older than the stale
//!   limit whose level is ok or degraded (degraded, e.g. a stage being restarted, is the
//!   supervisor's own business; systemd restarting the whole service would not help). A run
//!   that faults, or whose health stage or own event loop stops, stops petting the watchdog,
//!   and systemd restarts the service;
//! - `STOPPING=1` when the run shuts down.
//!
//! [`NotifyPlan`] decides what to send and when, from what the event loop knows (pure, tested
//! without a socket); [`Notifier`] sends it. Without `NOTIFY_SOCKET` nothing is sent.

use std::time::{Duration, Instant};

use sd_notify::NotifyState;

/// One notification.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Message {
    /// `READY=1`.
    Ready,
    /// `STATUS=…`.
    Status(String),
    /// `WATCHDOG=1`.
    Watchdog,
    /// `STOPPING=1`.
    Stopping,
}

/// What the event loop knows at one wake-up.
#[derive(Debug, Clone, Copy)]
pub struct Observed<'a> {
    /// Every stage has reported ready (or is past that).
    pub all_ready: bool,
    /// The mode in force (`coarse_leveling`, …, `navigate`, `fault`).
    pub mode: &'a str,
    /// The run has a fault.
    pub faulted: bool,
}

/// Decides the notifications; see the module documentation.
#[derive(Debug, Clone)]
pub struct NotifyPlan {
    /// Period of `WATCHDOG=1` (half of `WATCHDOG_USEC`), if the watchdog is enabled.
    watchdog_period: Option<Duration>,
    /// A health status older than this does not count.
    health_fresh_for: Duration,
    ready_sent: bool,
    last_mode: Option<String>,
    /// Modes entered since the last tick, in order (a fast replay passes several at once).
    entered: Vec<&'static str>,
    last_pet: Option<Instant>,
    /// The last health level and when it came.
    health: Option<(u32, Instant)>,
    stopping_sent: bool,
}

impl NotifyPlan {
    /// A plan with the watchdog's `WATCHDOG_USEC` (None: no watchdog); a health status older
    /// than `health_fresh_for` makes the health not ok.
    pub fn new(watchdog_usec: Option<u64>, health_fresh_for: Duration) -> Self {
        NotifyPlan {
            watchdog_period: watchdog_usec
                .filter(|u| *u > 0)
                .map(|u| Duration::from_micros(u / 2)),
            health_fresh_for,
            ready_sent: false,
            last_mode: None,
            entered: Vec::new(),
            last_pet: None,
            health: None,
            stopping_sent: false,
        }
    }

    /// A health status of `level` (`HEALTH_*`) arrived at `at`.
    pub fn on_health(&mut self, level: u32, at: Instant) {
        self.health = Some((level, at));
    }

    /// The run entered `mode` (told at the next tick, even if it has been left by then).
    pub fn on_mode(&mut self, mode: &'static str) {
        self.entered.push(mode);
    }

    /// Whether the health is ok at `now` (see the module documentation).
    pub fn health_ok(&self, now: Instant, faulted: bool) -> bool {
        !faulted
            && self.health.is_some_and(|(level, at)| {
                level != ins_messages::HEALTH_FAULT
                    && now.saturating_duration_since(at) <= self.health_fresh_for
            })
    }

    fn health_word(&self, now: Instant, faulted: bool) -> &'static str {
        match self.health {
            _ if faulted => "fault",
            Some((ins_messages::HEALTH_OK, _)) if self.health_ok(now, faulted) => "ok",
            Some(_) if self.health_ok(now, faulted) => "degraded",
            Some(_) => "not ok",
            None => "not reported yet",
        }
    }

    /// The notifications due at `now`.
    pub fn tick(&mut self, now: Instant, seen: Observed<'_>) -> Vec<Message> {
        let mut out = Vec::new();
        if self.stopping_sent {
            return out;
        }
        if seen.all_ready && !self.ready_sent {
            self.ready_sent = true;
            out.push(Message::Ready);
        }
        // The mode from READY=1 on (before it, systemd shows the unit as starting): every
        // mode entered since the last tick, then the one in force.
        if self.ready_sent {
            let entered = std::mem::take(&mut self.entered);
            for mode in entered.into_iter().chain([seen.mode]) {
                if self.last_mode.as_deref() != Some(mode) {
                    self.last_mode = Some(mode.to_string());
                    out.push(Message::Status(format!(
                        "mode {mode}; health {}",
                        self.health_word(now, seen.faulted)
                    )));
                }
            }
        }
        if let Some(period) = self.watchdog_period
            && self.ready_sent
            && self.health_ok(now, seen.faulted)
            && self
                .last_pet
                .is_none_or(|t| now.saturating_duration_since(t) >= period)
        {
            self.last_pet = Some(now);
            out.push(Message::Watchdog);
        }
        out
    }

    /// The notification of the shutdown (once).
    pub fn stopping(&mut self) -> Vec<Message> {
        if std::mem::replace(&mut self.stopping_sent, true) {
            Vec::new()
        } else {
            vec![Message::Stopping]
        }
    }
}

/// `WATCHDOG_USEC` when the watchdog is meant for this process (`WATCHDOG_PID` unset or ours),
/// as `sd_watchdog_enabled(3)` reads it.
pub fn watchdog_usec_from_env() -> Option<u64> {
    let usec = std::env::var("WATCHDOG_USEC").ok()?.trim().parse().ok()?;
    match std::env::var("WATCHDOG_PID") {
        Ok(pid) if pid.trim().parse::<u32>().ok() != Some(std::process::id()) => None,
        _ => Some(usec),
    }
}

/// The environment variables of the notification protocol, which the stage processes must not
/// inherit (only the supervisor speaks to the service manager).
pub const NOTIFY_ENV: [&str; 3] = ["NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"];

/// Sends what [`NotifyPlan`] decides, when `NOTIFY_SOCKET` is set.
#[derive(Debug)]
pub struct Notifier {
    plan: NotifyPlan,
    enabled: bool,
    /// Whether a failed send was reported (once).
    failed: bool,
}

impl Notifier {
    /// From the environment; `health_fresh_for` as for [`NotifyPlan::new`].
    pub fn from_env(health_fresh_for: Duration) -> Self {
        let enabled = std::env::var_os("NOTIFY_SOCKET").is_some_and(|s| !s.is_empty());
        let usec = if enabled {
            watchdog_usec_from_env()
        } else {
            None
        };
        if enabled {
            tracing::info!(
                watchdog_usec = usec,
                "systemd notifications on (NOTIFY_SOCKET is set)"
            );
        }
        Notifier {
            plan: NotifyPlan::new(usec, health_fresh_for),
            enabled,
            failed: false,
        }
    }

    /// The run entered `mode`.
    pub fn on_mode(&mut self, mode: &'static str) {
        self.plan.on_mode(mode);
    }

    /// A health status arrived.
    pub fn on_health(&mut self, level: u32) {
        self.plan.on_health(level, Instant::now());
    }

    /// Sends what is due now.
    pub fn tick(&mut self, seen: Observed<'_>) {
        if self.enabled {
            let due = self.plan.tick(Instant::now(), seen);
            self.send(&due);
        }
    }

    /// Sends `STOPPING=1`.
    pub fn stopping(&mut self) {
        if self.enabled {
            let due = self.plan.stopping();
            self.send(&due);
        }
    }

    fn send(&mut self, messages: &[Message]) {
        for m in messages {
            let state = match m {
                Message::Ready => NotifyState::Ready,
                Message::Status(s) => NotifyState::Status(s),
                Message::Watchdog => NotifyState::Watchdog,
                Message::Stopping => NotifyState::Stopping,
            };
            if let Err(e) = sd_notify::notify(false, &[state])
                && !std::mem::replace(&mut self.failed, true)
            {
                eprintln!("ins: warning: cannot notify systemd (NOTIFY_SOCKET): {e}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::{HEALTH_DEGRADED, HEALTH_FAULT, HEALTH_OK};

    const FRESH: Duration = Duration::from_millis(1500);

    fn seen(all_ready: bool, mode: &str) -> Observed<'_> {
        Observed {
            all_ready,
            mode,
            faulted: false,
        }
    }

    #[test]
    fn ready_once_status_on_every_mode_change() {
        let t0 = Instant::now();
        let mut p = NotifyPlan::new(None, FRESH);
        assert!(p.tick(t0, seen(false, "coarse_leveling")).is_empty());
        assert_eq!(
            p.tick(t0, seen(true, "coarse_leveling")),
            vec![
                Message::Ready,
                Message::Status("mode coarse_leveling; health not reported yet".into())
            ]
        );
        p.on_health(HEALTH_OK, t0);
        assert!(p.tick(t0, seen(true, "coarse_leveling")).is_empty());
        assert_eq!(
            p.tick(t0, seen(true, "fine_leveling")),
            vec![Message::Status("mode fine_leveling; health ok".into())]
        );
        // Modes passed between two ticks are told all the same, in order.
        p.on_mode("gyrocompassing");
        p.on_mode("navigate");
        assert_eq!(
            p.tick(t0, seen(true, "navigate")),
            vec![
                Message::Status("mode gyrocompassing; health ok".into()),
                Message::Status("mode navigate; health ok".into())
            ]
        );
        // Without WATCHDOG_USEC no watchdog message, ever.
        let later = t0 + Duration::from_secs(100);
        assert!(p.tick(later, seen(true, "navigate")).is_empty());
        assert_eq!(p.stopping(), vec![Message::Stopping]);
        assert!(p.stopping().is_empty());
        assert!(p.tick(later, seen(true, "navigate")).is_empty());
    }

    #[test]
    fn the_watchdog_is_petted_at_half_its_period_only_while_health_is_ok() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        // WatchdogSec=2: WATCHDOG_USEC=2000000, petted every second.
        let mut p = NotifyPlan::new(Some(2_000_000), FRESH);
        // Not before READY=1, not without a health status.
        p.on_health(HEALTH_OK, t0);
        assert!(p.tick(t0, seen(false, "navigate")).is_empty());
        p.health = None;
        assert!(
            !p.tick(t0, seen(true, "navigate"))
                .contains(&Message::Watchdog)
        );
        p.on_health(HEALTH_OK, ms(10));
        assert_eq!(
            p.tick(ms(10), seen(true, "navigate")),
            vec![Message::Watchdog]
        );
        p.on_health(HEALTH_DEGRADED, ms(900));
        assert!(p.tick(ms(999), seen(true, "navigate")).is_empty());
        // Degraded still counts as ok.
        assert_eq!(
            p.tick(ms(1010), seen(true, "navigate")),
            vec![Message::Watchdog]
        );
        // A stale health status (the health stage stopped) stops it…
        assert!(p.tick(ms(2500), seen(true, "navigate")).is_empty());
        // …and so does a fault, reported or the run's own.
        p.on_health(HEALTH_FAULT, ms(2600));
        assert!(p.tick(ms(2600), seen(true, "navigate")).is_empty());
        p.on_health(HEALTH_OK, ms(2700));
        let faulted = Observed {
            faulted: true,
            ..seen(true, "fault")
        };
        assert_eq!(
            p.tick(ms(2700), faulted),
            vec![Message::Status("mode fault; health fault".into())]
        );
    }

    #[test]
    fn the_watchdog_is_for_this_process_only() {
        // SAFETY: the only test of this binary touching these variables; read back at once.
        // (Test binaries run tests on threads, but no other test reads WATCHDOG_*.)
        unsafe {
            std::env::set_var("WATCHDOG_USEC", "3000000");
            std::env::remove_var("WATCHDOG_PID");
        }
        assert_eq!(watchdog_usec_from_env(), Some(3_000_000));
        unsafe { std::env::set_var("WATCHDOG_PID", std::process::id().to_string()) };
        assert_eq!(watchdog_usec_from_env(), Some(3_000_000));
        unsafe { std::env::set_var("WATCHDOG_PID", "1") };
        assert_eq!(watchdog_usec_from_env(), None);
        unsafe {
            std::env::remove_var("WATCHDOG_USEC");
            std::env::remove_var("WATCHDOG_PID");
        }
        assert_eq!(watchdog_usec_from_env(), None);
    }
}
