//! Fuzzed readers (issue 19, item 6): every reader of outside data in this crate, the replay
//! formats (project CSV, PSINS `.imu`, KF-GINS `.txt`), the height aiding CSV and the Xsens
//! MTData2 decoder, under random and mutated input. Never a panic, never a large allocation,
//! and every error names the file and the line (`name:line: …`).
//!
//! Seeds: the fixtures of `tests/fixtures`, the first 300 lines of the real PSINS file
//! (`/work/shared/data/psins-lasergyro/lasergyro.imu`, when present) and an inline height
//! aiding file. Mutations: bit flips, inserted and deleted bytes, a cut at a random point,
//! duplicated, removed and swapped lines, very long lines, random bytes, random Unicode.
//!
//! Allocations are measured by a counting global allocator: the largest single request made
//! by the parsing thread while it parses (see [`largest_allocation`]).
//!
//! The case counts keep this binary to about a second in release; `INS_FUZZ_SCALE=50` runs
//! fifty times as many (a longer search on a workstation).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::{BufRead, BufReader, Read};
use std::sync::OnceLock;

use ins_imu::baro::BaroReader;
use ins_imu::xsens::{
    Decoder, DecoderConfig, Encoder, Format as XsensFormat, FrameReader, MAX_DATA_LEN, MID_MTDATA2,
    Mount, Mtdata2, ResumePoint, frame_of,
};
use ins_imu::{ErrorPolicy, Format, ImuRecord, Replay, ReplayConfig, ReplayError};
use proptest::prelude::*;
use proptest::sample::Index;

// ---------------------------------------------------------------------------------------------
// The counting allocator.

/// Passes every request to the system allocator; while the current thread is armed (inside
/// [`largest_allocation`]) it notes the largest request. Thread-local, so tests running in
/// parallel in this binary do not see each other's allocations.
struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    // `try_with`: no panic in the allocator while a thread's locals are torn down.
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

/// The largest single allocation the text readers may make: their line buffer holds at most
/// `MAX_LINE_BYTES` (1 MiB, see `ins_imu::replay`) and grows by doubling, and its lossy UTF-8
/// copy is at most three times as long (each invalid byte becomes U+FFFD, 3 bytes). So 8 MiB
/// is a few times what one line can take, and far below what a file without line ends would
/// take if it were held whole (the test below feeds 32 MiB).
const TEXT_ALLOCATION_BOUND: usize = 8 << 20;

/// `n` cases, times `INS_FUZZ_SCALE` if set.
fn cases(n: u32) -> u32 {
    let scale = std::env::var("INS_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse::<u32>().ok());
    n.saturating_mul(scale.unwrap_or(1).max(1))
}

// ---------------------------------------------------------------------------------------------
// Seeds and mutations.

struct Seed {
    name: &'static str,
    format: Option<Format>,
    bytes: Vec<u8>,
}

fn fixture(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// The first `lines` lines of the real PSINS file, if it is there.
fn lasergyro_head(lines: usize) -> Option<Vec<u8>> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/psins-lasergyro/lasergyro.imu"
    );
    let file = std::fs::File::open(path).ok()?;
    let mut out = Vec::new();
    for line in BufReader::new(file).split(b'\n').take(lines) {
        out.extend(line.ok()?);
        out.push(b'\n');
    }
    Some(out)
}

fn baro_seed() -> Vec<u8> {
    let mut s = String::from("# barometric height\nt,h_m,note\n");
    for k in 0..60 {
        s.push_str(&format!(
            "{:.3},{:.2},ok\n",
            1000.0 + 0.5 * k as f64,
            100.0 + 0.01 * k as f64
        ));
    }
    s.into_bytes()
}

/// Name used in messages: `seed.ext` (the extension tells the format).
const BARO: &str = "baro.csv";

fn seeds() -> &'static [Seed] {
    static SEEDS: OnceLock<Vec<Seed>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let mut v: Vec<Seed> = [
            ("static.csv", Format::Csv),
            ("bad_gap.csv", Format::Csv),
            ("bad_header.csv", Format::Csv),
            ("bad_time.csv", Format::Csv),
            ("static.imu", Format::Psins),
            ("bad_fields.imu", Format::Psins),
            ("static_kfgins.txt", Format::KfGins),
            ("bad_nan_kfgins.txt", Format::KfGins),
        ]
        .into_iter()
        .map(|(name, format)| Seed {
            name,
            format: Some(format),
            bytes: fixture(name),
        })
        .collect();
        match lasergyro_head(300) {
            Some(bytes) => v.push(Seed {
                name: "lasergyro.imu",
                format: Some(Format::Psins),
                bytes,
            }),
            None => eprintln!("lasergyro.imu not found: fuzzing without it"),
        }
        v.push(Seed {
            name: BARO,
            format: None,
            bytes: baro_seed(),
        });
        v
    })
}

/// One change to a file.
#[derive(Debug, Clone)]
enum Mutation {
    /// Flip one bit of one byte.
    FlipBit(Index, u8),
    /// Insert a byte.
    Insert(Index, u8),
    /// Delete a byte.
    Delete(Index),
    /// Cut the file here.
    Truncate(Index),
    /// Write a line twice.
    DuplicateLine(Index),
    /// Leave a line out.
    RemoveLine(Index),
    /// Swap two lines.
    SwapLines(Index, Index),
    /// Insert a very long line: `pattern` repeated `repeat` times.
    LongLine(Index, Vec<u8>, usize),
    /// Overwrite bytes with random ones.
    RandomBytes(Index, Vec<u8>),
    /// Insert random Unicode text.
    Unicode(Index, String),
    /// Replace one field (between commas or blanks) of one line with an odd value.
    ReplaceField(Index, Index, &'static str),
}

/// Values at the edges of what the readers take: out of range, not finite, not numbers.
const ODD_FIELDS: [&str; 24] = [
    "1e300",
    "-1e300",
    "1e308",
    "-1e308",
    "1e10",
    "-9.3e9",
    "9223372036.8",
    "1e-7",
    "1e-320",
    "0",
    "-0",
    "nan",
    "inf",
    "-inf",
    "1e19",
    "18446744073709551616",
    "1e",
    "",
    " ",
    "0x10",
    "1,2",
    "1 2",
    "\u{fffd}",
    "9999999999999999999999999999",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        2 => (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        2 => any::<Index>().prop_map(Mutation::Delete),
        1 => any::<Index>().prop_map(Mutation::Truncate),
        1 => any::<Index>().prop_map(Mutation::DuplicateLine),
        1 => any::<Index>().prop_map(Mutation::RemoveLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        1 => (
            any::<Index>(),
            proptest::collection::vec(proptest::sample::select(b"0123456789,.e- \t\r%#".to_vec()), 1..6),
            1_000usize..60_000
        )
            .prop_map(|(i, p, n)| Mutation::LongLine(i, p, n)),
        1 => (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..64))
            .prop_map(|(i, b)| Mutation::RandomBytes(i, b)),
        1 => (any::<Index>(), any::<String>()).prop_map(|(i, s)| Mutation::Unicode(i, s)),
        3 => (any::<Index>(), any::<Index>(), proptest::sample::select(ODD_FIELDS.to_vec()))
            .prop_map(|(l, f, v)| Mutation::ReplaceField(l, f, v)),
    ]
}

/// The lines of `bytes`, each with its `\n` (the last one may lack it).
fn split_lines(bytes: &[u8]) -> Vec<Vec<u8>> {
    bytes
        .split_inclusive(|&b| b == b'\n')
        .map(<[u8]>::to_vec)
        .collect()
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let at = |i: &Index, len: usize| if len == 0 { 0 } else { i.index(len + 1) };
    match m {
        Mutation::FlipBit(i, bit) if !bytes.is_empty() => {
            let k = i.index(bytes.len());
            bytes[k] ^= 1 << bit;
        }
        Mutation::Insert(i, b) => {
            let k = at(i, bytes.len());
            bytes.insert(k, *b);
        }
        Mutation::Delete(i) if !bytes.is_empty() => {
            bytes.remove(i.index(bytes.len()));
        }
        Mutation::Truncate(i) => bytes.truncate(at(i, bytes.len())),
        Mutation::DuplicateLine(i) | Mutation::RemoveLine(i) | Mutation::SwapLines(i, _) => {
            let mut lines = split_lines(bytes);
            if lines.is_empty() {
                return;
            }
            let k = i.index(lines.len());
            match m {
                Mutation::DuplicateLine(_) => {
                    let line = lines[k].clone();
                    lines.insert(k, line);
                }
                Mutation::RemoveLine(_) => {
                    lines.remove(k);
                }
                Mutation::SwapLines(_, j) => {
                    let j = j.index(lines.len());
                    lines.swap(k, j);
                }
                _ => unreachable!(),
            }
            *bytes = lines.concat();
        }
        Mutation::LongLine(i, pattern, repeat) => {
            let k = at(i, bytes.len());
            let mut line = pattern.repeat(*repeat);
            line.push(b'\n');
            bytes.splice(k..k, line);
        }
        Mutation::RandomBytes(i, b) => {
            let k = at(i, bytes.len());
            let end = (k + b.len()).min(bytes.len());
            bytes.splice(k..end, b.iter().copied());
        }
        Mutation::Unicode(i, s) => {
            let k = at(i, bytes.len());
            bytes.splice(k..k, s.bytes());
        }
        Mutation::ReplaceField(l, f, value) => {
            let mut lines = split_lines(bytes);
            if lines.is_empty() {
                return;
            }
            let n = lines.len();
            let line = &mut lines[l.index(n)];
            // Fields: maximal runs of bytes other than commas and blanks.
            let sep = |b: &u8| matches!(b, b',' | b' ' | b'\t' | b'\r' | b'\n');
            let mut fields = Vec::new();
            let mut start = None;
            for (k, b) in line.iter().enumerate() {
                match (start, sep(b)) {
                    (None, false) => start = Some(k),
                    (Some(s0), true) => {
                        fields.push(s0..k);
                        start = None;
                    }
                    _ => {}
                }
            }
            if let Some(s0) = start {
                fields.push(s0..line.len());
            }
            if !fields.is_empty() {
                let r = fields[f.index(fields.len())].clone();
                line.splice(r, value.bytes());
            }
            *bytes = lines.concat();
        }
        _ => {}
    }
}

/// Text made of the pieces of these formats: numbers (odd ones too), separators, comment
/// marks, header names and line ends, so the readers get past their headers more often than
/// with random bytes.
fn token_soup() -> impl Strategy<Value = Vec<u8>> {
    let token = prop_oneof![
        proptest::sample::select(vec![
            "t",
            "dthx",
            "dthy",
            "dthz",
            "dvx",
            "dvy",
            "dvz",
            "h_m",
            "T",
            ",",
            ",,",
            " ",
            "\t",
            "\n",
            "\r\n",
            "\n\n",
            "#",
            "%",
            "0",
            "-0",
            "1",
            "10",
            "9.8",
            "1e308",
            "-1e308",
            "1e-320",
            "nan",
            "NaN",
            "inf",
            "-inf",
            "0x1",
            "1000.01",
            "1000.02",
            "45",
            "\u{feff}",
            "\u{fffd}",
            "é",
            "1_0",
            "+1",
            ".5",
            "5.",
            "1e",
            "999999999999999999999",
        ])
        .prop_map(|s| s.as_bytes().to_vec()),
        (-1e12f64..1e12).prop_map(|x| x.to_string().into_bytes()),
        any::<i64>().prop_map(|x| x.to_string().into_bytes()),
    ];
    proptest::collection::vec(token, 0..400).prop_map(|v| v.concat())
}

// ---------------------------------------------------------------------------------------------
// Properties of the text readers.

/// Lines in `bytes` (a last line without `\n` counts).
fn line_count(bytes: &[u8]) -> u64 {
    split_lines(bytes).len() as u64
}

/// The error names the file and a line of it: `name:line: …`, the line within the file.
fn check_error(e: &ReplayError, name: &str, lines: u64) -> Result<(), TestCaseError> {
    let text = e.to_string();
    let line = e.line();
    prop_assert!(line.is_some(), "no line in {text}");
    let line = line.unwrap_or_default();
    prop_assert!(line <= lines, "line {line} of {lines} in {text}");
    let place = format!("{name}:{line}: ");
    prop_assert!(
        text.starts_with(&place),
        "{text:?} does not start with {place:?}"
    );
    Ok(())
}

/// The records are usable: finite, positive intervals, consecutive numbers, time not going
/// back (strictly forward for PSINS, whose times count from the header's).
fn check_records(records: &[ImuRecord], format: Format) -> Result<(), TestCaseError> {
    for (k, r) in records.iter().enumerate() {
        prop_assert_eq!(r.seq, k as u64);
        prop_assert!(r.dt.is_finite() && r.dt > 0.0, "dt {} in {r:?}", r.dt);
        prop_assert!(r.dtheta.iter().chain(&r.dv).all(|x| x.is_finite()), "{r:?}");
        // Not a saturated time.
        prop_assert!(r.t_ns != i64::MAX && r.t_ns != i64::MIN, "{r:?}");
    }
    for w in records.windows(2) {
        if format == Format::Psins {
            prop_assert!(w[1].t_ns > w[0].t_ns, "{:?} then {:?}", w[0], w[1]);
        } else {
            prop_assert!(w[1].t_ns >= w[0].t_ns, "{:?} then {:?}", w[0], w[1]);
        }
    }
    Ok(())
}

/// Reads `bytes` as `format` under `policy`, checking every error and record.
fn replay_checked(
    name: &str,
    bytes: &[u8],
    format: Format,
    policy: ErrorPolicy,
) -> Result<(), TestCaseError> {
    let lines = line_count(bytes);
    let config = ReplayConfig {
        policy,
        ..ReplayConfig::default()
    };
    let replay = match Replay::from_reader(bytes, name, format, config) {
        Ok(r) => r,
        Err(e) => return check_error(&e, name, lines),
    };
    let nominal = replay.nominal_dt();
    prop_assert!(nominal.is_finite() && nominal > 0.0, "nominal {nominal}");
    let mut records = Vec::new();
    let mut items = 0u64;
    for item in replay {
        items += 1;
        prop_assert!(items <= lines + 1, "more items than lines");
        match item {
            Ok(r) => records.push(r),
            Err(e) => {
                check_error(&e, name, lines)?;
            }
        }
    }
    check_records(&records, format)
}

fn baro_checked(bytes: &[u8]) -> Result<(), TestCaseError> {
    let lines = line_count(bytes);
    let mut reader = match BaroReader::from_reader(bytes, BARO.into()) {
        Ok(r) => r,
        Err(e) => return check_error(&e, BARO, lines),
    };
    let mut items = 0u64;
    let mut last: Option<i64> = None;
    while let Some(item) = reader.next_sample() {
        items += 1;
        prop_assert!(items <= lines, "more items than lines");
        match item {
            Ok(s) => {
                prop_assert!(s.height_m.is_finite());
                prop_assert!(s.line >= 1 && s.line <= lines);
                prop_assert!(last.is_none_or(|t| s.t_ns >= t), "{s:?} after {last:?}");
                last = Some(s.t_ns);
            }
            Err(e) => check_error(&e, BARO, lines)?,
        }
    }
    Ok(())
}

/// Every reader that fits `seed` on `bytes`, both policies, allocation measured.
fn read_as(seed: &Seed, bytes: &[u8]) -> Result<(), TestCaseError> {
    let (result, largest) = largest_allocation(|| -> Result<(), TestCaseError> {
        match seed.format {
            Some(format) => {
                replay_checked(seed.name, bytes, format, ErrorPolicy::Stop)?;
                replay_checked(seed.name, bytes, format, ErrorPolicy::SkipAndCount)
            }
            None => baro_checked(bytes),
        }
    });
    result?;
    prop_assert!(
        largest < TEXT_ALLOCATION_BOUND,
        "{} bytes in one allocation",
        largest
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(1500),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Every seed, changed in one to eight places, read by its own reader.
    #[test]
    fn mutated_files_give_records_or_errors_naming_file_and_line(
        seed in any::<Index>(),
        mutations in proptest::collection::vec(mutation(), 1..8),
    ) {
        let seed = &seeds()[seed.index(seeds().len())];
        let mut bytes = seed.bytes.clone();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        read_as(seed, &bytes)?;
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(400),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Random bytes, random Unicode and format-like token soup, read by every reader, alone
    /// and after the (intact) header of a seed.
    #[test]
    fn random_input_gives_errors_naming_file_and_line(
        body in prop_oneof![
            proptest::collection::vec(any::<u8>(), 0..3000),
            any::<String>().prop_map(String::into_bytes),
            token_soup(),
        ],
        seed in any::<Index>(),
        after_header in any::<bool>(),
    ) {
        let seed = &seeds()[seed.index(seeds().len())];
        let mut bytes = Vec::new();
        if after_header {
            // The seed's first five lines: comments and the header.
            bytes.extend(split_lines(&seed.bytes).into_iter().take(5).flatten());
        }
        bytes.extend(&body);
        read_as(seed, &bytes)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Cases the fuzzing found, kept as plain tests.

/// A file without line ends (a binary file given by mistake) is not read into memory whole:
/// the line is refused at 1 MiB, naming the file and the line.
#[test]
fn a_line_longer_than_the_limit_is_refused_without_holding_it() {
    for (name, format) in [
        ("big.csv", Some(Format::Csv)),
        ("big.imu", Some(Format::Psins)),
        ("big.txt", Some(Format::KfGins)),
        (BARO, None),
    ] {
        // 32 MiB of digits and commas, no line end, after a valid header.
        let header: &[u8] = match format {
            Some(Format::Csv) => b"t,dthx,dthy,dthz,dvx,dvy,dvz\n",
            Some(Format::Psins) => b"% c\n",
            _ => b"",
        };
        let endless = std::io::repeat(b'7').take(32 << 20);
        let reader = BufReader::new(header.chain(endless));
        let (error, largest) = largest_allocation(|| match format {
            Some(f) => Replay::from_reader(reader, name, f, ReplayConfig::default())
                .err()
                .expect("refused"),
            None => BaroReader::from_reader(reader, name.into())
                .err()
                .expect("refused"),
        });
        let text = error.to_string();
        let line = if header.is_empty() { 1 } else { 2 };
        assert!(
            text.starts_with(&format!("{name}:{line}: ")) && text.contains("longer than"),
            "{text}"
        );
        assert!(largest < TEXT_ALLOCATION_BOUND, "{name}: {largest} bytes");
    }
}

/// A line just under the limit is still read (and reported as what it is).
#[test]
fn a_long_line_under_the_limit_is_read() {
    let mut text = b"t,dthx,dthy,dthz,dvx,dvy,dvz\n".to_vec();
    text.extend(b"1,0,0,0,0,0,0,".iter().chain(&vec![b'x'; 1_000_000]));
    text.extend(b"\n2,0,0,0,0,0,0\n3,0,0,0,0,0,0\n");
    let config = ReplayConfig {
        nominal_dt: Some(1.0),
        ..ReplayConfig::default()
    };
    let replay = Replay::from_reader(&text[..], "long.csv", Format::Csv, config).unwrap();
    let records: Vec<_> = replay.collect::<Result<_, _>>().unwrap();
    assert_eq!(records.len(), 3);
}

/// A PSINS header whose start time or interval leaves the nanosecond time base (±292 years)
/// is refused, instead of the sample times overflowing.
#[test]
fn psins_times_beyond_the_nanosecond_range_are_refused() {
    for (line2, what) in [
        ("45 10 100 1e300 10 9.8", "t0"),
        ("45 10 100 -9.3e9 10 9.8", "t0"),
        ("45 10 100 0 1e300 9.8", "interval"),
        ("45 10 100 0 1e-7 9.8", "interval"),
    ] {
        let text = format!("-1 2 -30 0 0 0\n{line2}\n0.001 0.001 0.001 0.1 0.1 0.1\n1 2 3 4 5 6\n");
        let e = Replay::from_reader(
            text.as_bytes(),
            "t.imu",
            Format::Psins,
            ReplayConfig::default(),
        )
        .err()
        .unwrap_or_else(|| panic!("{what}: {line2} accepted"));
        assert!(e.to_string().starts_with("t.imu:2: bad header: "), "{e}");
    }
    // A start time near the end of the range: the samples that still fit are read, then the
    // time base ends with an error naming the line (not a wrapped-around time).
    // t0 0.35 s before the end, 0.1 s samples: three fit, the fourth (file line 7) does not.
    let mut text =
        "-1 2 -30 0 0 0\n45 10 100 9223372036.5 100 9.8\n0.001 0.001 0.001 0.1 0.1 0.1\n"
            .to_string();
    text.push_str(&"1 2 3 4 5 6\n".repeat(5));
    let items: Vec<_> = Replay::from_reader(
        text.as_bytes(),
        "t.imu",
        Format::Psins,
        ReplayConfig::default(),
    )
    .unwrap()
    .collect();
    assert_eq!(items.len(), 4);
    let times: Vec<i64> = items[..3]
        .iter()
        .map(|r| r.as_ref().unwrap().t_ns)
        .collect();
    assert!(times.windows(2).all(|w| w[1] > w[0]), "{times:?}");
    let last = items[3].as_ref().unwrap_err();
    assert!(
        last.to_string().starts_with("t.imu:7: bad header: "),
        "{last}"
    );
}

/// A CSV, KF-GINS or height aiding time beyond the nanosecond time base is a malformed line
/// naming its line, not a saturated time shared by every later sample.
#[test]
fn times_beyond_the_nanosecond_range_are_malformed_lines() {
    let config = ReplayConfig {
        nominal_dt: Some(0.01),
        ..ReplayConfig::default()
    };
    let csv = "t,dthx,dthy,dthz,dvx,dvy,dvz\n1,0,0,0,0,0,0\n1e300,0,0,0,0,0,0\n";
    let e = Replay::from_reader(csv.as_bytes(), "t.csv", Format::Csv, config)
        .unwrap()
        .nth(1)
        .unwrap()
        .unwrap_err();
    assert!(
        e.to_string().starts_with("t.csv:3: malformed line: "),
        "{e}"
    );
    let kf = "1e10 0 0 0 0 0 0\n";
    let e = Replay::from_reader(kf.as_bytes(), "t.txt", Format::KfGins, config)
        .unwrap()
        .next()
        .unwrap()
        .unwrap_err();
    assert!(
        e.to_string().starts_with("t.txt:1: malformed line: "),
        "{e}"
    );
    let baro = "t,h_m\n-1e19,5\n";
    let e = BaroReader::from_reader(baro.as_bytes(), BARO.into())
        .unwrap()
        .next_sample()
        .unwrap()
        .unwrap_err();
    assert!(
        e.to_string().starts_with("baro.csv:2: malformed line: "),
        "{e}"
    );
    // Without a nominal interval, such times do not enter the estimate (an infinite interval
    // between -1e308 and 1e308 would otherwise be the nominal one).
    let csv =
        "t,dthx,dthy,dthz,dvx,dvy,dvz\n-1e308,0,0,0,0,0,0\n1e308,0,0,0,0,0,0\n1e308,0,0,0,0,0,0\n";
    let e = Replay::from_reader(
        csv.as_bytes(),
        "t.csv",
        Format::Csv,
        ReplayConfig::default(),
    )
    .err()
    .unwrap();
    assert!(
        e.to_string()
            .starts_with("t.csv:4: bad header: cannot estimate"),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------------
// The Xsens decoder: frames with a valid checksum around hostile data (what the checksum and
// the random-byte proptests of tests/xsens.rs do not reach), a resumed decoder from any resume
// point, and the buffer bound.

const RATE: f64 = 400.0;

fn some_records(n: u64) -> Vec<ImuRecord> {
    (0..n)
        .map(|k| ImuRecord {
            seq: k,
            t_ns: 0,
            dt: 1.0 / RATE,
            dtheta: [1e-4 * k as f64, -2e-4, 3e-4],
            dv: [0.01, 0.02, 0.0245],
            status: 0,
        })
        .collect()
}

/// A packet identifier: one the decoder reads (any format bits) or any.
fn packet_id() -> impl Strategy<Value = u16> {
    prop_oneof![
        3 => (proptest::sample::select(vec![0x8030u16, 0x4010, 0x1020, 0x1060, 0xE020]), 0u16..16)
            .prop_map(|(id, low)| id | low),
        1 => any::<u16>(),
    ]
}

/// MTData2 data: packets whose size byte may lie about the payload that follows.
fn hostile_data() -> impl Strategy<Value = Vec<u8>> {
    let packet = (
        packet_id(),
        proptest::collection::vec(any::<u8>(), 0..40),
        prop_oneof![3 => Just(None), 1 => any::<u8>().prop_map(Some)],
    )
        .prop_map(|(id, payload, size)| {
            let mut p = id.to_be_bytes().to_vec();
            p.push(size.unwrap_or(payload.len() as u8));
            p.extend(payload);
            p
        });
    proptest::collection::vec(packet, 0..8).prop_map(|v| v.concat())
}

/// One frame of the stream: a good one from the encoder, the encoder's data mutated and framed
/// again with a valid checksum, or hostile data framed with a valid checksum.
#[derive(Debug, Clone)]
enum XFrame {
    Good,
    Mutated(Vec<Mutation>),
    Hostile(Vec<u8>),
}

fn xframe() -> impl Strategy<Value = XFrame> {
    prop_oneof![
        3 => Just(XFrame::Good),
        2 => proptest::collection::vec(mutation(), 1..4).prop_map(XFrame::Mutated),
        1 => hostile_data().prop_map(XFrame::Hostile),
    ]
}

fn check_xsens_records(out: &[ImuRecord]) -> Result<(), TestCaseError> {
    for r in out {
        prop_assert!(r.dt.is_finite() && r.dt > 0.0, "{r:?}");
        prop_assert!(r.dtheta.iter().chain(&r.dv).all(|x| x.is_finite()), "{r:?}");
        // A rotation vector's angle is at most π.
        let angle = r.dtheta.iter().map(|x| x * x).sum::<f64>().sqrt();
        prop_assert!(angle <= std::f64::consts::PI + 1e-9, "{r:?}");
    }
    for w in out.windows(2) {
        prop_assert!(w[1].seq > w[0].seq, "{:?} then {:?}", w[0], w[1]);
        prop_assert!(w[1].t_ns > w[0].t_ns, "{:?} then {:?}", w[0], w[1]);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: cases(300),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Frames that pass the checksum but carry mutated or hostile packets: no panic, and what
    /// comes out is finite, numbered and timed forward; errors name the output and its data id
    /// (or the frame).
    #[test]
    fn xsens_frames_with_a_valid_checksum_and_hostile_data(
        frames in proptest::collection::vec(xframe(), 1..40),
        chunk in 1usize..300,
        float64 in any::<bool>(),
        rate in prop_oneof![Just(Some(RATE)), Just(None)],
    ) {
        let format = if float64 { XsensFormat::Float64 } else { XsensFormat::Float32 };
        let mut enc = Encoder::new(format, Mount::default(), RATE);
        let mut stream = Vec::new();
        for (r, f) in some_records(frames.len() as u64).iter().zip(&frames) {
            let good = enc.frame(r);
            match f {
                XFrame::Good => stream.extend(good),
                XFrame::Mutated(ms) => {
                    // The data between the 4-byte header and the checksum, changed, framed again.
                    let mut data = good[4..good.len() - 1].to_vec();
                    for m in ms {
                        apply(&mut data, m);
                    }
                    data.truncate(MAX_DATA_LEN + 100);
                    stream.extend(frame_of(MID_MTDATA2, &data));
                }
                XFrame::Hostile(data) => stream.extend(frame_of(MID_MTDATA2, data)),
            }
        }
        let config = DecoderConfig { rate_hz: rate, mount: Mount::default() };
        let mut dec = Decoder::new(config);
        let mut out = Vec::new();
        for piece in stream.chunks(chunk) {
            dec.push(piece);
            while let Some(r) = dec.next_record() {
                match r {
                    Ok(r) => out.push(r),
                    Err(e) => {
                        let text = e.to_string();
                        prop_assert!(text.starts_with("Xsens MTData2"), "{text}");
                        prop_assert!(
                            text.contains("data id") || text.contains("frame")
                                || text.contains("SampleTimeFine"),
                            "{text}"
                        );
                    }
                }
            }
            prop_assert!(dec.counters().frames == out.len() as u64);
        }
        check_xsens_records(&out)?;
    }

    /// The packet parser alone on random data.
    #[test]
    fn mtdata2_parse_of_random_data_never_panics(
        data in prop_oneof![proptest::collection::vec(any::<u8>(), 0..600), hostile_data()],
    ) {
        if let Ok(Some(m)) = Mtdata2::parse(&data) {
            prop_assert!(m.delta_q.is_none_or(|q| q.iter().all(|x| x.is_finite())));
            prop_assert!(m.delta_v.is_none_or(|v| v.iter().all(|x| x.is_finite())));
        }
    }

    /// A decoder resumed from any resume point (a driver's checkpoint is outside data too)
    /// decodes good frames without a panic and without its time going back.
    #[test]
    fn xsens_resume_from_any_point(
        seq in any::<u64>(),
        t_ns in any::<i64>(),
        counter in proptest::option::of(any::<u16>()),
        time_fine in proptest::option::of(any::<u32>()),
        rate in prop_oneof![Just(Some(RATE)), Just(Some(1e-300)), Just(None)],
    ) {
        let point = ResumePoint {
            seq,
            t_ns,
            counter,
            time_fine,
            counters: Default::default(),
        };
        let config = DecoderConfig { rate_hz: rate, mount: Mount::default() };
        let mut dec = Decoder::resume(config, &point);
        let mut enc = Encoder::new(XsensFormat::Float32, Mount::default(), RATE);
        let mut out = Vec::new();
        for r in some_records(20) {
            dec.push(&enc.frame(&r));
            while let Some(r) = dec.next_record() {
                if let Ok(r) = r {
                    out.push(r);
                }
            }
        }
        for r in &out {
            prop_assert!(r.dt.is_finite() && r.dt > 0.0, "{r:?}");
        }
        for w in out.windows(2) {
            prop_assert!(w[1].t_ns > w[0].t_ns, "{:?} then {:?}", w[0], w[1]);
        }
        // Forward from the resume point, never wrapped around into the past.
        prop_assert!(out.first().is_none_or(|r| r.t_ns > t_ns), "{:?} after {t_ns}", out.first());
    }
}

/// Found by `xsens_resume_from_any_point` (in a debug build: an overflow panic; in release the
/// time wrapped into the past): a clock step past the end of the i64 nanoseconds makes the
/// frame unusable, counted, not a panic.
#[test]
fn xsens_time_at_the_end_of_the_range_is_an_unusable_frame() {
    let point = ResumePoint {
        seq: 7,
        t_ns: i64::MAX - 1_000,
        counter: None,
        time_fine: Some(0),
        counters: Default::default(),
    };
    let config = DecoderConfig {
        rate_hz: Some(RATE),
        mount: Mount::default(),
    };
    let mut dec = Decoder::resume(config, &point);
    let mut enc = Encoder::new(XsensFormat::Float32, Mount::default(), RATE);
    for r in some_records(3) {
        dec.push(&enc.frame(&r));
        let r = dec.next_record();
        assert!(r.is_none(), "{r:?} past the end of the time base");
    }
    assert_eq!(dec.counters().invalid, 3);
}

/// Megabytes of hostile bytes (extended lengths claiming 65535 bytes, garbage, cut frames)
/// pushed in pieces: the framing holds at most one frame's worth beyond what it has read, and
/// neither it nor the decoder allocates much.
#[test]
fn xsens_buffer_and_allocations_stay_bounded() {
    let mut enc = Encoder::new(XsensFormat::Float64, Mount::default(), RATE);
    let good = enc.frame(&some_records(1)[0]);
    let mut piece = Vec::new();
    for k in 0..200u32 {
        match k % 4 {
            0 => piece.extend([0xFA, 0xFF, 0x36, 0xFF, 0xFF, 0xFF]),
            1 => piece.extend([0xFA, 0xFF, 0x36, 0xFF, 0x08, 0x00]),
            2 => piece.extend((0..97u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)),
            _ => piece.extend(&good[..good.len() - 3]),
        }
    }
    let rounds = (4 << 20) / piece.len();
    let (max_pending, largest) = largest_allocation(|| {
        let mut framing = FrameReader::new();
        let mut dec = Decoder::new(DecoderConfig {
            rate_hz: Some(RATE),
            mount: Mount::default(),
        });
        let mut max_pending = 0;
        for _ in 0..rounds {
            for chunk in piece.chunks(4096) {
                framing.push(chunk);
                while framing.next_frame().is_some() {}
                max_pending = max_pending.max(framing.pending());
                dec.push(chunk);
                while dec.next_record().is_some() {}
            }
        }
        max_pending
    });
    // A header, the longest data and the checksum: what a frame not yet complete may hold.
    assert!(
        max_pending <= 6 + MAX_DATA_LEN + 1,
        "{max_pending} bytes held"
    );
    // The buffer is compacted past 64 KiB read; with 4 KiB pushes it stays well under 1 MiB.
    assert!(largest < 1 << 20, "{largest} bytes in one allocation");
}
