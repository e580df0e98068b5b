//! Camera frames as GPU textures: uploaded once per new frame (by capture time), reused otherwise.

use crate::devices::Image;
use egui::{Color32, ColorImage, TextureHandle, TextureOptions};
use std::collections::HashMap;

/// Textures by name, each with the capture time it shows.
#[derive(Default)]
pub(crate) struct ImageTextures {
    entries: HashMap<String, (u64, TextureHandle)>,
}

impl ImageTextures {
    /// The texture showing `image` (captured at `capture_ns`) under `name`, uploading it when new.
    /// `every` > 1 keeps every n-th pixel (thumbnails).
    pub fn show(
        &mut self,
        ctx: &egui::Context,
        name: &str,
        capture_ns: u64,
        image: &Image,
        every: usize,
    ) -> TextureHandle {
        match self.entries.get_mut(name) {
            Some((shown, handle)) => {
                if *shown != capture_ns {
                    handle.set(color_image(image, every), TextureOptions::LINEAR);
                    *shown = capture_ns;
                }
                handle.clone()
            }
            None => {
                let handle = ctx.load_texture(name, color_image(image, every), TextureOptions::LINEAR);
                self.entries.insert(name.to_string(), (capture_ns, handle.clone()));
                handle
            }
        }
    }

    /// Drop the textures whose names `keep` rejects (thumbnails that left the window).
    pub fn retain(&mut self, keep: impl Fn(&str) -> bool) {
        self.entries.retain(|name, _| keep(name));
    }
}

/// An RGB frame as an egui image; a frame whose buffer does not match its size shows as magenta,
/// so a bad camera is visible rather than fatal.
fn color_image(image: &Image, every: usize) -> ColorImage {
    let (w, h) = (image.width as usize, image.height as usize);
    let every = every.max(1);
    if w == 0 || h == 0 || image.rgb.len() != w * h * 3 {
        return ColorImage::new([8, 8], vec![Color32::from_rgb(255, 0, 255); 64]);
    }
    let (out_w, out_h) = (w.div_ceil(every), h.div_ceil(every));
    let mut pixels = Vec::with_capacity(out_w * out_h);
    for y in (0..h).step_by(every) {
        for x in (0..w).step_by(every) {
            let i = (y * w + x) * 3;
            pixels.push(Color32::from_rgb(image.rgb[i], image.rgb[i + 1], image.rgb[i + 2]));
        }
    }
    ColorImage::new([out_w, out_h], pixels)
}
