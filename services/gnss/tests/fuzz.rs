//! Property tests of the GNSS readers under random and mutated input: never a panic, never a
//! large allocation, every error names the input and its line, and what is yielded is sane
//! (finite, in range, strictly increasing in time).
//!
//! Seeds: the first 80 lines of the shared drive's `gnss.pos` (a built-in copy of its first
//! lines when the file is absent) and an NMEA log written here (RMC, GGA, VTG, GST, GSV
//! epochs with their checksums). Mutations: bit flips, truncation, duplicated, removed and
//! swapped lines, inserted garbage. Allocations are measured by a counting global allocator
//! (the largest single request made by the parsing thread while armed).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::{BufReader, Read};

use ins_gnss::{GnssConfig, GnssError, GnssErrorKind, GnssFix, NmeaParser, PosReader};
use proptest::prelude::*;
use proptest::sample::Index;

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

// SAFETY: forwards every call to the system allocator unchanged; only notes sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` with allocation counting on; returns its result and the largest single request.
fn largest_allocation<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let out = f();
    ARMED.with(|a| a.set(false));
    (out, LARGEST.with(Cell::get))
}

/// Largest single allocation allowed while parsing \[bytes\]: the reader's block buffer
/// (64 KiB for files; 8 KiB here) plus slack, far below the inputs' sizes.
const ALLOCATION_BOUND: usize = 128 * 1024;

fn pos_seed() -> String {
    match std::fs::read_to_string("/work/shared/data/gnss-drive/gnss.pos") {
        Ok(text) => text.lines().take(80).map(|l| format!("{l}\n")).collect(),
        Err(_) => "%  GPST latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m) sdne(m) sdeu(m) sdun(m) age(s) ratio vn(m/s) ve(m/s) vu(m/s) sdvn sdve sdvu sdvne sdveu sdvun\n\
            2025/07/08 19:34:18.499 40.0966268 -105.1474483 1601.4740000 1.0000000 21.0000000 0.0098995 0.0098995 0.0100000 0.0000000 0.0000000 0.0000000 0.0000000 0.0000000 0.0100000 -0.0020000 0.0090000 0.0586899 0.0586899 0.0586899 0.0000000 0.0000000 0.0000000\n\
            2025/07/08 19:34:18.749 40.0966268 -105.1474483 1601.4760000 1.0000000 21.0000000 0.0098995 0.0098995 0.0100000 0.0000000 0.0000000 0.0000000 0.0000000 0.0000000 0.0010000 0.0020000 -0.0060000 0.0558614 0.0558614 0.0558614 0.0000000 0.0000000 0.0000000\n"
            .to_string(),
    }
}

fn sentence(body: &str) -> String {
    let c = body.bytes().fold(0u8, |c, b| c ^ b);
    format!("${body}*{c:02X}\r\n")
}

fn nmea_seed() -> String {
    let mut text = String::new();
    for k in 0..12 {
        let t = format!("1934{:02}.{}0", k / 2, (k % 2) * 5);
        text += &sentence(&format!(
            "GNRMC,{t},A,4005.79761,N,10508.84690,W,5.0,90.0,080725,,,R"
        ));
        text += &sentence(&format!(
            "GNGGA,{t},4005.79761,N,10508.84690,W,4,21,0.6,1622.1,M,-20.6,M,1.0,0000"
        ));
        text += &sentence("GNVTG,90.0,T,,M,5.0,N,9.3,K,A");
        text += &sentence(&format!("GNGST,{t},0.5,0.1,0.1,0,0.012,0.011,0.025"));
        text += &sentence("GPGSV,3,1,11,01,02,003,04");
    }
    text
}

#[derive(Clone, Debug)]
enum Mutation {
    FlipBit(Index, u8),
    Truncate(Index),
    DuplicateLine(Index),
    RemoveLine(Index),
    SwapLines(Index, Index),
    InsertGarbage(Index, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        any::<Index>().prop_map(Mutation::Truncate),
        any::<Index>().prop_map(Mutation::DuplicateLine),
        any::<Index>().prop_map(Mutation::RemoveLine),
        (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        (
            any::<Index>(),
            proptest::collection::vec(any::<u8>(), 1..40)
        )
            .prop_map(|(i, g)| Mutation::InsertGarbage(i, g)),
    ]
}

fn mutate(seed: &str, mutations: &[Mutation]) -> Vec<u8> {
    let mut bytes = seed.as_bytes().to_vec();
    for m in mutations {
        let mut lines: Vec<Vec<u8>> = bytes
            .split_inclusive(|&b| b == b'\n')
            .map(<[u8]>::to_vec)
            .collect();
        match m {
            Mutation::FlipBit(i, bit) if !bytes.is_empty() => {
                let k = i.index(bytes.len());
                bytes[k] ^= 1 << bit;
                continue;
            }
            Mutation::Truncate(i) if !bytes.is_empty() => {
                bytes.truncate(i.index(bytes.len()));
                continue;
            }
            Mutation::InsertGarbage(i, g) => {
                let k = i.index(bytes.len() + 1);
                bytes.splice(k..k, g.iter().copied());
                continue;
            }
            _ if lines.is_empty() => continue,
            Mutation::DuplicateLine(i) => {
                let k = i.index(lines.len());
                lines.insert(k, lines[k].clone());
            }
            Mutation::RemoveLine(i) => {
                lines.remove(i.index(lines.len()));
            }
            Mutation::SwapLines(a, b) => {
                let (a, b) = (a.index(lines.len()), b.index(lines.len()));
                lines.swap(a, b);
            }
            _ => continue,
        }
        bytes = lines.concat();
    }
    bytes
}

/// Physical lines of `bytes` (a last line without a line end counts).
fn line_count(bytes: &[u8]) -> u64 {
    bytes.split_inclusive(|&b| b == b'\n').count() as u64
}

/// What every reader must satisfy: errors name `name:line` with a line of the input (or 0 for
/// a header error before any line); fixes are sane and strictly increasing.
fn check(
    name: &str,
    lines: u64,
    items: &[Result<GnssFix, GnssError>],
) -> Result<(), TestCaseError> {
    let mut previous: Option<(i64, u64)> = None;
    for item in items {
        match item {
            Ok(fix) => {
                prop_assert!(
                    fix.latitude_rad.abs() <= std::f64::consts::FRAC_PI_2,
                    "{fix:?}"
                );
                prop_assert!(
                    fix.longitude_rad.abs() <= std::f64::consts::PI + 1e-12,
                    "{fix:?}"
                );
                prop_assert!(fix.height_m.is_finite(), "{fix:?}");
                for s in fix.sigma_enu_m.iter().flatten() {
                    prop_assert!(s.is_finite() && *s >= 0.0, "{fix:?}");
                }
                if let Some(v) = fix.velocity {
                    prop_assert!(v.enu_mps.iter().all(|x| x.is_finite()), "{fix:?}");
                }
                prop_assert!(
                    fix.line >= 1 && fix.line <= lines,
                    "{fix:?} of {lines} lines"
                );
                if let Some((t, line)) = previous {
                    prop_assert!(
                        fix.t_gps_ns > t,
                        "time at line {} after line {line}",
                        fix.line
                    );
                }
                previous = Some((fix.t_gps_ns, fix.line));
            }
            Err(e) => {
                prop_assert!(e.kind() != GnssErrorKind::Io, "{e}");
                let line = e.line().unwrap();
                prop_assert!(line <= lines, "{e} of {lines} lines");
                let text = e.to_string();
                prop_assert!(text.starts_with(&format!("{name}:{line}: ")), "{text}");
            }
        }
    }
    Ok(())
}

fn read_pos(bytes: &[u8]) -> Vec<Result<GnssFix, GnssError>> {
    match PosReader::from_reader(bytes, "f.pos", GnssConfig::default()) {
        Ok(reader) => reader.collect(),
        Err(e) => vec![Err(e)],
    }
}

fn read_nmea(bytes: &[u8], piece: usize) -> (Vec<Result<GnssFix, GnssError>>, NmeaParser) {
    let mut parser = NmeaParser::new("f.nmea", GnssConfig::default());
    let mut out = Vec::new();
    for chunk in bytes.chunks(piece.max(1)) {
        parser.push_into(chunk, &mut out);
    }
    out.extend(parser.finish());
    (out, parser)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..3000), piece in 1usize..200) {
        let (items, largest) = largest_allocation(|| read_pos(&bytes));
        prop_assert!(largest < ALLOCATION_BOUND, "{largest} bytes");
        check("f.pos", line_count(&bytes), &items)?;
        let ((items, parser), largest) = largest_allocation(|| read_nmea(&bytes, piece));
        prop_assert!(largest < ALLOCATION_BOUND, "{largest} bytes");
        check("f.nmea", line_count(&bytes), &items)?;
        prop_assert_eq!(parser.stats().lines, line_count(&bytes));
    }

    #[test]
    fn mutated_pos(mutations in proptest::collection::vec(mutation(), 1..5)) {
        let bytes = mutate(&pos_seed(), &mutations);
        let (items, largest) = largest_allocation(|| read_pos(&bytes));
        prop_assert!(largest < ALLOCATION_BOUND, "{largest} bytes");
        check("f.pos", line_count(&bytes), &items)?;
    }

    #[test]
    fn mutated_nmea(mutations in proptest::collection::vec(mutation(), 1..5), piece in 1usize..300) {
        let bytes = mutate(&nmea_seed(), &mutations);
        let ((items, _), largest) = largest_allocation(|| read_nmea(&bytes, piece));
        prop_assert!(largest < ALLOCATION_BOUND, "{largest} bytes");
        check("f.nmea", line_count(&bytes), &items)?;
        // The same bytes in one piece give the same fixes.
        let (whole, _) = read_nmea(&bytes, bytes.len());
        let fixes = |v: &[Result<GnssFix, GnssError>]| v.iter().filter_map(|r| r.as_ref().ok().copied()).collect::<Vec<_>>();
        prop_assert_eq!(fixes(&items), fixes(&whole));
    }
}

/// An endless stream of one byte, never holding more than the caller's buffer.
struct Endless(u8, u64);

impl Read for Endless {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = (buf.len() as u64).min(self.1) as usize;
        buf[..n].fill(self.0);
        self.1 -= n as u64;
        Ok(n)
    }
}

#[test]
fn ten_megabyte_line_is_refused_without_being_held() {
    const TEN_MB: u64 = 10 << 20;
    let head = "%  GPST latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m)\n";
    let (items, largest) = largest_allocation(|| {
        let input = head.as_bytes().chain(Endless(b'7', TEN_MB));
        PosReader::from_reader(BufReader::new(input), "big.pos", GnssConfig::default())
            .unwrap()
            .collect::<Vec<_>>()
    });
    assert!(largest < ALLOCATION_BOUND, "{largest} bytes");
    // The too-long line, then (no data line read) nothing else.
    let e = items[0].as_ref().unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("big.pos:2: line: {TEN_MB} bytes, longer than the limit of 4096")
    );
    let ((items, parser), largest) = largest_allocation(|| {
        let mut parser = NmeaParser::new("big.nmea", GnssConfig::default());
        let mut input = Endless(b'$', TEN_MB);
        let mut buf = vec![0u8; 8192];
        let mut out = Vec::new();
        loop {
            let n = input.read(&mut buf).unwrap();
            if n == 0 {
                break;
            }
            parser.push_into(&buf[..n], &mut out);
        }
        out.extend(parser.finish());
        (out, parser)
    });
    assert!(largest < ALLOCATION_BOUND, "{largest} bytes");
    assert!(items.is_empty());
    assert_eq!((parser.stats().lines, parser.stats().not_nmea), (1, 1));
}
