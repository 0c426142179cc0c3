//! NMEA 0183: an incremental parser of bytes ([`NmeaParser`], for a serial port or UDP
//! datagrams) and a file reader on top of it ([`NmeaReader`]).
//!
//! Sentences read, from any talker (`GP`, `GN`, `GL`, `GA`, `GB`, …):
//! - **GGA**: UTC time, position, fix quality ([`crate::Quality::from_nmea_gga`]; quality 0
//!   is no fix and gives no [`GnssFix`]), satellites, MSL altitude + geoid separation =
//!   ellipsoidal height (an empty separation is taken as 0 and counted in
//!   [`NmeaStats::no_geoid_separation`]), age of the corrections.
//! - **RMC**: UTC date and time, and with status `A` speed and course over ground →
//!   horizontal velocity.
//! - **VTG**: course and speed over ground (km/h preferred, else knots; mode `N` ignored),
//!   preferred over RMC's velocity when both are given.
//! - **GST**: σ of latitude, longitude, altitude → σ north, east, up.
//!
//! Other sentence types are counted ([`NmeaStats::ignored`]) and skipped.
//!
//! Framing: a sentence is one line `$<address>,<fields>[*hh]` (line ends `\n` or `\r\n`).
//! The checksum is verified when present; a mismatch is counted
//! ([`NmeaStats::bad_checksum`]) and the line skipped. A line that is not NMEA at all (no
//! `$`, not printable ASCII, no address, longer than [`MAX_SENTENCE_BYTES`]: such a line is
//! never held whole) is counted ([`NmeaStats::not_nmea`]) and skipped. Neither is an error
//! of the iteration. A valid sentence with a bad field is an error naming the line and the
//! field (`drive.nmea:12: GGA latitude: not a number ("40O5.1")`); the sentence is dropped
//! and reading goes on.
//!
//! Epochs: sentences with the same UTC time (GGA, RMC, GST; VTG, which has no time, joins the
//! epoch being collected) form one epoch, completed when a sentence of another time arrives
//! or at the end of input ([`NmeaParser::finish`]). An epoch gives a fix when it has a GGA
//! with a fix.
//!
//! Dates: NMEA time is UTC without a date except in RMC. An epoch takes the date of its RMC,
//! else the date of the previous dated epoch (a day later when its time of day falls back by
//! more than 12 h: midnight), else [`GnssConfig::nmea_date`]. Epochs before any date are
//! **held** (at most [`MAX_HELD_EPOCHS`]) until an RMC dates them (those before a midnight
//! crossing a day earlier); if none comes they are reported as [`GnssError::Header`] errors
//! (`date: this epoch has no date …`) rather than guessed. UTC becomes GPS time by adding
//! [`GnssConfig::leap_seconds`]. Fixes must be strictly increasing in time.
//!
//! ```
//! use ins_gnss::{GnssConfig, NmeaParser, Quality};
//!
//! let mut parser = NmeaParser::new("udp:10110", GnssConfig::default());
//! // A serial port delivers bytes in arbitrary pieces.
//! let a = parser.push(b"$GPRMC,193400.00,A,4005.79761,N,10508.84690,W,0.0,,080725,,,R*76\r\n$GNGGA,1934");
//! assert!(a.is_empty()); // the epoch is not complete yet
//! let b = parser.push(b"00.00,4005.79761,N,10508.84690,W,4,21,0.6,1622.1,M,-20.6,M,1.0,0000*5F\r\n");
//! assert!(b.is_empty());
//! let fixes = parser.finish(); // end of input completes the epoch
//! let fix = fixes[0].as_ref().unwrap();
//! assert_eq!(fix.quality, Quality::Fixed);
//! assert_eq!(fix.gpst_calendar(), "2025/07/08 19:34:18.000"); // 19:34:00 UTC + 18 s
//! assert!((fix.height_m - 1601.5).abs() < 1e-9);
//! # assert_eq!(parser.stats().bad_checksum, 0, "{}", parser.stats());
//! ```

mod epoch;
mod reader;
mod sentence;

use std::fmt;

pub use epoch::MAX_HELD_EPOCHS;
pub use reader::NmeaReader;
pub use sentence::checksum;

use crate::config::GnssConfig;
use crate::error::{At, GnssError};
use crate::fix::GnssFix;
use epoch::{Dating, Epoch};
use sentence::{Framing, Kind};

/// Longest line taken as a sentence \[bytes\] (NMEA allows 82; receivers' proprietary
/// sentences are longer, but not this long).
pub const MAX_SENTENCE_BYTES: usize = 1024;

/// Counts of what an NMEA parser saw.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct NmeaStats {
    /// Lines seen (complete lines, and the last unterminated one at the end).
    pub lines: u64,
    /// Well-framed sentences (checksum good or absent), of any type.
    pub sentences: u64,
    /// Sentences of types that are not read (GSV, GSA, proprietary, …).
    pub ignored: u64,
    /// Lines skipped for a checksum mismatch.
    pub bad_checksum: u64,
    /// Lines skipped that are not NMEA sentences (including over-long lines).
    pub not_nmea: u64,
    /// Sentences dropped for a bad field (each was yielded as an error).
    pub bad_sentences: u64,
    /// Fixes yielded.
    pub fixes: u64,
    /// Epochs whose GGA reports no fix (quality 0).
    pub no_fix: u64,
    /// Epochs without a GGA sentence (no position).
    pub without_position: u64,
    /// Fixes whose GGA had an empty geoid separation (altitude used as the height).
    pub no_geoid_separation: u64,
    /// Message of the first checksum mismatch.
    pub first_bad_checksum: Option<String>,
    /// Message of the first line that is not NMEA.
    pub first_not_nmea: Option<String>,
}

impl fmt::Display for NmeaStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} lines, {} sentences ({} ignored), {} fixes; {} bad checksums, {} not NMEA, \
             {} bad sentences, {} epochs without a fix, {} without GGA",
            self.lines,
            self.sentences,
            self.ignored,
            self.fixes,
            self.bad_checksum,
            self.not_nmea,
            self.bad_sentences,
            self.no_fix,
            self.without_position
        )?;
        for first in [&self.first_bad_checksum, &self.first_not_nmea]
            .into_iter()
            .flatten()
        {
            write!(f, "; first: {first}")?;
        }
        Ok(())
    }
}

/// Incremental NMEA parser: feed bytes with [`NmeaParser::push`] as they arrive, get the
/// fixes of the epochs they complete; [`NmeaParser::finish`] at the end of input.
/// Memory stays bounded whatever the input (one line of at most [`MAX_SENTENCE_BYTES`], one
/// open epoch, at most [`MAX_HELD_EPOCHS`] undated epochs).
pub struct NmeaParser {
    name: String,
    line_no: u64,
    buf: Vec<u8>,
    /// Bytes of the current line beyond the bound (the line is not NMEA).
    overflow: u64,
    epoch: Option<Epoch>,
    dating: Dating,
    stats: NmeaStats,
}

impl NmeaParser {
    /// A parser; `name` (a file name, `udp:10110`, `/dev/ttyUSB0`) is used in messages.
    pub fn new(name: impl Into<String>, config: GnssConfig) -> Self {
        let name = name.into();
        Self {
            dating: Dating::new(name.clone(), config),
            name,
            line_no: 0,
            buf: Vec::with_capacity(128),
            overflow: 0,
            epoch: None,
            stats: NmeaStats::default(),
        }
    }

    /// What was seen so far.
    pub fn stats(&self) -> &NmeaStats {
        &self.stats
    }

    /// Number of the last complete line.
    pub fn line(&self) -> u64 {
        self.line_no
    }

    /// The input name used in messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Feed bytes; returns the fixes (and errors) of the epochs and sentences they complete.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Result<GnssFix, GnssError>> {
        let mut out = Vec::new();
        self.push_into(bytes, &mut out);
        out
    }

    /// As [`NmeaParser::push`], appending to `out`.
    pub fn push_into(&mut self, bytes: &[u8], out: &mut Vec<Result<GnssFix, GnssError>>) {
        let mut rest = bytes;
        while !rest.is_empty() {
            let (chunk, end) = match rest.iter().position(|&b| b == b'\n') {
                Some(i) => (&rest[..i], true),
                None => (rest, false),
            };
            // One byte more for a `\r` before the `\n`.
            if self.overflow == 0 && self.buf.len() + chunk.len() <= MAX_SENTENCE_BYTES + 1 {
                self.buf.extend_from_slice(chunk);
            } else {
                self.overflow += (self.buf.len() + chunk.len()) as u64;
                self.buf.clear();
            }
            rest = &rest[chunk.len() + usize::from(end)..];
            if end {
                self.end_line(out);
            }
        }
    }

    /// End of input: the last unterminated line, the open epoch and any held epochs.
    pub fn finish(&mut self) -> Vec<Result<GnssFix, GnssError>> {
        let mut out = Vec::new();
        if !self.buf.is_empty() || self.overflow > 0 {
            self.end_line(&mut out);
        }
        if let Some(epoch) = self.epoch.take() {
            self.dating.complete(epoch, &mut self.stats, &mut out);
        }
        self.dating.finish(&mut out);
        out
    }

    fn end_line(&mut self, out: &mut Vec<Result<GnssFix, GnssError>>) {
        self.line_no += 1;
        self.stats.lines += 1;
        let line = std::mem::take(&mut self.buf);
        if self.overflow > 0 {
            let n = self.overflow;
            self.overflow = 0;
            let problem = format!("{n} bytes, longer than the limit of {MAX_SENTENCE_BYTES}");
            self.skip_not_nmea(&problem);
        } else {
            self.sentence_line(line.trim_ascii(), out);
        }
        self.buf = line;
        self.buf.clear();
    }

    fn skip_not_nmea(&mut self, why: &str) {
        self.stats.not_nmea += 1;
        if self.stats.first_not_nmea.is_none() {
            self.stats.first_not_nmea =
                Some(format!("{}:{}: not NMEA: {why}", self.name, self.line_no));
        }
    }

    fn sentence_line(&mut self, text: &[u8], out: &mut Vec<Result<GnssFix, GnssError>>) {
        if text.is_empty() {
            return;
        }
        let (kind, fields) = match sentence::frame(text) {
            Framing::NotNmea(why) => return self.skip_not_nmea(why),
            Framing::BadChecksum { given, computed } => {
                self.stats.bad_checksum += 1;
                if self.stats.first_bad_checksum.is_none() {
                    let e = GnssError::Checksum {
                        file: self.name.clone(),
                        line: self.line_no,
                        given: crate::error::clip(given).to_string(),
                        computed,
                    };
                    self.stats.first_bad_checksum = Some(e.to_string());
                }
                return;
            }
            Framing::Sentence { kind, fields } => (kind, fields),
        };
        self.stats.sentences += 1;
        let at = At {
            file: &self.name,
            line: self.line_no,
        };
        let line = self.line_no;
        let parsed = match kind {
            Kind::Other => {
                self.stats.ignored += 1;
                return;
            }
            Kind::Gga => sentence::gga(at, &fields).map(|g| (g.tod_ns, Part::Gga(g))),
            Kind::Rmc => sentence::rmc(at, &fields).map(|r| (r.tod_ns, Part::Rmc(r))),
            Kind::Gst => sentence::gst(at, &fields).map(|g| (g.tod_ns, Part::Gst(g))),
            Kind::Vtg => sentence::vtg(at, &fields).map(|v| (-1, Part::Vtg(v))),
        };
        let (tod_ns, part) = match parsed {
            Ok(p) => p,
            Err(e) => {
                self.stats.bad_sentences += 1;
                out.push(Err(e));
                return;
            }
        };
        if let Part::Vtg(v) = part {
            // No time: it belongs to the epoch being collected, if any.
            if let Some(epoch) = self.epoch.as_mut() {
                epoch.vtg_velocity = epoch.vtg_velocity.or(v);
            }
            return;
        }
        if self.epoch.as_ref().is_some_and(|e| e.tod_ns != tod_ns)
            && let Some(done) = self.epoch.take()
        {
            self.dating.complete(done, &mut self.stats, out);
        }
        let epoch = self.epoch.get_or_insert_with(|| Epoch::new(tod_ns, line));
        match part {
            Part::Gga(g) => epoch.add_gga(g, line),
            Part::Rmc(r) => epoch.add_rmc(r),
            Part::Gst(g) => epoch.add_gst(g),
            Part::Vtg(_) => {}
        }
    }
}

/// A parsed sentence of an epoch.
enum Part {
    Gga(sentence::Gga),
    Rmc(sentence::Rmc),
    Gst(sentence::Gst),
    Vtg(Option<[f64; 2]>),
}
