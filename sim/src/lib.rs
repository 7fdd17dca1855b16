//! Software-in-the-loop simulator: the plant and the virtual target that stand in for the hardware.

pub mod flash_image;
pub mod flash_service;
