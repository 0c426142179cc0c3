//! The mode commander: publishes the supervisor's mode commands on `supervisor/mode`.
//!
//! A command's `header.imu_seq` is the first IMU sample it applies to; command numbers
//! increase by one. Every command carries the site; a Navigate command with an initial state
//! also carries the attitude and velocity to start from (`CMD_HAS_INITIAL_STATE`).

use ins_messages::topics::ModeCommandTopic;
use ins_messages::{CMD_HAS_INITIAL_STATE, Header, Mode, ModeCommand};
use ins_runtime::Output;

/// The attitude q_b^n (w, x, y, z) and velocity East, North, Up [m/s] a Navigate command
/// starts from.
pub type InitialState = ([f64; 4], [f64; 3]);

/// Builds the mode command number `command_id` (pure, for tests).
pub fn mode_command(
    command_id: u64,
    mode: Mode,
    from_seq: u64,
    site_deg: (f64, f64, f64),
    initial: Option<InitialState>,
) -> ModeCommand {
    let (lat, lon, h) = site_deg;
    let mut cmd = ModeCommand {
        header: Header {
            imu_seq: from_seq,
            ..Header::default()
        },
        command_id,
        mode: mode as u32,
        position: [lat.to_radians(), lon.to_radians(), h],
        ..ModeCommand::default()
    };
    if let Some((q, v)) = initial {
        cmd.flags |= CMD_HAS_INITIAL_STATE;
        cmd.q_bn = q;
        cmd.vel_enu = v;
    }
    cmd
}

/// The Navigate command after the alignment report `r`: its attitude (with the given heading
/// of `heading`), its navigation state when it has one (the heading from GNSS motion), else
/// the site at rest; its sensor bias estimates and 1σ.
pub fn navigate_command(
    command_id: u64,
    from_seq: u64,
    site_deg: (f64, f64, f64),
    r: &ins_messages::AlignmentState,
    heading: crate::launch::HeadingPlan,
) -> ModeCommand {
    let mut q = r.q_bn;
    let mut sigma = r.sigma;
    if let crate::launch::HeadingPlan::Given { heading_deg } = heading {
        let e = ins_navmath::rotation::Euler::new(r.euler[0], r.euler[1], heading_deg.to_radians());
        let g = e.to_quat();
        q = [g.w, g.i, g.j, g.k];
        // The user's heading: taken as exact here, the filter's P0 decides.
        sigma[2] = 0.0;
    }
    let mut cmd = mode_command(
        command_id,
        Mode::Navigate,
        from_seq,
        site_deg,
        Some((q, [0.0; 3])),
    );
    if r.flags & ins_messages::ALIGN_HAS_STATE != 0 {
        cmd.position = r.position;
        cmd.vel_enu = r.vel_enu;
        cmd.sigma_position = r.sigma_position;
        cmd.sigma_velocity = r.sigma_velocity;
        cmd.sigma_sensor = r.sigma_sensor;
        cmd.rest = r.rest;
    }
    cmd.sensor_bias = r.sensor_bias;
    cmd.sigma_attitude = sigma;
    cmd.header.sensor_time_ns = r.header.sensor_time_ns;
    cmd
}

/// Publishes numbered mode commands for one site.
pub struct Commander<'a> {
    out: &'a Output<ModeCommandTopic>,
    site_deg: (f64, f64, f64),
    last_id: u64,
    /// The new commands since the last [`Commander::take_issued`] (the recording's: the
    /// supervisor never waits on a consumer, so a recorder could miss them on the wire).
    issued: Vec<ModeCommand>,
}

impl<'a> Commander<'a> {
    /// Commands for the site (latitude, longitude [deg], height [m]).
    pub fn new(out: &'a Output<ModeCommandTopic>, site_deg: (f64, f64, f64)) -> Self {
        Commander {
            out,
            site_deg,
            last_id: 0,
            issued: Vec::new(),
        }
    }

    /// Commands `mode` from sample `from_seq` on. A failed publish is logged: the stages keep
    /// the mode in force, and the run's end or the health watch reports what follows.
    pub fn command(
        &mut self,
        mode: Mode,
        from_seq: u64,
        initial: Option<InitialState>,
    ) -> ModeCommand {
        self.last_id += 1;
        let cmd = mode_command(self.last_id, mode, from_seq, self.site_deg, initial);
        self.republish(&cmd);
        self.issued.push(cmd);
        cmd
    }

    /// Publishes the Navigate command after the alignment report `r` (see
    /// [`navigate_command`]).
    pub fn navigate(
        &mut self,
        from_seq: u64,
        r: &ins_messages::AlignmentState,
        heading: crate::launch::HeadingPlan,
    ) -> ModeCommand {
        self.last_id += 1;
        let cmd = navigate_command(self.last_id, from_seq, self.site_deg, r, heading);
        self.republish(&cmd);
        self.issued.push(cmd);
        cmd
    }

    /// The new commands (each once, in order) since the last call; the event loop takes them
    /// on every wake-up, so they are a few at most.
    pub fn take_issued(&mut self) -> Vec<ModeCommand> {
        std::mem::take(&mut self.issued)
    }

    /// Publishes a command again, unchanged (for a restarted stage that needs it).
    pub fn republish(&self, cmd: &ModeCommand) {
        if let Err(e) = self.out.publish(*cmd) {
            tracing::error!("mode command not published: {e}");
        }
    }

    /// The number of the last command published.
    pub fn last_id(&self) -> u64 {
        self.last_id
    }

    /// Continues the numbering of a resumed run.
    pub fn set_last_id(&mut self, id: u64) {
        self.last_id = id;
    }

    /// Hands the command in force to subscribers that joined since the last command.
    pub fn update_connections(&self) {
        self.out.update_connections();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_carry_the_site_in_radians_and_the_initial_state() {
        let c = mode_command(3, Mode::Navigate, 120, (45.0, 90.0, 12.5), None);
        assert_eq!(c.command_id, 3);
        assert_eq!(c.header.imu_seq, 120);
        assert_eq!(Mode::from_wire(c.mode), Some(Mode::Navigate));
        assert_eq!(c.flags & CMD_HAS_INITIAL_STATE, 0);
        assert!((c.position[0] - std::f64::consts::FRAC_PI_4).abs() < 1e-15);
        assert!((c.position[1] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert_eq!(c.position[2], 12.5);
        let q = [0.5, 0.5, 0.5, 0.5];
        let c = mode_command(
            4,
            Mode::Navigate,
            0,
            (0.0, 0.0, 0.0),
            Some((q, [1.0, 2.0, 3.0])),
        );
        assert_eq!(c.flags & CMD_HAS_INITIAL_STATE, CMD_HAS_INITIAL_STATE);
        assert_eq!((c.q_bn, c.vel_enu), (q, [1.0, 2.0, 3.0]));
    }
}
