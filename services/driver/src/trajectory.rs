//! Scripted motion as segments, on `ins_navmath::reference::Trajectory`.
//!
//! A [`Script`] starts at a site with a speed and heading and runs [`Segment`]s in order:
//! hold (straight, constant speed), accelerate (straight, constant along-track
//! acceleration), turn (constant speed and heading rate: a circular arc), climb (straight,
//! constant speed, a smooth height change). Each segment may add angular vibration
//! ([`Vibration`]). Every quantity is a closed-form function of time, so
//! `ins_navmath::reference::exact_increments` gives the exact increments; position is C¹ and
//! attitude C⁰ across segment boundaries (acceleration and rates may step there), so the
//! simulator splits its quadrature at [`Script::boundaries`].
//!
//! Geometry: the horizontal path is laid out in the local tangent plane at the start site
//! (east, north metres) and mapped to latitude/longitude with the start site's radii of
//! curvature (as `RoadVehicle` in navmath does). The body heading is the scripted track
//! angle, pitch the flight-path angle atan(v_up / speed), roll zero, plus vibration.
//!
//! ```
//! use ins_driver::trajectory::{Script, Segment, Vibration};
//!
//! let script = Script::new(45f64.to_radians(), 10f64.to_radians(), 100.0, 0.0, 0.0)
//!     .then(Segment::Hold { duration: 10.0 })
//!     .then(Segment::Accelerate { duration: 10.0, accel: 2.0 })
//!     .then(Segment::Turn { duration: 30.0, rate: 3f64.to_radians() })
//!     .then_vibrating(
//!         Segment::Climb { duration: 20.0, height_change: 50.0 },
//!         Vibration { amplitude: [1e-4, 1e-4, 5e-5], freq_hz: 8.0 },
//!     );
//! assert!(script.validate().is_ok());
//! assert_eq!(script.duration(), 70.0);
//! ```

use std::f64::consts::{PI, TAU};

use ins_navmath::earth::Ellipsoid;
use ins_navmath::reference::{DualNum, Jet, Pose, Trajectory, jet_const};

/// One piece of scripted motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Segment {
    /// Straight and level at constant speed for `duration` \[s\].
    Hold {
        /// \[s\]
        duration: f64,
    },
    /// Straight and level with along-track acceleration `accel` [m/s²] (speed must stay ≥ 0).
    Accelerate {
        /// \[s\]
        duration: f64,
        /// [m/s²]
        accel: f64,
    },
    /// Level circular arc at constant speed, heading rate `rate` [rad/s] (positive turns
    /// right, clockwise seen from above).
    Turn {
        /// \[s\]
        duration: f64,
        /// [rad/s]
        rate: f64,
    },
    /// Straight climb (or descent) by `height_change` \[m\] at constant speed, with the smooth
    /// profile Δh (τ/T − sin(2πτ/T)/2π), so vertical speed is zero at both ends. Needs a
    /// positive speed (pitch is the flight-path angle).
    Climb {
        /// \[s\]
        duration: f64,
        /// \[m\]
        height_change: f64,
    },
}

impl Segment {
    /// Length \[s\].
    pub fn duration(&self) -> f64 {
        match *self {
            Segment::Hold { duration }
            | Segment::Accelerate { duration, .. }
            | Segment::Turn { duration, .. }
            | Segment::Climb { duration, .. } => duration,
        }
    }
}

/// Angular vibration over a segment: A_i · sin²(πτ/T) · sin(2π f τ) added to roll, pitch and
/// heading (the sin² envelope makes it start and end at rest, so attitude stays continuous).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vibration {
    /// Amplitudes for roll, pitch, heading \[rad\].
    pub amplitude: [f64; 3],
    /// Frequency \[Hz\].
    pub freq_hz: f64,
}

#[derive(Clone, Copy, Debug)]
struct Piece {
    segment: Segment,
    vibration: Option<Vibration>,
    start: f64,
    east: f64,
    north: f64,
    height: f64,
    speed: f64,
    heading: f64,
}

/// A scripted trajectory (see the module docs). Implements `Trajectory`.
#[derive(Clone, Debug)]
pub struct Script {
    ellipsoid: Ellipsoid,
    lat0: f64,
    lon0: f64,
    h0: f64,
    speed0: f64,
    heading0: f64,
    pieces: Vec<Piece>,
    /// State after the last segment (the motion continues straight and level from it).
    end: Piece,
}

impl Script {
    /// Start on WGS-84 at latitude `lat0`, longitude `lon0` \[rad\], height `h0` \[m\], with
    /// ground speed `speed0` [m/s] along heading `heading0` [rad, clockwise from north].
    pub fn new(lat0: f64, lon0: f64, h0: f64, speed0: f64, heading0: f64) -> Self {
        let end = Piece {
            segment: Segment::Hold { duration: 0.0 },
            vibration: None,
            start: 0.0,
            east: 0.0,
            north: 0.0,
            height: h0,
            speed: speed0,
            heading: heading0,
        };
        Self {
            ellipsoid: Ellipsoid::WGS84,
            lat0,
            lon0,
            h0,
            speed0,
            heading0,
            pieces: Vec::new(),
            end,
        }
    }

    /// Use another ellipsoid for the coordinates (before adding segments).
    pub fn with_ellipsoid(mut self, ellipsoid: Ellipsoid) -> Self {
        self.ellipsoid = ellipsoid;
        self
    }

    /// The ellipsoid of the coordinates.
    pub fn ellipsoid(&self) -> Ellipsoid {
        self.ellipsoid
    }

    /// Append a segment.
    pub fn then(self, segment: Segment) -> Self {
        self.push(segment, None)
    }

    /// Append a segment with angular vibration.
    pub fn then_vibrating(self, segment: Segment, vibration: Vibration) -> Self {
        self.push(segment, Some(vibration))
    }

    fn push(mut self, segment: Segment, vibration: Option<Vibration>) -> Self {
        let mut piece = self.end;
        piece.segment = segment;
        piece.vibration = vibration;
        let t = segment.duration();
        let st = state_at(&piece, jet_const(t));
        self.end = Piece {
            segment: Segment::Hold { duration: 0.0 },
            vibration: None,
            start: piece.start + t,
            east: st.east.re,
            north: st.north.re,
            height: st.height.re,
            speed: st.speed,
            heading: st.heading.re,
        };
        self.pieces.push(piece);
        self
    }

    /// Total scripted time \[s\] (after it, the motion continues straight and level).
    pub fn duration(&self) -> f64 {
        self.end.start
    }

    /// Segment start and end times, where rates and accelerations may step.
    pub fn boundaries(&self) -> Vec<f64> {
        let mut b: Vec<f64> = self.pieces.iter().map(|p| p.start).collect();
        b.push(self.end.start);
        b
    }

    /// Check the script is physically consistent: finite positive durations, latitude
    /// within ±89°, speed never negative, climbs only with positive speed, vibration
    /// finite.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.lat0.is_finite() && self.lat0.abs() < 89f64.to_radians()) {
            return Err(format!(
                "start latitude {} rad is not within ±89°",
                self.lat0
            ));
        }
        if !(self.lon0.is_finite() && self.h0.is_finite() && self.heading0.is_finite()) {
            return Err("start position or heading is not finite".into());
        }
        if !(self.speed0.is_finite() && self.speed0 >= 0.0) {
            return Err(format!(
                "start speed {} m/s is negative or not finite",
                self.speed0
            ));
        }
        for (i, p) in self.pieces.iter().enumerate() {
            let n = i + 1;
            let d = p.segment.duration();
            if !(d.is_finite() && d > 0.0) {
                return Err(format!("segment {n}: duration {d} s is not positive"));
            }
            match p.segment {
                Segment::Accelerate { accel, .. }
                    if !accel.is_finite() || p.speed + accel * d < 0.0 =>
                {
                    return Err(format!("segment {n}: speed would become negative"));
                }
                Segment::Turn { rate, .. } if !rate.is_finite() => {
                    return Err(format!("segment {n}: turn rate is not finite"));
                }
                Segment::Climb { height_change, .. }
                    if !height_change.is_finite() || p.speed <= 0.0 =>
                {
                    return Err(format!(
                        "segment {n}: a climb needs a positive speed and a finite height change"
                    ));
                }
                _ => {}
            }
            if let Some(v) = p.vibration
                && !(v.freq_hz.is_finite()
                    && v.freq_hz > 0.0
                    && v.amplitude.iter().all(|a| a.is_finite()))
            {
                return Err(format!("segment {n}: vibration is not finite"));
            }
        }
        Ok(())
    }

    fn piece_at(&self, t: f64) -> &Piece {
        if t >= self.end.start || self.pieces.is_empty() {
            return &self.end;
        }
        let i = self.pieces.partition_point(|p| p.start <= t);
        &self.pieces[i.saturating_sub(1)]
    }
}

struct LocalState {
    east: Jet,
    north: Jet,
    height: Jet,
    /// Vertical speed.
    up: Jet,
    heading: Jet,
    /// Ground speed at τ (value only; used for the next segment's start).
    speed: f64,
    /// Ground speed as a jet.
    speed_jet: Jet,
}

/// Closed-form local state `tau` seconds into `p`.
fn state_at(p: &Piece, tau: Jet) -> LocalState {
    let (s_h, c_h) = (p.heading.sin(), p.heading.cos());
    let straight = |dist: Jet, speed: Jet| LocalState {
        east: dist * s_h + p.east,
        north: dist * c_h + p.north,
        height: jet_const(p.height),
        up: jet_const(0.0),
        heading: jet_const(p.heading),
        speed: speed.re,
        speed_jet: speed,
    };
    match p.segment {
        Segment::Hold { .. } => straight(tau * p.speed, jet_const(p.speed)),
        Segment::Accelerate { accel, .. } => straight(
            tau * p.speed + tau * tau * (0.5 * accel),
            tau * accel + p.speed,
        ),
        Segment::Turn { rate, .. } if rate.abs() < 1e-15 => {
            straight(tau * p.speed, jet_const(p.speed))
        }
        Segment::Turn { rate, .. } => {
            let heading = tau * rate + p.heading;
            let radius = p.speed / rate;
            let (s, c) = heading.sin_cos();
            LocalState {
                east: -(c - c_h) * radius + p.east,
                north: (s - s_h) * radius + p.north,
                height: jet_const(p.height),
                up: jet_const(0.0),
                heading,
                speed: p.speed,
                speed_jet: jet_const(p.speed),
            }
        }
        Segment::Climb {
            duration,
            height_change,
        } => {
            let mut st = straight(tau * p.speed, jet_const(p.speed));
            let x = tau * (TAU / duration);
            st.height = (tau * (1.0 / duration) - x.sin() * (1.0 / TAU)) * height_change + p.height;
            st.up = (-x.cos() + 1.0) * (height_change / duration);
            st
        }
    }
}

impl Trajectory for Script {
    fn pose(&self, t: Jet) -> Pose {
        let p = self.piece_at(t.re);
        let tau = t - p.start;
        let st = state_at(p, tau);
        let (r_m, r_n) = self.ellipsoid.radii(self.lat0);
        let lat = st.north * (1.0 / (r_m + self.h0)) + self.lat0;
        let lon = st.east * (1.0 / ((r_n + self.h0) * self.lat0.cos())) + self.lon0;
        let pitch = if matches!(p.segment, Segment::Climb { .. }) {
            st.up.atan2(st.speed_jet)
        } else {
            jet_const(0.0)
        };
        let mut angles = [jet_const(0.0), pitch, st.heading];
        if let Some(v) = p.vibration {
            let duration = p.segment.duration();
            let envelope = (tau * (PI / duration)).sin().powi(2);
            let wave = (tau * (TAU * v.freq_hz)).sin();
            for (angle, a) in angles.iter_mut().zip(v.amplitude) {
                *angle += envelope * wave * a;
            }
        }
        let [roll, pitch, heading] = angles;
        Pose::from_geodetic(&self.ellipsoid, lat, lon, st.height, roll, pitch, heading)
    }
}

/// A rate table at a fixed site: the body starts at attitude `initial` and turns about the
/// fixed body axis `axis` at the constant rate `rate`, C_b^n(t) = C_b^n(0) · R(axis, rate·t).
/// For calibrating gyro scale factors, which Earth rate alone cannot (ALGORITHMS.md,
/// "Calibration").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateTable {
    /// Latitude \[rad\].
    pub lat: f64,
    /// Longitude \[rad\].
    pub lon: f64,
    /// Height \[m\].
    pub h: f64,
    /// Attitude at t = 0.
    pub initial: ins_navmath::rotation::Euler,
    /// Rotation axis in body coordinates (normalised on use; must not be zero).
    pub axis: [f64; 3],
    /// Table rate [rad/s], positive counter-clockwise about `axis`.
    pub rate: f64,
}

impl Trajectory for RateTable {
    fn pose(&self, t: Jet) -> Pose {
        use ins_navmath::reference::{c_ne_jet, euler_dcm_jet, geodetic_to_ecef_jet, mat_mul_jet};
        let ell = Ellipsoid::WGS84;
        let norm = (self.axis.iter().map(|a| a * a).sum::<f64>()).sqrt();
        let a = self.axis.map(|x| x / norm);
        let (s, c) = (t * self.rate).sin_cos();
        let k = -c + 1.0;
        // Rodrigues: R = cos·I + (1 − cos)·a aᵀ + sin·[a×].
        let skew = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]];
        let mut rot = [[jet_const(0.0); 3]; 3];
        for (i, row) in rot.iter_mut().enumerate() {
            for (j, r) in row.iter_mut().enumerate() {
                let diagonal = if i == j { c } else { jet_const(0.0) };
                *r = diagonal + k * (a[i] * a[j]) + s * skew[i][j];
            }
        }
        let e = self.initial;
        let c_bn0 = euler_dcm_jet(jet_const(e.roll), jet_const(e.pitch), jet_const(e.heading));
        let (lat, lon) = (jet_const(self.lat), jet_const(self.lon));
        let c_ne = c_ne_jet(lat, lon);
        Pose {
            r_e: geodetic_to_ecef_jet(&ell, lat, lon, jet_const(self.h)),
            c_be: mat_mul_jet(&c_ne, &mat_mul_jet(&c_bn0, &rot)),
        }
    }
}
