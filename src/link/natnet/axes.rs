//! The server's axes and NED: how a rigid body's pose maps to the station's frames.

use super::codec::RigidBody;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// How the server's axes map to NED (and the rigid body's to the body's FRD).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axes {
    /// Motive's default, Y up: NED = (x, z, −y).
    YUp,
    /// Z up (x forward, y left): NED = (x, −y, −z).
    ZUp,
    /// Already NED.
    Ned,
}

impl Axes {
    /// The rotation taking server coordinates to NED.
    pub fn matrix(&self) -> Matrix3<f64> {
        match self {
            Axes::YUp => Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0),
            Axes::ZUp => Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
            Axes::Ned => Matrix3::identity(),
        }
    }

    /// A rigid body's pose in NED: p_ned = C p, R_ned = C R Cᵀ (the body's axes were aligned with
    /// the server's when the rigid body was defined, so its FRD axes map the same way).
    pub fn to_ned(&self, b: &RigidBody) -> (Vector3<f64>, UnitQuaternion<f64>) {
        let c = self.matrix();
        let p = Vector3::new(
            b.position[0] as f64,
            b.position[1] as f64,
            b.position[2] as f64,
        );
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            b.orientation[3] as f64,
            b.orientation[0] as f64,
            b.orientation[1] as f64,
            b.orientation[2] as f64,
        ));
        let r = c * q.to_rotation_matrix().into_inner() * c.transpose();
        (
            c * p,
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    /// The inverse mapping, for the HIL: a NED pose as the server would send it.
    pub fn from_ned(&self, p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> ([f32; 3], [f32; 4]) {
        let c = self.matrix();
        let ps = c.transpose() * p;
        let r = c.transpose() * q.to_rotation_matrix().into_inner() * c;
        let qs = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let v = qs.coords;
        (
            [ps.x as f32, ps.y as f32, ps.z as f32],
            [v.x as f32, v.y as f32, v.z as f32, v.w as f32],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_map_to_ned_and_back() {
        // Y up: a body 1 m above the origin (y = 1) is at z = −1 in NED; a yaw about Motive's y
        // axis is a yaw about NED's z (down) axis, in the opposite sense.
        let b = RigidBody {
            id: 1,
            position: [0.5, 1.0, 0.25],
            orientation: {
                let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
                [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
            },
            mean_error: 0.0,
            params: 1,
        };
        let (p, q) = Axes::YUp.to_ned(&b);
        assert!((p - Vector3::new(0.5, 0.25, -1.0)).norm() < 1e-6);
        let yaw = q.euler_angles().2;
        assert!(
            (yaw + 0.3).abs() < 1e-6 && q.euler_angles().0.abs() < 1e-6,
            "{yaw}"
        );
        for axes in [Axes::YUp, Axes::ZUp, Axes::Ned] {
            let q0 = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
            let p0 = Vector3::new(0.3, -0.4, -1.1);
            let (ps, qs) = axes.from_ned(&p0, &q0);
            let (p1, q1) = axes.to_ned(&RigidBody {
                id: 1,
                position: ps,
                orientation: qs,
                mean_error: 0.0,
                params: 1,
            });
            assert!(
                (p1 - p0).norm() < 1e-6 && q1.angle_to(&q0) < 1e-6,
                "{axes:?}"
            );
        }
    }
}
