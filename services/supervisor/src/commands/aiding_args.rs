//! The aided-navigation options of `ins run` (and `ins soak`): the GNSS source, the outages, the
//! antenna's lever arm, and for a described CSV the IMU's time offset and mounting. Each stands
//! for launch-file keys (README "Aided navigation"), so the launch file's checks apply.

use std::path::{Path, PathBuf};

use clap::Args;

/// The options.
#[derive(Debug, Clone, Default, Args)]
pub struct AidingArgs {
    /// GNSS fixes for the aiding stage: an RTKLIB `.pos` solution file or NMEA 0183 sentences,
    /// or `sim` (fixes of the simulator's truth; `aiding.gnss_sim` sets the receiver) (sets
    /// `aiding.gnss`; the `[aiding]` table is created if the launch file has none).
    #[arg(long, value_name = "FILE", help_heading = "Aided navigation")]
    pub gnss: Option<PathBuf>,
    /// Format of --gnss: rtklib-pos or nmea [default: from the content].
    #[arg(long, value_name = "FORMAT", help_heading = "Aided navigation")]
    pub gnss_format: Option<String>,
    /// Withhold the fixes of these outages: START:LEN[,START:LEN…], seconds from the first fix
    /// (for outage tests).
    #[arg(long, value_name = "START:LEN,…", help_heading = "Aided navigation")]
    pub gnss_outages: Option<String>,
    /// The GNSS antenna from the IMU in the vehicle frame, right, forward, up [m].
    #[arg(
        long,
        value_name = "R,F,U",
        allow_hyphen_values = true,
        help_heading = "Aided navigation"
    )]
    pub lever_arm: Option<String>,
    /// Added to the IMU file's times [s] (a described CSV: `source.columns.time_offset_s`),
    /// e.g. a logging delay.
    #[arg(
        long,
        value_name = "SECONDS",
        allow_hyphen_values = true,
        help_heading = "Aided navigation"
    )]
    pub imu_time_offset: Option<f64>,
}

fn quoted(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

fn absolute(p: &Path) -> String {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    quoted(&abs.display().to_string())
}

/// Numbers separated by commas.
fn numbers(text: &str, what: &str) -> Result<Vec<f64>, String> {
    text.split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{what}: {s:?} is not a number"))
        })
        .collect()
}

impl AidingArgs {
    /// The launch-file overrides these options stand for.
    pub fn overrides(&self) -> Result<Vec<String>, String> {
        let mut set = Vec::new();
        if let Some(g) = &self.gnss {
            if g.as_os_str() == "sim" {
                set.push("aiding.gnss=\"sim\"".into());
            } else if !g.is_file() {
                return Err(format!("--gnss {}: no such file", g.display()));
            } else {
                set.push(format!("aiding.gnss={}", absolute(g)));
            }
        }
        if let Some(f) = &self.gnss_format {
            set.push(format!("aiding.gnss_format={}", quoted(f)));
        }
        if let Some(o) = &self.gnss_outages {
            let mut list = Vec::new();
            for part in o.split(',').map(str::trim).filter(|p| !p.is_empty()) {
                let (a, b) = part.split_once(':').ok_or_else(|| {
                    format!(
                        "--gnss-outages: `{part}` is not START:LEN (seconds from the first fix)"
                    )
                })?;
                let v = numbers(&format!("{a},{b}"), "--gnss-outages")?;
                list.push(format!("[{},{}]", v[0], v[1]));
            }
            set.push(format!("aiding.gnss_outages=[{}]", list.join(",")));
        }
        if let Some(l) = &self.lever_arm {
            let v = numbers(l, "--lever-arm")?;
            if v.len() != 3 {
                return Err(format!(
                    "--lever-arm: expected R,F,U (three numbers), got {l:?}"
                ));
            }
            set.push(format!("aiding.lever_arm_m=[{},{},{}]", v[0], v[1], v[2]));
        }
        if let Some(t) = self.imu_time_offset {
            set.push(format!("source.columns.time_offset_s={t}"));
        }
        Ok(set)
    }

    /// The options as `ins run` takes them, for a child run.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if let Some(g) = &self.gnss {
            let abs = if g.is_absolute() || g.as_os_str() == "sim" {
                g.clone()
            } else {
                std::env::current_dir().unwrap_or_default().join(g)
            };
            a.extend(["--gnss".into(), abs.display().to_string()]);
        }
        for (flag, v) in [
            ("--gnss-format", &self.gnss_format),
            ("--gnss-outages", &self.gnss_outages),
            ("--lever-arm", &self.lever_arm),
        ] {
            if let Some(v) = v {
                a.extend([flag.to_string(), v.clone()]);
            }
        }
        if let Some(t) = self.imu_time_offset {
            a.extend(["--imu-time-offset".into(), t.to_string()]);
        }
        a
    }
}

/// The mounting of `--mount` for a replayed described CSV: nine numbers (the row-major matrix
/// from the sensor frame to the vehicle's right-forward-up), axis letters (`FLU`, `FRD`, …) or
/// ROLL,PITCH,YAW [deg] turning the default `FLU`, as `source.columns.mounting`.
pub fn mounting_override(text: &str) -> Result<String, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let m = match parts.len() {
        9 => {
            let v = numbers(text, "--mount")?;
            [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
        }
        3 => {
            let v = numbers(text, "--mount")?;
            ins_imu::xsens::Mount::from_rpy_deg([v[0], v[1], v[2]])
                .map_err(|e| format!("--mount: {e}"))?
                .matrix()
        }
        1 => ins_imu::xsens::Mount::from_axes(text)
            .map_err(|e| format!("--mount: {e}"))?
            .matrix(),
        _ => {
            return Err(format!(
                "--mount {text:?}: give axis letters (FLU), ROLL,PITCH,YAW [deg] or nine numbers \
                 (the row-major matrix)"
            ));
        }
    };
    let rows: Vec<String> = m
        .iter()
        .map(|r| format!("[{},{},{}]", r[0], r[1], r[2]))
        .collect();
    Ok(format!("source.columns.mounting=[{}]", rows.join(",")))
}
