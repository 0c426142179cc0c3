//! Writing a recording: [`Recorder`] (the MCAP file: zstd chunks, a chunk finished and the file
//! flushed about every second, so a killed run leaves a file readable up to then), and
//! [`RecordingSink`], a thread that owns a `Recorder` and takes [`Entry`]s from any number of
//! senders through a queue bounded in bytes ([`crate::queue`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ins_messages::{AlignmentState, HealthStatus, NavSolution};
use serde_json::Value;

use crate::channels::{self as ch, RawChannel};
use crate::derived;
use crate::queue::{EntrySender, Next, Overflow, Queue, QueueLimit};

/// How often the file is made readable up to the newest message.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// Why a recording cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Creating or writing the file failed (with the operating system's error, if any).
    #[error("recording {file}: {what}: {}", mcap_detail(.source))]
    Mcap {
        /// The file.
        file: String,
        /// What was being done.
        what: &'static str,
        /// The MCAP library's error.
        #[source]
        source: mcap::McapError,
    },
    /// The file cannot be created.
    #[error("recording {file}: cannot create it: {source}")]
    Create {
        /// The file.
        file: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A message for a channel the recording does not have.
    #[error("recording {file}: no channel {topic}")]
    UnknownChannel {
        /// The file.
        file: String,
        /// The topic asked for.
        topic: String,
    },
    /// The writing thread could not start, or panicked.
    #[error("recording {file}: the writing thread failed")]
    Thread {
        /// The file.
        file: String,
    },
}

/// The MCAP library's error with the operating system's error it wraps (its own text does not
/// name it: "I/O error from writing").
fn mcap_detail(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!("{io}"),
        other => other.to_string(),
    }
}

/// What a recording holds once finished.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecordingStats {
    /// The file.
    pub file: PathBuf,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Inputs that never reached the recorder, per topic (a recording with any cannot replay
    /// the run exactly).
    pub missed: BTreeMap<String, u64>,
    /// Size of the file [bytes].
    pub bytes: u64,
    /// Times the file was flushed (chunk finished) before the end.
    pub flushes: u64,
    /// Messages dropped at the queue's bound ([`Overflow::Drop`]), per topic (a recording
    /// with any raw input dropped cannot replay the run exactly).
    pub dropped: BTreeMap<String, u64>,
    /// The most bytes the queue held at once.
    pub queue_bytes_max: u64,
    /// The queue's bound [bytes] (0: written directly, without a queue).
    pub queue_bytes_limit: u64,
    /// What the queue did at its bound.
    pub overflow: Overflow,
}

struct ChannelState {
    id: u16,
    sequence: u32,
}

/// An MCAP file being written.
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: BTreeMap<String, ChannelState>,
    stats: RecordingStats,
    last_flush: Instant,
    site: (f64, f64, f64),
}

impl Recorder {
    /// Creates `path`: the run's metadata record first (readable even if the run is killed),
    /// then the raw channels `raw` and the derived channels. `site` is latitude, longitude
    /// [deg] and height [m] (the alignment rows' position and the pose's origin).
    pub fn create(
        path: &Path,
        run: BTreeMap<String, String>,
        raw: &[RawChannel],
        site: (f64, f64, f64),
    ) -> Result<Recorder, RecordError> {
        let file = path.display().to_string();
        let err = |what: &'static str| {
            let file = file.clone();
            move |source: mcap::McapError| RecordError::Mcap {
                file: file.clone(),
                what,
                source,
            }
        };
        let out = File::create(path).map_err(|source| RecordError::Create {
            file: file.clone(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(format!("ins {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(out))
            .map_err(err("cannot start it"))?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: ch::RUN_METADATA.to_string(),
                metadata: run,
            })
            .map_err(err("writing the run's metadata"))?;
        let mut channels = BTreeMap::new();
        for c in raw {
            let schema = writer
                .add_schema(c.type_name, ch::RAW_SCHEMA_ENCODING, &c.schema())
                .map_err(err("adding a schema"))?;
            let id = writer
                .add_channel(schema, &c.topic, ch::RAW_ENCODING, &c.metadata())
                .map_err(err("adding a channel"))?;
            channels.insert(c.topic.clone(), ChannelState { id, sequence: 0 });
        }
        for (topic, name, schema) in derived_channels() {
            let data = schema.to_string().into_bytes();
            let schema = writer
                .add_schema(name, ch::JSON_SCHEMA_ENCODING, &data)
                .map_err(err("adding a schema"))?;
            let id = writer
                .add_channel(schema, topic, ch::JSON_ENCODING, &BTreeMap::new())
                .map_err(err("adding a channel"))?;
            channels.insert(topic.to_string(), ChannelState { id, sequence: 0 });
        }
        // The metadata and channels are readable from the first second on.
        writer.flush().map_err(err("flushing"))?;
        Ok(Recorder {
            writer,
            path: path.to_path_buf(),
            channels,
            stats: RecordingStats {
                file: path.to_path_buf(),
                ..RecordingStats::default()
            },
            last_flush: Instant::now(),
            site,
        })
    }

    fn mcap_err(&self, what: &'static str) -> impl Fn(mcap::McapError) -> RecordError + '_ {
        move |source| RecordError::Mcap {
            file: self.path.display().to_string(),
            what,
            source,
        }
    }

    /// Writes one message on `topic` with sample time `t_ns` as its log and publish time.
    pub fn write(&mut self, topic: &str, t_ns: i64, data: &[u8]) -> Result<(), RecordError> {
        let Some(c) = self.channels.get_mut(topic) else {
            return Err(RecordError::UnknownChannel {
                file: self.path.display().to_string(),
                topic: topic.to_string(),
            });
        };
        let header = mcap::records::MessageHeader {
            channel_id: c.id,
            sequence: c.sequence,
            log_time: t_ns.max(0) as u64,
            publish_time: t_ns.max(0) as u64,
        };
        c.sequence = c.sequence.wrapping_add(1);
        let result = self.writer.write_to_known_channel(&header, data);
        result.map_err(self.mcap_err("writing a message"))?;
        *self.stats.messages.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }

    fn write_json(&mut self, topic: &str, t_ns: i64, v: &Value) -> Result<(), RecordError> {
        self.write(topic, t_ns, v.to_string().as_bytes())
    }

    /// Writes the messages of one entry.
    pub fn write_entry(&mut self, entry: &Entry) -> Result<(), RecordError> {
        match entry {
            Entry::Raw { topic, t_ns, bytes } => self.write(topic, *t_ns, bytes),
            Entry::Missed { topic, count } => {
                *self.stats.missed.entry(topic.clone()).or_default() += count;
                Ok(())
            }
            Entry::AlignmentRow(a) => {
                let t = a.header.sensor_time_ns;
                let (lat, lon, h) = self.site;
                self.write_json(
                    ch::LOCATION_TOPIC,
                    t,
                    &derived::location_fix(t, lat, lon, h),
                )?;
                let pose = derived::pose_in_frame(t, [0.0; 3], a.q_bn);
                self.write_json(ch::POSE_TOPIC, t, &pose)?;
                let sol = derived::solution_of_alignment(a, self.site);
                self.write_json(ch::SOLUTION_TOPIC, t, &sol)?;
                self.write_json(ch::ALIGNMENT_TOPIC, t, &derived::alignment(a))
            }
            Entry::NavigationRow(n) => {
                let t = n.header.sensor_time_ns;
                let fix =
                    derived::location_fix(t, n.lat.to_degrees(), n.lon.to_degrees(), n.height);
                self.write_json(ch::LOCATION_TOPIC, t, &fix)?;
                let site = (
                    self.site.0.to_radians(),
                    self.site.1.to_radians(),
                    self.site.2,
                );
                let enu = derived::enu_from_site(site, n.lat, n.lon, n.height);
                let pose = derived::pose_in_frame(t, enu, n.q_bn);
                self.write_json(ch::POSE_TOPIC, t, &pose)?;
                let sol = derived::solution_of_navigation(n);
                self.write_json(ch::SOLUTION_TOPIC, t, &sol)
            }
            Entry::Health(h) => {
                let t = h.header.sensor_time_ns;
                self.write_json(ch::HEALTH_TOPIC, t, &derived::health(h))
            }
        }
    }

    /// Finishes the chunk and flushes the file if the last flush is [`FLUSH_EVERY`] ago.
    pub fn flush_if_due(&mut self) -> Result<bool, RecordError> {
        if self.last_flush.elapsed() < FLUSH_EVERY {
            return Ok(false);
        }
        let result = self.writer.flush();
        result.map_err(self.mcap_err("flushing"))?;
        self.last_flush = Instant::now();
        self.stats.flushes += 1;
        Ok(true)
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<RecordingStats, RecordError> {
        let result = self.writer.finish();
        result.map_err(self.mcap_err("finishing"))?;
        drop(self.writer);
        self.stats.bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        Ok(self.stats)
    }
}

/// The derived channels: topic, schema name, JSON schema.
fn derived_channels() -> Vec<(&'static str, &'static str, Value)> {
    vec![
        (
            ch::LOCATION_TOPIC,
            ch::LOCATION_SCHEMA,
            derived::location_fix_schema(),
        ),
        (
            ch::POSE_TOPIC,
            ch::POSE_SCHEMA,
            derived::pose_in_frame_schema(),
        ),
        (
            ch::SOLUTION_TOPIC,
            ch::SOLUTION_SCHEMA,
            derived::plain_schema(
                ch::SOLUTION_SCHEMA,
                "A row of solution.csv (angles in degrees)",
                &[
                    "t", "imu_seq", "mode", "lat_deg", "lon_deg", "h_m", "vel_enu", "rpy_deg",
                    "flags",
                ],
            ),
        ),
        (
            ch::ALIGNMENT_TOPIC,
            ch::ALIGNMENT_SCHEMA,
            derived::plain_schema(
                ch::ALIGNMENT_SCHEMA,
                "The alignment estimate and its 1 sigma (degrees)",
                &[
                    "t",
                    "imu_seq",
                    "phase",
                    "rpy_deg",
                    "sigma_deg",
                    "residual_accel",
                    "heading_rate_deg_s",
                    "time_in_phase_s",
                    "flags",
                    "reason",
                ],
            ),
        ),
        (
            ch::HEALTH_TOPIC,
            ch::HEALTH_SCHEMA,
            derived::plain_schema(
                ch::HEALTH_SCHEMA,
                "The health status: IMU stream, latency, stages",
                &[
                    "t",
                    "imu_seq",
                    "level",
                    "problems",
                    "imu_rate_hz",
                    "imu_samples",
                    "imu_gaps",
                    "imu_bad_status",
                    "latency_p50_ms",
                    "latency_p99_ms",
                    "stages",
                ],
            ),
        ),
    ]
}

/// What the recording thread is given.
#[derive(Debug, Clone)]
pub enum Entry {
    /// A raw payload on the raw channel `topic`, at sample time `t_ns`.
    Raw {
        /// The service name.
        topic: String,
        /// Sample time [ns].
        t_ns: i64,
        /// The payload's bytes.
        bytes: Vec<u8>,
    },
    /// Inputs of `topic` that never reached the recorder.
    Missed {
        /// The service name.
        topic: String,
        /// How many.
        count: u64,
    },
    /// The alignment report of a row of `solution.csv`.
    AlignmentRow(Box<AlignmentState>),
    /// The navigation solution of a row of `solution.csv`.
    NavigationRow(Box<NavSolution>),
    /// A health status.
    Health(Box<HealthStatus>),
}

/// A thread that writes a [`Recorder`] from a queue bounded in bytes ([`QueueLimit`]): past
/// the bound a sender waits for room or its entry is dropped and counted.
pub struct RecordingSink {
    tx: Option<EntrySender>,
    queue: Arc<Queue>,
    thread: JoinHandle<Result<RecordingStats, RecordError>>,
    file: String,
}

/// Marks the queue closed when the writing thread ends, also by a panic: no sender waits on a
/// thread that is gone.
struct CloseOnDrop(Arc<Queue>);

impl Drop for CloseOnDrop {
    fn drop(&mut self) {
        self.0.close();
    }
}

impl RecordingSink {
    /// Starts the thread with the default bound ([`QueueLimit::default`]).
    pub fn spawn(recorder: Recorder) -> Result<RecordingSink, RecordError> {
        Self::spawn_with(recorder, QueueLimit::default())
    }

    /// Starts the thread with a queue of `limit`.
    pub fn spawn_with(recorder: Recorder, limit: QueueLimit) -> Result<RecordingSink, RecordError> {
        let queue = Queue::new(limit);
        let file = recorder.path.display().to_string();
        let q = queue.clone();
        let thread = std::thread::Builder::new()
            .name("recording".into())
            .spawn(move || {
                let _close = CloseOnDrop(q.clone());
                write_loop(recorder, &q)
            })
            .map_err(|_| RecordError::Thread { file: file.clone() })?;
        Ok(RecordingSink {
            tx: Some(EntrySender::new(queue.clone())),
            queue,
            thread,
            file,
        })
    }

    /// A sender for another thread.
    pub fn sender(&self) -> EntrySender {
        match &self.tx {
            Some(tx) => tx.clone(),
            None => EntrySender::new(self.queue.clone()),
        }
    }

    /// Why the recording stopped writing (a full disk, a write error), if it did.
    pub fn failure(&self) -> Option<String> {
        self.queue.failure()
    }

    /// No sender waits for room any more (a run that failed ends without waiting for the
    /// disk): a full queue drops and counts; what is queued is still written.
    pub fn abandon(&self) {
        self.queue.abandon();
    }

    /// Waits until every sender is dropped and everything is written, then finishes the file.
    pub fn finish(mut self) -> Result<RecordingStats, RecordError> {
        drop(self.tx.take());
        let result = self
            .thread
            .join()
            .unwrap_or(Err(RecordError::Thread { file: self.file }));
        let counts = self.queue.counts();
        result.map(|mut stats| {
            for (topic, n) in counts.missed {
                *stats.missed.entry(topic).or_default() += n;
            }
            stats.dropped = counts.dropped;
            stats.queue_bytes_max = counts.bytes_max;
            let limit = self.queue.limit();
            stats.queue_bytes_limit = limit.bytes;
            stats.overflow = limit.overflow;
            stats
        })
    }
}

fn write_loop(mut rec: Recorder, queue: &Queue) -> Result<RecordingStats, RecordError> {
    let mut failed: Option<RecordError> = None;
    let fail = |e: RecordError, failed: &mut Option<RecordError>| {
        tracing::error!("{e}; the recording stops here");
        queue.fail(e.to_string());
        *failed = Some(e);
    };
    loop {
        match queue.next(Duration::from_millis(200)) {
            Next::Entry(entry) => {
                // After a failure the entries are still taken, so that no sender waits.
                if failed.is_none()
                    && let Err(e) = rec.write_entry(&entry)
                {
                    fail(e, &mut failed);
                }
            }
            Next::Idle => {}
            Next::Done => break,
        }
        if failed.is_none()
            && let Err(e) = rec.flush_if_due()
        {
            fail(e, &mut failed);
        }
    }
    match failed {
        Some(e) => Err(e),
        None => rec.finish().inspect_err(|e| queue.fail(e.to_string())),
    }
}
