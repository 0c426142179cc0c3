//! The derived channels' messages and JSON schemas: `foxglove.LocationFix` and
//! `foxglove.PoseInFrame` with the fields Foxglove's published schemas define (so the Map and
//! 3D panels show them without plug-ins), and plain JSON for the plot panel.
//!
//! Angles in the JSON channels are in degrees (as in `solution.csv`), the pose's quaternion is
//! q_b^n of the body (right-forward-up) in the site's East-North-Up frame.

use ins_messages::{AlignmentState, HealthStatus, Mode, NavSolution, StageId};
use ins_navmath::earth::{Ellipsoid, c_ne};
use serde_json::{Value, json};

/// East, north, up [m].
pub type Enu = [f64; 3];

/// Sample time [ns] as Foxglove's `time` (`sec`, `nsec`); a negative time is clamped to 0.
pub fn foxglove_time(t_ns: i64) -> Value {
    let t = t_ns.max(0) as u64;
    json!({ "sec": t / 1_000_000_000, "nsec": t % 1_000_000_000 })
}

fn time_schema(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        }
    })
}

fn xyz_schema(title: &str, keys: &[&str], description: &str) -> Value {
    let props: serde_json::Map<String, Value> = keys
        .iter()
        .map(|k| (k.to_string(), json!({ "type": "number" })))
        .collect();
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": keys,
    })
}

/// The JSON schema of `foxglove.LocationFix` (its required fields, as Foxglove publishes it).
pub fn location_fix_schema() -> Value {
    json!({
        "title": "foxglove.LocationFix",
        "description": "A geodetic position fix (here: the INS solution)",
        "type": "object",
        "properties": {
            "timestamp": time_schema("Sample time of the fix"),
            "frame_id": { "type": "string", "description": "Frame of the sensor" },
            "latitude": { "type": "number", "description": "Latitude [deg]" },
            "longitude": { "type": "number", "description": "Longitude [deg]" },
            "altitude": { "type": "number", "description": "Height above the ellipsoid [m]" },
            "position_covariance": {
                "type": "array",
                "items": { "type": "number" },
                "minItems": 9,
                "maxItems": 9,
                "description": "Position covariance [m^2], East-North-Up, row-major"
            },
            "position_covariance_type": {
                "title": "foxglove.PositionCovarianceType",
                "description": "How the covariance is known",
                "oneOf": [
                    { "title": "UNKNOWN", "const": 0 },
                    { "title": "APPROXIMATED", "const": 1 },
                    { "title": "DIAGONAL_KNOWN", "const": 2 },
                    { "title": "KNOWN", "const": 3 }
                ]
            }
        },
        "required": [
            "timestamp", "frame_id", "latitude", "longitude", "altitude",
            "position_covariance", "position_covariance_type"
        ]
    })
}

/// The JSON schema of `foxglove.PoseInFrame`.
pub fn pose_in_frame_schema() -> Value {
    json!({
        "title": "foxglove.PoseInFrame",
        "description": "The body's pose in the site's East-North-Up frame",
        "type": "object",
        "properties": {
            "timestamp": time_schema("Sample time of the pose"),
            "frame_id": { "type": "string", "description": "Frame of the position and orientation" },
            "pose": {
                "title": "foxglove.Pose",
                "description": "Position and orientation",
                "type": "object",
                "properties": {
                    "position": xyz_schema("foxglove.Vector3", &["x", "y", "z"], "Position [m]"),
                    "orientation": xyz_schema(
                        "foxglove.Quaternion", &["x", "y", "z", "w"], "Orientation q_b^n"),
                },
                "required": ["position", "orientation"]
            }
        },
        "required": ["timestamp", "frame_id", "pose"]
    })
}

/// A `foxglove.LocationFix` at `t_ns` (no covariance: type UNKNOWN, zeros).
pub fn location_fix(t_ns: i64, lat_deg: f64, lon_deg: f64, h_m: f64) -> Value {
    json!({
        "timestamp": foxglove_time(t_ns),
        "frame_id": "ins",
        "latitude": lat_deg,
        "longitude": lon_deg,
        "altitude": h_m,
        "position_covariance": ([0.0_f64; 9]),
        "position_covariance_type": 0,
    })
}

/// A `foxglove.PoseInFrame` at `t_ns`: position East, North, Up [m] from the site, attitude
/// q_b^n (w, x, y, z).
pub fn pose_in_frame(t_ns: i64, enu: Enu, q_bn: [f64; 4]) -> Value {
    json!({
        "timestamp": foxglove_time(t_ns),
        "frame_id": crate::channels::SITE_FRAME,
        "pose": {
            "position": { "x": enu[0], "y": enu[1], "z": enu[2] },
            "orientation": { "x": q_bn[1], "y": q_bn[2], "z": q_bn[3], "w": q_bn[0] },
        }
    })
}

/// East, north, up [m] of (`lat`, `lon` [rad], `h` [m]) from the site (`lat0`, `lon0` [rad],
/// `h0` [m]), exact through ECEF on WGS-84.
pub fn enu_from_site(site: (f64, f64, f64), lat: f64, lon: f64, h: f64) -> Enu {
    let e = Ellipsoid::WGS84;
    let d = e.geodetic_to_ecef(lat, lon, h) - e.geodetic_to_ecef(site.0, site.1, site.2);
    let enu = c_ne(site.0, site.1).transpose() * d;
    [enu[0], enu[1], enu[2]]
}

fn mode_name(wire: u32) -> &'static str {
    Mode::from_wire(wire).map(Mode::name).unwrap_or("idle")
}

fn deg3(v: [f64; 3]) -> [f64; 3] {
    v.map(f64::to_degrees)
}

/// The solution JSON of a navigation row.
pub fn solution_of_navigation(n: &NavSolution) -> Value {
    json!({
        "t": n.header.sensor_time_ns as f64 * 1e-9,
        "imu_seq": n.header.imu_seq,
        "mode": Mode::Navigate.name(),
        "lat_deg": n.lat.to_degrees(),
        "lon_deg": n.lon.to_degrees(),
        "h_m": n.height,
        "vel_enu": n.vel_enu,
        "rpy_deg": deg3(n.euler),
        "flags": n.flags,
    })
}

/// The solution JSON of an alignment row: the site, zero velocity and the attitude estimate
/// (as in `solution.csv`).
pub fn solution_of_alignment(a: &AlignmentState, site_deg: (f64, f64, f64)) -> Value {
    json!({
        "t": a.header.sensor_time_ns as f64 * 1e-9,
        "imu_seq": a.header.imu_seq,
        "mode": mode_name(a.phase),
        "lat_deg": site_deg.0,
        "lon_deg": site_deg.1,
        "h_m": site_deg.2,
        "vel_enu": ([0.0_f64; 3]),
        "rpy_deg": deg3(a.euler),
        "flags": 0,
    })
}

/// The alignment JSON of a row during the alignment: the estimate and its 1σ.
pub fn alignment(a: &AlignmentState) -> Value {
    json!({
        "t": a.header.sensor_time_ns as f64 * 1e-9,
        "imu_seq": a.header.imu_seq,
        "phase": mode_name(a.phase),
        "rpy_deg": deg3(a.euler),
        "sigma_deg": deg3(a.sigma),
        "residual_accel": a.residual_accel,
        "heading_rate_deg_s": a.heading_rate.to_degrees(),
        "time_in_phase_s": a.time_in_phase,
        "flags": a.flags,
        "reason": a.reason,
    })
}

/// The health JSON of a status: the IMU stream, the latency and each stage seen.
pub fn health(h: &HealthStatus) -> Value {
    let stages: serde_json::Map<String, Value> = h
        .stages
        .iter()
        .enumerate()
        .filter(|(_, s)| s.seen != 0)
        .map(|(i, s)| {
            let name = StageId::from_wire(i as u16).map_or("unknown", StageId::name);
            (
                name.to_string(),
                json!({
                    "state": s.state,
                    "heartbeat_age_ms": s.heartbeat_age_ns as f64 * 1e-6,
                    "stale": s.stale != 0,
                    "dropped": s.dropped,
                    "errors": s.errors,
                    "proc_mean_us": s.proc_mean_ns as f64 * 1e-3,
                    "proc_max_us": s.proc_max_ns as f64 * 1e-3,
                }),
            )
        })
        .collect();
    json!({
        "t": h.header.sensor_time_ns as f64 * 1e-9,
        "imu_seq": h.header.imu_seq,
        "level": h.level,
        "problems": h.problems,
        "imu_rate_hz": h.imu_rate_hz,
        "imu_samples": h.imu_samples,
        "imu_gaps": h.imu_gaps,
        "imu_bad_status": h.imu_bad_status,
        "latency_p50_ms": h.latency_p50_ns as f64 * 1e-6,
        "latency_p99_ms": h.latency_p99_ns as f64 * 1e-6,
        "stages": stages,
    })
}

/// A schema for one of the plain JSON channels: an object with the given properties.
pub fn plain_schema(title: &str, description: &str, keys: &[&str]) -> Value {
    let props: serde_json::Map<String, Value> =
        keys.iter().map(|k| (k.to_string(), json!({}))).collect();
    json!({ "title": title, "description": description, "type": "object", "properties": props })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(v: &Value) -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    }

    #[test]
    fn messages_have_exactly_their_schemas_properties() {
        let fix = location_fix(1_500_000_000, 55.0, 37.0, 150.0);
        assert_eq!(keys(&fix), keys(&location_fix_schema()["properties"]));
        assert_eq!(fix["timestamp"]["sec"], 1);
        assert_eq!(fix["timestamp"]["nsec"], 500_000_000);
        let pose = pose_in_frame(5, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0]);
        let schema = pose_in_frame_schema();
        assert_eq!(keys(&pose), keys(&schema["properties"]));
        assert_eq!(
            keys(&pose["pose"]["orientation"]),
            keys(&schema["properties"]["pose"]["properties"]["orientation"]["properties"])
        );
        assert_eq!(pose["pose"]["orientation"]["w"], 1.0);
    }

    #[test]
    fn enu_from_site_measures_metres_on_the_ellipsoid() {
        let site = (45f64.to_radians(), 10f64.to_radians(), 100.0);
        let (r_m, _) = Ellipsoid::WGS84.radii(site.0);
        // 1e-5 rad north: R_M * 1e-5 m north (to the curvature's second order), none east.
        let enu = enu_from_site(site, site.0 + 1e-5, site.1, site.2);
        assert!((enu[1] - (r_m + 100.0) * 1e-5).abs() < 1e-3, "{enu:?}");
        assert!(enu[0].abs() < 1e-9, "{enu:?}");
        let up = enu_from_site(site, site.0, site.1, site.2 + 7.0);
        assert!((up[2] - 7.0).abs() < 1e-9 && up[0].abs() < 1e-9 && up[1].abs() < 1e-9);
    }
}
