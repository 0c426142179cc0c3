//! The loop-based aligner of lectures 19–20.
//!
//! Error model of the computed frame, C_c = (I − [φ×]) C_t (φ in ENU; φ_U = computed − true
//! heading), stationary: f_E = −g φ_N + ∇_E, f_N = g φ_E + ∇_N, and
//! φ̇_E = −U cos φ · φ_U + U sin φ · φ_N − ε_E, φ̇_N = −U sin φ · φ_E − ε_N, φ̇_U = U cos φ · φ_E − ε_U.
//! A correction rotation δ applied as C ← (I − [δ×]) C adds δ to φ.
//!
//! Leveling, per horizontal channel (north channel shown, the east one is its mirror):
//! v̇_N = f_N − k₁ v_N, ẇ_N = v_N, correction rate u_E = −(k₂ v_N + k₃ w_N)/g. The closed loop
//! has s³ + k₁ s² + k₂ s + k₃ = (s + ω)(s² + 2ζωs + ω²), so k₁ = (1 + 2ζ)ω, k₂ = (1 + 2ζ)ω²,
//! k₃ = ω³. The integral w removes the constant east-rate disturbance (Earth-rate coupling and
//! drift), leaving tilt = −∇/g: the limit δa/g.
//!
//! Gyrocompassing: the north channel's integral is replaced by the azimuth itself, whose error
//! enters φ̇_E through −U cos φ · φ_U: u_U = k₃ v_N / (g U cos φ) with the same polynomial.
//! Steady state: U cos φ · φ_U = −ε_E, the limit δω_E/(U cos φ). The loop starts from the
//! analytic heading: the mean horizontal angular rate seen in the leveled computed frame
//! during fine leveling is the Earth rate turned by the heading error, φ_U = atan2(S_E, S_N).

use ins_imu::ImuRecord;
use ins_navmath::earth::{EARTH_RATE, Ellipsoid, earth_rate_n};
use ins_navmath::rotation::Euler;
use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::common::{
    CoarseSums, HEADING_WINDOW_S, HeadingHistory, NoiseEstimator, PhaseChange, RateBlocks,
    Rollback, coarse_step, heading_limitation, loop_decay, phase_change, propagate, take_sample,
};
use crate::detector::{Block, Detector};
use crate::{
    AlignmentConfig, AlignmentReport, FineAligner, HeadingLimitation, MotionReason, Phase,
    PhaseError, Site,
};

/// Largest 1-s residual horizontal specific force for fine leveling to count as settled
/// [m/s²] (0.3° of tilt; rocking lever-arm accelerations stay below it).
const FINE_RESIDUAL_MAX: f64 = 0.05;

/// Loop gains (k₁, k₂, k₃) for natural frequency ω and damping ζ (see the module docs).
pub fn loop_gains(omega: f64, damping: f64) -> (f64, f64, f64) {
    let a = 1.0 + 2.0 * damping;
    (a * omega, a * omega * omega, omega * omega * omega)
}

/// Loop state saved at a block boundary, for the roll-back when motion is detected.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize)]
struct Snapshot {
    v: Vector2<f64>,
    w: Vector2<f64>,
}

/// The loop-based aligner (launch-file name `"loop"`).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct LoopAligner {
    site: Site,
    cfg: AlignmentConfig,
    g: f64,
    w_ie: Vector3<f64>,
    omega_n: f64,
    phase: Phase,
    t: f64,
    t_phase: f64,
    coarse: CoarseSums,
    q: UnitQuaternion<f64>,
    prev: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Loop velocities (E, N) and integrals (E, N).
    v: Vector2<f64>,
    w: Vector2<f64>,
    /// Σ C Δθ and its time during fine leveling (analytic heading).
    s_rate: Vector3<f64>,
    s_t: f64,
    /// Σ and Σ² of the 1-s block horizontal rates in the computed frame (rocking term).
    rate_blocks: RateBlocks,
    block: Block,
    detector: Detector,
    motion: Option<MotionReason>,
    snaps: Rollback<Snapshot>,
    history: HeadingHistory,
    noise: NoiseEstimator,
    residual: f64,
    /// Heading 1σ when the current attitude's heading was set.
    heading_sigma_start: f64,
    /// Tilt 1σ at the end of coarse leveling.
    tilt_sigma_start: f64,
    limitation: Option<HeadingLimitation>,
}

impl LoopAligner {
    /// A new aligner in coarse leveling.
    pub fn new(site: Site, cfg: AlignmentConfig) -> Self {
        let lat = site.latitude;
        let limitation = heading_limitation(lat);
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
            v: Vector2::zeros(),
            w: Vector2::zeros(),
            s_rate: Vector3::zeros(),
            s_t: 0.0,
            rate_blocks: RateBlocks::default(),
            block: Block::default(),
            detector: Detector::default(),
            motion: None,
            snaps: Rollback::new(Snapshot::default()),
            history: HeadingHistory::default(),
            noise: NoiseEstimator::default(),
            residual: 0.0,
            heading_sigma_start: std::f64::consts::PI,
            tilt_sigma_start: 0.0,
            limitation,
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

    fn tilt_sigma(&self) -> f64 {
        let floor = self.cfg.accel_bias_sigma / self.g;
        let vrw = self.noise.vrw() / self.g;
        let noise2 = match self.phase {
            Phase::CoarseLeveling => vrw * vrw / self.coarse.t.max(1e-3),
            _ => {
                let tr =
                    loop_decay(self.cfg.leveling_bandwidth, self.t_phase) * self.tilt_sigma_start;
                vrw * vrw * self.cfg.leveling_bandwidth / 2.0 + tr * tr
            }
        };
        (floor * floor + noise2).sqrt()
    }

    /// Floor of the heading 1σ from the constant biases (`ALGORITHMS.md` limits).
    fn heading_floor(&self) -> f64 {
        let a = self.cfg.gyro_bias_sigma / self.omega_n;
        let b = self.site.latitude.tan() * self.cfg.accel_bias_sigma / self.g;
        (a * a + b * b).sqrt()
    }

    /// Angular amplitude of the rocking [rad] ([`RateBlocks::rocking_amplitude`]).
    fn rocking_amplitude(&self) -> f64 {
        self.rate_blocks.rocking_amplitude()
    }

    fn analytic_heading_sigma(&self, t: f64) -> f64 {
        let t = t.max(1e-3);
        let floor = self.heading_floor();
        let noise = self.noise.arw() / t.sqrt();
        let rock = self.rocking_amplitude() / t;
        let n = (noise * noise + rock * rock).sqrt() / self.omega_n;
        (floor * floor + n * n).sqrt().min(std::f64::consts::PI)
    }

    fn heading_sigma(&self, heading_rate: f64) -> f64 {
        if matches!(self.limitation, Some(HeadingLimitation::NearPole(_))) {
            return std::f64::consts::PI;
        }
        match self.phase {
            Phase::CoarseLeveling => self.analytic_heading_sigma(self.coarse.t),
            Phase::FineLeveling => self.heading_sigma_start,
            Phase::Gyrocompassing | Phase::GnssHeading => {
                let wg = self.cfg.gyrocompass_bandwidth;
                let floor = self.heading_floor();
                // Noise and rocking seen in the loop output: the spread of the heading over
                // the last minute, doubled because the loop's correlation time (1/ω) is close
                // to the window.
                let n = 2.0 * self.history.spread();
                let tr = self.heading_sigma_start * loop_decay(wg, self.t_phase);
                let moving = heading_rate.abs() / wg;
                (floor * floor + n * n + tr * tr + moving * moving)
                    .sqrt()
                    .min(std::f64::consts::PI)
            }
        }
    }

    fn report(&self, converged: bool) -> AlignmentReport {
        let euler = Euler::from_quat(&self.q);
        let heading_rate = self.history.rate();
        let tilt = self.tilt_sigma();
        let hs = self.heading_sigma(heading_rate);
        AlignmentReport {
            t: self.t,
            phase: self.phase,
            attitude: self.q,
            euler,
            sigma: [tilt, tilt, hs],
            residual_accel: self.residual,
            heading_rate,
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
                let settle = 5.0 / self.cfg.gyrocompass_bandwidth;
                let rate = self.history.rate();
                self.limitation
                    .is_none_or(|l| !matches!(l, HeadingLimitation::NearPole(_)))
                    && self.t_phase >= settle
                    && rate.abs() * HEADING_WINDOW_S <= self.heading_sigma(rate)
            }
        }
    }

    fn apply_correction(&mut self, delta: Vector3<f64>) {
        self.snaps.apply(&mut self.q, delta);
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
        }
        self.history.push(self.t, Euler::from_quat(&self.q).heading);
        // Roll the snapshots: the older is dropped, the current becomes the older.
        self.snaps.roll(Snapshot {
            v: self.v,
            w: self.w,
        });
    }

    fn declare_motion(&mut self, reason: MotionReason) {
        self.motion = Some(reason);
        // Undo what the loops absorbed since the older snapshot (the motion began after it).
        let s = self.snaps.roll_back(&mut self.q);
        self.v = s.v;
        self.w = s.w;
    }

    fn start_fine(&mut self) -> Result<(), PhaseError> {
        let e = self
            .coarse
            .attitude()
            .filter(|_| self.coarse.t > 0.0)
            .ok_or(PhaseError::NoCoarseData {
                needed_s: self.cfg.coarse_time_s,
            })?;
        let e = if matches!(self.limitation, Some(HeadingLimitation::NearPole(_))) {
            Euler::new(e.roll, e.pitch, 0.0)
        } else {
            e
        };
        self.heading_sigma_start = self.analytic_heading_sigma(self.coarse.t);
        self.tilt_sigma_start = self.tilt_sigma();
        self.q = e.to_quat();
        self.v = Vector2::zeros();
        self.w = Vector2::zeros();
        self.s_rate = Vector3::zeros();
        self.s_t = 0.0;
        self.rate_blocks = RateBlocks::default();
        self.phase = Phase::FineLeveling;
        Ok(())
    }

    fn start_gyrocompass(&mut self) {
        let refused = matches!(self.limitation, Some(HeadingLimitation::NearPole(_)));
        if !refused && self.s_t > 0.0 {
            let dpsi = self.s_rate.x.atan2(self.s_rate.y);
            // C ← Rz(δψ) C turns the computed heading by −δψ.
            self.q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dpsi) * self.q;
            self.heading_sigma_start = self.analytic_heading_sigma(self.s_t);
        }
        // The analytic heading absorbed what the north-channel integral held; the east
        // channel re-settles at the leveling bandwidth.
        self.w = Vector2::zeros();
        self.history.clear();
        self.phase = Phase::Gyrocompassing;
    }

    fn restart(&mut self) {
        *self = LoopAligner::new(self.site, self.cfg);
    }

    fn loops(&mut self, f_n: &Vector3<f64>, dt: f64) {
        let g = self.g;
        let (k1, k2, k3) = loop_gains(self.cfg.leveling_bandwidth, self.cfg.damping);
        // East channel (drives φ_N).
        self.v.x += (f_n.x - k1 * self.v.x) * dt;
        self.w.x += self.v.x * dt;
        let u_n = (k2 * self.v.x + k3 * self.w.x) / g;
        let (u_e, u_u) = match self.phase {
            Phase::Gyrocompassing
                if !matches!(self.limitation, Some(HeadingLimitation::NearPole(_))) =>
            {
                let (g1, g2, g3) = loop_gains(self.cfg.gyrocompass_bandwidth, self.cfg.damping);
                self.v.y += (f_n.y - g1 * self.v.y) * dt;
                (-(g2 * self.v.y) / g, g3 * self.v.y / (g * self.omega_n))
            }
            _ => {
                self.v.y += (f_n.y - k1 * self.v.y) * dt;
                self.w.y += self.v.y * dt;
                (-(k2 * self.v.y + k3 * self.w.y) / g, 0.0)
            }
        };
        self.apply_correction(Vector3::new(u_e, u_n, u_u) * dt);
        if self.v.norm() > self.cfg.motion.velocity && self.motion.is_none() {
            self.declare_motion(MotionReason::Velocity(self.v.norm()));
        }
    }
}

impl FineAligner for LoopAligner {
    fn name(&self) -> &'static str {
        "loop"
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
                let f_n = dv_n / dt - Vector3::new(0.0, 0.0, self.g);
                self.block.f_n += f_n * dt;
                if self.phase == Phase::FineLeveling {
                    let w_n = q_before * th;
                    self.s_rate += w_n;
                    self.s_t += dt;
                }
                if self.motion.is_none() {
                    self.loops(&f_n, dt);
                }
            }
        }
        self.prev = Some((th, dv));
        if self.block.full() {
            if self.phase == Phase::FineLeveling {
                // Horizontal rate of the block in the computed frame, for the rocking term.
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
