//! `dexloop rl reach`: the physical premises of a residual-RL sim task, measured through the
//! codec the experiment uses. A task is only a fair test of the method when
//! - the hand bound b^c can make up the reference's largest deficit (the goal is reachable), while
//!   the latent residual at that bound and the latent exploration noise keep the grasp even; and
//! - and, reported beside them, how often independent per-joint noise of the matched joint-space
//!   size (the raw baseline's exploration) would break a hold on its own.
//!
//! Probes are hands held at a scene's planned grasp (the hold phase), with `z_ref` the codec's
//! encoding of holding still.

use crate::codec::ActionCodec;
use crate::config::{ChunkConfig, RlConfig};
use crate::layout::{Block, JointVector, LATENT_DIM, Side};
use crate::rl::matching::{RawMatch, match_raw_to_latent};
use crate::rl::noise::ExplorationNoise;
use crate::rl::residual::{DimRole, ResidualSpace};
use crate::sim::operator::synergy_posture;
use crate::sim::synergy_task::{
    EPISODE_FRAMES, GOAL_TOLERANCE, HOLD_FROM_FRAME, SynergyScene, SynergyTaskKind, UNEVEN_TOLERANCE_RAD, fit_synergy,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// What `dexloop rl reach` measures for one task.
#[derive(Clone, Copy, Debug, Serialize, PartialEq)]
pub struct ReachReport {
    pub task: SynergyTaskKind,
    /// The shift on the deficit axis the residual must make: largest deficit minus the tolerance.
    pub needed_shift: f64,
    /// The smallest over the probes of the largest shift the bound allows (every active hand
    /// latent at +-b^c, signed along the axis' gradient).
    pub reachable_shift: f64,
    /// The standard deviation of the deficit-axis shift under latent exploration noise.
    pub noise_shift: f64,
    /// The largest unevenness (rad) of the frames decoded with that residual.
    pub uneven_at_bound_rad: f64,
    /// The largest per-chunk unevenness peak under latent exploration noise.
    pub latent_noise_uneven_rad: f64,
    /// The median per-chunk unevenness peak under raw noise at the matched scale.
    pub raw_noise_uneven_rad: f64,
    /// The share of hold windows (every chunk of the window, every judged hand) that raw noise at
    /// the matched scale leaves even, from the per-chunk share.
    pub raw_noise_hold_survival: f64,
    pub uneven_tolerance_rad: f64,
    pub sigma_hand_rad: f64,
    pub bound_hand_rad: f64,
}

impl ReachReport {
    /// The task's premises, as one sentence per violated one.
    pub fn violations(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.reachable_shift < self.needed_shift {
            out.push(format!(
                "the bound reaches {:.3} on the deficit axis, the worst deficit needs {:.3}",
                self.reachable_shift, self.needed_shift
            ));
        }
        if self.needed_shift > 2.0 * self.noise_shift {
            out.push(format!(
                "the worst deficit needs {:.3}, more than twice what exploration noise moves ({:.3} sd): the critic would never see it made up",
                self.needed_shift, self.noise_shift
            ));
        }
        for (what, v) in
            [("the residual at the bound", self.uneven_at_bound_rad), ("latent noise", self.latent_noise_uneven_rad)]
        {
            if v >= self.uneven_tolerance_rad {
                out.push(format!("{what} makes the grasp uneven ({v:.4} rad >= {:.4})", self.uneven_tolerance_rad));
            }
        }
        out
    }
}

/// Hands at the planned grasp of `scene`, and the codec's latent for holding still there.
fn hold_probe(
    codec: &ActionCodec,
    scene: &SynergyScene,
    horizon: usize,
) -> anyhow::Result<(Vec<[f32; LATENT_DIM]>, JointVector)> {
    let mut q0 = JointVector::zeros();
    for side in Side::BOTH {
        let [c, s, o] = scene.reference_plan[side.index()];
        q0.block_mut(Block::hand(side)).copy_from_slice(&synergy_posture(c, s, o));
    }
    Ok((codec.encode_chunk(&q0, &vec![q0; horizon])?, q0))
}

fn add(z: &[[f32; LATENT_DIM]], dz: &[f32]) -> Vec<[f32; LATENT_DIM]> {
    z.iter().enumerate().map(|(i, row)| std::array::from_fn(|d| row[d] + dz[i * LATENT_DIM + d])).collect()
}

/// Measure the premises of `task` through `codec` (the latent variant's space and noise of `rl`).
pub fn measure_reach(
    codec: &ActionCodec,
    task: SynergyTaskKind,
    rl: &RlConfig,
    chunk: &ChunkConfig,
) -> anyhow::Result<ReachReport> {
    let rl = RlConfig { scope: task.scope(), ..rl.clone() };
    let space = ResidualSpace::latent(&rl, chunk);
    let noise = ExplorationNoise::from_config(&rl);
    let (c, h) = (chunk.executed, chunk.horizon);
    let axis = task.deficit_axis();
    let fit_frames = |z: &[[f32; LATENT_DIM]],
                      q0: &JointVector,
                      hand: Block|
     -> anyhow::Result<Vec<crate::sim::synergy_task::SynergyFit>> {
        Ok(codec.decode_chunk(z, q0)?[..c].iter().map(|f| fit_synergy(f.block(hand))).collect())
    };
    let probes: Vec<_> =
        (0..4u64).map(|e| hold_probe(codec, &SynergyScene::draw(task, 0x2EAC, e), h)).collect::<anyhow::Result<_>>()?;
    let mut rng = ChaCha8Rng::seed_from_u64(0x2EAC);
    let matched: RawMatch = match_raw_to_latent(codec, &space, &noise, &probes, 8, &mut rng)
        .map_err(|e| anyhow::anyhow!("matching the raw residual: {e}"))?;
    let raw = ResidualSpace::raw(&rl, chunk, matched.bound_hand_rad as f32);
    let raw_noise = ExplorationNoise { sigma_hand: matched.sigma_hand_rad, ..noise };

    let (mut reachable, mut uneven_at_bound, mut latent_uneven) = (f64::INFINITY, 0.0f64, 0.0f64);
    let mut noise_shift_sq = (0.0f64, 0usize);
    let mut raw_peaks = Vec::new();
    // Each judged hand may be the one whose reference under-shoots (Transfer: either).
    for ((z, q0), &side) in probes.iter().flat_map(|p| task.judged().iter().map(move |s| (p, s))) {
        let hand = Block::hand(side);
        let base = fit_frames(z, q0, hand)?[c - 1].coefficients[axis];
        // The gradient's sign per hand latent, by finite differences at the bound.
        let mut signed = vec![0.0f32; h * LATENT_DIM];
        for d in hand.latent_range() {
            let mut step = vec![0.0f32; h * LATENT_DIM];
            for i in 0..c {
                step[i * LATENT_DIM + d] = space.bound(d);
            }
            let moved = fit_frames(&add(z, &step), q0, hand)?[c - 1].coefficients[axis];
            for i in 0..c {
                signed[i * LATENT_DIM + d] = space.bound(d) * (moved - base).signum() as f32;
            }
        }
        let at_bound = fit_frames(&add(z, &signed), q0, hand)?;
        reachable = reachable.min(at_bound[c - 1].coefficients[axis] - base);
        uneven_at_bound = at_bound.iter().fold(uneven_at_bound, |m, f| m.max(f.uneven_rad));
        for _ in 0..16 {
            let dz = space.residual(&noise.sample(&space, &mut rng));
            let fits = fit_frames(&add(z, &dz), q0, hand)?;
            latent_uneven = fits.iter().fold(latent_uneven, |m, f| m.max(f.uneven_rad));
            noise_shift_sq.0 += (fits[c - 1].coefficients[axis] - base).powi(2);
            noise_shift_sq.1 += 1;
        }
        let decoded = codec.decode_chunk(z, q0)?;
        for _ in 0..16 {
            let dq = raw.residual(&raw_noise.sample(&raw, &mut rng));
            let w = raw.width();
            let peak = decoded[..c]
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let moved: Vec<f64> = hand
                        .joint_range()
                        .map(|j| f.0[j] + if raw.role(j) == DimRole::Hand { f64::from(dq[i * w + j]) } else { 0.0 })
                        .collect();
                    fit_synergy(&moved).uneven_rad
                })
                .fold(0.0f64, f64::max);
            raw_peaks.push(peak);
        }
    }
    raw_peaks.sort_by(f64::total_cmp);
    let even_chunks = raw_peaks.iter().filter(|p| **p <= UNEVEN_TOLERANCE_RAD).count() as f64 / raw_peaks.len() as f64;
    let hold_chunks = (EPISODE_FRAMES - HOLD_FROM_FRAME).div_ceil(c) * task.judged().len();
    Ok(ReachReport {
        task,
        needed_shift: task.deficit().1 - GOAL_TOLERANCE[task.deficit_axis()],
        reachable_shift: reachable,
        noise_shift: (noise_shift_sq.0 / noise_shift_sq.1.max(1) as f64).sqrt(),
        uneven_at_bound_rad: uneven_at_bound,
        latent_noise_uneven_rad: latent_uneven,
        raw_noise_uneven_rad: raw_peaks[raw_peaks.len() / 2],
        raw_noise_hold_survival: even_chunks.powi(hold_chunks as i32),
        uneven_tolerance_rad: UNEVEN_TOLERANCE_RAD,
        sigma_hand_rad: matched.sigma_hand_rad,
        bound_hand_rad: matched.bound_hand_rad,
    })
}
