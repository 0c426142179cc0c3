//! The shared car drive (`shared/data/gnss-drive`): its IMU and RTK files read with the
//! project's readers into the aiding's inputs, and a run over all of it. Shared by the test
//! `gnss_drive`, the example `gnss_drive` and the bench (`#[path]` modules).

#![allow(dead_code)]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use ins_aiding::GnssQuality;
use ins_aiding::drive::{DriveConfig, DriveRun, EpochVelocity, GnssEpoch, GnssFeed, ImuSample};
use ins_gnss::{GnssConfig, PosReader, Quality};
use ins_imu::{CsvDescription, Replay, ReplayConfig};

/// The columns, units, mounting and time offset of `imu.csv`, as the drive's README gives
/// them (a launch file's `[source.columns]` table).
pub const IMU_DESCRIPTION: &str = r#"
gps_week = "gps_week"
gps_tow = "gps_tow_s"
gyro = ["gyro_x_dps", "gyro_y_dps", "gyro_z_dps"]
accel = ["acc_x_g", "acc_y_g", "acc_z_g"]
kind = "rates"
units = { gyro = "deg/s", accel = "g" }
time_offset_s = -0.125
mounting = [[-0.093239, 0.995644, 0.000000], [-0.988660, -0.092586, 0.118231], [0.117716, 0.011024, 0.992986]]
"#;

/// The data directory, found from this crate as the other crates' tests find shared data.
pub fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/gnss-drive")
}

/// Every IMU sample of the drive.
pub fn load_imu() -> Vec<ImuSample> {
    let d: CsvDescription = toml::from_str(IMU_DESCRIPTION).expect("description");
    let path = data_dir().join("imu.csv");
    Replay::open_described(&path, &d, ReplayConfig::default())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .map(|r| {
            let r = r.expect("imu.csv reads");
            ImuSample {
                seq: r.seq,
                t_ns: r.t_ns,
                dt: r.dt,
                dtheta: r.dtheta,
                dv: r.dv,
            }
        })
        .collect()
}

/// The aiding's quality of a fix (`None`: not a measurement).
pub fn quality(q: Quality) -> Option<GnssQuality> {
    match q {
        Quality::Fixed => Some(GnssQuality::Fixed),
        Quality::Float => Some(GnssQuality::Float),
        Quality::Sbas | Quality::Dgps | Quality::Ppp => Some(GnssQuality::Dgps),
        Quality::Single => Some(GnssQuality::Single),
        Quality::Estimated | Quality::Other(_) => None,
    }
}

/// Every usable fix of the drive.
pub fn load_gnss() -> Vec<GnssEpoch> {
    let path = data_dir().join("gnss.pos");
    PosReader::open(&path, GnssConfig::default())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .filter_map(|f| {
            let f = f.expect("gnss.pos reads");
            let quality = quality(f.quality)?;
            Some(GnssEpoch {
                t_ns: f.t_gps_ns,
                lat: f.latitude_rad,
                lon: f.longitude_rad,
                h: f.height_m,
                sigma_enu: f.sigma_enu_m?,
                velocity: f.velocity.and_then(|v| {
                    Some(EpochVelocity {
                        v_enu: v.enu_mps,
                        sigma_enu: v.sigma_enu_mps?,
                    })
                }),
                quality,
            })
        })
        .collect()
}

/// The drive's data, read once.
pub struct Drive {
    pub imu: Vec<ImuSample>,
    pub gnss: Vec<GnssEpoch>,
}

impl Drive {
    pub fn load() -> Self {
        Drive {
            imu: load_imu(),
            gnss: load_gnss(),
        }
    }

    /// Seconds from the first fix to the end of the data.
    pub fn span_s(&self) -> f64 {
        let end = self
            .imu
            .last()
            .unwrap()
            .t_ns
            .max(self.gnss.last().unwrap().t_ns);
        (end - self.gnss[0].t_ns) as f64 * 1e-9
    }

    /// The whole drive through a run; the run and its wall time.
    pub fn run(&self, config: DriveConfig) -> (DriveRun, Duration) {
        let mut run = DriveRun::new(config).expect("config");
        let mut feed = GnssFeed::new(&self.gnss);
        let t0 = Instant::now();
        for s in &self.imu {
            let fixes = feed.up_to(s.t_ns);
            run.step(s, fixes).expect("step");
        }
        (run, t0.elapsed())
    }
}
