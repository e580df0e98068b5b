//! The model file: every parameter of both hands as a named little-endian f32 tensor in one
//! safetensors file, in PyTorch's layouts (linear weights `[out, in]`), so a codec trained in
//! PyTorch or JAX loads unchanged. Names and shapes are documented in devices/PROTOCOLS.md.
//!
//! Loading checks every expected tensor (present, f32, exact shape, finite) and refuses extras, so
//! a wrong or damaged file fails here with its name and reason, never later at decode time.

use super::CodecError;
use super::fast::values;
use super::model::{Block, Dense, HandNet, NetShape, Norm, tensor1, tensor2};
use super::vae::{Architecture, HandVae};
use crate::layout::Side;
use burn::module::Param;
use burn::tensor::Device;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// A named tensor: shape and row-major values.
pub(crate) type NamedTensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// `[rows, cols]` row-major -> `[cols, rows]` row-major.
fn transpose(v: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; v.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = v[r * cols + c];
        }
    }
    out
}

fn put_dense(out: &mut NamedTensors, name: &str, d: &Dense) -> Result<(), CodecError> {
    let [d_in, d_out] = d.weight.dims();
    let w = values(d.weight.val())?;
    out.insert(format!("{name}.weight"), (vec![d_out, d_in], transpose(&w, d_in, d_out)));
    out.insert(format!("{name}.bias"), (vec![d_out], values(d.bias.val())?));
    Ok(())
}

fn put_norm(out: &mut NamedTensors, name: &str, n: &Norm) -> Result<(), CodecError> {
    let d = n.gamma.dims()[0];
    out.insert(format!("{name}.weight"), (vec![d], values(n.gamma.val())?));
    out.insert(format!("{name}.bias"), (vec![d], values(n.beta.val())?));
    Ok(())
}

fn put_net(out: &mut NamedTensors, prefix: &str, net: &HandNet) -> Result<(), CodecError> {
    put_dense(out, &format!("{prefix}.frame_in"), &net.frame_in)?;
    let [h, d] = net.time_embed.dims();
    out.insert(format!("{prefix}.time_embed"), (vec![h, d], values(net.time_embed.val())?));
    put_dense(out, &format!("{prefix}.cond_in"), &net.cond_in)?;
    put_dense(out, &format!("{prefix}.cond_hidden"), &net.cond_hidden)?;
    put_norm(out, &format!("{prefix}.embed_norm"), &net.embed_norm)?;
    for (i, b) in net.blocks.iter().enumerate() {
        let p = format!("{prefix}.blocks.{i}");
        put_norm(out, &format!("{p}.norm1"), &b.norm1)?;
        put_dense(out, &format!("{p}.attn.qkv"), &b.qkv)?;
        put_dense(out, &format!("{p}.attn.out"), &b.out)?;
        put_norm(out, &format!("{p}.norm2"), &b.norm2)?;
        put_dense(out, &format!("{p}.mlp.fc1"), &b.fc1)?;
        put_dense(out, &format!("{p}.mlp.fc2"), &b.fc2)?;
    }
    put_norm(out, &format!("{prefix}.final_norm"), &net.final_norm)?;
    put_dense(out, &format!("{prefix}.head"), &net.head)
}

/// All tensors of one hand, named `{side}.encoder.*` and `{side}.decoder.*`.
pub(crate) fn export_hand(side: Side, vae: &HandVae) -> Result<NamedTensors, CodecError> {
    let mut out = NamedTensors::new();
    put_net(&mut out, &format!("{}.encoder", side.name()), &vae.encoder)?;
    put_net(&mut out, &format!("{}.decoder", side.name()), &vae.decoder)?;
    Ok(out)
}

/// The names and shapes a net of `shape` must have under `prefix` (PyTorch layout).
pub(crate) fn expected_net(prefix: &str, shape: &NetShape) -> Vec<(String, Vec<usize>)> {
    let d = shape.d_model;
    let m = shape.mlp_ratio * d;
    let mut out = Vec::new();
    let dense = |name: String, i: usize, o: usize, out: &mut Vec<(String, Vec<usize>)>| {
        out.push((format!("{name}.weight"), vec![o, i]));
        out.push((format!("{name}.bias"), vec![o]));
    };
    let norm = |name: String, out: &mut Vec<(String, Vec<usize>)>| {
        out.push((format!("{name}.weight"), vec![d]));
        out.push((format!("{name}.bias"), vec![d]));
    };
    dense(format!("{prefix}.frame_in"), shape.in_dim, d, &mut out);
    out.push((format!("{prefix}.time_embed"), vec![shape.horizon, d]));
    dense(format!("{prefix}.cond_in"), shape.cond_dim, d, &mut out);
    dense(format!("{prefix}.cond_hidden"), d, d, &mut out);
    norm(format!("{prefix}.embed_norm"), &mut out);
    for i in 0..shape.layers {
        let p = format!("{prefix}.blocks.{i}");
        norm(format!("{p}.norm1"), &mut out);
        dense(format!("{p}.attn.qkv"), d, 3 * d, &mut out);
        dense(format!("{p}.attn.out"), d, d, &mut out);
        norm(format!("{p}.norm2"), &mut out);
        dense(format!("{p}.mlp.fc1"), d, m, &mut out);
        dense(format!("{p}.mlp.fc2"), m, d, &mut out);
    }
    norm(format!("{prefix}.final_norm"), &mut out);
    dense(format!("{prefix}.head"), d, shape.out_dim, &mut out);
    out
}

/// Write both hands' tensors and `metadata` to one safetensors file.
pub(crate) fn save_safetensors(
    path: &Path,
    tensors: &NamedTensors,
    metadata: BTreeMap<String, String>,
) -> Result<(), CodecError> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, (shape, v))| (name.clone(), shape.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views = bytes
        .iter()
        .map(|(name, shape, data)| {
            TensorView::new(Dtype::F32, shape.clone(), data)
                .map(|v| (name.clone(), v))
                .map_err(|e| CodecError::bad_tensor(path, name, e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let meta: std::collections::HashMap<String, String> = metadata.into_iter().collect();
    let data = safetensors::serialize(views, Some(meta)).map_err(|e| CodecError::bad_file(path, e.to_string()))?;
    std::fs::write(path, sorted_header(data)).map_err(|source| CodecError::Write { file: path.into(), source })
}

/// safetensors writes the `__metadata__` map in a `HashMap`'s order, which changes from run to run;
/// the header rewritten with sorted keys (same length, the same padding) makes the same weights
/// the same file, byte for byte.
fn sorted_header(mut data: Vec<u8>) -> Vec<u8> {
    let Some(n) = data.get(..8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize) else {
        return data;
    };
    let Some(header) = data.get(8..8 + n) else { return data };
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header.trim_ascii_end()) else { return data };
    let Ok(sorted) = serde_json::to_string(&value) else { return data };
    if sorted.len() > n {
        return data;
    }
    let padded = sorted.into_bytes().into_iter().chain(std::iter::repeat(b' ')).take(n);
    data.splice(8..8 + n, padded);
    data
}

/// A parsed model file: tensors checked against the architecture of the card.
pub(crate) struct LoadedWeights {
    pub tensors: NamedTensors,
}

/// Read and check a model file against `arch` for `sides`.
pub(crate) fn load_safetensors(
    path: &Path,
    bytes: &[u8],
    arch: &Architecture,
    sides: &[Side],
) -> Result<LoadedWeights, CodecError> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| CodecError::bad_file(path, format!("not a safetensors file: {e}")))?;
    let mut expected = Vec::new();
    for side in sides {
        expected.extend(expected_net(&format!("{}.encoder", side.name()), &arch.encoder()));
        expected.extend(expected_net(&format!("{}.decoder", side.name()), &arch.decoder()));
    }
    let wanted: BTreeSet<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
    if let Some(extra) = st.names().into_iter().find(|n| !wanted.contains(n)) {
        return Err(CodecError::bad_tensor(path, extra, "not part of this architecture (wrong hand or shape?)"));
    }
    let mut tensors = NamedTensors::new();
    for (name, shape) in expected {
        let view = st.tensor(&name).map_err(|_| CodecError::bad_tensor(path, &name, "missing"))?;
        if view.dtype() != Dtype::F32 {
            return Err(CodecError::bad_tensor(path, &name, format!("dtype {:?}, expected F32", view.dtype())));
        }
        if view.shape() != shape.as_slice() {
            return Err(CodecError::bad_tensor(path, &name, format!("shape {:?}, expected {:?}", view.shape(), shape)));
        }
        let v: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        if v.iter().any(|x| !x.is_finite()) {
            return Err(CodecError::bad_tensor(path, &name, "has a non-finite value"));
        }
        tensors.insert(name, (shape, v));
    }
    Ok(LoadedWeights { tensors })
}

fn take(t: &mut NamedTensors, name: &str) -> Result<(Vec<usize>, Vec<f32>), CodecError> {
    t.remove(name).ok_or_else(|| CodecError::Input(format!("tensor `{name}` missing after checking")))
}

fn dense_from(t: &mut NamedTensors, name: &str, device: &Device) -> Result<Dense, CodecError> {
    let (shape, w) = take(t, &format!("{name}.weight"))?;
    let (_, b) = take(t, &format!("{name}.bias"))?;
    let (d_out, d_in) = (shape[0], shape[1]);
    Ok(Dense {
        weight: Param::from_tensor(tensor2(transpose(&w, d_out, d_in), [d_in, d_out], device)),
        bias: Param::from_tensor(tensor1(b, device)),
    })
}

fn norm_from(t: &mut NamedTensors, name: &str, device: &Device) -> Result<Norm, CodecError> {
    let (_, g) = take(t, &format!("{name}.weight"))?;
    let (_, b) = take(t, &format!("{name}.bias"))?;
    Ok(Norm { gamma: Param::from_tensor(tensor1(g, device)), beta: Param::from_tensor(tensor1(b, device)) })
}

fn net_from(t: &mut NamedTensors, prefix: &str, shape: &NetShape, device: &Device) -> Result<HandNet, CodecError> {
    let frame_in = dense_from(t, &format!("{prefix}.frame_in"), device)?;
    let (ts, tv) = take(t, &format!("{prefix}.time_embed"))?;
    let time_embed = Param::from_tensor(tensor2(tv, [ts[0], ts[1]], device));
    let cond_in = dense_from(t, &format!("{prefix}.cond_in"), device)?;
    let cond_hidden = dense_from(t, &format!("{prefix}.cond_hidden"), device)?;
    let embed_norm = norm_from(t, &format!("{prefix}.embed_norm"), device)?;
    let mut blocks = Vec::with_capacity(shape.layers);
    for i in 0..shape.layers {
        let p = format!("{prefix}.blocks.{i}");
        blocks.push(Block {
            norm1: norm_from(t, &format!("{p}.norm1"), device)?,
            qkv: dense_from(t, &format!("{p}.attn.qkv"), device)?,
            out: dense_from(t, &format!("{p}.attn.out"), device)?,
            norm2: norm_from(t, &format!("{p}.norm2"), device)?,
            fc1: dense_from(t, &format!("{p}.mlp.fc1"), device)?,
            fc2: dense_from(t, &format!("{p}.mlp.fc2"), device)?,
            heads: shape.heads,
        });
    }
    Ok(HandNet {
        frame_in,
        time_embed,
        cond_in,
        cond_hidden,
        embed_norm,
        blocks,
        final_norm: norm_from(t, &format!("{prefix}.final_norm"), device)?,
        head: dense_from(t, &format!("{prefix}.head"), device)?,
    })
}

/// Build one hand's VAE from checked tensors (consumes that hand's entries).
pub(crate) fn import_hand(
    tensors: &mut NamedTensors,
    side: Side,
    arch: &Architecture,
    device: &Device,
) -> Result<HandVae, CodecError> {
    Ok(HandVae {
        encoder: net_from(tensors, &format!("{}.encoder", side.name()), &arch.encoder(), device)?,
        decoder: net_from(tensors, &format!("{}.decoder", side.name()), &arch.decoder(), device)?,
    })
}
