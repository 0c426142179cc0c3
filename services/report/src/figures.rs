//! The report's figures as data: what each panel shows, computed from the run's files
//! (errors against the truth, drift from the start, the local east/north plane, rates).

use ins_navmath::earth::{Ellipsoid, c_ne};

use crate::data::{RunData, Track};

/// One line of a panel.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend.
    pub name: String,
    /// Colour index (see the renderer's palette).
    pub color: usize,
    /// Dashed (the 1σ envelopes).
    pub dashed: bool,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
}

/// A span of x shaded by phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    /// Phase name.
    pub label: String,
    /// From, to (x).
    pub from: f64,
    /// To.
    pub to: f64,
}

/// One chart.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Caption.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Phases shaded behind.
    pub spans: Vec<Span>,
    /// Same scale on both axes (the track).
    pub equal_axes: bool,
}

/// A figure: one or more panels stacked, saved as `<name>.png` and inlined as SVG.
#[derive(Debug, Clone)]
pub struct Figure {
    /// File stem.
    pub name: &'static str,
    /// Heading in the page.
    pub title: String,
    /// What it shows and from what.
    pub note: String,
    /// The panels.
    pub panels: Vec<Panel>,
}

fn series(name: &str, color: usize, points: Vec<(f64, f64)>) -> Series {
    Series {
        name: name.into(),
        color,
        dashed: false,
        points,
    }
}

fn panel(title: &str, x_label: &str, y_label: &str, series: Vec<Series>) -> Panel {
    Panel {
        title: title.into(),
        x_label: x_label.into(),
        y_label: y_label.into(),
        series,
        spans: Vec::new(),
        equal_axes: false,
    }
}

/// An angle difference wrapped to (−180, 180] degrees.
pub fn wrap_deg(d: f64) -> f64 {
    let w = d.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

/// Consecutive rows of the same phase, as spans of time.
pub fn phase_spans(t: &[f64], phase: &[String]) -> Vec<Span> {
    let mut spans: Vec<Span> = Vec::new();
    for (ti, p) in t.iter().zip(phase) {
        match spans.last_mut() {
            Some(s) if s.label == *p => s.to = *ti,
            _ => {
                if let Some(s) = spans.last_mut() {
                    s.to = *ti;
                }
                spans.push(Span {
                    label: p.clone(),
                    from: *ti,
                    to: *ti,
                });
            }
        }
    }
    spans
}

/// East, north, up [m] of each row relative to `origin` (lat, lon [deg], h [m]), through
/// ECEF and the local-level frame at the origin.
pub fn local_enu(llh: &[[f64; 3]], origin: [f64; 3]) -> Vec<[f64; 3]> {
    let e = Ellipsoid::WGS84;
    let (lat0, lon0) = (origin[0].to_radians(), origin[1].to_radians());
    let r0 = e.geodetic_to_ecef(lat0, lon0, origin[2]);
    let c_en = c_ne(lat0, lon0).transpose();
    llh.iter()
        .map(|p| {
            let r = e.geodetic_to_ecef(p[0].to_radians(), p[1].to_radians(), p[2]);
            let d = c_en * (r - r0);
            [d[0], d[1], d[2]]
        })
        .collect()
}

/// The truth at the times of `t`, matched by time (both are on the same 0.1 s grid of
/// samples); rows without a truth row within 1 ms are left out.
fn matched<'a>(t: &'a [f64], truth: &'a Track) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut j = 0;
    for (i, ti) in t.iter().enumerate() {
        while j < truth.t.len() && truth.t[j] < ti - 1e-3 {
            j += 1;
        }
        if j < truth.t.len() && (truth.t[j] - ti).abs() <= 1e-3 {
            out.push((i, j));
        }
    }
    out
}

/// Attitude and 1σ against time, phase by phase; errors against the truth when known.
pub fn alignment_figure(run: &RunData) -> Figure {
    let names = ["roll", "pitch", "heading"];
    let mut panels = Vec::new();
    let (t, rpy, sigma, spans) = match &run.alignment {
        Some(a) => (
            a.t.clone(),
            a.rpy.clone(),
            Some(a.sigma.clone()),
            phase_spans(&a.t, &a.phase),
        ),
        None => {
            // Without alignment.csv (an in-process run): the solution's alignment rows.
            let s = &run.solution;
            let idx: Vec<usize> = (0..s.t.len())
                .filter(|&i| s.mode[i] != "navigate")
                .collect();
            let t: Vec<f64> = idx.iter().map(|&i| s.t[i]).collect();
            let m: Vec<String> = idx.iter().map(|&i| s.mode[i].clone()).collect();
            let spans = phase_spans(&t, &m);
            (t, idx.iter().map(|&i| s.rpy[i]).collect(), None, spans)
        }
    };
    let truth_idx = run.truth.as_ref().map(|tr| matched(&t, tr));
    for (k, name) in names.iter().enumerate() {
        let mut lines = Vec::new();
        let (main, y_label) = match (&run.truth, &truth_idx) {
            (Some(tr), Some(idx)) => (
                idx.iter()
                    .map(|&(i, j)| (t[i], wrap_deg(rpy[i][k] - tr.rpy[j][k])))
                    .collect::<Vec<_>>(),
                format!("{name} error [deg]"),
            ),
            _ => (
                (0..t.len()).map(|i| (t[i], rpy[i][k])).collect(),
                format!("{name} [deg]"),
            ),
        };
        let centre: Vec<(f64, f64)> = main.clone();
        lines.push(series(
            if run.truth.is_some() {
                "error"
            } else {
                "estimate"
            },
            k,
            main,
        ));
        if let Some(sig) = &sigma {
            // ±1σ around zero error, or around the estimate.
            let around = |sign: f64| -> Vec<(f64, f64)> {
                let by_t: Vec<(f64, f64)> = (0..t.len()).map(|i| (t[i], sig[i][k])).collect();
                centre
                    .iter()
                    .filter_map(|(ti, v)| {
                        let s = by_t.iter().find(|(tt, _)| (tt - ti).abs() < 1e-9)?.1;
                        let c = if run.truth.is_some() { 0.0 } else { *v };
                        Some((*ti, c + sign * s))
                    })
                    .collect()
            };
            for (label, sign) in [("+1σ", 1.0), ("−1σ", -1.0)] {
                lines.push(Series {
                    name: label.into(),
                    color: 3,
                    dashed: true,
                    points: around(sign),
                });
            }
        }
        let mut p = panel(name, "sample time [s]", &y_label, lines);
        p.spans = spans.clone();
        panels.push(p);
    }
    Figure {
        name: "alignment",
        title: "Alignment".into(),
        note: if run.truth.is_some() {
            "Attitude error against the simulator's truth with the alignment's own ±1σ, \
             phases shaded (alignment.csv, truth.csv)."
        } else {
            "Attitude estimate with its ±1σ, phases shaded (alignment.csv)."
        }
        .into(),
        panels,
    }
}

/// The navigated rows (all rows when nothing was navigated).
fn navigated(s: &Track) -> Vec<usize> {
    let idx: Vec<usize> = (0..s.t.len())
        .filter(|&i| s.mode[i] == "navigate")
        .collect();
    if idx.is_empty() {
        (0..s.t.len()).collect()
    } else {
        idx
    }
}

/// The points of one line.
type Line = Vec<(f64, f64)>;

/// Position and velocity error against the truth, or drift from the start.
pub fn navigation_figure(run: &RunData) -> Figure {
    let s = &run.solution;
    let idx = navigated(s);
    let axes = ["east", "north", "up"];
    let (pos, vel, note): (Vec<Line>, Vec<Line>, &str) = match &run.truth {
        Some(tr) => {
            let t: Vec<f64> = idx.iter().map(|&i| s.t[i]).collect();
            let m = matched(&t, tr);
            let mut pos = vec![Vec::new(); 3];
            let mut vel = vec![Vec::new(); 3];
            for (a, b) in m {
                let i = idx[a];
                let d = local_enu(&[s.llh[i]], tr.llh[b])[0];
                for k in 0..3 {
                    pos[k].push((s.t[i], d[k]));
                    vel[k].push((s.t[i], s.vel[i][k] - tr.vel[b][k]));
                }
            }
            (
                pos,
                vel,
                "Error against the simulator's truth (solution.csv, truth.csv).",
            )
        }
        None => {
            let origin = idx.first().map(|&i| s.llh[i]).unwrap_or_default();
            let llh: Vec<[f64; 3]> = idx.iter().map(|&i| s.llh[i]).collect();
            let enu = local_enu(&llh, origin);
            let pos = (0..3)
                .map(|k| idx.iter().zip(&enu).map(|(&i, d)| (s.t[i], d[k])).collect())
                .collect();
            let vel = (0..3)
                .map(|k| idx.iter().map(|&i| (s.t[i], s.vel[i][k])).collect())
                .collect();
            (
                pos,
                vel,
                "No truth: drift from the first navigated row (solution.csv).",
            )
        }
    };
    let label = if run.truth.is_some() {
        "error"
    } else {
        "drift"
    };
    let pos_series = axes
        .iter()
        .zip(pos)
        .enumerate()
        .map(|(k, (a, p))| series(a, k, p))
        .collect();
    let vel_series = axes
        .iter()
        .zip(vel)
        .enumerate()
        .map(|(k, (a, p))| series(a, k, p))
        .collect();
    Figure {
        name: "navigation",
        title: "Position and velocity".into(),
        note: note.into(),
        panels: vec![
            panel(
                &format!("position {label}"),
                "sample time [s]",
                "[m]",
                pos_series,
            ),
            panel(
                &format!(
                    "velocity {}",
                    if run.truth.is_some() { "error" } else { "" }
                ),
                "sample time [s]",
                "[m/s]",
                vel_series,
            ),
        ],
    }
}

/// The track on the local east/north plane of the first row.
pub fn track_figure(run: &RunData) -> Figure {
    let s = &run.solution;
    let origin = s.llh.first().copied().unwrap_or_default();
    let enu = local_enu(&s.llh, origin);
    let mut lines = vec![series(
        "solution",
        0,
        enu.iter().map(|d| (d[0], d[1])).collect(),
    )];
    if let Some(tr) = &run.truth {
        let t = local_enu(&tr.llh, origin);
        lines.push(series("truth", 1, t.iter().map(|d| (d[0], d[1])).collect()));
    }
    let mut p = panel("track", "east [m]", "north [m]", lines);
    p.equal_axes = true;
    Figure {
        name: "track",
        title: "Track".into(),
        note: format!(
            "East and north [m] from the first row ({:.6}°, {:.6}°).",
            origin[0], origin[1]
        ),
        panels: vec![p],
    }
}

/// Rates, latency and drops against wall time.
pub fn health_figure(run: &RunData) -> Figure {
    let Some(h) = &run.health else {
        return Figure {
            name: "health",
            title: "Health".into(),
            note: "No health.csv in this folder (an in-process run has no stages to watch); \
                   the summary's figures are below."
                .into(),
            panels: vec![panel(
                "health",
                "wall time [s]",
                "",
                vec![series("none", 0, Vec::new())],
            )],
        };
    };
    let n = h.wall_s.len();
    // Samples per wall second between consecutive statuses.
    let throughput: Vec<(f64, f64)> = (1..n)
        .filter(|&i| h.wall_s[i] > h.wall_s[i - 1])
        .map(|i| {
            (
                h.wall_s[i],
                (h.imu_samples[i] - h.imu_samples[i - 1]) / (h.wall_s[i] - h.wall_s[i - 1]),
            )
        })
        .collect();
    let at = |v: &[f64]| -> Vec<(f64, f64)> { (0..n).map(|i| (h.wall_s[i], v[i])).collect() };
    let p50: Vec<f64> = h.latency_us.iter().map(|l| l[0] * 1e-3).collect();
    let p99: Vec<f64> = h.latency_us.iter().map(|l| l[1] * 1e-3).collect();
    Figure {
        name: "health",
        title: "Health".into(),
        note: "From the health stage's status and the stages' heartbeats (health.csv).".into(),
        panels: vec![
            panel(
                "rates",
                "wall time [s]",
                "[samples/s]",
                vec![
                    series("throughput (wall)", 0, throughput),
                    series("IMU rate (sample time)", 1, at(&h.imu_rate_hz)),
                ],
            ),
            panel(
                "latency driver → navigation",
                "wall time [s]",
                "[ms]",
                vec![series("p50", 0, at(&p50)), series("p99", 2, at(&p99))],
            ),
            panel(
                "drops and losses",
                "wall time [s]",
                "[samples]",
                vec![
                    series("dropped", 2, at(&h.dropped)),
                    series("lost", 3, at(&h.lost)),
                ],
            ),
        ],
    }
}

/// Every figure of the report.
pub fn all(run: &RunData) -> Vec<Figure> {
    vec![
        alignment_figure(run),
        navigation_figure(run),
        track_figure(run),
        health_figure(run),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_and_spans() {
        assert_eq!(wrap_deg(359.0), -1.0);
        assert_eq!(wrap_deg(-181.0), 179.0);
        let t = [0.0, 1.0, 2.0, 3.0];
        let p: Vec<String> = ["a", "a", "b", "b"].iter().map(|s| s.to_string()).collect();
        let s = phase_spans(&t, &p);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].from, s[0].to), (0.0, 2.0));
        assert_eq!((s[1].from, s[1].to), (2.0, 3.0));
    }

    #[test]
    fn local_plane_matches_the_radii_of_curvature() {
        // 1e-4 deg of latitude is R_M·1e-4·π/180 north; of longitude R_N·cosφ·… east.
        let lat = 55.75f64;
        let (r_m, r_n) = Ellipsoid::WGS84.radii(lat.to_radians());
        let d = local_enu(&[[lat + 1e-4, 37.62 + 1e-4, 150.0]], [lat, 37.62, 150.0])[0];
        let north = (r_m + 150.0) * 1e-4f64.to_radians();
        let east = (r_n + 150.0) * lat.to_radians().cos() * 1e-4f64.to_radians();
        assert!((d[1] - north).abs() < 1e-3, "{} vs {north}", d[1]);
        assert!((d[0] - east).abs() < 1e-3, "{} vs {east}", d[0]);
        assert!(d[2].abs() < 1e-2);
    }
}
