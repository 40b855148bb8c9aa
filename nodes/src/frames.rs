//! The camera's two frames: the stack's body frame (REP 103: x forward, y left, z up; what
//! `DepthFrameHeader::world_from_camera` is) and the optical frame (REP 118: z forward, x
//! right, y down; what TUM RGB-D, ROS images and Foxglove use). Quaternions are `[x, y, z, w]`
//! as in `messages`.

use messages::Pose3;
use nalgebra::{Quaternion, UnitQuaternion};

/// The optical frame in the body frame: body x = optical z, body y = -optical x, body z =
/// -optical y.
fn body_from_optical() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.5, -0.5, 0.5, -0.5))
}

/// `[x, y, z, w]` as nalgebra's rotation. Not renormalised: a message's quaternion is
/// checked to be unit where it is decoded.
pub fn rotation(xyzw: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]))
}

/// nalgebra's rotation as `[x, y, z, w]`.
pub fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.coords;
    [c.x, c.y, c.z, c.w]
}

/// The orientation of a camera's optical frame in the world, from its body-frame pose.
pub fn world_from_optical(world_from_camera: [f64; 4]) -> [f64; 4] {
    xyzw(&(rotation(world_from_camera) * body_from_optical()))
}

/// The camera's body-frame orientation, from its optical frame's.
pub fn world_from_camera(world_from_optical: [f64; 4]) -> [f64; 4] {
    xyzw(&(rotation(world_from_optical) * body_from_optical().inverse()))
}

pub fn optical_from_body_pose(world_from_body: &Pose3) -> Pose3 {
    Pose3 { position_m: world_from_body.position_m, orientation_xyzw: world_from_optical(world_from_body.orientation_xyzw) }
}

pub fn body_from_optical_pose(world_from_optical: &Pose3) -> Pose3 {
    Pose3 { position_m: world_from_optical.position_m, orientation_xyzw: world_from_camera(world_from_optical.orientation_xyzw) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn the_optical_axes_are_the_body_axes_renamed() {
        let q = rotation(world_from_optical([0.0, 0.0, 0.0, 1.0]));
        let close = |a: Vector3<f64>, b: Vector3<f64>| (a - b).norm() < 1e-12;
        assert!(close(q * Vector3::z(), Vector3::x()), "optical z looks along body x");
        assert!(close(q * Vector3::x(), -Vector3::y()), "optical x is body right");
        assert!(close(q * Vector3::y(), -Vector3::z()), "optical y is body down");
        let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7);
        let back = world_from_camera(world_from_optical(xyzw(&turned)));
        assert!(rotation(back).angle_to(&turned) < 1e-12);
    }
}
