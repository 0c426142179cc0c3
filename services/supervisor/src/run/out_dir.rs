//! The output folder of a run (`--out DIR`): created, proved writable and locked before
//! anything starts, so that a folder the run cannot write, or one another run writes, is
//! refused by name instead of failing (or interleaving) later.
//!
//! The lock is an exclusive `flock(2)` on `DIR/ins.lock`, taken without waiting and held for
//! the life of the process: the kernel releases it when the process ends, however it ends
//! (SIGKILL included), so a dead run never blocks its folder and `--resume DIR` takes it over.
//! The file holds the pid of the run holding it, for the message, and stays in the folder:
//! removing it would let two runs lock two different files of the same name.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::Path;

use super::RunFailure;

/// Name of the lock file in the output folder.
pub const LOCK_FILE: &str = "ins.lock";

/// The lock on an output folder; released when dropped or when the process ends.
#[derive(Debug)]
pub struct OutputLock {
    _file: File,
}

/// Creates `dir` if needed, checks that the run can write it and locks it for this process.
pub fn prepare_output(dir: &Path) -> Result<OutputLock, RunFailure> {
    let refuse =
        |what: String| RunFailure::Setup(format!("output folder {}: {what}", dir.display()));
    std::fs::create_dir_all(dir).map_err(|e| refuse(format!("cannot create it: {e}")))?;
    if !dir.is_dir() {
        return Err(refuse("is not a folder".into()));
    }
    let path = dir.join(LOCK_FILE);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| refuse(format!("not writable (creating {LOCK_FILE}: {e})")))?;
    // SAFETY: flock(2) on the descriptor of a file this function owns.
    let locked = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if locked != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            let mut text = String::new();
            let _ = file.read_to_string(&mut text);
            let holder = match text.trim().parse::<u32>() {
                Ok(pid) => format!("pid {pid}"),
                Err(_) => "another process".to_string(),
            };
            return Err(refuse(format!(
                "in use by another run ({holder} holds {}); give another --out, or wait until \
                 that run has ended",
                path.display()
            )));
        }
        return Err(refuse(format!("cannot lock {LOCK_FILE}: {e}")));
    }
    // Writing the pid proves the folder writable too (a full disk, a read-only mount).
    let stamp = file
        .set_len(0)
        .and_then(|()| file.rewind())
        .and_then(|()| writeln!(file, "{}", std::process::id()))
        .and_then(|()| file.sync_data());
    stamp.map_err(|e| refuse(format!("not writable (writing {LOCK_FILE}: {e})")))?;
    Ok(OutputLock { _file: file })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_locked_folder_is_refused_naming_the_holder_until_the_lock_goes() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let first = prepare_output(&out).unwrap();
        // flock locks belong to the open file: a second open in this process conflicts too.
        let e = prepare_output(&out).unwrap_err().to_string();
        assert!(e.contains(&out.display().to_string()), "{e}");
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(first);
        prepare_output(&out).unwrap();
    }

    #[test]
    fn a_folder_that_cannot_be_created_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a-file");
        std::fs::write(&file, "x").unwrap();
        let out = file.join("out");
        let e = prepare_output(&out).unwrap_err().to_string();
        assert!(
            e.contains(&out.display().to_string()) && e.contains("cannot create it"),
            "{e}"
        );
    }
}
