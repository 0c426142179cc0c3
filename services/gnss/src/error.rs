//! GNSS reading errors.
//!
//! Every [`GnssError`] names the input, the line, the field and the problem, e.g.
//! `gnss.pos:57: latitude: not a number ("4O.09")`, and maps to a distinct process exit
//! status through [`GnssError::exit_code`] (21–27, clear of the IMU readers' 10–17 and the simulator's 20):
//!
//! | kind | exit status | meaning |
//! |---|---|---|
//! | [`GnssErrorKind::Io`] | 21 | cannot open or read the input |
//! | [`GnssErrorKind::Header`] | 22 | the layout is unknown or unsupported (no `.pos` column header, an unsupported column form such as `latitude(d'")`, an undetectable format), or the context a record needs is missing (an NMEA GGA with no date) |
//! | [`GnssErrorKind::Malformed`] | 23 | wrong field count, a field that is not a number, a bad NMEA sentence, a line over the length limit |
//! | [`GnssErrorKind::NonFinite`] | 24 | NaN or infinity in a field |
//! | [`GnssErrorKind::TimeNotIncreasing`] | 25 | an epoch not strictly after the previous one |
//! | [`GnssErrorKind::OutOfRange`] | 26 | a value outside its domain (latitude beyond ±90°, negative σ, minutes ≥ 60, …) |
//! | [`GnssErrorKind::Checksum`] | 27 | an NMEA checksum mismatch (the NMEA readers count and skip these; the kind exists for a tool that treats them as fatal) |
//!
//! After an [`GnssErrorKind::Io`] error, or a header error of a `.pos` file, a reader ends;
//! after any other error it goes on with the next line, so the caller chooses between
//! stopping at the first error and skipping and counting.

/// The kind of a [`GnssError`], for counting and exit statuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GnssErrorKind {
    /// The input cannot be opened or read.
    Io,
    /// Unknown or unsupported layout, or missing context (NMEA date).
    Header,
    /// Wrong field count, not a number, bad sentence, line too long.
    Malformed,
    /// NaN or infinity.
    NonFinite,
    /// An epoch not strictly after the previous one.
    TimeNotIncreasing,
    /// A value outside its domain.
    OutOfRange,
    /// NMEA checksum mismatch.
    Checksum,
}

impl GnssErrorKind {
    /// All kinds, in exit-status order.
    pub const ALL: [GnssErrorKind; 7] = [
        GnssErrorKind::Io,
        GnssErrorKind::Header,
        GnssErrorKind::Malformed,
        GnssErrorKind::NonFinite,
        GnssErrorKind::TimeNotIncreasing,
        GnssErrorKind::OutOfRange,
        GnssErrorKind::Checksum,
    ];

    /// Process exit status for this kind (21–27, see the module docs).
    pub fn exit_code(self) -> i32 {
        21 + self as i32
    }

    /// Short human name, for reports.
    pub fn name(self) -> &'static str {
        match self {
            GnssErrorKind::Io => "read error",
            GnssErrorKind::Header => "bad header or missing context",
            GnssErrorKind::Malformed => "malformed line",
            GnssErrorKind::NonFinite => "NaN or infinity",
            GnssErrorKind::TimeNotIncreasing => "time not increasing",
            GnssErrorKind::OutOfRange => "out of range",
            GnssErrorKind::Checksum => "bad checksum",
        }
    }
}

/// A GNSS reading failure. `Display` gives `file:line: field: problem`.
#[derive(Debug, thiserror::Error)]
pub enum GnssError {
    /// The input cannot be opened or read.
    #[error("{file}{}: cannot read: {source}", line_suffix(*.line))]
    Io {
        /// Input name as given.
        file: String,
        /// Line being read when it failed, if any.
        line: Option<u64>,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// Unknown or unsupported layout, or missing context.
    #[error("{file}:{line}: {problem}")]
    Header {
        /// Input name as given.
        file: String,
        /// Line of the problem (0 before any line was read).
        line: u64,
        /// What is wrong and what to do.
        problem: String,
    },
    /// A field cannot be parsed, or the line has the wrong shape.
    #[error("{file}:{line}: {field}: {problem}")]
    Malformed {
        /// Input name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Field name (`latitude`, `GGA latitude`, …; `line` for the line as a whole).
        field: String,
        /// What is wrong, with the text found.
        problem: String,
    },
    /// A field is NaN or infinite.
    #[error("{file}:{line}: {field}: not finite (\"{text}\")")]
    NonFinite {
        /// Input name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Field name.
        field: String,
        /// The text found.
        text: String,
    },
    /// An epoch not strictly after the previous one.
    #[error(
        "{file}:{line}: time not increasing ({} GPST after {} GPST)",
        crate::time::format_calendar(*.t_gps_ns),
        crate::time::format_calendar(*.previous_gps_ns)
    )]
    TimeNotIncreasing {
        /// Input name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Time of this epoch [ns GPS].
        t_gps_ns: i64,
        /// Time of the previous epoch [ns GPS].
        previous_gps_ns: i64,
    },
    /// A value outside its domain.
    #[error("{file}:{line}: {field}: {problem}")]
    OutOfRange {
        /// Input name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Field name.
        field: String,
        /// The value and its allowed range.
        problem: String,
    },
    /// NMEA checksum mismatch.
    #[error("{file}:{line}: checksum: *{given} given, *{computed:02X} computed")]
    Checksum {
        /// Input name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// The checksum text after `*`.
        given: String,
        /// XOR of the sentence's characters between `$` and `*`.
        computed: u8,
    },
}

fn line_suffix(line: Option<u64>) -> String {
    line.map(|l| format!(":{l}")).unwrap_or_default()
}

impl GnssError {
    /// The kind of this error.
    pub fn kind(&self) -> GnssErrorKind {
        match self {
            GnssError::Io { .. } => GnssErrorKind::Io,
            GnssError::Header { .. } => GnssErrorKind::Header,
            GnssError::Malformed { .. } => GnssErrorKind::Malformed,
            GnssError::NonFinite { .. } => GnssErrorKind::NonFinite,
            GnssError::TimeNotIncreasing { .. } => GnssErrorKind::TimeNotIncreasing,
            GnssError::OutOfRange { .. } => GnssErrorKind::OutOfRange,
            GnssError::Checksum { .. } => GnssErrorKind::Checksum,
        }
    }

    /// Process exit status for this error (see the module docs).
    pub fn exit_code(&self) -> i32 {
        self.kind().exit_code()
    }

    /// The input the error refers to, as given.
    pub fn file(&self) -> &str {
        match self {
            GnssError::Io { file, .. }
            | GnssError::Header { file, .. }
            | GnssError::Malformed { file, .. }
            | GnssError::NonFinite { file, .. }
            | GnssError::TimeNotIncreasing { file, .. }
            | GnssError::OutOfRange { file, .. }
            | GnssError::Checksum { file, .. } => file,
        }
    }

    /// The 1-based line the error refers to, if any.
    pub fn line(&self) -> Option<u64> {
        match self {
            GnssError::Io { line, .. } => *line,
            GnssError::Header { line, .. }
            | GnssError::Malformed { line, .. }
            | GnssError::NonFinite { line, .. }
            | GnssError::TimeNotIncreasing { line, .. }
            | GnssError::OutOfRange { line, .. }
            | GnssError::Checksum { line, .. } => Some(*line),
        }
    }
}

/// Where a field is: input name and line, for building errors.
#[derive(Clone, Copy, Debug)]
pub(crate) struct At<'a> {
    pub(crate) file: &'a str,
    pub(crate) line: u64,
}

impl At<'_> {
    pub(crate) fn malformed(&self, field: &str, problem: impl Into<String>) -> GnssError {
        GnssError::Malformed {
            file: self.file.to_string(),
            line: self.line,
            field: field.to_string(),
            problem: problem.into(),
        }
    }

    pub(crate) fn out_of_range(&self, field: &str, problem: impl Into<String>) -> GnssError {
        GnssError::OutOfRange {
            file: self.file.to_string(),
            line: self.line,
            field: field.to_string(),
            problem: problem.into(),
        }
    }

    pub(crate) fn header(&self, problem: impl Into<String>) -> GnssError {
        GnssError::Header {
            file: self.file.to_string(),
            line: self.line,
            problem: problem.into(),
        }
    }

    /// A finite decimal number (`nan`, `inf` refused by name).
    pub(crate) fn number(&self, field: &str, text: &str) -> Result<f64, GnssError> {
        let value: f64 = text
            .parse()
            .map_err(|_| self.malformed(field, format!("not a number (\"{}\")", clip(text))))?;
        if !value.is_finite() {
            return Err(GnssError::NonFinite {
                file: self.file.to_string(),
                line: self.line,
                field: field.to_string(),
                text: clip(text).to_string(),
            });
        }
        Ok(value)
    }

    /// A finite number `≥ 0` (a standard deviation, an age).
    pub(crate) fn non_negative(&self, field: &str, text: &str) -> Result<f64, GnssError> {
        let v = self.number(field, text)?;
        if v < 0.0 {
            return Err(self.out_of_range(field, format!("{v} is negative")));
        }
        Ok(v)
    }

    /// A whole number in `0..=max`, written as an integer or as RTKLIB's `1.0000000`.
    pub(crate) fn count(&self, field: &str, text: &str, max: u32) -> Result<u32, GnssError> {
        let v = self.number(field, text)?;
        if v.fract() != 0.0 || v < 0.0 || v > f64::from(max) {
            return Err(self.out_of_range(field, format!("{v} is not a whole number in 0..={max}")));
        }
        Ok(v as u32)
    }
}

/// At most 40 characters of `text` (on a char boundary), so messages stay short even for
/// garbage lines.
pub(crate) fn clip(text: &str) -> &str {
    match text.char_indices().nth(40) {
        Some((i, _)) => &text[..i],
        None => text,
    }
}
