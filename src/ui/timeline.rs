//! The rollback timeline: the last `rollback_window_s` with head-camera thumbnails, the selected
//! rollback point (mouse, or the Left / Right keys), the rollback action and the takeover blend's
//! progress (alpha from 0 to 1).

use super::textures::ImageTextures;
use crate::clock::ns_to_secs;
use crate::session::live::{LiveSnapshot, OperatorAction};
use egui::{Color32, Pos2, Rect, Sense, Stroke, Vec2};

/// How far one Left / Right press moves the rollback point (s).
pub(crate) const SCRUB_STEP_S: f64 = 0.1;
/// The point selected when the console opens (s back).
const INITIAL_OFFSET_S: f64 = 1.0;
/// Thumbnails keep every n-th camera pixel.
const THUMBNAIL_EVERY_PX: usize = 4;
/// The timeline strip's accessible label.
pub const TIMELINE_LABEL: &str = "rollback timeline";

/// The selected rollback point, as seconds back from now.
pub(crate) struct Timeline {
    pub offset_s: f64,
}

impl Default for Timeline {
    fn default() -> Self {
        Timeline { offset_s: INITIAL_OFFSET_S }
    }
}

impl Timeline {
    /// The point to roll back to, within what the buffer holds (s back).
    pub(crate) fn point_s(&self, span_s: f64) -> f64 {
        self.offset_s.min(span_s.max(0.0))
    }

    /// Move the point by `steps` presses (positive = earlier), within what the buffer holds.
    pub(crate) fn scrub(&mut self, steps: f64, span_s: f64) {
        self.offset_s = (self.offset_s + steps * SCRUB_STEP_S).clamp(0.0, span_s.max(0.0));
    }

    pub(crate) fn timeline_ui(
        &mut self,
        ui: &mut egui::Ui,
        snapshot: &LiveSnapshot,
        textures: &mut ImageTextures,
    ) -> Option<OperatorAction> {
        let window_s = snapshot.rollback_window_s.max(1e-3);
        let span_s = snapshot.rollback_span_s.min(window_s);
        // The selection stays put while the buffer fills; what is used is what the buffer holds.
        let point_s = self.point_s(span_s);
        let mut action = None;
        ui.horizontal(|ui| {
            ui.heading("Rollback");
            ui.label(format!("point {point_s:.2} s back (buffer {span_s:.1} of {window_s:.1} s; Left / Right)"));
            if ui.button("Roll back (R)").clicked() {
                action = Some(OperatorAction::Rollback { offset_s: point_s });
            }
            let alpha = snapshot.frame.as_ref().and_then(|f| f.blend_alpha);
            let bar = match alpha {
                Some(a) => egui::ProgressBar::new(a as f32).text(format!("blend alpha {a:.2}")),
                None => egui::ProgressBar::new(0.0).text("no takeover blend"),
            };
            ui.add(bar.desired_width(220.0));
        });
        let size = Vec2::new(ui.available_width(), 64.0);
        let (rect, response) = ui.allocate_exact_size(size, Sense::click_and_drag());
        response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, TIMELINE_LABEL));
        let px_per_s = rect.width() as f64 / window_s;
        let x_of = |back_s: f64| rect.right() - (back_s * px_per_s) as f32;
        if let Some(pos) = response.interact_pointer_pos()
            && (response.clicked() || response.dragged())
        {
            self.offset_s = ((rect.right() - pos.x) as f64 / px_per_s).clamp(0.0, span_s);
        }
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 3.0, Color32::from_gray(30));
        let available = Rect::from_min_max(Pos2::new(x_of(span_s), rect.top()), rect.max);
        painter.rect_filled(available, 3.0, Color32::from_gray(55));
        let thumb_w = rect.height();
        for t in &snapshot.thumbnails {
            let back_s = ns_to_secs(snapshot.now_ns.saturating_sub(t.capture_ns));
            let name = format!("thumb-{}", t.capture_ns);
            let texture = textures.show(ui.ctx(), &name, t.capture_ns, &t.image, THUMBNAIL_EVERY_PX);
            let x = x_of(back_s);
            let r = Rect::from_min_size(Pos2::new(x - thumb_w, rect.top() + 4.0), Vec2::splat(thumb_w - 8.0));
            painter.image(texture.id(), r, Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)), Color32::WHITE);
        }
        let keep: Vec<String> = snapshot.thumbnails.iter().map(|t| format!("thumb-{}", t.capture_ns)).collect();
        textures.retain(|name| !name.starts_with("thumb-") || keep.iter().any(|k| k == name));
        if let Some(point_ns) = snapshot.rollback_point_ns {
            let back_s = ns_to_secs(snapshot.now_ns.saturating_sub(point_ns));
            if back_s <= window_s {
                let x = x_of(back_s);
                painter.line_segment(
                    [Pos2::new(x, rect.top()), Pos2::new(x, rect.bottom())],
                    Stroke::new(2.0, Color32::LIGHT_BLUE),
                );
            }
        }
        let x = x_of(self.offset_s.min(span_s));
        painter.line_segment([Pos2::new(x, rect.top()), Pos2::new(x, rect.bottom())], Stroke::new(3.0, Color32::RED));
        for s in 0..=window_s.floor() as u64 {
            let x = x_of(s as f64);
            painter.text(
                Pos2::new(x, rect.bottom() - 2.0),
                egui::Align2::CENTER_BOTTOM,
                format!("-{s}s"),
                egui::FontId::monospace(10.0),
                Color32::LIGHT_GRAY,
            );
        }
        action
    }
}
