//! The offset between the IMU's clock and GPS time, tracked from the turns.
//!
//! The drive's IMU stamped its samples with a millisecond counter stretched linearly between
//! two GPS tags; against the RTK fixes its time drifts from 0 (the first 200 s) to about
//! +100 ms (from 400 s on): the yaw rate of the gyros matches the GNSS course rate only with
//! the IMU's times moved back by that much. At 10 m/s, 100 ms is a metre between the INS and
//! a fix, and at a stop the INS keeps decelerating for 0.1 s after the fixes have stopped.
//!
//! [`ClockOffset`] estimates δ (an event at GPS time t is stamped t + δ by the IMU) causally:
//! it keeps the heading Ψ(t) integrated from the n-frame vertical rate of the compensated
//! samples, and for fixes faster than [`ClockOffsetConfig::min_speed`] the change Δψ of the
//! course over ground between each fix and the one [`ClockOffsetConfig::pair_s`] before it.
//! A GNSS velocity that is the difference of the last two positions (valid τ =
//! [`crate::drive::DriveConfig::gnss_velocity_delay_s`] before its fix) has the course of the
//! mean heading over its epoch [t_f − 2τ, t_f], so that is what it is compared with: Ψ̄, the
//! mean of Ψ over that interval (Ψ itself at τ = 0). Every [`ClockOffsetConfig::every_s`] it
//! minimises, over the pairs of the last [`ClockOffsetConfig::window_s`],
//! Σ (Ψ̄_b(δ) − Ψ̄_a(δ) + Δψ)² (heading clockwise, Ψ counterclockwise) on a grid of
//! [`ClockOffsetConfig::step_s`] within ±[`ClockOffsetConfig::search_s`] of the current
//! estimate, refined by a parabola, if the window turned enough (RMS course rate above
//! [`ClockOffsetConfig::min_rate`]: on a straight road every δ fits). Every change of δ moves
//! every fix by v·Δδ against the solution, so the estimate follows the clock's slow drift
//! (0.5 ms/s on the drive), not the noise of one window: it moves toward each window's
//! minimum (or toward the edge of the grid the minimum lies beyond) by at most
//! [`ClockOffsetConfig::max_drift`] × [`ClockOffsetConfig::every_s`]. Pairs half a second
//! apart, not one epoch: the course noise of one epoch (σ_v/v ≈ 0.01 rad) is the size of the
//! turn in it and made the estimates wander by ±0.1 s on the drive; over two epochs they
//! follow the drift within about 10 ms. Side slip changes the course against the heading only
//! while the lateral acceleration changes, and averages out over the window.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// Options of [`ClockOffset`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockOffsetConfig {
    /// Track the offset (otherwise it stays 0).
    pub enabled: bool,
    /// Window of fix pairs \[s\].
    pub window_s: f64,
    /// Re-estimate every this many seconds.
    pub every_s: f64,
    /// Search ± this around the current estimate \[s\].
    pub search_s: f64,
    /// Grid step \[s\].
    pub step_s: f64,
    /// The largest offset believed \[s\].
    pub max_offset_s: f64,
    /// Fix pairs only above this speed [m/s] (the course of a slow car is noise).
    pub min_speed: f64,
    /// Least RMS course rate of a window to estimate from [rad/s].
    pub min_rate: f64,
    /// Pair each fix with the one about this long before it \[s\].
    pub pair_s: f64,
    /// The fastest drift of the clock followed [s/s].
    pub max_drift: f64,
    /// The fewest pairs a window must hold to estimate from.
    pub min_pairs: usize,
}

impl Default for ClockOffsetConfig {
    /// 40 s windows every 2 s, ±50 ms search by 5 ms, |δ| ≤ 0.5 s, above 3 m/s, 0.05 rad/s,
    /// pairs 0.5 s apart, a drift of at most 2 ms/s (four times the drive's).
    fn default() -> Self {
        ClockOffsetConfig {
            enabled: true,
            window_s: 40.0,
            every_s: 2.0,
            search_s: 0.05,
            step_s: 0.005,
            max_offset_s: 0.5,
            min_speed: 3.0,
            min_rate: 0.05,
            pair_s: 0.5,
            max_drift: 2e-3,
            min_pairs: 60,
        }
    }
}

/// A course change between two fix velocities.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Pair {
    /// Times of the two fixes, GPS \[ns\].
    t_a: i64,
    t_b: i64,
    /// Course change, clockwise \[rad\].
    d_course: f64,
}

/// Fix velocities held for pairing.
const VELOCITIES: usize = 16;

/// The clock-offset tracker (module docs). Its buffers are allocated once.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClockOffset {
    config: ClockOffsetConfig,
    /// IMU times \[ns\], the integrated counterclockwise heading Ψ \[rad\] and its integral
    /// ∫Ψ dt \[rad s\] at them.
    imu: VecDeque<(i64, f64, f64)>,
    psi: f64,
    psi_integral: f64,
    /// The averaging window of a velocity, 2τ \[ns\].
    epoch_ns: i64,
    pairs: VecDeque<Pair>,
    velocities: VecDeque<(i64, [f64; 3])>,
    next_estimate_ns: Option<i64>,
    estimate: f64,
    estimates: u64,
    /// Scratch of [`ClockOffset::cost`]: the pairs of a grid and their cursors.
    cursors: Vec<(usize, [usize; 4])>,
}

impl ClockOffset {
    /// A tracker for samples of nominal interval `dt` \[s\] and GNSS velocities valid
    /// `velocity_delay` \[s\] before their fixes (module docs).
    pub fn new(config: ClockOffsetConfig, dt: f64, velocity_delay: f64) -> Self {
        let n = ((config.window_s + 2.0 * config.max_offset_s + 2.0) / dt).ceil() as usize;
        ClockOffset {
            config,
            imu: VecDeque::with_capacity(n),
            psi: 0.0,
            psi_integral: 0.0,
            epoch_ns: (2.0 * velocity_delay * 1e9).round() as i64,
            pairs: VecDeque::with_capacity((config.window_s * 20.0) as usize + 16),
            velocities: VecDeque::with_capacity(VELOCITIES),
            next_estimate_ns: None,
            estimate: 0.0,
            estimates: 0,
            cursors: Vec::with_capacity((config.window_s * 20.0) as usize + 16),
        }
    }

    /// The current estimate δ \[s\] (an event at GPS time t is stamped t + δ by the IMU).
    pub fn offset(&self) -> f64 {
        self.estimate
    }

    /// How many windows gave an estimate.
    pub fn estimates(&self) -> u64 {
        self.estimates
    }

    /// One compensated sample at IMU time `t_ns` of interval `dt` with the n-frame vertical
    /// rate `rate_up` [rad/s] (counterclockwise).
    pub fn push_imu(&mut self, t_ns: i64, dt: f64, rate_up: f64) {
        if !self.config.enabled {
            return;
        }
        let before = self.psi;
        self.psi += rate_up * dt;
        self.psi_integral += 0.5 * (before + self.psi) * dt;
        if self.imu.len() == self.imu.capacity() {
            self.imu.pop_front();
        }
        self.imu.push_back((t_ns, self.psi, self.psi_integral));
        if self.next_estimate_ns.is_some_and(|t| t_ns >= t) {
            self.estimate_now(t_ns);
        }
    }

    /// The GNSS velocity of a fix at GPS time `t_ns` (not withheld).
    pub fn push_velocity(&mut self, t_ns: i64, v_enu: [f64; 3]) {
        if !self.config.enabled {
            return;
        }
        let speed = |v: &[f64; 3]| v[0].hypot(v[1]);
        let span = (self.config.pair_s * 1e9) as i64;
        // The newest velocity at least 90 % of the span before.
        let earlier = self
            .velocities
            .iter()
            .rev()
            .find(|(t, _)| t_ns - t >= span * 9 / 10)
            .copied();
        if let Some((t0, v0)) = earlier
            && t_ns - t0 <= span * 2
            && speed(&v0) > self.config.min_speed
            && speed(&v_enu) > self.config.min_speed
        {
            let d = v_enu[0].atan2(v_enu[1]) - v0[0].atan2(v0[1]);
            self.pairs.push_back(Pair {
                t_a: t0,
                t_b: t_ns,
                d_course: ins_navmath::rotation::wrap_pi(d),
            });
        }
        if self.velocities.len() == VELOCITIES {
            self.velocities.pop_front();
        }
        self.velocities.push_back((t_ns, v_enu));
        let oldest = t_ns - (self.config.window_s * 1e9) as i64;
        while self.pairs.front().is_some_and(|p| p.t_a < oldest) {
            self.pairs.pop_front();
        }
        self.next_estimate_ns
            .get_or_insert(t_ns + (self.config.window_s * 1e9) as i64);
    }

    /// Ψ and ∫Ψ at IMU time `t` \[ns\] by linear interpolation from the sample at or after
    /// `*cursor` (advanced; the queries of one pass come in increasing time), None outside the
    /// samples held.
    fn at(&self, t: i64, cursor: &mut usize) -> Option<(f64, f64)> {
        let n = self.imu.len();
        while *cursor < n && self.imu[*cursor].0 < t {
            *cursor += 1;
        }
        let i = *cursor;
        if i == 0 || i >= n {
            return None;
        }
        let (t0, p0, q0) = self.imu[i - 1];
        let (t1, p1, q1) = self.imu[i];
        let w = (t - t0) as f64 / (t1 - t0) as f64;
        Some((p0 + (p1 - p0) * w, q0 + (q1 - q0) * w))
    }

    /// The mean heading over the epoch of a fix stamped `t` on the IMU's clock (`cursors`:
    /// for the epoch's start and end).
    fn mean_psi(&self, t: i64, cursors: &mut [usize; 2]) -> Option<f64> {
        let (p1, q1) = self.at(t, &mut cursors[1])?;
        if self.epoch_ns == 0 {
            return Some(p1);
        }
        let (_, q0) = self.at(t - self.epoch_ns, &mut cursors[0])?;
        Some((q1 - q0) / (self.epoch_ns as f64 * 1e-9))
    }

    /// The misfit of offset `delta` \[s\] over the pairs selected by
    /// [`ClockOffset::start_cursors`] (None if one falls outside the IMU samples held).
    /// `cursors` hold, per selected pair, its index and where its four interpolations were for
    /// the last (smaller) offset: the grid goes up, so each only moves forward.
    fn cost(&self, delta: f64, cursors: &mut [(usize, [usize; 4])]) -> Option<f64> {
        let d = (delta * 1e9).round() as i64;
        let mut sum = 0.0;
        for (i, c) in cursors.iter_mut() {
            let p = &self.pairs[*i];
            let (mut ca, mut cb) = ([c[0], c[1]], [c[2], c[3]]);
            let turn = self.mean_psi(p.t_b + d, &mut cb)? - self.mean_psi(p.t_a + d, &mut ca)?;
            *c = [ca[0], ca[1], cb[0], cb[1]];
            sum += (turn + p.d_course).powi(2);
        }
        Some(sum)
    }

    /// Selects the pairs the IMU samples held cover for every offset in [`lo`, `hi`] \[s\]
    /// (the same pairs for the whole grid, so that its costs compare) and puts their cursors
    /// at `lo` (binary searches).
    fn start_cursors(&mut self, lo: f64, hi: f64) {
        let (dl, dh) = ((lo * 1e9).round() as i64, (hi * 1e9).round() as i64);
        let (imu, pairs, cursors) = (&self.imu, &self.pairs, &mut self.cursors);
        cursors.clear();
        let (Some(first), Some(last)) = (imu.front(), imu.back()) else {
            return;
        };
        let find = |t: i64| imu.partition_point(|s| s.0 < t);
        let e = self.epoch_ns;
        for (i, p) in pairs.iter().enumerate() {
            if p.t_a + dl - e <= first.0 || p.t_b + dh >= last.0 {
                continue;
            }
            cursors.push((
                i,
                [
                    find(p.t_a + dl - e),
                    find(p.t_a + dl),
                    find(p.t_b + dl - e),
                    find(p.t_b + dl),
                ],
            ));
        }
    }

    fn estimate_now(&mut self, t_ns: i64) {
        self.next_estimate_ns = Some(t_ns + (self.config.every_s * 1e9) as i64);
        let c = &self.config;
        let n = self.pairs.len();
        if n < self.config.min_pairs {
            return;
        }
        let rate_ms: f64 = self
            .pairs
            .iter()
            .map(|p| (p.d_course / ((p.t_b - p.t_a) as f64 * 1e-9)).powi(2))
            .sum::<f64>()
            / n as f64;
        if rate_ms.sqrt() < c.min_rate {
            return;
        }
        let steps = (c.search_s / c.step_s).round() as i64;
        let (step, search) = (c.step_s, c.search_s);
        self.start_cursors(self.estimate - search, self.estimate + search);
        if self.cursors.len() < self.config.min_pairs {
            return;
        }
        let mut cursors = std::mem::take(&mut self.cursors);
        let mut best: Option<(f64, i64)> = None;
        let mut costs = Vec::with_capacity(2 * steps as usize + 1);
        for i in -steps..=steps {
            let delta = self.estimate + i as f64 * step;
            let cost = self.cost(delta, &mut cursors);
            let Some(cost) = cost else {
                self.cursors = cursors;
                return;
            };
            costs.push(cost);
            if best.is_none_or(|(b, _)| cost < b) {
                best = Some((cost, i));
            }
        }
        self.cursors = cursors;
        let c = &self.config;
        let Some((_, i)) = best else {
            return;
        };
        let k = (i + steps) as usize;
        if k == 0 || k + 1 >= costs.len() {
            // At the edge of the grid: no minimum inside it.
            return;
        }
        let limit = c.max_drift * c.every_s;
        let found = if k == 0 || k + 1 >= costs.len() {
            // At the edge of the grid: the offset is beyond it, go that way.
            self.estimate + i as f64 * c.step_s
        } else {
            let (y0, y1, y2) = (costs[k - 1], costs[k], costs[k + 1]);
            let curv = y0 - 2.0 * y1 + y2;
            let refine = if curv > 0.0 {
                0.5 * (y0 - y2) / curv
            } else {
                0.0
            };
            self.estimate + (i as f64 + refine) * c.step_s
        };
        let moved = (found - self.estimate).clamp(-limit, limit);
        self.estimate = (self.estimate + moved).clamp(-c.max_offset_s, c.max_offset_s);
        self.estimates += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A car at 10 m/s weaving, ψ(t) = 0.5 sin(0.3 t) (clockwise), whose IMU stamps its
    /// samples `delta` late; GNSS at 4 Hz with instantaneous velocities.
    fn weave(delta: f64, seconds: f64) -> ClockOffset {
        let mut c = ClockOffset::new(ClockOffsetConfig::default(), 0.01, 0.0);
        let psi = |t: f64| 0.5 * (0.3 * t).sin();
        let n = (seconds / 0.01) as i64;
        for k in 1..=n {
            let t = k as f64 * 0.01;
            // Counterclockwise rate over the sample, stamped late.
            let rate = -(psi(t) - psi(t - 0.01)) / 0.01;
            c.push_imu(((t + delta) * 1e9) as i64, 0.01, rate);
            if k % 25 == 0 {
                let (s, co) = psi(t).sin_cos();
                c.push_velocity((t * 1e9) as i64, [10.0 * s, 10.0 * co, 0.0]);
            }
        }
        c
    }

    #[test]
    fn a_late_imu_clock_is_found_from_the_turns() {
        for delta in [0.0, 0.02, -0.03] {
            let c = weave(delta, 100.0);
            eprintln!(
                "offset {delta}: estimated {:.4} s after {} windows",
                c.offset(),
                c.estimates()
            );
            assert!(c.estimates() > 20);
            assert!((c.offset() - delta).abs() < 2e-3, "{delta}: {}", c.offset());
        }
    }

    #[test]
    fn a_straight_road_gives_no_estimate() {
        let mut c = ClockOffset::new(ClockOffsetConfig::default(), 0.01, 0.0);
        for k in 1..=6000i64 {
            c.push_imu(k * 10_000_000, 0.01, 0.0);
            if k % 25 == 0 {
                c.push_velocity(k * 10_000_000, [0.0, 10.0, 0.0]);
            }
        }
        assert_eq!((c.estimates(), c.offset()), (0, 0.0));
    }
}
