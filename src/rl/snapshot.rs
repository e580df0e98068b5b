//! Actor snapshots for the serving loop: the learner copies the actor's weights out once per
//! export, and serving runs the net as plain loops on the codec's inference kernels
//! ([`crate::codec::fast`]), so one chunk's actor call never dispatches burn ops. A snapshot
//! that is not finite is refused when made and again when used.

use super::nets::{ChunkActor, Critic, Trunk};
use super::td3::ValueRange;
use crate::codec::CodecError;
use crate::codec::fast::{Lin, Ln, exp_f32};

/// A frozen copy of the actor.
#[derive(Clone)]
pub struct ActorSnapshot {
    /// Learner updates that produced it (0 = the initial, zero-output actor).
    pub version: u64,
    token: Lin,
    state: Lin,
    chunk: Lin,
    fc1: Lin,
    norm1: Ln,
    fc2: Lin,
    norm2: Ln,
    head: Lin,
    /// A critic's copy maps its head output into this range (`None` for an actor).
    value_range: Option<ValueRange>,
}

/// Why a snapshot cannot be used.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    #[error("actor snapshot {version} has non-finite weights")]
    NonFinite { version: u64 },
    #[error("actor snapshot input {field} has {got} values, the net takes {expected}")]
    Input { field: &'static str, got: usize, expected: usize },
    #[error("actor snapshot {version} produced a non-finite output")]
    NonFiniteOutput { version: u64 },
    #[error("copying the actor's weights: {0}")]
    Copy(String),
}

fn silu(x: &mut [f32]) {
    for v in x {
        *v /= 1.0 + exp_f32(-*v);
    }
}

impl ActorSnapshot {
    /// Copy `actor`'s weights (from any device).
    pub fn from_actor(actor: &ChunkActor, version: u64) -> Result<Self, SnapshotError> {
        Self::from_parts(&actor.trunk, &actor.head, version, None)
    }

    /// Copy critic Q1 (the same trunk with one output), for the serving side's live value of the
    /// executed chunks (see [`Self::value`]).
    pub(crate) fn from_critic(critic: &Critic, range: ValueRange, version: u64) -> Result<Self, SnapshotError> {
        Self::from_parts(&critic.trunk, &critic.head, version, Some(range))
    }

    fn from_parts(
        trunk: &Trunk,
        head: &crate::codec::model::Dense,
        version: u64,
        value_range: Option<ValueRange>,
    ) -> Result<Self, SnapshotError> {
        let copy = |e: CodecError| SnapshotError::Copy(e.to_string());
        let Trunk { token, state, chunk, fc1, norm1, fc2, norm2 } = trunk;
        let snapshot = ActorSnapshot {
            version,
            token: Lin::from(token).map_err(copy)?,
            state: Lin::from(state).map_err(copy)?,
            chunk: Lin::from(chunk).map_err(copy)?,
            fc1: Lin::from(fc1).map_err(copy)?,
            norm1: Ln::from(norm1).map_err(copy)?,
            fc2: Lin::from(fc2).map_err(copy)?,
            norm2: Ln::from(norm2).map_err(copy)?,
            head: Lin::from(head).map_err(copy)?,
            value_range,
        };
        snapshot.check()?;
        Ok(snapshot)
    }

    /// A copy with one non-finite weight and a new version (fault tests).
    #[cfg(test)]
    pub(crate) fn corrupted(&self, version: u64) -> Self {
        let mut head = self.head.clone();
        head.poison();
        ActorSnapshot { version, head, ..self.clone() }
    }

    /// Every weight finite.
    pub fn check(&self) -> Result<(), SnapshotError> {
        let lins = [&self.token, &self.state, &self.chunk, &self.fc1, &self.fc2, &self.head];
        if lins.iter().all(|l| l.all_finite()) && self.norm1.all_finite() && self.norm2.all_finite() {
            Ok(())
        } else {
            Err(SnapshotError::NonFinite { version: self.version })
        }
    }

    /// A critic copy's Q of the executed frames of `reference` and `residual`; `None` for an actor.
    pub fn value(
        &self,
        token: &[f32],
        state: &[f32],
        reference: &[f32],
        residual: &[f32],
    ) -> Option<Result<f32, SnapshotError>> {
        let range = self.value_range?;
        let action: Vec<f32> = reference.iter().zip(residual).map(|(a, b)| a + b).collect();
        Some(self.forward(token, state, &action).map(|out| range.value(out[0])))
    }

    /// The pre-tanh corrections f(h_rl, q, executed reference), `C * width` values.
    pub fn forward(&self, token: &[f32], state: &[f32], reference: &[f32]) -> Result<Vec<f32>, SnapshotError> {
        for (field, got, lin) in [
            ("token", token.len(), &self.token),
            ("state", state.len(), &self.state),
            ("reference", reference.len(), &self.chunk),
        ] {
            if got != lin.d_in() {
                return Err(SnapshotError::Input { field, got, expected: lin.d_in() });
            }
        }
        let mut x = self.token.apply(token, 1);
        x.extend(self.state.apply(state, 1));
        x.extend(self.chunk.apply(reference, 1));
        let mut x = self.norm1.apply(&self.fc1.apply(&x, 1));
        silu(&mut x);
        let mut x = self.norm2.apply(&self.fc2.apply(&x, 1));
        silu(&mut x);
        let out = self.head.apply(&x, 1);
        if out.iter().all(|v| v.is_finite()) {
            Ok(out)
        } else {
            Err(SnapshotError::NonFiniteOutput { version: self.version })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::init::Init;
    use crate::codec::model::{Dense, tensor2};
    use crate::rl::nets::NetDims;
    use burn::tensor::Device;

    fn random_actor() -> (ChunkActor, NetDims) {
        let device = Device::flex();
        let dims = NetDims { token: 16, state: 54, chunk: 4 * 32, hidden: 32, out: 4 * 32 };
        let mut actor = ChunkActor::init(&dims, 1, &device);
        actor.head = Dense::init(32, dims.out, &mut Init::new(2), &device);
        (actor, dims)
    }

    #[test]
    fn snapshot_matches_the_burn_actor() {
        let (actor, dims) = random_actor();
        let mut init = Init::new(3);
        let (token, state, reference) = (init.normal(16), init.normal(54), init.normal(dims.chunk));
        let device = Device::flex();
        let want = actor
            .forward(
                tensor2(token.clone(), [1, 16], &device),
                tensor2(state.clone(), [1, 54], &device),
                tensor2(reference.clone(), [1, dims.chunk], &device),
            )
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let got = ActorSnapshot::from_actor(&actor, 7).unwrap().forward(&token, &state, &reference).unwrap();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4, "{g} vs {w}");
        }
    }

    #[test]
    fn non_finite_weights_and_wrong_inputs_are_refused() {
        let (mut actor, dims) = random_actor();
        let snapshot = ActorSnapshot::from_actor(&actor, 1).unwrap();
        let err = snapshot.forward(&[0.0; 15], &[0.0; 54], &vec![0.0; dims.chunk]).unwrap_err();
        assert_eq!(err, SnapshotError::Input { field: "token", got: 15, expected: 16 });
        let device = Device::flex();
        let mut w = vec![0.0f32; 32 * dims.out];
        w[5] = f32::NAN;
        actor.head.weight = burn::module::Param::from_tensor(tensor2(w, [32, dims.out], &device));
        assert_eq!(ActorSnapshot::from_actor(&actor, 9).err(), Some(SnapshotError::NonFinite { version: 9 }));
    }
}
