//! The closed loop of a test: `ins_navmath::Strapdown` on the corrupted increments, the IMU
//! compensation, the `AidedFilter` and the feedback applied `feedback_lag` samples later,
//! as the stages do (timing contract in `ins_aiding::correction`).
//!
//! The strapdown's vertical channel runs free (pure inertial: it is given its own height as
//! the "aiding" every sample, so its damping loop sees a zero difference); the filter damps it
//! through the GNSS height, as in the multi-process system.

use std::collections::VecDeque;

use ins_aiding::{
    AidedFilter, Correction, Counters, Feedback, FilterConfig, ImuCompensation, Measurement,
    NavPoint, StationaryConfig, StationaryDetector, UpdateOutcome, ZeroRate, apply_to_nav_state,
    course_over_ground, state,
};
use ins_navmath::{Euler, InitialState, Strapdown, StrapdownConfig};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::sim::{
    Corruptor, DT, Grade, SensorErrors, Truth, TruthSample, gnss_fix, nav_error, normal3,
    with_error,
};

/// What a run simulates.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub grade: Grade,
    pub filter: FilterConfig,
    pub duration_s: f64,
    /// GNSS period [samples] (100: 1 Hz, 10: 10 Hz); 0: none.
    pub gnss_period: u64,
    pub sigma_p: f64,
    pub sigma_v: f64,
    /// GNSS outage [s, s).
    pub outage: Option<(f64, f64)>,
    /// Non-holonomic constraint period [samples].
    pub nhc_period: Option<u64>,
    /// ZUPT and ZARU every 10 samples while the stationary detector says so.
    pub zupt: bool,
    /// Sample at which the position fix is moved 50 σ north.
    pub outlier_at: Option<u64>,
    /// Simulate scale-factor errors.
    pub scale_errors: bool,
    /// Replace the initial heading by the course over ground of the first GNSS velocity.
    pub heading_from_motion: bool,
    pub seed: u64,
}

impl Scenario {
    /// GNSS at 1 Hz (σ 1 m, 0.05 m/s) with the filter tuned for the grade, lever arm
    /// (0.2, 1.0, 1.2) m, decimation 10, D = 64.
    pub fn gnss(grade: Grade, duration_s: f64, seed: u64) -> Self {
        let filter = FilterConfig {
            noise: grade.noise(),
            lever_arm_b: [0.2, 1.0, 1.2],
            decimation: 10,
            feedback_lag: 64,
            ..Default::default()
        };
        Scenario {
            grade,
            filter,
            duration_s,
            gnss_period: 100,
            sigma_p: 1.0,
            sigma_v: 0.05,
            outage: None,
            nhc_period: None,
            zupt: false,
            outlier_at: None,
            scale_errors: false,
            heading_from_motion: false,
            seed,
        }
    }
}

/// One record of the filter's solution against the truth (at every propagation).
#[derive(Debug, Clone, Copy)]
pub struct Record {
    pub t: f64,
    /// Error of the filter's solution (δr, δv, φ).
    pub err: Correction,
    /// σ of the 21 states.
    pub sigma: [f64; state::N],
    pub in_outage: bool,
}

/// What a run gives.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub records: Vec<Record>,
    pub counters: Counters,
    pub sensor_estimate: ImuCompensation,
    pub truth_errors: SensorErrors,
    pub initial_sigma: [f64; state::N],
    pub final_sigma: [f64; state::N],
    pub feedback: Vec<Feedback>,
    pub outlier: Option<UpdateOutcome>,
    pub stationary_samples: u64,
}

fn sigmas(af: &AidedFilter) -> [f64; state::N] {
    std::array::from_fn(|i| af.filter().sigma(i))
}

/// The running loop (Clone, so a test can fork it).
#[derive(Debug, Clone)]
pub struct Sim {
    pub scenario: Scenario,
    truth: &'static Truth,
    sd: Strapdown,
    comp: ImuCompensation,
    queue: VecDeque<Feedback>,
    pub af: AidedFilter,
    imu: Corruptor,
    gnss_rng: ChaCha8Rng,
    detector: StationaryDetector,
    /// Σ ω and count of the samples since the last ZARU (while stationary).
    zaru: (Vector3<f64>, u32),
    pub k: u64,
    n: u64,
    pub result: RunResult,
}

impl Sim {
    pub fn new(scenario: Scenario, truth: &'static Truth) -> Self {
        let noise = scenario.grade.noise();
        let mut rng = ChaCha8Rng::seed_from_u64(scenario.seed);
        let errors = SensorErrors::draw(&noise, scenario.scale_errors, scenario.seed ^ 0x5eed);
        let imu = Corruptor::new(errors, &noise, scenario.seed.wrapping_add(1));
        let i = scenario.filter.initial;
        let e0 = Correction {
            dr_enu: normal3(&mut rng, i.position_enu),
            dv_enu: normal3(&mut rng, i.velocity_enu),
            phi: normal3(&mut rng, i.attitude_enu),
            ..Default::default()
        };
        let s0 = truth.samples[0];
        let (lat, lon, h, v_enu, mut q_bn) = with_error(&s0, &e0);
        if scenario.heading_from_motion {
            let mut r = rng.clone();
            let (_, vel) = gnss_fix(&s0, &Vector3::zeros(), 1.0, scenario.sigma_v, &mut r);
            let cog = course_over_ground(&vel.v_enu.into(), scenario.sigma_v, 3.0)
                .expect("moving at the start");
            let e = Euler::from_quat(&q_bn);
            q_bn = Euler::new(e.roll, e.pitch, cog.heading).to_quat();
        }
        let init = InitialState {
            t: 0.0,
            lat,
            lon,
            h,
            v_enu,
            q_bn,
            wander_angle: 0.0,
        };
        let sd = Strapdown::new(StrapdownConfig::default(), &init).expect("valid start");
        let af = AidedFilter::new(scenario.filter).expect("valid filter config");
        let detector = StationaryDetector::new(StationaryConfig::for_noise(&noise, DT, 0.5));
        let n = (scenario.duration_s / DT).round() as u64;
        let initial_sigma = sigmas(&af);
        Sim {
            truth,
            sd,
            comp: ImuCompensation::default(),
            queue: VecDeque::new(),
            imu,
            gnss_rng: ChaCha8Rng::seed_from_u64(scenario.seed.wrapping_add(2)),
            detector,
            zaru: (Vector3::zeros(), 0),
            k: 0,
            n,
            result: RunResult {
                records: Vec::new(),
                counters: Counters::default(),
                sensor_estimate: ImuCompensation::default(),
                truth_errors: errors,
                initial_sigma,
                final_sigma: initial_sigma,
                feedback: Vec::new(),
                outlier: None,
                stationary_samples: 0,
            },
            af,
            scenario,
        }
    }

    fn in_outage(&self, t: f64) -> bool {
        self.scenario
            .outage
            .is_some_and(|(a, b)| t >= a - 1e-9 && t < b - 1e-9)
    }

    fn apply(&mut self, c: &Correction) {
        let cfg = *self.sd.config();
        let mut st = *self.sd.state();
        apply_to_nav_state(&cfg, &mut st, c);
        self.sd = Strapdown::from_state(cfg, st);
        self.comp.accumulate(c);
    }

    fn measurements(
        &mut self,
        s: &TruthSample,
        f_b: &Vector3<f64>,
        w_b: &Vector3<f64>,
    ) -> Vec<Measurement> {
        let k = self.k;
        let sc = &self.scenario;
        let mut m = Vec::new();
        if sc.gnss_period > 0 && k.is_multiple_of(sc.gnss_period) && !self.in_outage(s.t) {
            let lever = Vector3::from(sc.filter.lever_arm_b);
            let (mut pos, vel) = gnss_fix(s, &lever, sc.sigma_p, sc.sigma_v, &mut self.gnss_rng);
            if sc.outlier_at == Some(k) {
                // 50 σ of the innovation's north component.
                let p = self.af.filter().covariance()[(state::POS + 1, state::POS + 1)];
                let north = 50.0 * (p + sc.sigma_p.powi(2)).sqrt();
                let (r_m, _) = crate::sim::ELL.radii(s.lat);
                pos.lat += north / (r_m + s.h);
            }
            m.push(Measurement::GnssPosition(pos));
            m.push(Measurement::GnssVelocity(vel));
        }
        if sc.nhc_period.is_some_and(|p| k.is_multiple_of(p)) {
            m.push(Measurement::NonHolonomic);
        }
        let still = self.detector.push(f_b, w_b);
        self.result.stationary_samples += u64::from(still);
        // ZARU on the mean rate of the samples since the last one (disjoint windows).
        self.zaru = if still {
            (self.zaru.0 + w_b, self.zaru.1 + 1)
        } else {
            (Vector3::zeros(), 0)
        };
        if sc.zupt && still && k.is_multiple_of(10) {
            m.push(Measurement::ZeroVelocity);
            let n = f64::from(self.zaru.1);
            m.push(Measurement::ZeroRate(ZeroRate {
                omega_b: (self.zaru.0 / n).into(),
                interval: n * DT,
            }));
            self.zaru = (Vector3::zeros(), 0);
        }
        m
    }

    /// One IMU sample; false at the end.
    pub fn step(&mut self) -> bool {
        if self.k >= self.n {
            return false;
        }
        let inc = self.truth.incs[self.k as usize];
        self.k += 1;
        let k = self.k;
        let (dth, dv) = self.imu.apply(&inc);
        let (dth, dv) = self.comp.compensate(&dth, &dv, DT);
        let h = self.sd.h();
        self.sd.aid_height(h).expect("finite");
        self.sd.step(dth, dv, DT).expect("finite increments");
        while self.queue.front().is_some_and(|f| f.apply_at_seq == k) {
            let f = self.queue.pop_front().expect("front");
            self.apply(&f.correction);
        }
        let sol = self.sd.solution();
        let (f_b, w_b) = (dv / DT, dth / DT);
        let nav = NavPoint {
            t: sol.t,
            imu_seq: k,
            dt: DT,
            lat: sol.lat,
            lon: sol.lon,
            h: sol.h,
            v_enu: sol.v_enu,
            q_bn: sol.q_bn,
            f_b,
            omega_b: w_b,
        };
        let s = self.truth.samples[k as usize];
        let meas = self.measurements(&s, &f_b, &w_b);
        let fb = self.af.step(&nav, &meas).expect("valid sample");
        if self.scenario.outlier_at == Some(k) {
            self.result.outlier = self.af.outcomes().first().copied();
        }
        if let Some(fb) = fb {
            self.result.feedback.push(fb);
            if fb.apply_at_seq == k {
                self.apply(&fb.correction);
            } else {
                self.queue.push_back(fb);
            }
        }
        if let Some(sol) = self.af.solution().filter(|p| p.imu_seq == k) {
            self.result.records.push(Record {
                t: s.t,
                err: nav_error(&sol, &s),
                sigma: sigmas(&self.af),
                in_outage: self.in_outage(s.t),
            });
        }
        true
    }

    pub fn run(mut self) -> RunResult {
        while self.step() {}
        self.finish()
    }

    pub fn finish(mut self) -> RunResult {
        self.result.counters = *self.af.counters();
        self.result.sensor_estimate = self.af.sensor_estimate();
        self.result.final_sigma = sigmas(&self.af);
        self.result
    }
}
