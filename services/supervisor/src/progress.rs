//! Progress bars on a terminal (`ins run`, `ins soak`, `ins bench`): samples or steps, rate,
//! ETA and the current mode. Nothing is drawn when stderr is not a terminal. While a bar is
//! shown, log lines and the supervisor's messages go through it (above the bar), so they do
//! not tear it.

use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The bar being shown, for the log writer and [`say_line`].
static ACTIVE: Mutex<Option<ProgressBar>> = Mutex::new(None);

fn active() -> Option<ProgressBar> {
    ACTIVE.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// Prints a line on stderr, above the bar if one is shown.
pub fn say_line(line: &str) {
    match active() {
        Some(bar) => bar.println(line),
        None => eprintln!("{line}"),
    }
}

/// `eprintln!` that does not tear a progress bar.
#[macro_export]
macro_rules! say {
    ($($t:tt)*) => {
        $crate::progress::say_line(&format!($($t)*))
    };
}

/// A progress bar, hidden unless stderr is a terminal.
pub struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar of `total` units (`None`: unknown, no ETA), named `unit` ("samples", "runs").
    pub fn new(total: Option<u64>, unit: &str) -> Progress {
        if !std::io::stderr().is_terminal() {
            return Progress { bar: None };
        }
        let bar = ProgressBar::with_draw_target(total, ProgressDrawTarget::stderr_with_hz(5));
        let template = match total {
            Some(_) => format!(
                "{{spinner}} [{{elapsed_precise}}] {{wide_bar}} {{pos}}/{{len}} {unit} \
                 {{per_sec}} ETA {{eta}} {{msg}}"
            ),
            None => format!("{{spinner}} [{{elapsed_precise}}] {{pos}} {unit} {{per_sec}} {{msg}}"),
        };
        if let Ok(style) = ProgressStyle::with_template(&template) {
            bar.set_style(style);
        }
        bar.enable_steady_tick(Duration::from_millis(200));
        *ACTIVE.lock().unwrap_or_else(|p| p.into_inner()) = Some(bar.clone());
        Progress { bar: Some(bar) }
    }

    /// Whether a bar is drawn.
    pub fn shown(&self) -> bool {
        self.bar.is_some()
    }

    /// Sets the position.
    pub fn set(&self, pos: u64) {
        if let Some(b) = &self.bar {
            b.set_position(pos);
        }
    }

    /// Advances by one.
    pub fn inc(&self) {
        if let Some(b) = &self.bar {
            b.inc(1);
        }
    }

    /// Sets the text after the figures (the mode, the step).
    pub fn message(&self, m: &str) {
        if let Some(b) = &self.bar {
            b.set_message(m.to_string());
        }
    }

    /// Removes the bar.
    pub fn finish(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
            *ACTIVE.lock().unwrap_or_else(|p| p.into_inner()) = None;
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The log writer: stderr, suspended around the bar while one is shown.
#[derive(Debug, Clone, Copy, Default)]
pub struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match active() {
            Some(bar) => bar
                .suspend(|| std::io::stderr().write_all(buf))
                .map(|()| buf.len()),
            None => std::io::stderr().write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LogWriter {
    type Writer = LogWriter;
    fn make_writer(&'a self) -> Self::Writer {
        LogWriter
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_bar_without_a_terminal() {
        // The test harness captures stderr: it is not a terminal.
        if std::io::stderr().is_terminal() {
            return;
        }
        let p = Progress::new(Some(10), "samples");
        assert!(!p.shown());
        p.set(5);
        assert!(active().is_none());
    }
}
