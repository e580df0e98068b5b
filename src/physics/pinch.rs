//! Where the marker sits in a hand that pinches it, and the hand's shape: the geometry the
//! simulated operator aims with (`sim::marker_grasp`) and the scripted grasp probes test.

use crate::layout::{HAND_DOF, JOINTS_PER_FINGER};
use crate::retarget::glove::{CalibrationPose, pose_targets};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The flange's orientation for pinching a marker whose axis is `axis`: level, turned about the
/// vertical so the fingers cross the axis pointing away from the robot (plus `heading_error_rad`),
/// then pitched nose-down. The pinch is the same either way along the axis.
pub fn pinch_rotation(axis: &Vector3<f64>, pitch_rad: f64, heading_error_rad: f64) -> UnitQuaternion<f64> {
    let axis = if axis.y < 0.0 { -axis } else { *axis };
    let yaw = axis.y.atan2(axis.x) - std::f64::consts::FRAC_PI_2 + heading_error_rad;
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch_rad)
}

/// The flange pose, turned by `rotation`, that puts the marker's centre `centre` at `grasp_point`
/// in the flange frame, lifted by `h` (m).
pub fn flange_over(
    centre: &Vector3<f64>,
    rotation: &UnitQuaternion<f64>,
    grasp_point: [f64; 3],
    h: f64,
) -> Isometry3<f64> {
    let offset = rotation * Vector3::from(grasp_point);
    Isometry3::from_parts(Translation3::from(centre + Vector3::z() * h - offset), *rotation)
}

/// A hand posture blended from the flat hand to the fist: the thumb by `thumb`, the index and
/// middle fingers by `fingers`, the ring and little fingers by `outer` (0 = flat, 1 = fist).
pub fn hand_shape(thumb: f64, fingers: f64, outer: f64) -> [f64; HAND_DOF] {
    let flat = pose_targets(CalibrationPose::Flat);
    let fist = pose_targets(CalibrationPose::Fist);
    let mut q = [0.0; HAND_DOF];
    for j in 0..HAND_DOF {
        let s = match j / JOINTS_PER_FINGER {
            0 => thumb,
            1 | 2 => fingers,
            _ => outer,
        };
        q[j] = flat[j] + s * (fist[j] - flat[j]);
    }
    q
}
