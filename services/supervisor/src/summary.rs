//! The run's summary: `summary.json` and the lines printed at the end.

use ins_messages::{AlignmentState, HealthStatus, Heartbeat, NavSolution, TruthSample};
use serde_json::{Value, json};

use crate::run::Carried;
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
    /// For each of its deaths while navigating, the pause of the navigation output [ms]
    /// (README "Recovery").
    pub recovery_ms: Vec<f64>,
    /// Its last heartbeat.
    pub heartbeat: Option<Heartbeat>,
    /// Counts of its incarnations that ended without a checkpoint to hand them on.
    pub carried: Carried,
}

impl StageRecord {
    /// Samples not delivered to it and samples it excluded, over all its incarnations.
    pub fn lost(&self) -> (u64, u64) {
        let hb = self.heartbeat.unwrap_or_default();
        (
            hb.lost_hop + self.carried.lost_hop,
            hb.lost_excluded + self.carried.lost_excluded,
        )
    }

    /// Deliveries its publishers gave up, over all its incarnations.
    pub fn dropped(&self) -> u64 {
        self.heartbeat.map_or(0, |h| h.dropped) + self.carried.dropped
    }
}

/// Counts solution `n` in `bridged` (solutions, samples missing before them) if the attitude
/// stage bridged a gap before it; `last` is the solution before it.
pub fn count_bridged(bridged: &mut (u64, u64), last: Option<&NavSolution>, n: &NavSolution) {
    if n.flags & ins_messages::NAV_GAP_BRIDGED != 0 {
        let before = last.map_or(n.header.imu_seq, |l| l.header.imu_seq + 1);
        bridged.0 += 1;
        bridged.1 += n.header.imu_seq.saturating_sub(before);
    }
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
    /// The input error a stream ended on (the driver's error report: status, kind, message,
    /// file, line, what was not read), if any.
    pub input_error: Option<Value>,
    /// IMU samples the driver read.
    pub read: u64,
    /// IMU samples reflected in the output.
    pub reflected: u64,
    /// IMU samples lost end to end.
    pub lost: u64,
    /// The first holes in the output (first, last sample).
    pub holes: Vec<(u64, u64)>,
    /// Checkpoints received.
    pub checkpoints: u64,
    /// A live sensor's input counters (the driver's report).
    pub input: Option<Value>,
    /// The aiding stage's report: updates used and rejected per kind, the longest outage,
    /// the final σ (an aided run).
    pub aiding: Option<Value>,
    /// Navigation solutions after a gap the attitude stage bridged, and the samples missing
    /// before them (by `imu_seq`).
    pub bridged: (u64, u64),
}

/// One line saying where the input stopped and how much of it was not read, from the driver's
/// error report (see `ins-driver --error-report`).
pub fn input_error_line(e: &Value) -> String {
    let message = e["message"]
        .as_str()
        .unwrap_or("a stream ended on an input error");
    let mut line = format!("stopped at {message}");
    if let Some(u) = e.get("unread").filter(|u| !u.is_null()) {
        let (lines, bytes, total) = (
            u["lines"].as_u64().unwrap_or(0),
            u["bytes"].as_u64().unwrap_or(0),
            u["file_bytes"].as_u64().unwrap_or(0),
        );
        let share = if total > 0 {
            100.0 * bytes as f64 / total as f64
        } else {
            0.0
        };
        line += &format!(
            "; {lines} lines from there on ({bytes} bytes, {share:.1} % of the file) were not read"
        );
    }
    if let Some(n) = e["samples_published"].as_u64() {
        line += &format!("; the {n} samples before it were processed");
    }
    line
}

/// One line of the aiding stage's report: the GNSS updates used and rejected, the
/// constraints, the longest time without GNSS, the final σ.
pub fn aiding_line(a: &Value) -> String {
    let kind = |k: &str| {
        let u = &a["updates"][k];
        (
            u["used"].as_u64().unwrap_or(0),
            u["rejected_gate"].as_u64().unwrap_or(0),
        )
    };
    let (pos, pos_r) = kind("GnssPosition");
    let (vel, vel_r) = kind("GnssVelocity");
    let (zupt, _) = kind("ZeroVelocity");
    let (nhc, nhc_r) = kind("NonHolonomic");
    let sigma = &a["final_sigma_enu_m"];
    format!(
        "{} fixes; GNSS position {pos} used ({pos_r} rejected), velocity {vel} ({vel_r}); ZUPT \
         {zupt}; NHC {nhc} ({nhc_r}); longest outage {:.1} s; final 1σ E {:.3} N {:.3} U \
         {:.3} m, heading {:.2}°",
        a["fixes"].as_u64().unwrap_or(0),
        a["longest_outage_s"].as_f64().unwrap_or(0.0),
        sigma[0].as_f64().unwrap_or(f64::NAN),
        sigma[1].as_f64().unwrap_or(f64::NAN),
        sigma[2].as_f64().unwrap_or(f64::NAN),
        a["final_sigma_heading_deg"].as_f64().unwrap_or(f64::NAN),
    )
}

/// One line on a live sensor's outages (its device lost, its samples paused) from the
/// driver's input report: how often, when (after which sample time), for how long, the
/// reopen attempts and the samples lost; `None` when there were none.
pub fn outages_line(input: &Value) -> Option<String> {
    let lost = input["device_lost"].as_u64().unwrap_or(0);
    let pauses = input["pauses"].as_u64().unwrap_or(0);
    if lost + pauses == 0 {
        return None;
    }
    let list = input["outages"].as_array().cloned().unwrap_or_default();
    let mut parts: Vec<String> = list
        .iter()
        .take(3)
        .map(|o| {
            let what = match o["kind"].as_str() {
                Some("paused") => "sent nothing".to_string(),
                _ => format!("was lost ({})", o["error"].as_str().unwrap_or("?")),
            };
            let after = o["after_t_s"]
                .as_f64()
                .map_or("before any sample".to_string(), |t| {
                    format!("after t = {t:.3} s")
                });
            format!(
                "the sensor {} {what} {after} for {:.3} s{} ({} reopen attempts, {} samples lost)",
                o["device"].as_str().unwrap_or("?"),
                o["for_s"].as_f64().unwrap_or(0.0),
                if o["ongoing"] == true {
                    ", until the run stopped"
                } else {
                    ""
                },
                o["reopen_attempts"].as_u64().unwrap_or(0),
                o["samples_lost"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    if (lost + pauses) as usize > parts.len() {
        parts.push(format!(
            "{lost} losses and {pauses} pauses in all: away {:.3} s, silent {:.3} s, {} reopen \
             attempts, {} samples lost",
            input["away_s"].as_f64().unwrap_or(0.0),
            input["paused_s"].as_f64().unwrap_or(0.0),
            input["reopen_attempts"].as_u64().unwrap_or(0),
            input["samples_lost_in_outages"].as_u64().unwrap_or(0),
        ));
    }
    Some(parts.join("; "))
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
        "input": r.input,
        "aiding": r.aiding,
        "gaps_bridged": json!({ "solutions": r.bridged.0, "samples": r.bridged.1 }),
        "rows": r.rows,
        "health": r.health.map(|hs| {
            // Samples lost anywhere make the run's health degraded at least.
            let (mut level, problems) = if r.lost > 0 {
                (hs.level.max(ins_messages::HEALTH_DEGRADED), hs.problems | ins_messages::PROBLEM_DROPPED)
            } else {
                (hs.level, hs.problems)
            };
            if r.input_error.is_some() {
                // The rest of the input was never read: not a healthy run.
                level = ins_messages::HEALTH_FAULT;
            }
            json!({
                "level": level, "problems": problems, "imu_gaps": hs.imu_gaps,
                "latency_p50_us": hs.latency_p50_ns as f64 / 1e3, "latency_p99_us": hs.latency_p99_ns as f64 / 1e3,
            })
        }),
        "stages": stages_json(&r.stages),
        "wall_s": r.wall_s,
        "fault": r.fault,
        "input_error": r.input_error,
        "checkpoints": r.checkpoints,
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
    let dropped: u64 = r.stages.iter().map(StageRecord::dropped).sum();
    let attributed: u64 = r
        .stages
        .iter()
        .map(|s| {
            let (a, b) = s.lost();
            a + b
        })
        .sum();
    json!({
        "read": r.read,
        "processed": r.reflected,
        "lost": r.lost,
        "lost_unattributed": r.lost.saturating_sub(attributed),
        "holes": r.holes.iter().map(|(a, b)| json!([a, b])).collect::<Vec<_>>(),
        "dropped": dropped,
    })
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
                "recovery_ms": s.recovery_ms,
                "lost": {
                    "total": s.lost().0 + s.lost().1,
                    "not_delivered": s.lost().0,
                    "excluded": s.lost().1,
                },
                "received": hb.map(|h| h.received),
                "published": hb.map(|h| h.published),
                "dropped": s.dropped(),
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
    if let Some(e) = s.get("input_error").filter(|v| !v.is_null()) {
        println!("input: {}", input_error_line(e));
    }
    if let Some(a) = s.get("aiding").filter(|v| !v.is_null()) {
        println!("aiding: {}", aiding_line(a));
    }
    if let Some(line) = s.get("input").and_then(outages_line) {
        println!("input: {line}");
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
        "samples: read {}, processed {}, lost {}, dropped {}; rows {}; wall {:.1} s",
        s["samples"]["read"],
        s["samples"]["processed"],
        s["samples"]["lost"],
        s["samples"]["dropped"],
        s["rows"],
        s["wall_s"].as_f64().unwrap_or(0.0)
    );
    if s["samples"]["lost"].as_u64().unwrap_or(0) > 0 {
        let by_stage: Vec<String> = s["stages"]
            .as_object()
            .map(|m| {
                m.iter()
                    .filter(|(_, v)| v["lost"]["total"].as_u64().unwrap_or(0) > 0)
                    .map(|(k, v)| {
                        format!(
                            "{k} {} (not delivered {}, excluded {})",
                            v["lost"]["total"], v["lost"]["not_delivered"], v["lost"]["excluded"]
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        println!(
            "lost samples by stage: {}; unattributed {}; first holes {}",
            if by_stage.is_empty() {
                "none".into()
            } else {
                by_stage.join(", ")
            },
            s["samples"]["lost_unattributed"],
            s["samples"]["holes"]
        );
    }
}
