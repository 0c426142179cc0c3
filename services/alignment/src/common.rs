//! Pieces shared by the aligners: coarse leveling, strapdown propagation on a fixed site,
//! noise estimation, heading history and the 1σ formulas.

use std::collections::VecDeque;

use ins_imu::ImuRecord;
use ins_navmath::rotation::{Euler, rotation_vector_to_quat, wrap_pi};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::detector::Block;
use crate::{DEGRADED_LATITUDE, HeadingLimitation, Phase, PhaseError, REFUSED_LATITUDE};

/// Roll and pitch from the mean specific force, heading from the mean angular rate once
/// leveled (`ALGORITHMS.md`, alignment 1 and the analytic version of 3).
///
/// f^b = C_n^b [0, 0, g] is the third row of C_b^n times g, so θ = atan2(f_y, √(f_x² + f_z²)),
/// γ = −atan2(f_x, f_z). With ψ = 0 the leveled frame sees the horizontal Earth rate rotated by
/// −ψ, so ψ = atan2(−ω_E0, ω_N0).
pub fn coarse_attitude(mean_specific_force: &Vector3<f64>, mean_rate: &Vector3<f64>) -> Euler {
    let f = mean_specific_force;
    let pitch = f.y.atan2(f.x.hypot(f.z));
    let roll = -f.x.atan2(f.z);
    let level = Euler::new(roll, pitch, 0.0).to_dcm();
    let w0 = level * mean_rate;
    Euler::new(roll, pitch, (-w0.x).atan2(w0.y))
}

/// The naive alignment: [`coarse_attitude`] of the mean of all samples, without any loop.
/// On a rocking vehicle this is what the fine alignment must beat.
pub fn naive_average_attitude<'a, I>(samples: I) -> Option<Euler>
where
    I: IntoIterator<Item = &'a ImuRecord>,
{
    let mut c = CoarseSums::default();
    for s in samples {
        c.add(s);
    }
    c.attitude()
}

/// Sums of the coarse-leveling phase.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct CoarseSums {
    pub dv: Vector3<f64>,
    pub dtheta: Vector3<f64>,
    pub t: f64,
}

impl CoarseSums {
    pub fn add(&mut self, s: &ImuRecord) {
        self.dv += Vector3::from(s.dv);
        self.dtheta += Vector3::from(s.dtheta);
        self.t += s.dt;
    }

    pub fn attitude(&self) -> Option<Euler> {
        (self.t > 0.0).then(|| coarse_attitude(&(self.dv / self.t), &(self.dtheta / self.t)))
    }
}

/// White-noise densities from first differences of the increments:
/// var(Δx_k − Δx_{k−1}) = 2 σ²_Δx for white noise, and N = σ_Δx / √dt.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct NoiseEstimator {
    prev: Option<(Vector3<f64>, Vector3<f64>)>,
    sum_th: f64,
    sum_v: f64,
    sum_dt: f64,
    n: f64,
}

impl NoiseEstimator {
    pub fn add(&mut self, th: &Vector3<f64>, v: &Vector3<f64>, dt: f64) {
        if let Some((pth, pv)) = self.prev {
            self.sum_th += (th - pth).norm_squared() / 3.0;
            self.sum_v += (v - pv).norm_squared() / 3.0;
            self.sum_dt += dt;
            self.n += 1.0;
        }
        self.prev = Some((*th, *v));
    }

    /// Angle random walk [rad/√s].
    pub fn arw(&self) -> f64 {
        if self.n < 1.0 {
            return 0.0;
        }
        let dt = self.sum_dt / self.n;
        (self.sum_th / self.n / 2.0 / dt).sqrt()
    }

    /// Velocity random walk [m/s/√s].
    pub fn vrw(&self) -> f64 {
        if self.n < 1.0 {
            return 0.0;
        }
        let dt = self.sum_dt / self.n;
        (self.sum_v / self.n / 2.0 / dt).sqrt()
    }
}

/// Heading once per block over the last minute, for the heading rate.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct HeadingHistory {
    items: VecDeque<(f64, f64)>,
}

/// Window of the heading rate [s].
pub(crate) const HEADING_WINDOW_S: f64 = 60.0;

impl HeadingHistory {
    pub fn clear(&mut self) {
        self.items.clear();
    }

    pub fn push(&mut self, t: f64, heading: f64) {
        self.items.push_back((t, heading));
        while self
            .items
            .front()
            .is_some_and(|(t0, _)| t - t0 > HEADING_WINDOW_S)
        {
            self.items.pop_front();
        }
    }

    /// Spread (standard deviation) of the headings in the window around their mean [rad].
    pub fn spread(&self) -> f64 {
        let n = self.items.len();
        if n < 3 {
            return 0.0;
        }
        let h0 = self.items[0].1;
        let d: Vec<f64> = self.items.iter().map(|(_, h)| wrap_pi(h - h0)).collect();
        let m = d.iter().sum::<f64>() / n as f64;
        (d.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64).sqrt()
    }

    /// Heading change over the window divided by its length [rad/s] (0 until 2 entries).
    pub fn rate(&self) -> f64 {
        match (self.items.front(), self.items.back()) {
            (Some((t0, h0)), Some((t1, h1))) if t1 > t0 => wrap_pi(h1 - h0) / (t1 - t0),
            _ => 0.0,
        }
    }
}

/// Strapdown attitude update on a fixed site: q ← q(−ζ) ∘ q ∘ q(φ), with the two-sample
/// coning term φ = Δθ_k + Δθ_{k−1} × Δθ_k / 12 and ζ = ω_ie^n dt (`ALGORITHMS.md`).
/// Returns the specific-force velocity increment in the navigation frame (rotation and
/// sculling compensated), computed with the attitude before the update.
pub(crate) fn propagate(
    q: &mut UnitQuaternion<f64>,
    w_ie: &Vector3<f64>,
    th: &Vector3<f64>,
    v: &Vector3<f64>,
    prev_th: &Vector3<f64>,
    prev_v: &Vector3<f64>,
    dt: f64,
) -> Vector3<f64> {
    let zeta = w_ie * dt;
    let dv_b = v + 0.5 * th.cross(v) + (prev_th.cross(v) + prev_v.cross(th)) / 12.0;
    let c_dv = *q * dv_b;
    let dv_n = c_dv - 0.5 * zeta.cross(&c_dv);
    let phi = th + prev_th.cross(th) / 12.0;
    *q = rotation_vector_to_quat(&(-zeta)) * *q * rotation_vector_to_quat(&phi);
    dv_n
}

/// Decay of an initial error through the third-order loop with a triple-ish pole at ω:
/// e^{−ωt}(1 + ωt + (ωt)²/2).
pub(crate) fn loop_decay(omega: f64, t: f64) -> f64 {
    let x = omega * t.max(0.0);
    (-x).exp() * (1.0 + x + 0.5 * x * x)
}

/// The heading limitation at latitude `lat` [rad]: refused near the poles, degraded at high
/// latitude (`REFUSED_LATITUDE`, `DEGRADED_LATITUDE`).
pub(crate) fn heading_limitation(lat: f64) -> Option<HeadingLimitation> {
    if lat.abs() >= REFUSED_LATITUDE {
        Some(HeadingLimitation::NearPole(lat))
    } else if lat.abs() > DEGRADED_LATITUDE {
        Some(HeadingLimitation::HighLatitude(lat))
    } else {
        None
    }
}

/// Σ and Σ² of the 1-s block horizontal rates in the computed frame and their count, during
/// fine leveling (the rocking term of the analytic heading).
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct RateBlocks {
    sum: Vector2<f64>,
    sum2: Vector2<f64>,
    n: f64,
}

impl RateBlocks {
    /// Adds the mean rate `dtheta / t` of a block, turned into the computed frame by `q`.
    pub fn add(&mut self, q: &UnitQuaternion<f64>, dtheta: &Vector3<f64>, t: f64) {
        let r = q * (dtheta / t);
        let r = Vector2::new(r.x, r.y);
        self.sum += r;
        self.sum2 += r.component_mul(&r);
        self.n += 1.0;
    }

    /// Angular amplitude of the rocking [rad]: the spread of the 1-s block rates times one
    /// block. Rocking is followed by the gyros, so it only disturbs the analytic heading,
    /// whose mean rate it biases by at most its net angle over the averaging time.
    pub fn rocking_amplitude(&self) -> f64 {
        let (s, s2, n) = (self.sum, self.sum2, self.n);
        if n > 2.0 {
            let var = ((s2 / n) - (s / n).component_mul(&(s / n))).max();
            var.max(0.0).sqrt() * crate::detector::BLOCK_S
        } else {
            0.0
        }
    }
}

/// Estimator state saved at the last two block boundaries, for the roll-back when motion is
/// detected, with the attitude corrections applied since each.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub(crate) struct Rollback<S> {
    snaps: [S; 2],
    applied: [Vector3<f64>; 2],
}

impl<S: Copy> Rollback<S> {
    /// Both snapshots `s`, nothing applied since.
    pub fn new(s: S) -> Self {
        Rollback {
            snaps: [s; 2],
            applied: [Vector3::zeros(); 2],
        }
    }

    /// Rotation δ applied to the attitude as C ← (I − [δ×]) C (adds δ to φ), recorded.
    pub fn apply(&mut self, q: &mut UnitQuaternion<f64>, delta: Vector3<f64>) {
        *q = rotation_vector_to_quat(&(-delta)) * *q;
        for a in &mut self.applied {
            *a += delta;
        }
    }

    /// At a block boundary: the older snapshot is dropped, the current becomes the older and
    /// `current` the current.
    pub fn roll(&mut self, current: S) {
        self.snaps[0] = self.snaps[1];
        self.applied[0] = self.applied[1];
        self.snaps[1] = current;
        self.applied[1] = Vector3::zeros();
    }

    /// Undoes on `q` what was applied since the older snapshot (the motion began after it)
    /// and returns that snapshot.
    pub fn roll_back(&self, q: &mut UnitQuaternion<f64>) -> S {
        *q = rotation_vector_to_quat(&self.applied[0]) * *q;
        self.snaps[0]
    }
}

/// What a commanded phase change does (the same protocol for every aligner).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum PhaseChange {
    /// Back to coarse leveling: start again.
    Restart,
    /// Coarse → fine leveling.
    StartFine,
    /// Fine leveling → gyrocompassing.
    StartGyrocompass,
    /// Already in the phase.
    Stay,
}

/// The change from phase `from` to `to`, or the order error.
pub(crate) fn phase_change(from: Phase, to: Phase) -> Result<PhaseChange, PhaseError> {
    match (from, to) {
        (_, Phase::CoarseLeveling) => Ok(PhaseChange::Restart),
        (Phase::CoarseLeveling, Phase::FineLeveling) => Ok(PhaseChange::StartFine),
        (Phase::FineLeveling, Phase::Gyrocompassing) => Ok(PhaseChange::StartGyrocompass),
        (a, b) if a == b => Ok(PhaseChange::Stay),
        (from, to) => Err(PhaseError::Order { from, to }),
    }
}

/// The per-sample bookkeeping every aligner's step starts with: the time, the time in the
/// phase, the noise estimate and the 1-s block sums take the sample. Returns its (Δθ, Δv), or
/// `None` (nothing taken) for a sample without a usable interval, which carries no
/// information.
pub(crate) fn take_sample(
    s: &ImuRecord,
    t: &mut f64,
    t_phase: &mut f64,
    noise: &mut NoiseEstimator,
    block: &mut Block,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let dt = s.dt;
    if !(dt.is_finite() && dt > 0.0) {
        return None;
    }
    let th = Vector3::from(s.dtheta);
    let dv = Vector3::from(s.dv);
    *t = s.t();
    *t_phase += dt;
    noise.add(&th, &dv, dt);
    block.dv += dv;
    block.dtheta += th;
    block.t += dt;
    Some((th, dv))
}

/// A coarse-leveling step: the sample joins the sums unless motion was detected, and the
/// attitude `q` is the coarse attitude of the sums so far.
pub(crate) fn coarse_step(
    coarse: &mut CoarseSums,
    q: &mut UnitQuaternion<f64>,
    moving: bool,
    s: &ImuRecord,
) {
    if !moving {
        coarse.add(s);
    }
    if let Some(e) = coarse.attitude() {
        *q = e.to_quat();
    }
}
