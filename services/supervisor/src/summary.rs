//! The run's summary: `summary.json` and the lines printed at the end.

use ins_messages::{AlignmentState, HealthStatus, Heartbeat, NavSolution, TruthSample};
use serde_json::{Value, json};

use crate::sequencer::Transition;

fn deg(x: f64) -> f64 {
    x.to_degrees()
}

/// An angle wrapped to −π..π.
pub fn wrap_pi(x: f64) -> f64 {
    let y = (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
    y - std::f64::consts::PI
}

/// One stage as the summary shows it.
#[derive(Debug, Clone)]
pub struct StageRecord {
    /// Stage name.
    pub name: String,
    /// Its executable.
    pub exe: String,
    /// Last exit status, as text.
    pub exit: Option<String>,
    /// Restarts done.
    pub restarts: u32,
    /// Its last heartbeat.
    pub heartbeat: Option<Heartbeat>,
}

/// What a run produced, for the summary.
#[derive(Debug, Clone)]
pub struct RunRecord<'a> {
    /// Where the launch plan came from.
    pub launch: &'a str,
    /// The domain.
    pub domain: &'a str,
    /// The checkpoint report on which the supervisor commanded Navigate.
    pub navigate_report: Option<AlignmentState>,
    /// The last checkpoint report.
    pub last_checkpoint: Option<AlignmentState>,
    /// Truth of the last aligned sample.
    pub truth_at_start: Option<TruthSample>,
    /// Last truth sample.
    pub last_truth: Option<TruthSample>,
    /// First navigation solution.
    pub first_nav: Option<NavSolution>,
    /// Last navigation solution.
    pub last_nav: Option<NavSolution>,
    /// The mode transitions.
    pub transitions: &'a [Transition],
    /// The stages.
    pub stages: Vec<StageRecord>,
    /// The last health status.
    pub health: Option<HealthStatus>,
    /// Rows written to `solution.csv`.
    pub rows: u64,
    /// Wall time of the run [s].
    pub wall_s: f64,
    /// The fault that ended the run, if any.
    pub fault: Option<String>,
    /// Whether a stream ended on an input error.
    pub input_error: bool,
}

/// The summary of a run as JSON (`summary.json`).
pub fn summary_json(r: &RunRecord) -> Value {
    json!({
        "launch": r.launch,
        "domain": r.domain,
        "alignment": alignment_json(r),
        "alignment_vs_truth": alignment_vs_truth(r),
        "transitions": r.transitions.iter().map(|t| json!({
            "imu_seq": t.imu_seq, "t_s": t.t_s, "from": t.from.name(), "to": t.to.name(), "reason": t.reason,
        })).collect::<Vec<_>>(),
        "navigation": r.last_nav.map(|n| json!({
            "final_lat_deg": deg(n.lat), "final_lon_deg": deg(n.lon), "final_h_m": n.height,
            "final_vel_enu": n.vel_enu,
        })),
        "navigation_vs_truth": navigation_vs_truth(r),
        "samples": samples_json(r),
        "rows": r.rows,
        "health": r.health.map(|hs| json!({
            "level": hs.level, "problems": hs.problems, "imu_gaps": hs.imu_gaps,
            "latency_p50_us": hs.latency_p50_ns as f64 / 1e3, "latency_p99_us": hs.latency_p99_ns as f64 / 1e3,
        })),
        "stages": stages_json(&r.stages),
        "wall_s": r.wall_s,
        "fault": r.fault,
        "input_error": r.input_error,
    })
}

fn alignment_json(r: &RunRecord) -> Option<Value> {
    r.navigate_report.or(r.last_checkpoint).map(|a| {
        json!({
            "roll_deg": deg(a.euler[0]),
            "pitch_deg": deg(a.euler[1]),
            "heading_deg": deg(a.euler[2]).rem_euclid(360.0),
            "sigma_deg": [deg(a.sigma[0]), deg(a.sigma[1]), deg(a.sigma[2])],
            "at_t_s": a.header.sensor_time_ns as f64 * 1e-9,
            "imu_seq": a.header.imu_seq,
            "completed": r.navigate_report.is_some(),
        })
    })
}

fn alignment_vs_truth(r: &RunRecord) -> Option<Value> {
    let (a, t) = (r.navigate_report?, r.truth_at_start?);
    Some(json!({
        "roll_err_deg": deg(a.euler[0] - t.euler[0]),
        "pitch_err_deg": deg(a.euler[1] - t.euler[1]),
        "heading_err_deg": deg(wrap_pi(a.euler[2] - t.euler[2])),
    }))
}

fn navigation_vs_truth(r: &RunRecord) -> Option<Value> {
    let (n, t) = (r.last_nav?, r.last_truth?);
    if t.header.imu_seq != n.header.imu_seq {
        return None;
    }
    let ell = ins_navmath::earth::Ellipsoid::WGS84;
    let (rm, rn) = ell.radii(t.lat);
    let dn = (n.lat - t.lat) * (rm + t.height);
    let de = wrap_pi(n.lon - t.lon) * (rn + t.height) * t.lat.cos();
    let first_ns = r
        .first_nav
        .map(|f| f.header.sensor_time_ns)
        .unwrap_or(n.header.sensor_time_ns);
    Some(json!({
        "horizontal_m": dn.hypot(de),
        "north_m": dn,
        "east_m": de,
        "height_m": n.height - t.height,
        "velocity_err_mps": [n.vel_enu[0]-t.vel_enu[0], n.vel_enu[1]-t.vel_enu[1], n.vel_enu[2]-t.vel_enu[2]],
        "navigated_s": (n.header.sensor_time_ns - first_ns) as f64 * 1e-9,
    }))
}

fn samples_json(r: &RunRecord) -> Value {
    let dropped: u64 = r
        .stages
        .iter()
        .filter_map(|s| s.heartbeat.map(|h| h.dropped))
        .sum();
    // IMU samples the driver published, as counted by the health stage (which reads them all).
    let read = r.health.map(|h| h.imu_samples).unwrap_or(0);
    let processed = r
        .last_nav
        .map(|n| n.header.imu_seq + 1)
        .or(r.last_checkpoint.map(|a| a.header.imu_seq + 1))
        .unwrap_or(0);
    json!({ "read": read, "processed": processed, "dropped": dropped })
}

fn stages_json(stages: &[StageRecord]) -> Value {
    let mut out = serde_json::Map::new();
    for s in stages {
        let hb = s.heartbeat;
        out.insert(
            s.name.clone(),
            json!({
                "exe": s.exe,
                "exit": s.exit,
                "restarts": s.restarts,
                "received": hb.map(|h| h.received),
                "published": hb.map(|h| h.published),
                "dropped": hb.map(|h| h.dropped),
                "errors": hb.map(|h| h.errors),
                "proc_mean_us": hb.map(|h| h.proc_mean_ns as f64 / 1e3),
                "proc_max_us": hb.map(|h| h.proc_max_ns as f64 / 1e3),
            }),
        );
    }
    Value::Object(out)
}

/// Prints the summary for people (stdout).
pub fn print_summary(s: &serde_json::Value) {
    println!("== ins run summary ==");
    if let Some(a) = s.get("alignment").filter(|v| !v.is_null()) {
        println!(
            "alignment: roll {:.4}°  pitch {:.4}°  heading {:.4}°  (1σ {:.4}°/{:.4}°/{:.4}°)",
            a["roll_deg"].as_f64().unwrap_or(f64::NAN),
            a["pitch_deg"].as_f64().unwrap_or(f64::NAN),
            a["heading_deg"].as_f64().unwrap_or(f64::NAN),
            a["sigma_deg"][0].as_f64().unwrap_or(f64::NAN),
            a["sigma_deg"][1].as_f64().unwrap_or(f64::NAN),
            a["sigma_deg"][2].as_f64().unwrap_or(f64::NAN),
        );
    }
    if let Some(e) = s.get("alignment_vs_truth").filter(|v| !v.is_null()) {
        println!(
            "alignment error vs truth: roll {:.5}°  pitch {:.5}°  heading {:.5}°",
            e["roll_err_deg"].as_f64().unwrap_or(f64::NAN),
            e["pitch_err_deg"].as_f64().unwrap_or(f64::NAN),
            e["heading_err_deg"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(d) = s.get("navigation_vs_truth").filter(|v| !v.is_null()) {
        println!(
            "navigation drift after {:.0} s: horizontal {:.2} m (N {:.2}, E {:.2}), height {:.2} m",
            d["navigated_s"].as_f64().unwrap_or(0.0),
            d["horizontal_m"].as_f64().unwrap_or(f64::NAN),
            d["north_m"].as_f64().unwrap_or(f64::NAN),
            d["east_m"].as_f64().unwrap_or(f64::NAN),
            d["height_m"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(h) = s.get("health").filter(|v| !v.is_null()) {
        let level = match h["level"].as_u64() {
            Some(0) => "ok",
            Some(1) => "degraded",
            _ => "fault",
        };
        let bits = h["problems"].as_u64().unwrap_or(0) as u32;
        let names: Vec<&str> = [
            (ins_messages::PROBLEM_IMU_STOPPED, "imu stopped"),
            (ins_messages::PROBLEM_STAGE_STALE, "stage stale"),
            (ins_messages::PROBLEM_IMU_GAPS, "imu gaps"),
            (ins_messages::PROBLEM_IMU_STATUS, "imu saturated/invalid"),
            (ins_messages::PROBLEM_DROPPED, "samples dropped"),
            (ins_messages::PROBLEM_LATENCY, "latency above limit"),
        ]
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
        println!(
            "health: {level}{}; end-to-end latency p50 {:.0} us, p99 {:.0} us",
            if names.is_empty() {
                String::new()
            } else {
                format!(" ({})", names.join(", "))
            },
            h["latency_p50_us"].as_f64().unwrap_or(0.0),
            h["latency_p99_us"].as_f64().unwrap_or(0.0)
        );
    }
    println!(
        "samples: read {}, processed {}, dropped {}; rows {}; wall {:.1} s",
        s["samples"]["read"],
        s["samples"]["processed"],
        s["samples"]["dropped"],
        s["rows"],
        s["wall_s"].as_f64().unwrap_or(0.0)
    );
}
