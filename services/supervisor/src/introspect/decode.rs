//! The samples of every service as JSON: a hand-written mapping of the `#[repr(C)]` types of
//! `ins-messages`, field by field under their own names, with enums and flags spelled out.

use ins_messages::{
    AidingCorrection, AlignmentState, AttitudeSample, Checkpoint, CorrectedImu, GnssFix, Header,
    HealthStatus, Heartbeat, HeightAiding, Mode, ModeCommand, NavSolution, RawImu, StageHealth,
    StageId, StageState, TruthSample,
};
use serde_json::{Value, json};

/// A sample that can be shown as JSON.
pub trait ToJson {
    /// The sample, field by field.
    fn to_json(&self) -> Value;
}

fn mode_name(wire: u32) -> Value {
    match Mode::from_wire(wire) {
        Some(m) => json!(m.name()),
        None => json!(wire),
    }
}

/// The name of a [`StageState`] wire value.
pub fn state_name(wire: u32) -> &'static str {
    match StageState::from_wire(wire) {
        Some(StageState::Starting) => "starting",
        Some(StageState::Ready) => "ready",
        Some(StageState::Running) => "running",
        Some(StageState::Finished) => "finished",
        Some(StageState::Stopping) => "stopping",
        Some(StageState::Failed) => "failed",
        None => "unknown",
    }
}

fn stage_name(wire: u16) -> Value {
    match StageId::from_wire(wire) {
        Some(s) => json!(s.name()),
        None => json!(wire),
    }
}

impl ToJson for Header {
    fn to_json(&self) -> Value {
        json!({
            "imu_seq": self.imu_seq,
            "sensor_time_ns": self.sensor_time_ns,
            "stream_seq": self.stream_seq,
            "origin_mono_ns": self.origin_mono_ns,
            "publish_mono_ns": self.publish_mono_ns,
            "stage": stage_name(self.stage),
            "flags": self.flags,
        })
    }
}

impl ToJson for RawImu {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "dtheta": self.dtheta, "dv": self.dv, "dt": self.dt, "status": self.status,
        })
    }
}

impl ToJson for CorrectedImu {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "dtheta": self.dtheta, "dv": self.dv, "dt": self.dt, "status": self.status,
            "calibration_id": format!("{:016x}", self.calibration_id),
        })
    }
}

impl ToJson for AlignmentState {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "phase": mode_name(self.phase),
            "flags": self.flags,
            "q_bn": self.q_bn,
            "euler": self.euler,
            "sigma": self.sigma,
            "residual_accel": self.residual_accel,
            "heading_rate": self.heading_rate,
            "time_in_phase": self.time_in_phase,
            "reason": self.reason,
            "position": self.position,
            "vel_enu": self.vel_enu,
            "sensor_bias": self.sensor_bias,
            "sigma_position": self.sigma_position,
            "sigma_velocity": self.sigma_velocity,
            "sigma_sensor": self.sigma_sensor,
        })
    }
}

impl ToJson for AttitudeSample {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "q_bn": self.q_bn, "dv_n": self.dv_n, "dt": self.dt, "mode": mode_name(self.mode),
        })
    }
}

impl ToJson for NavSolution {
    fn to_json(&self) -> Value {
        // The opaque state words are left out: they mean something only to the navigation
        // stage (see `state_version`).
        json!({
            "header": self.header.to_json(),
            "lat": self.lat, "lon": self.lon, "height": self.height,
            "vel_enu": self.vel_enu, "q_bn": self.q_bn, "euler": self.euler,
            "frame_rate": self.frame_rate, "mode": mode_name(self.mode), "flags": self.flags,
            "state_len": self.state_len, "state_version": self.state_version,
            "sigma_enu": self.sigma_enu, "sigma_heading": self.sigma_heading,
            "aiding": aiding_status(self.aiding), "coasting_s": self.coasting_s,
        })
    }
}

/// The `AIDING_*` bits of a solution by name.
fn aiding_status(bits: u32) -> Value {
    let names: Vec<&str> = [
        (ins_messages::AIDING_ON, "on"),
        (ins_messages::AIDING_AIDED, "aided"),
        (ins_messages::AIDING_COASTING, "coasting"),
        (ins_messages::AIDING_STATIONARY, "stationary"),
    ]
    .iter()
    .filter(|(b, _)| bits & b != 0)
    .map(|(_, n)| *n)
    .collect();
    json!(names)
}

fn gnss_quality_name(q: u32) -> &'static str {
    match q {
        ins_messages::GNSS_QUALITY_FIXED => "fixed",
        ins_messages::GNSS_QUALITY_FLOAT => "float",
        ins_messages::GNSS_QUALITY_SBAS => "sbas",
        ins_messages::GNSS_QUALITY_DGPS => "dgps",
        ins_messages::GNSS_QUALITY_SINGLE => "single",
        ins_messages::GNSS_QUALITY_PPP => "ppp",
        _ => "other",
    }
}

impl ToJson for GnssFix {
    fn to_json(&self) -> Value {
        if self.flags & ins_messages::GNSS_MARK != 0 {
            return json!({"header": self.header.to_json(), "mark": true});
        }
        json!({
            "header": self.header.to_json(),
            "lat": self.lat, "lon": self.lon, "height": self.height,
            "sigma_enu": self.sigma_enu, "vel_enu": self.vel_enu,
            "sigma_vel_enu": self.sigma_vel_enu, "quality": gnss_quality_name(self.quality),
            "flags": self.flags, "satellites": self.satellites, "source_line": self.source_line,
        })
    }
}

impl ToJson for AidingCorrection {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "computed_at": self.computed_at, "valid_through": self.valid_through,
            "flags": self.flags, "status": aiding_status(self.status),
            "dr_enu": self.dr_enu, "dv_enu": self.dv_enu, "phi": self.phi,
            "gyro_bias": self.gyro_bias, "accel_bias": self.accel_bias,
            "gyro_scale": self.gyro_scale, "accel_scale": self.accel_scale,
            "sigma_enu": self.sigma_enu, "sigma_heading": self.sigma_heading,
            "coasting_s": self.coasting_s,
        })
    }
}

impl ToJson for TruthSample {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "lat": self.lat, "lon": self.lon, "height": self.height,
            "vel_enu": self.vel_enu, "q_bn": self.q_bn, "euler": self.euler,
        })
    }
}

impl ToJson for ModeCommand {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "command_id": self.command_id, "mode": mode_name(self.mode), "flags": self.flags,
            "q_bn": self.q_bn, "position": self.position, "vel_enu": self.vel_enu,
            "sensor_bias": self.sensor_bias, "sigma_attitude": self.sigma_attitude,
            "sigma_position": self.sigma_position, "sigma_velocity": self.sigma_velocity,
            "sigma_sensor": self.sigma_sensor,
        })
    }
}

impl ToJson for HeightAiding {
    fn to_json(&self) -> Value {
        json!({"header": self.header.to_json(), "height": self.height, "sigma": self.sigma})
    }
}

impl ToJson for Heartbeat {
    fn to_json(&self) -> Value {
        json!({
            "header": self.header.to_json(),
            "instance": self.instance_name(),
            "pid": self.pid,
            "state": state_name(self.state),
            "beat": self.beat,
            "received": self.received,
            "published": self.published,
            "dropped": self.dropped,
            "errors": self.errors,
            "proc_mean_ns": self.proc_mean_ns,
            "proc_max_ns": self.proc_max_ns,
            "lost_hop": self.lost_hop,
            "lost_excluded": self.lost_excluded,
            "unresponsive_ms": self.unresponsive_ms,
            "blocked_ms": self.blocked_ms,
            "blocked_topic": ins_messages::topics::topic_of_number(self.blocked_topic)
                .map(|t| t.service_name()),
            "checkpoint_next": self.checkpoint_next,
            "restored_next": self.restored_next,
            "imu_gaps": self.imu_gaps,
            "imu_bad_status": self.imu_bad_status,
            "latency_p50_ns": self.latency_p50_ns,
            "latency_p99_ns": self.latency_p99_ns,
        })
    }
}

impl ToJson for StageHealth {
    fn to_json(&self) -> Value {
        json!({
            "seen": self.seen != 0, "stale": self.stale != 0, "state": state_name(self.state),
            "pid": self.pid, "heartbeat_age_ns": self.heartbeat_age_ns,
            "proc_mean_ns": self.proc_mean_ns, "proc_max_ns": self.proc_max_ns,
            "dropped": self.dropped, "errors": self.errors,
        })
    }
}

impl ToJson for HealthStatus {
    fn to_json(&self) -> Value {
        let stages: serde_json::Map<String, Value> = StageId::ALL
            .iter()
            .zip(self.stages.iter())
            .filter(|(_, s)| s.seen != 0)
            .map(|(id, s)| (id.name().to_string(), s.to_json()))
            .collect();
        json!({
            "header": self.header.to_json(),
            "level": match self.level {
                ins_messages::HEALTH_OK => json!("ok"),
                ins_messages::HEALTH_DEGRADED => json!("degraded"),
                ins_messages::HEALTH_FAULT => json!("fault"),
                other => json!(other),
            },
            "problems": self.problems,
            "imu_rate_hz": self.imu_rate_hz,
            "imu_samples": self.imu_samples,
            "imu_gaps": self.imu_gaps,
            "imu_bad_status": self.imu_bad_status,
            "latency_p50_ns": self.latency_p50_ns,
            "latency_p99_ns": self.latency_p99_ns,
            "stages": stages,
        })
    }
}

impl ToJson for Checkpoint {
    fn to_json(&self) -> Value {
        // The state is the stage's own serialization: its size, not its bytes.
        json!({
            "header": self.header.to_json(),
            "instance": self.instance_name(),
            "len": self.len,
            "format": self.format,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gnss_fixes_marks_corrections_and_aided_solutions_are_spelled_out() {
        let fix = GnssFix {
            lat: 0.7,
            quality: ins_messages::GNSS_QUALITY_FLOAT,
            source_line: 12,
            ..GnssFix::default()
        };
        let v = fix.to_json();
        assert_eq!(
            (v["lat"].as_f64(), v["quality"].as_str()),
            (Some(0.7), Some("float"))
        );
        assert_eq!(v["source_line"], 12);
        let mark = GnssFix {
            flags: ins_messages::GNSS_MARK,
            ..GnssFix::default()
        };
        assert_eq!(mark.to_json()["mark"], true);
        assert!(mark.to_json().get("lat").is_none());
        let c = AidingCorrection {
            valid_through: 80,
            status: ins_messages::AIDING_ON | ins_messages::AIDING_COASTING,
            ..AidingCorrection::default()
        };
        let v = c.to_json();
        assert_eq!(v["valid_through"], 80);
        assert_eq!(v["status"], json!(["on", "coasting"]));
        let n = NavSolution {
            sigma_enu: [1.0, 2.0, 3.0],
            aiding: ins_messages::AIDING_ON | ins_messages::AIDING_AIDED,
            ..NavSolution::default()
        };
        let v = n.to_json();
        assert_eq!(v["sigma_enu"][2], 3.0);
        assert_eq!(v["aiding"], json!(["on", "aided"]));
    }

    #[test]
    fn fields_keep_their_names_and_enums_their_spelling() {
        let mut a = AlignmentState::default();
        a.header.imu_seq = 42;
        a.phase = Mode::FineLeveling as u32;
        a.euler = [0.1, -0.2, 1.5];
        let v = a.to_json();
        assert_eq!(v["header"]["imu_seq"], 42);
        assert_eq!(v["phase"], "fine_leveling");
        assert_eq!(v["euler"][2], 1.5);

        let mut hb = Heartbeat::default();
        hb.set_instance("navigation");
        hb.state = StageState::Running as u32;
        hb.header.stage = StageId::Navigation as u16;
        let v = hb.to_json();
        assert_eq!(v["instance"], "navigation");
        assert_eq!(v["state"], "running");
        assert_eq!(v["header"]["stage"], "navigation");

        let mut hs = HealthStatus::default();
        hs.stages[StageId::Driver as usize].seen = 1;
        let v = hs.to_json();
        assert_eq!(v["level"], "ok");
        assert!(v["stages"].get("driver").is_some());
        assert!(v["stages"].get("navigation").is_none());
    }
}
