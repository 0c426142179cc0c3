//! Scoring a run against the RTK fixes (the only reference of a real drive).
//!
//! At every fix, withheld or not, the horizontal distance between the fix and the *antenna*
//! position predicted from a solution: r_ant = r + C_b^n l_b at the sample k the fix is matched
//! to (the first at or after its time of validity), taken back to the fix's time with the
//! solution's own velocity, r_ant − v (t_k − t_f). Three solutions, all causal (nothing after
//! sample k is used; no smoothing):
//!
//! - `stage`: what the navigation stage publishes for sample k: the strapdown solution with
//!   the corrections computed up to k − D applied;
//! - `prior`: the filter's prediction before it uses the fix: the stage's solution with the
//!   corrections still in flight removed ([`crate::AidedFilter::prior_solution`]);
//! - `posterior`: the filter's solution after sample k ([`crate::AidedFilter::solution`]),
//!   which during an outage has only seen the fixes before it (and the NHC/ZUPT of k).
//!
//! [`Summary`]: per outage the largest `posterior` error over its withheld fixes; the mean of
//! those maxima and the worst; while aided (fixes used, at least `settle_s` after the start of
//! navigation and after the end of the last outage, so that neither the alignment nor an
//! outage's error is counted twice) the RMS of the `prior` (the one-epoch prediction, 0.25 s
//! at 4 Hz), of the `stage` error (a prediction over D samples more) and of the `posterior`.

use ins_navmath::Ellipsoid;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::correction::NavPoint;
use crate::drive::{GnssEpoch, enu_difference};

/// The errors of the solutions at one fix \[m\] (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FixError {
    /// The fix's time after the first fix \[s\].
    pub t_rel_s: f64,
    /// The outage that withheld it.
    pub outage: Option<usize>,
    /// Horizontal error of the stage solution \[m\].
    pub stage: f64,
    /// Horizontal error of the filter's prediction \[m\].
    pub prior: f64,
    /// Horizontal error of the filter's solution after the sample \[m\].
    pub posterior: f64,
    /// That error along the fix's course and to its right (East, North when it stands
    /// still) \[m\].
    pub along_cross: [f64; 2],
    /// The filter's horizontal position σ after the sample, √(P_EE + P_NN) \[m\].
    pub sigma_h: f64,
    /// The fix's position update: its NIS, and whether the gate let it in (`None`: withheld).
    pub update: Option<(f64, bool)>,
    /// The same for its velocity update (`None`: withheld, or no velocity used).
    pub velocity_update: Option<(f64, bool)>,
}

/// The horizontal error (ENU) of the antenna predicted from `p` against fix `f` (module
/// docs); `dt_fix` = t_k − t_f \[s\].
pub fn antenna_error(
    ell: &Ellipsoid,
    p: &NavPoint,
    lever_b: &Vector3<f64>,
    f: &GnssEpoch,
    dt_fix: f64,
) -> nalgebra::Vector2<f64> {
    let ant = p.c_bn() * lever_b - p.v_enu * dt_fix;
    let d = enu_difference(ell, (f.lat, f.lon, f.h), (p.lat, p.lon, p.h)) + ant;
    d.xy()
}

/// A horizontal error (East, North) along and to the right of the course of `f` (unchanged
/// below 0.5 m/s).
pub fn along_cross(e: &nalgebra::Vector2<f64>, f: &GnssEpoch) -> [f64; 2] {
    match f.velocity {
        Some(v) if v.v_enu[0].hypot(v.v_enu[1]) > 0.5 => {
            let u = nalgebra::Vector2::new(v.v_enu[0], v.v_enu[1]).normalize();
            [e.dot(&u), e.x * u.y - e.y * u.x]
        }
        _ => [e.x, e.y],
    }
}

/// The largest error of one outage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutageResult {
    /// Its index.
    pub index: usize,
    /// Its start after the first fix \[s\].
    pub start_s: f64,
    /// Withheld fixes scored.
    pub fixes: usize,
    /// Largest horizontal error of the filter's solution \[m\].
    pub max_error: f64,
    /// Its time after the first fix \[s\].
    pub at_s: f64,
    /// Error at the last withheld fix \[m\].
    pub end_error: f64,
}

/// The table of a run (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Per outage.
    pub outages: Vec<OutageResult>,
    /// Mean of the per-outage maxima \[m\].
    pub mean_max: f64,
    /// Largest per-outage maximum \[m\].
    pub worst: f64,
    /// Horizontal RMS of the filter's prediction at the used fixes \[m\].
    pub aided_rms_prior: f64,
    /// Horizontal RMS of the stage solution at the used fixes \[m\].
    pub aided_rms_stage: f64,
    /// Horizontal RMS of the filter's solution after the used fixes \[m\].
    pub aided_rms_posterior: f64,
    /// Used fixes in the RMS.
    pub aided_fixes: usize,
}

/// The summary of `errors` for `outages` outages, the aided RMS from `settle_s` after the
/// first scored fix and after each outage (module docs).
pub fn summarize(
    errors: &[FixError],
    outages: &[crate::drive::outage::Outage],
    settle_s: f64,
) -> Summary {
    let mut per = Vec::new();
    for (i, o) in outages.iter().enumerate() {
        let mine: Vec<&FixError> = errors.iter().filter(|e| e.outage == Some(i)).collect();
        let Some(worst) = mine
            .iter()
            .max_by(|a, b| a.posterior.total_cmp(&b.posterior))
        else {
            continue;
        };
        per.push(OutageResult {
            index: i,
            start_s: o.start_s,
            fixes: mine.len(),
            max_error: worst.posterior,
            at_s: worst.t_rel_s,
            end_error: mine.last().map_or(0.0, |e| e.posterior),
        });
    }
    let n = per.len().max(1) as f64;
    let t0 = errors.first().map_or(0.0, |e| e.t_rel_s) + settle_s;
    let settled = |t: f64| {
        t >= t0
            && !outages
                .iter()
                .any(|o| t >= o.start_s && t < o.end_s() + settle_s)
    };
    let aided: Vec<&FixError> = errors
        .iter()
        .filter(|e| e.outage.is_none() && settled(e.t_rel_s))
        .collect();
    let rms = |pick: fn(&FixError) -> f64| {
        let m = aided.len().max(1) as f64;
        (aided.iter().map(|e| pick(e).powi(2)).sum::<f64>() / m).sqrt()
    };
    Summary {
        mean_max: per.iter().map(|o| o.max_error).sum::<f64>() / n,
        worst: per.iter().map(|o| o.max_error).fold(0.0, f64::max),
        outages: per,
        aided_rms_prior: rms(|e| e.prior),
        aided_rms_stage: rms(|e| e.stage),
        aided_rms_posterior: rms(|e| e.posterior),
        aided_fixes: aided.len(),
    }
}
