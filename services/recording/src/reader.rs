//! Reading a recording: [`RecordingInfo`] (the run's metadata and the channels, read from the
//! start of the file, so a recording whose run was killed, without a summary, opens too), the
//! check of a raw channel against this build's layout, and [`RawReader`], the payloads of one
//! raw channel in file order.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

use ins_messages::Topic;
use ins_messages::layout::from_bytes;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::channels::{self as ch, RawChannel, fingerprint_text};

/// The longest record read, in bytes (a record, or one record inside a chunk, is held whole):
/// a longer length field is taken for damage. Without it a length field claiming 2^60 bytes
/// made the reader allocate that much and abort. `ins` writes records of a few kilobytes (the
/// run's metadata, a payload) and chunks of about 1 MiB, which are not held whole.
pub const MAX_RECORD_BYTES: usize = 16 << 20;

fn reader_options() -> LinearReaderOptions {
    LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES)
}

/// A field of a record up to its last string, for [`strings_fit`].
#[derive(Clone, Copy)]
enum Field {
    /// Fixed-size fields of this many bytes.
    Fixed(usize),
    /// A string: u32 length, bytes.
    Str,
    /// A map of strings: u32 length in bytes, then key and value strings.
    StrMap,
    /// A u32 length in bytes and that many bytes (a map of integers).
    Block,
}

/// Whether no string of a record claims more bytes than the record has left. The MCAP parser
/// reserves a string's claimed length (up to 4 GiB) before reading it, so a damaged length in
/// a record of a few bytes would allocate that much; such a record is taken for damage before
/// it is parsed. Records without strings, and what follows the last string, need no check:
/// their parser reads within the record. A record too short for a length prefix is left to the
/// parser, which refuses it.
fn strings_fit(opcode: u8, data: &[u8]) -> bool {
    use Field::{Block, Fixed, Str, StrMap};
    let layout: &[Field] = match opcode {
        op::HEADER => &[Str, Str],
        op::SCHEMA => &[Fixed(2), Str, Str],
        op::CHANNEL => &[Fixed(4), Str, Str, StrMap],
        op::CHUNK_INDEX => &[Fixed(32), Block, Fixed(8), Str],
        op::ATTACHMENT => &[Fixed(16), Str, Str],
        op::ATTACHMENT_INDEX => &[Fixed(40), Str, Str],
        op::METADATA => &[Str, StrMap],
        op::METADATA_INDEX => &[Fixed(16), Str],
        _ => &[],
    };
    // The end of the u32-prefixed field at `at`; `None` if it runs past the record.
    let skip = |at: usize| -> Option<usize> {
        let Some(prefix) = data.get(at..at + 4) else {
            return Some(data.len());
        };
        let len = u32::from_le_bytes(prefix.try_into().expect("4 bytes")) as usize;
        (len <= data.len() - at - 4).then_some(at + 4 + len)
    };
    let fits = || -> Option<()> {
        let mut at = 0;
        for field in layout {
            at = match field {
                Fixed(n) => at + n,
                Str | Block => skip(at)?,
                StrMap => {
                    let end = skip(at)?;
                    let mut p = at + 4;
                    while p < end {
                        p = skip(skip(p)?)?;
                    }
                    end
                }
            };
        }
        Some(())
    };
    fits().is_some()
}

/// A record of `data` parsed, after [`strings_fit`]; the reason it cannot be.
fn parse_checked(opcode: u8, data: &[u8]) -> Result<Record<'_>, String> {
    if !strings_fit(opcode, data) {
        return Err(format!(
            "a string of a record (opcode {opcode:#04x}) is longer than the record"
        ));
    }
    mcap::parse_record(opcode, data).map_err(|e| e.to_string())
}

/// Why a recording cannot be read or replayed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file cannot be opened or read.
    #[error("recording {file}: cannot read: {reason}")]
    Read {
        /// The file.
        file: String,
        /// What failed.
        reason: String,
    },
    /// A finished file whose content is not valid MCAP (a file whose run was killed ends
    /// quietly at its last complete chunk instead).
    #[error("recording {file}: damaged, cannot be read past byte {at}: {reason}")]
    Damaged {
        /// The file.
        file: String,
        /// Bytes of the file read when the damage was found (it is in the record ending there).
        at: u64,
        /// What is wrong, as the MCAP library says.
        reason: String,
    },
    /// The file holds no run metadata (not a recording of `ins`).
    #[error(
        "recording {file}: no `{}` metadata: not a recording made by `ins run --record`",
        ch::RUN_METADATA
    )]
    NotARecording {
        /// The file.
        file: String,
    },
    /// Recorded by another version of the wire protocol.
    #[error(
        "recording {file}: recorded with wire protocol version {recorded}, this build speaks \
         version {ours}: replay it with a build of that version"
    )]
    Protocol {
        /// The file.
        file: String,
        /// The recording's version.
        recorded: String,
        /// This build's.
        ours: u32,
    },
    /// A raw channel's layout is not this build's.
    #[error("{0}")]
    Layout(Box<LayoutMismatch>),
    /// A channel a replay needs is missing.
    #[error("recording {file}: no channel {topic}{hint}")]
    MissingChannel {
        /// The file.
        file: String,
        /// The channel.
        topic: String,
        /// What the file has instead, if anything alike.
        hint: String,
    },
    /// A message of a raw channel has the wrong size.
    #[error("recording {file}: message {index} of {topic} has {len} bytes, not {size}")]
    BadMessage {
        /// The file.
        file: String,
        /// The channel.
        topic: String,
        /// 0-based index of the message on its channel.
        index: u64,
        /// Its length.
        len: usize,
        /// The payload size.
        size: usize,
    },
}

/// A raw channel recorded with another layout than this build's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "recording {file}: channel {topic} carries {recorded_type} with layout fingerprint \
     {recorded_fingerprint} ({recorded_size} bytes), but this build's {our_type} has \
     {our_fingerprint} ({our_size} bytes): recorded by another layout of the wire types, it \
     cannot be replayed exactly"
)]
pub struct LayoutMismatch {
    /// The file.
    pub file: String,
    /// The channel.
    pub topic: String,
    /// The recorded type name.
    pub recorded_type: String,
    /// The recorded fingerprint.
    pub recorded_fingerprint: String,
    /// The recorded size.
    pub recorded_size: String,
    /// This build's type name.
    pub our_type: String,
    /// This build's fingerprint.
    pub our_fingerprint: String,
    /// This build's size.
    pub our_size: usize,
}

/// A channel as recorded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Topic.
    pub topic: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Schema name (empty without a schema).
    pub schema_name: String,
    /// Schema encoding.
    pub schema_encoding: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
}

/// What the start of a recording says: the run's metadata and the channels.
#[derive(Debug, Clone)]
pub struct RecordingInfo {
    /// The file.
    pub path: PathBuf,
    /// The run's metadata ([`ch::RUN_METADATA`]).
    pub run: BTreeMap<String, String>,
    /// The channels, by topic.
    pub channels: BTreeMap<String, ChannelInfo>,
}

/// Reads the records of the file at `path` in file order (chunks decompressed), calling `f`
/// for each until it returns `false`. In a file whose writer did not finish it (a killed run)
/// whatever cannot be read after the last complete chunk ends the walk without an error.
fn walk_records(path: &Path, mut f: impl FnMut(Record<'_>) -> bool) -> Result<(), RecordingError> {
    let file = path.display().to_string();
    let open = File::open(path).map_err(|e| RecordingError::Read {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    let finished = is_finished(path).map_err(|e| RecordingError::Read {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    let mut source = BufReader::new(open);
    let mut reader = LinearReader::new_with_options(reader_options());
    let read_err = |reason: String| RecordingError::Read {
        file: file.clone(),
        reason,
    };
    let mut at = 0u64;
    let damaged = |at: u64, reason: String| RecordingError::Damaged {
        file: file.clone(),
        at,
        reason,
    };
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = loop {
                    match source.read(reader.insert(need)) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(read_err(e.to_string())),
                    }
                };
                reader.notify_read(n);
                at += n as u64;
            }
            Ok(LinearReadEvent::Record { data, opcode }) => match parse_checked(opcode, data) {
                Ok(record) => {
                    if !f(record) {
                        return Ok(());
                    }
                }
                Err(_) if !finished => return Ok(()),
                Err(reason) => return Err(damaged(at, reason)),
            },
            Err(mcap::McapError::UnexpectedEof) => return Ok(()),
            Err(_) if !finished => return Ok(()),
            Err(e) => return Err(damaged(at, e.to_string())),
        }
    }
    Ok(())
}

impl RecordingInfo {
    /// Reads the run's metadata and the channels from the start of `path`: up to the first
    /// message once the input channels are known (`ins` writes them all before any message;
    /// another writer may add a channel with its first message).
    pub fn open(path: &Path) -> Result<RecordingInfo, RecordingError> {
        let file = path.display().to_string();
        let inputs: Vec<String> = ch::input_channels().into_iter().map(|c| c.topic).collect();
        let mut run = None;
        let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
        let mut channels = BTreeMap::new();
        walk_records(path, |r| match r {
            Record::Metadata(m) if m.name == ch::RUN_METADATA => {
                run = Some(m.metadata);
                true
            }
            Record::Schema { header, .. } => {
                schemas.insert(header.id, (header.name, header.encoding));
                true
            }
            Record::Channel(c) => {
                let (schema_name, schema_encoding) =
                    schemas.get(&c.schema_id).cloned().unwrap_or_default();
                channels.insert(
                    c.topic.clone(),
                    ChannelInfo {
                        topic: c.topic,
                        message_encoding: c.message_encoding,
                        schema_name,
                        schema_encoding,
                        metadata: c.metadata,
                    },
                );
                true
            }
            Record::Message { .. } => !inputs.iter().all(|t| channels.contains_key(t)),
            Record::DataEnd(_) => false,
            _ => true,
        })?;
        let run = run.ok_or(RecordingError::NotARecording { file: file.clone() })?;
        let recorded = run.get(ch::KEY_PROTOCOL).cloned().unwrap_or_default();
        if recorded != ins_messages::PROTOCOL_VERSION.to_string() {
            return Err(RecordingError::Protocol {
                file,
                recorded,
                ours: ins_messages::PROTOCOL_VERSION,
            });
        }
        Ok(RecordingInfo {
            path: path.to_path_buf(),
            run,
            channels,
        })
    }

    fn file(&self) -> String {
        self.path.display().to_string()
    }

    /// Checks that the raw channel of `T` exists and has this build's type name, size and
    /// layout fingerprint.
    pub fn check_raw<T: Topic>(&self) -> Result<(), RecordingError> {
        let ours = RawChannel::of::<T>();
        let Some(c) = self.channels.get(&ours.topic) else {
            let tail = T::SPEC.topic;
            let alike: Vec<&str> = self
                .channels
                .keys()
                .filter(|t| t.ends_with(tail))
                .map(String::as_str)
                .collect();
            return Err(RecordingError::MissingChannel {
                file: self.file(),
                topic: ours.topic,
                hint: if alike.is_empty() {
                    String::new()
                } else {
                    format!(" (it has {}: another protocol version)", alike.join(", "))
                },
            });
        };
        let get = |k: &str| c.metadata.get(k).cloned().unwrap_or_else(|| "none".into());
        let fingerprint = fingerprint_text(ours.fingerprint);
        if get(ch::META_FINGERPRINT) != fingerprint
            || get(ch::META_TYPE_NAME) != ours.type_name
            || get(ch::META_SIZE) != ours.size.to_string()
            || c.message_encoding != ch::RAW_ENCODING
        {
            return Err(RecordingError::Layout(Box::new(LayoutMismatch {
                file: self.file(),
                topic: ours.topic,
                recorded_type: get(ch::META_TYPE_NAME),
                recorded_fingerprint: get(ch::META_FINGERPRINT),
                recorded_size: get(ch::META_SIZE),
                our_type: ours.type_name.to_string(),
                our_fingerprint: fingerprint,
                our_size: ours.size,
            })));
        }
        Ok(())
    }

    /// Checks every raw input channel a replay reads (see [`ch::input_channels`]).
    pub fn check_inputs(&self) -> Result<(), RecordingError> {
        use ins_messages::topics::{HeightAidingTopic, ModeCommandTopic, RawImuTopic};
        self.check_raw::<RawImuTopic>()?;
        self.check_raw::<HeightAidingTopic>()?;
        self.check_raw::<ModeCommandTopic>()
    }
}

/// Counts the messages per topic of a whole recording (a file cut short: up to the cut).
pub fn count_messages(path: &Path) -> Result<BTreeMap<String, u64>, RecordingError> {
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    walk_records(path, |r| {
        match r {
            Record::Channel(c) => {
                counts.entry(c.topic.clone()).or_default();
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, .. } => {
                if let Some(t) = topics.get(&header.channel_id) {
                    *counts.entry(t.clone()).or_default() += 1;
                }
            }
            _ => {}
        }
        true
    })?;
    Ok(counts)
}

/// The MCAP magic that ends a finished file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Whether the file at `path` ends with the MCAP magic (its writer finished it); a killed
/// run's recording does not.
pub fn is_finished(path: &Path) -> std::io::Result<bool> {
    use std::io::{Seek, SeekFrom};
    let mut f = File::open(path)?;
    let len = f.seek(SeekFrom::End(0))?;
    if len < 16 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-8))?;
    let mut tail = [0u8; 8];
    f.read_exact(&mut tail)?;
    Ok(&tail == MAGIC)
}

/// The payloads of one raw channel in file order. A file whose run was killed (not finished)
/// ends after its last complete chunk: whatever follows it (a chunk cut short, its length
/// never written) ends the reading, and [`RawReader::truncated`] says so. Only the channel and
/// message records are parsed (with [`strings_fit`] first), so nothing else in the file can make
/// it allocate more than a record.
pub struct RawReader<T: Topic> {
    source: BufReader<File>,
    reader: LinearReader,
    /// Bytes of the file read so far (for the position of damage).
    at: u64,
    /// The ids of the channels of `topic`.
    channels: Vec<u16>,
    topic: String,
    file: String,
    index: u64,
    finished: bool,
    truncated: bool,
    done: bool,
    _payload: PhantomData<T>,
}

impl<T: Topic> RawReader<T> {
    /// Opens the raw channel of `T` in `info`'s file (checked with [`RecordingInfo::check_raw`]).
    pub fn open(info: &RecordingInfo) -> Result<RawReader<T>, RecordingError> {
        info.check_raw::<T>()?;
        let file = info.file();
        let f = File::open(&info.path).map_err(|e| RecordingError::Read {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        let finished = is_finished(&info.path).map_err(|e| RecordingError::Read {
            file: file.clone(),
            reason: e.to_string(),
        })?;
        Ok(RawReader {
            source: BufReader::new(f),
            reader: LinearReader::new_with_options(reader_options()),
            at: 0,
            channels: Vec::new(),
            topic: T::SPEC.service_name(),
            file,
            index: 0,
            finished,
            truncated: false,
            done: false,
            _payload: PhantomData,
        })
    }

    /// Whether the file ended in the middle (its run was killed): the payloads read are those
    /// up to its last flush.
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// Payloads read so far.
    pub fn read_count(&self) -> u64 {
        self.index
    }

    /// The reading ends here: quietly in a file whose run was killed, else with an error.
    fn end(&mut self, error: RecordingError) -> Option<Result<T::Payload, RecordingError>> {
        self.done = true;
        if self.finished {
            Some(Err(error))
        } else {
            self.truncated = true;
            None
        }
    }
}

impl<T: Topic> Iterator for RawReader<T> {
    type Item = Result<T::Payload, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let Some(event) = self.reader.next_event() else {
                self.done = true;
                return None;
            };
            let damaged = |at, reason| RecordingError::Damaged {
                file: self.file.clone(),
                at,
                reason,
            };
            let record = match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = loop {
                        match self.source.read(self.reader.insert(need)) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => {
                                self.done = true;
                                return Some(Err(RecordingError::Read {
                                    file: self.file.clone(),
                                    reason: e.to_string(),
                                }));
                            }
                        }
                    };
                    self.reader.notify_read(n);
                    self.at += n as u64;
                    continue;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => match opcode {
                    op::CHANNEL | op::MESSAGE => parse_checked(opcode, data),
                    _ => continue,
                },
                Err(mcap::McapError::UnexpectedEof) => {
                    self.done = true;
                    self.truncated = true;
                    return None;
                }
                Err(e) => {
                    let error = damaged(self.at, e.to_string());
                    return self.end(error);
                }
            };
            match record {
                Ok(Record::Channel(c)) => {
                    if c.topic == self.topic && !self.channels.contains(&c.id) {
                        self.channels.push(c.id);
                    }
                }
                Ok(Record::Message { header, data }) => {
                    if !self.channels.contains(&header.channel_id) {
                        continue;
                    }
                    let index = self.index;
                    self.index += 1;
                    return Some(from_bytes::<T::Payload>(&data).ok_or_else(|| {
                        RecordingError::BadMessage {
                            file: self.file.clone(),
                            topic: self.topic.clone(),
                            index,
                            len: data.len(),
                            size: size_of::<T::Payload>(),
                        }
                    }));
                }
                Ok(_) => {}
                Err(reason) => {
                    let error = damaged(self.at, reason);
                    return self.end(error);
                }
            }
        }
        None
    }
}
