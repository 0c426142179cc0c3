//! Plan files, recordings and the identifiability check, end to end on written CSV files.

use std::path::{Path, PathBuf};

use ins_calibration::{Calibration, DEG_PER_H, MICRO_G, PlanError, TriadErrors, calibrate_plan};
use ins_imu::ImuRecord;
use ins_imu::record::ImuCsvWriter;
use ins_navmath::earth::{Ellipsoid, earth_rate_n};
use nalgebra::{Matrix3, Vector3};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ins-calibration-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// C_b^n from the body axes pointing up and north (E = N × U).
fn c_bn(up: Vector3<f64>, north: Vector3<f64>) -> Matrix3<f64> {
    Matrix3::from_columns(&[north.cross(&up), north, up]).transpose()
}

fn axis(s: &str) -> Vector3<f64> {
    let v = match &s[1..] {
        "x" => Vector3::x(),
        "y" => Vector3::y(),
        _ => Vector3::z(),
    };
    if s.starts_with('-') { -v } else { v }
}

/// Writes one static recording with the given sensor errors (no noise).
fn record(path: &Path, c: &Matrix3<f64>, lat: f64, accel: &TriadErrors, gyro: &TriadErrors) {
    let g = Ellipsoid::WGS84.normal_gravity(lat, 0.0);
    let w = c.transpose() * earth_rate_n(lat);
    let f = c.transpose() * Vector3::new(0.0, 0.0, g);
    let dt = 0.1;
    let mut out = ImuCsvWriter::create(path).unwrap();
    for k in 1..=100u64 {
        let r = ImuRecord {
            seq: k - 1,
            t_ns: (k as f64 * dt * 1e9) as i64,
            dt,
            dtheta: gyro.corrupt(&(w * dt), dt).into(),
            dv: accel.corrupt(&(f * dt), dt).into(),
            status: 0,
        };
        out.write(&r).unwrap();
    }
    out.finish().unwrap();
}

fn errors() -> (TriadErrors, TriadErrors) {
    let accel = TriadErrors {
        bias: Vector3::new(50.0, -40.0, 30.0) * MICRO_G,
        scale: Vector3::new(100e-6, -80e-6, 60e-6),
        misalignment: Matrix3::new(0.0, 20e-6, -30e-6, 10e-6, 0.0, 40e-6, -25e-6, 15e-6, 0.0),
    };
    let gyro = TriadErrors {
        bias: Vector3::new(0.01, -0.008, 0.012) * DEG_PER_H,
        ..TriadErrors::zero()
    };
    (accel, gyro)
}

fn write_plan(dir: &Path, positions: &[(&str, &str)], lat_deg: f64) -> PathBuf {
    let (accel, gyro) = errors();
    let mut plan = format!("latitude_deg = {lat_deg}\n");
    for (i, (up, north)) in positions.iter().enumerate() {
        let file = format!("p{i}.csv");
        record(
            &dir.join(&file),
            &c_bn(axis(up), axis(north)),
            lat_deg.to_radians(),
            &accel,
            &gyro,
        );
        plan +=
            &format!("[[position]]\nrecording = \"{file}\"\nup = \"{up}\"\nnorth = \"{north}\"\n");
    }
    let p = dir.join("plan.toml");
    std::fs::write(&p, plan).unwrap();
    p
}

const TWELVE: [(&str, &str); 12] = [
    ("+z", "+y"),
    ("+z", "-y"),
    ("-z", "+y"),
    ("-z", "-y"),
    ("+x", "+y"),
    ("+x", "-y"),
    ("-x", "+z"),
    ("-x", "-z"),
    ("+y", "+z"),
    ("+y", "-z"),
    ("-y", "+x"),
    ("-y", "-x"),
];

#[test]
fn twelve_positions_recover_the_injected_terms_exactly_without_noise() {
    let dir = temp_dir("twelve");
    let plan = write_plan(&dir, &TWELVE, 45.0);
    let est = calibrate_plan(&plan, |_| {}).unwrap();
    let (accel, gyro) = errors();
    let c = &est.calibration;
    assert!(
        (c.accel().bias - accel.bias).norm() < 1e-3 * MICRO_G,
        "{}",
        est
    );
    assert!((c.accel().scale - accel.scale).norm() < 1e-9);
    assert!((c.accel().misalignment - accel.misalignment).norm() < 1e-9);
    assert!(
        (c.gyro().bias - gyro.bias).norm() < 1e-4 * DEG_PER_H,
        "{}",
        est
    );
    for r in &est.residuals {
        assert!(r.accel_ug.iter().all(|x| x.abs() < 1e-3), "{est}");
    }
    // The file written round-trips.
    let out = dir.join("calibration.toml");
    c.save(&out).unwrap();
    let back = Calibration::load(&out).unwrap();
    assert!((back.accel().bias - accel.bias).norm() < 1e-3 * MICRO_G);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_plan_without_opposite_positions_names_the_inseparable_terms() {
    let dir = temp_dir("poor");
    // Only z up: z scale and z bias cannot be told apart, x/y inputs never excited; the gyro
    // Earth rate does not cancel on z.
    let plan = write_plan(&dir, &[("+z", "+y"), ("+z", "-y")], 45.0);
    let e = calibrate_plan(&plan, |_| {}).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, PlanError::Unidentifiable { .. }), "{msg}");
    assert!(
        msg.contains("input on x") && msg.contains("input on y"),
        "{msg}"
    );
    assert!(msg.contains("input on z / bias"), "{msg}");
    assert!(msg.contains("gyroscope z bias"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn plan_errors_name_the_key() {
    let dir = temp_dir("bad");
    let p = dir.join("plan.toml");
    std::fs::write(
        &p,
        "latitude_deg = 45\n[[position]]\nrecording = \"a.csv\"\nup = \"+w\"\nnorth = \"+y\"\n",
    )
    .unwrap();
    let msg = calibrate_plan(&p, |_| {}).unwrap_err().to_string();
    assert!(
        msg.contains("position[0].up") && msg.contains("+w"),
        "{msg}"
    );
    std::fs::write(&p, "latitude_deg = 45\nlatitude = 3\n").unwrap();
    let msg = calibrate_plan(&p, |_| {}).unwrap_err().to_string();
    assert!(
        msg.contains("plan.toml") && msg.contains("latitude"),
        "{msg}"
    );
    std::fs::write(&p, "latitude_deg = 45\n[[position]]\nrecording = \"missing.csv\"\nup = \"+z\"\nnorth = \"+y\"\n").unwrap();
    let msg = calibrate_plan(&p, |_| {}).unwrap_err().to_string();
    assert!(msg.contains("missing.csv"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}
