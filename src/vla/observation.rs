//! What the policy sees, prepared the same way in training and at the robot: each camera view
//! box-downsampled to `image_size`^2 RGB, cut into patches; the prompt hashed word by word into a
//! small vocabulary; and, in training only, the paper's image augmentations (non-wrist views: a
//! random crop of 95% of each side and a rotation of up to 5 degrees; every view: brightness,
//! contrast and saturation jitter).

use crate::codec::init::Init;
use crate::config::SftConfig;
use crate::devices::Image;

/// A view downsampled to `size` x `size` RGB, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct SmallView {
    pub size: usize,
    pub rgb: Vec<u8>,
}

impl SmallView {
    /// Box-average `image` onto a `size` x `size` grid (each output pixel the mean of the source
    /// pixels whose centres fall in its cell).
    pub fn from_image(image: &Image, size: usize) -> Result<SmallView, String> {
        let (w, h) = (image.width as usize, image.height as usize);
        if w < size || h < size || image.rgb.len() != w * h * 3 {
            return Err(format!("a {w}x{h} image ({} bytes) cannot make a {size}x{size} view", image.rgb.len()));
        }
        let mut sums = vec![0u32; size * size * 3];
        let mut counts = vec![0u32; size * size];
        for y in 0..h {
            let cy = y * size / h;
            for x in 0..w {
                let cell = cy * size + x * size / w;
                counts[cell] += 1;
                for c in 0..3 {
                    sums[cell * 3 + c] += u32::from(image.rgb[(y * w + x) * 3 + c]);
                }
            }
        }
        let rgb = sums.iter().enumerate().map(|(i, s)| ((s + counts[i / 3] / 2) / counts[i / 3]) as u8).collect();
        Ok(SmallView { size, rgb })
    }

    /// Channel values in [-1, 1], row-major `size x size x 3`.
    pub fn to_unit(&self) -> Vec<f32> {
        self.rgb.iter().map(|v| f32::from(*v) / 127.5 - 1.0).collect()
    }

    /// A randomly augmented copy in [-1, 1]: crop and rotation when `geometric` (bilinear
    /// resampling back to the full grid), then colour jitter.
    pub fn augmented(&self, rng: &mut Init, config: &SftConfig, geometric: bool) -> Vec<f32> {
        let n = self.size as f64;
        let (mut scale, mut angle, mut shift) = (1.0, 0.0, (0.0, 0.0));
        if geometric {
            scale = config.crop_fraction;
            let slack = (1.0 - scale) * n / 2.0;
            shift = (rng.range(-slack, slack), rng.range(-slack, slack));
            angle = rng.range(-config.rotate_deg, config.rotate_deg).to_radians();
        }
        let (sin, cos) = angle.sin_cos();
        let c = (n - 1.0) / 2.0;
        let mut out = vec![0.0f32; self.rgb.len()];
        for y in 0..self.size {
            for x in 0..self.size {
                // Where this output pixel samples the source: about the centre, scaled and turned.
                let (dx, dy) = ((x as f64 - c) * scale, (y as f64 - c) * scale);
                let sx = c + shift.0 + cos * dx - sin * dy;
                let sy = c + shift.1 + sin * dx + cos * dy;
                let px = self.bilinear(sx, sy);
                out[(y * self.size + x) * 3..][..3].copy_from_slice(&px);
            }
        }
        jitter(&mut out, rng, config.jitter);
        out
    }

    /// The view at a fractional pixel, clamped at the border, in [-1, 1].
    fn bilinear(&self, x: f64, y: f64) -> [f32; 3] {
        let max = (self.size - 1) as f64;
        let (x, y) = (x.clamp(0.0, max), y.clamp(0.0, max));
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.size - 1), (y0 + 1).min(self.size - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let at = |x: usize, y: usize, c: usize| f32::from(self.rgb[(y * self.size + x) * 3 + c]) / 127.5 - 1.0;
        std::array::from_fn(|c| {
            let top = at(x0, y0, c) * (1.0 - fx) + at(x1, y0, c) * fx;
            let bottom = at(x0, y1, c) * (1.0 - fx) + at(x1, y1, c) * fx;
            top * (1.0 - fy) + bottom * fy
        })
    }
}

/// Brightness, contrast and saturation factors drawn in `1 +- amount`, on values in [-1, 1].
fn jitter(values: &mut [f32], rng: &mut Init, amount: [f64; 3]) {
    let mut factor = |a: f64| rng.range(1.0 - a, 1.0 + a) as f32;
    let (brightness, contrast, saturation) = (factor(amount[0]), factor(amount[1]), factor(amount[2]));
    let mean = values.iter().sum::<f32>() / values.len().max(1) as f32;
    for px in values.chunks_exact_mut(3) {
        let gray = 0.299 * px[0] + 0.587 * px[1] + 0.114 * px[2];
        for v in px.iter_mut() {
            // On [0, 1] intensities, as image libraries define the three.
            let mut u = (*v + 1.0) / 2.0 * brightness;
            let g = (gray + 1.0) / 2.0 * brightness;
            u = g + (u - g) * saturation;
            u = (mean + 1.0) / 2.0 * brightness + (u - (mean + 1.0) / 2.0 * brightness) * contrast;
            *v = u.clamp(0.0, 1.0) * 2.0 - 1.0;
        }
    }
}

/// Patches of `views` (each `size x size x 3` in [-1, 1]): `views x (size / patch)^2` rows of
/// `patch^2 x 3` values, view after view, patches in raster order.
pub fn patches(views: &[Vec<f32>], size: usize, patch: usize) -> Vec<f32> {
    let per_side = size / patch;
    let mut out = Vec::with_capacity(views.len() * size * size * 3);
    for view in views {
        for py in 0..per_side {
            for px in 0..per_side {
                for y in 0..patch {
                    let row = (py * patch + y) * size + px * patch;
                    out.extend_from_slice(&view[row * 3..(row + patch) * 3]);
                }
            }
        }
    }
    out
}

/// Token ids of a prompt: lower-cased words hashed (FNV-1a) into `1..vocab`, padded with 0 or
/// truncated to `tokens`.
pub fn prompt_ids(prompt: &str, tokens: usize, vocab: usize) -> Vec<usize> {
    let mut ids: Vec<usize> = prompt
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(|w| {
            let hash = w
                .to_lowercase()
                .bytes()
                .fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3));
            1 + (hash % (vocab as u64 - 1)) as usize
        })
        .take(tokens)
        .collect();
    ids.resize(tokens, 0);
    ids
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    fn gradient_image(w: u32, h: u32) -> Image {
        let rgb = (0..h).flat_map(|y| (0..w).flat_map(move |x| [x as u8, y as u8, 128])).collect();
        Image { width: w, height: h, rgb: Arc::new(rgb) }
    }

    #[test]
    fn downsampling_averages_cells_and_refuses_a_bad_frame() {
        let v = SmallView::from_image(&gradient_image(224, 224), 32).unwrap();
        assert_eq!(v.rgb.len(), 32 * 32 * 3);
        // Cell (0, 0) averages x, y in 0..7: 3; the last cell 217..224: 220.
        assert_eq!(&v.rgb[..3], &[3, 3, 128]);
        assert_eq!(v.rgb[(31 * 32 + 31) * 3], 220);
        let bad = Image { width: 224, height: 224, rgb: Arc::new(vec![0; 10]) };
        assert!(SmallView::from_image(&bad, 32).unwrap_err().contains("224x224"));
    }

    #[test]
    fn no_augmentation_is_the_identity_and_a_crop_changes_the_view() {
        let v = SmallView::from_image(&gradient_image(64, 64), 16).unwrap();
        let none = SftConfig { crop_fraction: 1.0, rotate_deg: 0.0, jitter: [0.0; 3], ..SftConfig::default() };
        let same = v.augmented(&mut Init::new(1), &none, true);
        assert!(same.iter().zip(v.to_unit()).all(|(a, b)| (a - b).abs() < 1e-5));
        let cropped = v.augmented(&mut Init::new(1), &SftConfig::default(), true);
        assert!(cropped.iter().zip(v.to_unit()).any(|(a, b)| (a - b).abs() > 0.02));
        assert!(cropped.iter().all(|c| (-1.0..=1.0).contains(c)));
    }

    #[test]
    fn patches_tile_each_view_in_raster_order() {
        let view: Vec<f32> = (0..4 * 4 * 3).map(|i| i as f32).collect();
        let p = patches(&[view], 4, 2);
        assert_eq!(p.len(), 48);
        // First patch: pixels (0,0), (1,0), (0,1), (1,1).
        assert_eq!(&p[..12], &[0., 1., 2., 3., 4., 5., 12., 13., 14., 15., 16., 17.]);
    }

    #[test]
    fn prompts_hash_to_stable_padded_ids() {
        let a = prompt_ids("Pick up the marker", 8, 256);
        assert_eq!(a.len(), 8);
        assert_eq!(a, prompt_ids("pick up  the MARKER!", 8, 256));
        assert!(a[..4].iter().all(|i| (1..256).contains(i)) && a[4..].iter().all(|i| *i == 0));
        assert_ne!(a, prompt_ids("pick up the cap", 8, 256));
        assert_eq!(prompt_ids("a b c d e f g h i j", 3, 256).len(), 3);
    }
}
