//! What the operator sees of a residual-RL learner: a small view model the learner publishes into
//! a latest-value slot and the console's RL panel renders. It lives in the session engine so the
//! learner and headless runs can produce it without depending on the GUI.

use serde::{Deserialize, Serialize};

/// The learner's phase, as the operator starts and watches it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RlPhase {
    /// Collecting transitions before any update.
    Collecting,
    /// Critics-only warm-up.
    CriticWarmup,
    /// Actor and critics train together (started by the operator).
    Joint,
    /// Evaluating without exploration noise.
    Evaluating,
}

impl RlPhase {
    pub fn name(self) -> &'static str {
        match self {
            RlPhase::Collecting => "collecting",
            RlPhase::CriticWarmup => "critic warm-up",
            RlPhase::Joint => "joint training",
            RlPhase::Evaluating => "evaluating",
        }
    }
}

/// One published state of the learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RlView {
    pub phase: RlPhase,
    pub transitions: u64,
    pub episodes: u64,
    /// Recent critic values Q1 of the executed chunks, oldest first.
    pub critic_values: Vec<f64>,
    /// (episode, success rate) points of the evaluation curve.
    pub success_rate: Vec<[f64; 2]>,
    /// (gradient step, critic loss) points.
    pub critic_loss: Vec<[f64; 2]>,
    /// (gradient step, actor loss) points, from the joint phase on.
    #[serde(default)]
    pub actor_loss: Vec<[f64; 2]>,
    /// The newest problem (learner fault, unlabelled or refused episode, residual alarm).
    #[serde(default)]
    pub alarm: Option<String>,
    /// While evaluating: the trial being run and how many there are.
    #[serde(default)]
    pub eval_trial: Option<[usize; 2]>,
}
