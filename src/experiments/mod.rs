//! The experiments over the offline core: training, evaluation rollouts, the thesis's protocol
//! and its tables, the scenario table, the filter's tuning, speed benchmarks and the shipped
//! (embedded) agents. Nothing here speaks ROS or reads bags.

pub mod attacks;
pub mod bench;
pub mod eval;
pub mod protocol;
pub mod scenarios;
pub mod shipped;
pub mod train;
pub mod tuning;
