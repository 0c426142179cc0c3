//! Multi-process test of the `ins-calibration` binary behind the real `ins-driver` simulator:
//! driver → calibration → a subscriber in this test, over real shared memory.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use ins_messages::topics::CorrectedImuTopic;
use ins_messages::{HEADER_END_OF_STREAM, StageId, StageState};
use ins_runtime::{Flow, Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

const LONG: Duration = Duration::from_secs(60);

/// The `ins-driver` binary of the same build. Cargo builds another package's binaries only
/// when that package is tested too, as `cargo test --release --workspace` does.
fn driver_exe() -> PathBuf {
    let bin = Path::new(env!("CARGO_BIN_EXE_ins-calibration"))
        .parent()
        .unwrap()
        .join("ins-driver");
    assert!(
        bin.is_file(),
        "{} is not built: run the tests with `cargo test --release --workspace`",
        bin.display()
    );
    bin
}

/// WGS-84 normal gravity by Somigliana's closed formula with the second-order height
/// correction (NIMA TR8350.2 eq. 4-1 and 4-3), written out here independently of navmath.
fn normal_gravity_wgs84(lat: f64, h: f64) -> f64 {
    let a = 6_378_137.0;
    let f = 1.0 / 298.257_223_563;
    let gm = 3.986_004_418e14;
    let omega = 7.292_115e-5;
    let gamma_e = 9.780_325_335_9;
    let k = 0.001_931_852_652_41;
    let e2 = 0.006_694_379_990_14;
    let b = a * (1.0 - f);
    let s2 = lat.sin().powi(2);
    let g0 = gamma_e * (1.0 + k * s2) / (1.0 - e2 * s2).sqrt();
    let m = omega * omega * a * a * b / gm;
    g0 * (1.0 - 2.0 / a * (1.0 + f + m - 2.0 * f * s2) * h + 3.0 / (a * a) * h * h)
}

#[test]
fn simulated_rest_compensated_with_identity_measures_normal_gravity() {
    let domain = unique_domain("cal_gravity");
    let _guard = DomainGuard(domain.clone());
    let (lat_deg, height, roll_deg, pitch_deg) = (45.0f64, 100.0, 2.0f64, -1.0f64);
    let (rate_hz, duration_s) = (100.0, 5.0);
    let mut drv_cmd = Command::new(driver_exe());
    drv_cmd
        .args(["--sim", "stationary", "--grade", "perfect"])
        .args(["--lat", "45", "--lon", "10", "--height", "100"])
        .args([
            "--attitude",
            "2,-1,30",
            "--rate-hz",
            "100",
            "--duration-s",
            "5",
        ])
        .args(["--wait-ready", "calibration,sub"])
        .arg("--domain")
        .arg(domain.as_str());
    let mut drv = Proc::spawn("ins-driver", drv_cmd);
    let mut cal_cmd = Command::new(env!("CARGO_BIN_EXE_ins-calibration"));
    cal_cmd.arg("--domain").arg(domain.as_str());
    let mut cal = Proc::spawn("ins-calibration", cal_cmd);

    let stage = Stage::new(StageOptions::new(StageId::Tool, "sub", domain.clone())).unwrap();
    let input = stage.subscriber::<CorrectedImuTopic>().unwrap();
    input.connect(LONG).expect("calibration publisher");
    stage.set_state(StageState::Ready);
    let (mut n, mut next_seq) = (0u64, 0u64);
    let (mut sum_dv, mut sum_dt) = ([0.0f64; 3], 0.0f64);
    let mut eos = None;
    let deadline = Instant::now() + LONG;
    stage
        .run(&[&input], |_| {
            while let Some(s) = input.receive()? {
                if s.header.is_end_of_stream() {
                    eos = Some(s);
                    return Ok(Flow::Finish);
                }
                assert_eq!(s.header.imu_seq, next_seq, "in order, none missing");
                assert_eq!(s.header.stage, StageId::Calibration as u16);
                assert_eq!(s.calibration_id, 0, "identity");
                assert_eq!(s.status, 0);
                next_seq += 1;
                n += 1;
                for (acc, dv) in sum_dv.iter_mut().zip(s.dv) {
                    *acc += dv;
                }
                sum_dt += s.dt;
            }
            if Instant::now() > deadline {
                return Err("no end of stream".into());
            }
            Ok(Flow::Continue)
        })
        .unwrap();
    let (ds, _) = drv.wait_exit(LONG);
    let (cs, _) = cal.wait_exit(LONG);
    assert!(ds.success(), "driver {ds}");
    assert!(cs.success(), "calibration {cs}");
    let eos = eos.unwrap();
    assert_eq!(eos.header.flags, HEADER_END_OF_STREAM);
    assert_eq!(n, (rate_hz * duration_s) as u64);
    assert_eq!(eos.header.imu_seq, n);
    assert!((sum_dt - duration_s).abs() < 1e-9);

    // At rest the accelerometers measure the reaction to normal gravity: |f| = γ(φ, h).
    let f = sum_dv.map(|x| x / sum_dt);
    let magnitude = f.iter().map(|x| x * x).sum::<f64>().sqrt();
    let gamma = normal_gravity_wgs84(lat_deg.to_radians(), height);
    assert!(
        (magnitude - gamma).abs() < 1e-6,
        "|f| = {magnitude} m/s², normal gravity {gamma} m/s²"
    );
    // And its direction in the body (x right, y forward, z up) gives the attitude:
    // f^b = γ [−cos θ sin φ, sin θ, cos θ cos φ] (roll φ, pitch θ).
    let pitch = (f[1] / magnitude).asin().to_degrees();
    let roll = (-f[0]).atan2(f[2]).to_degrees();
    assert!((pitch - pitch_deg).abs() < 1e-9, "pitch {pitch}");
    assert!((roll - roll_deg).abs() < 1e-9, "roll {roll}");
}
