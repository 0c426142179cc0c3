//! The mounting of the sensor: the fixed rotation from its axes to the body frame (x right,
//! y forward, z up, `ALGORITHMS.md`).

use std::fmt;

/// Rotation from the sensor frame to the body frame: `v_b = M · v_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mount {
    m: [[f64; 3]; 3],
}

/// Why a mounting cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("mount {given:?}: {problem}")]
pub struct MountError {
    /// What was given.
    pub given: String,
    /// What is wrong with it.
    pub problem: String,
}

/// The body-frame unit vector of a direction letter.
fn axis(letter: char) -> Option<[f64; 3]> {
    Some(match letter {
        'R' => [1.0, 0.0, 0.0],
        'L' => [-1.0, 0.0, 0.0],
        'F' => [0.0, 1.0, 0.0],
        'B' => [0.0, -1.0, 0.0],
        'U' => [0.0, 0.0, 1.0],
        'D' => [0.0, 0.0, -1.0],
        _ => return None,
    })
}

fn mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn det(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

impl Default for Mount {
    /// The MTi's own axes as the body's: x forward, y left, z up, so Δθ_b = (−y, x, z).
    fn default() -> Self {
        Mount::from_axes("FLU").expect("a valid mapping")
    }
}

impl Mount {
    /// From the directions the sensor's x, y and z axes point to, one letter each of `F`
    /// (forward), `B` (back), `L` (left), `R` (right), `U` (up), `D` (down): `"FLU"` (the
    /// default), `"FRD"`, `"RFU"` (the body frame itself), … The mapping must be a rotation
    /// (each body axis once, right-handed).
    pub fn from_axes(text: &str) -> Result<Mount, MountError> {
        let err = |problem: &str| MountError {
            given: text.to_string(),
            problem: problem.to_string(),
        };
        let letters: Vec<char> = text.trim().to_ascii_uppercase().chars().collect();
        if letters.len() != 3 {
            return Err(err(
                "expected three letters of F, B, L, R, U, D (the directions of the sensor's \
                 x, y, z), e.g. \"FLU\"",
            ));
        }
        let mut m = [[0.0; 3]; 3];
        for (j, &c) in letters.iter().enumerate() {
            let e = axis(c).ok_or_else(|| err(&format!("{c:?} is not one of F, B, L, R, U, D")))?;
            for i in 0..3 {
                m[i][j] = e[i];
            }
        }
        match det(&m) {
            d if d > 0.5 => Ok(Mount { m }),
            d if d < -0.5 => Err(err(
                "a left-handed mapping (a mirror image) is not a mounting; check the letters",
            )),
            _ => Err(err("two axes point along the same body axis")),
        }
    }

    /// The default mounting (x forward, y left, z up) turned by `roll, pitch, yaw` [deg]: the
    /// sensor's attitude relative to the body in the project's convention
    /// (`C = Rz(−yaw)·Rx(pitch)·Ry(roll)`, `ALGORITHMS.md`), so all zero is [`Mount::default`].
    pub fn from_rpy_deg(rpy: [f64; 3]) -> Result<Mount, MountError> {
        if !rpy.iter().all(|x| x.is_finite()) {
            return Err(MountError {
                given: format!("{rpy:?}"),
                problem: "the angles must be finite numbers of degrees".into(),
            });
        }
        let [r, p, y] = rpy.map(f64::to_radians);
        let (cr, sr, cp, sp, cy, sy) = (r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin());
        // Active rotations about the body axes (right, forward, up).
        let rz = [[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]]; // Rz(−yaw)
        let rx = [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]]; // Rx(pitch)
        let ry = [[cr, 0.0, sr], [0.0, 1.0, 0.0], [-sr, 0.0, cr]]; // Ry(roll)
        let c = mul(&rz, &mul(&rx, &ry));
        Ok(Mount {
            m: mul(&c, &Mount::default().m),
        })
    }

    /// Sensor frame to body frame.
    pub fn to_body(&self, v: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
    }

    /// Body frame to sensor frame (the inverse rotation).
    pub fn to_sensor(&self, v: [f64; 3]) -> [f64; 3] {
        let m = &self.m;
        [0, 1, 2].map(|j| m[0][j] * v[0] + m[1][j] * v[1] + m[2][j] * v[2])
    }

    /// The matrix, rows of the body axes.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        self.m
    }
}

impl fmt::Display for Mount {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_maps_flu_to_rfu() {
        let m = Mount::default();
        assert_eq!(m.to_body([1.0, 2.0, 3.0]), [-2.0, 1.0, 3.0]);
        assert_eq!(m.to_sensor([-2.0, 1.0, 3.0]), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn axis_strings() {
        let frd = Mount::from_axes("FRD").unwrap();
        // x forward, y right, z down.
        assert_eq!(frd.to_body([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0]);
        assert_eq!(
            Mount::from_axes("rfu").unwrap().to_body([1.0, 2.0, 3.0]),
            [1.0, 2.0, 3.0]
        );
        for bad in ["FL", "FLX", "FFU", "FRU", "LFUD"] {
            let e = Mount::from_axes(bad).unwrap_err();
            assert_eq!(e.given, bad);
        }
        assert!(
            Mount::from_axes("FRU")
                .unwrap_err()
                .problem
                .contains("left-handed")
        );
        assert!(
            Mount::from_axes("FFU")
                .unwrap_err()
                .problem
                .contains("same body axis")
        );
    }

    #[test]
    fn angles_turn_the_default() {
        let z = Mount::from_rpy_deg([0.0, 0.0, 0.0]).unwrap();
        let d = Mount::default();
        for (a, b) in z.matrix().iter().flatten().zip(d.matrix().iter().flatten()) {
            assert!((a - b).abs() < 1e-15);
        }
        // Yawed 90° right: the sensor's x (its forward) points to the body's right.
        let y90 = Mount::from_rpy_deg([0.0, 0.0, 90.0]).unwrap();
        let v = y90.to_body([1.0, 0.0, 0.0]);
        assert!((v[0] - 1.0).abs() < 1e-15 && v[1].abs() < 1e-15 && v[2].abs() < 1e-15);
        // Rolled 180° about forward: FLU becomes FRD.
        let r180 = Mount::from_rpy_deg([180.0, 0.0, 0.0]).unwrap();
        let frd = Mount::from_axes("FRD").unwrap();
        for (a, b) in r180
            .matrix()
            .iter()
            .flatten()
            .zip(frd.matrix().iter().flatten())
        {
            assert!((a - b).abs() < 1e-15, "{r180} vs {frd}");
        }
        assert!(Mount::from_rpy_deg([f64::NAN, 0.0, 0.0]).is_err());
    }
}
