//! Options of the GNSS readers, as a launch file gives them (e.g. a `[gnss]` table).

use std::fmt;
use std::str::FromStr;

use serde::Deserialize;

use crate::time::{DEFAULT_LEAP_SECONDS, days_in_month};

/// Options of the GNSS readers. Every field has a default, so an empty table is valid, and
/// an unknown key is an error:
///
/// ```
/// let c: ins_gnss::GnssConfig = toml::from_str("nmea_date = \"2025-07-08\"").unwrap();
/// assert_eq!((c.leap_seconds, c.nmea_date.unwrap().to_string().as_str()), (18, "2025-07-08"));
/// assert!(toml::from_str::<ins_gnss::GnssConfig>("leap_second = 18").is_err());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GnssConfig {
    /// GPS − UTC \[s\] used to convert UTC times (all NMEA times; RTKLIB `.pos` files written
    /// in UTC or JST) to GPS time. Default [`DEFAULT_LEAP_SECONDS`] (18, valid since
    /// 2017-01-01). Example: `leap_seconds = 18`.
    pub leap_seconds: i32,
    /// UTC date of NMEA epochs seen before the first RMC sentence (which carries the date),
    /// `"yyyy-mm-dd"`. Without it such epochs are held until an RMC gives the date (and
    /// reported as errors if none comes). Example: `nmea_date = "2025-07-08"`.
    pub nmea_date: Option<CalendarDate>,
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            leap_seconds: DEFAULT_LEAP_SECONDS,
            nmea_date: None,
        }
    }
}

/// A calendar date, written `yyyy-mm-dd`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Deserialize)]
#[serde(try_from = "String")]
pub struct CalendarDate {
    /// Year, e.g. 2025.
    pub year: i64,
    /// Month 1..=12.
    pub month: u32,
    /// Day of the month 1..=31.
    pub day: u32,
}

impl CalendarDate {
    /// A date, checked (`None` for 2025-02-29, a year outside 1980..=2200, …).
    pub fn new(year: i64, month: u32, day: u32) -> Option<Self> {
        let ok = (1980..=2200).contains(&year) && day >= 1 && day <= days_in_month(year, month);
        ok.then_some(Self { year, month, day })
    }
}

impl FromStr for CalendarDate {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("`{s}` is not a date yyyy-mm-dd (1980 to 2200)");
        let mut parts = s.trim().split('-');
        let (Some(y), Some(m), Some(d), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(bad());
        };
        let (Ok(y), Ok(m), Ok(d)) = (y.parse(), m.parse(), d.parse()) else {
            return Err(bad());
        };
        CalendarDate::new(y, m, d).ok_or_else(bad)
    }
}

impl TryFrom<String> for CalendarDate {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl fmt::Display for CalendarDate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:04}-{:02}-{:02}", self.year, self.month, self.day)
    }
}
