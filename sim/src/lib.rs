//! Software-in-the-loop simulator: the plant and the virtual target that stand in for the hardware.
pub mod baselines;
