//! Fuzzed readers (issue 19, item 6) of the supervisor: the launch file ([`launch::load_text`]
//! with `--set KEY=VALUE` overrides) and the state files of `--resume` (`run.plan`,
//! `resume.state`, read by [`read_plan`] and [`read_resume`], and the checkpoints inside).
//! Never a panic, never a large allocation; a launch file error names the file and the key or
//! the line, a state file error names the file.
//!
//! A unit-test module rather than a file of `tests/`: `ins` is a binary crate, so only its own
//! tests reach these functions. The counting allocator below is the global allocator of the
//! unit-test binary; it measures only a thread inside [`largest_allocation`], so the other unit
//! tests running beside it are not affected.
//!
//! Seeds: the valid and invalid launch files of `tests/launch/`, the files of `launch/` (and
//! copies whose stage executables are `/bin/true`, so a whole plan can check out), a stored
//! plan and resume state. The case counts keep these tests to about a second in release;
//! `INS_FUZZ_SCALE=50` runs fifty times as many.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ins_messages::layout::fnv1a;
use ins_messages::{Checkpoint, StageId};
use ins_runtime::config::{ConfigError, parse_toml};
use ins_runtime::state_file::{self, Kind};
use proptest::prelude::*;
use proptest::sample::Index;

use crate::launch;
use crate::run::{ResumeState, StoredRun, read_plan, read_resume};

// ---------------------------------------------------------------------------------------------
// The counting allocator.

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

/// A launch file and its overrides are parsed from text of at most a few hundred kilobytes
/// here; the TOML parser's buffers are proportional to it, so 8 MiB in one allocation would
/// mean a length taken from the input, not from its size.
const LAUNCH_ALLOCATION_BOUND: usize = 8 << 20;

/// A state file's payload is decoded with the runtime's limit
/// ([`ins_runtime::checkpoint::DECODE_LIMIT`], 16 MiB): that much at most on a lying length
/// field, twice that leaves room for the reader's own buffers.
const STATE_ALLOCATION_BOUND: usize = 2 * ins_runtime::checkpoint::DECODE_LIMIT;

fn cases(n: u32) -> u32 {
    let scale = std::env::var("INS_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse::<u32>().ok());
    n.saturating_mul(scale.unwrap_or(1).max(1))
}

// ---------------------------------------------------------------------------------------------
// Mutations of text (as bytes; the result is read as UTF-8, lossily, as a file would be).

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    Insert(Index, u8),
    Delete(Index),
    Truncate(Index),
    DuplicateLine(Index),
    RemoveLine(Index),
    SwapLines(Index, Index),
    LongLine(Index, String, usize),
    RandomBytes(Index, Vec<u8>),
    Unicode(Index, String),
    /// The value of a `key = value` line replaced.
    ReplaceValue(Index, String),
    /// The key of a `key = value` line replaced.
    RenameKey(Index, String),
    /// A TOML-ish line inserted.
    InsertLine(Index, String),
}

/// Keys of launch files, and a few near misses.
const KEYS: &[&str] = &[
    "runtime",
    "domain",
    "heartbeat_ms",
    "lossless_give_up_ms",
    "stale_after_ms",
    "log_format",
    "mlock",
    "site",
    "lat_deg",
    "lon_deg",
    "height_m",
    "source",
    "kind",
    "path",
    "format",
    "scenario",
    "grade",
    "duration_s",
    "rate_hz",
    "attitude_deg",
    "seed",
    "realtime",
    "speed",
    "baro",
    "baud",
    "addr",
    "protocol",
    "mount",
    "stop_after_s",
    "mode_plan",
    "checkpoint_s",
    "coarse_leveling",
    "fine_leveling",
    "gyrocompassing",
    "min_s",
    "max_s",
    "on_motion",
    "on_timeout",
    "imu_stopped_ms",
    "stages",
    "driver",
    "calibration",
    "alignment",
    "attitude",
    "navigation",
    "health",
    "exe",
    "args",
    "restart",
    "policy",
    "max",
    "window_s",
    "backoff_ms",
    "cpus",
    "rt_priority",
    "output",
    "dir",
    "record",
    "lat",
    "Site",
    "stages.driver",
    "\"quoted key\"",
    "é",
];

/// Values at the edges: out of range, not finite, other types, odd strings.
const VALUES: &[&str] = &[
    "1e400",
    "nan",
    "-inf",
    "+inf",
    "0",
    "-0.0",
    "-1",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551616",
    "1e-320",
    "0x7fffffff",
    "1_000",
    "\"\"",
    "\"x\"",
    "\"\\u0000\"",
    "\"auto\"",
    "\"/bin/true\"",
    "\"../nope\"",
    "\"sim\"",
    "\"replay\"",
    "\"recording\"",
    "\"serial\"",
    "\"udp\"",
    "\"road\"",
    "\"never\"",
    "\"always\"",
    "\"fault\"",
    "\"FLU\"",
    "\"FRD\"",
    "\"XYZ\"",
    "\"0.0.0.0:16000\"",
    "\"[::1]:99999\"",
    "[]",
    "[[]]",
    "[1, 2, 3]",
    "[0.0, 0.0, 1e300]",
    "[1.0, \"a\"]",
    "[0, 0, 0, 0]",
    "{}",
    "{ min_s = 5.0, max_s = 1.0 }",
    "{ policy = \"x\", max = 1000 }",
    "true",
    "1979-05-27T07:32:00Z",
    "07:32:00",
    "'''\nmulti\nline'''",
    "\"\"\"\n\"\"\"",
];

fn toml_line() -> impl Strategy<Value = String> {
    let key = proptest::sample::select(KEYS.to_vec());
    let value = proptest::sample::select(VALUES.to_vec());
    prop_oneof![
        (key.clone(), value.clone()).prop_map(|(k, v)| format!("{k} = {v}")),
        (key.clone(), key.clone(), value).prop_map(|(a, b, v)| format!("{a}.{b} = {v}")),
        key.clone().prop_map(|k| format!("[{k}]")),
        (key.clone(), key.clone()).prop_map(|(a, b)| format!("[{a}.{b}]")),
        key.prop_map(|k| format!("[[{k}]]")),
        Just("[".to_string()),
        Just("= 1".to_string()),
        any::<String>(),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => any::<Index>().prop_map(Mutation::Delete),
        1 => any::<Index>().prop_map(Mutation::Truncate),
        1 => any::<Index>().prop_map(Mutation::DuplicateLine),
        2 => any::<Index>().prop_map(Mutation::RemoveLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        1 => (any::<Index>(), "[a-z\" =\\[\\],.]{1,4}", 1_000usize..20_000)
            .prop_map(|(i, p, n)| Mutation::LongLine(i, p, n)),
        1 => (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..32))
            .prop_map(|(i, b)| Mutation::RandomBytes(i, b)),
        1 => (any::<Index>(), any::<String>()).prop_map(|(i, s)| Mutation::Unicode(i, s)),
        4 => (any::<Index>(), proptest::sample::select(VALUES.to_vec()))
            .prop_map(|(i, v)| Mutation::ReplaceValue(i, v.to_string())),
        2 => (any::<Index>(), proptest::sample::select(KEYS.to_vec()))
            .prop_map(|(i, k)| Mutation::RenameKey(i, k.to_string())),
        2 => (any::<Index>(), toml_line()).prop_map(|(i, l)| Mutation::InsertLine(i, l)),
    ]
}

fn split_lines(bytes: &[u8]) -> Vec<Vec<u8>> {
    bytes
        .split_inclusive(|&b| b == b'\n')
        .map(<[u8]>::to_vec)
        .collect()
}

/// The lines holding `=`, by index.
fn assignments(lines: &[Vec<u8>]) -> Vec<usize> {
    (0..lines.len())
        .filter(|&k| lines[k].contains(&b'='))
        .collect()
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let at = |i: &Index, len: usize| i.index(len + 1);
    let mut lines = split_lines(bytes);
    match m {
        Mutation::FlipBit(i, b) if !bytes.is_empty() => {
            let k = i.index(bytes.len());
            bytes[k] ^= 1 << b;
            return;
        }
        Mutation::Insert(i, b) => {
            let k = at(i, bytes.len());
            bytes.insert(k, *b);
            return;
        }
        Mutation::Delete(i) if !bytes.is_empty() => {
            bytes.remove(i.index(bytes.len()));
            return;
        }
        Mutation::Truncate(i) => {
            bytes.truncate(at(i, bytes.len()));
            return;
        }
        Mutation::RandomBytes(i, b) => {
            let k = at(i, bytes.len());
            let end = (k + b.len()).min(bytes.len());
            bytes.splice(k..end, b.iter().copied());
            return;
        }
        Mutation::Unicode(i, s) => {
            let k = at(i, bytes.len());
            bytes.splice(k..k, s.bytes());
            return;
        }
        Mutation::DuplicateLine(i) if !lines.is_empty() => {
            let k = i.index(lines.len());
            let line = lines[k].clone();
            lines.insert(k, line);
        }
        Mutation::RemoveLine(i) if !lines.is_empty() => {
            lines.remove(i.index(lines.len()));
        }
        Mutation::SwapLines(i, j) if !lines.is_empty() => {
            let (a, b) = (i.index(lines.len()), j.index(lines.len()));
            lines.swap(a, b);
        }
        Mutation::LongLine(i, p, n) => {
            let k = at(i, lines.len());
            lines.insert(k, format!("{}\n", p.repeat(*n)).into_bytes());
        }
        Mutation::InsertLine(i, l) => {
            let k = at(i, lines.len());
            lines.insert(k, format!("{l}\n").into_bytes());
        }
        Mutation::ReplaceValue(i, v) | Mutation::RenameKey(i, v) => {
            let with = assignments(&lines);
            if with.is_empty() {
                return;
            }
            let line = &mut lines[with[i.index(with.len())]];
            let eq = line.iter().position(|&b| b == b'=').expect("an `=`");
            if let Mutation::ReplaceValue(..) = m {
                line.splice(eq + 1.., format!(" {v}\n").into_bytes());
            } else {
                line.splice(..eq, format!("{v} ").into_bytes());
            }
        }
        _ => return,
    }
    *bytes = lines.concat();
}

// ---------------------------------------------------------------------------------------------
// Launch files.

struct Seed {
    name: String,
    text: String,
    base: PathBuf,
}

fn launch_seeds() -> &'static [Seed] {
    static SEEDS: OnceLock<Vec<Seed>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut seeds = Vec::new();
        for dir in [
            root.join("tests/launch"),
            root.join("../../launch"),
            root.join("../../launch/systemd"),
        ] {
            let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
                .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect();
            files.sort();
            for path in files {
                let text = std::fs::read_to_string(&path).unwrap();
                let name = path.file_name().unwrap().to_string_lossy().into_owned();
                // A copy whose stages are an executable that exists here.
                let runnable: String = text
                    .lines()
                    .map(|l| {
                        if l.trim_start().starts_with("exe =") {
                            "exe = \"/bin/true\"".to_string()
                        } else {
                            l.to_string()
                        }
                    })
                    .collect::<Vec<_>>()
                    .join("\n");
                seeds.push(Seed {
                    name: format!("runnable-{name}"),
                    text: runnable,
                    base: dir.clone(),
                });
                seeds.push(Seed {
                    name,
                    text,
                    base: dir.clone(),
                });
            }
        }
        assert!(seeds.len() > 10, "the launch file seeds are missing");
        seeds
    })
}

/// The runnable copies of the valid seeds check out, so the fuzzing reaches whole plans.
#[test]
fn the_runnable_valid_seeds_load() {
    for name in ["runnable-valid-minimal.toml", "runnable-default.toml"] {
        let seed = launch_seeds().iter().find(|s| s.name == name).unwrap();
        launch::load_text(&seed.name, &seed.text, &seed.base, &[]).unwrap();
    }
}

/// A `--set` argument: a dotted key of launch-file keys and a value, or something odd.
fn override_arg() -> impl Strategy<Value = String> {
    let key = proptest::collection::vec(proptest::sample::select(KEYS.to_vec()), 1..4)
        .prop_map(|k| k.join("."));
    prop_oneof![
        6 => (key.clone(), proptest::sample::select(VALUES.to_vec()))
            .prop_map(|(k, v)| format!("{k}={v}")),
        1 => (key.clone(), any::<String>()).prop_map(|(k, v)| format!("{k}={v}")),
        1 => key.prop_map(|k| format!("{k}..x=1")),
        1 => any::<String>(),
        1 => Just("=".to_string()),
    ]
}

/// The error names its file (the launch file, or `--set` for an override) and a key or a
/// line within the text.
fn check_launch(seed: &Seed, text: &str, overrides: &[String]) -> Result<(), TestCaseError> {
    let (result, largest) =
        largest_allocation(|| launch::load_text(&seed.name, text, &seed.base, overrides));
    prop_assert!(
        largest < LAUNCH_ALLOCATION_BOUND,
        "{largest} bytes in one allocation"
    );
    let Err(e) = result else {
        return Ok(());
    };
    let shown = e.to_string();
    prop_assert!(
        e.file == seed.name || e.file == "--set",
        "names {} for {}: {shown}",
        e.file,
        seed.name
    );
    prop_assert!(shown.starts_with(&e.file), "{shown}");
    prop_assert!(!e.reason.trim().is_empty(), "no reason: {shown}");
    prop_assert!(
        !e.key.is_empty() || e.line.is_some() || e.file == "--set",
        "names neither a key nor a line: {shown}"
    );
    if let Some(line) = e.line {
        let lines = text.lines().count().max(1);
        prop_assert!(
            line >= 1 && line <= lines + 1,
            "line {line} of {lines}: {shown}"
        );
        // A line is one of the file's own, not of the text rewritten with the overrides: the
        // file alone has the problem there, as a launch file or as TOML.
        if !overrides.is_empty() {
            let same = |a: &ConfigError| a.line == e.line && a.reason == e.reason;
            let alone = launch::load_text(&seed.name, text, &seed.base, &[]).err();
            let as_toml = parse_toml::<toml::Table>(text, &seed.name).err();
            prop_assert!(
                alone.as_ref().is_some_and(same) || as_toml.as_ref().is_some_and(same),
                "a line of the rewritten text: {shown} (the file alone: {alone:?})"
            );
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(700),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// A launch file changed in one to six places, sometimes with overrides.
    #[test]
    fn mutated_launch_files_give_errors_naming_file_and_key(
        seed in any::<Index>(),
        mutations in proptest::collection::vec(mutation(), 1..6),
        overrides in prop_oneof![
            3 => Just(Vec::new()),
            1 => proptest::collection::vec(override_arg(), 1..4),
        ],
    ) {
        let seeds = launch_seeds();
        let seed = &seeds[seed.index(seeds.len())];
        let mut bytes = seed.text.clone().into_bytes();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        let text = String::from_utf8_lossy(&bytes);
        check_launch(seed, &text, &overrides)?;
    }

    /// Overrides alone on an intact (runnable) launch file.
    #[test]
    fn random_overrides_give_errors_naming_set_and_key(
        seed in any::<Index>(),
        overrides in proptest::collection::vec(override_arg(), 1..6),
    ) {
        let seeds = launch_seeds();
        let seed = &seeds[seed.index(seeds.len())];
        check_launch(seed, &seed.text, &overrides)?;
    }

    /// TOML-ish text: lines of launch-file keys, values and tables, or random text.
    #[test]
    fn toml_ish_text_gives_errors_naming_file_and_key(
        lines in proptest::collection::vec(toml_line(), 0..40),
        after_seed in any::<bool>(),
    ) {
        let seed = &launch_seeds()[0];
        let mut text = if after_seed { seed.text.clone() } else { String::new() };
        for l in &lines {
            text.push('\n');
            text.push_str(l);
        }
        check_launch(seed, &text, &[])?;
    }
}

/// Found by the fuzzing: with an override, a problem of the file was reported at a line of
/// the text rewritten with the override (`toml::to_string` orders it anew), not the file's.
/// Now the line is the file's own, or none when the problem comes with the override.
#[test]
fn with_overrides_an_error_gives_no_line_of_the_rewritten_text() {
    let seed = launch_seeds()
        .iter()
        .find(|s| s.name == "runnable-valid-minimal.toml")
        .unwrap();
    let text = format!("{}\n[output]\nrecrod = \"x.mcap\"\n", seed.text);
    let alone = launch::load_text(&seed.name, &text, &seed.base, &[]).unwrap_err();
    assert_eq!(alone.line, Some(text.lines().count()), "{alone}");
    let set = ["site.height_m=5".to_string()];
    let e = launch::load_text(&seed.name, &text, &seed.base, &set).unwrap_err();
    assert_eq!(
        (e.line, e.key.as_str()),
        (alone.line, "output.recrod"),
        "{e}"
    );
    assert!(e.reason.contains("recrod"), "{e}");
    // A problem the override brings has no line of the file: the key names it.
    let set = [r#"site.lat_deg="north""#.to_string()];
    let e = launch::load_text(&seed.name, &seed.text, &seed.base, &set).unwrap_err();
    assert_eq!((e.line, e.key.as_str()), (None, "site.lat_deg"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// The state files of `--resume`.

/// The fingerprint of the supervisor's state files (`FORMAT` of `run/persist.rs`; the seed test
/// below fails if they part).
const FORMAT: u64 = fnv1a("ins::supervisor-state/v1");

fn a_checkpoint(stage: StageId, name: &str) -> Vec<u8> {
    let mut cp = Checkpoint::default();
    cp.header.stage = stage as u16;
    cp.header.imu_seq = 4000;
    cp.format = 1;
    cp.set_instance(name);
    assert!(cp.set_bytes(&ins_runtime::checkpoint::to_bytes(&(vec![0.5f64; 30], name)).unwrap()));
    state_file::checkpoint_to_bytes(&cp)
}

fn stored_run() -> StoredRun {
    let seed = &launch_seeds()[0];
    StoredRun {
        origin: seed.name.clone(),
        text: seed.text.clone(),
        base: seed.base.clone(),
        set: vec!["site.lat_deg=45.5".into()],
        initial_attitude: Some([1.0, 2.0, 30.0]),
        initial_velocity: [0.0; 3],
    }
}

fn resume_state() -> ResumeState {
    ResumeState {
        complete: false,
        snapshot: None,
        checkpoints: vec![
            (
                "navigation".into(),
                a_checkpoint(StageId::Navigation, "navigation"),
            ),
            (
                "attitude".into(),
                a_checkpoint(StageId::Attitude, "attitude"),
            ),
        ],
    }
}

/// A state file of `kind` with `payload` (checksum computed by the runtime's writer).
fn write_state(path: &Path, kind: Kind, payload: &[u8]) {
    state_file::write(path, kind, FORMAT, payload).unwrap();
}

/// FNV-1a 64, written out: garbage payloads get a valid checksum.
fn fnv1a_64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

thread_local! {
    /// A state folder for one test thread (removed when the thread ends).
    static SCRATCH: tempfile::TempDir = tempfile::tempdir().unwrap();
}

/// Reads the plan and the resume state of `dir` as `ins run --resume` does; errors must name
/// their file.
fn check_state_dir(dir: &Path) -> Result<(), TestCaseError> {
    let (checked, largest) = largest_allocation(|| -> Result<(), TestCaseError> {
        if let Err(e) = read_plan(dir) {
            let name = dir.join("run.plan").display().to_string();
            prop_assert!(e.to_string().contains(&name), "{e}");
        }
        match read_resume(dir) {
            Err(e) => {
                let name = dir.join("resume.state").display().to_string();
                prop_assert!(e.to_string().contains(&name), "{e}");
            }
            Ok(state) => {
                let path = dir.join("resume.state");
                for (_, bytes) in &state.checkpoints {
                    if let Err(e) = state_file::checkpoint_from_bytes(bytes, &path) {
                        prop_assert!(e.to_string().contains(&path.display().to_string()), "{e}");
                    }
                }
                // The wire values of a snapshot are read back by length.
                if let Some(s) = &state.snapshot {
                    let _ = s.last_checkpoint.as_ref().map(|p| p.get::<Checkpoint>());
                }
            }
        }
        Ok(())
    });
    checked?;
    prop_assert!(
        largest < STATE_ALLOCATION_BOUND,
        "{largest} bytes in one allocation"
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(500),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// `run.plan` and `resume.state` with bits flipped, bytes changed or cut, the length field
    /// lying, or the payload changed under a valid checksum.
    #[test]
    fn mutated_state_files_give_errors_naming_the_file(
        which in any::<bool>(),
        file_mutations in proptest::collection::vec(
            (any::<Index>(), 0u8..8, any::<bool>()), 0..3),
        payload_mutations in proptest::collection::vec(
            (any::<Index>(), any::<u8>()), 0..4),
        cut in proptest::option::of(any::<Index>()),
        claim in proptest::option::of(prop_oneof![Just(1u64 << 60), any::<u64>()]),
    ) {
        let dir = SCRATCH.with(|d| d.path().to_path_buf());
        let plan = ins_runtime::checkpoint::to_bytes(&stored_run()).unwrap();
        let resume = ins_runtime::checkpoint::to_bytes(&resume_state()).unwrap();
        write_state(&dir.join("run.plan"), Kind::Plan, &plan);
        write_state(&dir.join("resume.state"), Kind::Supervisor, &resume);
        let (name, mut payload) = if which { ("run.plan", plan) } else { ("resume.state", resume) };
        for (i, x) in &payload_mutations {
            if payload.is_empty() {
                break;
            }
            let k = i.index(payload.len());
            payload[k] = payload[k].wrapping_add(x | 1);
        }
        if let Some(i) = cut {
            payload.truncate(i.index(payload.len() + 1));
        }
        let path = dir.join(name);
        let kind = if which { Kind::Plan } else { Kind::Supervisor };
        // Header: magic, version, kind, fingerprint, length, checksum; then the payload.
        let mut file = b"INSSTATE".to_vec();
        file.extend(1u32.to_le_bytes());
        file.extend((kind as u32).to_le_bytes());
        file.extend(FORMAT.to_le_bytes());
        file.extend(claim.unwrap_or(payload.len() as u64).to_le_bytes());
        file.extend(fnv1a_64(&payload).to_le_bytes());
        file.extend(&payload);
        for (i, bit, truncate) in &file_mutations {
            if file.is_empty() {
                break;
            }
            let k = i.index(file.len());
            if *truncate {
                file.truncate(k);
            } else {
                file[k] ^= 1 << bit;
            }
        }
        std::fs::write(&path, &file).unwrap();
        check_state_dir(&dir)?;
    }
}

/// The state file seeds are what the supervisor writes and reads.
#[test]
fn the_state_seeds_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let plan = ins_runtime::checkpoint::to_bytes(&stored_run()).unwrap();
    let resume = ins_runtime::checkpoint::to_bytes(&resume_state()).unwrap();
    write_state(&dir.path().join("run.plan"), Kind::Plan, &plan);
    write_state(&dir.path().join("resume.state"), Kind::Supervisor, &resume);
    assert_eq!(read_plan(dir.path()).unwrap(), stored_run());
    let state = read_resume(dir.path()).unwrap();
    assert_eq!(state.checkpoints.len(), 2);
    for (_, bytes) in &state.checkpoints {
        state_file::checkpoint_from_bytes(bytes, dir.path()).unwrap();
    }
    let file = std::fs::read(dir.path().join("run.plan")).unwrap();
    assert_eq!(file[32..40], fnv1a_64(&plan).to_le_bytes());
}
