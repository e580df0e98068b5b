//! Latent targets for SFT export (`dexloop codec encode`): every full-horizon chunk of an episode
//! encoded to its H x 32 latent chunk, one safetensors file per episode (layout in
//! devices/PROTOCOLS.md).

use super::CodecError;
use super::action_codec::ActionCodec;
use super::data::Episode;
use super::weights::{NamedTensors, save_safetensors};
use crate::layout::{Block, HAND_DOF, HAND_LATENT_DIM, LATENT_DIM, Side};
use std::collections::BTreeMap;
use std::path::Path;

/// Latent chunks of one episode: `starts[i]` is the frame of q0, `latents[i]` the H x 32 chunk
/// of the commands at frames `starts[i] + 1 ..= starts[i] + H`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeLatents {
    pub starts: Vec<usize>,
    /// `n x H x 32`, row-major.
    pub latents: Vec<f32>,
}

/// Encode every chunk start of `episode` (stride 1), both hands batched.
pub fn encode_episode(codec: &ActionCodec, episode: &Episode) -> Result<EpisodeLatents, CodecError> {
    let h = codec.horizon();
    if codec.card.architecture.latent_dim != HAND_LATENT_DIM {
        return Err(CodecError::Input("latent targets need a 9-D (32-D layout) codec".into()));
    }
    let starts: Vec<usize> = episode.window_starts(h, 1).collect();
    let n = starts.len();
    let mut latents = vec![0.0f32; n * h * LATENT_DIM];
    for side in Side::BOTH {
        let (arm, hand) = (Block::arm(side), Block::hand(side));
        let windows = super::data::HandWindows::from_episodes([episode], side, h, 1);
        let mu = codec.hand(side).encode(&windows.q0, &windows.actions)?;
        for (i, &s) in starts.iter().enumerate() {
            let q0 = episode.q0(s);
            for t in 0..h {
                let row = &mut latents[(i * h + t) * LATENT_DIM..(i * h + t + 1) * LATENT_DIM];
                let cmd = &episode.commands[s + 1 + t];
                for (dst, (c, b)) in row[arm.latent_range()].iter_mut().zip(cmd.block(arm).iter().zip(q0.block(arm))) {
                    *dst = (c - b) as f32;
                }
                let m = &mu[(i * h + t) * HAND_LATENT_DIM..(i * h + t + 1) * HAND_LATENT_DIM];
                row[hand.latent_range()].copy_from_slice(m);
            }
        }
        debug_assert_eq!(windows.q0.len(), n * HAND_DOF);
    }
    Ok(EpisodeLatents { starts, latents })
}

/// Write one episode's latent targets.
pub(crate) fn save_latents(
    path: &Path,
    codec: &ActionCodec,
    episode: &Episode,
    latents: &EpisodeLatents,
) -> Result<(), CodecError> {
    let h = codec.horizon();
    let n = latents.starts.len();
    let mut tensors = NamedTensors::new();
    tensors.insert("latents".into(), (vec![n, h, LATENT_DIM], latents.latents.clone()));
    // Frame indices as f32 are exact up to 2^24 frames (155 hours at 30 Hz).
    tensors.insert("starts".into(), (vec![n], latents.starts.iter().map(|s| *s as f32).collect()));
    let meta = BTreeMap::from([
        ("episode".to_string(), episode.name.clone()),
        ("codec".to_string(), codec.card.codec_id()),
        ("codec_hash".to_string(), codec.card.hash.clone()),
        ("horizon".to_string(), h.to_string()),
        ("layout".to_string(), crate::layout::latent_names().join(",")),
    ]);
    save_safetensors(path, &tensors, meta)
}
