//! The simulated rig: a seeded operator, a lagging robot, rendered cameras and a scripted policy.
//! Simulation is a first-class mode of the same graph: these types implement the device traits.

pub mod camera;
pub mod grip;
pub mod hold_task;
pub mod noise;
pub mod operator;
pub mod robot;
pub mod scripted_policy;
