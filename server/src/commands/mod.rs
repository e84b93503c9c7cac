//! One module per subcommand: its arguments and what it runs.

pub(crate) mod bench;
pub(crate) mod calibrate;
pub(crate) mod cameras;
pub(crate) mod fixture;
pub(crate) mod hull;
pub(crate) mod locate;
pub(crate) mod manipulator;
pub(crate) mod onboard;
pub(crate) mod serve;
