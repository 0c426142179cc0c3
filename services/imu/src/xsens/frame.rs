//! Framing of the Xsens byte stream: find a frame, check its length and checksum, and on
//! anything wrong resynchronize on the next preamble, counting what was skipped.
//!
//! A frame is `0xFA` (preamble), the bus id, the message id, a length byte (`0xFF`: a 2-byte
//! big-endian extended length follows), the data, and a checksum byte such that the sum of
//! every byte after the preamble, the checksum included, is 0 mod 256.

use super::{BUS_ID, Counters, MAX_DATA_LEN, MID_MTDATA2, PREAMBLE};

/// A complete, checked frame taken from the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    /// The message id (`0x36` for MTData2).
    pub mid: u8,
    /// The data between the length field(s) and the checksum.
    pub data: &'a [u8],
}

/// What [`FrameReader::scan`] found at the start of the buffer.
enum Scan {
    /// A checked frame of `len` bytes at the start (header and checksum included): message id,
    /// data range.
    Frame {
        len: usize,
        mid: u8,
        data: std::ops::Range<usize>,
    },
    /// The first byte cannot start a frame (not a preamble, a bad length or checksum): skip it.
    Skip { checksum_error: bool },
    /// A frame may start here but is not complete yet.
    Incomplete,
}

/// Splits a byte stream into frames; bytes may arrive in pieces of any size (a frame split
/// across reads is put together; several frames in one read are all found).
#[derive(Debug, Default)]
pub struct FrameReader {
    buf: Vec<u8>,
    /// Start of the unread bytes in `buf`.
    start: usize,
    /// Bytes are being skipped (one resynchronization in progress).
    skipping: bool,
    /// The input ended ([`FrameReader::finish`]): an incomplete frame will never complete, so
    /// its preamble is skipped and the bytes after it are searched for frames.
    finished: bool,
    /// The framing counters (`frames` and `gaps` are the decoder's).
    counters: Counters,
}

impl FrameReader {
    /// A reader with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends bytes read from the port.
    pub fn push(&mut self, bytes: &[u8]) {
        if std::mem::take(&mut self.finished) {
            // What the ended input left is not continued by the new bytes.
            let n = self.pending();
            if n > 0 {
                self.skip(n, false);
                self.start = self.buf.len();
            }
        }
        if self.start > 0 && self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        } else if self.start > 64 * 1024 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The framing counters so far: checksum errors, resynchronizations, bytes skipped, other
    /// messages (`frames` and `gaps` are counted by the decoder).
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Adds a predecessor's framing counters (a restarted driver).
    pub fn add_counters(&mut self, c: &Counters) {
        self.counters.checksum_errors += c.checksum_errors;
        self.counters.resyncs += c.resyncs;
        self.counters.bytes_skipped += c.bytes_skipped;
        self.counters.other_messages += c.other_messages;
    }

    /// Bytes held that are not yet a complete frame.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    /// The input ended: an incomplete frame held is given up. The next [`Self::next_frame`]
    /// calls look for complete frames after its preamble (a damaged length byte can claim the
    /// frames behind it) and count the rest as skipped; so does the next [`Self::push`].
    pub fn finish(&mut self) {
        self.finished = true;
    }

    fn skip(&mut self, n: usize, checksum_error: bool) {
        if checksum_error {
            self.counters.checksum_errors += 1;
        }
        if !self.skipping {
            self.skipping = true;
            self.counters.resyncs += 1;
        }
        self.counters.bytes_skipped += n as u64;
    }

    /// The next complete, checked frame, or `None` until more bytes arrive.
    pub fn next_frame(&mut self) -> Option<Frame<'_>> {
        loop {
            let rest = &self.buf[self.start..];
            if rest.is_empty() {
                return None;
            }
            // Garbage up to the next preamble is skipped at once.
            let p = rest
                .iter()
                .position(|&b| b == PREAMBLE)
                .unwrap_or(rest.len());
            if p > 0 {
                self.skip(p, false);
                self.start += p;
                continue;
            }
            match scan(rest) {
                Scan::Incomplete if !self.finished => return None,
                Scan::Incomplete => {
                    // A frame whose length ran past the end (a damaged length byte) may hide
                    // complete frames: look after its preamble.
                    self.skip(1, false);
                    self.start += 1;
                }
                Scan::Skip { checksum_error } => {
                    self.skip(1, checksum_error);
                    self.start += 1;
                }
                Scan::Frame { len, mid, data } => {
                    let at = self.start;
                    self.start += len;
                    self.skipping = false;
                    if mid != MID_MTDATA2 {
                        self.counters.other_messages += 1;
                    }
                    return Some(Frame {
                        mid,
                        data: &self.buf[at + data.start..at + data.end],
                    });
                }
            }
        }
    }
}

/// Looks at a buffer starting with a preamble.
fn scan(b: &[u8]) -> Scan {
    if b.len() < 4 {
        return Scan::Incomplete;
    }
    if b[1] != BUS_ID {
        return Scan::Skip {
            checksum_error: false,
        };
    }
    let (len, header) = if b[3] == 0xFF {
        if b.len() < 6 {
            return Scan::Incomplete;
        }
        (u16::from_be_bytes([b[4], b[5]]) as usize, 6)
    } else {
        (b[3] as usize, 4)
    };
    if len > MAX_DATA_LEN {
        return Scan::Skip {
            checksum_error: false,
        };
    }
    let total = header + len + 1;
    if b.len() < total {
        return Scan::Incomplete;
    }
    let sum = b[1..total].iter().fold(0u8, |s, &x| s.wrapping_add(x));
    if sum != 0 {
        return Scan::Skip {
            checksum_error: true,
        };
    }
    Scan::Frame {
        len: total,
        mid: b[2],
        data: header..header + len,
    }
}

/// The checksum byte of a frame whose bytes after the preamble (bus id to the last data
/// byte) are `body`.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter()
        .fold(0u8, |s, &x| s.wrapping_add(x))
        .wrapping_neg()
}
