//! The physics rig: MuJoCo 3.17 in-process (through mujoco-rs), with the official Wuji hands on
//! the rig's arms, a table and a marker. The scene is assembled from the rig file ([`scene`]), a
//! [`world::PhysicsWorld`] steps it on the session clock, and the marker tasks ([`marker_task`]) are
//! judged from the marker's own state and contacts alone.

pub mod marker_task;
pub mod pinch;
pub mod scene;
pub mod world;

pub use marker_task::{BodyPose, MarkerContacts, MarkerJudge, MarkerOutcome, MarkerTask};
pub use world::{PhysicsError, PhysicsWorld, SceneGeometry};

#[cfg(test)]
mod tests;
