//! Fuzzed readers (issue 19, item 6): the MCAP recording reader ([`RecordingInfo::open`], the
//! layout check, [`RawReader`], [`count_messages`]) on truncated and mutated recordings. Never a
//! panic, never an allocation of a claimed size, every error names the file and where in it the
//! reading stopped.
//!
//! Seeds, written in the test: a recording made by [`Recorder`] (zstd chunks), and one with the
//! same channels written unchunked, so the record length fields are in plain sight for the
//! mutations. Mutations: bit flips, inserted and deleted bytes, a cut at a random point, random
//! bytes, and a record's length (or any 4 or 8 bytes inside a record) set to a huge value.
//!
//! The case counts keep this binary to about a second in release; `INS_FUZZ_SCALE=50` runs
//! fifty times as many.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

use ins_messages::layout::to_bytes;
use ins_messages::topics::{HeightAidingTopic, ModeCommandTopic, RawImuTopic};
use ins_messages::{Header, HealthStatus, HeightAiding, ModeCommand, RawImu};
use ins_recording::reader::MAX_RECORD_BYTES;
use ins_recording::{
    Entry, RawReader, Recorder, RecordingError, RecordingInfo, channels, count_messages,
    run_metadata,
};
use proptest::prelude::*;
use proptest::sample::Index;

// ---------------------------------------------------------------------------------------------
// The counting allocator: the largest single request of the armed thread.

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    if ARMED.try_with(Cell::get).unwrap_or(false) {
        let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
    }
}

// SAFETY: every call is forwarded unchanged to `System`; the bookkeeping does not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract is passed on.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` and returns its result with the largest single allocation it requested [bytes].
fn largest_allocation<R>(f: impl FnOnce() -> R) -> (R, usize) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, LARGEST.with(Cell::get))
}

/// The most one read may allocate at once: a record (or a chunk's decompressed records) is
/// read whole, up to [`MAX_RECORD_BYTES`] (16 MiB), so a length field can claim that much
/// before the bytes are found missing; the reader's buffer may round it up to the next power of
/// two. (zstd's own window buffer is allocated by the C library, outside this count; zstd caps
/// it at 128 MiB by default.)
const ALLOCATION_BOUND: usize = 2 * MAX_RECORD_BYTES;

fn cases(n: u32) -> u32 {
    let scale = std::env::var("INS_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse::<u32>().ok());
    n.saturating_mul(scale.unwrap_or(1).max(1))
}

// ---------------------------------------------------------------------------------------------
// Seeds.

fn raw(k: u64) -> RawImu {
    RawImu {
        header: Header {
            imu_seq: k,
            sensor_time_ns: (k as i64 + 1) * 5_000_000,
            ..Header::default()
        },
        dtheta: [k as f64 * 1e-7, -2e-7, 3e-7],
        dv: [1e-3, 2e-3, 0.049],
        dt: 0.005,
        ..RawImu::default()
    }
}

const SITE: (f64, f64, f64) = (45.0, 10.0, 100.0);

/// A recording by [`Recorder`]: the run's metadata, the raw input channels and the derived
/// ones, 150 IMU samples, a height aiding, a mode command and a health status.
fn recorder_seed(dir: &Path) -> Vec<u8> {
    let path = dir.join("seed.mcap");
    let mut rec = Recorder::create(
        &path,
        run_metadata("{\"launch\":\"[site]\\nlat_deg = 45.0\"}", SITE),
        &channels::input_channels(),
        SITE,
    )
    .unwrap();
    for k in 0..150 {
        let s = raw(k);
        rec.write_entry(&Entry::Raw {
            topic: "ins/v1/imu/raw".into(),
            t_ns: s.header.sensor_time_ns,
            bytes: to_bytes(&s),
        })
        .unwrap();
    }
    let aid = HeightAiding {
        height: 101.5,
        sigma: 1.0,
        ..HeightAiding::default()
    };
    rec.write("ins/v1/aiding/height", 5_000_000, &to_bytes(&aid))
        .unwrap();
    rec.write(
        "ins/v1/supervisor/mode",
        6_000_000,
        &to_bytes(&ModeCommand::default()),
    )
    .unwrap();
    rec.write_entry(&Entry::Health(Box::<HealthStatus>::default()))
        .unwrap();
    rec.finish().unwrap();
    std::fs::read(&path).unwrap()
}

/// The same channels and a few messages, unchunked and uncompressed.
fn plain_seed(dir: &Path) -> Vec<u8> {
    let path = dir.join("plain.mcap");
    let out = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .use_chunks(false)
        .compression(None)
        .profile("")
        .create(out)
        .unwrap();
    w.write_metadata(&mcap::records::Metadata {
        name: channels::RUN_METADATA.to_string(),
        metadata: run_metadata("{}", SITE),
    })
    .unwrap();
    let mut ids = BTreeMap::new();
    for c in channels::input_channels() {
        let schema = w
            .add_schema(c.type_name, channels::RAW_SCHEMA_ENCODING, &c.schema())
            .unwrap();
        let id = w
            .add_channel(schema, &c.topic, channels::RAW_ENCODING, &c.metadata())
            .unwrap();
        ids.insert(c.topic.clone(), id);
    }
    for k in 0..20u64 {
        let header = mcap::records::MessageHeader {
            channel_id: ids["ins/v1/imu/raw"],
            sequence: k as u32,
            log_time: (k + 1) * 5_000_000,
            publish_time: (k + 1) * 5_000_000,
        };
        w.write_to_known_channel(&header, &to_bytes(&raw(k)))
            .unwrap();
    }
    w.finish().unwrap();
    drop(w);
    std::fs::read(&path).unwrap()
}

fn seeds() -> &'static [Vec<u8>] {
    static SEEDS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        vec![recorder_seed(dir.path()), plain_seed(dir.path())]
    })
}

// ---------------------------------------------------------------------------------------------
// Mutations.

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    Insert(Index, u8),
    Delete(Index),
    Truncate(Index),
    RandomBytes(Index, Vec<u8>),
    /// The length field of a top-level record set to this.
    RecordLength(Index, u64),
    /// 4 or 8 bytes at some place inside a top-level record set to a large value (a length, a
    /// count, a chunk's sizes).
    HugeInside(Index, Index, u64, bool),
}

fn huge() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(1u64 << 60),
        Just(u64::MAX),
        Just(u64::from(u32::MAX)),
        Just(1u64 << 31),
        Just(MAX_RECORD_BYTES as u64 + 1),
        Just(MAX_RECORD_BYTES as u64 - 100),
        any::<u64>(),
        0u64..100_000,
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => any::<Index>().prop_map(Mutation::Delete),
        2 => any::<Index>().prop_map(Mutation::Truncate),
        1 => (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..32))
            .prop_map(|(i, b)| Mutation::RandomBytes(i, b)),
        2 => (any::<Index>(), huge()).prop_map(|(i, n)| Mutation::RecordLength(i, n)),
        3 => (any::<Index>(), any::<Index>(), huge(), any::<bool>())
            .prop_map(|(r, o, n, wide)| Mutation::HugeInside(r, o, n, wide)),
    ]
}

/// The top-level records of an MCAP file: (offset of the opcode, length of the body).
fn records(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap());
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
        else {
            break;
        };
        if end > bytes.len() {
            break;
        }
        out.push((at, len as usize));
        at = end;
    }
    out
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let at = |i: &Index, len: usize| i.index(len + 1);
    match m {
        Mutation::FlipBit(i, b) if !bytes.is_empty() => {
            let k = i.index(bytes.len());
            bytes[k] ^= 1 << b;
        }
        Mutation::Insert(i, b) => {
            let k = at(i, bytes.len());
            bytes.insert(k, *b);
        }
        Mutation::Delete(i) if !bytes.is_empty() => {
            bytes.remove(i.index(bytes.len()));
        }
        Mutation::Truncate(i) => bytes.truncate(at(i, bytes.len())),
        Mutation::RandomBytes(i, b) => {
            let k = at(i, bytes.len());
            let end = (k + b.len()).min(bytes.len());
            bytes.splice(k..end, b.iter().copied());
        }
        Mutation::RecordLength(r, n) => {
            let recs = records(bytes);
            if !recs.is_empty() {
                let (offset, _) = recs[r.index(recs.len())];
                bytes[offset + 1..offset + 9].copy_from_slice(&n.to_le_bytes());
            }
        }
        Mutation::HugeInside(r, o, n, wide) => {
            let recs = records(bytes);
            let width = if *wide { 8 } else { 4 };
            if recs.is_empty() {
                return;
            }
            let (offset, len) = recs[r.index(recs.len())];
            if len < width {
                return;
            }
            let k = offset + 9 + o.index(len - width + 1);
            bytes[k..k + width].copy_from_slice(&n.to_le_bytes()[..width]);
        }
        _ => {}
    }
}

// ---------------------------------------------------------------------------------------------
// Properties.

/// The error names the file and, for damage, the byte the reading stopped at (within the
/// file). A damaged file is never reported as a failure to read it.
fn check_error(e: &RecordingError, path: &Path, file_len: usize) -> Result<(), TestCaseError> {
    let text = e.to_string();
    let name = path.display().to_string();
    prop_assert!(text.starts_with(&format!("recording {name}")), "{text}");
    match e {
        RecordingError::Damaged { at, .. } => {
            prop_assert!(*at <= file_len as u64, "{text}");
            prop_assert!(text.contains(&format!("past byte {at}: ")), "{text}");
        }
        RecordingError::Read { .. } => prop_assert!(false, "a read error: {text}"),
        _ => {}
    }
    Ok(())
}

/// Everything a replay does with a recording: its start, the check of the inputs, each raw
/// channel read through, and the message counts.
fn read_everything(path: &Path, file_len: usize) -> Result<(), TestCaseError> {
    match RecordingInfo::open(path) {
        Err(e) => check_error(&e, path, file_len)?,
        Ok(info) => {
            if let Err(e) = info.check_inputs() {
                check_error(&e, path, file_len)?;
            }
            // Each payload needs at least its own size in the file.
            let most = file_len as u64 / 8 + 1;
            macro_rules! read_channel {
                ($topic:ty) => {
                    match RawReader::<$topic>::open(&info) {
                        Err(e) => check_error(&e, path, file_len)?,
                        Ok(reader) => {
                            let mut n = 0u64;
                            for item in reader {
                                n += 1;
                                prop_assert!(n <= most, "more payloads than the file holds");
                                if let Err(e) = item {
                                    check_error(&e, path, file_len)?;
                                }
                            }
                        }
                    }
                };
            }
            read_channel!(RawImuTopic);
            read_channel!(HeightAidingTopic);
            read_channel!(ModeCommandTopic);
        }
    }
    if let Err(e) = count_messages(path) {
        check_error(&e, path, file_len)?;
    }
    Ok(())
}

thread_local! {
    /// A folder for the files of one test thread (removed when the thread ends).
    static SCRATCH: tempfile::TempDir = tempfile::tempdir().unwrap();
}

fn check_file(bytes: &[u8]) -> Result<(), TestCaseError> {
    let path = SCRATCH.with(|d| d.path().join("run.mcap"));
    std::fs::write(&path, bytes).unwrap();
    let (result, largest) = largest_allocation(|| read_everything(&path, bytes.len()));
    result?;
    prop_assert!(
        largest < ALLOCATION_BOUND,
        "{largest} bytes in one allocation"
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(300),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// A valid recording changed in one to five places.
    #[test]
    fn mutated_recordings_read_or_give_errors_naming_file_and_byte(
        seed in any::<Index>(),
        mutations in proptest::collection::vec(mutation(), 1..5),
    ) {
        let mut bytes = seeds()[seed.index(seeds().len())].clone();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        check_file(&bytes)?;
    }

    /// A valid recording cut at any point: what was written before the cut, or an error.
    #[test]
    fn truncated_recordings_read_up_to_the_cut(seed in any::<Index>(), cut in any::<Index>()) {
        let bytes = &seeds()[seed.index(seeds().len())];
        let cut = cut.index(bytes.len() + 1);
        check_file(&bytes[..cut])?;
    }

    /// Random bytes, alone or after the MCAP magic.
    #[test]
    fn random_bytes_give_errors_naming_the_file(
        body in proptest::collection::vec(any::<u8>(), 0..2000),
        magic in any::<bool>(),
    ) {
        let mut bytes = if magic { b"\x89MCAP0\r\n".to_vec() } else { Vec::new() };
        bytes.extend(body);
        check_file(&bytes)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Cases kept as plain tests.

/// The seeds are valid recordings.
#[test]
fn the_seed_recordings_read_back() {
    let dir = tempfile::tempdir().unwrap();
    for (k, bytes) in seeds().iter().enumerate() {
        let path = dir.path().join(format!("{k}.mcap"));
        std::fs::write(&path, bytes).unwrap();
        let info = RecordingInfo::open(&path).unwrap();
        info.check_inputs().unwrap();
        let imu: Vec<RawImu> = RawReader::<RawImuTopic>::open(&info)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(imu.len(), if k == 0 { 150 } else { 20 });
        assert_eq!(imu[7], raw(7));
    }
}

/// Found by the fuzzing (it aborted the test process): a record whose length field claims 2^60
/// bytes made the reader allocate that much before reading; the record length limit refuses
/// it, naming the file and the byte.
#[test]
fn a_record_claiming_an_exabyte_is_refused_without_allocating_it() {
    let dir = tempfile::tempdir().unwrap();
    for (k, seed) in seeds().iter().enumerate() {
        // Every top-level record in turn (the header, metadata, schemas, channels, chunks or
        // messages, the summary).
        for (r, (offset, _)) in records(seed).into_iter().enumerate() {
            let mut bytes = seed.clone();
            bytes[offset + 1..offset + 9].copy_from_slice(&(1u64 << 60).to_le_bytes());
            let path = dir.path().join(format!("{k}-{r}.mcap"));
            std::fs::write(&path, &bytes).unwrap();
            let (result, largest) = largest_allocation(|| read_everything(&path, bytes.len()));
            result.unwrap();
            assert!(largest < ALLOCATION_BOUND, "{k}-{r}: {largest} bytes");
        }
    }
}

/// Found by the fuzzing (a 4 GiB allocation): a string length inside a record of a few bytes
/// (a channel's topic, a metadata key) made the MCAP parser reserve the claimed length before
/// reading. Such a record is now taken for damage before it is parsed, by the reader of the
/// recording's start and by the raw channel reader alike.
#[test]
fn a_string_claiming_4_gib_inside_a_record_is_damage_not_an_allocation() {
    let dir = tempfile::tempdir().unwrap();
    let seed = &seeds()[1];
    let path = dir.path().join("plain.mcap");
    for (opcode, what) in [(0x04u8, "channel topic"), (0x0C, "metadata key")] {
        let (offset, _) = records(seed)
            .into_iter()
            .find(|&(o, _)| seed[o] == opcode)
            .unwrap();
        let body = offset + 9;
        let field = match opcode {
            // Channel: id, schema id (4 bytes), then the topic's length.
            0x04 => body + 4,
            // Metadata: the name, the map's length in bytes, then the first key's length.
            _ => {
                let name_len = u32::from_le_bytes(seed[body..body + 4].try_into().unwrap());
                body + 4 + name_len as usize + 4
            }
        };
        let mut bytes = seed.clone();
        bytes[field..field + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        // The intact file opened, then the damaged one read: both readers see the damage.
        std::fs::write(&path, seed).unwrap();
        let info = RecordingInfo::open(&path).unwrap();
        std::fs::write(&path, &bytes).unwrap();
        let (errors, largest) = largest_allocation(|| {
            let info_error = RecordingInfo::open(&path).err();
            let raw_error = RawReader::<RawImuTopic>::open(&info)
                .unwrap()
                .find_map(Result::err);
            (info_error, raw_error)
        });
        let (info_error, raw_error) = errors;
        if opcode == 0x04 {
            let e = raw_error.expect("the raw reader finds the damaged channel");
            assert!(matches!(e, RecordingError::Damaged { .. }), "{what}: {e}");
        }
        let e = info_error.expect("the damaged record is refused");
        let text = e.to_string();
        assert!(
            text.starts_with(&format!("recording {}: damaged", path.display())),
            "{what}: {text}"
        );
        assert!(text.contains("past byte"), "{what}: {text}");
        assert!(largest < 1 << 20, "{what}: {largest} bytes");
    }
}
