//! The One-Euro filter (Casiez, Roussel, Vogel, CHI 2012): a low-pass whose cutoff rises with speed,
//! so a still hand is steady and a fast one does not lag. Time comes from sample timestamps.

use crate::config::OneEuroConfig;
use std::f64::consts::PI;

/// One scalar channel.
#[derive(Clone, Debug)]
pub(crate) struct OneEuro {
    config: OneEuroConfig,
    last: Option<(u64, f64, f64)>,
}

fn alpha(cutoff_hz: f64, dt_s: f64) -> f64 {
    let tau = 1.0 / (2.0 * PI * cutoff_hz);
    1.0 / (1.0 + tau / dt_s)
}

impl OneEuro {
    pub fn new(config: OneEuroConfig) -> Self {
        OneEuro { config, last: None }
    }

    /// Filter `x` sampled at `t_ns`. A sample not newer than the last one returns the last output.
    pub fn filter(&mut self, t_ns: u64, x: f64) -> f64 {
        let Some((t0, x0, dx0)) = self.last else {
            self.last = Some((t_ns, x, 0.0));
            return x;
        };
        if t_ns <= t0 {
            return x0;
        }
        let dt = crate::clock::ns_to_secs(t_ns - t0);
        let dx = (x - x0) / dt;
        let a_d = alpha(self.config.d_cutoff, dt);
        let dx_hat = dx0 + a_d * (dx - dx0);
        let cutoff = self.config.min_cutoff + self.config.beta * dx_hat.abs();
        let a = alpha(cutoff, dt);
        let x_hat = x0 + a * (x - x0);
        self.last = Some((t_ns, x_hat, dx_hat));
        x_hat
    }

    pub(crate) fn reset(&mut self) {
        self.last = None;
    }
}

/// A filtered pose: three position channels and four quaternion channels, renormalised, with the
/// quaternion kept in the hemisphere of the previous output so q and -q do not fight.
#[derive(Clone, Debug)]
pub(crate) struct PoseFilter {
    position: [OneEuro; 3],
    rotation: [OneEuro; 4],
    last_q: Option<nalgebra::UnitQuaternion<f64>>,
}

impl PoseFilter {
    pub fn new(config: OneEuroConfig) -> Self {
        PoseFilter {
            position: std::array::from_fn(|_| OneEuro::new(config)),
            rotation: std::array::from_fn(|_| OneEuro::new(config)),
            last_q: None,
        }
    }

    pub fn filter(&mut self, t_ns: u64, pose: &nalgebra::Isometry3<f64>) -> nalgebra::Isometry3<f64> {
        let p = pose.translation.vector;
        let fp = nalgebra::Vector3::new(
            self.position[0].filter(t_ns, p.x),
            self.position[1].filter(t_ns, p.y),
            self.position[2].filter(t_ns, p.z),
        );
        let mut q = *pose.rotation.quaternion();
        if let Some(last) = self.last_q
            && q.dot(last.quaternion()) < 0.0
        {
            q = -q;
        }
        let c = q.coords;
        let fq = nalgebra::Quaternion::new(
            self.rotation[3].filter(t_ns, c.w),
            self.rotation[0].filter(t_ns, c.x),
            self.rotation[1].filter(t_ns, c.y),
            self.rotation[2].filter(t_ns, c.z),
        );
        let uq = if fq.norm() > 1e-9 { nalgebra::UnitQuaternion::from_quaternion(fq) } else { pose.rotation };
        self.last_q = Some(uq);
        nalgebra::Isometry3::from_parts(fp.into(), uq)
    }

    pub(crate) fn reset(&mut self) {
        self.position.iter_mut().chain(self.rotation.iter_mut()).for_each(OneEuro::reset);
        self.last_q = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn passes_a_constant_and_smooths_noise() {
        let mut f = OneEuro::new(OneEuroConfig::default());
        for i in 0..100 {
            assert!((f.filter(i * 10 * MS, 2.0) - 2.0).abs() < 1e-12);
        }
        let mut f = OneEuro::new(OneEuroConfig { min_cutoff: 1.0, beta: 0.0, d_cutoff: 1.0 });
        let (mut raw_var, mut out_var) = (0.0, 0.0);
        for i in 0..1000u64 {
            let noise = if i % 2 == 0 { 0.01 } else { -0.01 };
            let y = f.filter(i * 10 * MS, noise);
            if i > 100 {
                raw_var += noise * noise;
                out_var += y * y;
            }
        }
        assert!(out_var < raw_var * 0.01, "{out_var} vs {raw_var}");
    }

    #[test]
    fn higher_beta_lags_less_on_a_ramp() {
        let lag = |beta| {
            let mut f = OneEuro::new(OneEuroConfig { min_cutoff: 1.0, beta, d_cutoff: 1.0 });
            let mut y = 0.0;
            for i in 0..200u64 {
                y = f.filter(i * 10 * MS, i as f64 * 0.01);
            }
            1.99 - y
        };
        assert!(lag(5.0) < lag(0.0) * 0.5, "{} vs {}", lag(5.0), lag(0.0));
        assert!(lag(0.0) > 0.0);
    }

    #[test]
    fn ignores_old_timestamps_and_keeps_quaternion_hemisphere() {
        let mut f = OneEuro::new(OneEuroConfig::default());
        f.filter(10 * MS, 1.0);
        assert_eq!(f.filter(5 * MS, 100.0), 1.0);
        let mut p = PoseFilter::new(OneEuroConfig::default());
        let r = nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let a = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 0.0), r);
        let flipped = nalgebra::UnitQuaternion::new_unchecked(-*r.quaternion());
        let b = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, 0.0), flipped);
        p.filter(0, &a);
        let out = p.filter(10 * MS, &b);
        assert!(out.rotation.angle_to(&r) < 1e-9);
    }
}
