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
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader};

use crate::channels::{self as ch, RawChannel, fingerprint_text};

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
    let mut reader = LinearReader::new();
    let read_err = |reason: String| RecordingError::Read {
        file: file.clone(),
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
            }
            Ok(LinearReadEvent::Record { data, opcode }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => {
                        if !f(record) {
                            return Ok(());
                        }
                    }
                    Err(_) if !finished => return Ok(()),
                    Err(e) => return Err(read_err(e.to_string())),
                }
            }
            Err(mcap::McapError::UnexpectedEof) => return Ok(()),
            Err(_) if !finished => return Ok(()),
            Err(e) => return Err(read_err(e.to_string())),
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
/// never written) ends the reading, and [`RawReader::truncated`] says so.
pub struct RawReader<T: Topic> {
    messages: mcap::io::MessageReader<BufReader<File>>,
    topic: String,
    file: String,
    index: u64,
    finished: bool,
    truncated: bool,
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
            messages: mcap::io::MessageReader::new(BufReader::new(f)),
            topic: T::SPEC.service_name(),
            file,
            index: 0,
            finished,
            truncated: false,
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
}

impl<T: Topic> Iterator for RawReader<T> {
    type Item = Result<T::Payload, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            let m = match self.messages.next()? {
                Ok(m) => m,
                Err(mcap::McapError::UnexpectedEof) => {
                    self.truncated = true;
                    return None;
                }
                Err(_) if !self.finished => {
                    self.truncated = true;
                    return None;
                }
                Err(e) => {
                    return Some(Err(RecordingError::Read {
                        file: self.file.clone(),
                        reason: e.to_string(),
                    }));
                }
            };
            if m.channel.topic != self.topic {
                continue;
            }
            let index = self.index;
            self.index += 1;
            return Some(from_bytes::<T::Payload>(&m.data).ok_or_else(|| {
                RecordingError::BadMessage {
                    file: self.file.clone(),
                    topic: self.topic.clone(),
                    index,
                    len: m.data.len(),
                    size: size_of::<T::Payload>(),
                }
            }));
        }
    }
}
