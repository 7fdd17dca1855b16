//! Software-in-the-loop simulator: the plant and the virtual target that stand in for the hardware.
//!
//! - [`plant`]: the true physics, in-process: step with a torque, read sensor frames and books.
//! - [`rng`]: the seeded noise generator the plant uses.
//! - [`baselines`]: conventional time-indexed trackers, measured in the same harness as the
//!   orbit controller.

pub mod baselines;
pub mod plant;
pub mod rng;
