//! Deterministic synthetic inputs for recorder tests, benchmarks and demos: control frames with
//! moving joints, camera images with rendered-scene-like content (shaded surfaces, moving objects,
//! sensor noise — so JPEG sizes are realistic, unlike a constant color), tracker and glove samples.

use crate::control::safety::SafetyReport;
use crate::control::{Frame, Mode, PolicyChunk};
use crate::devices::{GloveSample, Image, Stamped, TrackerPose};
use crate::layout::{HAND_DOF, JOINT_DIM, JointVector, LATENT_DIM, Side};
use nalgebra::{UnitQuaternion, Vector3};
use std::sync::Arc;

fn wave(i: usize, t_s: f64) -> f64 {
    0.3 * (t_s * (0.5 + 0.07 * i as f64) + i as f64).sin()
}

/// A control frame at `tick` (30 Hz from `origin_ns`), all fields populated.
pub fn synthetic_frame(tick: u64, time_ns: u64) -> Frame {
    let t_s = time_ns as f64 * 1e-9;
    let mut q = JointVector::zeros();
    let mut cmd = JointVector::zeros();
    let mut op = JointVector::zeros();
    for i in 0..JOINT_DIM {
        q[i] = wave(i, t_s - 0.03);
        cmd[i] = wave(i, t_s);
        op[i] = wave(i, t_s + 0.01);
    }
    let policy = tick % 90 >= 45;
    Frame {
        tick,
        time_ns,
        mode: if policy { Mode::Policy } else { Mode::Teleop },
        measured: Some(Stamped::new(time_ns.saturating_sub(4_000_000), q)),
        requested: cmd,
        executed: cmd,
        operator: op,
        operator_live: [true, true, !policy, true],
        intervention: !policy,
        safety: SafetyReport {
            rejected_non_finite: false,
            clamped_joints: (tick % 3) as usize,
            rate_limited_joints: 0,
            tracking_limited_joints: 0,
        },
        policy_frame: policy.then_some((tick / 25, (tick % 25) as usize)),
        alignment: crate::control::alignment::align(&op, &cmd, !policy, 0.15),
        blend_alpha: None,
    }
}

fn noise(x: u32, y: u32, t: u32) -> i32 {
    let mut h = x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77) ^ t.wrapping_mul(0xC2B2_AE3D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x27D4_EB2F);
    h ^= h >> 13;
    (h % 7) as i32 - 3
}

/// A rendered-looking RGB8 frame of a table scene at time `t_s` from camera `view` (0, 1, 2...):
/// a lit wall gradient, a textured table, two shaded moving objects and a gripper-like shape,
/// plus sensor noise.
pub fn synthetic_image(width: u32, height: u32, t_s: f64, view: u32) -> Image {
    let mut rgb = vec![0u8; (width * height * 3) as usize];
    let w = width as f64;
    let h = height as f64;
    let horizon = 0.45 + 0.05 * f64::from(view % 3);
    let blobs = [
        (0.35 + 0.15 * (t_s * 0.7).sin(), 0.65, 0.09, [200.0, 60.0, 40.0]),
        (0.65 + 0.1 * (t_s * 0.5 + 1.0).cos(), 0.7 + 0.05 * (t_s).sin(), 0.07, [50.0, 120.0, 210.0]),
        (0.5 + 0.2 * (t_s * 0.9).sin(), 0.35 + 0.1 * (t_s * 1.3).cos(), 0.06, [180.0, 180.0, 170.0]),
    ];
    let frame_no = (t_s * 30.0) as u32;
    for y in 0..height {
        for x in 0..width {
            let u = f64::from(x) / w;
            let v = f64::from(y) / h;
            let mut c = if v < horizon {
                // Wall: light falls off away from a lamp at the top left.
                let light = 1.0 - 0.5 * ((u - 0.2).powi(2) + (v - 0.0).powi(2)).sqrt();
                [170.0 * light, 165.0 * light, 150.0 * light]
            } else {
                // Table: wood-like stripes in perspective.
                let depth = (v - horizon) / (1.0 - horizon) + 0.05;
                let stripe = ((u - 0.5) / depth * 18.0).sin() * 0.5 + 0.5;
                let shade = 0.6 + 0.4 * depth;
                [(120.0 + 30.0 * stripe) * shade, (80.0 + 20.0 * stripe) * shade, (50.0 + 10.0 * stripe) * shade]
            };
            for (bx, by, r, color) in blobs {
                let dx = (u - bx) / r;
                let dy = (v - by) / r;
                let d2 = dx * dx + dy * dy;
                if d2 < 1.0 {
                    // Lambertian shading of a sphere lit from the top left.
                    let nz = (1.0 - d2).sqrt();
                    let lum = (0.3 + 0.7 * (-0.4 * dx - 0.5 * dy + 0.77 * nz).max(0.0)).min(1.0);
                    c = [color[0] * lum, color[1] * lum, color[2] * lum];
                }
            }
            let i = ((y * width + x) * 3) as usize;
            for k in 0..3 {
                let n = noise(x, y, frame_no.wrapping_add(k as u32 * 7919 + view * 104_729));
                rgb[i + k] = (c[k] as i32 + n).clamp(0, 255) as u8;
            }
        }
    }
    Image { width, height, rgb: Arc::new(rgb) }
}

/// A wrist tracker pose moving on a small circle.
pub fn synthetic_tracker(side: Side, capture_ns: u64) -> Stamped<TrackerPose> {
    let t = capture_ns as f64 * 1e-9;
    let s = if side == Side::Left { -1.0 } else { 1.0 };
    Stamped::new(
        capture_ns,
        TrackerPose {
            position_m: Vector3::new(0.4 + 0.05 * t.cos(), s * 0.25 + 0.05 * t.sin(), 1.1),
            orientation: UnitQuaternion::from_euler_angles(0.1 * t.sin(), 0.2, s * 0.3),
            valid: true,
        },
    )
}

/// A glove sample with slowly curling fingers.
pub fn synthetic_glove(capture_ns: u64) -> Stamped<GloveSample> {
    let t = capture_ns as f64 * 1e-9;
    let mut angles_rad = [0.0; HAND_DOF];
    for (j, a) in angles_rad.iter_mut().enumerate() {
        *a = 0.6 + 0.5 * (t + j as f64 * 0.2).sin();
    }
    Stamped::new(capture_ns, GloveSample { angles_rad, confidence: [0.95; HAND_DOF], device_time_us: None })
}

/// A policy chunk of `horizon` frames with a latent chunk.
pub fn synthetic_chunk(request_id: u64, horizon: usize) -> PolicyChunk {
    let frames = (0..horizon)
        .map(|k| {
            let mut q = JointVector::zeros();
            for i in 0..JOINT_DIM {
                q[i] = wave(i, k as f64 / 30.0);
            }
            q
        })
        .collect();
    let latent = (0..horizon).map(|k| (0..LATENT_DIM).map(|d| ((k * d) as f32 * 0.01).sin()).collect()).collect();
    PolicyChunk {
        request_id,
        frames,
        latent: Some(latent),
        rl_token: None,
        server_infer_ms: Some(41.5),
        server_prev_total_ms: Some(60.0),
    }
}
