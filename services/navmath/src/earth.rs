//! Earth model: reference ellipsoids, radii of curvature, earth rate, transport rate,
//! normal gravity and geodetic ↔ ECEF conversion.
//!
//! Conventions (ALGORITHMS.md, "Frames, axes, angles" and "Earth model"):
//! - navigation frame `n` is ENU (x East, y North, z Up), geodetic latitude φ, longitude λ,
//!   height h above the ellipsoid; all angles in radians, lengths in metres;
//! - earth frame `e` is ECEF (x towards φ = 0, λ = 0; z towards the North Pole), rotating at
//!   [`EARTH_RATE`] about its z axis;
//! - gravity here is *normal gravity* (gravitation plus centrifugal), pointing down the
//!   ellipsoid normal: g^n = [0, 0, −g].

use nalgebra::{Matrix3, Vector3};

/// Earth rotation rate U [rad/s] (ALGORITHMS.md, frames table).
pub const EARTH_RATE: f64 = 7.292115e-5;

/// WGS-84 geocentric gravitational constant GM [m³/s²].
pub const GM: f64 = 3.986004418e14;

/// WGS-84 normal gravity on the equator γ_e [m/s²] (Somigliana formula).
pub const GRAVITY_EQUATOR: f64 = 9.7803253359;

/// WGS-84 Somigliana constant k = b γ_p / (a γ_e) − 1.
pub const SOMIGLIANA_K: f64 = 0.00193185265241;

/// A reference ellipsoid of revolution given by its semi-major axis and flattening.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ellipsoid {
    /// Semi-major (equatorial) axis a [m].
    pub a: f64,
    /// Flattening f = (a − b)/a.
    pub f: f64,
}

impl Default for Ellipsoid {
    /// WGS-84, the project default.
    fn default() -> Self {
        Self::WGS84
    }
}

/// Which normal-gravity formula to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum GravityModel {
    /// WGS-84 Somigliana formula with the second-order height correction (the default).
    #[default]
    Somigliana,
    /// The notes' simple model g0(φ) · a² / (a + h)² (kept only as an option).
    InverseSquare,
}

impl Ellipsoid {
    /// WGS-84: a = 6378137 m, f = 1/298.257223563.
    pub const WGS84: Ellipsoid = Ellipsoid {
        a: 6_378_137.0,
        f: 1.0 / 298.257_223_563,
    };

    /// Krasovsky 1940 (used in the lecture notes): a = 6378245 m, f = 1/298.3.
    pub const KRASOVSKY: Ellipsoid = Ellipsoid {
        a: 6_378_245.0,
        f: 1.0 / 298.3,
    };

    /// First eccentricity squared e² = f(2 − f).
    pub fn e2(&self) -> f64 {
        self.f * (2.0 - self.f)
    }

    /// Semi-minor (polar) axis b = a(1 − f) [m].
    pub fn b(&self) -> f64 {
        self.a * (1.0 - self.f)
    }

    /// Radii of curvature `(R_M, R_N)` at geodetic latitude `lat` [rad]:
    /// meridian R_M = a(1 − e²)/(1 − e² sin²φ)^{3/2}, prime vertical R_N = a/(1 − e² sin²φ)^{1/2}.
    /// Use R_M for north motion and R_N for east motion.
    pub fn radii(&self, lat: f64) -> (f64, f64) {
        let e2 = self.e2();
        let s = lat.sin();
        let w2 = 1.0 - e2 * s * s;
        let w = w2.sqrt();
        let r_n = self.a / w;
        let r_m = self.a * (1.0 - e2) / (w2 * w);
        (r_m, r_n)
    }

    /// Normal gravity magnitude g [m/s²] at latitude `lat` [rad] and height `h` [m], by the
    /// WGS-84 Somigliana formula with the height correction of ALGORITHMS.md:
    /// g = g0 [1 − 2h/a (1 + f + m − 2f sin²φ) + 3h²/a²], m = U² a² b / GM.
    ///
    /// The Somigliana constants γ_e and k are the WGS-84 ones; for another ellipsoid only
    /// a, f and e² change (a sub-10⁻⁵ relative difference for Krasovsky).
    pub fn normal_gravity(&self, lat: f64, h: f64) -> f64 {
        let s2 = lat.sin().powi(2);
        let g0 = self.surface_gravity_sin2(s2);
        let m = EARTH_RATE * EARTH_RATE * self.a * self.a * self.b() / GM;
        let ha = h / self.a;
        g0 * (1.0 - 2.0 * ha * (1.0 + self.f + m - 2.0 * self.f * s2) + 3.0 * ha * ha)
    }

    /// Normal gravity by the chosen [`GravityModel`].
    pub fn gravity(&self, model: GravityModel, lat: f64, h: f64) -> f64 {
        match model {
            GravityModel::Somigliana => self.normal_gravity(lat, h),
            GravityModel::InverseSquare => self.normal_gravity_inverse_square(lat, h),
        }
    }

    /// The notes' simple model g0(φ) a²/(a + h)², g0 from Somigliana on the ellipsoid.
    pub fn normal_gravity_inverse_square(&self, lat: f64, h: f64) -> f64 {
        let g0 = self.surface_gravity_sin2(lat.sin().powi(2));
        let r = self.a / (self.a + h);
        g0 * r * r
    }

    /// Somigliana surface gravity from sin²φ (shared by both models).
    pub(crate) fn surface_gravity_sin2(&self, s2: f64) -> f64 {
        GRAVITY_EQUATOR * (1.0 + SOMIGLIANA_K * s2) / (1.0 - self.e2() * s2).sqrt()
    }

    /// ECEF position [m] of the geodetic point (`lat`, `lon` [rad], `h` [m]).
    pub fn geodetic_to_ecef(&self, lat: f64, lon: f64, h: f64) -> Vector3<f64> {
        let (_, r_n) = self.radii(lat);
        let (sl, cl) = lat.sin_cos();
        let (so, co) = lon.sin_cos();
        Vector3::new(
            (r_n + h) * cl * co,
            (r_n + h) * cl * so,
            (r_n * (1.0 - self.e2()) + h) * sl,
        )
    }

    /// Geodetic `(lat, lon, h)` of an ECEF position [m].
    ///
    /// Fixed-point iteration on φ = atan2(z + e² R_N sin φ, p) with h from the form
    /// h = p cos φ + z sin φ − a √(1 − e² sin²φ), which stays regular at the poles
    /// (p = 0) and on the equator; converges to < 1e-15 rad within a few iterations for
    /// heights up to thousands of kilometres. At the poles longitude is returned as 0
    /// when x = y = 0 exactly.
    pub fn ecef_to_geodetic(&self, r: &Vector3<f64>) -> (f64, f64, f64) {
        let e2 = self.e2();
        let p = r.x.hypot(r.y);
        let lon = r.y.atan2(r.x);
        let mut lat = r.z.atan2(p * (1.0 - e2));
        for _ in 0..20 {
            let s = lat.sin();
            let r_n = self.a / (1.0 - e2 * s * s).sqrt();
            let next = (r.z + e2 * r_n * s).atan2(p);
            let done = (next - lat).abs() < 1e-15;
            lat = next;
            if done {
                break;
            }
        }
        let (s, c) = lat.sin_cos();
        let h = p * c + r.z * s - self.a * (1.0 - e2 * s * s).sqrt();
        (lat, lon, h)
    }

    /// Transport rate ω_en^n [rad/s] (ENU) for ENU velocity `v_enu` [m/s] at (`lat`, `h`):
    /// [−v_N/(R_M + h), v_E/(R_N + h), v_E tan φ/(R_N + h)] (ALGORITHMS.md, "Earth model").
    /// Singular at the poles (tan φ); use the wander-azimuth mechanization there.
    pub fn transport_rate(&self, lat: f64, h: f64, v_enu: &Vector3<f64>) -> Vector3<f64> {
        let (r_m, r_n) = self.radii(lat);
        Vector3::new(
            -v_enu.y / (r_m + h),
            v_enu.x / (r_n + h),
            v_enu.x * lat.tan() / (r_n + h),
        )
    }
}

/// Earth rate in ENU, ω_ie^n = [0, U cos φ, U sin φ] [rad/s].
pub fn earth_rate_n(lat: f64) -> Vector3<f64> {
    Vector3::new(0.0, EARTH_RATE * lat.cos(), EARTH_RATE * lat.sin())
}

/// Earth rate in ECEF, ω_ie^e = [0, 0, U] [rad/s].
pub fn earth_rate_e() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, EARTH_RATE)
}

/// Transport rate ω_en^n (free-function form of [`Ellipsoid::transport_rate`]).
pub fn transport_rate(
    ellipsoid: &Ellipsoid,
    lat: f64,
    h: f64,
    v_enu: &Vector3<f64>,
) -> Vector3<f64> {
    ellipsoid.transport_rate(lat, h, v_enu)
}

/// Direction-cosine matrix C_n^e (columns: East, North, Up expressed in ECEF) at (`lat`, `lon`).
pub fn c_ne(lat: f64, lon: f64) -> Matrix3<f64> {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    Matrix3::new(-so, -sl * co, cl * co, co, -sl * so, cl * so, 0.0, cl, sl)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constants_derived() {
        let e = Ellipsoid::WGS84;
        // Published WGS-84 values (NIMA TR8350.2): b = 6356752.3142 m, e² = 6.69437999014e-3.
        assert!((e.b() - 6_356_752.314_2).abs() < 1e-3);
        assert!((e.e2() - 6.694_379_990_14e-3).abs() < 1e-14);
    }

    #[test]
    fn gravity_published_values() {
        let e = Ellipsoid::WGS84;
        // TR8350.2: γ_e = 9.7803253359, γ_p = 9.8321849378 m/s².
        assert!((e.normal_gravity(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-9);
        let gp = e.normal_gravity(std::f64::consts::FRAC_PI_2, 0.0);
        assert!((gp - 9.832_184_937_8).abs() < 1e-8, "{gp}");
        // Free-air gradient ≈ −3.086e-6 s⁻² at mid latitude.
        let grad = (e.normal_gravity(0.8, 100.0) - e.normal_gravity(0.8, 0.0)) / 100.0;
        assert!((grad + 3.086e-6).abs() < 0.01e-6, "{grad}");
        // The simple model differs only by the (f + m − 2f sin²φ) part of the first-order
        // height term, so by less than g·2h/a·(3f + m).
        let h = 1000.0;
        let d = e.normal_gravity_inverse_square(0.8, h) - e.normal_gravity(0.8, h);
        let m = EARTH_RATE.powi(2) * e.a * e.a * e.b() / GM;
        assert!(d.abs() < 9.81 * 2.0 * h / e.a * (3.0 * e.f + m), "{d}");
    }

    #[test]
    fn radii_at_equator_and_pole() {
        let e = Ellipsoid::WGS84;
        let (rm, rn) = e.radii(0.0);
        assert!((rn - e.a).abs() < 1e-6);
        assert!((rm - e.a * (1.0 - e.e2())).abs() < 1e-6);
        let (rm, rn) = e.radii(std::f64::consts::FRAC_PI_2);
        // At the pole both equal a²/b.
        let c = e.a * e.a / e.b();
        assert!((rm - c).abs() < 1e-6 && (rn - c).abs() < 1e-6);
    }

    #[test]
    fn geodetic_round_trip_including_poles() {
        for ell in [Ellipsoid::WGS84, Ellipsoid::KRASOVSKY] {
            for &lat_deg in &[-90.0, -89.999_999, -55.0, 0.0, 1e-9, 37.5, 89.9, 90.0] {
                for &h in &[-400.0, 0.0, 10_000.0, 1.0e6] {
                    let lat = f64::to_radians(lat_deg);
                    let lon = 2.1;
                    let r = ell.geodetic_to_ecef(lat, lon, h);
                    let (la, lo, hh) = ell.ecef_to_geodetic(&r);
                    assert!((la - lat).abs() < 1e-13, "{lat_deg} {h} {la}");
                    assert!((hh - h).abs() < 1e-7, "{lat_deg} {h} {hh}");
                    if lat_deg.abs() < 90.0 {
                        assert!((lo - lon).abs() < 1e-12);
                    }
                }
            }
        }
    }

    #[test]
    fn c_ne_columns_are_enu() {
        let (lat, lon) = (0.7, -1.2);
        let c = c_ne(lat, lon);
        let e = Ellipsoid::WGS84;
        let r0 = e.geodetic_to_ecef(lat, lon, 0.0);
        let up = (e.geodetic_to_ecef(lat, lon, 1.0) - r0).normalize();
        let north = (e.geodetic_to_ecef(lat + 1e-7, lon, 0.0) - r0).normalize();
        assert!((c.column(2) - up).norm() < 1e-9);
        assert!((c.column(1) - north).norm() < 1e-6);
        assert!((c.determinant() - 1.0).abs() < 1e-12);
    }
}
