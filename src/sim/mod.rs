//! The simulated rig: operator, robot, cameras and tasks.
