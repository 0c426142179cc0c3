//! Fuzzed readers (issue 19, item 6): the state files of `--resume` and of restarts
//! ([`state_file::read`], [`state_file::read_checkpoint`], [`state_file::checkpoint_from_bytes`])
//! and the bincode payload decoders ([`checkpoint::from_bytes`], [`checkpoint::decode`]), under
//! truncated files, flipped bits, inserted and deleted bytes, lying length fields and garbage
//! payloads with a valid checksum (the FNV-1a is computed here, independently). Never a panic,
//! never an allocation of a claimed size, and every error names the file.
//!
//! Payloads: a real checkpoint, and serde types shaped like the supervisor's `run.plan` and
//! `resume.state` (strings, paths, byte vectors, options, nested sequences). The supervisor's
//! own types are fuzzed in its crate (`services/supervisor/src/fuzz.rs`).
//!
//! The case counts keep this binary to about a second in release; `INS_FUZZ_SCALE=50` runs
//! fifty times as many.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

use ins_messages::layout::Layout as _;
use ins_messages::{Checkpoint, StageId};
use ins_runtime::checkpoint::{self, DECODE_LIMIT};
use ins_runtime::state_file::{self, Kind, StateFileError};
use ins_runtime::{CheckpointError, InputPosition};
use proptest::prelude::*;
use proptest::sample::Index;
use serde::{Deserialize, Serialize};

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

/// The most one read may allocate at once: a length field inside a payload can make the
/// decoder allocate up to [`DECODE_LIMIT`] (16 MiB) before it finds the bytes missing; the file
/// itself is read as it is on disk (the files here are a few kilobytes), never at the size its
/// header claims. Twice the limit leaves room for the reader's own buffers.
const ALLOCATION_BOUND: usize = 2 * DECODE_LIMIT;

fn cases(n: u32) -> u32 {
    let scale = std::env::var("INS_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse::<u32>().ok());
    n.saturating_mul(scale.unwrap_or(1).max(1))
}

// ---------------------------------------------------------------------------------------------
// Payloads and files.

/// Shaped like the supervisor's `StoredRun` (`run.plan`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PlanLike {
    origin: String,
    text: String,
    base: PathBuf,
    set: Vec<String>,
    initial_attitude: Option<[f64; 3]>,
    initial_velocity: [f64; 3],
}

/// Shaped like the supervisor's `ResumeState` (`resume.state`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ResumeLike {
    complete: bool,
    snapshot: Option<SnapshotLike>,
    checkpoints: Vec<(String, Vec<u8>)>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct SnapshotLike {
    next_seq: u64,
    answers: Vec<(u64, Vec<u8>)>,
    transitions: Vec<(u64, f64, u32, u32, String)>,
    positions: Vec<(String, Option<InputPosition>)>,
    holes: Vec<(u64, u64)>,
    status: Option<u32>,
}

const FINGERPRINT: u64 = 0x1234_5678_9abc_def0;

fn a_checkpoint() -> Checkpoint {
    let mut cp = Checkpoint::default();
    cp.header.stage = StageId::Navigation as u16;
    cp.header.imu_seq = 1234;
    cp.header.sensor_time_ns = 5_000_000;
    cp.format = 2;
    cp.set_instance("navigation");
    let state = checkpoint::to_bytes(&(vec![1.5f64; 40], "state", Some(7u64))).unwrap();
    assert!(cp.set_bytes(&state));
    cp
}

fn plan_like() -> PlanLike {
    PlanLike {
        origin: "launch/default.toml".into(),
        text: "[site]\nlat_deg = 45.0\nlon_deg = 10.0\n".repeat(4),
        base: "/home/ins/launch".into(),
        set: vec!["site.lat_deg=45.5".into(), "source.kind=\"sim\"".into()],
        initial_attitude: Some([1.0, -2.0, 30.0]),
        initial_velocity: [0.0; 3],
    }
}

fn resume_like() -> ResumeLike {
    ResumeLike {
        complete: false,
        snapshot: Some(SnapshotLike {
            next_seq: 4000,
            answers: vec![(10, vec![1, 2, 3]), (20, vec![4; 30])],
            transitions: vec![(100, 0.5, 1, 2, "fine leveling".into())],
            positions: vec![
                (
                    "ins/v1/imu/raw".into(),
                    Some(InputPosition {
                        key: 3999,
                        stream_seq: 3999,
                    }),
                ),
                ("ins/v1/supervisor/mode".into(), None),
            ],
            holes: vec![(5, 9)],
            status: Some(3),
        }),
        checkpoints: vec![
            (
                "navigation".into(),
                state_file::checkpoint_to_bytes(&a_checkpoint()),
            ),
            ("attitude".into(), vec![0; 50]),
        ],
    }
}

/// FNV-1a 64 of `bytes`, written out (the state file's checksum).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A state file: the 40-byte header (magic, version 1, kind, fingerprint, payload length,
/// checksum) and the payload; `claimed` replaces the length field.
fn state_file_bytes(kind: Kind, fingerprint: u64, payload: &[u8], claimed: Option<u64>) -> Vec<u8> {
    let mut f = b"INSSTATE".to_vec();
    f.extend(1u32.to_le_bytes());
    f.extend((kind as u32).to_le_bytes());
    f.extend(fingerprint.to_le_bytes());
    f.extend(claimed.unwrap_or(payload.len() as u64).to_le_bytes());
    f.extend(fnv1a(payload).to_le_bytes());
    f.extend(payload);
    f
}

#[derive(Debug, Clone, Copy)]
enum Base {
    Checkpoint,
    Plan,
    Resume,
}

impl Base {
    fn kind(self) -> Kind {
        match self {
            Base::Checkpoint => Kind::Checkpoint,
            Base::Plan => Kind::Plan,
            Base::Resume => Kind::Supervisor,
        }
    }

    fn fingerprint(self) -> u64 {
        match self {
            Base::Checkpoint => Checkpoint::FINGERPRINT,
            _ => FINGERPRINT,
        }
    }

    fn payload(self) -> Vec<u8> {
        match self {
            Base::Checkpoint => state_file::checkpoint_to_bytes(&a_checkpoint()),
            Base::Plan => checkpoint::to_bytes(&plan_like()).unwrap(),
            Base::Resume => checkpoint::to_bytes(&resume_like()).unwrap(),
        }
    }
}

/// One change to a file (positions within the file; `payload` ones keep the checksum valid).
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    Insert(Index, u8),
    Delete(Index),
    Truncate(Index),
    RandomBytes(Index, Vec<u8>),
    /// The length field says this.
    Claim(u64),
    /// A payload byte changed, the checksum recomputed.
    PayloadBit(Index, u8),
    /// Payload bytes overwritten, the checksum recomputed.
    PayloadBytes(Index, Vec<u8>),
    /// The payload cut, length and checksum recomputed.
    PayloadCut(Index),
    /// The whole payload random, length and checksum recomputed.
    PayloadRandom(Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let claim = prop_oneof![
        Just(1u64 << 60),
        Just(u64::MAX),
        Just(1u64 << 32),
        Just((1u64 << 24) + 1),
        any::<u64>(),
        0u64..5000,
    ];
    prop_oneof![
        3 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => any::<Index>().prop_map(Mutation::Delete),
        2 => any::<Index>().prop_map(Mutation::Truncate),
        1 => (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..32))
            .prop_map(|(i, b)| Mutation::RandomBytes(i, b)),
        2 => claim.prop_map(Mutation::Claim),
        4 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::PayloadBit(i, b)),
        2 => (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, b)| Mutation::PayloadBytes(i, b)),
        2 => any::<Index>().prop_map(Mutation::PayloadCut),
        1 => proptest::collection::vec(any::<u8>(), 0..400).prop_map(Mutation::PayloadRandom),
    ]
}

const HEADER_LEN: usize = 40;

/// Applies `m` to `file` (a state file of `kind`/`fingerprint` when it still has a header).
fn apply(file: &mut Vec<u8>, m: &Mutation, kind: Kind, fingerprint: u64) {
    let at = |i: &Index, len: usize| i.index(len + 1);
    let payload = |file: &Vec<u8>| file.get(HEADER_LEN..).unwrap_or_default().to_vec();
    let reframe = |p: &[u8]| state_file_bytes(kind, fingerprint, p, None);
    match m {
        Mutation::FlipBit(i, b) if !file.is_empty() => {
            let k = i.index(file.len());
            file[k] ^= 1 << b;
        }
        Mutation::Insert(i, b) => {
            let k = at(i, file.len());
            file.insert(k, *b);
        }
        Mutation::Delete(i) if !file.is_empty() => {
            file.remove(i.index(file.len()));
        }
        Mutation::Truncate(i) => file.truncate(at(i, file.len())),
        Mutation::RandomBytes(i, b) => {
            let k = at(i, file.len());
            let end = (k + b.len()).min(file.len());
            file.splice(k..end, b.iter().copied());
        }
        Mutation::Claim(n) if file.len() >= 32 => file[24..32].copy_from_slice(&n.to_le_bytes()),
        Mutation::PayloadBit(i, b) => {
            let mut p = payload(file);
            if !p.is_empty() {
                let k = i.index(p.len());
                p[k] ^= 1 << b;
            }
            *file = reframe(&p);
        }
        Mutation::PayloadBytes(i, b) => {
            let mut p = payload(file);
            let k = at(i, p.len());
            let end = (k + b.len()).min(p.len());
            p.splice(k..end, b.iter().copied());
            *file = reframe(&p);
        }
        Mutation::PayloadCut(i) => {
            let mut p = payload(file);
            p.truncate(at(i, p.len()));
            *file = reframe(&p);
        }
        Mutation::PayloadRandom(p) => *file = reframe(p),
        _ => {}
    }
}

// ---------------------------------------------------------------------------------------------
// Properties.

fn names_the_file(text: &str, path: &Path) -> Result<(), TestCaseError> {
    let name = path.display().to_string();
    prop_assert!(text.contains(&name), "{text:?} does not name {name}");
    Ok(())
}

/// Reads the file at `path` as `base` would be read (state file, then its payload decoded),
/// checking that an error names the file; the largest allocation is returned.
fn read_as(base: Base, path: &Path) -> Result<usize, TestCaseError> {
    let (result, largest) = largest_allocation(|| -> Result<(), String> {
        let origin = path.display().to_string();
        let decode_err = |e: CheckpointError| e.to_string();
        match base {
            Base::Checkpoint => state_file::read_checkpoint(path)
                .map(drop)
                .map_err(|e| e.to_string()),
            Base::Plan => {
                let payload =
                    state_file::read(path, Kind::Plan, FINGERPRINT).map_err(|e| e.to_string())?;
                checkpoint::from_bytes::<PlanLike>(&payload, &origin)
                    .map(drop)
                    .map_err(decode_err)
            }
            Base::Resume => {
                let payload = state_file::read(path, Kind::Supervisor, FINGERPRINT)
                    .map_err(|e| e.to_string())?;
                let state =
                    checkpoint::from_bytes::<ResumeLike>(&payload, &origin).map_err(decode_err)?;
                // The checkpoints inside, as the supervisor reads them.
                for (_, bytes) in &state.checkpoints {
                    state_file::checkpoint_from_bytes(bytes, path).map_err(|e| e.to_string())?;
                }
                Ok(())
            }
        }
    });
    if let Err(text) = result {
        names_the_file(&text, path)?;
    }
    Ok(largest)
}

thread_local! {
    /// A folder for the files of one test thread (removed when the thread ends).
    static SCRATCH: tempfile::TempDir = tempfile::tempdir().unwrap();
}

fn base() -> impl Strategy<Value = Base> {
    prop_oneof![Just(Base::Checkpoint), Just(Base::Plan), Just(Base::Resume)]
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(1000),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// A valid file changed in one to six places: an error naming the file (or the value),
    /// never a panic, never an allocation near a claimed size.
    #[test]
    fn mutated_state_files_give_errors_naming_the_file(
        base in base(),
        mutations in proptest::collection::vec(mutation(), 1..6),
    ) {
        let path = SCRATCH.with(|d| d.path().join("resume.state"));
        let mut file = state_file_bytes(base.kind(), base.fingerprint(), &base.payload(), None);
        for m in &mutations {
            apply(&mut file, m, base.kind(), base.fingerprint());
        }
        std::fs::write(&path, &file).unwrap();
        let largest = read_as(base, &path)?;
        prop_assert!(largest < ALLOCATION_BOUND, "{largest} bytes in one allocation");
    }

    /// Random bytes as a payload decoded directly, without the file around it.
    #[test]
    fn random_payloads_decode_to_errors_naming_the_origin(
        bytes in prop_oneof![
            proptest::collection::vec(any::<u8>(), 0..600),
            // Varint length prefixes (251: u16, 252: u32, 253: u64 follows) at the front.
            (proptest::sample::select(vec![251u8, 252, 253]), proptest::collection::vec(any::<u8>(), 0..64))
                .prop_map(|(p, rest)| [vec![1, p], rest].concat()),
        ],
        stage in any::<u16>(),
        format in 0u32..4,
    ) {
        let path = Path::new("/var/lib/ins/state/resume.state");
        let (checked, largest) = largest_allocation(|| -> Result<(), TestCaseError> {
            if let Err(e) = state_file::checkpoint_from_bytes(&bytes, path) {
                names_the_file(&e.to_string(), path)?;
            }
            if let Err(e) = checkpoint::from_bytes::<ResumeLike>(&bytes, "resume.state") {
                prop_assert!(e.to_string().starts_with("resume.state: "), "{e}");
            }
            if let Err(e) = checkpoint::from_bytes::<PlanLike>(&bytes, "run.plan") {
                prop_assert!(e.to_string().starts_with("run.plan: "), "{e}");
            }
            // A checkpoint sample carrying the bytes, decoded as a stage's state.
            let mut cp = Checkpoint::default();
            cp.header.stage = stage % 8;
            cp.format = format;
            if cp.set_bytes(&bytes) {
                let r = checkpoint::decode::<ResumeLike>(&cp, StageId::Navigation, 2, "cp");
                if let Err(e) = r {
                    prop_assert!(e.to_string().starts_with("cp: "), "{e}");
                }
            }
            Ok(())
        });
        checked?;
        prop_assert!(largest < ALLOCATION_BOUND, "{largest} bytes in one allocation");
    }
}

// ---------------------------------------------------------------------------------------------
// Cases kept as plain tests.

/// A header claiming 2^60 payload bytes: torn, named, and nothing of that size allocated.
#[test]
fn a_header_claiming_an_exabyte_is_torn_without_allocating_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("navigation.ckpt");
    let payload = state_file::checkpoint_to_bytes(&a_checkpoint());
    let file = state_file_bytes(
        Kind::Checkpoint,
        Checkpoint::FINGERPRINT,
        &payload,
        Some(1 << 60),
    );
    std::fs::write(&path, file).unwrap();
    let (r, largest) = largest_allocation(|| state_file::read_checkpoint(&path));
    let e = r.unwrap_err();
    assert!(matches!(e, StateFileError::Torn { .. }), "{e}");
    assert!(e.to_string().contains(&path.display().to_string()), "{e}");
    assert!(largest < 1 << 20, "{largest} bytes");
}

/// Found by the fuzzing (it aborted the test process): a string whose length prefix claims
/// 2^60 bytes, in a payload with a valid checksum. bincode allocated the claimed length before
/// reading; the decode limit now refuses it with an error naming the file.
#[test]
fn a_string_claiming_an_exabyte_is_refused_by_the_decode_limit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("navigation.ckpt");
    // DiskCheckpoint { stage: 1, instance: <2^60 bytes>, .. }: varint 253 = a u64 follows.
    let mut payload = vec![1u8, 253];
    payload.extend((1u64 << 60).to_le_bytes());
    payload.extend(b"navigation");
    std::fs::write(
        &path,
        state_file_bytes(Kind::Checkpoint, Checkpoint::FINGERPRINT, &payload, None),
    )
    .unwrap();
    let (r, largest) = largest_allocation(|| state_file::read_checkpoint(&path));
    let e = r.unwrap_err();
    assert!(matches!(e, StateFileError::Decode { .. }), "{e}");
    assert!(e.to_string().contains(&path.display().to_string()), "{e}");
    assert!(largest < 1 << 20, "{largest} bytes");
    // The same through the generic decoder, for any serde type with a string.
    let r = largest_allocation(|| checkpoint::from_bytes::<PlanLike>(&payload[1..], "run.plan"));
    assert!(r.0.unwrap_err().to_string().starts_with("run.plan: "));
    assert!(r.1 < 1 << 20, "{} bytes", r.1);
    // A claim just under the limit is allocated and then found short: bounded by the limit.
    let mut payload = vec![1u8, 253];
    payload.extend((DECODE_LIMIT as u64 - 64).to_le_bytes());
    let r = largest_allocation(|| state_file::checkpoint_from_bytes(&payload, &path));
    assert!(r.0.is_err());
    assert!(r.1 <= DECODE_LIMIT, "{} bytes", r.1);
}

/// The valid files the fuzzing starts from are read back whole (the mirrors decode).
#[test]
fn the_seed_files_are_valid() {
    let dir = tempfile::tempdir().unwrap();
    for base in [Base::Checkpoint, Base::Plan, Base::Resume] {
        let path = dir.path().join("seed");
        let file = state_file_bytes(base.kind(), base.fingerprint(), &base.payload(), None);
        std::fs::write(&path, file).unwrap();
        let payload = state_file::read(&path, base.kind(), base.fingerprint()).unwrap();
        match base {
            Base::Checkpoint => assert_eq!(
                state_file::read_checkpoint(&path).unwrap().bytes(),
                a_checkpoint().bytes()
            ),
            Base::Plan => assert_eq!(
                checkpoint::from_bytes::<PlanLike>(&payload, "p").unwrap(),
                plan_like()
            ),
            Base::Resume => assert_eq!(
                checkpoint::from_bytes::<ResumeLike>(&payload, "r").unwrap(),
                resume_like()
            ),
        }
    }
    assert_eq!(
        fnv1a(b"abc"),
        ins_messages::layout::fnv1a_bytes(b"abc"),
        "the checksum written out here is the state file's"
    );
}
