//! [`Decoder`]: bytes in, [`ImuRecord`]s out, with the sensor's time, its gaps and the
//! mounting applied.

use super::{
    Counters, FrameReader, MID_MTDATA2, Mount, Mtdata2, STATUS_CLIP_MASK, TICKS_PER_S, XsensError,
    data_id,
};
use crate::record::{ImuRecord, status};

/// How the decoder reads the sensor (default: no rate, the default mounting).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DecoderConfig {
    /// The output rate configured in the MTi [Hz]: the interval of the first sample, and of
    /// every sample without SampleTimeFine; without a PacketCounter, gaps are found against
    /// it. `None`: from SampleTimeFine alone (the first frame then only starts the clock).
    pub rate_hz: Option<f64>,
    /// Sensor to body.
    pub mount: Mount,
}

/// Where the sensor's clock and counter stood at the last record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Last {
    counter: Option<u16>,
    time_fine: Option<u32>,
    /// Unwrapped sensor time [ns].
    t_ns: i64,
    seq: u64,
}

/// Where a decoder stood after a record: what a successor continues from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResumePoint {
    /// The record's `seq`.
    pub seq: u64,
    /// Its sensor time [ns].
    pub t_ns: i64,
    /// Its PacketCounter.
    pub counter: Option<u16>,
    /// Its SampleTimeFine.
    pub time_fine: Option<u32>,
    /// The counters then.
    pub counters: Counters,
}

/// Decodes an Xsens MTi byte stream (see the [module docs](super)).
#[derive(Debug)]
pub struct Decoder {
    config: DecoderConfig,
    reader: FrameReader,
    last: Option<Last>,
    /// The next record is the first after a restart of the stream (or the decoder).
    gap_pending: bool,
    frames: u64,
    gaps: u64,
    invalid: u64,
    /// The packet layout of the last usable frame, and of the last frame.
    layout: Option<u64>,
    last_layout: Option<u64>,
    /// Host time [ns] without a record before the bytes pushed since (see
    /// [`Decoder::interrupted`]).
    interruption: Option<u64>,
}

/// Rotation vector of the quaternion `q` (scalar first, any norm): `2·atan2(|v|, q0)·v/|v|`,
/// with the sign of `q` chosen so the angle is at most π.
pub fn rotation_vector(q: [f64; 4]) -> [f64; 3] {
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let (q0, v) = (s * q[0], [s * q[1], s * q[2], s * q[3]]);
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n == 0.0 {
        return [0.0; 3];
    }
    let k = 2.0 * n.atan2(q0) / n;
    v.map(|x| k * x)
}

impl Decoder {
    /// A decoder that has seen nothing yet.
    pub fn new(config: DecoderConfig) -> Self {
        Decoder {
            config,
            reader: FrameReader::new(),
            last: None,
            gap_pending: false,
            frames: 0,
            gaps: 0,
            invalid: 0,
            layout: None,
            last_layout: None,
            interruption: None,
        }
    }

    /// A decoder continuing where another stopped (a restarted driver; see
    /// [`Decoder::resume_point`]): the first record is numbered and timed from the sensor's
    /// counter and clock against the last record of the predecessor, so the samples missed
    /// meanwhile are counted as gaps (with the samples the predecessor read after its
    /// checkpoint). Without a counter and a clock the first record gets the next number and
    /// is flagged [`status::GAP_BEFORE`].
    pub fn resume(config: DecoderConfig, point: &ResumePoint) -> Self {
        let mut d = Decoder::new(config);
        d.last = Some(Last {
            counter: point.counter,
            time_fine: point.time_fine,
            t_ns: point.t_ns,
            seq: point.seq,
        });
        d.gap_pending = point.counter.is_none() && point.time_fine.is_none();
        let c = &point.counters;
        (d.frames, d.gaps, d.invalid) = (c.frames, c.gaps, c.invalid);
        d.reader.add_counters(c);
        d
    }

    /// Where the decoder stands after its last record, for [`Decoder::resume`].
    pub fn resume_point(&self) -> Option<ResumePoint> {
        self.last
            .filter(|l| l.seq != u64::MAX)
            .map(|l| ResumePoint {
                seq: l.seq,
                t_ns: l.t_ns,
                counter: l.counter,
                time_fine: l.time_fine,
                counters: self.counters(),
            })
    }

    /// The stream was interrupted: `elapsed_ns` of host time passed since the last record
    /// when the next bytes are pushed (the device went away and came back, or fell silent).
    /// The next record's gap is then taken from the sensor's PacketCounter as usual, with the
    /// counter's u16 wrap-arounds while away counted from the time elapsed at the configured
    /// rate; from its SampleTimeFine without a counter; and from the time elapsed at the rate
    /// when the sensor has neither, or when its clock went backwards (a device that
    /// restarted: its counter restarted too). Without a rate the counter and clock are all
    /// there is. A later call replaces an earlier one.
    pub fn interrupted(&mut self, elapsed_ns: u64) {
        self.interruption = Some(elapsed_ns);
    }

    /// Appends bytes read from the port.
    pub fn push(&mut self, bytes: &[u8]) {
        self.reader.push(bytes);
    }

    /// The input ended: an incomplete frame held is given up; [`Self::next_record`] then gives
    /// the complete frames it may have hidden and counts the rest as skipped.
    pub fn finish(&mut self) {
        self.reader.finish();
    }

    /// Everything counted so far.
    pub fn counters(&self) -> Counters {
        Counters {
            frames: self.frames,
            gaps: self.gaps,
            invalid: self.invalid,
            ..*self.reader.counters()
        }
    }

    /// The sequence number and time of the last record.
    pub fn last(&self) -> Option<(u64, i64)> {
        self.last.map(|l| (l.seq, l.t_ns))
    }

    /// The next record from the bytes pushed so far (`None`: more bytes are needed). Frames
    /// that cannot be used are skipped and counted; an error is a configuration problem of the
    /// device (an unsupported format, no DeltaQ/DeltaV, no way to tell the time).
    pub fn next_record(&mut self) -> Option<Result<ImuRecord, XsensError>> {
        loop {
            let frame = self.reader.next_frame()?;
            if frame.mid != MID_MTDATA2 {
                continue;
            }
            let m = match Mtdata2::parse(frame.data) {
                Err(e) => return Some(Err(e)),
                Ok(None) => {
                    self.invalid += 1;
                    continue;
                }
                Ok(Some(m)) => m,
            };
            // A layout other than the device's (a corrupted length that passed the 8-bit
            // checksum) is not read; a new one is taken once two frames in a row have it (the
            // device was configured otherwise).
            let previous = self.last_layout.replace(m.layout);
            if self.layout.is_some_and(|l| l != m.layout) && previous != Some(m.layout) {
                self.invalid += 1;
                continue;
            }
            self.layout = Some(m.layout);
            match self.record(&m) {
                Err(e) => return Some(Err(e)),
                Ok(None) => continue,
                Ok(Some(r)) => {
                    self.frames += 1;
                    return Some(Ok(r));
                }
            }
        }
    }

    /// The record of one message; `None` when it only starts the clock or repeats the last
    /// sample (counted as invalid).
    fn record(&mut self, m: &Mtdata2) -> Result<Option<ImuRecord>, XsensError> {
        let number = self.frames + self.invalid + 1;
        let dq = m.delta_q.ok_or(XsensError::Missing {
            what: "DeltaQ",
            id: data_id::DELTA_Q,
            frame: number,
        })?;
        let dv = m.delta_v.ok_or(XsensError::Missing {
            what: "DeltaV",
            id: data_id::DELTA_V,
            frame: number,
        })?;
        let norm = dq.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(0.5..=1.5).contains(&norm) {
            // Not an orientation increment: a corrupted frame that passed the checksum.
            self.invalid += 1;
            return Ok(None);
        }
        let Some((seq, t_ns, dt, missing)) = self.timing(m)? else {
            return Ok(None);
        };
        let mut flags = 0;
        let pending = std::mem::take(&mut self.gap_pending);
        if missing > 0 || pending {
            flags |= status::GAP_BEFORE;
            self.gaps += missing;
        }
        if m.status.is_some_and(|s| s & STATUS_CLIP_MASK != 0) {
            flags |= status::SATURATED;
        }
        self.last = Some(Last {
            counter: m.counter,
            time_fine: m.time_fine,
            t_ns,
            seq,
        });
        let mount = &self.config.mount;
        Ok(Some(ImuRecord {
            seq,
            t_ns,
            dt,
            dtheta: mount.to_body(rotation_vector(dq)),
            dv: mount.to_body(dv),
            status: flags,
        }))
    }

    /// (seq, t_ns, dt, samples missing before) of a message, from its counter and clock and
    /// the last record's; `None` for a repeat or the clock's first tick without a rate.
    fn timing(&mut self, m: &Mtdata2) -> Result<Option<(u64, i64, f64, u64)>, XsensError> {
        let rate = self.config.rate_hz.filter(|r| r.is_finite() && *r > 0.0);
        let nominal_ticks = rate.map(|r| f64::from(TICKS_PER_S) / r);
        let interruption = self.interruption.take();
        let Some(last) = self.last else {
            // The first message.
            let Some(rate) = rate else {
                if m.time_fine.is_none() {
                    return Err(XsensError::NoTime);
                }
                self.last = Some(Last {
                    counter: m.counter,
                    time_fine: m.time_fine,
                    t_ns: m.time_fine.map_or(0, |t| i64::from(t) * 100_000),
                    seq: u64::MAX,
                });
                return Ok(None);
            };
            let dt = 1.0 / rate;
            let t_ns = m
                .time_fine
                .map_or((dt * 1e9).round() as i64, |t| i64::from(t) * 100_000);
            return Ok(Some((0, t_ns, dt, 0)));
        };
        if let (Some(elapsed_ns), Some(rate)) = (interruption, rate)
            && let Some(t) = across_interruption(&last, m, elapsed_ns, rate)
        {
            return Ok(Some(t));
        }
        let steps_counter = match (last.counter, m.counter) {
            (Some(a), Some(b)) => Some(u64::from(b.wrapping_sub(a))),
            _ => None,
        };
        let ticks = match (last.time_fine, m.time_fine) {
            (Some(a), Some(b)) => Some(u64::from(b.wrapping_sub(a))),
            _ => None,
        };
        let steps = match (steps_counter, ticks, nominal_ticks) {
            (Some(n), _, _) => n,
            (None, Some(t), Some(nt)) => ((t as f64 / nt).round() as u64).max(1),
            (None, Some(_), None) => 1,
            (None, None, Some(_)) => 1,
            (None, None, None) => return Err(XsensError::NoTime),
        };
        if steps == 0 || ticks == Some(0) || ticks.is_some_and(|t| t > u64::from(u32::MAX / 2)) {
            // The same sample again, or a clock that went backwards.
            self.invalid += 1;
            return Ok(None);
        }
        let (step_ns, dt) = match (ticks, rate) {
            (Some(t), _) => (
                t as i64 * 100_000,
                t as f64 / steps as f64 / f64::from(TICKS_PER_S),
            ),
            (None, Some(r)) => ((steps as f64 / r * 1e9).round() as i64, 1.0 / r),
            (None, None) => return Err(XsensError::NoTime),
        };
        // Checked: frames whose clock jumps by up to half its range each (or a resume point
        // near the end) would run the time out of i64 (a panic in a debug build, a time
        // wrapped into the past in release); such a frame is unusable.
        let Some(t_ns) = last.t_ns.checked_add(step_ns) else {
            self.invalid += 1;
            return Ok(None);
        };
        let seq = last.seq.wrapping_add(steps);
        Ok(Some((seq, t_ns, dt, steps - 1)))
    }
}

/// (seq, t_ns, dt, samples missing before) of the first message after an interruption of
/// `elapsed_ns` of host time (see [`Decoder::interrupted`]) when the counter and clock cannot
/// tell it alone; `None` when they can (the usual timing applies).
fn across_interruption(
    last: &Last,
    m: &Mtdata2,
    elapsed_ns: u64,
    rate: f64,
) -> Option<(u64, i64, f64, u64)> {
    // Samples the sensor produced meanwhile, this one included, at its configured rate.
    let expected = ((elapsed_ns as f64 * 1e-9 * rate).round() as u64).max(1);
    let ticks = match (last.time_fine, m.time_fine) {
        (Some(a), Some(b)) => Some(u64::from(b.wrapping_sub(a))),
        _ => None,
    };
    let restarted = ticks.is_some_and(|t| t > u64::from(u32::MAX / 2));
    let steps = match (last.counter, m.counter) {
        _ if restarted => expected,
        (Some(a), Some(b)) => {
            let n = u64::from(b.wrapping_sub(a));
            // Whole turns of the u16 counter while away, from the time elapsed.
            let turns = ((expected as f64 - n as f64) / 65536.0).round().max(0.0) as u64;
            if n == 0 || turns == 0 {
                return None;
            }
            n + turns * 65536
        }
        _ if ticks.is_some() => return None,
        _ => expected,
    };
    let (step_ns, dt) = match ticks {
        Some(t) if !restarted => (
            t as i64 * 100_000,
            t as f64 / steps as f64 / f64::from(TICKS_PER_S),
        ),
        _ => ((steps as f64 / rate * 1e9).round() as i64, 1.0 / rate),
    };
    let t_ns = last.t_ns.checked_add(step_ns)?;
    Some((last.seq.wrapping_add(steps), t_ns, dt, steps - 1))
}
