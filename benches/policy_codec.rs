//! Cost of one policy request on our side of the openpi protocol: encoding the observation (3
//! cameras 224x224x3 uint8, 54-float state, prompt), decoding the result (32 x 54 float32 actions,
//! 2048-float rl_token, timing maps), and a whole loopback round trip through our client and our
//! server with a trivial policy. Compare with tests/conformance/bench_openpi_pack.py.

use criterion::{Criterion, criterion_group, criterion_main};
use dexloop::config::{ChunkConfig, PolicyEndpointConfig, PolicyTimingConfig};
use dexloop::control::{ChunkRequest, PolicySource};
use dexloop::devices::Image;
use dexloop::latent::ArmsOnlyDecoder;
use dexloop::layout::{JOINT_DIM, JointVector};
use dexloop::policy::observation::{decode_observation, encode_observation};
use dexloop::policy::protocol::{ResultExpectation, ResultTiming, decode_result, encode_result};
use dexloop::policy::{
    ActionFrame, ActionSpace, ClientOptions, HoldSimPolicy, OpenpiClient, ServeOptions, StateDtype, chunk_from_result,
    serve,
};
use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

fn images() -> Vec<(String, Arc<Image>)> {
    ["head", "wrist_left", "wrist_right"]
        .iter()
        .enumerate()
        .map(|(c, name)| {
            let rgb = (0..224 * 224 * 3).map(|i| ((i * 7 + c * 31) % 251) as u8).collect();
            (name.to_string(), Arc::new(Image { width: 224, height: 224, rgb: Arc::new(rgb) }))
        })
        .collect()
}

fn q0() -> JointVector {
    let mut q = JointVector::zeros();
    for (i, v) in q.0.iter_mut().enumerate() {
        *v = 0.01 * i as f64;
    }
    q
}

fn result_bytes() -> Vec<u8> {
    let actions: Vec<Vec<f32>> = (0..32).map(|t| (0..JOINT_DIM).map(|j| 1e-3 * (t * j) as f32).collect()).collect();
    let token: Vec<f32> = (0..2048).map(|i| (i as f32 * 0.01).sin()).collect();
    let timing = ResultTiming { policy_infer_ms: Some(12.5), server_infer_ms: Some(13.0), prev_total_ms: Some(20.0) };
    encode_result(&actions, Some(&token), &timing).unwrap_or_default()
}

fn codec(c: &mut Criterion) {
    let keys = PolicyEndpointConfig::default();
    let images = images();
    let q0 = q0();
    let prompt = "pick up the red cube and place it in the bowl";
    let result = result_bytes();
    let expect = ResultExpectation { horizon: 32, action_space: Some(ActionSpace::Raw), rl_token_dim: 2048 };

    c.bench_function("encode_observation_3x224x224_state54_prompt", |b| {
        b.iter(|| encode_observation(&keys, StateDtype::F32, black_box(&q0), black_box(&images), prompt, None))
    });
    c.bench_function("decode_result_32x54_rl_token2048", |b| b.iter(|| decode_result(black_box(&result), &expect)));
    c.bench_function("per_request_encode_obs_plus_decode_result_to_chunk", |b| {
        b.iter(|| {
            let obs = encode_observation(&keys, StateDtype::F32, black_box(&q0), black_box(&images), prompt, None);
            let decoded = decode_result(black_box(&result), &expect).map_err(|e| e.into_fault());
            let chunk = decoded.and_then(|r| chunk_from_result(1, &q0, r, ActionFrame::RelativeToQ0, &ArmsOnlyDecoder));
            (obs.map(|o| o.len()), chunk.map(|c| c.frames.len()))
        })
    });
    if let Ok(obs) = encode_observation(&keys, StateDtype::F32, &q0, &images, prompt, None) {
        c.bench_function("server_decode_observation_3x224x224", |b| {
            b.iter(|| decode_observation(black_box(&obs), &keys.state_key, &keys.prompt_key))
        });
    }
}

fn loopback(c: &mut Criterion) {
    let chunk = ChunkConfig::default();
    let server = match serve(
        std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
        Box::new(HoldSimPolicy::new(&chunk)),
        ServeOptions::default(),
    ) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("loopback bench skipped: {e}");
            return;
        }
    };
    let endpoint = PolicyEndpointConfig { url: server.url(), ..PolicyEndpointConfig::default() };
    let options = ClientOptions::new(endpoint, &chunk, &PolicyTimingConfig::default());
    let Ok(mut client) = OpenpiClient::start(options, Box::new(ArmsOnlyDecoder)) else {
        eprintln!("loopback bench skipped: client did not start");
        return;
    };
    let images = images();
    let q0 = q0();
    let mut id = 0u64;
    c.bench_function("loopback_round_trip_hold_policy_3x224x224", |b| {
        b.iter(|| {
            id += 1;
            client.request(ChunkRequest {
                id,
                q0,
                issued_ns: 0,
                images: images.clone(),
                prompt: "pick".into(),
                rtc: None,
            });
            client.wait_reply(0, Duration::from_secs(5))
        })
    });
    let timings = client.monitor().recent_timings();
    if !timings.is_empty() {
        let n = timings.len() as f64;
        let mean = |f: fn(&dexloop::policy::ChunkTiming) -> f64| timings.iter().map(f).sum::<f64>() / n;
        eprintln!(
            "client-side breakdown over the last {} round trips: encode {:.1} us, wire+server {:.3} ms, decode {:.1} us, server infer {:.3} ms",
            timings.len(),
            mean(|t| t.encode_us),
            mean(|t| t.round_trip_ms),
            mean(|t| t.decode_us),
            mean(|t| t.server_infer_ms.unwrap_or(0.0)),
        );
    }
}

criterion_group!(benches, codec, loopback);
criterion_main!(benches);
