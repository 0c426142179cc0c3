//! The Xsens MTData2 decoder against frames written by its encoder: exact conversions,
//! corrupted streams counted and skipped, time and gaps, and fuzzing without a panic or a
//! misread sample.

use ins_imu::xsens::{
    Counters, Decoder, DecoderConfig, Encoder, Format, Mount, XsensError, delta_q, frame_of,
    rotation_vector,
};
use ins_imu::{ImuRecord, status};
use proptest::prelude::*;

const RATE: f64 = 400.0;

/// Increments of a turning, accelerating body at 400 Hz (body RFU).
fn records(n: u64) -> Vec<ImuRecord> {
    (0..n)
        .map(|k| {
            let t = (k + 1) as f64 / RATE;
            let dt = 1.0 / RATE;
            ImuRecord {
                seq: k,
                t_ns: 0,
                dt,
                dtheta: [
                    0.3 * (2.0 * t).sin() * dt,
                    -0.1 * dt,
                    (0.5 + 0.2 * t.cos()) * dt,
                ],
                dv: [0.2 * dt, (1.0 + t.sin()) * dt, 9.81 * dt],
                status: 0,
            }
        })
        .collect()
}

fn config() -> DecoderConfig {
    DecoderConfig {
        rate_hz: Some(RATE),
        mount: Mount::default(),
    }
}

fn decode_all(dec: &mut Decoder, bytes: &[u8]) -> Vec<ImuRecord> {
    dec.push(bytes);
    let mut out = Vec::new();
    while let Some(r) = dec.next_record() {
        out.push(r.expect("no configuration error"));
    }
    out
}

fn close(a: &[f64; 3], b: &[f64; 3], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn float64_frames_give_back_the_increments_float32_to_its_precision() {
    let recs = records(200);
    for (format, tol) in [(Format::Float64, 1e-17), (Format::Float32, 1e-9)] {
        let mut enc = Encoder::new(format, Mount::default(), RATE);
        let bytes: Vec<u8> = recs.iter().flat_map(|r| enc.frame(r)).collect();
        let mut dec = Decoder::new(config());
        let out = decode_all(&mut dec, &bytes);
        assert_eq!(out.len(), recs.len());
        for (k, (a, b)) in out.iter().zip(&recs).enumerate() {
            assert_eq!(a.seq, k as u64);
            assert!(
                close(&a.dtheta, &b.dtheta, tol),
                "{format:?} {k}: {a:?} {b:?}"
            );
            assert!(
                close(&a.dv, &b.dv, tol * 10.0),
                "{format:?} {k}: {a:?} {b:?}"
            );
            // 400 Hz: 25 ticks of 100 µs.
            assert_eq!(a.t_ns, (k as i64 + 1) * 2_500_000);
            assert!((a.dt - 0.0025).abs() < 1e-18);
            assert_eq!(a.status, 0);
        }
        let c = dec.counters();
        assert_eq!(
            c,
            Counters {
                frames: 200,
                ..Counters::default()
            }
        );
    }
}

#[test]
fn delta_q_becomes_the_exact_rotation_vector_not_twice_its_vector_part() {
    // A large increment (0.8 rad about a skew axis): 2·q_vec is 5 % short.
    let phi = [0.48, -0.32, 0.56];
    let q = delta_q(phi);
    let back = rotation_vector(q);
    assert!(close(&back, &phi, 1e-15), "{back:?}");
    let small = [2.0 * q[1], 2.0 * q[2], 2.0 * q[3]];
    assert!(!close(&small, &phi, 1e-3));
    // The same rotation as −q, and a quaternion off its unit norm.
    let neg = rotation_vector(q.map(|x| -x));
    assert!(close(&neg, &phi, 1e-15));
    let scaled = rotation_vector(q.map(|x| 1.001 * x));
    assert!(close(&scaled, &phi, 1e-15));
    assert_eq!(rotation_vector([1.0, 0.0, 0.0, 0.0]), [0.0; 3]);
}

#[test]
fn mounting_maps_the_sensor_axes_to_the_body() {
    // The default mounting: sensor x forward, y left, z up; a turn about the sensor's z only
    // and a specific force along its x (forward).
    let mut data = Vec::new();
    let put = |data: &mut Vec<u8>, id: u16, v: &[f64]| {
        data.extend_from_slice(&id.to_be_bytes());
        data.push((v.len() * 8) as u8);
        for x in v {
            data.extend_from_slice(&x.to_be_bytes());
        }
    };
    put(&mut data, 0x8033, &delta_q([0.0, 0.001, 0.002]));
    put(&mut data, 0x4013, &[0.05, 0.0, 0.0245]);
    let frame = frame_of(0x36, &data);
    for (mount, dtheta, dv) in [
        (Mount::default(), [-0.001, 0.0, 0.002], [0.0, 0.05, 0.0245]),
        (
            Mount::from_axes("FRD").unwrap(),
            [0.001, 0.0, -0.002],
            [0.0, 0.05, -0.0245],
        ),
        (
            Mount::from_axes("RFU").unwrap(),
            [0.0, 0.001, 0.002],
            [0.05, 0.0, 0.0245],
        ),
    ] {
        let mut dec = Decoder::new(DecoderConfig {
            rate_hz: Some(100.0),
            mount,
        });
        let r = decode_all(&mut dec, &frame);
        assert!(close(&r[0].dtheta, &dtheta, 1e-15), "{:?}", r[0].dtheta);
        assert!(close(&r[0].dv, &dv, 1e-15), "{:?}", r[0].dv);
        // No counter, no clock: the configured rate.
        assert_eq!(r[0].dt, 0.01);
    }
}

#[test]
fn garbage_a_bad_checksum_a_dropped_and_a_split_frame_are_counted() {
    let recs = records(20);
    let mut enc = Encoder::new(Format::Float32, Mount::default(), RATE);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let mut stream = Vec::new();
    let garbage = [0x00, 0x12, 0xFA, 0x00, 0x33, 0xFA, 0xFF]; // two false preambles
    for (k, f) in frames.iter().enumerate() {
        match k {
            3 => stream.extend_from_slice(&garbage),
            7 => {
                // A bad checksum: one payload byte changed.
                let mut bad = f.clone();
                bad[20] ^= 0x40;
                stream.extend(bad);
                continue;
            }
            11 => continue, // dropped
            _ => {}
        }
        stream.extend_from_slice(f);
    }
    let mut dec = Decoder::new(config());
    // Fed in pieces of 13 bytes: frames split across reads.
    let mut out = Vec::new();
    for piece in stream.chunks(13) {
        out.extend(decode_all(&mut dec, piece));
    }
    let seqs: Vec<u64> = out.iter().map(|r| r.seq).collect();
    let expected: Vec<u64> = (0..20).filter(|k| *k != 7 && *k != 11).collect();
    assert_eq!(seqs, expected);
    for r in &out {
        let clean = &recs[r.seq as usize];
        assert!(close(&r.dtheta, &clean.dtheta, 1e-9));
        let gap = r.seq == 8 || r.seq == 12;
        assert_eq!(
            r.status,
            if gap { status::GAP_BEFORE } else { 0 },
            "{}",
            r.seq
        );
        assert!((r.dt - 0.0025).abs() < 1e-18);
    }
    let c = dec.counters();
    assert_eq!(c.frames, 18);
    assert_eq!(c.checksum_errors, 1);
    assert_eq!(c.gaps, 2);
    // The garbage run and the bad frame: two resynchronizations, every byte of both skipped.
    assert_eq!(c.resyncs, 2);
    assert_eq!(c.bytes_skipped, (garbage.len() + frames[7].len()) as u64);
    assert_eq!(c.invalid, 0);
}

#[test]
fn an_extended_length_frame_and_other_messages() {
    let mut enc = Encoder::new(Format::Float64, Mount::default(), RATE);
    let recs = records(2);
    let normal = enc.frame(&recs[0]);
    // The same data with an unknown 250-byte packet in front: over 254 bytes of data.
    let data = &normal[4..normal.len() - 1];
    let mut long = vec![0x70, 0x10, 250];
    long.extend(std::iter::repeat_n(0xFA, 250));
    long.extend_from_slice(data);
    let ext = frame_of(0x36, &long);
    assert_eq!(ext[3], 0xFF);
    let wakeup = frame_of(0x3E, &[]);
    let mut stream = wakeup.clone();
    stream.extend(ext);
    let mut dec = Decoder::new(config());
    let out = decode_all(&mut dec, &stream);
    assert_eq!(out.len(), 1);
    assert!(close(&out[0].dv, &recs[0].dv, 1e-17));
    let c = dec.counters();
    assert_eq!((c.frames, c.other_messages, c.bytes_skipped), (1, 1, 0));
}

#[test]
fn the_clock_and_the_counter_wrap_around() {
    let recs = records(100);
    // The clock 1 s before its u32 wrap, the counter 30 before its u16 wrap.
    let mut enc = Encoder::new(Format::Float64, Mount::default(), RATE)
        .with_origin(u32::MAX - 10_000, u16::MAX - 30);
    let bytes: Vec<u8> = recs
        .iter()
        .filter(|r| r.seq != 50)
        .flat_map(|r| enc.frame(r))
        .collect();
    let mut dec = Decoder::new(config());
    let out = decode_all(&mut dec, &bytes);
    assert_eq!(out.len(), 99);
    let t0 = out[0].t_ns;
    for r in &out {
        assert_eq!(r.t_ns - t0, r.seq as i64 * 2_500_000, "{}", r.seq);
        assert!((r.dt - 0.0025).abs() < 1e-18);
    }
    assert_eq!(out[50].seq, 51);
    assert_eq!(out[50].status, status::GAP_BEFORE);
    assert_eq!(dec.counters().gaps, 1);
}

/// Frames with only DeltaQ, DeltaV and SampleTimeFine.
fn timed_frame(ticks: u32, dv: f64) -> Vec<u8> {
    let mut data = Vec::new();
    data.extend_from_slice(&0x1060u16.to_be_bytes());
    data.push(4);
    data.extend_from_slice(&ticks.to_be_bytes());
    data.extend_from_slice(&0x8030u16.to_be_bytes());
    data.push(16);
    for x in [1.0f32, 0.0, 0.0, 0.0] {
        data.extend_from_slice(&x.to_be_bytes());
    }
    data.extend_from_slice(&0x4010u16.to_be_bytes());
    data.push(12);
    for x in [dv as f32, 0.0, 0.0] {
        data.extend_from_slice(&x.to_be_bytes());
    }
    frame_of(0x36, &data)
}

#[test]
fn without_a_counter_gaps_come_from_the_clock_and_the_rate() {
    // 100 Hz: 100 ticks; the third interval is 300 ticks (two samples missing).
    let ticks = [5_000u32, 5_100, 5_200, 5_500, 5_600];
    let bytes: Vec<u8> = ticks.iter().flat_map(|t| timed_frame(*t, 0.1)).collect();
    let mut dec = Decoder::new(DecoderConfig {
        rate_hz: Some(100.0),
        mount: Mount::default(),
    });
    let out = decode_all(&mut dec, &bytes);
    let seqs: Vec<u64> = out.iter().map(|r| r.seq).collect();
    assert_eq!(seqs, [0, 1, 2, 5, 6]);
    assert_eq!(out[3].status, status::GAP_BEFORE);
    assert!(out.iter().all(|r| (r.dt - 0.01).abs() < 1e-15));
    assert_eq!(out[3].t_ns - out[2].t_ns, 30_000_000);
    assert_eq!(dec.counters().gaps, 2);
    // Without a rate the first frame only starts the clock.
    let mut dec = Decoder::new(DecoderConfig::default());
    let out = decode_all(&mut dec, &bytes);
    assert_eq!(out.len(), 4);
    assert_eq!(out[0].seq, 0);
    assert!((out[0].dt - 0.01).abs() < 1e-15);
}

#[test]
fn configuration_problems_are_errors_naming_the_output() {
    let mut data = Vec::new();
    data.extend_from_slice(&0x4010u16.to_be_bytes());
    data.push(12);
    data.extend_from_slice(&[0; 12]);
    let mut dec = Decoder::new(config());
    dec.push(&frame_of(0x36, &data));
    let e = dec.next_record().unwrap().unwrap_err();
    assert!(
        matches!(e, XsensError::Missing { what: "DeltaQ", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("0x8030"), "{e}");
    // Fixed point.
    let mut fixed = vec![0x80, 0x32, 24];
    fixed.extend_from_slice(&[0; 24]);
    dec.push(&frame_of(0x36, &fixed));
    let e = dec.next_record().unwrap().unwrap_err();
    assert!(e.to_string().contains("fixed point 16.32"), "{e}");
    // No clock, no rate.
    let mut dec = Decoder::new(DecoderConfig::default());
    let mut enc = Encoder::new(Format::Float32, Mount::default(), RATE);
    let f = enc.frame(&records(1)[0]);
    // Remove the counter and the clock packets (5 + 7 bytes after the header).
    let stripped = frame_of(0x36, &f[4 + 12..f.len() - 1]);
    dec.push(&stripped);
    assert_eq!(dec.next_record().unwrap().unwrap_err(), XsensError::NoTime);
}

#[test]
fn a_resumed_decoder_counts_what_it_missed_from_the_sensor_counter() {
    let recs = records(40);
    let mut enc = Encoder::new(Format::Float64, Mount::default(), RATE);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let mut first = Decoder::new(config());
    let a = decode_all(&mut first, &frames[..20].concat());
    assert_eq!(a.len(), 20);
    let point = first.resume_point().unwrap();
    // Frames 20..30 arrive while no driver runs.
    let mut second = Decoder::resume(config(), &point);
    let b = decode_all(&mut second, &frames[30..].concat());
    assert_eq!(b[0].seq, 30);
    assert_eq!(b[0].status, status::GAP_BEFORE);
    assert_eq!(b[0].t_ns, 31 * 2_500_000);
    assert_eq!(second.counters().gaps, 10);
    assert_eq!(second.counters().frames, 30);
}

/// A frame with only DeltaQ and DeltaV (no counter, no clock).
fn bare_frame(dv: f64) -> Vec<u8> {
    let timed = timed_frame(0, dv);
    // Without the clock packet (7 bytes after the header).
    frame_of(0x36, &timed[4 + 7..timed.len() - 1])
}

#[test]
fn after_an_interruption_the_counter_says_what_was_missed_and_its_wraps_come_from_the_time() {
    let ms = 1_000_000u64;
    let recs = records(40);
    let mut enc = Encoder::new(Format::Float64, Mount::default(), RATE);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let mut dec = Decoder::new(config());
    assert_eq!(decode_all(&mut dec, &frames[..20].concat()).len(), 20);
    // Away for 10 samples' time (the host's clock only roughly agrees): the counter decides.
    dec.interrupted(27 * ms);
    let out = decode_all(&mut dec, &frames[30..].concat());
    assert_eq!((out[0].seq, out[0].status), (30, status::GAP_BEFORE));
    assert_eq!(out[0].t_ns, 31 * 2_500_000);
    assert_eq!(dec.counters().gaps, 10);
    // Away for 3 min at 400 Hz: the u16 counter turned once (72 001 steps, 6 465 by the
    // counter alone); the clock, u32 at 10 kHz, did not wrap.
    let gap = 72_000u64;
    let mut enc = Encoder::new(Format::Float64, Mount::default(), RATE);
    let mut dec = Decoder::new(config());
    let first: Vec<u8> = recs[..10].iter().flat_map(|r| enc.frame(r)).collect();
    assert_eq!(decode_all(&mut dec, &first).len(), 10);
    dec.interrupted((gap + 1) * 2_500_000 + 40 * ms);
    let later = ImuRecord {
        seq: 10 + gap,
        ..recs[10]
    };
    let out = decode_all(&mut dec, &enc.frame(&later));
    assert_eq!(out[0].seq, 10 + gap);
    assert_eq!(out[0].t_ns, (11 + gap as i64) * 2_500_000);
    assert_eq!(dec.counters().gaps, gap);
}

#[test]
fn after_an_interruption_without_a_counter_the_time_elapsed_says_what_was_missed() {
    let ms = 1_000_000u64;
    // Neither counter nor clock: 100 Hz, away for 2 s (199 samples missing).
    let mut dec = Decoder::new(DecoderConfig {
        rate_hz: Some(100.0),
        mount: Mount::default(),
    });
    let first: Vec<u8> = (0..3).flat_map(|_| bare_frame(0.1)).collect();
    assert_eq!(decode_all(&mut dec, &first).len(), 3);
    dec.interrupted(2_000 * ms + 3 * ms);
    let out = decode_all(&mut dec, &[bare_frame(0.1), bare_frame(0.1)].concat());
    let seqs: Vec<u64> = out.iter().map(|r| r.seq).collect();
    assert_eq!(seqs, [202, 203]);
    assert_eq!((out[0].status, out[1].status), (status::GAP_BEFORE, 0));
    assert_eq!(out[0].t_ns, 203 * 10_000_000);
    assert_eq!(dec.counters().gaps, 199);
    // The clock without a counter: the clock decides.
    let mut dec = Decoder::new(DecoderConfig {
        rate_hz: Some(100.0),
        mount: Mount::default(),
    });
    let ticks = [5_000u32, 5_100, 5_200, 25_200];
    assert_eq!(
        decode_all(
            &mut dec,
            &[
                timed_frame(ticks[0], 0.1),
                timed_frame(ticks[1], 0.1),
                timed_frame(ticks[2], 0.1)
            ]
            .concat()
        )
        .len(),
        3
    );
    dec.interrupted(1_700 * ms);
    let out = decode_all(&mut dec, &timed_frame(ticks[3], 0.1));
    assert_eq!(out[0].seq, 202);
    assert_eq!(dec.counters().gaps, 199);
    // A device that restarted: its clock went backwards; the time elapsed decides, and the
    // new clock is followed from there.
    dec.interrupted(1_000 * ms);
    let out = decode_all(
        &mut dec,
        &[timed_frame(100, 0.1), timed_frame(200, 0.1)].concat(),
    );
    let seqs: Vec<u64> = out.iter().map(|r| r.seq).collect();
    assert_eq!(seqs, [302, 303]);
    assert_eq!(out[1].t_ns - out[0].t_ns, 10_000_000);
    assert_eq!(dec.counters().gaps, 199 + 99);
}

/// The frames of `recs` and the records a clean decoding gives.
fn clean(recs: &[ImuRecord], format: Format) -> (Vec<Vec<u8>>, Vec<ImuRecord>) {
    let mut enc = Encoder::new(format, Mount::default(), RATE);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let mut dec = Decoder::new(config());
    let out = decode_all(&mut dec, &frames.concat());
    (frames, out)
}

/// A corruption of one frame the protocol detects.
#[derive(Debug, Clone)]
enum Damage {
    None,
    /// One byte after the preamble changed (XOR with a non-zero value).
    Byte(usize, u8),
    /// The frame left out.
    Drop,
    /// Garbage before the frame.
    Garbage(Vec<u8>),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        4 => Just(Damage::None),
        1 => (1usize..60, 1u8..=255).prop_map(|(i, x)| Damage::Byte(i, x)),
        1 => Just(Damage::Drop),
        1 => proptest::collection::vec(any::<u8>(), 1..40).prop_map(Damage::Garbage),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_and_never_give_a_sample(
        bytes in proptest::collection::vec(any::<u8>(), 0..4000),
        chunk in 1usize..300,
    ) {
        let mut dec = Decoder::new(config());
        for piece in bytes.chunks(chunk) {
            dec.push(piece);
            while let Some(r) = dec.next_record() {
                // A configuration error is allowed (a frame with a valid checksum by chance);
                // a sample is not.
                prop_assert!(r.is_err(), "{r:?}");
            }
        }
        dec.finish();
        let c = dec.counters();
        prop_assert!(c.bytes_skipped <= bytes.len() as u64);
    }

    #[test]
    fn damaged_streams_give_only_correct_samples(
        damages in proptest::collection::vec(damage(), 30),
        chunk in 1usize..200,
        float64 in any::<bool>(),
    ) {
        let recs = records(30);
        let format = if float64 { Format::Float64 } else { Format::Float32 };
        let (frames, good) = clean(&recs, format);
        let mut stream = Vec::new();
        let mut intact = Vec::new();
        for (k, (f, d)) in frames.iter().zip(&damages).enumerate() {
            match d {
                Damage::None => { stream.extend_from_slice(f); intact.push(k as u64); }
                Damage::Byte(i, x) => {
                    let mut g = f.clone();
                    let i = 1 + (i - 1) % (g.len() - 1);
                    g[i] ^= x;
                    stream.extend(g);
                }
                Damage::Drop => {}
                Damage::Garbage(g) => {
                    // Garbage free of preambles: it cannot begin a frame.
                    stream.extend(g.iter().map(|b| if *b == 0xFA { 0 } else { *b }));
                    stream.extend_from_slice(f);
                    intact.push(k as u64);
                }
            }
        }
        let mut dec = Decoder::new(config());
        let mut out = Vec::new();
        for piece in stream.chunks(chunk) {
            dec.push(piece);
            while let Some(r) = dec.next_record() {
                out.push(r.expect("no configuration error"));
            }
        }
        // The end: a frame whose damaged length claimed the last frames gives them back.
        dec.finish();
        while let Some(r) = dec.next_record() {
            out.push(r.expect("no configuration error"));
        }
        // Every sample is the clean one of its sensor time (the gap flag aside), in order;
        // the numbers count from the first sample that came through.
        let mut seqs = Vec::new();
        for r in &out {
            let k = (r.t_ns / 2_500_000 - 1) as usize;
            let g = &good[k];
            prop_assert_eq!((r.t_ns, r.dt, r.dtheta, r.dv), (g.t_ns, g.dt, g.dtheta, g.dv));
            let base = seqs.first().copied().unwrap_or(k as u64);
            prop_assert_eq!(r.seq, k as u64 - base);
            seqs.push(k as u64);
        }
        // A changed byte is always caught by the checksum, so every intact frame comes out
        // (but one after a damaged frame whose length grew may be swallowed with it).
        prop_assert!(seqs.windows(2).all(|w| w[0] < w[1]));
        prop_assert!(seqs.iter().all(|s| intact.contains(s)));
        prop_assert!(seqs.len() + damages.iter().filter(|d| matches!(d, Damage::Byte(..))).count() >= intact.len());
        let c = dec.counters();
        prop_assert_eq!(c.frames, out.len() as u64);
    }
}

#[test]
fn an_impossible_length_is_skipped_without_waiting_for_its_bytes() {
    let recs = records(3);
    let mut enc = Encoder::new(Format::Float32, Mount::default(), RATE);
    // A header claiming 65535 bytes of data (beyond any MTi message), then good frames.
    let mut stream = vec![0xFA, 0xFF, 0x36, 0xFF, 0xFF, 0xFF];
    for r in &recs {
        stream.extend(enc.frame(r));
    }
    let mut dec = Decoder::new(config());
    let out = decode_all(&mut dec, &stream);
    assert_eq!(out.len(), 3);
    let c = dec.counters();
    assert_eq!((c.resyncs, c.bytes_skipped, c.checksum_errors), (1, 6, 0));
    // A frame cut off by the end of the input: held, and not a sample.
    let mut dec = Decoder::new(config());
    let f = enc.frame(&recs[0]);
    assert!(decode_all(&mut dec, &f[..f.len() - 1]).is_empty());
    dec.finish();
    assert!(decode_all(&mut dec, &[]).is_empty());
    assert_eq!(dec.counters().bytes_skipped, (f.len() - 1) as u64);
}
