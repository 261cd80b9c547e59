//! Model-based control of CartPole: an LQR on the dynamics linearised at upright, and a Kalman
//! filter that estimates the state from noisy observations and the forces applied — the
//! reference ceiling of the evaluation, and the estimator of PI-triggered estimation. Free of
//! ROS, MCAP and CLI crates.

pub mod identify;
pub mod kalman;
pub mod lqr;
pub mod nis;
pub mod reference;

pub use kalman::{Estimate, FilterSpec, KalmanFilter, KfSigma, Model, PlantBelief};
pub use lqr::Lqr;
pub use nis::NisMonitor;
pub use reference::ReferenceController;
