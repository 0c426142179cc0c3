//! A child process whose stderr is kept in a file, for tests that check what a run says: its
//! waits are bounded, and it is killed and reaped when dropped, also when a test fails.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

pub struct Captured {
    name: String,
    child: Option<Child>,
    stderr: PathBuf,
    _dir: tempfile::TempDir,
}

impl Captured {
    /// Spawns `cmd` with stdout discarded and stderr written to a file.
    pub fn spawn(name: &str, mut cmd: Command) -> Captured {
        let dir = tempfile::tempdir().unwrap();
        let stderr = dir.path().join("stderr");
        let file = std::fs::File::create(&stderr).unwrap();
        cmd.stdout(Stdio::null()).stderr(file);
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Captured {
            name: name.to_string(),
            child: Some(child),
            stderr,
            _dir: dir,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// What the process wrote to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Waits up to `timeout` for the exit; its status and stderr. Kills it and panics on
    /// timeout.
    pub fn wait(&mut self, timeout: Duration) -> (ExitStatus, String) {
        let child = self.child.as_mut().expect("running child");
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                self.child = None;
                return (status, self.stderr());
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                self.child = None;
                panic!(
                    "{} did not exit within {timeout:?}; stderr: {}",
                    self.name,
                    self.stderr()
                );
            }
            // Bounded poll of the exit status.
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Captured {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits (bounded poll) until `path` exists; panics naming it after `timeout`.
pub fn wait_for_file(path: &std::path::Path, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while !path.exists() {
        assert!(
            Instant::now() < deadline,
            "{} did not appear within {timeout:?}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (bounded poll) until `path` holds at least `bytes`; panics naming it after `timeout`.
pub fn wait_for_size(path: &std::path::Path, bytes: u64, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while std::fs::metadata(path).map_or(0, |m| m.len()) < bytes {
        assert!(
            Instant::now() < deadline,
            "{} did not reach {bytes} bytes within {timeout:?}",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
