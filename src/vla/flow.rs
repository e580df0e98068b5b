//! Conditional flow matching on action chunks (paper eq. sft-loss): the noisy chunk
//! `x_t = t eps + (1 - t) z`, the target field `u = eps - z`, the flow time
//! `t = (1 - t_min) Beta(a, 1) + t_min`, and the Euler integration from noise (t = 1) to a chunk
//! (t = 0). Host-side `f32` math, shared by training (which builds tensors from it) and inference.

use crate::codec::init::Init;

/// A flow time: `(1 - t_min) b + t_min` with `b ~ Beta(a, 1)`, drawn by inverting its CDF `b^a`.
pub fn sample_flow_time(rng: &mut Init, a: f64, t_min: f64) -> f32 {
    let u = rng.range(0.0, 1.0);
    let b = u.powf(1.0 / a);
    ((1.0 - t_min) * b + t_min) as f32
}

/// The point at flow time `t` on the straight path from `z` (t = 0) to `eps` (t = 1).
pub fn noisy_chunk(z: &[f32], eps: &[f32], t: f32) -> Vec<f32> {
    z.iter().zip(eps).map(|(z, e)| t * e + (1.0 - t) * z).collect()
}

/// The field the action expert is trained to output along that path.
pub fn target_field(z: &[f32], eps: &[f32]) -> Vec<f32> {
    z.iter().zip(eps).map(|(z, e)| e - z).collect()
}

/// Integrate `dx/dt = v(x, t)` from `x = noise` at t = 1 down to t = 0 in `steps` Euler steps.
pub fn integrate(noise: Vec<f32>, steps: usize, field: impl FnMut(&[f32], f32) -> Vec<f32>) -> Vec<f32> {
    integrate_guided(noise, steps, field, None)
}

/// What a chunk must continue (real-time chunking): per value, a target and how strongly the
/// integration is pulled to it (1 on the frames that will already have run, fading after).
pub struct Inpainting<'a> {
    pub target: &'a [f32],
    pub weight: &'a [f32],
}

/// [`integrate`], inpainting `guide`: at every step the clean chunk the field points to,
/// `z = x - t v`, is pulled to the target by the weight, and the step goes on the straight path
/// between that chunk and its noise `eps = x + (1 - t) v`. With zero weights this is exactly the
/// Euler step `x - dt v`.
pub fn integrate_guided(
    noise: Vec<f32>,
    steps: usize,
    mut field: impl FnMut(&[f32], f32) -> Vec<f32>,
    guide: Option<&Inpainting<'_>>,
) -> Vec<f32> {
    let dt = 1.0 / steps.max(1) as f32;
    let mut x = noise;
    for k in 0..steps.max(1) {
        let t = 1.0 - k as f32 * dt;
        let v = field(&x, t);
        match guide {
            None => {
                for (x, v) in x.iter_mut().zip(&v) {
                    *x -= dt * v;
                }
            }
            Some(g) => {
                for (i, (x, v)) in x.iter_mut().zip(&v).enumerate() {
                    let (z, eps) = (*x - t * v, *x + (1.0 - t) * v);
                    let w = g.weight.get(i).copied().unwrap_or(0.0);
                    let z = z + w * (g.target.get(i).copied().unwrap_or(z) - z);
                    let s = t - dt;
                    *x = s * eps + (1.0 - s) * z;
                }
            }
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inpainting_pins_the_guided_values_and_leaves_zero_weights_alone() {
        let noise: Vec<f32> = (0..8).map(|i| i as f32 * 0.3 - 1.0).collect();
        // A field that flows every value to 0.5.
        let field = |x: &[f32], t: f32| x.iter().map(|x| (x - 0.5) / t.max(1e-3)).collect::<Vec<f32>>();
        let plain = integrate(noise.clone(), 10, field);
        let zeros = [0.0f32; 8];
        let none = Inpainting { target: &zeros, weight: &zeros };
        let same = integrate_guided(noise.clone(), 10, field, Some(&none));
        for (a, b) in plain.iter().zip(&same) {
            assert!((a - b).abs() < 1e-5, "zero weights change nothing: {a} against {b}");
        }
        let target = [2.0f32; 8];
        let weight = [1.0, 1.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0];
        let guided = integrate_guided(noise, 10, field, Some(&Inpainting { target: &target, weight: &weight }));
        for i in 0..3 {
            assert!((guided[i] - 2.0).abs() < 1e-4, "value {i} is the target: {}", guided[i]);
        }
        assert!(guided[3] > 0.6 && guided[3] < 2.0, "half weight lands between: {}", guided[3]);
        for i in 4..8 {
            assert!((guided[i] - plain[i]).abs() < 1e-5);
        }
    }

    #[test]
    fn the_flow_time_follows_the_scaled_beta() {
        let mut rng = Init::new(7);
        let n = 200_000;
        let ts: Vec<f64> = (0..n).map(|_| f64::from(sample_flow_time(&mut rng, 1.5, 0.001))).collect();
        assert!(ts.iter().all(|t| (0.001..=1.0).contains(t)));
        let mean = ts.iter().sum::<f64>() / n as f64;
        // E[Beta(1.5, 1)] = 0.6, scaled: 0.999 * 0.6 + 0.001.
        assert!((mean - 0.6004).abs() < 0.003, "mean {mean}");
        // CDF of Beta(1.5, 1) at b: b^1.5; at t = 0.5005 (b = 0.5): 0.354.
        let below = ts.iter().filter(|t| **t <= 0.5005).count() as f64 / n as f64;
        assert!((below - 0.5f64.powf(1.5)).abs() < 0.005, "P(t <= 0.5) = {below}");
        // Beta(1, 1) would put half below 0.5: the shape is really in force.
        assert!(below < 0.4);
    }

    #[test]
    fn the_path_and_its_field_are_the_papers() {
        let (z, eps) = (vec![1.0, -2.0], vec![0.5, 0.5]);
        assert_eq!(noisy_chunk(&z, &eps, 0.0), z);
        assert_eq!(noisy_chunk(&z, &eps, 1.0), eps);
        assert_eq!(noisy_chunk(&z, &eps, 0.25), vec![0.875, -1.375]);
        assert_eq!(target_field(&z, &eps), vec![-0.5, 2.5]);
        // The one-step estimate x_t - t u recovers z anywhere on the path.
        let x = noisy_chunk(&z, &eps, 0.3);
        let u = target_field(&z, &eps);
        let back: Vec<f32> = x.iter().zip(&u).map(|(x, u)| x - 0.3 * u).collect();
        assert!(back.iter().zip(&z).all(|(b, z)| (b - z).abs() < 1e-6));
    }

    #[test]
    fn euler_follows_the_field_from_noise_to_the_chunk() {
        // The exact field of a straight path: ten steps land on z.
        let (z, eps) = (vec![0.2f32, -0.7, 1.5], vec![1.0f32, 0.3, -0.4]);
        let u = target_field(&z, &eps);
        let mut calls = Vec::new();
        let out = integrate(eps.clone(), 10, |_, t| {
            calls.push(t);
            u.clone()
        });
        assert!(out.iter().zip(&z).all(|(o, z)| (o - z).abs() < 1e-5), "{out:?}");
        assert_eq!(calls.len(), 10);
        assert!((calls[0] - 1.0).abs() < 1e-6 && (calls[9] - 0.1).abs() < 1e-6);
        // A curved field dx/dt = x: the exact solution from t = 1 to 0 is x e^-1; Euler with
        // step 0.1 gives x 0.9^10, and the integrator must reproduce exactly that.
        let out = integrate(vec![1.0], 10, |x, _| x.to_vec());
        assert!((out[0] - 0.9f32.powi(10)).abs() < 1e-6, "{}", out[0]);
    }
}
