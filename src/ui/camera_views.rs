//! The live camera streams, side by side.

use super::textures::ImageTextures;
use crate::devices::{Image, Stamped};

pub(crate) fn cameras_ui(
    ui: &mut egui::Ui,
    cameras: &[(String, Option<Stamped<Image>>)],
    textures: &mut ImageTextures,
) {
    ui.heading("Cameras");
    let n = cameras.len().max(1) as f32;
    let side = ((ui.available_width() - 8.0 * n) / n).clamp(64.0, 320.0);
    ui.horizontal(|ui| {
        for (name, frame) in cameras {
            ui.vertical(|ui| {
                ui.label(name);
                match frame {
                    Some(f) => {
                        let texture = textures.show(ui.ctx(), &format!("camera-{name}"), f.capture_ns, &f.value, 1);
                        ui.add(egui::Image::new(&texture).fit_to_exact_size(egui::vec2(side, side)));
                    }
                    None => {
                        ui.allocate_exact_size(egui::vec2(side, side), egui::Sense::hover());
                    }
                }
            });
        }
    });
}
