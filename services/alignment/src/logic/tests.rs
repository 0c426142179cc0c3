//! Exact recovery without IPC: the logic run over a whole stream must publish, bit for bit,
//! what a run checkpointed after any cut sample, serialized and restored through the
//! runtime's bincode encoding, publishes — whatever the predecessor did after the cut before it
//! died, with a test supervisor that sees the merged stream the way the real one does
//! (duplicates by `imu_seq` dropped, the mode in force handed to a new subscriber).

use ins_driver::sensor::{Grade, ImuErrors};
use ins_driver::{SimConfig, Simulator};
use ins_messages::{
    ALIGN_CHECKPOINT, ALIGN_CONVERGED, ALIGN_MOTION_DETECTED, AlignmentState, CHECKPOINT_BYTES,
    CorrectedImu, HEADER_CUT, HEADER_END_OF_STREAM, Header, IMU_INVALID, Mode,
};
use ins_navmath::rotation::Euler;
use ins_runtime::checkpoint::{from_bytes, to_bytes};

use super::*;
use crate::{AlignmentConfig, Site};

const RATE_HZ: f64 = 100.0;

/// Every field of a report, `f64`s as their bits.
fn bits(s: &AlignmentState) -> Vec<u64> {
    let h = &s.header;
    let mut v = vec![
        h.imu_seq,
        h.sensor_time_ns as u64,
        h.stream_seq,
        h.origin_mono_ns,
        h.publish_mono_ns,
        u64::from(h.stage),
        u64::from(h.reserved),
        u64::from(h.flags),
        u64::from(s.phase),
        u64::from(s.flags),
        u64::from(s.reason),
        u64::from(s.reserved),
    ];
    v.extend(
        s.q_bn
            .iter()
            .chain(&s.euler)
            .chain(&s.sigma)
            .chain([&s.residual_accel, &s.heading_rate, &s.time_in_phase])
            .map(|x| x.to_bits()),
    );
    v
}

fn assert_same(a: &[AlignmentState], b: &[AlignmentState], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: number of reports");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(
            bits(x),
            bits(y),
            "{what}: report {i} (imu_seq {}) differs:\n{x:?}\n{y:?}",
            x.header.imu_seq
        );
    }
}

/// What a scenario changes in the data and the supervisor's answers.
#[derive(Clone, Copy, Debug)]
struct Scenario {
    aligner: &'static str,
    seconds: f64,
    /// The driver's cut interval [s].
    cut_s: f64,
    /// The alignment's checkpoint interval [s].
    checkpoint_s: f64,
    /// Forward acceleration from this time on [s] (a drive-off).
    drive_off_s: Option<f64>,
    /// The supervisor answers the checkpoint nearest this time with an impossible phase.
    bad_answer_s: Option<f64>,
    /// Navigate at the first gyrocompassing checkpoint from this time on [s].
    navigate_s: f64,
}

impl Scenario {
    fn new(aligner: &'static str) -> Self {
        Scenario {
            aligner,
            seconds: 24.0,
            cut_s: 1.0,
            checkpoint_s: 1.0,
            drive_off_s: None,
            bad_answer_s: None,
            navigate_s: 18.0,
        }
    }

    fn config() -> AlignmentConfig {
        AlignmentConfig {
            coarse_time_s: 2.0,
            fine_time_s: 5.0,
            ..AlignmentConfig::default()
        }
    }

    fn site() -> Site {
        Site::from_degrees(34.2, 108.9, 400.0)
    }

    fn logic(&self) -> AlignmentLogic {
        let aligner = AnyAligner::by_name(self.aligner, Self::site(), Self::config()).unwrap();
        AlignmentLogic::new(aligner, Sequencer::new(self.checkpoint_s).unwrap())
    }

    /// The corrected stream as calibration publishes it: cut flags by the driver's rule, a
    /// few invalid samples (one of them a cut), the end of the stream.
    fn inputs(&self) -> Vec<CorrectedImu> {
        let site = Self::site();
        let config = SimConfig {
            rate_hz: RATE_HZ,
            duration_s: self.seconds,
            errors: ImuErrors::preset(Grade::Navigation, 5),
            seed: 5,
        };
        let sim = Simulator::stationary(
            (site.latitude, site.longitude, site.height),
            Euler::from_degrees(1.0, -2.0, 40.0),
            config,
        )
        .unwrap();
        let cut_ns = (self.cut_s * 1e9).round() as i64;
        let (mut origin, mut next_k) = (None, 1i64);
        let mut out: Vec<CorrectedImu> = sim
            .map(|(r, _)| {
                let t0 = *origin.get_or_insert(r.t_ns);
                let since = r.t_ns - t0;
                let mut flags = 0;
                if since >= next_k * cut_ns {
                    flags = HEADER_CUT;
                    next_k = since / cut_ns + 1;
                }
                let mut dv = r.dv;
                if self.drive_off_s.is_some_and(|t| r.t() >= t) {
                    dv[1] += 0.8 * r.dt;
                }
                CorrectedImu {
                    header: Header {
                        imu_seq: r.seq,
                        sensor_time_ns: r.t_ns,
                        origin_mono_ns: 1_000 + r.seq,
                        flags,
                        ..Header::default()
                    },
                    dtheta: r.dtheta,
                    dv,
                    dt: r.dt,
                    status: r.status as u32,
                    ..CorrectedImu::default()
                }
            })
            .collect();
        let fifth_cut = out
            .iter()
            .enumerate()
            .filter(|(_, s)| s.header.flags & HEADER_CUT != 0)
            .nth(4)
            .unwrap()
            .0;
        for k in [57, fifth_cut, 1234] {
            out[k].status |= IMU_INVALID;
        }
        let last = *out.last().unwrap();
        out.push(CorrectedImu {
            header: Header {
                imu_seq: last.header.imu_seq + 1,
                sensor_time_ns: last.header.sensor_time_ns,
                flags: HEADER_END_OF_STREAM,
                ..Header::default()
            },
            ..CorrectedImu::default()
        });
        out
    }
}

/// The test supervisor: takes the reports like an input ordered by `imu_seq` (a duplicate is
/// dropped) and answers every checkpoint report it takes; its commands are the mode service.
#[derive(Clone, Debug)]
struct Supervisor {
    scenario: Scenario,
    t0_ns: i64,
    position: Option<u64>,
    /// Reports taken.
    taken: Vec<AlignmentState>,
    /// Commands published: (`imu_seq`, mode).
    published: Vec<(u64, u32)>,
}

impl Supervisor {
    fn new(scenario: Scenario, t0_ns: i64) -> Self {
        Supervisor {
            scenario,
            t0_ns,
            position: None,
            taken: Vec::new(),
            published: vec![(0, Mode::CoarseLeveling as u32)],
        }
    }

    fn receive(&mut self, r: AlignmentState) {
        if self.position.is_some_and(|p| r.header.imu_seq <= p) {
            return;
        }
        self.position = Some(r.header.imu_seq);
        self.taken.push(r);
        if r.header.is_end_of_stream() || r.flags & ALIGN_CHECKPOINT == 0 {
            return;
        }
        let t = (r.header.sensor_time_ns - self.t0_ns) as f64 * 1e-9;
        let converged = r.flags & ALIGN_CONVERGED != 0;
        let phase = Mode::from_wire(r.phase).unwrap();
        let mode = if r.flags & ALIGN_MOTION_DETECTED != 0 {
            Mode::Fault
        } else if self
            .scenario
            .bad_answer_s
            .is_some_and(|b| (t - b).abs() < 0.5)
        {
            Mode::Gyrocompassing
        } else {
            match phase {
                Mode::CoarseLeveling if converged => Mode::FineLeveling,
                Mode::FineLeveling if converged => Mode::Gyrocompassing,
                Mode::Gyrocompassing if t >= self.scenario.navigate_s => Mode::Navigate,
                m => m,
            }
        };
        self.published.push((r.header.imu_seq + 1, mode as u32));
    }
}

/// The stage: its logic, the commands it has taken, what it published.
#[derive(Clone, Debug)]
struct Run {
    logic: AlignmentLogic,
    sup: Supervisor,
    /// Commands of `sup.published` delivered to the logic.
    delivered: usize,
    outputs: Vec<AlignmentState>,
    /// Next input index.
    next: usize,
    ended: bool,
}

/// A checkpoint taken in the uninterrupted run.
struct Cut {
    /// Input index of the cut sample.
    index: usize,
    bytes: Vec<u8>,
    /// The run right after the checkpoint, before the cut sample's report is published.
    run: Run,
    /// That sample's outcome.
    outcome: Outcome,
}

impl Run {
    fn deliver(&mut self) {
        while let Some(&(imu_seq, mode)) = self.sup.published.get(self.delivered) {
            self.delivered += 1;
            self.logic.command(imu_seq, mode);
        }
    }

    fn publish(&mut self, r: AlignmentState) {
        self.outputs.push(r);
        self.sup.receive(r);
    }

    /// Takes the next input; the caller publishes with [`Run::finish`].
    fn take(&mut self, inputs: &[CorrectedImu]) -> Outcome {
        self.deliver();
        let s = &inputs[self.next];
        let o = self.logic.take(s);
        assert_ne!(
            o.taken,
            Taken::Hold,
            "waiting for an answer that never comes at imu_seq {} ({:?})",
            s.header.imu_seq,
            self.logic.sequencer()
        );
        self.next += 1;
        o
    }

    fn finish(&mut self, o: &Outcome) {
        match o.taken {
            Taken::Report(r) => self.publish(r),
            Taken::End(r) => {
                self.publish(r);
                self.ended = true;
            }
            Taken::Hold | Taken::Skipped | Taken::Excluded { .. } => {}
        }
    }

    /// Runs to the end; returns the checkpoints at the first `keep` cuts.
    fn run_to_end(&mut self, inputs: &[CorrectedImu], keep: usize) -> Vec<Cut> {
        let mut cuts = Vec::new();
        while !self.ended {
            let index = self.next;
            let o = self.take(inputs);
            if o.checkpoint && cuts.len() < keep {
                cuts.push(Cut {
                    index,
                    bytes: to_bytes(&self.logic).unwrap(),
                    run: self.clone(),
                    outcome: o.clone(),
                });
            }
            self.finish(&o);
        }
        cuts
    }

    /// The successor of a stage that died: its logic from `bytes`, the supervisor as the
    /// predecessor left it, the mode in force delivered on connecting, the checkpointed
    /// report republished, then the inputs after the cut at `index`.
    fn successor(bytes: &[u8], index: usize, sup: Supervisor) -> Run {
        let logic: AlignmentLogic = from_bytes(bytes, "test").unwrap();
        let mut run = Run {
            logic,
            delivered: sup.published.len() - 1,
            sup,
            outputs: Vec::new(),
            next: index + 1,
            ended: false,
        };
        run.deliver();
        if let Some(r) = run.logic.take_unpublished() {
            run.publish(r);
        }
        run
    }
}

/// How far the predecessor got after the checkpoint.
#[derive(Clone, Copy, Debug)]
enum Death {
    /// Right after publishing the checkpoint, before the cut sample's report.
    BeforeReport,
    /// After taking (and publishing for) every input up to this index.
    After(usize),
}

fn check(scenario: Scenario) {
    let inputs = scenario.inputs();
    let t0 = inputs[0].header.sensor_time_ns;
    let mut whole = Run {
        logic: scenario.logic(),
        sup: Supervisor::new(scenario, t0),
        delivered: 0,
        outputs: Vec::new(),
        next: 0,
        ended: false,
    };
    let cuts = whole.run_to_end(&inputs, usize::MAX);
    assert!(whole.ended);
    assert!(cuts.len() as f64 >= scenario.seconds / scenario.cut_s - 1.0);
    let largest = cuts.iter().map(|c| c.bytes.len()).max().unwrap();
    println!(
        "{scenario:?}: {} cuts, states of at most {largest} bytes",
        cuts.len()
    );
    assert!(
        largest < CHECKPOINT_BYTES - 1024,
        "{scenario:?}: a state of {largest} bytes leaves too little of the payload"
    );
    // A predecessor that dies before its first checkpoint has reported no checkpoint (the
    // first cut comes no later than the first checkpoint, whose report follows the cut's
    // checkpoint): the mode in force is the first command, and a fresh successor computes
    // everything again from the resent history.
    let first = &cuts[0].run;
    assert_eq!(first.sup.published.len(), 1, "{scenario:?}");
    let mut fresh = Run {
        logic: scenario.logic(),
        delivered: 0,
        sup: first.sup.clone(),
        outputs: Vec::new(),
        next: 0,
        ended: false,
    };
    fresh.run_to_end(&inputs, 0);
    assert_same(&fresh.outputs, &whole.outputs, "fresh successor");
    assert_same(&fresh.sup.taken, &whole.sup.taken, "fresh successor");
    let mut restores = 0;
    for (j, cut) in cuts.iter().enumerate() {
        // Serialization is exact: the restored state serializes to the same bytes.
        let back: AlignmentLogic = from_bytes(&cut.bytes, "test").unwrap();
        assert_eq!(to_bytes(&back).unwrap(), cut.bytes);
        let next_cut = cuts.get(j + 1).map_or(inputs.len() - 1, |c| c.index);
        let mut deaths = vec![Death::BeforeReport, Death::After(cut.index)];
        deaths.extend(
            [cut.index + 1, (cut.index + next_cut) / 2, next_cut - 1]
                .into_iter()
                .filter(|&d| d > cut.index && d < next_cut)
                .map(Death::After),
        );
        for death in deaths {
            let mut pred = cut.run.clone();
            if let Death::After(d) = death {
                pred.finish(&cut.outcome);
                while !pred.ended && pred.next <= d {
                    let o = pred.take(&inputs);
                    assert!(!o.checkpoint, "the predecessor passed the next cut");
                    pred.finish(&o);
                }
            }
            let what = format!("{scenario:?}, cut at {}, death {death:?}", cut.index);
            let mut succ = Run::successor(&cut.bytes, cut.index, pred.sup.clone());
            let later = succ.run_to_end(&inputs, 1);
            // What the successor published is what the uninterrupted stage published from the
            // cut sample's report on, and the supervisor saw the same stream and answered the
            // same.
            let from = cut.run.outputs.len();
            assert_same(&succ.outputs, &whole.outputs[from..], &what);
            assert_same(&succ.sup.taken, &whole.sup.taken, &what);
            assert_eq!(succ.sup.published, whole.sup.published, "{what}");
            restores += 1;
            // A second crash of the successor, right after its next checkpoint.
            if let (Death::BeforeReport, Some(c2)) = (death, later.first()) {
                let mut third = Run::successor(&c2.bytes, c2.index, c2.run.sup.clone());
                third.run_to_end(&inputs, 0);
                let from = c2.run.outputs.len();
                let mut joined = succ.outputs[..from].to_vec();
                joined.extend(third.outputs);
                assert_same(&joined, &succ.outputs, &format!("{what}, then again"));
                assert_same(&third.sup.taken, &whole.sup.taken, &what);
            }
        }
    }
    assert!(restores > 3 * cuts.len());
}

fn phases(scenario: Scenario) -> Vec<u32> {
    let inputs = scenario.inputs();
    let mut run = Run {
        logic: scenario.logic(),
        sup: Supervisor::new(scenario, inputs[0].header.sensor_time_ns),
        delivered: 0,
        outputs: Vec::new(),
        next: 0,
        ended: false,
    };
    run.run_to_end(&inputs, 0);
    let mut p: Vec<u32> = run.outputs.iter().map(|r| r.phase).collect();
    p.dedup();
    p
}

#[test]
fn the_scenarios_run_every_phase() {
    let all = vec![
        Mode::CoarseLeveling as u32,
        Mode::FineLeveling as u32,
        Mode::Gyrocompassing as u32,
    ];
    assert_eq!(phases(Scenario::new("loop")), all);
    assert_eq!(phases(Scenario::new("kalman")), all);
}

#[test]
fn the_loop_aligner_resumes_exactly_after_any_cut() {
    check(Scenario::new("loop"));
}

#[test]
fn the_kalman_aligner_resumes_exactly_after_any_cut() {
    check(Scenario::new("kalman"));
}

#[test]
fn cuts_between_checkpoints_resume_exactly() {
    // Cuts every 0.7 s against checkpoints every second: most cuts fall while running, and
    // the mode in force a successor finds may answer a checkpoint it has still to reach.
    for aligner in ["loop", "kalman"] {
        check(Scenario {
            cut_s: 0.7,
            ..Scenario::new(aligner)
        });
    }
}

#[test]
fn a_refused_answer_and_a_drive_off_resume_exactly() {
    let s = Scenario {
        bad_answer_s: Some(1.0),
        drive_off_s: Some(14.0),
        navigate_s: 100.0,
        ..Scenario::new("loop")
    };
    // The drive-off is detected and answered with a fault: the rest is skipped.
    let inputs = s.inputs();
    let mut run = Run {
        logic: s.logic(),
        sup: Supervisor::new(s, inputs[0].header.sensor_time_ns),
        delivered: 0,
        outputs: Vec::new(),
        next: 0,
        ended: false,
    };
    run.run_to_end(&inputs, 0);
    assert!(
        run.sup
            .published
            .contains(&(101, Mode::Gyrocompassing as u32))
    );
    assert_eq!(run.sup.published.last().unwrap().1, Mode::Fault as u32);
    assert!(run.outputs.len() < inputs.len() - 500);
    check(s);
    check(Scenario {
        aligner: "kalman",
        ..s
    });
}

#[test]
fn a_state_of_other_options_is_refused() {
    let s = Scenario::new("loop");
    let fresh = s.logic();
    let bytes = to_bytes(&fresh).unwrap();
    let back: AlignmentLogic = from_bytes(&bytes, "test").unwrap();
    back.check_resumes(&fresh).unwrap();
    let kalman = Scenario::new("kalman").logic();
    assert!(back.check_resumes(&kalman).is_err());
    let other_site = AlignmentLogic::new(
        AnyAligner::by_name(
            "loop",
            Site::from_degrees(10.0, 0.0, 0.0),
            Scenario::config(),
        )
        .unwrap(),
        Sequencer::new(1.0).unwrap(),
    );
    assert!(back.check_resumes(&other_site).is_err());
    let other_grade = AlignmentLogic::new(
        AnyAligner::by_name("loop", Scenario::site(), AlignmentConfig::tactical()).unwrap(),
        Sequencer::new(1.0).unwrap(),
    );
    assert!(back.check_resumes(&other_grade).is_err());
    let other_interval = AlignmentLogic::new(
        AnyAligner::by_name("loop", Scenario::site(), Scenario::config()).unwrap(),
        Sequencer::new(2.0).unwrap(),
    );
    assert!(back.check_resumes(&other_interval).is_err());
}
