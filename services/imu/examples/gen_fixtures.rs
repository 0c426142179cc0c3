//! Writes the replay test fixtures in `tests/fixtures/` from physics: a stationary IMU at a
//! known site and attitude sees f^b = C_n^b [0, 0, g] and ω^b = C_n^b ω_ie^n, so its exact
//! increments over dt are f^b dt and ω^b dt. Bad-input fixtures are copies with one line
//! corrupted. Run once: `cargo run -p ins-imu --example gen_fixtures`.

use std::fmt::Write as _;

use ins_navmath::earth::{Ellipsoid, earth_rate_n};
use ins_navmath::rotation::Euler;
use nalgebra::Vector3;

/// Site and attitude of the static fixtures (stated in each file's comments).
const LAT_DEG: f64 = 45.0;
const LON_DEG: f64 = 10.0;
const H_M: f64 = 100.0;
const ROLL_DEG: f64 = 2.0;
const PITCH_DEG: f64 = -1.0;
const HEADING_DEG: f64 = 30.0;
const DT: f64 = 0.01;
const N: usize = 300;

fn main() -> std::io::Result<()> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");
    std::fs::create_dir_all(dir)?;
    let lat = LAT_DEG.to_radians();
    let g = Ellipsoid::WGS84.normal_gravity(lat, H_M);
    let c_nb = Euler::from_degrees(ROLL_DEG, PITCH_DEG, HEADING_DEG)
        .to_dcm()
        .transpose();
    let w_b = c_nb * earth_rate_n(lat);
    let f_b = c_nb * Vector3::new(0.0, 0.0, g);
    let site = format!(
        "static IMU at lat {LAT_DEG} deg, lon {LON_DEG} deg, h {H_M} m; roll {ROLL_DEG} pitch {PITCH_DEG} heading {HEADING_DEG} deg; {} Hz; normal gravity {g:.10} m/s^2",
        1.0 / DT
    );

    // Project CSV.
    let mut csv = format!(
        "# {site}\n# body x right, y forward, z up; extra column ignored\nt,dthx,dthy,dthz,dvx,dvy,dvz,note\n"
    );
    let t0 = 1000.0;
    for k in 1..=N {
        let t = t0 + k as f64 * DT;
        let (a, v) = (w_b * DT, f_b * DT);
        writeln!(
            csv,
            "{t:.3},{:e},{:e},{:e},{:e},{:e},{:e},static",
            a.x, a.y, a.z, v.x, v.y, v.z
        )
        .unwrap();
    }
    std::fs::write(format!("{dir}/static.csv"), &csv)?;

    // KF-GINS: front-right-down, x_frd = y_rfu, y_frd = x_rfu, z_frd = -z_rfu.
    let mut kf = String::new();
    let t0 = 456_000.0;
    for k in 1..=N {
        let t = t0 + k as f64 * DT;
        let (a, v) = (w_b * DT, f_b * DT);
        writeln!(
            kf,
            "{t:.3} {:e} {:e} {:e} {:e} {:e} {:e}",
            a.y, a.x, -a.z, v.y, v.x, -v.z
        )
        .unwrap();
    }
    std::fs::write(format!("{dir}/static_kfgins.txt"), &kf)?;

    // PSINS: counts of 0.001 arcsec and 0.1 µg·s (g = 9.8 as the unit), quantized with the
    // residual carried so the mean is exact.
    let gf = 0.001;
    let af = 0.1;
    let g_unit = 9.8;
    let q_theta = gf * std::f64::consts::PI / (180.0 * 3600.0);
    let q_v = af * 1e-6 * g_unit;
    let mut imu = format!(
        "% PSINS-format SIMU test fixture: {site}\n% [pitch0 roll0 yaw0 VE0 VN0 VU0] / [lat0 lon0 h0 t0 ts_ms g] / [gf_xyz af_xyz]\n"
    );
    writeln!(imu, "{PITCH_DEG} {ROLL_DEG} {} 0 0 0", -HEADING_DEG).unwrap();
    writeln!(imu, "{LAT_DEG} {LON_DEG} {H_M} 0 {} {g_unit}", DT * 1e3).unwrap();
    writeln!(imu, "{gf} {gf} {gf} {af} {af} {af}").unwrap();
    let mut residual = [0.0; 6];
    for _ in 0..N {
        let exact = [
            w_b.x * DT,
            w_b.y * DT,
            w_b.z * DT,
            f_b.x * DT,
            f_b.y * DT,
            f_b.z * DT,
        ];
        let mut counts = [0i64; 6];
        for i in 0..6 {
            let q = if i < 3 { q_theta } else { q_v };
            let acc = residual[i] + exact[i];
            counts[i] = (acc / q).round() as i64;
            residual[i] = acc - counts[i] as f64 * q;
        }
        let c = counts;
        writeln!(imu, "{} {} {} {} {} {}", c[0], c[1], c[2], c[3], c[4], c[5]).unwrap();
    }
    std::fs::write(format!("{dir}/static.imu"), &imu)?;

    // Bad inputs: the first 30 lines of a good file with one data line replaced.
    let bad = |text: &str, name: &str, line: usize, replacement: &dyn Fn(&str) -> String| {
        let mut out = String::new();
        for (i, l) in text.lines().take(30).enumerate() {
            if i + 1 == line {
                out.push_str(&replacement(l));
            } else {
                out.push_str(l);
            }
            out.push('\n');
        }
        std::fs::write(format!("{dir}/{name}"), out)
    };
    let field = |l: &str, sep: char, k: usize, value: &str| {
        let mut f: Vec<String> = l.split(sep).map(str::to_string).collect();
        f[k] = value.to_string();
        f.join(&sep.to_string())
    };
    // static.csv: 3 lines of comments and header, so data line j is file line j + 3.
    bad(&csv, "bad_malformed.csv", 20, &|l| {
        field(l, ',', 3, "0.0x1")
    })?;
    bad(&csv, "bad_nan.csv", 20, &|l| field(l, ',', 5, "NaN"))?;
    bad(&csv, "bad_inf.csv", 20, &|l| field(l, ',', 6, "inf"))?;
    bad(&csv, "bad_time.csv", 20, &|l| field(l, ',', 0, "1000.150"))?;
    bad(&csv, "bad_range.csv", 20, &|l| field(l, ',', 1, "1.0"))?;
    bad(&csv, "bad_header.csv", 3, &|_| {
        "time,gx,gy,gz,ax,ay,az".to_string()
    })?;
    // A gap: data lines 17 and 18 (file lines 20, 21) removed.
    let gap: String = csv
        .lines()
        .take(30)
        .enumerate()
        .filter(|(i, _)| *i + 1 != 20 && *i + 1 != 21)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    std::fs::write(format!("{dir}/bad_gap.csv"), gap)?;
    // static.imu: 2 comment lines + 3 header lines, so data line j is file line j + 5.
    bad(&imu, "bad_malformed.imu", 20, &|l| field(l, ' ', 2, "12a"))?;
    bad(&imu, "bad_fields.imu", 20, &|l| format!("{l} 7"))?;
    bad(&imu, "bad_range.imu", 20, &|l| {
        field(l, ' ', 4, "999999999")
    })?;
    bad(&kf, "bad_time_kfgins.txt", 20, &|l| {
        field(l, ' ', 0, "456000.190")
    })?;
    bad(&kf, "bad_nan_kfgins.txt", 20, &|l| field(l, ' ', 4, "nan"))?;
    Ok(())
}
