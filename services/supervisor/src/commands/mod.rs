//! One module per subcommand; each keeps its logic in the libraries and modules it calls.

pub mod calibrate;
pub mod run;
