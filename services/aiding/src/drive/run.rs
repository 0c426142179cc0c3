//! [`DriveRun`]: the single-process composition of the stages (module docs of
//! [`crate::drive`]).

use ins_navmath::InitialState;
use nalgebra::Vector3;

use crate::aided::Feedback;
use crate::correction::NavPoint;
use crate::drive::aiding::{AidingStage, NavSample};
use crate::drive::align::{AlignedStart, MotionAlignment};
use crate::drive::outage::withheld_by;
use crate::drive::score::{FixError, along_cross, antenna_error};
use crate::drive::stages::{AttitudeStage, CompensationStage, NavigationStage};
use crate::drive::{DriveConfig, DriveError, GnssEpoch, ImuSample};
use crate::filter::UpdateOutcome;

/// Where a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Aligning (no solution yet).
    Aligning,
    /// Navigating.
    Navigating,
}

/// What one sample gave.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// The phase after the sample.
    pub phase: Phase,
    /// The alignment ended with this sample: the start navigation took.
    pub started: Option<AlignedStart>,
    /// The correction the filter published at this sample.
    pub feedback: Option<Feedback>,
}

/// The stages once navigating.
#[derive(Debug, Clone)]
struct Navigating {
    comp: CompensationStage,
    att: AttitudeStage,
    nav: NavigationStage,
    aiding: AidingStage,
    /// The stages' published solution of the last sample.
    solution: NavPoint,
}

/// The whole run (module docs of [`crate::drive`]): feed it every IMU sample in order with the
/// fixes valid in its interval ([`crate::drive::GnssFeed`]).
#[derive(Debug, Clone)]
pub struct DriveRun {
    config: DriveConfig,
    align: MotionAlignment,
    first_fix_ns: Option<i64>,
    origin_ns: Option<i64>,
    start: Option<AlignedStart>,
    navigating: Option<Navigating>,
    usable: Vec<GnssEpoch>,
    errors: Vec<FixError>,
    /// Wall time spent in the aiding stage's steps.
    aiding_time: std::time::Duration,
}

impl DriveRun {
    /// A run that has seen nothing.
    pub fn new(config: DriveConfig) -> Result<Self, DriveError> {
        config.validate()?;
        let f = &config.filter;
        let align = MotionAlignment::new(
            config.alignment,
            f.noise,
            f.ellipsoid,
            f.gravity,
            f.lever_arm(),
            config.imu_dt,
        )
        .with_velocity_delay(config.gnss_velocity_delay_s);
        Ok(DriveRun {
            align,
            first_fix_ns: None,
            origin_ns: None,
            start: None,
            navigating: None,
            usable: Vec::with_capacity(4),
            errors: Vec::new(),
            aiding_time: std::time::Duration::ZERO,
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DriveConfig {
        &self.config
    }

    /// The start navigation took, once aligned.
    pub fn start(&self) -> Option<&AlignedStart> {
        self.start.as_ref()
    }

    /// The time of the first fix seen (the outages count from it).
    pub fn first_fix_ns(&self) -> Option<i64> {
        self.first_fix_ns
    }

    /// The aiding stage, once navigating.
    pub fn aiding(&self) -> Option<&AidingStage> {
        self.navigating.as_ref().map(|n| &n.aiding)
    }

    /// The stages' published solution of the last sample (what `ins-navigation` outputs),
    /// once navigating.
    pub fn solution(&self) -> Option<&NavPoint> {
        self.navigating.as_ref().map(|n| &n.solution)
    }

    /// The compensation in force, once navigating.
    pub fn compensation(&self) -> Option<&crate::ImuCompensation> {
        self.navigating.as_ref().map(|n| n.comp.compensation())
    }

    /// The error of the solution at every fix seen while navigating, withheld or not
    /// ([`crate::drive::score`]).
    pub fn fix_errors(&self) -> &[FixError] {
        &self.errors
    }

    /// Wall time spent in the aiding stage's steps so far (the filter's share of the run; the
    /// rest is the mechanization, the alignment and the scoring).
    pub fn aiding_time(&self) -> std::time::Duration {
        self.aiding_time
    }

    /// Seconds of `t_ns` on the run's clock (from its first sample).
    fn seconds(&self, t_ns: i64) -> f64 {
        (t_ns - self.origin_ns.unwrap_or(t_ns)) as f64 * 1e-9
    }

    /// Seconds of `t_ns` after the first fix.
    fn after_first_fix(&self, t_ns: i64) -> f64 {
        (t_ns - self.first_fix_ns.unwrap_or(t_ns)) as f64 * 1e-9
    }

    /// One IMU sample and the fixes valid in its interval (time order).
    pub fn step(&mut self, s: &ImuSample, fixes: &[GnssEpoch]) -> Result<StepReport, DriveError> {
        self.origin_ns.get_or_insert(s.t_ns);
        if let Some(f) = fixes.first() {
            self.first_fix_ns.get_or_insert(f.t_ns);
        }
        self.usable.clear();
        for f in fixes {
            if withheld_by(&self.config.outages, self.after_first_fix(f.t_ns)).is_none() {
                self.usable.push(*f);
            }
        }
        if self.navigating.is_some() {
            let feedback = self.navigate(s, fixes)?;
            return Ok(StepReport {
                phase: Phase::Navigating,
                started: None,
                feedback,
            });
        }
        let usable = std::mem::take(&mut self.usable);
        let started = self.align.push(s, &usable);
        self.usable = usable;
        let Some(start) = started else {
            return Ok(StepReport {
                phase: Phase::Aligning,
                started: None,
                feedback: None,
            });
        };
        self.begin(s, &start)?;
        Ok(StepReport {
            phase: Phase::Navigating,
            started: Some(start),
            feedback: None,
        })
    }

    /// Builds the stages from the start at sample `s` (the alignment's last).
    fn begin(&mut self, s: &ImuSample, start: &AlignedStart) -> Result<(), DriveError> {
        let cfg = &self.config;
        let init = InitialState {
            t: self.seconds(start.t_ns),
            lat: start.lat,
            lon: start.lon,
            h: start.h,
            v_enu: start.v_enu,
            q_bn: start.q_bn,
            wander_angle: 0.0,
        };
        let bad = |source| DriveError::Start {
            seq: start.seq,
            source,
        };
        let att = AttitudeStage::new(cfg.strapdown, &init, start.seq + 1, cfg.frame_rate_lag)
            .map_err(bad)?;
        let nav = NavigationStage::new(cfg.strapdown, &init, cfg.vertical).map_err(bad)?;
        let mut aiding = AidingStage::new(cfg, start)?;
        let comp = CompensationStage::new(start.compensation);
        let (dth, dv) = start.compensation.compensate(&s.dtheta(), &s.dv(), s.dt);
        // The filter's first sample is the start itself (P0 refers to it).
        let solution = NavPoint {
            t: init.t,
            imu_seq: start.seq,
            dt: s.dt,
            lat: init.lat,
            lon: init.lon,
            h: init.h,
            v_enu: init.v_enu,
            q_bn: init.q_bn,
            f_b: dv / s.dt,
            omega_b: dth / s.dt,
        };
        let first = NavSample {
            nav: solution,
            t_ns: s.t_ns,
            dv_enu: Vector3::zeros(),
        };
        aiding.step(&first)?;
        self.start = Some(*start);
        self.navigating = Some(Navigating {
            comp,
            att,
            nav,
            aiding,
            solution,
        });
        Ok(())
    }

    /// One navigating sample: compensation, attitude, navigation, aiding, feedback.
    fn navigate(
        &mut self,
        s: &ImuSample,
        fixes: &[GnssEpoch],
    ) -> Result<Option<Feedback>, DriveError> {
        let t = self.seconds(s.t_ns);
        let n = self.navigating.as_mut().expect("navigating");
        let sample = n.mechanize(s, t)?;
        for f in fixes {
            let t_rel = (f.t_ns - self.first_fix_ns.unwrap_or(f.t_ns)) as f64 * 1e-9;
            n.aiding
                .push_fix(f, withheld_by(&self.config.outages, t_rel).is_none());
        }
        let prior = n
            .aiding
            .fix_due(s.t_ns)
            .then(|| n.aiding.filter().prior_solution(&n.solution));
        let t0 = std::time::Instant::now();
        let feedback = n.aiding.step(&sample)?;
        self.aiding_time += t0.elapsed();
        if let Some(fb) = feedback {
            n.feed_back(&fb, s.seq);
        }
        if let Some(prior) = prior {
            self.score(&sample.nav, &prior);
        }
        Ok(feedback)
    }

    /// The errors at the fixes matched at this sample of the stage solution `stage`, the
    /// filter's prediction `prior` and its solution after the sample ([`crate::drive::score`]).
    fn score(&mut self, stage: &NavPoint, prior: &NavPoint) {
        let n = self.navigating.as_ref().expect("navigating");
        let c = &self.config;
        let (ell, lever) = (c.filter.ellipsoid, c.filter.lever_arm());
        let filter = n.aiding.filter();
        // The filter's solution at k (its `solution()` may be of the last propagation).
        let posterior = filter.prior_solution(&n.solution);
        let [se, sn, _] = filter.filter().sigma_enu();
        let mut outcomes = filter.outcomes().iter();
        let nis = |o: &UpdateOutcome| match *o {
            UpdateOutcome::Accepted { nis } => (nis, true),
            UpdateOutcome::Rejected { nis, .. } => (nis, false),
            UpdateOutcome::Invalid => (f64::NAN, false),
        };
        for m in n.aiding.matched() {
            let f = &m.fix;
            let err = |p: &NavPoint| antenna_error(&ell, p, &lever, f, m.dt);
            let post = err(&posterior);
            // A used fix's position outcome comes first, its velocity's next.
            let update = m.used.then(|| outcomes.next().map(nis)).flatten();
            let velocity_update = (m.used && c.gnss_velocity && f.velocity.is_some())
                .then(|| outcomes.next().map(nis))
                .flatten();
            let t_rel = (f.t_ns - self.first_fix_ns.unwrap_or(f.t_ns)) as f64 * 1e-9;
            self.errors.push(FixError {
                t_rel_s: t_rel,
                outage: withheld_by(&c.outages, t_rel),
                stage: err(stage).norm(),
                prior: err(prior).norm(),
                posterior: post.norm(),
                along_cross: along_cross(&post, f),
                sigma_h: se.hypot(sn),
                update,
                velocity_update,
            });
        }
    }
}

impl Navigating {
    /// Compensation, attitude and navigation of sample `s` at run time `t` \[s\]; the
    /// stages' solution of it for the aiding stage.
    fn mechanize(&mut self, s: &ImuSample, t: f64) -> Result<NavSample, DriveError> {
        let k = s.seq;
        let (dth, dv) = self.comp.compensate(k, &s.dtheta(), &s.dv(), s.dt);
        let dv_sf_n = self.att.step(k, dth, dv, s.dt)?;
        self.nav.step(k, dv_sf_n, s.dt)?;
        let nav_state = *self.nav.navigation().state();
        self.att.on_navigation(k, &nav_state);
        let half = self.nav.navigation();
        self.solution = NavPoint {
            t,
            imu_seq: k,
            dt: s.dt,
            lat: half.lat(),
            lon: half.lon(),
            h: half.h(),
            v_enu: half.v_enu(),
            q_bn: self.att.q_bn(),
            f_b: dv / s.dt,
            omega_b: dth / s.dt,
        };
        Ok(NavSample {
            nav: self.solution,
            t_ns: s.t_ns,
            dv_enu: Vector3::from(nav_state.prev_dv_n),
        })
    }

    /// Hands a correction computed at sample `k` to the three stages (with D = 0 the
    /// attitude and navigation stages remove it at once, before the next sample).
    fn feed_back(&mut self, fb: &Feedback, k: u64) {
        if fb.apply_at_seq <= k {
            self.att.apply(&fb.correction);
            self.nav.apply(&fb.correction);
            self.att.on_navigation(k, self.nav.navigation().state());
        } else {
            self.att.on_feedback(fb);
            self.nav.on_feedback(fb);
        }
        self.comp.on_feedback(fb);
    }
}
