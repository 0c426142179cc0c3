//! Exact recovery of the attitude and navigation stages, without IPC: both stage logics run
//! in-process with the lagged feedback on a road vehicle (baro-aided, one invalid IMU sample),
//! over a model of the services: every publisher keeps its whole history, a consumer takes
//! what is newer than its position (duplicates are dropped, as `ins-runtime` does), and a
//! restarted stage's subscribers read its upstream's history from the start. Stricter than
//! the runtime (whose consumers take what a dead predecessor left in their queues): what a
//! consumer had not yet taken from a killed publisher is lost; the navigation's
//! re-publication after a restore covers it.
//!
//! Against an uninterrupted run: (a) the attitude alone, (b) the navigation alone, (c) both at
//! the same cut K are killed after their checkpoint at K and some more work, restored from the
//! checkpoint round-tripped through `ins_runtime::checkpoint::to_bytes`/`from_bytes` into new
//! objects and continued with the inputs after their checkpoint positions (the survivor goes
//! on); and (d), (e) a stage killed before its first checkpoint starts again fresh at the
//! commanded sample. Every sample any incarnation publishes (re-published solutions included)
//! must be bit-identical to the uninterrupted run's of the same sample, and the final consumer
//! of the solutions must see exactly the uninterrupted sequence.

use std::collections::HashMap;
use std::sync::OnceLock;

use ins_attitude::{AttitudeCheckpoint, AttitudeOptions, AttitudeStage, Progress};
use ins_messages::{
    AttitudeSample, CHECKPOINT_BYTES, CMD_HAS_INITIAL_STATE, CorrectedImu, HEADER_CUT,
    HEADER_END_OF_STREAM, Header, HeightAiding, IMU_INVALID, Mode, ModeCommand, NAV_HEIGHT_AIDED,
    NavSolution, StageId,
};
use ins_navigation::{NavigationCheckpoint, NavigationOptions, NavigationStage};
use ins_navmath::reference::{RoadVehicle, exact_increments, true_state};
use ins_navmath::{ConingOrder, Ellipsoid, StrapdownConfig};
use ins_runtime::InputPosition;
use ins_runtime::checkpoint::{Counts, RuntimePart, encode, from_bytes, to_bytes};

const DT: f64 = 0.005;
/// IMU samples (8 s).
const N: u64 = 1600;
/// The commanded first sample.
const START: u64 = 40;
/// Cut cadence [samples]: cuts at 0 (before the start), 50 (in the first L samples), …
const CUT_EVERY: u64 = 50;
/// An IMU sample flagged invalid (a gap for navigation, a reset of the predictor).
const INVALID: u64 = 333;
/// Aiding every this many samples, at the sample's time.
const AID_EVERY: u64 = 10;

struct Inputs {
    imu: Vec<CorrectedImu>,
    aiding: Vec<HeightAiding>,
    command: ModeCommand,
}

fn time_ns(k: u64) -> i64 {
    (k as i64 + 1) * 5_000_000
}

fn inputs() -> &'static Inputs {
    static INPUTS: OnceLock<Inputs> = OnceLock::new();
    INPUTS.get_or_init(|| {
        let ell = Ellipsoid::WGS84;
        let traj = RoadVehicle::standard(ell, 0.9, 0.2, 100.0, 0.4);
        let mut imu: Vec<CorrectedImu> = (0..N)
            .map(|k| {
                let t0 = k as f64 * DT;
                let inc = exact_increments(&traj, t0, t0 + DT, &ell);
                CorrectedImu {
                    header: Header {
                        imu_seq: k,
                        stream_seq: k,
                        sensor_time_ns: time_ns(k),
                        // As CLOCK_MONOTONIC would give (realistic varint sizes).
                        origin_mono_ns: 1_700_000_000_000_000 + k * 5_000_000,
                        flags: if k % CUT_EVERY == 0 { HEADER_CUT } else { 0 },
                        ..Header::default()
                    },
                    dtheta: inc.dtheta.into(),
                    dv: inc.dv.into(),
                    dt: DT,
                    status: if k == INVALID { IMU_INVALID } else { 0 },
                    ..CorrectedImu::default()
                }
            })
            .collect();
        imu.push(CorrectedImu {
            header: Header {
                imu_seq: N,
                stream_seq: N,
                flags: HEADER_END_OF_STREAM,
                ..Header::default()
            },
            ..CorrectedImu::default()
        });
        let mut aiding: Vec<HeightAiding> = (0..=N / AID_EVERY)
            .map(|i| {
                let k = i * AID_EVERY;
                HeightAiding {
                    header: Header {
                        imu_seq: k,
                        stream_seq: i,
                        sensor_time_ns: time_ns(k),
                        ..Header::default()
                    },
                    height: true_state(&traj, (k + 1) as f64 * DT, &ell).h,
                    sigma: 1.0,
                }
            })
            .collect();
        aiding.push(HeightAiding {
            header: Header {
                imu_seq: N,
                stream_seq: aiding.len() as u64,
                flags: HEADER_END_OF_STREAM,
                ..Header::default()
            },
            ..HeightAiding::default()
        });
        let st = true_state(&traj, START as f64 * DT, &ell);
        let command = ModeCommand {
            header: Header {
                imu_seq: START,
                ..Header::default()
            },
            command_id: 4,
            mode: Mode::Navigate as u32,
            flags: CMD_HAS_INITIAL_STATE,
            q_bn: [st.q_bn.w, st.q_bn.i, st.q_bn.j, st.q_bn.k],
            position: [st.lat, st.lon, st.h],
            vel_enu: st.v_enu.into(),
            ..ModeCommand::default()
        };
        Inputs {
            imu,
            aiding,
            command,
        }
    })
}

#[derive(Debug, Clone, Copy)]
struct Options {
    att: AttitudeOptions,
    nav: NavigationOptions,
}

fn options(lag: usize, republish: usize) -> Options {
    Options {
        att: AttitudeOptions {
            config: StrapdownConfig {
                coning: ConingOrder::ThreeSample,
                ..StrapdownConfig::default()
            },
            feedback_lag: lag,
            ..AttitudeOptions::default()
        },
        nav: NavigationOptions {
            baro: true,
            republish,
            ..NavigationOptions::default()
        },
    }
}

/// A consumer's subscription to one publisher's history: where it reads, and its position
/// (the key of the last sample taken; not above it is a duplicate).
#[derive(Debug, Clone, Copy, Default)]
struct Reader {
    cursor: usize,
    position: Option<u64>,
}

impl Reader {
    fn at(position: Option<u64>) -> Self {
        Reader {
            cursor: 0,
            position,
        }
    }

    /// The next sample of `log` to hand out (duplicates skipped), if any.
    fn next<T: Copy>(&mut self, log: &[T], key: impl Fn(&T) -> u64) -> Option<T> {
        while let Some(s) = log.get(self.cursor) {
            self.cursor += 1;
            let k = key(s);
            if self.position.is_none_or(|p| k > p) {
                self.position = Some(k);
                return Some(*s);
            }
        }
        None
    }

    /// Reads a new publisher's history from its start, keeping the position.
    fn switch(&mut self) {
        self.cursor = 0;
    }
}

fn seq_a(s: &AttitudeSample) -> u64 {
    s.header.imu_seq
}
fn seq_n(s: &NavSolution) -> u64 {
    s.header.imu_seq
}

/// A checkpoint as the supervisor keeps it: the stage's state serialized, and the positions
/// the runtime records (the main input at the cut; the other at what it had taken).
#[derive(Debug, Clone)]
struct Cp {
    k: u64,
    bytes: Vec<u8>,
    other: Option<u64>,
}

struct Att {
    logic: AttitudeStage,
    imu: Reader,
    nav: Reader,
    log: Vec<AttitudeSample>,
    cps: Vec<Cp>,
    finished: bool,
}

impl Att {
    fn fresh(o: &Options) -> Self {
        Self::with(
            AttitudeStage::new(o.att),
            Reader::default(),
            Reader::default(),
        )
    }

    fn restore(o: &Options, cp: &Cp) -> Self {
        let state: AttitudeCheckpoint = from_bytes(&cp.bytes, "attitude").unwrap();
        let logic = AttitudeStage::from_checkpoint(o.att, &state).unwrap();
        Self::with(logic, Reader::at(Some(cp.k)), Reader::at(cp.other))
    }

    fn with(mut logic: AttitudeStage, imu: Reader, nav: Reader) -> Self {
        // The mode in force (history 1), which a restored stage ignores.
        logic.on_command(&inputs().command);
        Att {
            logic,
            imu,
            nav,
            log: Vec::new(),
            cps: Vec::new(),
            finished: false,
        }
    }

    /// One wake-up of the process: what its inputs hold, processed, a checkpoint at each cut.
    fn run(&mut self, imu: &[CorrectedImu], nav_log: &[NavSolution]) {
        while !self.finished {
            while let Some(s) = self.nav.next(nav_log, seq_n) {
                self.logic.on_navigation(&s);
            }
            while self.logic.can_accept_imu() {
                match self.imu.next(imu, |s| s.header.imu_seq) {
                    Some(s) => self.logic.push_imu(s),
                    None => break,
                }
            }
            let log = &mut self.log;
            match self.logic.process(&mut |s| log.push(*s)).unwrap() {
                Progress::Cut { input } => self.cps.push(Cp {
                    k: input.imu_seq,
                    bytes: to_bytes(&self.logic.checkpoint()).unwrap(),
                    other: self.nav.position,
                }),
                Progress::Finished => self.finished = true,
                _ => break,
            }
        }
    }
}

struct Nav {
    logic: NavigationStage,
    att: Reader,
    aid: Reader,
    log: Vec<NavSolution>,
    cps: Vec<Cp>,
    finished: bool,
}

impl Nav {
    fn fresh(o: &Options) -> Self {
        Self::with(
            NavigationStage::new(o.nav),
            Reader::default(),
            Reader::default(),
        )
    }

    fn restore(o: &Options, cp: &Cp) -> Self {
        let state: NavigationCheckpoint = from_bytes(&cp.bytes, "navigation").unwrap();
        let logic = NavigationStage::from_checkpoint(o.nav, &state).unwrap();
        let aid = Reader::at(logic.aiding_resume_position());
        let mut nav = Self::with(logic, Reader::at(Some(cp.k)), aid);
        // Before anything else.
        nav.log = nav.logic.republished();
        nav
    }

    fn with(mut logic: NavigationStage, att: Reader, aid: Reader) -> Self {
        logic.on_command(&inputs().command);
        Nav {
            logic,
            att,
            aid,
            log: Vec::new(),
            cps: Vec::new(),
            finished: false,
        }
    }

    fn run(&mut self, att_log: &[AttitudeSample], aiding: &[HeightAiding]) {
        while !self.finished {
            while let Some(a) = self.aid.next(aiding, |a| a.header.stream_seq) {
                self.logic.push_aiding(a);
            }
            while self.logic.can_accept_attitude() {
                match self.att.next(att_log, seq_a) {
                    Some(s) => self.logic.push_attitude(s),
                    None => break,
                }
            }
            let log = &mut self.log;
            match self.logic.process(&mut |s| log.push(*s)).unwrap() {
                ins_navigation::Progress::Cut { input } => self.cps.push(Cp {
                    k: input.imu_seq,
                    bytes: to_bytes(&self.logic.checkpoint()).unwrap(),
                    other: None,
                }),
                ins_navigation::Progress::Finished => self.finished = true,
                _ => break,
            }
        }
    }
}

/// Which stage is replaced, and how.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Plan {
    Uninterrupted,
    /// (a) the attitude from its checkpoint at K.
    Attitude(u64),
    /// (b) the navigation from its checkpoint at K.
    Navigation(u64),
    /// (c) both from their checkpoints at K (a global restart).
    Both(u64),
    /// (d) the attitude fresh, killed once it published beyond this sample.
    FreshAttitude(u64),
    /// (e) the navigation fresh, killed once it published beyond this sample.
    FreshNavigation(u64),
}

struct Outcome {
    att_logs: Vec<Vec<AttitudeSample>>,
    nav_logs: Vec<Vec<NavSolution>>,
    /// What the final consumer of the solutions took.
    solutions: Vec<NavSolution>,
    /// The largest serialized checkpoint of each stage.
    largest: (Vec<u8>, Vec<u8>),
}

fn last_seq<T>(log: &[T], key: impl Fn(&T) -> u64) -> Option<u64> {
    log.last().map(key)
}

fn cp_at(cps: &[Cp], k: u64) -> Option<&Cp> {
    cps.iter().find(|c| c.k == k)
}

fn simulate(o: &Options, plan: Plan) -> Outcome {
    let inp = inputs();
    let mut att = Att::fresh(o);
    let mut nav = Nav::fresh(o);
    let mut sup = Reader::default();
    let mut out = Outcome {
        att_logs: Vec::new(),
        nav_logs: Vec::new(),
        solutions: Vec::new(),
        largest: (Vec::new(), Vec::new()),
    };
    let mut done = plan == Plan::Uninterrupted;
    let mut avail = 0usize;
    for round in 0u64.. {
        assert!(round < 100_000, "no progress");
        if att.finished && nav.finished {
            break;
        }
        // Upstream publishes a varying number of samples per round, the aiding interleaved.
        avail = (avail + 1 + (round * 7919 % 37) as usize).min(inp.imu.len());
        let imu = &inp.imu[..avail];
        let t_last = imu.last().unwrap().header.sensor_time_ns;
        let aid_n = if avail == inp.imu.len() {
            inp.aiding.len()
        } else {
            inp.aiding
                .iter()
                .take_while(|a| a.header.sensor_time_ns < t_last)
                .count()
        };
        att.run(imu, &nav.log);
        nav.run(&att.log, &inp.aiding[..aid_n]);
        while let Some(s) = sup.next(&nav.log, seq_n) {
            out.solutions.push(s);
        }
        for c in &att.cps {
            if c.bytes.len() > out.largest.0.len() {
                out.largest.0 = c.bytes.clone();
            }
        }
        for c in &nav.cps {
            if c.bytes.len() > out.largest.1.len() {
                out.largest.1 = c.bytes.clone();
            }
        }
        if done {
            continue;
        }
        // Kill once the checkpoint exists and the stage went on for a while.
        let a_at = last_seq(&att.log, seq_a).unwrap_or(0);
        let n_at = last_seq(&nav.log, seq_n).unwrap_or(0);
        let (kill_att, kill_nav) = match plan {
            Plan::Uninterrupted => (None, None),
            Plan::Attitude(k) => (cp_at(&att.cps, k).filter(|_| a_at > k + 20), None),
            Plan::Navigation(k) => (None, cp_at(&nav.cps, k).filter(|_| n_at > k + 10)),
            Plan::Both(k) => {
                let (a, n) = (cp_at(&att.cps, k), cp_at(&nav.cps, k));
                if a.is_some() && n.is_some() && n_at > k + 10 {
                    (a, n)
                } else {
                    (None, None)
                }
            }
            Plan::FreshAttitude(_) | Plan::FreshNavigation(_) => (None, None),
        };
        let (kill_att, kill_nav) = (kill_att.cloned(), kill_nav.cloned());
        let fresh = match plan {
            Plan::FreshAttitude(k) if a_at > k => Some(true),
            Plan::FreshNavigation(k) if n_at > k => Some(false),
            _ => None,
        };
        if kill_att.is_some() || fresh == Some(true) {
            let new = match &kill_att {
                Some(cp) => Att::restore(o, cp),
                None => Att::fresh(o),
            };
            out.att_logs.push(std::mem::replace(&mut att, new).log);
            nav.att.switch();
            done = true;
        }
        if kill_nav.is_some() || fresh == Some(false) {
            let new = match &kill_nav {
                Some(cp) => Nav::restore(o, cp),
                None => Nav::fresh(o),
            };
            out.nav_logs.push(std::mem::replace(&mut nav, new).log);
            att.nav.switch();
            sup.switch();
            done = true;
        }
    }
    assert!(done, "{plan:?}: the stage was never replaced");
    out.att_logs.push(att.log);
    out.nav_logs.push(nav.log);
    out
}

fn text<T: std::fmt::Debug>(x: &T) -> String {
    // Debug of f64 is the shortest text that reads back to the same bits (and keeps −0.0).
    format!("{x:?}")
}

fn reference(o: &Options) -> &'static Outcome {
    static REF: OnceLock<HashMap<(usize, usize), &'static Outcome>> = OnceLock::new();
    let key = (o.att.feedback_lag, o.nav.republish);
    // Two option sets only: computed once each.
    let map = REF.get_or_init(|| {
        let mut m = HashMap::new();
        for (l, r) in [(16, 64), (64, 64)] {
            let out: &'static Outcome =
                Box::leak(Box::new(simulate(&options(l, r), Plan::Uninterrupted)));
            m.insert((l, r), out);
        }
        m
    });
    map[&key]
}

/// Every sample of every incarnation equals the uninterrupted one; the consumer saw exactly
/// the uninterrupted solutions.
fn check(o: &Options, plan: Plan) {
    let r = reference(o);
    let got = simulate(o, plan);
    let ref_att: HashMap<u64, String> = r.att_logs[0].iter().map(|s| (seq_a(s), text(s))).collect();
    let ref_nav: HashMap<u64, String> = r.nav_logs[0].iter().map(|s| (seq_n(s), text(s))).collect();
    assert!(got.att_logs.len() + got.nav_logs.len() >= 3, "{plan:?}");
    for log in &got.att_logs {
        for s in log {
            assert_eq!(
                ref_att[&seq_a(s)],
                text(s),
                "{plan:?}: attitude {}",
                seq_a(s)
            );
        }
    }
    for log in &got.nav_logs {
        for s in log {
            assert_eq!(
                ref_nav[&seq_n(s)],
                text(s),
                "{plan:?}: solution {}",
                seq_n(s)
            );
        }
    }
    // The replaced stages did work again, up to the end.
    if got.att_logs.len() == 2 {
        assert_eq!(got.att_logs[1].last().map(seq_a), Some(N), "{plan:?}");
        assert!(got.att_logs[1].len() > 100, "{plan:?}");
    }
    if got.nav_logs.len() == 2 {
        assert_eq!(got.nav_logs[1].last().map(seq_n), Some(N), "{plan:?}");
        assert!(got.nav_logs[1].len() > 100, "{plan:?}");
    }
    assert_eq!(got.solutions.len(), r.solutions.len(), "{plan:?}");
    for (a, b) in got.solutions.iter().zip(&r.solutions) {
        assert_eq!(text(a), text(b), "{plan:?}");
    }
}

#[test]
fn the_uninterrupted_run_navigates_checkpoints_at_every_cut_and_fits_the_payload() {
    let r = reference(&options(16, 64));
    let sols = &r.solutions;
    // START … N − 1 but the invalid sample, and the end.
    assert_eq!(sols.len() as u64, N - START - 1 + 1);
    assert_eq!(sols[0].header.imu_seq, START);
    assert!(sols.last().unwrap().header.is_end_of_stream());
    assert!(sols.iter().all(|s| s.header.imu_seq != INVALID));
    let aided = sols
        .iter()
        .filter(|s| s.flags & NAV_HEIGHT_AIDED != 0)
        .count();
    assert_eq!(aided, sols.len() - 1);
    // The cuts are passed on.
    let cuts: Vec<u64> = sols
        .iter()
        .filter(|s| s.header.flags & HEADER_CUT != 0)
        .map(seq_n)
        .collect();
    assert_eq!(
        cuts,
        (50..N).step_by(CUT_EVERY as usize).collect::<Vec<_>>()
    );
    // The road vehicle is where it should be (a sanity check of the set-up, not of accuracy).
    let traj = RoadVehicle::standard(Ellipsoid::WGS84, 0.9, 0.2, 100.0, 0.4);
    let last = sols[sols.len() - 2];
    let st = true_state(&traj, N as f64 * DT, &Ellipsoid::WGS84);
    assert!(
        (last.lat - st.lat).abs() * 6.4e6 < 1.0,
        "{} {}",
        last.lat,
        st.lat
    );
    assert!(nalgebra::Vector3::from(last.vel_enu).norm() > 5.0);
    for (o, (l, rp)) in [(options(16, 64), (16, 64)), (options(64, 64), (64, 64))] {
        let (a, n) = &reference(&o).largest;
        let att: AttitudeCheckpoint = from_bytes(a, "attitude").unwrap();
        let nav: NavigationCheckpoint = from_bytes(n, "navigation").unwrap();
        let (wa, wn) = (
            wire_bytes(StageId::Attitude, &att),
            wire_bytes(StageId::Navigation, &nav),
        );
        println!(
            "checkpoint sizes, lag {l}, republish {rp}: attitude state {} B ({wa} B with the \
             runtime's part), navigation state {} B ({wn} B)",
            a.len(),
            n.len()
        );
        // Room to spare (larger sequence numbers and times take a few more bytes).
        assert!(wa + 1024 < CHECKPOINT_BYTES, "attitude {wa} B");
        assert!(wn + 1024 < CHECKPOINT_BYTES, "navigation {wn} B");
    }
}

/// The size of the whole checkpoint on the wire, with a runtime part as large as it gets
/// (counters and positions at 9-byte varints, the stage's three inputs and one output).
fn wire_bytes<S: serde::Serialize>(stage: StageId, state: &S) -> usize {
    let big = u64::MAX / 3;
    let name = |t: &str| format!("ins/v1/{t}");
    let runtime = RuntimePart {
        counts: Counts {
            received: big,
            published: big,
            lost_hop: big,
            lost_excluded: big,
            errors: big,
            undelivered: big,
            duplicates: big,
            imu_gaps: big,
            imu_bad_status: big,
        },
        outputs: vec![(name("navigation/solution"), big)],
        inputs: ["imu/corrected", "supervisor/mode", "navigation/solution"]
            .iter()
            .map(|t| {
                let at = InputPosition {
                    key: big,
                    stream_seq: big,
                };
                (name(t), Some(at))
            })
            .collect(),
    };
    let cp = encode(stage, "navigation", 1, big, i64::MAX, &runtime, state).unwrap();
    cp.bytes().len()
}

#[test]
fn a_the_attitude_restored_alone_continues_bit_identically() {
    let o = options(16, 64);
    // Before the start, in the first L samples, right after the invalid sample, later.
    for k in [0, 50, 350, 1200] {
        check(&o, Plan::Attitude(k));
    }
}

#[test]
fn b_the_navigation_restored_alone_continues_bit_identically() {
    let o = options(16, 64);
    for k in [50, 350, 1200] {
        check(&o, Plan::Navigation(k));
    }
}

#[test]
fn c_both_restored_at_the_same_cut_continue_bit_identically() {
    for o in [options(16, 64), options(64, 64)] {
        for k in [50, 350, 1200] {
            check(&o, Plan::Both(k));
        }
    }
}

#[test]
fn d_e_a_fresh_successor_starts_again_at_the_commanded_sample_bit_identically() {
    let o = options(16, 64);
    check(&o, Plan::FreshAttitude(START + 5));
    check(&o, Plan::FreshNavigation(START + 5));
}
