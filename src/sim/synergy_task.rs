//! The residual-RL sim tasks (paper experiments Transfer and Rotate): a hand must form a grasp
//! whose fingers move together along the operator synergies (closure, spread, opposition) and
//! hold it. A grasp only holds the object when it is both at the object's size *and* even: every
//! finger in contact at once. The measured hand is fitted by the three synergies; success needs
//! each synergy coefficient within `GOAL_TOLERANCE` of the object's and the part of the posture no
//! synergy explains (uneven fingers, RMS over the 20 joints) below `UNEVEN_TOLERANCE_RAD`, over the
//! whole hold window. Independent per-joint motion shows up exactly there, which is why raw
//! joint-space exploration breaks grasps that latent exploration (through a codec trained on
//! synergistic hand motion) keeps.
//!
//! The frozen reference policy of each task under-shoots the goal on a seeded share of episodes
//! (a mis-estimated object): by [`SynergyTaskKind::deficit`] on one synergy coefficient, which a
//! bounded residual can make up. Everything is a pure function of (seed, episode).

use super::noise;
use super::operator::synergy_posture;
use crate::config::ResidualScope;
use crate::layout::{Block, HAND_DOF, JointVector, Side};
use nalgebra::{Matrix3, Vector3};

/// Synergy coefficients of a hand posture: closure, spread, opposition.
pub(crate) type Synergy = [f64; 3];

/// How far each fitted synergy coefficient (closure, spread, opposition) may be from the
/// object's. Spread moves the joints about six times less per unit than closure (its synergy
/// direction is short: only the abduction joints), so the same posture error is a six times larger
/// spread coefficient error; it gets twice the others' tolerance. At 0.05 the sim codec's own
/// closed-loop spread error (0.034 on Transfer's flat-spread grasp) left so little margin that the
/// latent exploration noise alone broke four in five of the reference's good Transfer grasps.
pub(crate) const GOAL_TOLERANCE: Synergy = [0.05, 0.1, 0.05];
/// The largest unevenness (posture RMS off the synergy plane) a holding grasp tolerates, in rad.
pub(crate) const UNEVEN_TOLERANCE_RAD: f64 = 0.03;
/// Control frames of one episode (8 chunks of 25 at 30 Hz).
pub(crate) const EPISODE_FRAMES: usize = 200;
/// The hold is judged over the frames from this one to the end.
pub(crate) const HOLD_FROM_FRAME: usize = 110;
/// The reference closes the hand from this time (s) ...
const CLOSE_START_S: f64 = 0.2;
/// ... over this long.
const CLOSE_S: f64 = 1.6;

/// The two tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SynergyTaskKind {
    /// Bimanual carry-and-transfer: both hands close on the object; full residual mask.
    Transfer,
    /// In-hand rotation with the right hand's thumb opposition; right-hand-only mask.
    Rotate,
}

impl SynergyTaskKind {
    pub fn name(self) -> &'static str {
        match self {
            SynergyTaskKind::Transfer => "transfer",
            SynergyTaskKind::Rotate => "rotate",
        }
    }

    /// Share of episodes on which the frozen reference reaches the goal.
    pub fn competence(self) -> f64 {
        match self {
            SynergyTaskKind::Transfer => 0.7,
            SynergyTaskKind::Rotate => 0.5,
        }
    }

    /// The residual's task mask.
    pub fn scope(self) -> ResidualScope {
        match self {
            SynergyTaskKind::Transfer => ResidualScope::Full,
            SynergyTaskKind::Rotate => ResidualScope::RightHand,
        }
    }

    /// The hands whose grasp is judged.
    pub(crate) fn judged(self) -> &'static [Side] {
        match self {
            SynergyTaskKind::Transfer => &Side::BOTH,
            SynergyTaskKind::Rotate => &[Side::Right],
        }
    }

    /// How far a failing reference under-shoots its goal coefficient (uniform in this range):
    /// beyond its `GOAL_TOLERANCE`, so the episode fails, by at most what the hand exploration noise
    /// moves the coefficient (about 0.009 on opposition, 0.005 on closure, measured through the sim
    /// codec with `dexloop rl reach`). A residual the size of the noise makes it up, well inside
    /// the bound b^c (0.039 / 0.023 with every hand latent at the bound).
    pub fn deficit(self) -> (f64, f64) {
        match self {
            SynergyTaskKind::Transfer => (0.051, 0.057),
            SynergyTaskKind::Rotate => (0.052, 0.06),
        }
    }

    /// The synergy coefficient a failing reference under-shoots.
    pub(crate) fn deficit_axis(self) -> usize {
        match self {
            SynergyTaskKind::Transfer => 0,
            SynergyTaskKind::Rotate => 2,
        }
    }
}

/// One episode's scene: the goal grasp of each hand and the reference policy's plan for it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub(crate) struct SynergyScene {
    pub kind: SynergyTaskKind,
    /// Indexed by [`Side::index`].
    pub goal: [Synergy; 2],
    pub reference_plan: [Synergy; 2],
}

impl SynergyScene {
    /// The scene of `episode` under `seed`: object size, and whether (and where) the reference
    /// under-shoots it.
    pub fn draw(kind: SynergyTaskKind, seed: u64, episode: u64) -> Self {
        let u = |stream: u64| noise::uniform(seed, 0x5E_0000 + stream, episode);
        let goal = |side: Side| -> Synergy {
            let s = side.index() as u64;
            match kind {
                SynergyTaskKind::Transfer => [0.45 + 0.15 * u(s), 0.0, 0.3],
                SynergyTaskKind::Rotate => [0.4 + 0.1 * u(s), 0.1, 0.35 + 0.15 * u(2 + s)],
            }
        };
        let goal = [goal(Side::Left), goal(Side::Right)];
        let mut reference_plan = goal;
        if u(4) >= kind.competence() {
            let side = match kind {
                SynergyTaskKind::Transfer if u(5) < 0.5 => Side::Left,
                _ => Side::Right,
            };
            let (low, high) = kind.deficit();
            let deficit = low + (high - low) * u(6);
            reference_plan[side.index()][kind.deficit_axis()] -= deficit;
        }
        SynergyScene { kind, goal, reference_plan }
    }

    /// Whether the reference's plan misses the goal (the episode fails without a correction).
    #[cfg(test)]
    pub(crate) fn reference_fails(&self) -> bool {
        self.goal != self.reference_plan
    }

    /// The reference's hand command at `t_s` after the start, from the episode's first hand posture.
    pub(crate) fn reference_hand(&self, side: Side, start: &[f64], t_s: f64) -> [f64; HAND_DOF] {
        let x = ((t_s - CLOSE_START_S) / CLOSE_S).clamp(0.0, 1.0);
        let w = x * x * x * (10.0 - 15.0 * x + 6.0 * x * x);
        let [c, s, o] = self.reference_plan[side.index()];
        let target = synergy_posture(c, s, o);
        std::array::from_fn(|j| (1.0 - w) * start[j] + w * target[j])
    }
}

/// A hand posture seen through the synergies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SynergyFit {
    pub coefficients: Synergy,
    /// RMS over the joints of the posture minus its synergy fit (rad).
    pub uneven_rad: f64,
}

/// Least-squares fit of `hand` (20 joints) by the affine synergy model of the sim operator.
pub(crate) fn fit_synergy(hand: &[f64]) -> SynergyFit {
    let base = synergy_posture(0.0, 0.0, 0.0);
    let axes = [synergy_posture(1.0, 0.0, 0.0), synergy_posture(0.0, 1.0, 0.0), synergy_posture(0.0, 0.0, 1.0)];
    let dirs: [[f64; HAND_DOF]; 3] = std::array::from_fn(|a| std::array::from_fn(|j| axes[a][j] - base[j]));
    let gram = Matrix3::from_fn(|a, b| (0..HAND_DOF).map(|j| dirs[a][j] * dirs[b][j]).sum::<f64>());
    let rhs = Vector3::from_fn(|a, _| (0..HAND_DOF).map(|j| dirs[a][j] * (hand[j] - base[j])).sum::<f64>());
    // The three synergy directions are linearly independent, so the Gram matrix is invertible.
    let k = gram.try_inverse().map(|g| g * rhs).unwrap_or_else(Vector3::zeros);
    let sq: f64 = (0..HAND_DOF)
        .map(|j| {
            let model = base[j] + (0..3).map(|a| k[a] * dirs[a][j]).sum::<f64>();
            (hand[j] - model).powi(2)
        })
        .sum();
    SynergyFit { coefficients: [k[0], k[1], k[2]], uneven_rad: (sq / HAND_DOF as f64).sqrt() }
}

/// Why a grasp did not hold (the first violation met).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum GraspMiss {
    /// A synergy coefficient was off the object's by more than the tolerance.
    Size { side: Side, axis: usize, error: f64 },
    /// The fingers were uneven.
    Uneven { side: Side, uneven_rad: f64 },
    /// The episode ended before the hold window.
    TooShort,
}

/// Judges one episode from the measured states of its frames.
#[derive(Clone, Debug)]
pub(crate) struct GraspJudge {
    scene: SynergyScene,
    frames: usize,
    miss: Option<GraspMiss>,
    /// Largest unevenness seen in the hold window, per hand.
    pub peak_uneven_rad: [f64; 2],
    /// Largest shortfall of the fitted coefficient below the goal's over the hold window, per hand
    /// and axis (negative when it stayed above).
    peak_shortfall: [Synergy; 2],
    /// Largest |fitted coefficient - goal| over the hold window, per hand and axis.
    peak_error: [Synergy; 2],
}

impl GraspJudge {
    /// Frames observed so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    pub fn new(scene: SynergyScene) -> Self {
        GraspJudge {
            scene,
            frames: 0,
            miss: None,
            peak_uneven_rad: [0.0; 2],
            peak_shortfall: [[f64::NEG_INFINITY; 3]; 2],
            peak_error: [[0.0; 3]; 2],
        }
    }

    /// Take one frame's measured state.
    pub(crate) fn observe(&mut self, q: &JointVector) {
        self.frames += 1;
        if self.frames < HOLD_FROM_FRAME {
            return;
        }
        for &side in self.scene.kind.judged() {
            let fit = fit_synergy(q.block(Block::hand(side)));
            let i = side.index();
            self.peak_uneven_rad[i] = self.peak_uneven_rad[i].max(fit.uneven_rad);
            for axis in 0..3 {
                let shortfall = self.scene.goal[i][axis] - fit.coefficients[axis];
                self.peak_shortfall[i][axis] = self.peak_shortfall[i][axis].max(shortfall);
                self.peak_error[i][axis] = self.peak_error[i][axis].max(shortfall.abs());
            }
            if self.miss.is_some() {
                continue;
            }
            if fit.uneven_rad > UNEVEN_TOLERANCE_RAD {
                self.miss = Some(GraspMiss::Uneven { side, uneven_rad: fit.uneven_rad });
                continue;
            }
            for axis in 0..3 {
                let error = fit.coefficients[axis] - self.scene.goal[i][axis];
                if error.abs() > GOAL_TOLERANCE[axis] && self.miss.is_none() {
                    self.miss = Some(GraspMiss::Size { side, axis, error });
                }
            }
        }
    }

    /// The largest shortfall on the axis the reference under-shoots, on the hand it under-shoots,
    /// over the hold window (None when the reference does not fail). Success needs it within
    /// `GOAL_TOLERANCE`.
    pub(crate) fn remaining_deficit(&self) -> Option<f64> {
        let side =
            Side::BOTH.into_iter().find(|s| self.scene.goal[s.index()] != self.scene.reference_plan[s.index()])?;
        Some(self.peak_shortfall[side.index()][self.scene.kind.deficit_axis()])
    }

    /// The largest |coefficient error| over the hold window, per axis, over the judged hands.
    pub(crate) fn peak_error_by_axis(&self) -> Synergy {
        std::array::from_fn(|axis| {
            self.scene.kind.judged().iter().fold(0.0f64, |m, s| m.max(self.peak_error[s.index()][axis]))
        })
    }

    /// The verdict: `Ok(())` when the grasp held over the whole window.
    pub fn verdict(&self) -> Result<(), GraspMiss> {
        if self.frames < EPISODE_FRAMES.min(HOLD_FROM_FRAME + 1) {
            return Err(GraspMiss::TooShort);
        }
        self.miss.map_or(Ok(()), Err)
    }
}

/// The `rl_token` features of a chunk (what a camera and the hand's state tell a critic): the
/// episode phase, and per hand the fitted synergies of `q0`, the object's goal and the gap between
/// them on every axis. Values are O(1); the rest of the token is zero.
pub(crate) fn token_features(scene: &SynergyScene, q0: &JointVector, t0_s: f64) -> Vec<f32> {
    let episode_s = EPISODE_FRAMES as f64 / 30.0;
    let mut f = vec![(t0_s / episode_s) as f32];
    for side in Side::BOTH {
        let fit = fit_synergy(q0.block(Block::hand(side)));
        let goal = scene.goal[side.index()];
        for axis in 0..3 {
            f.push(fit.coefficients[axis] as f32);
            f.push(goal[axis] as f32);
            f.push((10.0 * (goal[axis] - fit.coefficients[axis])) as f32);
        }
        f.push((10.0 * fit.uneven_rad) as f32);
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_synergy_postures_and_measures_unevenness() {
        let fit = fit_synergy(&synergy_posture(0.5, 0.2, 0.3));
        for (got, want) in fit.coefficients.iter().zip([0.5, 0.2, 0.3]) {
            assert!((got - want).abs() < 1e-9, "{fit:?}");
        }
        assert!(fit.uneven_rad < 1e-9);
        let mut uneven = synergy_posture(0.5, 0.0, 0.3);
        for (j, v) in uneven.iter_mut().enumerate() {
            *v += if j % 2 == 0 { 0.05 } else { -0.05 };
        }
        assert!(fit_synergy(&uneven).uneven_rad > 0.03);
    }

    #[test]
    fn competence_sets_the_share_of_failing_references() {
        for kind in [SynergyTaskKind::Transfer, SynergyTaskKind::Rotate] {
            let fails = (0..2000).filter(|e| SynergyScene::draw(kind, 7, *e).reference_fails()).count();
            let share = 1.0 - fails as f64 / 2000.0;
            assert!((share - kind.competence()).abs() < 0.04, "{kind:?}: {share}");
        }
    }

    fn judge_plan(scene: SynergyScene, plan: [Synergy; 2], wobble_rad: f64) -> GraspJudge {
        let mut judge = GraspJudge::new(scene);
        for k in 0..EPISODE_FRAMES {
            let mut q = JointVector::zeros();
            for side in Side::BOTH {
                let [c, s, o] = plan[side.index()];
                let hand = synergy_posture(c, s, o);
                for (j, i) in Block::hand(side).joint_range().enumerate() {
                    // Independent per-joint motion: alternating signs, changing every frame.
                    let sign = if (j + k) % 2 == 0 { 1.0 } else { -1.0 };
                    q[i] = hand[j] + sign * wobble_rad;
                }
            }
            judge.observe(&q);
        }
        judge
    }

    #[test]
    fn the_goal_holds_the_reference_plan_of_a_failing_episode_misses_and_uneven_fingers_drop_it() {
        let scene = (0..100)
            .map(|e| SynergyScene::draw(SynergyTaskKind::Rotate, 1, e))
            .find(SynergyScene::reference_fails)
            .unwrap();
        let on_goal = judge_plan(scene, scene.goal, 0.0);
        assert_eq!(on_goal.verdict(), Ok(()));
        assert!(on_goal.remaining_deficit().unwrap().abs() < 1e-9);
        assert!(on_goal.peak_error_by_axis().iter().all(|e| *e < 1e-9));
        let reference = judge_plan(scene, scene.reference_plan, 0.0);
        assert!(matches!(reference.verdict(), Err(GraspMiss::Size { axis: 2, .. })));
        let deficit = scene.goal[Side::Right.index()][2] - scene.reference_plan[Side::Right.index()][2];
        assert!((reference.remaining_deficit().unwrap() - deficit).abs() < 1e-9, "{deficit}");
        assert!((reference.peak_error_by_axis()[2] - deficit).abs() < 1e-9);
        assert!(matches!(judge_plan(scene, scene.goal, 0.05).verdict(), Err(GraspMiss::Uneven { .. })));
        let mut judge = GraspJudge::new(scene);
        judge.observe(&JointVector::zeros());
        assert_eq!(judge.verdict(), Err(GraspMiss::TooShort));
    }
}
