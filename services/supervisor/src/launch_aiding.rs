//! The launch file's aided navigation: `[aiding]` (the GNSS source and the filter of the
//! `ins-aiding` stage), `mode_plan.heading`, and the described CSV of `[source] columns`.
//! Checked like the rest of the launch file: every error names the key.

use std::path::Path;

use ins_aiding::{FilterConfig, ImuNoise};
use ins_runtime::config::ConfigError;

use crate::launch::{
    AidingPlan, HeadingPlan, ModePlan, RawAiding, RawLaunch, RawModePlan, RawSource,
};

/// The largest feedback lag D [samples].
pub const MAX_AIDING_LAG: u64 = 4096;

/// `[aiding]` checked, its filter configuration built (the grade's preset, the lever arm, the
/// lag, then `filter` over them).
pub fn validate(
    a: &RawAiding,
    source: &RawSource,
    mode_plan: &RawModePlan,
    origin: &str,
    base: &Path,
) -> Result<AidingPlan, ConfigError> {
    let gnss_sim = simulated_receiver(a, source, origin)?;
    let path = if gnss_sim.is_some() || a.gnss.is_absolute() {
        a.gnss.clone()
    } else {
        base.join(&a.gnss)
    };
    if gnss_sim.is_none() && !path.is_file() {
        return Err(ConfigError::invalid(
            origin,
            "aiding.gnss",
            format!("{} does not exist or is not a file", path.display()),
        ));
    }
    if let Some(f) = &a.gnss_format
        && !["rtklib-pos", "nmea"].contains(&f.as_str())
    {
        return Err(ConfigError::invalid(
            origin,
            "aiding.gnss_format",
            format!("unknown format {f:?}: use \"rtklib-pos\" or \"nmea\""),
        ));
    }
    for (i, o) in a.gnss_outages.iter().enumerate() {
        if !(o[0].is_finite() && o[0] >= 0.0 && o[1].is_finite() && o[1] > 0.0) {
            return Err(ConfigError::invalid(
                origin,
                &format!("aiding.gnss_outages[{i}]"),
                format!("{o:?}: give [start_s ≥ 0, len_s > 0], seconds from the first fix"),
            ));
        }
    }
    if !a.gnss_time_offset_s.is_finite() {
        return Err(ConfigError::invalid(
            origin,
            "aiding.gnss_time_offset_s",
            "not a finite number of seconds",
        ));
    }
    if let Some(i) = a
        .lever_arm_m
        .iter()
        .position(|x| !(x.is_finite() && x.abs() < 100.0))
    {
        return Err(ConfigError::invalid(
            origin,
            &format!("aiding.lever_arm_m[{i}]"),
            format!("{} m: give a finite value within ±100 m", a.lever_arm_m[i]),
        ));
    }
    if !(1..=MAX_AIDING_LAG).contains(&a.lag) {
        return Err(ConfigError::invalid(
            origin,
            "aiding.lag",
            format!("{} is outside 1..={MAX_AIDING_LAG} samples", a.lag),
        ));
    }
    let grade = match (&a.grade, source.kind.as_str()) {
        (Some(g), _) => g.clone(),
        (None, "sim") if source.grade != "perfect" => source.grade.clone(),
        _ => "tactical".to_string(),
    };
    // The tuned car configuration (ins_aiding::drive::preset) with the grade's noise figures;
    // "consumer-car" keeps the noise measured in the shared drive's car.
    let mut drive = ins_aiding::drive::DriveConfig::consumer_car();
    drive.filter.noise = match grade.as_str() {
        "navigation" => ImuNoise::navigation(),
        "tactical" => ImuNoise::tactical(),
        "consumer" => ImuNoise::consumer_mems(),
        "consumer-car" => drive.filter.noise,
        other => {
            return Err(ConfigError::invalid(
                origin,
                "aiding.grade",
                format!(
                    "unknown grade {other:?}: use navigation, tactical, consumer or \
                     consumer-car"
                ),
            ));
        }
    };
    if gnss_sim.is_some() {
        // A simulated receiver is on the IMU's clock and its velocity has no latency (the
        // drive's receiver has both, the preset's 0.125 s and the clock tracking).
        drive.gnss_velocity_delay_s = 0.0;
        drive.clock.enabled = false;
    }
    let preset = FilterConfig {
        lever_arm_b: a.lever_arm_m,
        feedback_lag: a.lag,
        ..drive.filter
    };
    drive.filter = overlay(preset, a.filter.as_ref(), origin)?;
    drive.alignment.heading = ins_aiding::drive::align::HeadingSource::FromMotion {
        min_speed: mode_plan.min_speed_mps,
    };
    let drive = stage_config(drive, a.stage.as_ref(), origin)?;
    let config = drive.filter;
    Ok(AidingPlan {
        gnss: path,
        gnss_sim,
        gnss_format: a.gnss_format.clone(),
        outages: a.gnss_outages.clone(),
        time_offset_s: a.gnss_time_offset_s,
        lever_arm_m: config.lever_arm_b,
        grade,
        lag: config.feedback_lag,
        config_json: serde_json::to_string(&drive)
            .map_err(|e| ConfigError::invalid(origin, "aiding", format!("cannot encode: {e}")))?,
    })
}

/// The JSON of the simulated receiver of `gnss = "sim"` (its antenna at `lever_arm_m`),
/// checked; `None` for a file.
fn simulated_receiver(
    a: &RawAiding,
    source: &RawSource,
    origin: &str,
) -> Result<Option<String>, ConfigError> {
    if a.gnss.as_os_str() != "sim" {
        if a.gnss_sim.is_some() {
            return Err(ConfigError::invalid(
                origin,
                "aiding.gnss_sim",
                "only with gnss = \"sim\"",
            ));
        }
        return Ok(None);
    }
    if source.kind != "sim" {
        return Err(ConfigError::invalid(
            origin,
            "aiding.gnss",
            "\"sim\" needs the simulator as the source (source.kind = \"sim\")",
        ));
    }
    let mut table = a.gnss_sim.clone().unwrap_or_default();
    if table.contains_key("lever_arm_m") {
        return Err(ConfigError::invalid(
            origin,
            "aiding.gnss_sim.lever_arm_m",
            "the antenna is aiding.lever_arm_m (the filter's and the receiver's)",
        ));
    }
    let arm = toml::Value::Array(
        a.lever_arm_m
            .iter()
            .map(|x| toml::Value::Float(*x))
            .collect(),
    );
    table.insert("lever_arm_m".into(), arm);
    let value = serde_json::to_value(&table)
        .map_err(|e| ConfigError::invalid(origin, "aiding.gnss_sim", e.to_string()))?;
    let config: ins_driver::process::gnss_sim::GnssSimConfig =
        deserialize_at(value, origin, "aiding.gnss_sim")?;
    config
        .validate(source.rate_hz)
        .map_err(|e| ConfigError::invalid(origin, "aiding.gnss_sim", e))?;
    serde_json::to_string(&config)
        .map(Some)
        .map_err(|e| ConfigError::invalid(origin, "aiding.gnss_sim", e.to_string()))
}

/// `filter` over `preset`: each key replaces the preset's (tables merge key by key).
fn overlay(
    preset: FilterConfig,
    filter: Option<&toml::Table>,
    origin: &str,
) -> Result<FilterConfig, ConfigError> {
    let Some(table) = filter else {
        preset
            .validate()
            .map_err(|e| ConfigError::invalid(origin, "aiding", e.to_string()))?;
        return Ok(preset);
    };
    let mut base = serde_json::to_value(preset)
        .map_err(|e| ConfigError::invalid(origin, "aiding.filter", e.to_string()))?;
    let over = serde_json::to_value(table)
        .map_err(|e| ConfigError::invalid(origin, "aiding.filter", e.to_string()))?;
    merge(&mut base, over);
    let config: FilterConfig = deserialize_at(base, origin, "aiding.filter")?;
    config
        .validate()
        .map_err(|e| ConfigError::invalid(origin, "aiding.filter", e.to_string()))?;
    Ok(config)
}

/// `[aiding] stage` (ZUPT, NHC, GNSS velocity timing, clock: the drive configuration's
/// fields but the filter) over `drive`.
fn stage_config(
    drive: ins_aiding::drive::DriveConfig,
    table: Option<&toml::Table>,
    origin: &str,
) -> Result<ins_aiding::drive::DriveConfig, ConfigError> {
    let Some(t) = table else {
        return Ok(drive);
    };
    let err =
        |e: &dyn std::fmt::Display| ConfigError::invalid(origin, "aiding.stage", e.to_string());
    let mut base = serde_json::to_value(&drive).map_err(|e| err(&e))?;
    let over = serde_json::to_value(t).map_err(|e| err(&e))?;
    merge(&mut base, over);
    let drive: ins_aiding::drive::DriveConfig = deserialize_at(base, origin, "aiding.stage")?;
    drive.validate().map_err(|e| err(&e))?;
    Ok(drive)
}

fn merge(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// `mode_plan.heading` (and `heading_deg`, `min_speed_mps`).
pub fn heading_plan(mp: &RawModePlan, origin: &str) -> Result<HeadingPlan, ConfigError> {
    match mp.heading.as_str() {
        "gyrocompass" => Ok(HeadingPlan::Gyrocompass),
        "gnss" => {
            if !(mp.min_speed_mps.is_finite() && mp.min_speed_mps > 0.0 && mp.min_speed_mps < 100.0)
            {
                return Err(ConfigError::invalid(
                    origin,
                    "mode_plan.min_speed_mps",
                    format!("{} is outside (0, 100) m/s", mp.min_speed_mps),
                ));
            }
            Ok(HeadingPlan::Gnss {
                min_speed_mps: mp.min_speed_mps,
            })
        }
        "given" => {
            let heading_deg = mp.heading_deg.ok_or_else(|| {
                ConfigError::invalid(
                    origin,
                    "mode_plan.heading_deg",
                    "heading = \"given\" needs the heading [deg]",
                )
            })?;
            if !(heading_deg.is_finite() && (-360.0..=360.0).contains(&heading_deg)) {
                return Err(ConfigError::invalid(
                    origin,
                    "mode_plan.heading_deg",
                    format!("{heading_deg} is outside -360..=360"),
                ));
            }
            Ok(HeadingPlan::Given { heading_deg })
        }
        other => Err(ConfigError::invalid(
            origin,
            "mode_plan.heading",
            format!("unknown heading source {other:?}: use \"gyrocompass\", \"gnss\" or \"given\""),
        )),
    }
}

/// The Earth rate [°/h].
const EARTH_RATE_DEG_PER_H: f64 = 15.041_07;

/// The heading source against the rest: `gnss` needs `[aiding]`; gyrocompassing with gyros
/// that cannot sense the Earth rate is refused, with the reason.
pub fn check_heading(
    mp: &ModePlan,
    aiding: Option<&AidingPlan>,
    raw: &RawLaunch,
    origin: &str,
) -> Result<(), ConfigError> {
    if matches!(mp.heading, HeadingPlan::Gnss { .. }) && aiding.is_none() {
        return Err(ConfigError::invalid(
            origin,
            "mode_plan.heading",
            "\"gnss\" needs a GNSS source: an [aiding] table with `gnss` (or --gnss FILE)",
        ));
    }
    if mp.heading != HeadingPlan::Gyrocompass {
        return Ok(());
    }
    let grade = match (aiding, raw.source.kind.as_str()) {
        (Some(a), _) => a.grade.as_str(),
        (None, "sim") => raw.source.grade.as_str(),
        _ => return Ok(()),
    };
    let noise = match grade {
        "consumer" => ImuNoise::consumer_mems(),
        "tactical" => ImuNoise::tactical(),
        "navigation" => ImuNoise::navigation(),
        "consumer-car" => ins_aiding::drive::DriveConfig::consumer_car().filter.noise,
        _ => return Ok(()),
    };
    // The alignment cannot tell a constant gyro bias from the Earth rate: the heading error
    // is δω_E/(U cos φ) (ALGORITHMS.md, "Limits"). Beyond half the Earth rate it exceeds 30°.
    let lat = raw.site.lat_deg.to_radians();
    let horizontal = EARTH_RATE_DEG_PER_H * lat.cos();
    let bias = noise.gyro_bias_initial.to_degrees() * 3600.0;
    if bias < horizontal / 2.0 {
        return Ok(());
    }
    Err(ConfigError::invalid(
        origin,
        "mode_plan.heading",
        format!(
            "gyrocompassing needs gyros that sense the Earth rate ({horizontal:.1} °/h \
             horizontal at {:.1}° latitude); these (grade {grade}) have a bias of {bias:.0} °/h, \
             which would turn the heading by more than 30°: use heading = \"gnss\" (with \
             [aiding]) or \"given\"",
            raw.site.lat_deg
        ),
    ))
}

/// The JSON of `source.columns` for the driver (`--imu-columns`), checked against the reader's
/// description; required with `format = "described"`.
pub fn columns_json(
    s: &RawSource,
    format: Option<&str>,
    origin: &str,
) -> Result<Option<String>, ConfigError> {
    let described = format == Some("described");
    match (&s.columns, described) {
        (None, false) => Ok(None),
        (None, true) => Err(ConfigError::invalid(
            origin,
            "source.columns",
            "format = \"described\" needs the column description",
        )),
        (Some(_), false) => Err(ConfigError::invalid(
            origin,
            "source.columns",
            "only for format = \"described\"",
        )),
        (Some(table), true) => {
            let value = toml::Value::Table(table.clone());
            let _: ins_imu::CsvDescription = deserialize_at(value, origin, "source.columns")?;
            serde_json::to_string(table)
                .map(Some)
                .map_err(|e| ConfigError::invalid(origin, "source.columns", e.to_string()))
        }
    }
}

/// `value` as a `T`; an error names the key under `prefix` (`prefix.a.b`).
fn deserialize_at<'de, T: serde::Deserialize<'de>>(
    value: impl serde::Deserializer<'de, Error = impl std::fmt::Display>,
    origin: &str,
    prefix: &str,
) -> Result<T, ConfigError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        ConfigError::invalid(
            origin,
            &format!("{prefix}.{path}"),
            e.into_inner().to_string(),
        )
    })
}
