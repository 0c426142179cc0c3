//! `ins-navigation`: the navigation stage of the INS, the velocity and position half of the
//! strapdown mechanization ([`ins_navmath::NavigationUpdate`]) as a process.
//!
//! It takes the attitude stage's [`AttitudeSample`](ins_messages::AttitudeSample)s
//! (q_b^n and Δv_sf^n in the mechanization frame), adds gravity and Coriolis, integrates
//! velocity and position and publishes a [`NavSolution`](ins_messages::NavSolution) for every
//! one, with the frame rate ω_in^n and the complete navigation state that the attitude stage
//! feeds back (README "Frame-rate feedback"). After every checkpoint cut it publishes its whole
//! state ([`NavigationCheckpoint`]); a restarted stage re-publishes the last solutions kept in
//! it and resumes exactly there.
//!
//! - [`stage`]: the stage logic without IPC ([`NavigationStage`]): start at the Navigate
//!   command, height-aiding watermark, gaps, checkpoints and restore;
//! - [`process`]: the process wiring over `ins-runtime` and its command line.
//!
//! What the attitude stage (`ins-attitude`) shares with this one (the Navigate start, the
//! navigation-state codec `ins_stagekit::state`, the errors and exit status) is in
//! `ins-stagekit`.

pub mod process;
pub mod stage;

pub use stage::{
    CHECKPOINT_FORMAT, MAX_REPUBLISH, NavigationCheckpoint, NavigationOptions, NavigationStage,
    Progress, StageError,
};
