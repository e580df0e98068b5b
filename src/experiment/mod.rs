//! Headless experiments that show a mechanism of the method matters, run through the real control
//! core, loop and simulated rig on the virtual clock.

pub mod takeover;
