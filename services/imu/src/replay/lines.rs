//! Line reading with 1-based numbers, comment skipping and a look-ahead buffer.

use std::collections::VecDeque;
use std::io::{BufRead, Read};

use crate::error::ReplayError;

/// The longest line the text readers take, in bytes, its line end included: a longer one is an
/// error ([`ReplayError::Io`], which stops the reading under either policy), so a reader never
/// holds more than about this much of a file.
pub const MAX_LINE_BYTES: usize = 1 << 20;

pub(crate) struct Lines<R> {
    reader: R,
    file: String,
    line_no: u64,
    /// Bytes consumed from the reader so far.
    pub(crate) bytes_read: u64,
    bytes: Vec<u8>,
    /// Current data line (after `next_data`).
    pub(crate) text: String,
    pushed_back: VecDeque<(u64, String)>,
    comment: &'static [char],
}

impl<R: BufRead> Lines<R> {
    pub(crate) fn new(reader: R, file: String, comment: &'static [char]) -> Self {
        Self {
            reader,
            file,
            line_no: 0,
            bytes_read: 0,
            bytes: Vec::with_capacity(256),
            text: String::with_capacity(256),
            pushed_back: VecDeque::new(),
            comment,
        }
    }

    pub(crate) fn file(&self) -> &str {
        &self.file
    }

    /// Number of the last physical line read from the file.
    pub(crate) fn last_line(&self) -> u64 {
        self.line_no
    }

    /// Next line that is neither blank nor a comment, into `self.text`; its line number.
    pub(crate) fn next_data(&mut self) -> Result<Option<u64>, ReplayError> {
        if let Some((no, text)) = self.pushed_back.pop_front() {
            self.text = text;
            return Ok(Some(no));
        }
        loop {
            self.bytes.clear();
            // At most MAX_LINE_BYTES: a file without line ends (a binary file given by mistake)
            // would otherwise be read into memory whole as one line.
            let n = (&mut self.reader)
                .take(MAX_LINE_BYTES as u64)
                .read_until(b'\n', &mut self.bytes)
                .map_err(|source| ReplayError::Io {
                    file: self.file.clone(),
                    line: Some(self.line_no + 1),
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.bytes_read += n as u64;
            self.line_no += 1;
            if n == MAX_LINE_BYTES && self.bytes.last() != Some(&b'\n') {
                return Err(ReplayError::Io {
                    file: self.file.clone(),
                    line: Some(self.line_no),
                    source: std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        format!(
                            "line longer than {MAX_LINE_BYTES} bytes (not a text file of this format?)"
                        ),
                    ),
                });
            }
            // Invalid UTF-8 becomes U+FFFD, which then fails number parsing: reported, not lost.
            let s = String::from_utf8_lossy(&self.bytes);
            let trimmed = s.trim();
            if trimmed.is_empty() || trimmed.starts_with(self.comment) {
                continue;
            }
            self.text.clear();
            self.text.push_str(trimmed);
            return Ok(Some(self.line_no));
        }
    }

    /// Put a line back; it is returned again, in push order, before any new line.
    pub(crate) fn push_back(&mut self, no: u64, text: String) {
        self.pushed_back.push_back((no, text));
    }

    /// Reads a CSV header line and finds the `wanted` columns in it (in any order, extra
    /// columns allowed; names trimmed, and lower-cased first if `lowercase`). Returns their
    /// indices and the number of fields a data line needs to hold all of them.
    pub(crate) fn csv_header<const N: usize>(
        &mut self,
        wanted: [&str; N],
        lowercase: bool,
    ) -> Result<([usize; N], usize), ReplayError> {
        let header_error = |lines: &Self, line: u64, problem: String| ReplayError::Header {
            file: lines.file().to_string(),
            line,
            problem,
        };
        let Some(line) = self.next_data()? else {
            return Err(header_error(
                self,
                self.last_line(),
                format!("no header line `{}`", wanted.join(",")),
            ));
        };
        let names: Vec<String> = self
            .text
            .split(',')
            .map(|s| {
                let s = s.trim();
                if lowercase {
                    s.to_ascii_lowercase()
                } else {
                    s.to_string()
                }
            })
            .collect();
        let mut columns = [0usize; N];
        for (slot, wanted_name) in columns.iter_mut().zip(wanted) {
            *slot = names.iter().position(|n| n == wanted_name).ok_or_else(|| {
                header_error(
                    self,
                    line,
                    format!(
                        "column `{wanted_name}` missing (expected a header `{}`)",
                        wanted.join(",")
                    ),
                )
            })?;
        }
        let min_fields = columns.iter().max().map_or(0, |m| m + 1);
        Ok((columns, min_fields))
    }
}
