//! The shared-memory sample types that the INS stages exchange over iceoryx2, and the services
//! that carry them.
//!
//! Every type here is `#[repr(C)]`, fixed size and plain data (`Copy`, no pointers), so it can be
//! written once into shared memory and read in place by any process. Each carries a [`Header`]
//! that traces it back to the IMU sample it derives from, so gaps and latency can be followed end
//! to end. Type names are pinned with a version (`ins::RawImu/v1`) and every type has a layout
//! [fingerprint](layout::Layout) that the runtime checks when it opens a service: a stage built
//! from another version of this crate is refused with a clear error, never misread.
//!
//! The services, their names (`ins/v1/…`) and their limits live in one place, [`topics`].
//!
//! Units are SI and radians; the navigation frame is ENU, the body frame right-forward-up
//! (see `ALGORITHMS.md`).
pub mod layout;
pub mod topics;

pub use topics::{Delivery, Order, Topic, TopicSpec};

// The derive emits `unsafe impl ZeroCopySend`, naming the trait unqualified.
use iceoryx2::prelude::ZeroCopySend;

/// Version of the wire protocol; part of every service name.
pub const PROTOCOL_VERSION: u32 = 1;

/// Identifies the stage that produced a sample (the `stage` field of [`Header`]).
#[repr(u16)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StageId {
    /// Not set.
    Unknown = 0,
    /// The sensor driver (simulator or replay).
    Driver = 1,
    /// Error compensation.
    Calibration = 2,
    /// Coarse/fine leveling and gyrocompassing.
    Alignment = 3,
    /// Strapdown attitude update.
    Attitude = 4,
    /// Velocity and position update.
    Navigation = 5,
    /// Health monitoring.
    Health = 6,
    /// The supervisor (`ins`).
    Supervisor = 7,
    /// A diagnostic or test tool.
    Tool = 8,
    /// GNSS/INS aiding (the error-state Kalman filter).
    Aiding = 9,
}

impl StageId {
    /// All stage ids, in pipeline order.
    pub const ALL: [StageId; 10] = [
        StageId::Unknown,
        StageId::Driver,
        StageId::Calibration,
        StageId::Alignment,
        StageId::Attitude,
        StageId::Navigation,
        StageId::Health,
        StageId::Supervisor,
        StageId::Tool,
        StageId::Aiding,
    ];

    /// The id from its wire value; `None` for a value this version does not know.
    pub fn from_wire(value: u16) -> Option<StageId> {
        Self::ALL.get(value as usize).copied()
    }

    /// Lower-case name as used in launch files and logs.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Unknown => "unknown",
            StageId::Driver => "driver",
            StageId::Calibration => "calibration",
            StageId::Alignment => "alignment",
            StageId::Attitude => "attitude",
            StageId::Navigation => "navigation",
            StageId::Health => "health",
            StageId::Supervisor => "supervisor",
            StageId::Tool => "tool",
            StageId::Aiding => "aiding",
        }
    }
}

/// Header flag: the producer will send nothing more on this service (end of a replay). The
/// sample carries no data; its `imu_seq` is one past the last data sample.
pub const HEADER_END_OF_STREAM: u32 = 1;
/// Header flag (with [`HEADER_END_OF_STREAM`]): the stream ended because its producer hit an
/// error (bad input); what was published before stays valid.
pub const HEADER_STREAM_ERROR: u32 = 2;
/// Header flag: a checkpoint cut. The driver sets it on the samples where a new interval of
/// the checkpoint cadence (sample time) begins; every stage passes it on with the samples it
/// derives and publishes its checkpoint after processing such a sample, so the checkpoints of
/// all stages fall on the same samples (README "Recovery").
pub const HEADER_CUT: u32 = 4;
/// Header flag (attitude samples): samples were missing before this one and the attitude
/// stage bridged the gap, integrating the sample's own rate over the missing time as well
/// (`dt` covers the gap and the sample).
pub const HEADER_GAP_BRIDGED: u32 = 8;

wire_type! {
    /// The header every sample carries.
    pub struct Header as "ins::Header/v1" {
        /// Sequence number of the IMU sample this sample derives from (the driver's count,
        /// starting at 0).
        pub imu_seq: u64,
        /// Sensor time of that IMU sample (end of its interval) in ns.
        pub sensor_time_ns: i64,
        /// Per-publisher sequence number on this service, without gaps: a jump means samples
        /// were dropped between publisher and subscriber.
        pub stream_seq: u64,
        /// CLOCK_MONOTONIC time in ns when the driver published the originating IMU sample.
        pub origin_mono_ns: u64,
        /// CLOCK_MONOTONIC time in ns when this sample was published.
        pub publish_mono_ns: u64,
        /// Producing stage ([`StageId`] as `u16`).
        pub stage: u16,
        /// Padding, zero.
        pub reserved: u16,
        /// `HEADER_*` flags.
        pub flags: u32,
    }
}

impl Header {
    /// The producing stage, if this version knows it.
    pub fn stage_id(&self) -> Option<StageId> {
        StageId::from_wire(self.stage)
    }

    /// Whether the producer marked the end of its stream.
    pub fn is_end_of_stream(&self) -> bool {
        self.flags & HEADER_END_OF_STREAM != 0
    }
}

/// IMU status flag: an axis was saturated (value clamped at the sensor range).
pub const IMU_SATURATED: u32 = 1;
/// IMU status flag: the sample is invalid (the sensor reported an error); do not use it.
pub const IMU_INVALID: u32 = 2;
/// IMU status flag: one or more samples are missing before this one.
pub const IMU_GAP_BEFORE: u32 = 4;

wire_type! {
    /// One raw IMU increment sample as the driver reads or simulates it, body frame (RFU).
    pub struct RawImu as "ins::RawImu/v1" {
        /// Header; `imu_seq` is this sample's own sequence number.
        pub header: Header,
        /// Angle increment ∫ω_ib^b dt over the interval [rad].
        pub dtheta: [f64; 3],
        /// Velocity increment ∫f^b dt over the interval [m/s].
        pub dv: [f64; 3],
        /// Length of the sample interval [s].
        pub dt: f64,
        /// `IMU_*` status flags.
        pub status: u32,
        /// Padding, zero.
        pub reserved: u32,
    }
}

wire_type! {
    /// An IMU increment sample after error compensation and mounting correction.
    pub struct CorrectedImu as "ins::CorrectedImu/v1" {
        /// Header, copied from the raw sample except `stage`, `stream_seq`, `publish_mono_ns`.
        pub header: Header,
        /// Compensated angle increment, body frame [rad].
        pub dtheta: [f64; 3],
        /// Compensated velocity increment, body frame [m/s].
        pub dv: [f64; 3],
        /// Length of the sample interval [s].
        pub dt: f64,
        /// `IMU_*` status flags of the raw sample.
        pub status: u32,
        /// Padding, zero.
        pub reserved: u32,
        /// Fingerprint of the calibration applied (0: identity).
        pub calibration_id: u64,
    }
}

/// System mode as sequenced by the supervisor (also the alignment phase).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    /// Nothing commanded yet.
    Idle = 0,
    /// Roll and pitch from the mean specific force.
    CoarseLeveling = 1,
    /// Leveling feedback loop.
    FineLeveling = 2,
    /// Azimuth loop.
    Gyrocompassing = 3,
    /// Strapdown navigation.
    Navigate = 4,
    /// Stopped after a fault (see the health status).
    Fault = 5,
    /// Heading from GNSS motion (a unit that cannot gyrocompass): the attitude is integrated
    /// from the leveled one until the course over ground of a moving vehicle gives the
    /// heading.
    GnssHeading = 6,
}

impl Mode {
    /// The mode from its wire value.
    pub fn from_wire(value: u32) -> Option<Mode> {
        Some(match value {
            0 => Mode::Idle,
            1 => Mode::CoarseLeveling,
            2 => Mode::FineLeveling,
            3 => Mode::Gyrocompassing,
            4 => Mode::Navigate,
            5 => Mode::Fault,
            6 => Mode::GnssHeading,
            _ => return None,
        })
    }

    /// Snake-case name as used in `solution.csv` and launch files.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Idle => "idle",
            Mode::CoarseLeveling => "coarse_leveling",
            Mode::FineLeveling => "fine_leveling",
            Mode::Gyrocompassing => "gyrocompassing",
            Mode::Navigate => "navigate",
            Mode::Fault => "fault",
            Mode::GnssHeading => "gnss_heading",
        }
    }
}

/// Alignment flag: the current phase has converged by its own measures.
pub const ALIGN_CONVERGED: u32 = 1;
/// Alignment flag: motion beyond disturbance detected (the vehicle moves); the attitude was
/// not updated from it.
pub const ALIGN_MOTION_DETECTED: u32 = 2;
/// Alignment flag: result degraded (e.g. gyrocompassing at high latitude), see `reason`.
pub const ALIGN_DEGRADED: u32 = 4;
/// Alignment flag: the phase was refused (e.g. gyrocompassing beyond ~80° latitude).
pub const ALIGN_REFUSED: u32 = 8;
/// Alignment flag: a checkpoint. The alignment stage processes nothing more until the
/// supervisor answers with a [`ModeCommand`] whose `header.imu_seq` is this report's
/// `imu_seq + 1` (the same phase to continue, another to switch). Checkpoints fall on fixed
/// sample times, so the sequence does not depend on how fast the data is replayed.
pub const ALIGN_CHECKPOINT: u32 = 16;

wire_type! {
    /// State of the alignment after one input sample.
    pub struct AlignmentState as "ins::AlignmentState/v2" {
        /// Header of the input sample it was computed from.
        pub header: Header,
        /// Current phase ([`Mode`] as `u32`).
        pub phase: u32,
        /// `ALIGN_*` flags.
        pub flags: u32,
        /// Attitude estimate q_b^n (w, x, y, z).
        pub q_bn: [f64; 4],
        /// Roll, pitch, heading [rad] of the estimate.
        pub euler: [f64; 3],
        /// 1σ of roll, pitch, heading [rad].
        pub sigma: [f64; 3],
        /// Residual horizontal specific force in the computed frame [m/s²].
        pub residual_accel: f64,
        /// Recent heading rate of change [rad/s] (convergence of the azimuth loop).
        pub heading_rate: f64,
        /// Sample time spent in the current phase [s].
        pub time_in_phase: f64,
        /// Reason code for `ALIGN_DEGRADED`/`ALIGN_REFUSED`/`ALIGN_MOTION_DETECTED` (0: none).
        pub reason: u32,
        /// Padding, zero.
        pub reserved: u32,
        /// With [`ALIGN_HAS_STATE`]: latitude, longitude [rad], height [m] at this sample (the
        /// heading from GNSS motion navigates from the fix that gave the heading).
        pub position: [f64; 3],
        /// With [`ALIGN_HAS_STATE`]: velocity East, North, Up [m/s] at this sample.
        pub vel_enu: [f64; 3],
        /// Sensor bias estimates of the alignment (gyro x, y, z [rad/s]; accelerometer x, y,
        /// z [m/s²]), zero when it has none.
        pub sensor_bias: [f64; 6],
        /// 1σ of the position East, North, Up [m] (with [`ALIGN_HAS_STATE`]).
        pub sigma_position: [f64; 3],
        /// 1σ of the velocity East, North, Up [m/s] (with [`ALIGN_HAS_STATE`]).
        pub sigma_velocity: [f64; 3],
        /// 1σ of the gyro bias [rad/s] and of the accelerometer bias along the vertical
        /// [m/s²] of `sensor_bias` (zero: unknown).
        pub sigma_sensor: [f64; 2],
        /// The rest the leveling came from: roll, pitch, heading [rad] and the mean specific
        /// force, body [m/s²] (with [`ALIGN_HAS_STATE`]; the filter's tilt/bias correlation).
        pub rest: [f64; 6],
    }
}

/// Alignment flag: `position`, `vel_enu` and their σ hold the navigation state at this sample
/// (from GNSS), not the site at rest.
pub const ALIGN_HAS_STATE: u32 = 32;

wire_type! {
    /// Attitude after one strapdown update, and the specific-force velocity increment in the
    /// navigation frame for the navigation stage.
    pub struct AttitudeSample as "ins::AttitudeSample/v1" {
        /// Header of the input sample.
        pub header: Header,
        /// Attitude q_b^n (w, x, y, z), n being the mechanization frame (the wander frame in
        /// the wander-azimuth mechanization).
        pub q_bn: [f64; 4],
        /// Rotation- and sculling-compensated specific-force velocity increment in the
        /// mechanization frame [m/s].
        pub dv_n: [f64; 3],
        /// Sample interval [s].
        pub dt: f64,
        /// Mode ([`Mode`] as `u32`).
        pub mode: u32,
        /// Padding, zero.
        pub reserved: u32,
    }
}

/// Navigation flag: the vertical channel holds a height (no height aiding).
pub const NAV_HEIGHT_HELD: u32 = 1;
/// Navigation flag: the vertical channel is damped by height aiding.
pub const NAV_HEIGHT_AIDED: u32 = 2;
/// Navigation flag: an input problem (gap, invalid sample) affected this solution.
pub const NAV_INPUT_DEGRADED: u32 = 4;
/// Navigation flag: the state was restored from a previous instance after a restart.
pub const NAV_RESTORED: u32 = 8;
/// Navigation flag: samples were missing before this solution; the increments over the gap
/// were estimated from the sample's rate ([`HEADER_GAP_BRIDGED`]).
pub const NAV_GAP_BRIDGED: u32 = 16;

/// Capacity of [`NavSolution::state`] in `f64` words.
pub const NAV_STATE_WORDS: usize = 64;

wire_type! {
    /// Navigation solution, with the full internal state a restarted stage needs to resume.
    pub struct NavSolution as "ins::NavSolution/v2" {
        /// Header of the input sample.
        pub header: Header,
        /// Geodetic latitude [rad].
        pub lat: f64,
        /// Longitude [rad].
        pub lon: f64,
        /// Height above the ellipsoid [m].
        pub height: f64,
        /// Velocity East, North, Up [m/s].
        pub vel_enu: [f64; 3],
        /// Attitude q_b^n, ENU (w, x, y, z).
        pub q_bn: [f64; 4],
        /// Roll, pitch, true heading [rad].
        pub euler: [f64; 3],
        /// Absolute angular rate ω_in^n of the mechanization frame at this solution, in that
        /// frame [rad/s]: what the attitude stage needs for its frame-rate compensation.
        pub frame_rate: [f64; 3],
        /// Mode ([`Mode`] as `u32`).
        pub mode: u32,
        /// `NAV_*` flags.
        pub flags: u32,
        /// Number of valid words in `state`.
        pub state_len: u32,
        /// Version of the state layout in `state`.
        pub state_version: u32,
        /// Opaque mechanization state (see the navigation core), 8 × 8 words.
        pub state: [[f64; 8]; 8],
        /// 1σ of the position East, North, Up [m] by the aiding filter (zero without aiding),
        /// as of its last correction message at or before this sample.
        pub sigma_enu: [f64; 3],
        /// 1σ of the heading [rad] by the aiding filter (zero without aiding).
        pub sigma_heading: f64,
        /// `AIDING_*` status bits (zero without aiding).
        pub aiding: u32,
        /// Padding, zero.
        pub reserved: u32,
        /// Sample time since the last GNSS measurement the filter used [s] (0 while aided).
        pub coasting_s: f64,
    }
}

/// Aiding status: a GNSS measurement was used within the coasting limit.
pub const AIDING_AIDED: u32 = 1;
/// Aiding status: no GNSS measurement used for longer than the coasting limit (an outage).
pub const AIDING_COASTING: u32 = 2;
/// Aiding status: the stationary detector holds (zero-velocity updates).
pub const AIDING_STATIONARY: u32 = 4;
/// Aiding status: the solution is aided at all (the filter runs).
pub const AIDING_ON: u32 = 8;

/// Mode command flag: `attitude`/`position`/`velocity` carry the initial state to start from.
pub const CMD_HAS_INITIAL_STATE: u32 = 1;

wire_type! {
    /// Truth of a simulated sample (position, velocity, attitude at the end of the interval),
    /// from the simulator, so that any stage can be scored.
    pub struct TruthSample as "ins::TruthSample/v1" {
        /// Header of the IMU sample it belongs to.
        pub header: Header,
        /// Geodetic latitude [rad].
        pub lat: f64,
        /// Longitude [rad].
        pub lon: f64,
        /// Height above the ellipsoid [m].
        pub height: f64,
        /// Velocity East, North, Up [m/s].
        pub vel_enu: [f64; 3],
        /// Attitude q_b^n, ENU (w, x, y, z).
        pub q_bn: [f64; 4],
        /// Roll, pitch, true heading [rad].
        pub euler: [f64; 3],
    }
}

wire_type! {
    /// A mode command from the supervisor. `header.imu_seq` is the first IMU sample the
    /// command applies to.
    pub struct ModeCommand as "ins::ModeCommand/v2" {
        /// Header; `imu_seq` is the first IMU sample the command applies to.
        pub header: Header,
        /// Increasing command number.
        pub command_id: u64,
        /// Commanded mode ([`Mode`] as `u32`).
        pub mode: u32,
        /// `CMD_*` flags.
        pub flags: u32,
        /// Initial attitude q_b^n (w, x, y, z).
        pub q_bn: [f64; 4],
        /// Initial latitude, longitude [rad], height [m].
        pub position: [f64; 3],
        /// Initial velocity East, North, Up [m/s].
        pub vel_enu: [f64; 3],
        /// Initial sensor bias estimates (gyro x, y, z [rad/s]; accelerometer x, y, z [m/s²]):
        /// the attitude stage compensates them from the first sample navigated.
        pub sensor_bias: [f64; 6],
        /// 1σ of the initial roll, pitch, heading [rad] (zero: unknown, the filter's default).
        pub sigma_attitude: [f64; 3],
        /// 1σ of the initial position East, North, Up [m] (zero: unknown).
        pub sigma_position: [f64; 3],
        /// 1σ of the initial velocity East, North, Up [m/s] (zero: unknown).
        pub sigma_velocity: [f64; 3],
        /// 1σ of the initial gyro bias [rad/s] and vertical accelerometer bias [m/s²] (zero:
        /// unknown).
        pub sigma_sensor: [f64; 2],
        /// The rest of the leveling: roll, pitch, heading [rad], mean specific force, body
        /// [m/s²] (zero: none).
        pub rest: [f64; 6],
    }
}

wire_type! {
    /// An external height measurement (barometric or radio altimeter).
    pub struct HeightAiding as "ins::HeightAiding/v1" {
        /// Header; `sensor_time_ns` is the measurement time.
        pub header: Header,
        /// Height above the ellipsoid [m].
        pub height: f64,
        /// 1σ of the measurement [m].
        pub sigma: f64,
    }
}

/// GNSS fix flag: `vel_enu` holds a velocity (horizontal at least).
pub const GNSS_HAS_VELOCITY: u32 = 1;
/// GNSS fix flag: the velocity's Up component is measured too.
pub const GNSS_HAS_VERTICAL_VELOCITY: u32 = 2;
/// GNSS fix flag: `sigma_enu` holds the receiver's position σ.
pub const GNSS_HAS_SIGMA: u32 = 4;
/// GNSS fix flag: `sigma_vel_enu` holds the receiver's velocity σ.
pub const GNSS_HAS_VELOCITY_SIGMA: u32 = 8;
/// GNSS sample flag: not a fix but a progress mark. It says that no fix comes before the IMU
/// sample `header.imu_seq` other than those published already, so that a consumer that
/// waits for the fixes of a sample need not wait for the next fix through an outage. The
/// driver publishes one when a sample starts a new quarter second of sensor time and no fix
/// came before it.
pub const GNSS_MARK: u32 = 16;

/// GNSS fix quality (the `quality` field): unknown or other.
pub const GNSS_QUALITY_OTHER: u32 = 0;
/// GNSS fix quality: RTK fixed.
pub const GNSS_QUALITY_FIXED: u32 = 1;
/// GNSS fix quality: RTK float.
pub const GNSS_QUALITY_FLOAT: u32 = 2;
/// GNSS fix quality: SBAS.
pub const GNSS_QUALITY_SBAS: u32 = 3;
/// GNSS fix quality: differential (DGPS).
pub const GNSS_QUALITY_DGPS: u32 = 4;
/// GNSS fix quality: single point.
pub const GNSS_QUALITY_SINGLE: u32 = 5;
/// GNSS fix quality: precise point positioning.
pub const GNSS_QUALITY_PPP: u32 = 6;

wire_type! {
    /// A GNSS fix as the aiding stage takes it, in the IMU's time scale.
    pub struct GnssFix as "ins::GnssFix/v1" {
        /// Header; `sensor_time_ns` is the fix's time of validity on the IMU's time scale, and
        /// `imu_seq` the first IMU sample published after it (a replay interleaves the fixes
        /// with the IMU samples by time, so any consumer sees them at the same sample).
        pub header: Header,
        /// Geodetic latitude [rad].
        pub lat: f64,
        /// Longitude [rad].
        pub lon: f64,
        /// Height above the ellipsoid [m].
        pub height: f64,
        /// Position 1σ East, North, Up [m] (with [`GNSS_HAS_SIGMA`]).
        pub sigma_enu: [f64; 3],
        /// Velocity East, North, Up [m/s] (with [`GNSS_HAS_VELOCITY`]).
        pub vel_enu: [f64; 3],
        /// Velocity 1σ East, North, Up [m/s] (with [`GNSS_HAS_VELOCITY_SIGMA`]).
        pub sigma_vel_enu: [f64; 3],
        /// `GNSS_QUALITY_*`.
        pub quality: u32,
        /// `GNSS_*` flags.
        pub flags: u32,
        /// Satellites used (0: unknown).
        pub satellites: u32,
        /// Padding, zero.
        pub reserved: u32,
        /// Line of the source file (0: a live source).
        pub source_line: u64,
    }
}

/// Aiding correction flag: the item carries a correction to apply (else only `valid_through`
/// and the status).
pub const CORRECTION_APPLY: u32 = 1;

wire_type! {
    /// A correction of the aiding filter for the attitude and navigation stages, or only the
    /// promise that no other correction comes for samples up to `valid_through`. A stage
    /// processes sample k only once it holds an item with `valid_through >= k` (or the end of
    /// the stream), and applies a correction after its own step of sample `header.imu_seq`, so
    /// the corrections fall on the same samples at any replay speed.
    pub struct AidingCorrection as "ins::AidingCorrection/v1" {
        /// Header; `imu_seq` is the sample after whose step the correction applies.
        pub header: Header,
        /// The sample at which the filter computed it.
        pub computed_at: u64,
        /// No correction but those published applies at any sample up to this one.
        pub valid_through: u64,
        /// `CORRECTION_*` flags.
        pub flags: u32,
        /// `AIDING_*` status at `computed_at`.
        pub status: u32,
        /// Position error East, North, Up [m] (estimated minus true: removed).
        pub dr_enu: [f64; 3],
        /// Velocity error East, North, Up [m/s].
        pub dv_enu: [f64; 3],
        /// Attitude error φ, ENU [rad]: the true attitude is the computed one turned on the
        /// left by this rotation vector.
        pub phi: [f64; 3],
        /// Residual gyro bias [rad/s], body.
        pub gyro_bias: [f64; 3],
        /// Residual accelerometer bias [m/s²], body.
        pub accel_bias: [f64; 3],
        /// Residual gyro scale factor error, body axes.
        pub gyro_scale: [f64; 3],
        /// Residual accelerometer scale factor error, body axes.
        pub accel_scale: [f64; 3],
        /// Position 1σ East, North, Up [m] at `computed_at`.
        pub sigma_enu: [f64; 3],
        /// Heading 1σ [rad] at `computed_at`.
        pub sigma_heading: f64,
        /// Sample time since the last GNSS measurement used [s].
        pub coasting_s: f64,
    }
}

/// Stage lifecycle state reported in the heartbeat.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StageState {
    /// Creating its ports.
    Starting = 0,
    /// Connected to all inputs: ready for lossless data.
    Ready = 1,
    /// Processing samples.
    Running = 2,
    /// Saw the end of its input stream and flushed its outputs.
    Finished = 3,
    /// Shutting down after a termination request.
    Stopping = 4,
    /// Stopped after an error.
    Failed = 5,
}

impl StageState {
    /// The state from its wire value.
    pub fn from_wire(value: u32) -> Option<StageState> {
        Some(match value {
            0 => StageState::Starting,
            1 => StageState::Ready,
            2 => StageState::Running,
            3 => StageState::Finished,
            4 => StageState::Stopping,
            5 => StageState::Failed,
            _ => return None,
        })
    }
}

/// Maximum length of [`Heartbeat::instance`] in bytes.
pub const INSTANCE_NAME_LEN: usize = 32;

wire_type! {
    /// Periodic liveness and statistics report of one stage.
    pub struct Heartbeat as "ins::Heartbeat/v2" {
        /// Header; `imu_seq`/`sensor_time_ns` of the last input processed.
        pub header: Header,
        /// Instance name of the stage (UTF-8, zero-padded), as named in the launch file.
        pub instance: [u8; INSTANCE_NAME_LEN],
        /// Process id.
        pub pid: u32,
        /// Lifecycle state ([`StageState`] as `u32`).
        pub state: u32,
        /// Heartbeat counter of this instance.
        pub beat: u64,
        /// Samples received on all inputs.
        pub received: u64,
        /// Samples published on all outputs.
        pub published: u64,
        /// Samples lost: sequence gaps seen on inputs plus deliveries a publisher gave up.
        pub dropped: u64,
        /// Errors (bad samples, failed sends).
        pub errors: u64,
        /// Mean processing time per wake-up over the last heartbeat period [ns].
        pub proc_mean_ns: u64,
        /// Maximum processing time per wake-up over the last heartbeat period [ns].
        pub proc_max_ns: u64,
        /// IMU samples its upstream published on an input that never arrived here (sequence
        /// gaps of one publisher on an input ordered by `imu_seq`).
        pub lost_hop: u64,
        /// IMU samples it received but did not reflect in its output (unusable, overflow).
        pub lost_excluded: u64,
        /// How long its main thread has made no progress without waiting on a full lossless
        /// subscriber [ms]: a hung stage (the heartbeat comes from a thread of its own).
        pub unresponsive_ms: u64,
        /// How long its main thread has waited on a full lossless subscriber [ms] (0: not
        /// waiting): back-pressure, which is not a fault of this stage.
        pub blocked_ms: u64,
        /// The service it waits on (index into `topics::ALL_TOPICS` plus one; 0: none).
        pub blocked_topic: u32,
        /// Padding, zero.
        pub reserved: u32,
        /// Low 64 bits of the port id of the subscriber it waits on, to be found among the
        /// `input_ports` of the other stages' heartbeats.
        pub blocked_receiver: u64,
        /// Low 64 bits of the port ids of this stage's own subscribers (0: unused).
        pub input_ports: [u64; 8],
        /// The service of each input in `input_ports` (index into `topics::ALL_TOPICS` plus
        /// one; 0: unused).
        pub input_topics: [u32; 8],
        /// For each input in `input_ports`: CLOCK_MONOTONIC time [ns] of the start of its last
        /// receive, when it connected to every publisher that existed then; a restarted
        /// producer waits for its consumers' inputs to pass its own start (README "Recovery").
        pub input_polled_ns: [u64; 8],
        /// The sample after the last checkpoint it published (0: none yet).
        pub checkpoint_next: u64,
        /// The sample it resumed at from a checkpoint (0: fresh start).
        pub restored_next: u64,
        /// IMU samples flagged [`IMU_GAP_BEFORE`] among those it took (the stage that takes the
        /// raw IMU stream counts them).
        pub imu_gaps: u64,
        /// IMU samples flagged saturated or invalid among those it took.
        pub imu_bad_status: u64,
        /// Latency from the driver's publishing of the IMU sample to this stage's taking of
        /// the sample derived from it, p50 over its last 1024 samples [ns] (0: none).
        pub latency_p50_ns: u64,
        /// The same, p99 [ns].
        pub latency_p99_ns: u64,
    }
}

impl Heartbeat {
    /// Sets the instance name, truncated to [`INSTANCE_NAME_LEN`] bytes on a char boundary.
    pub fn set_instance(&mut self, name: &str) {
        self.instance = instance_bytes(name);
    }

    /// The instance name.
    pub fn instance_name(&self) -> &str {
        instance_str(&self.instance)
    }
}

/// Capacity of [`Checkpoint::data`] in bytes.
pub const CHECKPOINT_BYTES: usize = 32 * 32 * 32;

wire_type! {
    /// A stage's whole state after one IMU sample, serialized (bincode), so that a restarted
    /// stage resumes exactly there. The supervisor keeps the latest one of every stage and
    /// hands it to the successor (README "Recovery").
    pub struct Checkpoint as "ins::Checkpoint/v2" {
        /// Header; `imu_seq` is the first sample *not* covered (the one to resume at),
        /// `sensor_time_ns` the time of the last one covered.
        pub header: Header,
        /// Instance name of the stage (UTF-8, zero-padded).
        pub instance: [u8; INSTANCE_NAME_LEN],
        /// Valid bytes in `data`.
        pub len: u32,
        /// Version of the stage's state format.
        pub format: u32,
        /// The serialized state, `len` bytes.
        pub data: [[[u8; 32]; 32]; 32],
    }
}

impl Checkpoint {
    /// The serialized state.
    pub fn bytes(&self) -> &[u8] {
        let all = self.data.as_flattened().as_flattened();
        &all[..(self.len as usize).min(CHECKPOINT_BYTES)]
    }

    /// Stores `bytes` as the state; `false` (and nothing stored) if they do not fit.
    pub fn set_bytes(&mut self, bytes: &[u8]) -> bool {
        if bytes.len() > CHECKPOINT_BYTES {
            return false;
        }
        self.data.as_flattened_mut().as_flattened_mut()[..bytes.len()].copy_from_slice(bytes);
        self.len = bytes.len() as u32;
        true
    }

    /// Sets the instance name (see [`Heartbeat::set_instance`]).
    pub fn set_instance(&mut self, name: &str) {
        self.instance = instance_bytes(name);
    }

    /// The instance name.
    pub fn instance_name(&self) -> &str {
        instance_str(&self.instance)
    }
}

fn instance_bytes(name: &str) -> [u8; INSTANCE_NAME_LEN] {
    let mut out = [0; INSTANCE_NAME_LEN];
    let mut end = name.len().min(INSTANCE_NAME_LEN);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&name.as_bytes()[..end]);
    out
}

fn instance_str(bytes: &[u8; INSTANCE_NAME_LEN]) -> &str {
    let end = bytes
        .iter()
        .position(|&b| b == 0)
        .unwrap_or(INSTANCE_NAME_LEN);
    std::str::from_utf8(&bytes[..end]).unwrap_or("<invalid utf-8>")
}

/// Health level: everything nominal.
pub const HEALTH_OK: u32 = 0;
/// Health level: degraded (gaps, high latency, a stage restarting), the solution goes on.
pub const HEALTH_DEGRADED: u32 = 1;
/// Health level: a fault the supervisor must act on (IMU stream stopped, stage stale).
pub const HEALTH_FAULT: u32 = 2;

/// Health problem: the IMU stream stopped (no sample within the timeout).
pub const PROBLEM_IMU_STOPPED: u32 = 1;
/// Health problem: a stage's heartbeat is stale.
pub const PROBLEM_STAGE_STALE: u32 = 2;
/// Health problem: gaps in the IMU stream.
pub const PROBLEM_IMU_GAPS: u32 = 4;
/// Health problem: IMU saturated or invalid samples.
pub const PROBLEM_IMU_STATUS: u32 = 8;
/// Health problem: samples dropped between stages.
pub const PROBLEM_DROPPED: u32 = 16;
/// Health problem: end-to-end latency above its limit.
pub const PROBLEM_LATENCY: u32 = 32;

/// Number of stage slots in [`HealthStatus`], indexed by [`StageId`] as `usize`.
pub const HEALTH_STAGE_SLOTS: usize = 10;

wire_type! {
    /// Health of one stage as seen by the health monitor.
    pub struct StageHealth as "ins::StageHealth/v1" {
        /// Whether a heartbeat of this stage was ever seen (1) or not (0).
        pub seen: u32,
        /// Whether the heartbeat is stale (1) or fresh (0).
        pub stale: u32,
        /// Last reported [`StageState`].
        pub state: u32,
        /// Process id of the last heartbeat.
        pub pid: u32,
        /// Age of the last heartbeat [ns].
        pub heartbeat_age_ns: u64,
        /// Last reported processing time, mean [ns].
        pub proc_mean_ns: u64,
        /// Last reported processing time, max [ns].
        pub proc_max_ns: u64,
        /// Last reported dropped count.
        pub dropped: u64,
        /// Last reported error count.
        pub errors: u64,
    }
}

wire_type! {
    /// System health as published by the health stage.
    pub struct HealthStatus as "ins::HealthStatus/v1" {
        /// Header of the last IMU sample seen.
        pub header: Header,
        /// `HEALTH_*` level.
        pub level: u32,
        /// `PROBLEM_*` bits.
        pub problems: u32,
        /// Measured IMU sample rate over the last window [Hz] (sample time).
        pub imu_rate_hz: f64,
        /// IMU samples seen.
        pub imu_samples: u64,
        /// Gaps in the IMU stream (flagged or sequence jumps).
        pub imu_gaps: u64,
        /// Saturated or invalid IMU samples.
        pub imu_bad_status: u64,
        /// End-to-end latency driver → navigation, p50 over the last window [ns].
        pub latency_p50_ns: u64,
        /// End-to-end latency driver → navigation, p99 over the last window [ns].
        pub latency_p99_ns: u64,
        /// Per-stage health, indexed by [`StageId`].
        pub stages: [StageHealth; HEALTH_STAGE_SLOTS],
    }
}

/// A sample that carries a [`Header`].
pub trait Stamped {
    /// The header.
    fn header(&self) -> &Header;
    /// The header, for the publisher to fill in.
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! stamped {
    ($($t:ty),*) => {
        $(impl Stamped for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        })*
    };
}
stamped!(
    RawImu,
    CorrectedImu,
    AlignmentState,
    AttitudeSample,
    NavSolution,
    ModeCommand,
    HeightAiding,
    GnssFix,
    AidingCorrection,
    Heartbeat,
    HealthStatus,
    TruthSample,
    Checkpoint
);

#[cfg(test)]
mod tests {
    use super::layout::Layout;
    use super::*;

    #[test]
    fn fingerprints_differ_between_types() {
        let all = [
            Header::FINGERPRINT,
            RawImu::FINGERPRINT,
            CorrectedImu::FINGERPRINT,
            AlignmentState::FINGERPRINT,
            AttitudeSample::FINGERPRINT,
            NavSolution::FINGERPRINT,
            ModeCommand::FINGERPRINT,
            HeightAiding::FINGERPRINT,
            GnssFix::FINGERPRINT,
            AidingCorrection::FINGERPRINT,
            TruthSample::FINGERPRINT,
            Heartbeat::FINGERPRINT,
            HealthStatus::FINGERPRINT,
            Checkpoint::FINGERPRINT,
        ];
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }

    // Two structs of identical size whose fields are swapped must not share a fingerprint:
    // this is exactly the case iceoryx2's own type check lets through.
    wire_type! {
        /// Test type.
        pub struct SwapA as "ins::Swap/v1" {
            /// a
            pub a: u64,
            /// b
            pub b: f64,
        }
    }
    wire_type! {
        /// Test type.
        pub struct SwapB as "ins::Swap/v1" {
            /// b
            pub b: f64,
            /// a
            pub a: u64,
        }
    }

    #[test]
    fn swapped_fields_change_the_fingerprint() {
        assert_eq!(size_of::<SwapA>(), size_of::<SwapB>());
        assert_ne!(SwapA::FINGERPRINT, SwapB::FINGERPRINT);
    }

    #[test]
    fn types_are_fixed_size_and_aligned() {
        assert_eq!(size_of::<Header>(), 48);
        assert_eq!(size_of::<RawImu>() % 8, 0);
        assert!(size_of::<NavSolution>() < 4096);
        assert!(size_of::<HealthStatus>() < 4096);
        assert_eq!(size_of::<Checkpoint>() % 8, 0);
    }

    #[test]
    fn checkpoint_bytes_round_trip_and_refuse_what_does_not_fit() {
        let mut c = Checkpoint::default();
        assert!(c.set_bytes(&[1, 2, 3]));
        assert_eq!(c.bytes(), &[1, 2, 3]);
        let big = vec![7u8; CHECKPOINT_BYTES];
        assert!(c.set_bytes(&big));
        assert_eq!(c.bytes(), &big[..]);
        assert!(!c.set_bytes(&vec![0u8; CHECKPOINT_BYTES + 1]));
        assert_eq!(c.bytes().len(), CHECKPOINT_BYTES);
        c.set_instance("navigation");
        assert_eq!(c.instance_name(), "navigation");
    }

    #[test]
    fn heartbeat_instance_name_round_trip_and_truncation() {
        let mut hb = Heartbeat::default();
        hb.set_instance("navigation");
        assert_eq!(hb.instance_name(), "navigation");
        let long = "é".repeat(40);
        hb.set_instance(&long);
        assert_eq!(hb.instance_name().len() % 2, 0);
        assert!(hb.instance_name().len() <= INSTANCE_NAME_LEN);
    }

    #[test]
    fn wire_enums_round_trip() {
        for m in [
            Mode::Idle,
            Mode::CoarseLeveling,
            Mode::FineLeveling,
            Mode::Gyrocompassing,
            Mode::Navigate,
            Mode::Fault,
        ] {
            assert_eq!(Mode::from_wire(m as u32), Some(m));
        }
        assert_eq!(Mode::from_wire(99), None);
        for s in StageId::ALL {
            assert_eq!(StageId::from_wire(s as u16), Some(s));
        }
    }
}
