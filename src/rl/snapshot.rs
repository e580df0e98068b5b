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

    /// The snapshot as a safetensors file (layers `token`, `state`, `chunk`, `fc1`, `norm1`, `fc2`,
    /// `norm2`, `head`; metadata `version` and, for a critic, `value_low` / `value_high`): what a
    /// remote learner sends its stations, readable by PyTorch as it is.
    pub fn to_safetensors(&self) -> Vec<u8> {
        use safetensors::tensor::{Dtype, TensorView};
        let mut named: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        for (name, lin) in self.lins() {
            let (w, b, d_in, d_out) = lin.parts();
            named.push((format!("{name}.weight"), vec![d_in, d_out], bytes(w)));
            named.push((format!("{name}.bias"), vec![d_out], bytes(b)));
        }
        for (name, ln) in [("norm1", &self.norm1), ("norm2", &self.norm2)] {
            let (g, b) = ln.parts();
            named.push((format!("{name}.gamma"), vec![g.len()], bytes(g)));
            named.push((format!("{name}.beta"), vec![b.len()], bytes(b)));
        }
        let views = named.iter().filter_map(|(n, shape, data)| {
            TensorView::new(Dtype::F32, shape.clone(), data).ok().map(|v| (n.clone(), v))
        });
        let mut meta = std::collections::HashMap::from([("version".to_string(), self.version.to_string())]);
        if let Some(r) = self.value_range {
            meta.insert("value_low".into(), r.low.to_string());
            meta.insert("value_high".into(), r.high.to_string());
        }
        safetensors::serialize(views, Some(meta)).unwrap_or_else(|e| unreachable!("snapshot tensors serialise: {e}"))
    }

    /// Read [`Self::to_safetensors`] back, checking every shape and that every weight is finite.
    pub fn from_safetensors(data: &[u8]) -> Result<Self, SnapshotError> {
        use safetensors::SafeTensors;
        let bad = |why: String| SnapshotError::Copy(format!("snapshot file: {why}"));
        let (_, meta) = SafeTensors::read_metadata(data).map_err(|e| bad(e.to_string()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let tensors = SafeTensors::deserialize(data).map_err(|e| bad(e.to_string()))?;
        let floats = |name: &str| -> Result<(Vec<usize>, Vec<f32>), SnapshotError> {
            let t = tensors.tensor(name).map_err(|_| bad(format!("no tensor {name}")))?;
            if t.dtype() != safetensors::Dtype::F32 {
                return Err(bad(format!("{name} is {:?}, not F32", t.dtype())));
            }
            let v = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            Ok((t.shape().to_vec(), v))
        };
        let lin = |name: &str| -> Result<Lin, SnapshotError> {
            let (shape, w) = floats(&format!("{name}.weight"))?;
            let (_, b) = floats(&format!("{name}.bias"))?;
            let [d_in, d_out] = shape[..] else { return Err(bad(format!("{name}.weight is not 2-D"))) };
            Lin::from_parts(w, b, d_in, d_out).ok_or_else(|| bad(format!("{name}: weight and bias disagree")))
        };
        let ln = |name: &str| -> Result<Ln, SnapshotError> {
            let (_, g) = floats(&format!("{name}.gamma"))?;
            let (_, b) = floats(&format!("{name}.beta"))?;
            Ln::from_parts(g, b).ok_or_else(|| bad(format!("{name}: gamma and beta disagree")))
        };
        let number = |key: &str| meta.get(key).map(|v| v.parse::<f64>().map_err(|_| bad(format!("{key} = {v}"))));
        let version = meta
            .get("version")
            .ok_or_else(|| bad("no version".into()))?
            .parse()
            .map_err(|_| bad("version is not a number".into()))?;
        let value_range = match (number("value_low").transpose()?, number("value_high").transpose()?) {
            (Some(low), Some(high)) => Some(ValueRange { low, high }),
            _ => None,
        };
        let snapshot = ActorSnapshot {
            version,
            token: lin("token")?,
            state: lin("state")?,
            chunk: lin("chunk")?,
            fc1: lin("fc1")?,
            norm1: ln("norm1")?,
            fc2: lin("fc2")?,
            norm2: ln("norm2")?,
            head: lin("head")?,
            value_range,
        };
        let width = |l: &Lin| l.parts().3;
        let embedded = width(&snapshot.token) + width(&snapshot.state) + width(&snapshot.chunk);
        if snapshot.fc1.d_in() != embedded
            || snapshot.fc2.d_in() != width(&snapshot.fc1)
            || snapshot.head.d_in() != width(&snapshot.fc2)
            || snapshot.norm1.parts().0.len() != width(&snapshot.fc1)
            || snapshot.norm2.parts().0.len() != width(&snapshot.fc2)
        {
            return Err(bad("the layers' widths do not chain".into()));
        }
        snapshot.check()?;
        Ok(snapshot)
    }

    fn lins(&self) -> [(&'static str, &Lin); 6] {
        [
            ("token", &self.token),
            ("state", &self.state),
            ("chunk", &self.chunk),
            ("fc1", &self.fc1),
            ("fc2", &self.fc2),
            ("head", &self.head),
        ]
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

    #[test]
    fn a_snapshot_file_reads_back_to_the_same_actor_and_damage_is_refused() {
        let (actor, dims) = random_actor();
        let snapshot = ActorSnapshot::from_actor(&actor, 12).unwrap();
        let bytes = snapshot.to_safetensors();
        let back = ActorSnapshot::from_safetensors(&bytes).unwrap();
        assert_eq!(back.version, 12);
        let mut init = Init::new(4);
        let (token, state, reference) = (init.normal(16), init.normal(54), init.normal(dims.chunk));
        assert_eq!(back.forward(&token, &state, &reference), snapshot.forward(&token, &state, &reference));
        let mut torn = bytes.clone();
        torn.truncate(bytes.len() - 10);
        assert!(ActorSnapshot::from_safetensors(&torn).is_err());
        let poisoned = snapshot.corrupted(13).to_safetensors();
        assert_eq!(ActorSnapshot::from_safetensors(&poisoned).err(), Some(SnapshotError::NonFinite { version: 13 }));
    }
}
