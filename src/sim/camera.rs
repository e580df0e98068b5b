//! Simulated cameras: 224x224 RGB pictures rendered from the simulated robot's state, so a picture
//! changes when the arm or a finger moves. The head camera sees both hands over the table; each
//! wrist camera sees its own hand up close. On the physics rig the scene carries the world's
//! poses: the head camera then projects the table, the marker and the hands at their flanges
//! through a pinhole behind and above the robot, and each wrist camera sees the marker from its
//! flange.

use crate::clock::NS_PER_S;
use crate::config::SimCameraView;
use crate::devices::slot::LatestSlot;
use crate::devices::{Camera, Image, Stamped};
use crate::layout::{Block, FINGERS, JOINTS_PER_FINGER, JointVector, Side};
use crate::physics::SceneGeometry;
use nalgebra::{Isometry3, Point3, Rotation3, UnitQuaternion, Vector3};
use std::sync::Arc;

/// Extra things a simulated task wants drawn (objects), in the head camera's pixel frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneOverlay {
    /// Discs: centre x, centre y, radius (pixels) and colour.
    pub discs: Vec<(f64, f64, f64, [u8; 3])>,
}

/// What the simulated cameras look at.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneState {
    pub robot_q: JointVector,
    pub overlay: SceneOverlay,
    /// The physics world's objects and the flanges, where there is a physics world.
    pub world: Option<WorldScene>,
}

/// The physics poses the cameras draw (world frame).
#[derive(Clone, Debug, PartialEq)]
pub struct WorldScene {
    pub geometry: SceneGeometry,
    /// Indexed by [`Side::index`].
    pub flanges: [Isometry3<f64>; 2],
}

/// The head camera of the physics rig: behind and above the shoulders, looking at the table.
const HEAD_EYE_M: [f64; 3] = [-0.30, 0.0, 0.35];
const HEAD_TARGET_M: [f64; 3] = [0.50, 0.0, -0.22];
/// Focal length over image width (a 70 degree horizontal field of view).
const FOCAL_PER_WIDTH: f64 = 0.714;
const TABLE_RGB: [u8; 3] = [95, 65, 45];
const BARREL_RGB: [u8; 3] = [240, 240, 240];
const CAP_RGB: [u8; 3] = [25, 75, 230];

/// A pinhole camera: x forward, y to the left, z up in its own frame.
struct Pinhole {
    pose: Isometry3<f64>,
    focal_px: f64,
    centre: (f64, f64),
}

impl Pinhole {
    /// A camera at `pose` making a `w` x `h` picture.
    fn at(pose: Isometry3<f64>, w: f64, h: f64) -> Pinhole {
        Pinhole { pose, focal_px: FOCAL_PER_WIDTH * w, centre: (w / 2.0, h / 2.0) }
    }

    fn looking(eye: Point3<f64>, target: Point3<f64>, w: f64, h: f64) -> Pinhole {
        let x = (target - eye).normalize();
        let y = Vector3::z().cross(&x).normalize();
        let rotation = Rotation3::from_basis_unchecked(&[x, y, x.cross(&y)]);
        Pinhole::at(Isometry3::from_parts(eye.coords.into(), UnitQuaternion::from_rotation_matrix(&rotation)), w, h)
    }

    /// Pixel and depth of a world point in front of the camera.
    fn project(&self, p: &Point3<f64>) -> Option<((f64, f64), f64)> {
        let l = self.pose.inverse_transform_point(p);
        (l.x > 0.02).then(|| {
            let f = self.focal_px / l.x;
            ((self.centre.0 - f * l.y, self.centre.1 - f * l.z), l.x)
        })
    }

    /// A cylinder (segment and radius) drawn as a capsule.
    fn draw_segment(&self, canvas: &mut Canvas, segment: &(Point3<f64>, Point3<f64>, f64), c: [u8; 3]) {
        if let (Some((a, da)), Some((b, db))) = (self.project(&segment.0), self.project(&segment.1)) {
            canvas.capsule(a, b, (self.focal_px * segment.2 * 2.0 / (da + db)).max(1.0), c);
        }
    }

    fn draw_marker(&self, canvas: &mut Canvas, g: &SceneGeometry) {
        self.draw_segment(canvas, &g.marker_barrel, BARREL_RGB);
        self.draw_segment(canvas, &g.marker_cap, CAP_RGB);
    }
}

/// One simulated camera.
pub(crate) struct SimCamera {
    name: String,
    view: SimCameraView,
    width: u32,
    height: u32,
    period_ns: u64,
    scene: LatestSlot<SceneState>,
    last: Option<Stamped<Image>>,
}

impl SimCamera {
    pub fn new(
        name: &str,
        view: SimCameraView,
        width: u32,
        height: u32,
        rate_hz: f64,
        scene: LatestSlot<SceneState>,
    ) -> Self {
        SimCamera {
            name: name.to_string(),
            view,
            width,
            height,
            period_ns: (NS_PER_S as f64 / rate_hz).round() as u64,
            scene,
            last: None,
        }
    }
}

impl Camera for SimCamera {
    fn name(&self) -> &str {
        &self.name
    }

    fn latest(&mut self, now_ns: u64) -> Option<Stamped<Image>> {
        let due = now_ns / self.period_ns.max(1) * self.period_ns.max(1);
        if self.last.as_ref().map(|l| l.capture_ns) != Some(due) {
            let scene = self.scene.get()?;
            let image = render(self.view, self.width, self.height, &scene);
            self.last = Some(Stamped::new(due, image));
        }
        self.last.clone()
    }
}

/// A tiny software canvas.
struct Canvas {
    w: i64,
    h: i64,
    rgb: Vec<u8>,
}

impl Canvas {
    fn new(w: u32, h: u32) -> Self {
        Canvas { w: w as i64, h: h as i64, rgb: vec![0; (w * h * 3) as usize] }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && x < self.w && y < self.h {
            let i = ((y * self.w + x) * 3) as usize;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn background(&mut self, horizon: f64) {
        for y in 0..self.h {
            let c = if (y as f64) < horizon * self.h as f64 {
                let shade = 170 + (y * 40 / self.h.max(1)) as u8;
                [shade - 30, shade - 20, shade]
            } else {
                let shade = 120 + ((y * 13) % 7) as u8;
                [shade + 20, shade - 10, shade - 50]
            };
            for x in 0..self.w {
                self.put(x, y, c);
            }
        }
    }

    /// A thick segment (capsule) from a to b.
    fn capsule(&mut self, a: (f64, f64), b: (f64, f64), radius: f64, c: [u8; 3]) {
        let (x0, x1) = (a.0.min(b.0) - radius, a.0.max(b.0) + radius);
        let (y0, y1) = (a.1.min(b.1) - radius, a.1.max(b.1) + radius);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = (dx * dx + dy * dy).max(1e-9);
        for y in (y0.floor() as i64).max(0)..=(y1.ceil() as i64).min(self.h - 1) {
            for x in (x0.floor() as i64).max(0)..=(x1.ceil() as i64).min(self.w - 1) {
                let (px, py) = (x as f64 - a.0, y as f64 - a.1);
                let t = ((px * dx + py * dy) / len2).clamp(0.0, 1.0);
                let (ex, ey) = (px - t * dx, py - t * dy);
                if ex * ex + ey * ey <= radius * radius {
                    self.put(x, y, c);
                }
            }
        }
    }

    fn disc(&mut self, c0: (f64, f64), radius: f64, c: [u8; 3]) {
        self.capsule(c0, c0, radius, c);
    }

    /// A filled convex quadrilateral (corners in order).
    fn quad(&mut self, p: [(f64, f64); 4], c: [u8; 3]) {
        let side = |a: (f64, f64), b: (f64, f64), x: f64, y: f64| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
        let (x0, x1) = p.iter().fold((f64::MAX, f64::MIN), |(lo, hi), q| (lo.min(q.0), hi.max(q.0)));
        let (y0, y1) = p.iter().fold((f64::MAX, f64::MIN), |(lo, hi), q| (lo.min(q.1), hi.max(q.1)));
        for y in (y0.floor() as i64).max(0)..=(y1.ceil() as i64).min(self.h - 1) {
            for x in (x0.floor() as i64).max(0)..=(x1.ceil() as i64).min(self.w - 1) {
                let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
                let s = [0, 1, 2, 3].map(|i| side(p[i], p[(i + 1) % 4], fx, fy));
                if s.iter().all(|v| *v >= 0.0) || s.iter().all(|v| *v <= 0.0) {
                    self.put(x, y, c);
                }
            }
        }
    }
}

/// Draw one hand seen from above: a palm and five fingers whose segments bend with the joints.
fn draw_hand(canvas: &mut Canvas, q: &JointVector, side: Side, wrist: (f64, f64), scale: f64) {
    let hand = q.block(Block::hand(side));
    let mirror = if side == Side::Left { -1.0 } else { 1.0 };
    let palm_tip = (wrist.0, wrist.1 - 0.9 * scale);
    canvas.capsule(wrist, palm_tip, 0.45 * scale, [225, 190, 160]);
    for finger in 0..FINGERS {
        let j = finger * JOINTS_PER_FINGER;
        let spread_base = [-0.9, -0.35, 0.0, 0.3, 0.6][finger] * mirror;
        let mut angle = -std::f64::consts::FRAC_PI_2 + spread_base + 0.5 * hand[j + 1] * mirror;
        let base = if finger == 0 {
            (wrist.0 - 0.45 * scale * mirror, wrist.1 - 0.35 * scale)
        } else {
            (palm_tip.0 + (finger as f64 - 2.5) * 0.22 * scale * mirror, palm_tip.1)
        };
        let lengths = [0.45, 0.3, 0.22];
        let flex = [hand[j], hand[j + 2], hand[j + 3]];
        let mut p = base;
        for (k, len) in lengths.iter().enumerate() {
            // Flexion foreshortens the segment as seen from above and darkens it.
            let visible = len * scale * flex[k].cos().max(0.15);
            angle += 0.25 * flex[k] * mirror;
            let next = (p.0 + visible * angle.cos(), p.1 + visible * angle.sin());
            let shade = (200.0 - 60.0 * flex[k].clamp(0.0, 1.6)) as u8;
            canvas.capsule(p, next, 0.09 * scale, [shade, (shade as f64 * 0.8) as u8, (shade as f64 * 0.65) as u8]);
            p = next;
        }
    }
}

/// Where a wrist appears in the head camera, from the arm's joints (shoulder yaw/pitch, elbow).
fn wrist_in_head_view(q: &JointVector, side: Side, w: f64, h: f64) -> (f64, f64) {
    let arm = q.block(Block::arm(side));
    let lateral = if side == Side::Left { 0.3 } else { 0.7 };
    let x = w * (lateral + 0.25 * arm[0].sin());
    let y = h * (0.62 - 0.18 * arm[1].sin() - 0.1 * arm[3].sin());
    (x, y)
}

/// Render one view of the scene.
pub(crate) fn render(view: SimCameraView, width: u32, height: u32, scene: &SceneState) -> Image {
    let mut canvas = Canvas::new(width, height);
    let (w, h) = (width as f64, height as f64);
    let q = &scene.robot_q;
    match (view, &scene.world) {
        (SimCameraView::Head, Some(world)) => {
            canvas.background(0.35);
            let camera = Pinhole::looking(HEAD_EYE_M.into(), HEAD_TARGET_M.into(), w, h);
            let corners = world.geometry.table_corners.map(|c| camera.project(&c));
            if let [Some(a), Some(b), Some(c), Some(d)] = corners {
                canvas.quad([a.0, b.0, c.0, d.0], TABLE_RGB);
            }
            for side in Side::BOTH {
                if let Some((wrist, depth)) = camera.project(&world.flanges[side.index()].translation.vector.into()) {
                    draw_hand(&mut canvas, q, side, wrist, camera.focal_px * 0.095 / depth);
                }
            }
            // The schematic hands have no depth: the marker (between the fingers or ahead of
            // them) is drawn over them.
            camera.draw_marker(&mut canvas, &world.geometry);
        }
        (SimCameraView::Head, None) => {
            canvas.background(0.35);
            for &(x, y, r, c) in &scene.overlay.discs {
                canvas.disc((x * w / 224.0, y * h / 224.0), r * w / 224.0, c);
            }
            for side in Side::BOTH {
                let wrist = wrist_in_head_view(q, side, w, h);
                draw_hand(&mut canvas, q, side, wrist, 0.12 * w);
            }
        }
        (SimCameraView::WristLeft | SimCameraView::WristRight, _) => {
            let side = if view == SimCameraView::WristLeft { Side::Left } else { Side::Right };
            canvas.background(0.15);
            // The wrist roll turns the whole view.
            let roll = q.block(Block::arm(side))[6];
            let wrist = (w * (0.5 + 0.1 * roll.sin()), h * 0.95);
            draw_hand(&mut canvas, q, side, wrist, 0.45 * w);
            // The marker is between the fingers, in front of the palm: drawn over the hand.
            if let Some(world) = &scene.world {
                let camera = Pinhole::at(world.flanges[side.index()], w, h);
                camera.draw_marker(&mut canvas, &world.geometry);
            }
        }
    }
    Image { width, height, rgb: Arc::new(canvas.rgb) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picture_changes_when_a_finger_moves() {
        let mut scene = SceneState::default();
        let a = render(SimCameraView::WristRight, 224, 224, &scene);
        scene.robot_q[Block::HandRight.joint_range().start + 4] = 1.2;
        let b = render(SimCameraView::WristRight, 224, 224, &scene);
        let changed = a.rgb.iter().zip(b.rgb.iter()).filter(|(x, y)| x != y).count();
        assert!(changed > 100, "only {changed} bytes changed");
        assert_eq!(a.rgb.len(), 224 * 224 * 3);
    }

    /// A marker lying across in front of the right arm, and both flanges over the table.
    fn world(marker_y: f64) -> WorldScene {
        let at = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
        let pitched = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.2);
        WorldScene {
            geometry: SceneGeometry {
                marker_barrel: (at(0.45, marker_y - 0.05, -0.21), at(0.45, marker_y + 0.05, -0.21), 0.0095),
                marker_cap: (at(0.45, marker_y + 0.03, -0.21), at(0.45, marker_y + 0.075, -0.21), 0.0105),
                table_corners: [
                    at(0.25, -0.6, -0.22),
                    at(0.85, -0.6, -0.22),
                    at(0.85, 0.6, -0.22),
                    at(0.25, 0.6, -0.22),
                ],
            },
            flanges: [
                Isometry3::from_parts(at(0.30, 0.25, -0.05).coords.into(), pitched),
                Isometry3::from_parts(at(0.31, marker_y, -0.17).coords.into(), pitched),
            ],
        }
    }

    fn count(image: &Image, c: [u8; 3]) -> usize {
        image.rgb.chunks(3).filter(|p| *p == c).count()
    }

    #[test]
    fn the_physics_cameras_show_the_table_and_the_marker_where_it_is() {
        let mut scene = SceneState { world: Some(world(-0.25)), ..Default::default() };
        let head = render(SimCameraView::Head, 224, 224, &scene);
        let wrist = render(SimCameraView::WristRight, 224, 224, &scene);
        let far_wrist = render(SimCameraView::WristLeft, 224, 224, &scene);
        if let Ok(dir) = std::env::var("DEXLOOP_DUMP_CAMERAS") {
            for (name, image) in [("head", &head), ("wrist_right", &wrist), ("wrist_left", &far_wrist)] {
                let file = std::fs::File::create(format!("{dir}/{name}.png")).unwrap();
                let mut encoder = png::Encoder::new(file, image.width, image.height);
                encoder.set_color(png::ColorType::Rgb);
                encoder.write_header().unwrap().write_image_data(&image.rgb).unwrap();
            }
        }
        assert!(count(&head, TABLE_RGB) > 5000, "the table covers the lower head view");
        assert!(count(&head, CAP_RGB) > 5 && count(&head, BARREL_RGB) > 10, "the head camera sees the marker");
        assert!(count(&wrist, CAP_RGB) + count(&wrist, BARREL_RGB) > 200, "the right wrist sees the marker up close");
        // The left flange is 50 cm away and looking past it: the marker is small or out of view.
        assert!(count(&far_wrist, BARREL_RGB) < count(&wrist, BARREL_RGB) / 4);
        // Moved 20 cm to the left, the marker is elsewhere in the head view.
        scene.world = Some(world(-0.05));
        let moved = render(SimCameraView::Head, 224, 224, &scene);
        let changed = head.rgb.iter().zip(moved.rgb.iter()).filter(|(a, b)| a != b).count();
        assert!(changed > 300, "{changed}");
        // The kinematic rig has no world: no table, no marker.
        let kinematic = render(SimCameraView::Head, 224, 224, &SceneState::default());
        assert_eq!(count(&kinematic, TABLE_RGB) + count(&kinematic, CAP_RGB), 0);
    }

    #[test]
    fn camera_renders_once_per_period() {
        let slot = LatestSlot::default();
        slot.put(SceneState::default());
        let mut cam = SimCamera::new("head", SimCameraView::Head, 224, 224, 30.0, slot);
        let a = cam.latest(10_000_000).unwrap();
        let b = cam.latest(20_000_000).unwrap();
        assert_eq!(a.capture_ns, b.capture_ns);
        let c = cam.latest(40_000_000).unwrap();
        assert!(c.capture_ns > a.capture_ns);
    }
}
