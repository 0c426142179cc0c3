//! Telling the format of a GNSS file, and opening any of them as one iterator.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use crate::config::GnssConfig;
use crate::error::GnssError;
use crate::fix::GnssFix;
use crate::nmea::{NmeaReader, NmeaStats};
use crate::pos::PosReader;

/// A GNSS file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GnssFormat {
    /// RTKLIB `.pos` solution text.
    RtklibPos,
    /// NMEA 0183 sentences.
    Nmea,
}

/// Bytes looked at by [`GnssFormat::from_content`] when detecting a file.
const SNIFF_BYTES: u64 = 64 * 1024;

impl GnssFormat {
    /// From the extension: `.pos` → RTKLIB, `.nmea`, `.txt`, `.log` → NMEA (any case).
    pub fn from_extension(path: impl AsRef<Path>) -> Option<GnssFormat> {
        let ext = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "pos" => Some(GnssFormat::RtklibPos),
            "nmea" | "txt" | "log" => Some(GnssFormat::Nmea),
            _ => None,
        }
    }

    /// From the first non-empty line: starting with `%` → RTKLIB, with `$` → NMEA.
    pub fn from_content(bytes: &[u8]) -> Option<GnssFormat> {
        let bytes = bytes.strip_prefix(b"\xef\xbb\xbf").unwrap_or(bytes);
        match bytes.iter().find(|b| !b.is_ascii_whitespace())? {
            b'%' => Some(GnssFormat::RtklibPos),
            b'$' => Some(GnssFormat::Nmea),
            _ => None,
        }
    }

    /// Detect the format of a file: by content (its first 64 KiB), else by extension.
    pub fn detect(path: impl AsRef<Path>) -> Result<GnssFormat, GnssError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let io = |source| GnssError::Io {
            file: name.clone(),
            line: None,
            source,
        };
        let mut head = Vec::new();
        File::open(path)
            .map_err(io)?
            .take(SNIFF_BYTES)
            .read_to_end(&mut head)
            .map_err(io)?;
        GnssFormat::from_content(&head)
            .or_else(|| GnssFormat::from_extension(path))
            .ok_or_else(|| GnssError::Header {
                file: name.clone(),
                line: 0,
                problem: "cannot tell the GNSS format: the first line starts with neither `%` \
                          (RTKLIB .pos) nor `$` (NMEA), and the extension is not .pos, .nmea, \
                          .txt or .log; give the format"
                    .into(),
            })
    }
}

/// Any GNSS file, as one iterator of fixes.
pub enum GnssReader {
    /// An RTKLIB `.pos` file.
    Pos(PosReader<BufReader<File>>),
    /// An NMEA file.
    Nmea(NmeaReader<BufReader<File>>),
}

impl GnssReader {
    /// Open `path` in `format`, or the detected format when `None`
    /// ([`GnssFormat::detect`]).
    pub fn open(
        path: impl AsRef<Path>,
        format: Option<GnssFormat>,
        config: GnssConfig,
    ) -> Result<GnssReader, GnssError> {
        let path = path.as_ref();
        let format = match format {
            Some(f) => f,
            None => GnssFormat::detect(path)?,
        };
        Ok(match format {
            GnssFormat::RtklibPos => GnssReader::Pos(PosReader::open(path, config)?),
            GnssFormat::Nmea => GnssReader::Nmea(NmeaReader::open(path, config)?),
        })
    }

    /// The format being read.
    pub fn format(&self) -> GnssFormat {
        match self {
            GnssReader::Pos(_) => GnssFormat::RtklibPos,
            GnssReader::Nmea(_) => GnssFormat::Nmea,
        }
    }

    /// The NMEA counts, for an NMEA file.
    pub fn nmea_stats(&self) -> Option<&NmeaStats> {
        match self {
            GnssReader::Pos(_) => None,
            GnssReader::Nmea(r) => Some(r.stats()),
        }
    }
}

impl Iterator for GnssReader {
    type Item = Result<GnssFix, GnssError>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            GnssReader::Pos(r) => r.next(),
            GnssReader::Nmea(r) => r.next(),
        }
    }
}
