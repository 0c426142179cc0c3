//! NMEA file (or any byte stream) reader over [`NmeaParser`].

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufRead, BufReader, ErrorKind};
use std::path::Path;

use super::{NmeaParser, NmeaStats};
use crate::config::GnssConfig;
use crate::error::GnssError;
use crate::fix::GnssFix;

/// Streaming reader of an NMEA file: an iterator of `Result<GnssFix, GnssError>` (see
/// [`crate::nmea`]). It reads the input in blocks and feeds them to an [`NmeaParser`], so a
/// file is never held whole. After an error it goes on, except after a read error, which
/// ends it.
pub struct NmeaReader<R> {
    reader: R,
    parser: NmeaParser,
    queue: VecDeque<Result<GnssFix, GnssError>>,
    scratch: Vec<Result<GnssFix, GnssError>>,
    done: bool,
}

impl NmeaReader<BufReader<File>> {
    /// Open `path`.
    pub fn open(path: impl AsRef<Path>, config: GnssConfig) -> Result<Self, GnssError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| GnssError::Io {
            file: name.clone(),
            line: None,
            source,
        })?;
        Ok(Self::from_reader(
            BufReader::with_capacity(1 << 16, file),
            name,
            config,
        ))
    }
}

impl<R: BufRead> NmeaReader<R> {
    /// Read from `reader`; `name` is used in messages.
    pub fn from_reader(reader: R, name: impl Into<String>, config: GnssConfig) -> Self {
        Self {
            reader,
            parser: NmeaParser::new(name, config),
            queue: VecDeque::new(),
            scratch: Vec::new(),
            done: false,
        }
    }

    /// What was seen so far (bad checksums, lines that are not NMEA, …).
    pub fn stats(&self) -> &NmeaStats {
        self.parser.stats()
    }

    /// The input name used in messages.
    pub fn file_name(&self) -> &str {
        self.parser.name()
    }

    /// Read one block into the parser; false at the end of input (or after a read error).
    fn fill(&mut self) -> bool {
        let buf = match self.reader.fill_buf() {
            Ok(buf) => buf,
            Err(e) if e.kind() == ErrorKind::Interrupted => return true,
            Err(source) => {
                self.queue.push_back(Err(GnssError::Io {
                    file: self.parser.name().to_string(),
                    line: Some(self.parser.line() + 1),
                    source,
                }));
                return false;
            }
        };
        if buf.is_empty() {
            self.queue.extend(self.parser.finish());
            return false;
        }
        let n = buf.len();
        self.parser.push_into(buf, &mut self.scratch);
        self.reader.consume(n);
        self.queue.extend(self.scratch.drain(..));
        true
    }
}

impl<R: BufRead> Iterator for NmeaReader<R> {
    type Item = Result<GnssFix, GnssError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(item) = self.queue.pop_front() {
                return Some(item);
            }
            if self.done {
                return None;
            }
            if !self.fill() {
                self.done = true;
            }
        }
    }
}

impl<R: BufRead> std::iter::FusedIterator for NmeaReader<R> {}
