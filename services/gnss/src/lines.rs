//! Line reading with 1-based numbers and a length bound: a line longer than the bound is
//! consumed to its end without being held, and reported as too long.

use std::io::{BufRead, ErrorKind};

use crate::error::GnssError;

/// Longest line kept \[bytes\] (an RTKLIB `.pos` line with velocities is about 250 bytes).
pub const MAX_LINE_BYTES: usize = 4096;

/// What [`BoundedLines::next_line`] read.
pub(crate) enum Line {
    /// A line (trimmed of surrounding whitespace, invalid UTF-8 replaced by U+FFFD) is in
    /// [`BoundedLines::text`].
    Text(u64),
    /// A line longer than [`MAX_LINE_BYTES`], of this many bytes, was skipped.
    TooLong(u64, u64),
}

pub(crate) struct BoundedLines<R> {
    reader: R,
    file: String,
    line_no: u64,
    bytes: Vec<u8>,
    pub(crate) text: String,
}

impl<R: BufRead> BoundedLines<R> {
    pub(crate) fn new(reader: R, file: String) -> Self {
        Self {
            reader,
            file,
            line_no: 0,
            bytes: Vec::with_capacity(256),
            text: String::with_capacity(256),
        }
    }

    pub(crate) fn file(&self) -> &str {
        &self.file
    }

    /// Number of the last line read.
    pub(crate) fn last_line(&self) -> u64 {
        self.line_no
    }

    /// The next physical line; `None` at the end of the input.
    pub(crate) fn next_line(&mut self) -> Result<Option<Line>, GnssError> {
        self.bytes.clear();
        let mut total: u64 = 0;
        let mut too_long = false;
        loop {
            let buf = match self.reader.fill_buf() {
                Ok(buf) => buf,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(source) => {
                    return Err(GnssError::Io {
                        file: self.file.clone(),
                        line: Some(self.line_no + 1),
                        source,
                    });
                }
            };
            if buf.is_empty() {
                if total == 0 {
                    return Ok(None);
                }
                break;
            }
            let (n, end) = match buf.iter().position(|&b| b == b'\n') {
                Some(i) => (i + 1, true),
                None => (buf.len(), false),
            };
            if !too_long {
                if self.bytes.len() + n <= MAX_LINE_BYTES + 2 {
                    self.bytes.extend_from_slice(&buf[..n]);
                } else {
                    too_long = true;
                    self.bytes.clear();
                }
            }
            self.reader.consume(n);
            total += n as u64;
            if end {
                break;
            }
        }
        self.line_no += 1;
        if too_long {
            return Ok(Some(Line::TooLong(self.line_no, total)));
        }
        let s = String::from_utf8_lossy(&self.bytes);
        self.text.clear();
        self.text.push_str(s.trim());
        Ok(Some(Line::Text(self.line_no)))
    }
}

/// The error of a line over the bound.
pub(crate) fn too_long(file: &str, line: u64, bytes: u64) -> GnssError {
    GnssError::Malformed {
        file: file.to_string(),
        line,
        field: "line".into(),
        problem: format!("{bytes} bytes, longer than the limit of {MAX_LINE_BYTES}"),
    }
}
