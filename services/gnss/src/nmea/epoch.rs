//! Combining the sentences of one epoch into a fix, and dating epochs.

use std::collections::VecDeque;

use super::NmeaStats;
use super::sentence::{Gga, Gst, Rmc};
use crate::config::{CalendarDate, GnssConfig};
use crate::error::GnssError;
use crate::fix::{GnssFix, GnssVelocity};
use crate::time::{NS_PER_DAY, calendar_to_ns, utc_to_gps_ns};

/// Epochs held at most while waiting for a date (older ones are reported and dropped).
pub const MAX_HELD_EPOCHS: usize = 64;

/// The sentences of one UTC time.
#[derive(Clone, Debug)]
pub(crate) struct Epoch {
    pub(crate) tod_ns: i64,
    /// Line of the first sentence of the epoch.
    pub(crate) first_line: u64,
    pub(crate) gga: Option<(Gga, u64)>,
    pub(crate) date: Option<CalendarDate>,
    pub(crate) rmc_velocity: Option<[f64; 2]>,
    pub(crate) vtg_velocity: Option<[f64; 2]>,
    pub(crate) sigma_enu: Option<[f64; 3]>,
}

impl Epoch {
    pub(crate) fn new(tod_ns: i64, line: u64) -> Self {
        Self {
            tod_ns,
            first_line: line,
            gga: None,
            date: None,
            rmc_velocity: None,
            vtg_velocity: None,
            sigma_enu: None,
        }
    }

    pub(crate) fn add_gga(&mut self, gga: Gga, line: u64) {
        self.gga.get_or_insert((gga, line));
    }

    pub(crate) fn add_rmc(&mut self, rmc: Rmc) {
        self.date = self.date.or(rmc.date);
        self.rmc_velocity = self.rmc_velocity.or(rmc.velocity);
    }

    pub(crate) fn add_gst(&mut self, gst: Gst) {
        self.sigma_enu = self.sigma_enu.or(gst.sigma_enu);
    }

    fn line(&self) -> u64 {
        self.gga.as_ref().map_or(self.first_line, |g| g.1)
    }
}

/// Dates epochs and turns them into fixes, in order.
pub(crate) struct Dating {
    name: String,
    config: GnssConfig,
    /// UTC ns (since 1980-01-06 on the UTC calendar) of 00:00 of the last dated epoch's day,
    /// and that epoch's time of day.
    day: Option<(i64, i64)>,
    held: VecDeque<Epoch>,
    previous_ns: Option<i64>,
}

fn day_start(date: CalendarDate) -> i64 {
    // CalendarDate is checked, so the calendar conversion cannot fail.
    calendar_to_ns(date.year, date.month, date.day, 0, 0, 0).unwrap_or(0)
}

impl Dating {
    pub(crate) fn new(name: String, config: GnssConfig) -> Self {
        let day = config.nmea_date.map(|d| (day_start(d), 0));
        Self {
            name,
            config,
            day,
            held: VecDeque::new(),
            previous_ns: None,
        }
    }

    /// A completed epoch: date it (or hold it) and emit what is ready.
    pub(crate) fn complete(
        &mut self,
        epoch: Epoch,
        stats: &mut NmeaStats,
        out: &mut Vec<Result<GnssFix, GnssError>>,
    ) {
        let day = match (epoch.date, self.day) {
            (Some(date), _) => day_start(date),
            // Midnight passed when the time of day falls back by more than 12 h.
            (None, Some((day, tod))) if epoch.tod_ns + NS_PER_DAY / 2 < tod => day + NS_PER_DAY,
            (None, Some((day, _))) => day,
            (None, None) => {
                self.held.push_back(epoch);
                if self.held.len() > MAX_HELD_EPOCHS {
                    let dropped = self.held.pop_front().expect("not empty");
                    out.push(Err(self.no_date(&dropped)));
                }
                return;
            }
        };
        if !self.held.is_empty() {
            // Date the held epochs backwards from this one, a day earlier where the time
            // of day steps forward going back (midnight between them).
            let mut held: Vec<Epoch> = self.held.drain(..).collect();
            let mut days = Vec::with_capacity(held.len());
            let (mut d, mut next_tod) = (day, epoch.tod_ns);
            for e in held.iter().rev() {
                if e.tod_ns > next_tod {
                    d -= NS_PER_DAY;
                }
                next_tod = e.tod_ns;
                days.push(d);
            }
            days.reverse();
            for (e, d) in held.drain(..).zip(days) {
                self.emit(e, d, stats, out);
            }
        }
        self.day = Some((day, epoch.tod_ns));
        self.emit(epoch, day, stats, out);
    }

    /// End of input: the held epochs can no longer be dated.
    pub(crate) fn finish(&mut self, out: &mut Vec<Result<GnssFix, GnssError>>) {
        while let Some(e) = self.held.pop_front() {
            out.push(Err(self.no_date(&e)));
        }
    }

    fn no_date(&self, e: &Epoch) -> GnssError {
        GnssError::Header {
            file: self.name.clone(),
            line: e.line(),
            problem: "date: this epoch has no date (no RMC sentence gave one before the \
                      input ended or more epochs came); give `nmea_date`"
                .into(),
        }
    }

    fn emit(
        &mut self,
        e: Epoch,
        day: i64,
        stats: &mut NmeaStats,
        out: &mut Vec<Result<GnssFix, GnssError>>,
    ) {
        let Some((gga, line)) = e.gga else {
            stats.without_position += 1;
            return;
        };
        let Some(fix) = gga.fix else {
            stats.no_fix += 1;
            return;
        };
        if !fix.separation_given {
            stats.no_geoid_separation += 1;
        }
        let t_gps_ns = utc_to_gps_ns(day + e.tod_ns, self.config.leap_seconds);
        if let Some(previous) = self.previous_ns
            && t_gps_ns <= previous
        {
            out.push(Err(GnssError::TimeNotIncreasing {
                file: self.name.clone(),
                line,
                t_gps_ns,
                previous_gps_ns: previous,
            }));
            return;
        }
        self.previous_ns = Some(t_gps_ns);
        let velocity = e
            .vtg_velocity
            .or(e.rmc_velocity)
            .map(|[ve, vn]| GnssVelocity {
                enu_mps: [ve, vn, 0.0],
                has_up: false,
                sigma_enu_mps: None,
            });
        stats.fixes += 1;
        out.push(Ok(GnssFix {
            t_gps_ns,
            latitude_rad: fix.lat_rad,
            longitude_rad: fix.lon_rad,
            height_m: fix.height_m,
            sigma_enu_m: e.sigma_enu,
            velocity,
            quality: fix.quality,
            satellites: fix.satellites,
            age_s: fix.age_s,
            ratio: None,
            line,
        }));
    }
}
