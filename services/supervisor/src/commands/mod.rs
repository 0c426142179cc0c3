//! One module per subcommand; each keeps its logic in the stage libraries.

pub mod calibrate;
