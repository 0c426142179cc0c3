//! The driver's error report (`--error-report FILE`): when the driver stops on bad input (exit
//! statuses 10–29), a JSON object saying what is wrong, where, and how much of the input was
//! not read, so that the supervisor can end the run with that line and put it in the summary.
//!
//! ```json
//! {"status":12,"kind":"malformed line","message":"run.imu:90002: malformed line: …",
//!  "file":"run.imu","line":90002,"samples_published":89987,
//!  "unread":{"lines":94731,"bytes":1753412,"file_bytes":3418921}}
//! ```
//! `unread` counts the lines and bytes after the bad line (the bad line included), so a user
//! sees at once whether the rest of the file matters.

use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use super::DriverError;

/// What is left of a file after line `line` (1-based; that line included).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Unread {
    /// Lines from the bad one to the end.
    pub lines: u64,
    /// Bytes from the start of the bad line to the end.
    pub bytes: u64,
    /// Size of the whole file.
    pub file_bytes: u64,
}

/// Counts the lines and bytes of `path` from line `line` on. Reads the file once, in blocks.
pub fn unread_after(path: &Path, line: u64) -> std::io::Result<Unread> {
    let file = std::fs::File::open(path)?;
    let file_bytes = file.metadata()?.len();
    let mut reader = BufReader::with_capacity(1 << 16, file);
    let mut newlines = 0u64;
    // Skip the lines before the bad one.
    while newlines + 1 < line {
        let buf = reader.fill_buf()?;
        if buf.is_empty() {
            break;
        }
        let need = (line - 1 - newlines) as usize;
        let mut used = buf.len();
        let mut seen = 0usize;
        for (i, b) in buf.iter().enumerate() {
            if *b == b'\n' {
                seen += 1;
                if seen == need {
                    used = i + 1;
                    break;
                }
            }
        }
        newlines += seen as u64;
        reader.consume(used);
    }
    let mut rest = 0u64;
    let mut lines = 0u64;
    let mut last = b'\n';
    let mut block = vec![0u8; 1 << 16];
    loop {
        let n = reader.read(&mut block)?;
        if n == 0 {
            break;
        }
        lines += block[..n].iter().filter(|b| **b == b'\n').count() as u64;
        last = block[n - 1];
        rest += n as u64;
    }
    if rest > 0 && last != b'\n' {
        lines += 1;
    }
    Ok(Unread {
        lines,
        bytes: rest,
        file_bytes,
    })
}

/// The report of `error` as JSON, or `None` when it is not an input error.
pub fn report_json(error: &DriverError, samples_published: u64) -> Option<serde_json::Value> {
    let status = error.exit_code();
    if !(10..30).contains(&status) {
        return None;
    }
    let (kind, file, line) = match error {
        DriverError::Input(e) => (e.kind().name().to_string(), Some(e.file()), e.line()),
        DriverError::Sensor(_) => ("sensor output not usable".to_string(), None, None),
        DriverError::Gnss(e) => (
            format!("GNSS {}", e.kind().name()),
            Some(e.file()),
            e.line(),
        ),
        DriverError::Sim(_) => ("simulation parameters".to_string(), None, None),
        DriverError::Setup(_) => return None,
    };
    let unread = match (file, line) {
        (Some(f), Some(l)) => unread_after(Path::new(f), l).ok(),
        _ => None,
    };
    Some(serde_json::json!({
        "status": status,
        "kind": kind,
        "message": error.to_string(),
        "file": file,
        "line": line,
        "samples_published": samples_published,
        "unread": unread,
    }))
}

/// Writes the report of `error` to `path` (temporary file and rename), if it is an input
/// error. A failure to write is logged: the exit status still says what happened.
pub fn write(path: &Path, error: &DriverError, samples_published: u64) {
    let Some(json) = report_json(error, samples_published) else {
        return;
    };
    let tmp = path.with_extension("tmp");
    let written =
        std::fs::write(&tmp, json.to_string() + "\n").and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        tracing::warn!("writing the error report {}: {e}", path.display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unread_counts_the_bad_line_and_what_follows() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.txt");
        std::fs::write(&p, "a\nbb\nccc\ndddd\n").unwrap();
        let u = unread_after(&p, 3).unwrap();
        assert_eq!(u.lines, 2);
        assert_eq!(u.bytes, "ccc\ndddd\n".len() as u64);
        assert_eq!(u.file_bytes, 14);
        // No newline at the end: the last line still counts.
        std::fs::write(&p, "a\nbb\nccc").unwrap();
        assert_eq!(unread_after(&p, 2).unwrap().lines, 2);
        assert_eq!(unread_after(&p, 1).unwrap().bytes, 8);
        // A line beyond the end: nothing unread.
        assert_eq!(unread_after(&p, 10).unwrap().lines, 0);
    }
}
