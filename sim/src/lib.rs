//! Software-in-the-loop simulator: the plant and the virtual target that stand in for the hardware.
//!
//! - [`plant`]: the true physics, in-process: step with a torque, read sensor frames and books.
//! - [`rng`]: the seeded noise generator the plant uses.
//! - [`baselines`]: conventional time-indexed trackers, measured in the same harness as the
//!   orbit controller.
//! - [`flash_image`]: the target's file-backed NOR flash image, with fault injection.
//! - [`flash_service`]: the target's flash protocol service (iceoryx2, serial) and client ends.

pub mod baselines;
pub mod flash_image;
pub mod flash_service;
pub mod plant;
pub mod rng;
