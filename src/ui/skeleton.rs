//! Hand skeletons in 3D, seen through the view of `ui-assets/hand_skeleton.toml`: the finger
//! points come from the rig's hand kinematics, projected and fitted into a rectangle.

use super::assets::SkeletonStyle;
use crate::layout::{FINGERS, HAND_DOF};
use crate::retarget::kinematics::HandModel;
use egui::{Color32, Pos2, Rect, Stroke};
use nalgebra::{Point3, Rotation3, Vector3};

/// Points of one hand, thumb first: carpus, three knuckles, tip.
pub(crate) type FingerPoints = [[Point3<f64>; 5]; FINGERS];

/// Projects hand-frame points into a rectangle with the style's view.
pub(crate) struct HandView {
    view_from_hand: Rotation3<f64>,
    /// Bounds of the projected hand over its joint range, in view units (x, y).
    min: [f64; 2],
    max: [f64; 2],
}

impl HandView {
    /// A view fitted to where `model`'s fingers can be, sampled at the limits and in between.
    pub fn new(model: &HandModel, style: &SkeletonStyle) -> Self {
        let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), style.view_yaw_deg.to_radians());
        let pitch = Rotation3::from_axis_angle(&Vector3::x_axis(), style.view_pitch_deg.to_radians());
        let mut view = HandView { view_from_hand: pitch * yaw, min: [f64::MAX; 2], max: [f64::MIN; 2] };
        let limits = model.limits();
        for t in [0.0, 0.5, 1.0] {
            let q: [f64; HAND_DOF] = std::array::from_fn(|j| limits[j].0 + t * (limits[j].1 - limits[j].0));
            for p in model.finger_points(&q).iter().flatten() {
                let v = view.project_unit(p);
                for k in 0..2 {
                    view.min[k] = view.min[k].min(v[k]);
                    view.max[k] = view.max[k].max(v[k]);
                }
            }
        }
        view
    }

    fn project_unit(&self, p: &Point3<f64>) -> [f64; 2] {
        let v = self.view_from_hand * p.coords;
        // Screen x from the hand's y (across the palm), screen y down from the hand's x (towards the tips).
        [v.y, -v.x]
    }

    /// Where `p` lands in `rect`, keeping the aspect ratio.
    pub(crate) fn to_screen(&self, p: &Point3<f64>, rect: Rect) -> Pos2 {
        let v = self.project_unit(p);
        let span = [(self.max[0] - self.min[0]).max(1e-9), (self.max[1] - self.min[1]).max(1e-9)];
        let scale = (rect.width() as f64 / span[0]).min(rect.height() as f64 / span[1]) * 0.9;
        let centre = [(self.min[0] + self.max[0]) / 2.0, (self.min[1] + self.max[1]) / 2.0];
        let x = rect.center().x as f64 + (v[0] - centre[0]) * scale;
        let y = rect.center().y as f64 + (v[1] - centre[1]) * scale;
        Pos2::new(x as f32, y as f32)
    }
}

/// Draw one hand's skeleton into `rect`.
pub(crate) fn draw_hand(
    painter: &egui::Painter,
    view: &HandView,
    points: &FingerPoints,
    rect: Rect,
    style: &SkeletonStyle,
    colour: Color32,
) {
    for finger in points {
        let screen: Vec<Pos2> = finger.iter().map(|p| view.to_screen(p, rect)).collect();
        for (bone, pair) in screen.windows(2).enumerate() {
            let width = style.bone_width_pt.get(bone).copied().unwrap_or(1.0);
            painter.line_segment([pair[0], pair[1]], Stroke::new(width, colour));
        }
        for p in &screen[1..] {
            painter.circle_filled(*p, style.joint_radius_pt, colour);
        }
    }
}

/// An sRGB triple from the style as a colour, optionally see-through.
pub(crate) fn colour(rgb: [u8; 3], alpha: u8) -> Color32 {
    Color32::from_rgba_unmultiplied(rgb[0], rgb[1], rgb[2], alpha)
}
