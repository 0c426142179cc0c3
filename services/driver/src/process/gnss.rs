//! The GNSS input of a replay (`--gnss FILE`): fixes read with `ins-gnss` (RTKLIB `.pos` or
//! NMEA 0183) or simulated (`--gnss-sim`, [`super::gnss_sim`]), withheld inside the outages of `--gnss-outages`, and published on
//! `ins/v1/aiding/gnss` interleaved with the IMU samples by time, as the height aiding is:
//! each fix just before the first IMU sample later than it, with that sample's `imu_seq`. So
//! every consumer meets a fix at the same sample at any replay speed.
//!
//! Times: a fix's time of validity is GPS time in ns since the GPS epoch; the IMU samples of a
//! described CSV with GPS week and time of week are on the same scale. For another IMU time
//! scale, `--gnss-time-offset-s` is added to the fixes' times.

use std::path::Path;

use ins_gnss::{GnssConfig, GnssError, GnssFormat, GnssReader, Quality};
use ins_messages::{
    GNSS_HAS_SIGMA, GNSS_HAS_VELOCITY, GNSS_HAS_VELOCITY_SIGMA, GNSS_HAS_VERTICAL_VELOCITY,
    GNSS_MARK, GNSS_QUALITY_DGPS, GNSS_QUALITY_FIXED, GNSS_QUALITY_FLOAT, GNSS_QUALITY_OTHER,
    GNSS_QUALITY_PPP, GNSS_QUALITY_SBAS, GNSS_QUALITY_SINGLE, GnssFix, Header,
};
use ins_runtime::mono_ns;

/// One outage: fixes from `start_s` to `start_s + len_s` after the first fix are withheld.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outage {
    /// Start, seconds after the first fix.
    pub start_s: f64,
    /// Length [s].
    pub len_s: f64,
}

/// Parses `START:LEN[,START:LEN…]` (seconds from the first fix).
pub fn parse_outages(text: &str) -> Result<Vec<Outage>, String> {
    let mut v = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (a, b) = part
            .split_once(':')
            .ok_or_else(|| format!("`{part}` is not START:LEN (seconds from the first fix)"))?;
        let start_s: f64 = a
            .trim()
            .parse()
            .map_err(|_| format!("`{a}` in `{part}` is not a number of seconds"))?;
        let len_s: f64 = b
            .trim()
            .parse()
            .map_err(|_| format!("`{b}` in `{part}` is not a number of seconds"))?;
        if !(start_s.is_finite() && start_s >= 0.0 && len_s.is_finite() && len_s > 0.0) {
            return Err(format!(
                "`{part}`: the start must be ≥ 0 and the length > 0 seconds"
            ));
        }
        v.push(Outage { start_s, len_s });
    }
    Ok(v)
}

/// What the feed did (for the driver's summary and checkpoint).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GnssCounts {
    /// Fixes published.
    pub published: u64,
    /// Fixes withheld by the outages.
    pub withheld: u64,
    /// Bad lines skipped (with `--on-error skip`).
    pub skipped: u64,
}

/// The fixes of a file, pending the IMU samples they precede.
pub struct GnssFeed {
    reader: Box<dyn Iterator<Item = Result<ins_gnss::GnssFix, GnssError>> + Send>,
    outages: Vec<Outage>,
    offset_ns: i64,
    first_ns: Option<i64>,
    pending: Option<ins_gnss::GnssFix>,
    skip: bool,
    /// What was published, withheld and skipped.
    pub counts: GnssCounts,
}

impl GnssFeed {
    /// Opens `path` (`format` or detected) and reads up to the first fix to publish.
    pub fn open(
        path: &Path,
        format: Option<GnssFormat>,
        outages: Vec<Outage>,
        offset_s: f64,
        skip: bool,
    ) -> Result<GnssFeed, GnssError> {
        let reader = GnssReader::open(path, format, GnssConfig::default())?;
        Self::of(Box::new(reader), outages, offset_s, skip)
    }

    /// The fixes of the simulated receiver ([`super::gnss_sim`]), on the IMU's time scale.
    pub fn simulated(
        sim: super::gnss_sim::SimGnss,
        outages: Vec<Outage>,
    ) -> Result<GnssFeed, GnssError> {
        Self::of(Box::new(sim), outages, 0.0, false)
    }

    fn of(
        reader: Box<dyn Iterator<Item = Result<ins_gnss::GnssFix, GnssError>> + Send>,
        outages: Vec<Outage>,
        offset_s: f64,
        skip: bool,
    ) -> Result<GnssFeed, GnssError> {
        let mut feed = GnssFeed {
            reader,
            outages,
            offset_ns: (offset_s * 1e9).round() as i64,
            first_ns: None,
            pending: None,
            skip,
            counts: GnssCounts::default(),
        };
        feed.pending = feed.pull()?;
        Ok(feed)
    }

    /// The time of the pending fix on the IMU's time scale, if any.
    pub fn pending_t_ns(&self) -> Option<i64> {
        self.pending.map(|f| f.t_gps_ns + self.offset_ns)
    }

    /// The next fix outside the outages; bad lines are errors, or skipped and counted.
    fn pull(&mut self) -> Result<Option<ins_gnss::GnssFix>, GnssError> {
        loop {
            let fix = match self.reader.next() {
                None => return Ok(None),
                Some(Ok(f)) => f,
                Some(Err(e)) if self.skip && skippable(&e) => {
                    if self.counts.skipped == 0 {
                        tracing::warn!("skipping bad GNSS lines; first: {e}");
                    }
                    self.counts.skipped += 1;
                    continue;
                }
                Some(Err(e)) => return Err(e),
            };
            let first = *self.first_ns.get_or_insert(fix.t_gps_ns);
            let since = (fix.t_gps_ns - first) as f64 * 1e-9;
            if self
                .outages
                .iter()
                .any(|o| since >= o.start_s && since < o.start_s + o.len_s)
            {
                self.counts.withheld += 1;
                continue;
            }
            return Ok(Some(fix));
        }
    }

    /// Takes the pending fix if it is earlier than `t_ns` (`None`: whatever is left), as the
    /// wire sample for the IMU sample `next_seq`, and reads the next one.
    pub fn take_before(
        &mut self,
        t_ns: Option<i64>,
        next_seq: u64,
    ) -> Result<Option<GnssFix>, GnssError> {
        let Some(t) = self.pending_t_ns() else {
            return Ok(None);
        };
        if t_ns.is_some_and(|limit| t >= limit) {
            return Ok(None);
        }
        let fix = self.pending.take().expect("pending");
        self.pending = self.pull()?;
        self.counts.published += 1;
        Ok(Some(wire_fix(&fix, t, next_seq)))
    }

    /// Whether every fix was taken.
    pub fn is_exhausted(&self) -> bool {
        self.pending.is_none()
    }

    /// The progress mark to publish before IMU sample `next_seq` at `t_ns` (the previous one
    /// at `prev_t_ns`, `None` for the first) when no fix came before it: one when the sample
    /// starts a new [`MARK_INTERVAL_NS`] of sensor time, none once the fixes are exhausted
    /// (their end says more). A function of the samples' times alone, so a successor
    /// publishes the same marks.
    pub fn mark(&self, t_ns: i64, prev_t_ns: Option<i64>, next_seq: u64) -> Option<GnssFix> {
        if self.is_exhausted() {
            return None;
        }
        let slot = |t: i64| t.div_euclid(MARK_INTERVAL_NS);
        if prev_t_ns.is_some_and(|p| slot(p) == slot(t_ns)) {
            return None;
        }
        Some(GnssFix {
            header: Header {
                imu_seq: next_seq,
                sensor_time_ns: t_ns,
                origin_mono_ns: mono_ns(),
                ..Header::default()
            },
            flags: GNSS_MARK,
            ..GnssFix::default()
        })
    }
}

/// The sensor time between two progress marks while no fix comes [ns]: a quarter second,
/// well inside the aiding's feedback lag, so an outage never holds the pipeline.
pub const MARK_INTERVAL_NS: i64 = 250_000_000;

fn skippable(e: &GnssError) -> bool {
    !matches!(
        e.kind(),
        ins_gnss::GnssErrorKind::Io | ins_gnss::GnssErrorKind::Header
    )
}

/// The wire form of a fix at time `t_ns` (the IMU's scale), before IMU sample `next_seq`.
pub fn wire_fix(f: &ins_gnss::GnssFix, t_ns: i64, next_seq: u64) -> GnssFix {
    let mut flags = 0;
    let mut out = GnssFix {
        header: Header {
            imu_seq: next_seq,
            sensor_time_ns: t_ns,
            origin_mono_ns: mono_ns(),
            ..Header::default()
        },
        lat: f.latitude_rad,
        lon: f.longitude_rad,
        height: f.height_m,
        quality: match f.quality {
            Quality::Fixed => GNSS_QUALITY_FIXED,
            Quality::Float => GNSS_QUALITY_FLOAT,
            Quality::Sbas => GNSS_QUALITY_SBAS,
            Quality::Dgps => GNSS_QUALITY_DGPS,
            Quality::Single => GNSS_QUALITY_SINGLE,
            Quality::Ppp => GNSS_QUALITY_PPP,
            _ => GNSS_QUALITY_OTHER,
        },
        satellites: f.satellites.map_or(0, u32::from),
        source_line: f.line,
        ..GnssFix::default()
    };
    if let Some(s) = f.sigma_enu_m {
        out.sigma_enu = s;
        flags |= GNSS_HAS_SIGMA;
    }
    if let Some(v) = &f.velocity {
        out.vel_enu = v.enu_mps;
        flags |= GNSS_HAS_VELOCITY;
        if v.has_up {
            flags |= GNSS_HAS_VERTICAL_VELOCITY;
        }
        if let Some(s) = v.sigma_enu_mps {
            out.sigma_vel_enu = s;
            flags |= GNSS_HAS_VELOCITY_SIGMA;
        }
    }
    out.flags = flags;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outages_parse_and_refuse_by_name() {
        assert_eq!(
            parse_outages("40:15, 85:15").unwrap(),
            vec![
                Outage {
                    start_s: 40.0,
                    len_s: 15.0
                },
                Outage {
                    start_s: 85.0,
                    len_s: 15.0
                }
            ]
        );
        assert!(parse_outages("40-15").unwrap_err().contains("START:LEN"));
        assert!(parse_outages("x:15").unwrap_err().contains("`x`"));
        assert!(parse_outages("10:0").unwrap_err().contains("length > 0"));
    }
}
