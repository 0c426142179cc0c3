//! The Kalman-filter aligner (launch-file name `"kalman"`): the same phases and protocol as
//! the loop aligner, with the leveling and azimuth loops replaced by an error-state filter on
//! the stationary base.
//!
//! Error model (as in `loops.rs`): C_c = (I − [φ×]) C_t, φ in ENU, φ_U = computed − true
//! heading; ∇ the horizontal accelerometer error and ε the gyro error, both in the navigation
//! frame. With w = ω_ie^n = (0, U cos φ, U sin φ) the stationary error dynamics are
//!
//! φ̇ = −w × φ − ε,  δv̇_E = −g φ_N + ∇_E,  δv̇_N = g φ_E + ∇_N,  ∇̇ = 0,  ε̇ = 0,
//!
//! and the measurement is zero velocity, z = v_c (the computed horizontal velocity, the
//! integral of the computed horizontal specific force), every [`UPDATE_S`]. The filter is
//! closed-loop: after each update the estimated φ is rotated out of the attitude, δv out of
//! the velocity, and ∇, ε are added to the bias estimates that compensate every later sample,
//! so the state estimate is zero between updates and only P is propagated.
//!
//! Fine leveling uses the tilt part of the model: the heading from coarse leveling can be tens
//! of degrees off (29° on the laser-gyro recording), too far for a linear heading state, so the
//! whole horizontal rate error — Earth rate seen through the heading error plus gyro drift — is
//! carried by the two horizontal "ε" states as a constant disturbance (the Kalman counterpart
//! of the loops' integrals), and φ_U, ε_U are inactive. At fine leveling → gyrocompassing the
//! analytic heading is taken (mean horizontal gyro rate in the leveled frame, as the loop
//! aligner does), and the full ten-state filter starts with the prior that follows from how the
//! analytic heading was made: φ_U = tan φ · φ_N − ε_E/(U cos φ) + n (`n` the gyro noise and
//! rocking of the averaging), so P carries the correlation between the heading and the
//! unobservable east drift, and the heading 1σ from P tends to the honest floor δω_E/(U cos φ)
//! instead of double-counting the data the analytic heading came from.
//!
//! Coarse leveling works the same way: roll and pitch zero the mean specific force, so the
//! fine-leveling prior is φ_E = −∇_N/g + n_E, φ_N = ∇_E/g + n_N with ∇ of the configured
//! accelerometer 1σ; the tilt 1σ then tends to δa/g.
//!
//! Process noise: the configured gyro noise density on φ (rocking is measured by the gyros and
//! quantization does not accumulate, so the data's sample-to-sample noise is not used there);
//! on δv the configured accelerometer density or, if larger, the noise of consecutive 1-s mean
//! specific forces (rocking and vibration that reach the velocity); slow random walks on the
//! biases of the configured 1σ per hour.

use ins_imu::ImuRecord;
use ins_navmath::earth::{EARTH_RATE, Ellipsoid, earth_rate_n};
use ins_navmath::rotation::Euler;
use nalgebra::{Matrix2, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};

use crate::common::{
    CoarseSums, HEADING_WINDOW_S, HeadingHistory, NoiseEstimator, PhaseChange, RateBlocks,
    Rollback, coarse_step, heading_limitation, phase_change, propagate, take_sample,
};
use crate::detector::{Block, Detector};
use crate::loops::loop_gains;
use crate::{
    AlignmentConfig, AlignmentReport, FineAligner, HeadingLimitation, MotionReason, Phase,
    PhaseError, Site,
};

/// Number of filter states: φ_E, φ_N, φ_U, δv_E, δv_N, ∇_E, ∇_N, ε_E, ε_N, ε_U.
const N: usize = 10;
type Mat = SMatrix<f64, N, N>;
type Vect = SVector<f64, N>;

const PHI_E: usize = 0;
const PHI_N: usize = 1;
const PHI_U: usize = 2;
const V_E: usize = 3;
const V_N: usize = 4;
const BA_E: usize = 5;
const BA_N: usize = 6;
const BG_E: usize = 7;
const BG_N: usize = 8;
const BG_U: usize = 9;

/// Interval of the zero-velocity measurement [s] (10 Hz).
const UPDATE_S: f64 = 0.1;
/// 1σ of the zero-velocity measurement [m/s]: the residual true velocity of a parked vehicle.
const ZUPT_SIGMA: f64 = 1e-3;
/// Tilt 1σ of coarse leveling beyond its white-noise part [rad] (0.02°: the rocking that a
/// 10-s mean does not remove). With the correlated prior it sets only the first seconds.
const COARSE_TILT_MARGIN: f64 = 0.02 * std::f64::consts::PI / 180.0;
/// Largest 1-s residual horizontal specific force for fine leveling to count as settled
/// [m/s²] (as the loop aligner).
const FINE_RESIDUAL_MAX: f64 = 0.05;
/// Gyrocompassing has converged when the heading 1σ changed by less than this fraction over
/// the last window (and the heading by less than its 1σ).
const SIGMA_SETTLED: f64 = 0.05;
/// Fine leveling feeds the velocity-noise estimate after this much time [s] (the leveling
/// transient is over).
const NOISE_START_S: f64 = 10.0;
/// Blocks needed before the 1-s velocity-noise estimate is used.
const NOISE_MIN_BLOCKS: f64 = 5.0;
/// Bias random walk: the configured 1σ per this time [s].
const BIAS_WANDER_S: f64 = 3600.0;

/// Filter state saved at a block boundary, for the roll-back when motion is detected.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
struct Snapshot {
    p: Mat,
    v: Vector2<f64>,
    ba: Vector2<f64>,
    bg: Vector3<f64>,
    leak: Vector2<f64>,
}

/// The Kalman-filter aligner (launch-file name `"kalman"`); see the module docs.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct KalmanAligner {
    site: Site,
    cfg: AlignmentConfig,
    g: f64,
    w_ie: Vector3<f64>,
    /// U cos φ.
    omega_n: f64,
    phase: Phase,
    t: f64,
    t_phase: f64,
    coarse: CoarseSums,
    q: UnitQuaternion<f64>,
    prev: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Covariance of the error state.
    p: Mat,
    /// Computed horizontal velocity (E, N) [m/s].
    v: Vector2<f64>,
    /// Accelerometer error estimate, navigation frame (E, N) [m/s²].
    ba: Vector2<f64>,
    /// Gyro error estimate, navigation frame [rad/s] (in fine leveling: the horizontal rate
    /// disturbance, Earth rate through the heading error included).
    bg: Vector3<f64>,
    /// Time since the last measurement update [s].
    t_update: f64,
    /// Leaky integral of the compensated horizontal specific force (motion check) [m/s].
    leak: Vector2<f64>,
    /// Heading state active (gyrocompassing started and not refused).
    heading_active: bool,
    /// Σ C Δθ and its time during fine leveling (analytic heading).
    s_rate: Vector3<f64>,
    s_t: f64,
    /// Σ and Σ² of the 1-s block horizontal rates in the computed frame (rocking term).
    rate_blocks: RateBlocks,
    block: Block,
    detector: Detector,
    motion: Option<MotionReason>,
    /// Snapshots; what is applied since includes the φ feedback and gyro compensation.
    snaps: Rollback<Snapshot>,
    history: HeadingHistory,
    sigma_history: HeadingHistory,
    noise: NoiseEstimator,
    residual: f64,
    /// Previous 1-s mean compensated horizontal specific force, and the sums of squared
    /// differences of consecutive means and their count (velocity noise at the 1-s scale).
    prev_block_f: Option<Vector2<f64>>,
    block_diff: (f64, f64),
    /// Heading 1σ of the coarse analytic heading (reported during fine leveling).
    heading_sigma_start: f64,
    limitation: Option<HeadingLimitation>,
}

impl KalmanAligner {
    /// A new aligner in coarse leveling.
    pub fn new(site: Site, cfg: AlignmentConfig) -> Self {
        let lat = site.latitude;
        let limitation = heading_limitation(lat);
        let p = Mat::zeros();
        Self {
            site,
            cfg,
            g: Ellipsoid::WGS84.normal_gravity(lat, site.height),
            w_ie: earth_rate_n(lat),
            omega_n: EARTH_RATE * lat.cos(),
            phase: Phase::CoarseLeveling,
            t: 0.0,
            t_phase: 0.0,
            coarse: CoarseSums::default(),
            q: UnitQuaternion::identity(),
            prev: None,
            p,
            v: Vector2::zeros(),
            ba: Vector2::zeros(),
            bg: Vector3::zeros(),
            t_update: 0.0,
            leak: Vector2::zeros(),
            heading_active: false,
            s_rate: Vector3::zeros(),
            s_t: 0.0,
            rate_blocks: RateBlocks::default(),
            block: Block::default(),
            detector: Detector::default(),
            motion: None,
            snaps: Rollback::new(Self::snapshot_of(&p)),
            history: HeadingHistory::default(),
            sigma_history: HeadingHistory::default(),
            noise: NoiseEstimator::default(),
            residual: 0.0,
            prev_block_f: None,
            block_diff: (0.0, 0.0),
            heading_sigma_start: std::f64::consts::PI,
            limitation,
        }
    }

    fn snapshot_of(p: &Mat) -> Snapshot {
        Snapshot {
            p: *p,
            v: Vector2::zeros(),
            ba: Vector2::zeros(),
            bg: Vector3::zeros(),
            leak: Vector2::zeros(),
        }
    }

    /// The site this aligner was built for.
    pub fn site(&self) -> &Site {
        &self.site
    }

    /// The configuration this aligner was built with.
    pub fn config(&self) -> &AlignmentConfig {
        &self.cfg
    }

    /// Current attitude estimate q_b^n.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.q
    }

    /// Estimated accelerometer (E, N) [m/s²] and gyro (E, N, U) [rad/s] errors in the
    /// navigation frame. During fine leveling the gyro part is the whole horizontal rate
    /// disturbance (Earth rate seen through the heading error included).
    pub fn bias_estimates(&self) -> (Vector2<f64>, Vector3<f64>) {
        (self.ba, self.bg)
    }

    fn refused(&self) -> bool {
        matches!(self.limitation, Some(HeadingLimitation::NearPole(_)))
    }

    fn accel_var(&self) -> f64 {
        self.cfg.accel_bias_sigma * self.cfg.accel_bias_sigma
    }

    fn gyro_var(&self) -> f64 {
        self.cfg.gyro_bias_sigma * self.cfg.gyro_bias_sigma
    }

    /// Angular amplitude of the rocking [rad] ([`RateBlocks::rocking_amplitude`]).
    fn rocking_amplitude(&self) -> f64 {
        self.rate_blocks.rocking_amplitude()
    }

    /// Variance of the analytic heading from noise and rocking over `t` s (no bias part).
    fn analytic_noise_var(&self, t: f64) -> f64 {
        let t = t.max(1e-3);
        let noise = self.noise.arw() / t.sqrt();
        let rock = self.rocking_amplitude() / t;
        (noise * noise + rock * rock) / (self.omega_n * self.omega_n)
    }

    /// 1σ of the analytic heading over `t` s, bias floor included (coarse leveling).
    fn analytic_heading_sigma(&self, t: f64) -> f64 {
        let a = self.cfg.gyro_bias_sigma / self.omega_n;
        let b = self.site.latitude.tan() * self.cfg.accel_bias_sigma / self.g;
        (a * a + b * b + self.analytic_noise_var(t))
            .sqrt()
            .min(std::f64::consts::PI)
    }

    fn coarse_tilt_var(&self) -> f64 {
        let vrw = self.noise.vrw() / self.g;
        vrw * vrw / self.coarse.t.max(1e-3)
    }

    /// 1σ of roll and pitch: the tilt covariance projected on the body forward and right axes.
    fn tilt_sigmas(&self, heading: f64) -> [f64; 2] {
        if self.phase == Phase::CoarseLeveling {
            let floor = self.cfg.accel_bias_sigma / self.g;
            let s = (floor * floor + self.coarse_tilt_var()).sqrt();
            return [s, s];
        }
        let c = Matrix2::new(
            self.p[(PHI_E, PHI_E)],
            self.p[(PHI_E, PHI_N)],
            self.p[(PHI_N, PHI_E)],
            self.p[(PHI_N, PHI_N)],
        );
        let (s, co) = heading.sin_cos();
        let forward = Vector2::new(s, co);
        let right = Vector2::new(co, -s);
        let var = |u: &Vector2<f64>| (u.transpose() * c * u)[(0, 0)].max(0.0).sqrt();
        [var(&forward), var(&right)]
    }

    fn heading_sigma(&self) -> f64 {
        if self.refused() {
            return std::f64::consts::PI;
        }
        match self.phase {
            Phase::CoarseLeveling => self.analytic_heading_sigma(self.coarse.t),
            Phase::FineLeveling => self.heading_sigma_start,
            Phase::Gyrocompassing | Phase::GnssHeading => self.p[(PHI_U, PHI_U)]
                .max(0.0)
                .sqrt()
                .min(std::f64::consts::PI),
        }
    }

    fn report(&self, converged: bool) -> AlignmentReport {
        let euler = Euler::from_quat(&self.q);
        let [roll, pitch] = self.tilt_sigmas(euler.heading);
        AlignmentReport {
            t: self.t,
            phase: self.phase,
            attitude: self.q,
            euler,
            sigma: [roll, pitch, self.heading_sigma()],
            residual_accel: self.residual,
            heading_rate: self.history.rate(),
            time_in_phase: self.t_phase,
            converged,
            motion: self.motion,
            heading_limitation: self.limitation,
            nav: None,
            sensor_bias: [0.0; 6],
        }
    }

    fn converged(&self) -> bool {
        if self.motion.is_some() {
            return false;
        }
        match self.phase {
            Phase::CoarseLeveling => self.coarse.t >= self.cfg.coarse_time_s,
            Phase::FineLeveling => {
                self.t_phase >= self.cfg.fine_time_s && self.residual < FINE_RESIDUAL_MAX
            }
            Phase::Gyrocompassing | Phase::GnssHeading => {
                let sigma = self.heading_sigma();
                let sigma_change = self.sigma_history.rate().abs() * HEADING_WINDOW_S;
                !self.refused()
                    && self.t_phase >= HEADING_WINDOW_S
                    && self.history.rate().abs() * HEADING_WINDOW_S <= sigma
                    && sigma_change <= SIGMA_SETTLED * sigma
            }
        }
    }

    /// Rotation δ applied as C ← (I − [δ×]) C (adds δ to φ).
    fn apply_correction(&mut self, delta: Vector3<f64>) {
        self.snaps.apply(&mut self.q, delta);
    }

    fn current_snapshot(&self) -> Snapshot {
        Snapshot {
            p: self.p,
            v: self.v,
            ba: self.ba,
            bg: self.bg,
            leak: self.leak,
        }
    }

    fn end_block(&mut self) {
        let b = std::mem::take(&mut self.block);
        if self.motion.is_none()
            && let Some(reason) = self.detector.check(&b, self.g, &self.cfg.motion)
        {
            self.declare_motion(reason);
        }
        if self.phase != Phase::CoarseLeveling {
            let fh = Vector2::new(b.f_n.x, b.f_n.y) / b.t;
            self.residual = fh.norm();
            let settled = self.phase == Phase::Gyrocompassing || self.t_phase >= NOISE_START_S;
            if settled && self.motion.is_none() {
                if let Some(prev) = self.prev_block_f {
                    // var(f̄_k − f̄_{k−1}) = 2N²/T per axis for white noise of density N.
                    self.block_diff.0 += (fh - prev).norm_squared() * b.t / 4.0;
                    self.block_diff.1 += 1.0;
                }
                self.prev_block_f = Some(fh);
            }
        }
        self.history.push(self.t, Euler::from_quat(&self.q).heading);
        if self.phase == Phase::Gyrocompassing {
            self.sigma_history.push(self.t, self.heading_sigma());
        }
        self.snaps.roll(self.current_snapshot());
    }

    fn declare_motion(&mut self, reason: MotionReason) {
        self.motion = Some(reason);
        // Undo what the filter absorbed since the older snapshot (the motion began after it).
        let s = self.snaps.roll_back(&mut self.q);
        self.p = s.p;
        self.v = s.v;
        self.ba = s.ba;
        self.bg = s.bg;
        self.leak = s.leak;
        self.t_update = 0.0;
    }

    fn start_fine(&mut self) -> Result<(), PhaseError> {
        let e = self
            .coarse
            .attitude()
            .filter(|_| self.coarse.t > 0.0)
            .ok_or(PhaseError::NoCoarseData {
                needed_s: self.cfg.coarse_time_s,
            })?;
        let e = if self.refused() {
            Euler::new(e.roll, e.pitch, 0.0)
        } else {
            e
        };
        self.heading_sigma_start = self.analytic_heading_sigma(self.coarse.t);
        self.q = e.to_quat();
        // Correlated prior: φ_E = −∇_N/g + n_E, φ_N = ∇_E/g + n_N.
        let g = self.g;
        let sa = self.accel_var();
        let n2 = self.coarse_tilt_var() + COARSE_TILT_MARGIN * COARSE_TILT_MARGIN;
        let mut p = Mat::zeros();
        p[(BA_E, BA_E)] = sa;
        p[(BA_N, BA_N)] = sa;
        p[(PHI_E, PHI_E)] = sa / (g * g) + n2;
        p[(PHI_N, PHI_N)] = sa / (g * g) + n2;
        p[(PHI_E, BA_N)] = -sa / g;
        p[(BA_N, PHI_E)] = -sa / g;
        p[(PHI_N, BA_E)] = sa / g;
        p[(BA_E, PHI_N)] = sa / g;
        p[(V_E, V_E)] = ZUPT_SIGMA * ZUPT_SIGMA;
        p[(V_N, V_N)] = ZUPT_SIGMA * ZUPT_SIGMA;
        // Horizontal rate disturbance: the Earth rate through any heading error, plus drift.
        let sd = EARTH_RATE * EARTH_RATE + self.gyro_var();
        p[(BG_E, BG_E)] = sd;
        p[(BG_N, BG_N)] = sd;
        self.p = p;
        self.v = Vector2::zeros();
        self.ba = Vector2::zeros();
        self.bg = Vector3::zeros();
        self.leak = Vector2::zeros();
        self.t_update = 0.0;
        self.heading_active = false;
        self.s_rate = Vector3::zeros();
        self.s_t = 0.0;
        self.rate_blocks = RateBlocks::default();
        self.prev_block_f = None;
        self.block_diff = (0.0, 0.0);
        self.snaps = Rollback::new(self.current_snapshot());
        self.phase = Phase::FineLeveling;
        Ok(())
    }

    fn start_gyrocompass(&mut self) {
        if !self.refused() && self.s_t > 0.0 {
            let dpsi = self.s_rate.x.atan2(self.s_rate.y);
            // C ← Rz(δψ) C turns the computed heading by −δψ and every navigation-frame vector
            // by Rz(δψ).
            self.q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dpsi) * self.q;
            let (s, c) = dpsi.sin_cos();
            let r = Matrix2::new(c, -s, s, c);
            let mut a = Mat::identity();
            for i in [PHI_E, V_E, BA_E] {
                a.fixed_view_mut::<2, 2>(i, i).copy_from(&r);
            }
            let mut p = a * self.p * a.transpose();
            self.v = r * self.v;
            self.ba = r * self.ba;
            // The fine-leveling disturbance is mostly Earth rate through the old heading
            // error: dropped (marginalized), the gyro errors start from their prior.
            self.bg = Vector3::zeros();
            for k in [PHI_U, BG_E, BG_N, BG_U] {
                p.row_mut(k).fill(0.0);
                p.column_mut(k).fill(0.0);
            }
            let sg = self.gyro_var();
            p[(BG_E, BG_E)] = sg;
            p[(BG_N, BG_N)] = sg;
            p[(BG_U, BG_U)] = sg;
            // φ_U = tan φ · φ_N − ε_E/(U cos φ) + n.
            let tl = self.site.latitude.tan();
            let w = self.omega_n;
            let mut col = p.column(PHI_N) * tl;
            col[BG_E] = -sg / w;
            col[PHI_U] =
                tl * tl * p[(PHI_N, PHI_N)] + sg / (w * w) + self.analytic_noise_var(self.s_t);
            p.set_column(PHI_U, &col);
            p.set_row(PHI_U, &col.transpose());
            self.p = p;
            self.heading_active = true;
        }
        self.snaps = Rollback::new(self.current_snapshot());
        self.history.clear();
        self.sigma_history.clear();
        self.phase = Phase::Gyrocompassing;
    }

    fn restart(&mut self) {
        *self = KalmanAligner::new(self.site, self.cfg);
    }

    /// Continuous dynamics matrix F of the error state.
    fn dynamics(&self) -> Mat {
        let (g, uc, us) = (self.g, self.w_ie.y, self.w_ie.z);
        let mut f = Mat::zeros();
        f[(PHI_E, PHI_N)] = us;
        f[(PHI_E, BG_E)] = -1.0;
        f[(PHI_N, PHI_E)] = -us;
        f[(PHI_N, BG_N)] = -1.0;
        if self.heading_active {
            f[(PHI_E, PHI_U)] = -uc;
            f[(PHI_U, PHI_E)] = uc;
            f[(PHI_U, BG_U)] = -1.0;
        }
        f[(V_E, PHI_N)] = -g;
        f[(V_E, BA_E)] = 1.0;
        f[(V_N, PHI_E)] = g;
        f[(V_N, BA_N)] = 1.0;
        f
    }

    /// Velocity process-noise density [m/s/√s]: the configured accelerometer noise, or the
    /// noise of the 1-s mean specific force if larger (rocking, vibration). Until enough blocks
    /// are in, the sample-to-sample estimate (which also holds quantization and vibration
    /// above 1 Hz, so errs on the large side).
    fn velocity_noise(&self) -> f64 {
        let (sum, n) = self.block_diff;
        let measured = if n >= NOISE_MIN_BLOCKS {
            (sum / n).sqrt()
        } else {
            self.noise.vrw()
        };
        measured.max(self.cfg.accel_noise_density)
    }

    /// Continuous process-noise densities (diagonal).
    fn process_noise(&self) -> Vect {
        let arw = self.cfg.gyro_noise_density;
        let vrw = self.velocity_noise();
        let qa = self.accel_var() / BIAS_WANDER_S;
        let qg = self.gyro_var() / BIAS_WANDER_S;
        let mut q = Vect::zeros();
        q[PHI_E] = arw * arw;
        q[PHI_N] = arw * arw;
        q[V_E] = vrw * vrw;
        q[V_N] = vrw * vrw;
        q[BA_E] = qa;
        q[BA_N] = qa;
        q[BG_E] = qg;
        q[BG_N] = qg;
        if self.heading_active {
            q[PHI_U] = arw * arw;
            q[BG_U] = qg;
        }
        q
    }

    /// Propagates P over `tau` s.
    fn predict(&mut self, tau: f64) {
        let ft = self.dynamics() * tau;
        let phi = Mat::identity() + ft + ft * ft * 0.5;
        let qc = Mat::from_diagonal(&self.process_noise());
        let qd = (phi * qc * phi.transpose() + qc) * (0.5 * tau);
        let p = phi * self.p * phi.transpose() + qd;
        self.p = (p + p.transpose()) * 0.5;
    }

    /// Zero-velocity update and feedback.
    fn update(&mut self) {
        let r = ZUPT_SIGMA * ZUPT_SIGMA;
        let mut h = SMatrix::<f64, 2, N>::zeros();
        h[(0, V_E)] = 1.0;
        h[(1, V_N)] = 1.0;
        let s = h * self.p * h.transpose() + Matrix2::identity() * r;
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = self.p * h.transpose() * s_inv;
        let x = k * self.v;
        let ikh = Mat::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        self.p = (p + p.transpose()) * 0.5;
        // Feedback: rotate φ out, remove δv, add the bias errors to the estimates.
        self.apply_correction(-Vector3::new(x[PHI_E], x[PHI_N], x[PHI_U]));
        self.v -= Vector2::new(x[V_E], x[V_N]);
        self.ba += Vector2::new(x[BA_E], x[BA_N]);
        self.bg += Vector3::new(x[BG_E], x[BG_N], x[BG_U]);
    }
}

impl FineAligner for KalmanAligner {
    fn name(&self) -> &'static str {
        "kalman"
    }

    fn step(&mut self, s: &ImuRecord) -> AlignmentReport {
        let Some((th, dv)) = take_sample(
            s,
            &mut self.t,
            &mut self.t_phase,
            &mut self.noise,
            &mut self.block,
        ) else {
            // A sample without a usable interval carries no information; report unchanged.
            return self.report(self.converged());
        };
        let dt = s.dt;
        match self.phase {
            Phase::CoarseLeveling => {
                coarse_step(&mut self.coarse, &mut self.q, self.motion.is_some(), s);
            }
            Phase::FineLeveling | Phase::Gyrocompassing | Phase::GnssHeading => {
                let (pth, pv) = self.prev.unwrap_or((th, dv));
                let q_before = self.q;
                let dv_n = propagate(&mut self.q, &self.w_ie, &th, &dv, &pth, &pv, dt);
                // Gyro compensation: φ̇ has −ε; adding ε̂ dt to φ removes the estimate.
                self.apply_correction(self.bg * dt);
                let f_n = dv_n / dt - Vector3::new(0.0, 0.0, self.g);
                let f_h = Vector2::new(f_n.x, f_n.y) - self.ba;
                self.block.f_n += Vector3::new(f_h.x, f_h.y, f_n.z) * dt;
                if self.phase == Phase::FineLeveling {
                    self.s_rate += q_before * th;
                    self.s_t += dt;
                }
                self.v += f_h * dt;
                let (k1, _, _) = loop_gains(self.cfg.leveling_bandwidth, self.cfg.damping);
                self.leak += (f_h - k1 * self.leak) * dt;
                self.t_update += dt;
                if self.t_update >= UPDATE_S - 1e-9 {
                    self.predict(self.t_update);
                    self.t_update = 0.0;
                    if self.motion.is_none() {
                        self.update();
                    }
                }
                if self.motion.is_none() && self.leak.norm() > self.cfg.motion.velocity {
                    self.declare_motion(MotionReason::Velocity(self.leak.norm()));
                }
            }
        }
        self.prev = Some((th, dv));
        if self.block.full() {
            if self.phase == Phase::FineLeveling {
                self.rate_blocks
                    .add(&self.q, &self.block.dtheta, self.block.t);
            }
            self.end_block();
        }
        self.report(self.converged())
    }

    fn command_phase(&mut self, phase: Phase) -> Result<(), PhaseError> {
        match phase_change(self.phase, phase)? {
            PhaseChange::Restart => self.restart(),
            PhaseChange::StartFine => {
                self.start_fine()?;
                self.t_phase = 0.0;
            }
            PhaseChange::StartGyrocompass => {
                self.start_gyrocompass();
                self.t_phase = 0.0;
            }
            PhaseChange::Stay => {}
        }
        Ok(())
    }

    fn phase(&self) -> Phase {
        self.phase
    }
}
