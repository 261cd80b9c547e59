//! What each `ipiv` subcommand does, below the clap front end ([`crate::cli`]): the offline
//! commands, the node set's, the bags', the keystore's, and the arguments they share. The only code besides
//! `cli` that uses clap and indicatif.

pub mod args;
pub mod bag;
pub mod keystore;
pub mod node_args;
pub mod offline;
pub mod reports;
pub mod robot_run;
pub mod ros;
pub mod ros_args;
pub mod run;
pub mod scratch;
