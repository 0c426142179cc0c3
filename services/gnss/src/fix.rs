//! The GNSS fix every reader yields: [`GnssFix`], its [`Quality`] and optional
//! [`GnssVelocity`].

use crate::time::format_calendar;

/// Solution quality, as the sources report it.
///
/// RTKLIB's `Q` maps through [`Quality::from_rtklib`], NMEA GGA's fix quality through
/// [`Quality::from_nmea_gga`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Quality {
    /// Carrier-phase RTK with the ambiguities fixed (RTKLIB Q=1, GGA 4): cm level.
    Fixed,
    /// Carrier-phase RTK with float ambiguities (RTKLIB Q=2, GGA 5): dm level.
    Float,
    /// SBAS-corrected single point (RTKLIB Q=3).
    Sbas,
    /// Code differential (RTKLIB Q=4, GGA 2).
    Dgps,
    /// Single point, no corrections (RTKLIB Q=5, GGA 1).
    Single,
    /// Precise point positioning (RTKLIB Q=6).
    Ppp,
    /// Dead reckoning / estimated (GGA 6): not a measurement; an aiding filter should not use it.
    Estimated,
    /// Any other code, as given by the source (RTKLIB Q or GGA quality).
    Other(u8),
}

impl Quality {
    /// RTKLIB `Q`: 1 fix, 2 float, 3 SBAS, 4 DGPS, 5 single, 6 PPP; anything else `Other`.
    pub fn from_rtklib(q: u8) -> Quality {
        match q {
            1 => Quality::Fixed,
            2 => Quality::Float,
            3 => Quality::Sbas,
            4 => Quality::Dgps,
            5 => Quality::Single,
            6 => Quality::Ppp,
            other => Quality::Other(other),
        }
    }

    /// NMEA GGA fix quality: 0 is no fix (`None`), 1 GPS (single), 2 DGPS, 4 RTK fixed,
    /// 5 RTK float, 6 estimated; others (3 PPS, 7 manual, 8 simulator, …) `Other`.
    pub fn from_nmea_gga(q: u8) -> Option<Quality> {
        match q {
            0 => None,
            1 => Some(Quality::Single),
            2 => Some(Quality::Dgps),
            4 => Some(Quality::Fixed),
            5 => Some(Quality::Float),
            6 => Some(Quality::Estimated),
            other => Some(Quality::Other(other)),
        }
    }

    /// Short name for logs: `fixed`, `float`, `sbas`, `dgps`, `single`, `ppp`, `estimated`,
    /// `other`.
    pub fn name(self) -> &'static str {
        match self {
            Quality::Fixed => "fixed",
            Quality::Float => "float",
            Quality::Sbas => "sbas",
            Quality::Dgps => "dgps",
            Quality::Single => "single",
            Quality::Ppp => "ppp",
            Quality::Estimated => "estimated",
            Quality::Other(_) => "other",
        }
    }
}

/// A GNSS velocity in the local level frame (ENU, as `ALGORITHMS.md`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GnssVelocity {
    /// East, north, up [m/s]. Up is 0.0 when [`GnssVelocity::has_up`] is false.
    pub enu_mps: [f64; 3],
    /// Whether the source gave the vertical component (RTKLIB `vu`: yes; NMEA RMC/VTG,
    /// speed and course over ground: no, so only east and north are measurements).
    pub has_up: bool,
    /// 1σ of east, north, up [m/s], when the source gives it (RTKLIB `sdve sdvn sdvu`).
    pub sigma_enu_mps: Option<[f64; 3]>,
}

/// One GNSS position fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GnssFix {
    /// Time of validity: GPS time in nanoseconds since the GPS epoch 1980-01-06 00:00:00 GPST
    /// (the time base of IMU files with GPS week and time of week; see [`crate::time`]).
    pub t_gps_ns: i64,
    /// Geodetic latitude \[rad\] (WGS-84).
    pub latitude_rad: f64,
    /// Longitude \[rad\], in (−π, π].
    pub longitude_rad: f64,
    /// Height above the ellipsoid \[m\].
    pub height_m: f64,
    /// Position 1σ east, north, up \[m\], when the source gives it (RTKLIB `sde sdn sdu`,
    /// NMEA GST).
    pub sigma_enu_m: Option<[f64; 3]>,
    /// Velocity, when the source gives it.
    pub velocity: Option<GnssVelocity>,
    /// Solution quality.
    pub quality: Quality,
    /// Satellites used, when given.
    pub satellites: Option<u16>,
    /// Age of the differential corrections \[s\], when given (RTKLIB `age`, GGA field 13).
    pub age_s: Option<f64>,
    /// RTKLIB's ambiguity ratio test value, when given (0 when not computed).
    pub ratio: Option<f64>,
    /// 1-based line of the input the fix was read from (NMEA: its GGA sentence).
    pub line: u64,
}

impl GnssFix {
    /// Latitude \[deg\].
    pub fn latitude_deg(&self) -> f64 {
        self.latitude_rad.to_degrees()
    }

    /// Longitude \[deg\].
    pub fn longitude_deg(&self) -> f64 {
        self.longitude_rad.to_degrees()
    }

    /// GPS time in seconds since the GPS epoch (loses sub-µs precision; keep
    /// [`GnssFix::t_gps_ns`] for arithmetic).
    pub fn t_gps_s(&self) -> f64 {
        self.t_gps_ns as f64 * 1e-9
    }

    /// The time of validity as RTKLIB writes GPST, `2025/07/08 19:34:18.499`.
    pub fn gpst_calendar(&self) -> String {
        format_calendar(self.t_gps_ns)
    }
}
