//! ECEF to geodetic (WGS-84) and to the local ENU frame, for RTKLIB's `x-ecef` form.

/// WGS-84 semi-major axis \[m\].
const A: f64 = 6_378_137.0;
/// WGS-84 flattening.
const F: f64 = 1.0 / 298.257_223_563;

/// Geodetic latitude \[rad\], longitude \[rad\] and ellipsoidal height \[m\] of an ECEF
/// point, by the fixed-point iteration on `z + N e² sin φ` (as RTKLIB's `ecef2pos`),
/// at most 20 steps.
pub(crate) fn ecef_to_geodetic(r: [f64; 3]) -> (f64, f64, f64) {
    let e2 = F * (2.0 - F);
    let r2 = r[0] * r[0] + r[1] * r[1];
    let mut z = r[2];
    let mut n = A;
    for _ in 0..20 {
        let zk = z;
        let sinp = z / (r2 + z * z).sqrt();
        n = A / (1.0 - e2 * sinp * sinp).sqrt();
        z = r[2] + n * e2 * sinp;
        if (z - zk).abs() < 1e-4 {
            break;
        }
    }
    let (lat, lon) = if r2 > 1e-12 {
        ((z / r2.sqrt()).atan(), r[1].atan2(r[0]))
    } else {
        (std::f64::consts::FRAC_PI_2.copysign(r[2]), 0.0)
    };
    (lat, lon, (r2 + z * z).sqrt() - n)
}

/// Rows E, N, U of the rotation from ECEF to the local level frame at (lat, lon).
pub(crate) fn enu_rows(lat: f64, lon: f64) -> [[f64; 3]; 3] {
    let (sp, cp) = lat.sin_cos();
    let (sl, cl) = lon.sin_cos();
    [
        [-sl, cl, 0.0],
        [-sp * cl, -sp * sl, cp],
        [cp * cl, cp * sl, sp],
    ]
}

/// `rows · v`.
pub(crate) fn rotate(rows: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    rows.map(|row| row[0] * v[0] + row[1] * v[1] + row[2] * v[2])
}

/// σ east, north, up of an ECEF covariance given as RTKLIB writes it: σx σy σz and the
/// signed square roots of the covariances xy, yz, zx (`c = s·|s|`).
pub(crate) fn enu_sigma(rows: &[[f64; 3]; 3], sd: [f64; 3], cross: [f64; 3]) -> [f64; 3] {
    let c = |s: f64| s * s.abs();
    let (xy, yz, zx) = (c(cross[0]), c(cross[1]), c(cross[2]));
    let p = [
        [sd[0] * sd[0], xy, zx],
        [xy, sd[1] * sd[1], yz],
        [zx, yz, sd[2] * sd[2]],
    ];
    rows.map(|e| {
        let pe = rotate(&p, e);
        (e[0] * pe[0] + e[1] * pe[1] + e[2] * pe[2]).max(0.0).sqrt()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geodetic_round_trip() {
        // Forward formula, written out independently.
        let (lat, lon, h) = (
            40.0966268f64.to_radians(),
            (-105.1474483f64).to_radians(),
            1601.474,
        );
        let e2 = F * (2.0 - F);
        let n = A / (1.0 - e2 * lat.sin().powi(2)).sqrt();
        let r = [
            (n + h) * lat.cos() * lon.cos(),
            (n + h) * lat.cos() * lon.sin(),
            (n * (1.0 - e2) + h) * lat.sin(),
        ];
        let (la, lo, hh) = ecef_to_geodetic(r);
        assert!((la - lat).abs() < 1e-11 && (lo - lon).abs() < 1e-12 && (hh - h).abs() < 1e-4);
        // A diagonal ECEF covariance of equal σ stays the same σ in every direction.
        let s = enu_sigma(&enu_rows(lat, lon), [0.1; 3], [0.0; 3]);
        assert!(s.iter().all(|x| (x - 0.1).abs() < 1e-12), "{s:?}");
    }
}
