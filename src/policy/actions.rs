//! Turning a validated result into executable joint commands: raw actions through the declared
//! [`ActionFrame`], latent actions through a [`LatentDecoder`] (the hand codec).

use super::protocol::{ActionFrame, ActionSpace, InferResult};
use crate::control::{PolicyChunk, PolicyFault};
use crate::latent::LatentDecoder;
use crate::layout::{JointVector, LATENT_DIM};
use std::sync::Arc;

/// Build the executable chunk for request `request_id` started at `q0`.
pub fn chunk_from_result(
    request_id: u64,
    q0: &JointVector,
    result: InferResult,
    frame: ActionFrame,
    decoder: &dyn LatentDecoder,
) -> Result<PolicyChunk, PolicyFault> {
    let horizon = result.actions.len();
    let (frames, latent) = match result.action_space {
        ActionSpace::Raw => {
            let frames = result
                .actions
                .iter()
                .map(|row| {
                    let mut q = JointVector::from_slice(row)
                        .ok_or_else(|| PolicyFault::Malformed(format!("raw action row has {} values", row.len())))?;
                    if frame == ActionFrame::RelativeToQ0 {
                        for (v, base) in q.0.iter_mut().zip(q0.as_slice()) {
                            *v += base;
                        }
                    }
                    Ok(q)
                })
                .collect::<Result<Vec<_>, PolicyFault>>()?;
            (frames, None)
        }
        ActionSpace::Latent => {
            let mut rows = Vec::with_capacity(horizon);
            for row in &result.actions {
                let mut z = [0.0f32; LATENT_DIM];
                if row.len() != LATENT_DIM {
                    return Err(PolicyFault::Malformed(format!("latent action row has {} values", row.len())));
                }
                for (dst, src) in z.iter_mut().zip(row) {
                    *dst = *src as f32;
                }
                rows.push(z);
            }
            let frames =
                decoder.decode(&rows, q0).map_err(|e| PolicyFault::Malformed(format!("latent decode failed: {e}")))?;
            if frames.len() != horizon {
                return Err(PolicyFault::WrongLength { got: frames.len(), expected: horizon });
            }
            let latent = rows.iter().map(|z| z.to_vec()).collect();
            (frames, Some(latent))
        }
    };
    if let Some(frame) = frames.iter().position(|f| !f.is_finite()) {
        return Err(PolicyFault::NonFinite { frame });
    }
    Ok(PolicyChunk {
        request_id,
        frames,
        latent,
        rl_token: result.rl_token.map(Arc::new),
        server_infer_ms: result.timing.server_infer_ms.or(result.timing.policy_infer_ms),
        server_prev_total_ms: result.timing.prev_total_ms,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::latent::ArmsOnlyDecoder;
    use crate::layout::{Block, JOINT_DIM};
    use crate::policy::protocol::ResultTiming;

    fn result(space: ActionSpace, value: f64) -> InferResult {
        InferResult {
            action_space: space,
            actions: vec![vec![value; space.dim()]; 3],
            rl_token: Some(vec![1.0; 4]),
            timing: ResultTiming { policy_infer_ms: Some(3.0), server_infer_ms: Some(4.0), prev_total_ms: None },
        }
    }

    #[test]
    fn raw_actions_are_relative_to_q0_by_default() {
        let mut q0 = JointVector::zeros();
        q0[0] = 1.0;
        let chunk =
            chunk_from_result(7, &q0, result(ActionSpace::Raw, 0.1), ActionFrame::default(), &ArmsOnlyDecoder).unwrap();
        assert_eq!(chunk.request_id, 7);
        assert_eq!(chunk.frames.len(), 3);
        assert!((chunk.frames[1][0] - 1.1).abs() < 1e-12);
        assert!((chunk.frames[1][JOINT_DIM - 1] - 0.1).abs() < 1e-12);
        assert_eq!(chunk.server_infer_ms, Some(4.0));
        assert_eq!(chunk.rl_token.as_deref().map(Vec::len), Some(4));
        assert!(chunk.latent.is_none());

        let abs =
            chunk_from_result(7, &q0, result(ActionSpace::Raw, 0.1), ActionFrame::Absolute, &ArmsOnlyDecoder).unwrap();
        assert!((abs.frames[1][0] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn latent_without_codec_is_a_fault() {
        let err = chunk_from_result(
            1,
            &JointVector::zeros(),
            result(ActionSpace::Latent, 0.0),
            ActionFrame::default(),
            &ArmsOnlyDecoder,
        )
        .unwrap_err();
        assert_eq!(
            err,
            PolicyFault::Malformed("latent decode failed: no codec loaded: cannot decode latent actions".into())
        );
    }

    struct PassThroughArms;
    impl LatentDecoder for PassThroughArms {
        fn decode(&self, latent: &[[f32; LATENT_DIM]], q0: &JointVector) -> Result<Vec<JointVector>, String> {
            Ok(latent
                .iter()
                .map(|z| {
                    let mut q = *q0;
                    for (j, i) in Block::ArmLeft.joint_range().zip(Block::ArmLeft.latent_range()) {
                        q[j] += f64::from(z[i]);
                    }
                    q
                })
                .collect())
        }
        fn describe(&self) -> String {
            "test".into()
        }
    }

    #[test]
    fn latent_goes_through_the_decoder_and_is_kept() {
        let chunk = chunk_from_result(
            2,
            &JointVector::zeros(),
            result(ActionSpace::Latent, 0.5),
            ActionFrame::default(),
            &PassThroughArms,
        )
        .unwrap();
        assert_eq!(chunk.frames[0][0], 0.5);
        assert_eq!(chunk.frames[0][7], 0.0);
        let latent = chunk.latent.unwrap();
        assert_eq!(latent.len(), 3);
        assert_eq!(latent[0].len(), LATENT_DIM);
    }
}
