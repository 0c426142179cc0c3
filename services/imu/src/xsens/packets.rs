//! The packets of an MTData2 message: identifier (u16 big-endian), size (u8), payload
//! (big-endian).

use super::{XsensError, data_id};

/// Number format of a floating-point output: the data identifier's low two bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// IEEE 754 single precision (bits `00`).
    Float32,
    /// Fixed point 12.20 (bits `01`): not supported.
    Fixed1220,
    /// Fixed point 16.32 (bits `10`): not supported.
    Fixed1632,
    /// IEEE 754 double precision (bits `11`).
    Float64,
}

impl Format {
    /// The format of data identifier `id`.
    pub fn of(id: u16) -> Format {
        match id & 0x3 {
            0 => Format::Float32,
            1 => Format::Fixed1220,
            2 => Format::Fixed1632,
            _ => Format::Float64,
        }
    }

    /// The identifier's format bits.
    pub fn bits(self) -> u16 {
        match self {
            Format::Float32 => 0,
            Format::Fixed1220 => 1,
            Format::Fixed1632 => 2,
            Format::Float64 => 3,
        }
    }

    /// Bytes per value.
    pub fn width(self) -> usize {
        match self {
            Format::Float32 | Format::Fixed1220 => 4,
            Format::Fixed1632 => 6,
            Format::Float64 => 8,
        }
    }

    /// Name, for messages.
    pub fn name(self) -> &'static str {
        match self {
            Format::Float32 => "float32",
            Format::Fixed1220 => "fixed point 12.20",
            Format::Fixed1632 => "fixed point 16.32",
            Format::Float64 => "float64",
        }
    }
}

/// The outputs of one MTData2 message this decoder uses.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Mtdata2 {
    /// PacketCounter.
    pub counter: Option<u16>,
    /// SampleTimeFine [1/10000 s].
    pub time_fine: Option<u32>,
    /// StatusWord.
    pub status: Option<u32>,
    /// DeltaQ (q0, q1, q2, q3), sensor frame.
    pub delta_q: Option<[f64; 4]>,
    /// DeltaV [m/s], sensor frame.
    pub delta_v: Option<[f64; 3]>,
    /// Signature of the packet layout (identifiers and sizes in order): a device sends the
    /// same layout until it is configured otherwise.
    pub layout: u64,
}

/// Reads `N` big-endian floats of `format` from `p` (its length already checked).
fn floats<const N: usize>(p: &[u8], format: Format) -> [f64; N] {
    let mut out = [0.0; N];
    let w = format.width();
    for (i, o) in out.iter_mut().enumerate() {
        let b = &p[i * w..(i + 1) * w];
        *o = match format {
            Format::Float64 => f64::from_be_bytes(b.try_into().expect("8 bytes")),
            _ => f32::from_be_bytes(b.try_into().expect("4 bytes")) as f64,
        };
    }
    out
}

/// A float output of `N` values: `Ok(None)` when its size does not fit its format (the frame
/// is unusable), an error for a format not supported.
fn float_packet<const N: usize>(
    what: &'static str,
    id: u16,
    p: &[u8],
) -> Result<Option<[f64; N]>, XsensError> {
    let format = Format::of(id);
    if matches!(format, Format::Fixed1220 | Format::Fixed1632) {
        return Err(XsensError::Unsupported {
            what,
            id,
            format: format.name(),
        });
    }
    if p.len() != N * format.width() {
        return Ok(None);
    }
    let v = floats::<N>(p, format);
    Ok(v.iter().all(|x| x.is_finite()).then_some(v))
}

impl Mtdata2 {
    /// Parses the data of an MTData2 message. `Ok(None)`: the packets do not tile the data
    /// exactly, or a used packet has the wrong size or a non-finite value (the frame is
    /// unusable); an error: a required output in a format not supported.
    pub fn parse(data: &[u8]) -> Result<Option<Mtdata2>, XsensError> {
        let mut m = Mtdata2 {
            layout: 0xcbf2_9ce4_8422_2325,
            ..Mtdata2::default()
        };
        let mut at = 0;
        while at < data.len() {
            if data.len() - at < 3 {
                return Ok(None);
            }
            let id = u16::from_be_bytes([data[at], data[at + 1]]);
            let size = data[at + 2] as usize;
            let Some(p) = data.get(at + 3..at + 3 + size) else {
                return Ok(None);
            };
            at += 3 + size;
            m.layout =
                (m.layout ^ (u64::from(id) << 8 | size as u64)).wrapping_mul(0x100_0000_01b3);
            let ok = match id & 0xFFF0 {
                data_id::DELTA_Q => {
                    m.delta_q = float_packet::<4>("DeltaQ", id, p)?;
                    m.delta_q.is_some()
                }
                data_id::DELTA_V => {
                    m.delta_v = float_packet::<3>("DeltaV", id, p)?;
                    m.delta_v.is_some()
                }
                _ if id == data_id::PACKET_COUNTER => {
                    m.counter = <[u8; 2]>::try_from(p).ok().map(u16::from_be_bytes);
                    m.counter.is_some()
                }
                _ if id == data_id::SAMPLE_TIME_FINE => {
                    m.time_fine = <[u8; 4]>::try_from(p).ok().map(u32::from_be_bytes);
                    m.time_fine.is_some()
                }
                _ if id == data_id::STATUS_WORD => {
                    m.status = <[u8; 4]>::try_from(p).ok().map(u32::from_be_bytes);
                    m.status.is_some()
                }
                // Unknown (or unused) packets are skipped by their size.
                _ => true,
            };
            if !ok {
                return Ok(None);
            }
        }
        Ok(Some(m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet(id: u16, payload: &[u8]) -> Vec<u8> {
        let mut v = id.to_be_bytes().to_vec();
        v.push(payload.len() as u8);
        v.extend_from_slice(payload);
        v
    }

    #[test]
    fn parses_float32_and_float64_and_skips_unknown_packets() {
        let mut d = packet(0x2030, &[1, 2, 3, 4, 5, 6, 7, 8]); // orientation: unknown here
        let q: Vec<u8> = [1.0f32, 0.001, -0.002, 0.003]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        d.extend(packet(0x8030, &q));
        let v: Vec<u8> = [0.01f64, -0.02, 0.098]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        d.extend(packet(0x4013, &v));
        d.extend(packet(0x1020, &7u16.to_be_bytes()));
        d.extend(packet(0x1060, &123_456u32.to_be_bytes()));
        d.extend(packet(0xE020, &0x100u32.to_be_bytes()));
        let m = Mtdata2::parse(&d).unwrap().unwrap();
        assert_eq!(m.delta_q.unwrap()[1], 0.001f32 as f64);
        assert_eq!(m.delta_v.unwrap(), [0.01, -0.02, 0.098]);
        assert_eq!(m.counter, Some(7));
        assert_eq!(m.time_fine, Some(123_456));
        assert_eq!(m.status, Some(0x100));
    }

    #[test]
    fn fixed_point_is_refused_by_name() {
        let d = packet(0x8031, &[0; 16]);
        let e = Mtdata2::parse(&d).unwrap_err();
        assert!(e.to_string().contains("DeltaQ"), "{e}");
        assert!(e.to_string().contains("fixed point 12.20"), "{e}");
        let d = packet(0x4012, &[0; 18]);
        let e = Mtdata2::parse(&d).unwrap_err();
        assert!(e.to_string().contains("DeltaV") && e.to_string().contains("16.32"));
    }

    #[test]
    fn overruns_wrong_sizes_and_non_finite_values_are_unusable() {
        // The size says 10 bytes, 4 follow.
        assert_eq!(Mtdata2::parse(&[0x10, 0x20, 10, 0, 1, 2, 3]).unwrap(), None);
        // A trailing partial header.
        let mut d = packet(0x1020, &[0, 1]);
        d.push(0x10);
        assert_eq!(Mtdata2::parse(&d).unwrap(), None);
        // A counter of 3 bytes.
        assert_eq!(Mtdata2::parse(&packet(0x1020, &[0, 1, 2])).unwrap(), None);
        // DeltaV of float32 with 8 bytes.
        assert_eq!(Mtdata2::parse(&packet(0x4010, &[0; 8])).unwrap(), None);
        let nan: Vec<u8> = [f32::NAN, 0.0, 0.0]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        assert_eq!(Mtdata2::parse(&packet(0x4010, &nan)).unwrap(), None);
        // Empty data is a message without outputs (not an error of the framing).
        assert!(Mtdata2::parse(&[]).unwrap().unwrap().delta_q.is_none());
    }
}
