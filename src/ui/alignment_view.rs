//! The alignment view: for each hand, the operator's retargeted hand and the robot's hand as 3D
//! skeletons side by side and overlaid, per-finger error bars against the threshold, and one
//! unmistakable aligned / not-aligned indicator.

use super::assets::SkeletonStyle;
use super::skeleton::{HandView, colour, draw_hand};
use crate::control::Frame;
use crate::layout::{Block, FINGERS, HAND_DOF, Side};
use crate::retarget::kinematics::HandModel;
use egui::{Align2, Color32, FontId, Rect, Sense, Stroke, StrokeKind, Vec2};

/// Skeleton views of both hands and how to draw them.
pub(crate) struct AlignmentView {
    models: [HandModel; 2],
    views: [HandView; 2],
    style: SkeletonStyle,
}

impl AlignmentView {
    pub fn new(model: &HandModel, style: SkeletonStyle) -> Self {
        let models = [model.for_side(Side::Left), model.for_side(Side::Right)];
        let views = [HandView::new(&models[0], &style), HandView::new(&models[1], &style)];
        AlignmentView { models, views, style }
    }

    pub(crate) fn alignment_ui(&self, ui: &mut egui::Ui, frame: Option<&Frame>) {
        ui.heading("Alignment");
        let Some(frame) = frame else {
            ui.label("waiting for the robot's first state");
            return;
        };
        let a = &frame.alignment;
        let (text, fill) = match (a.operator_live, a.aligned) {
            (false, _) => ("NO LIVE HAND INPUT".to_string(), self.bad()),
            (true, true) => (format!("ALIGNED  max {:.3} < {:.3} rad", a.max_error_rad, a.threshold_rad), self.good()),
            (true, false) => {
                (format!("NOT ALIGNED  max {:.3} >= {:.3} rad", a.max_error_rad, a.threshold_rad), self.bad())
            }
        };
        egui::Frame::new().fill(fill).inner_margin(6.0).corner_radius(4.0).show(ui, |ui| {
            ui.set_min_width(ui.available_width());
            ui.label(egui::RichText::new(text).size(20.0).strong().color(Color32::WHITE));
        });
        ui.columns(2, |columns| {
            for side in Side::BOTH {
                self.hand_ui(&mut columns[side.index()], frame, side);
            }
        });
    }

    fn good(&self) -> Color32 {
        colour(self.style.aligned_rgb, 255)
    }

    fn bad(&self) -> Color32 {
        colour(self.style.misaligned_rgb, 255)
    }

    fn hand_ui(&self, ui: &mut egui::Ui, frame: &Frame, side: Side) {
        let i = side.index();
        let hand = |q: &crate::layout::JointVector| -> [f64; HAND_DOF] {
            std::array::from_fn(|j| q.block(Block::hand(side))[j])
        };
        let operator = self.models[i].finger_points(&hand(&frame.operator));
        let robot = self.models[i].finger_points(&hand(&frame.executed));
        ui.label(egui::RichText::new(format!("{} hand", side.name())).strong());
        let width = ui.available_width();
        let size = Vec2::new(width, (width / 3.0).clamp(60.0, 220.0));
        let (rect, _) = ui.allocate_exact_size(size, Sense::hover());
        let painter = ui.painter_at(rect);
        let third = rect.width() / 3.0;
        let cell = |k: f32| Rect::from_min_size(rect.min + Vec2::new(third * k, 0.0), Vec2::new(third, rect.height()));
        let (op_colour, robot_colour) = (colour(self.style.operator_rgb, 255), colour(self.style.robot_rgb, 255));
        let view = &self.views[i];
        draw_hand(&painter, view, &operator, cell(0.0), &self.style, op_colour);
        draw_hand(&painter, view, &robot, cell(1.0), &self.style, robot_colour);
        draw_hand(&painter, view, &robot, cell(2.0), &self.style, colour(self.style.robot_rgb, 150));
        draw_hand(&painter, view, &operator, cell(2.0), &self.style, colour(self.style.operator_rgb, 190));
        let font = FontId::proportional(12.0);
        for (k, name) in ["operator", "robot", "overlay"].into_iter().enumerate() {
            let at = cell(k as f32).center_top() + Vec2::new(0.0, 2.0);
            painter.text(at, Align2::CENTER_TOP, name, font.clone(), ui.visuals().text_color());
        }
        self.finger_bars_ui(ui, &frame.alignment.hands[i].finger_error_rad, frame.alignment.threshold_rad);
    }

    /// One bar per finger; the threshold is the vertical line.
    fn finger_bars_ui(&self, ui: &mut egui::Ui, error_rad: &[f64; FINGERS], threshold_rad: f64) {
        let full_scale = error_rad.iter().copied().fold(threshold_rad * 2.0, f64::max).max(1e-6);
        for (f, error) in error_rad.iter().enumerate() {
            ui.horizontal(|ui| {
                let name = self.style.finger_names.get(f).map(String::as_str).unwrap_or("?");
                ui.add_sized([48.0, 14.0], egui::Label::new(name));
                let (rect, _) = ui.allocate_exact_size(Vec2::new(ui.available_width() - 70.0, 12.0), Sense::hover());
                let painter = ui.painter_at(rect);
                painter.rect_filled(rect, 2.0, ui.visuals().extreme_bg_color);
                let fill = if *error < threshold_rad { self.good() } else { self.bad() };
                let w = (error / full_scale).clamp(0.0, 1.0) as f32 * rect.width();
                painter.rect_filled(Rect::from_min_size(rect.min, Vec2::new(w, rect.height())), 2.0, fill);
                let x = rect.left() + (threshold_rad / full_scale) as f32 * rect.width();
                painter.line_segment(
                    [egui::pos2(x, rect.top() - 2.0), egui::pos2(x, rect.bottom() + 2.0)],
                    Stroke::new(2.0, ui.visuals().strong_text_color()),
                );
                painter.rect_stroke(rect, 2.0, Stroke::new(1.0, ui.visuals().weak_text_color()), StrokeKind::Inside);
                ui.monospace(format!("{error:.3}"));
            });
        }
    }
}
