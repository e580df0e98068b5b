//! What an operator can ask of the core: recorded as an event, replayed from a recording.

/// An operator request to the core (a key in the GUI, an event in a headless scenario).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlRequest {
    /// Hand the robot to the operator's gloves and trackers (a demonstration).
    EngageTeleop,
    /// Hand the robot to the policy source.
    StartPolicy,
    /// Stop following anything and keep the last command.
    Hold,
    /// Latch the emergency stop.
    EStop,
    /// Release a latched e-stop into hold.
    ReleaseEStop,
    /// Return the robot to the point `offset_s` seconds ago in the rollback window, then hold.
    Rollback { offset_s: f64 },
    /// DAgger takeover: blend the hands to the operator over tau_b, arms to the clutch.
    Takeover,
}
