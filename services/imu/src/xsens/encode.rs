//! [`Encoder`]: writes what an MTi would send for given increments, for tests and
//! simulators (the driver's simulator, the live-input tests): MTData2 frames with
//! PacketCounter, SampleTimeFine, DeltaQ, DeltaV and StatusWord.

use super::{
    Format, MID_MTDATA2, Mount, PREAMBLE, STATUS_CLIP_MASK, TICKS_PER_S, checksum, data_id,
};
use crate::record::{ImuRecord, status};

/// Quaternion (scalar first) of the rotation vector `phi`, exactly.
pub fn delta_q(phi: [f64; 3]) -> [f64; 4] {
    let a = (phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]).sqrt();
    if a == 0.0 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let k = (0.5 * a).sin() / a;
    [(0.5 * a).cos(), k * phi[0], k * phi[1], k * phi[2]]
}

/// Writes MTData2 frames.
#[derive(Debug, Clone)]
pub struct Encoder {
    format: Format,
    mount: Mount,
    rate_hz: f64,
    counter: u16,
    /// SampleTimeFine of the sample before the first.
    time_origin: u32,
}

impl Encoder {
    /// Frames with floats of `format` (float32 or float64), increments given in the body
    /// frame and written in the sensor frame of `mount`, at `rate_hz`.
    pub fn new(format: Format, mount: Mount, rate_hz: f64) -> Self {
        Encoder {
            format,
            mount,
            rate_hz,
            counter: 0,
            time_origin: 0,
        }
    }

    /// Starts the sensor clock at `ticks` (e.g. near the u32 wrap-around) and the counter at
    /// `counter`.
    pub fn with_origin(mut self, ticks: u32, counter: u16) -> Self {
        self.time_origin = ticks;
        self.counter = counter;
        self
    }

    /// The PacketCounter of sample `seq`.
    pub fn counter_of(&self, seq: u64) -> u16 {
        self.counter.wrapping_add(seq as u16)
    }

    /// The SampleTimeFine at the end of sample `seq` (the clock advances by the interval at
    /// the rate, `seq + 1` intervals after the origin).
    pub fn time_of(&self, seq: u64) -> u32 {
        let ticks = ((seq + 1) as f64 * f64::from(TICKS_PER_S) / self.rate_hz).round() as u64;
        self.time_origin.wrapping_add(ticks as u32)
    }

    /// The frame of `r` (its `seq` sets the counter and the clock; saturation sets the
    /// clipping flags).
    pub fn frame(&mut self, r: &ImuRecord) -> Vec<u8> {
        let q = delta_q(self.mount.to_sensor(r.dtheta));
        let v = self.mount.to_sensor(r.dv);
        let clip = if r.status & status::SATURATED != 0 {
            STATUS_CLIP_MASK
        } else {
            0
        };
        let mut data = Vec::with_capacity(80);
        let mut packet = |id: u16, payload: &[u8]| {
            data.extend_from_slice(&id.to_be_bytes());
            data.push(payload.len() as u8);
            data.extend_from_slice(payload);
        };
        packet(
            data_id::PACKET_COUNTER,
            &self.counter_of(r.seq).to_be_bytes(),
        );
        packet(
            data_id::SAMPLE_TIME_FINE,
            &self.time_of(r.seq).to_be_bytes(),
        );
        let floats = |x: &[f64]| -> Vec<u8> {
            match self.format {
                Format::Float64 => x.iter().flat_map(|f| f.to_be_bytes()).collect(),
                _ => x.iter().flat_map(|f| (*f as f32).to_be_bytes()).collect(),
            }
        };
        let bits = self.format.bits();
        packet(data_id::DELTA_Q | bits, &floats(&q));
        packet(data_id::DELTA_V | bits, &floats(&v));
        packet(data_id::STATUS_WORD, &clip.to_be_bytes());
        frame_of(MID_MTDATA2, &data)
    }
}

/// A whole frame (preamble, bus id, message id, length, data, checksum) of `data`.
pub fn frame_of(mid: u8, data: &[u8]) -> Vec<u8> {
    let mut f = vec![PREAMBLE, super::BUS_ID, mid];
    if data.len() < 0xFF {
        f.push(data.len() as u8);
    } else {
        f.push(0xFF);
        f.extend_from_slice(&(data.len() as u16).to_be_bytes());
    }
    f.extend_from_slice(data);
    f.push(checksum(&f[1..]));
    f
}
