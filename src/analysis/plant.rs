//! The planar PAM as a Lagrangian chain, for linearisation.
//!
//! Generalised coordinates `q = [x, z, θ0, θ_1 … θ_n]` (P0's position in the x–z plane, the base
//! pitch, the relative joint angles of every arm in the vehicle's order, CONVENTIONS §1). Each
//! body's CoM is `p0 + Σ_t R(φ_t) v_t` over the frames on its path (eq. 12–13), where the frame
//! angles `φ` are sums of coordinates (the absolute link angles, `θ_{0k} = θ0 + Σ θ_j`). Then
//! `M(q) q̈ = Q + Σ_b J_bᵀ m_b (g e_z − a_b)` with the bias acceleration
//! `a_b = −Σ_t R(φ_t) v_t φ̇_t²`, which is the Euler–Lagrange form of eq. (1)–(2) for a planar
//! serial chain.
//!
//! Velocity-mode servos (eq. 8) prescribe their joint's rate: the joint rate is a first-order
//! lag of the command, and the rest of the chain feels it through `M`. Torque joints (eq. 7)
//! take their torque. The rotors' collective thrust and pitch torque follow their commands
//! through the rotors' first-order lag (identical rotors, so the mixer is linear).
//!
//! Pure: no clock, no I/O.

use crate::vehicle::{rotate_xz, ActuatorKind, Vehicle, GRAVITY};
use nalgebra::{DMatrix, DVector};

/// The lags and geometry the plant is built with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    /// Rotor speed-response time constant [s]; 0 for ideal rotors.
    pub rotor_lag: f64,
    /// Velocity servo time constant [s]; 0 for ideal servos.
    pub servo_lag: f64,
    /// The servo's inner PI velocity loop on its load: time constant [s] and integral corner
    /// [1/s]. 0 prescribes the joint rate (the servo holds its rate exactly).
    pub servo_inner_lag: f64,
    pub servo_integral_rate: f64,
    /// Extra offset of every arm's first joint along z0 [m] (the realistic model's +6 cm).
    pub attachment_offset_z: f64,
    /// Factor on the base's pitch inertia J0 (1 = the vehicle file's), for the inertia margin.
    pub base_inertia_scale: f64,
}

impl PlantParams {
    /// Ideal actuators, the protocentric geometry, the file's inertia.
    pub const IDEAL: Self = Self {
        rotor_lag: 0.0,
        servo_lag: 0.0,
        servo_inner_lag: 0.0,
        servo_integral_rate: 0.0,
        attachment_offset_z: 0.0,
        base_inertia_scale: 1.0,
    };
}

/// One rigid body or point mass: its CoM is `p0 + Σ R(φ_frame) v` over `terms`.
#[derive(Debug, Clone)]
struct Body {
    mass: f64,
    inertia: f64,
    /// The frame whose angle the body turns with (for its rotational inertia).
    frame: usize,
    terms: Vec<(usize, [f64; 2])>,
}

/// The linearised chain the closed-loop analysis evaluates (the analysis model; the link
/// trait the loop flies is `link::Plant`). Frames: 0 = base, 1 + k = link k (vehicle order).
#[derive(Debug, Clone)]
pub struct PlantModel {
    bodies: Vec<Body>,
    /// Per frame, the coordinate indices whose sum is its angle.
    frames: Vec<Vec<usize>>,
    /// Per joint: velocity-mode servo?
    velocity_joint: Vec<bool>,
    /// Per joint: the transmission `φ_k = a θ_{k−1} + b θ_k` (a = 0 for an arm's first joint).
    pub transmission: Vec<(f64, f64)>,
    /// Centre of actuation (x, z) in F0 [m].
    d_g: [f64; 2],
    pub params: PlantParams,
    /// Number of coordinates (3 + n).
    pub nq: usize,
    /// Indices of the free coordinates (x, z, θ0, torque joints) and of the velocity joints.
    pub free: Vec<usize>,
    pub prescribed: Vec<usize>,
}

/// Minimum lag [s] that stands in for an ideal velocity servo: the joint rate then follows the
/// command within this time, so that the reaction on the base is an impulse, as in the ideal model.
pub const IDEAL_SERVO_LAG: f64 = 5e-5;

impl PlantModel {
    pub fn new(vehicle: &Vehicle, params: PlantParams) -> Self {
        let n = vehicle.link_count();
        let nq = 3 + n;
        let mut frames = vec![vec![2]]; // the base turns with θ0
        let mut bodies = vec![Body {
            mass: vehicle.base.mass,
            inertia: vehicle.j0() * params.base_inertia_scale,
            frame: 0,
            terms: Vec::new(),
        }];
        let mut velocity_joint = Vec::with_capacity(n);
        let mut transmission = Vec::with_capacity(n);
        let mut k = 0;
        for arm in &vehicle.arms {
            // The path to the current joint: the base's attachment, then each link's d̄.
            let mut path: Vec<(usize, [f64; 2])> = vec![(
                0,
                [
                    arm.attachment[0],
                    arm.attachment[1] + params.attachment_offset_z,
                ],
            )];
            let mut parent_frame = 0;
            for link in &arm.links {
                let frame = 1 + k;
                let mut angle = frames[parent_frame].clone();
                angle.push(3 + k); // θ_{0k} = θ_{0(k−1)} + θ_k
                frames.push(angle);
                if link.motor_mass > 0.0 {
                    // The motor rides on the previous body at this joint (eq. 11).
                    bodies.push(Body {
                        mass: link.motor_mass,
                        inertia: 0.0,
                        frame: parent_frame,
                        terms: path.clone(),
                    });
                }
                let mut terms = path.clone();
                terms.push((frame, link.d)); // eq. (13)
                bodies.push(Body {
                    mass: link.mass,
                    inertia: link.inertia,
                    frame,
                    terms,
                });
                path.push((frame, link.d_bar())); // eq. (12)
                velocity_joint.push(link.actuator.kind == ActuatorKind::Velocity);
                let (a, b) = link.actuator.transmission.coefficients();
                transmission.push((if parent_frame == 0 { 0.0 } else { a }, b));
                parent_frame = frame;
                k += 1;
            }
        }
        let mut free = vec![0, 1, 2];
        let mut prescribed = Vec::new();
        let inner_loop = params.servo_inner_lag > 0.0;
        for (j, v) in velocity_joint.iter().enumerate() {
            if *v && !inner_loop {
                prescribed.push(3 + j);
            } else {
                free.push(3 + j);
            }
        }
        Self {
            bodies,
            frames,
            velocity_joint,
            transmission,
            d_g: [vehicle.base.d_g.x, vehicle.base.d_g.z],
            params,
            nq,
            free,
            prescribed,
        }
    }

    pub fn is_velocity_joint(&self, j: usize) -> bool {
        self.velocity_joint[j]
    }

    /// Motor rate of joint `j` from the joint rates (eq. 8 through the transmission).
    pub fn motor_rate(&self, j: usize, dtheta: &[f64]) -> f64 {
        let (a, b) = self.transmission[j];
        let prev = if a != 0.0 && j > 0 {
            dtheta[j - 1]
        } else {
            0.0
        };
        a * prev + b * dtheta[j]
    }

    /// The load inertia each velocity servo's inner loop sees at `q`: `1 / (r M⁻¹ rᵀ)` with
    /// `r` the motor's row of the transmission (the simulator's servo model tunes its PI gains
    /// on the same quantity). 0 for torque joints.
    pub fn servo_load_inertia(&self, q: &[f64]) -> Vec<f64> {
        let zero = vec![0.0; self.nq];
        let (m, _) = self.mass_and_bias(q, &zero);
        let inv = m.try_inverse();
        (0..self.velocity_joint.len())
            .map(|j| {
                let Some(inv) = inv.as_ref() else { return 0.0 };
                if !self.velocity_joint[j] {
                    return 0.0;
                }
                let (a, b) = self.transmission[j];
                let mut r = DVector::zeros(self.nq);
                r[3 + j] = b;
                if a != 0.0 && j > 0 {
                    r[3 + j - 1] = a;
                }
                let g = (r.transpose() * inv * &r)[(0, 0)];
                if g > 0.0 {
                    1.0 / g
                } else {
                    1e-3
                }
            })
            .collect()
    }

    fn angle(&self, frame: usize, q: &[f64]) -> f64 {
        self.frames[frame].iter().map(|&i| q[i]).sum()
    }

    /// `M(q)` and the generalised bias `h(q, q̇) = Σ J_bᵀ m_b (g e_z − a_b)` (gravity and the
    /// velocity terms), so that `M q̈ = Q + h`.
    pub fn mass_and_bias(&self, q: &[f64], dq: &[f64]) -> (DMatrix<f64>, DVector<f64>) {
        let nq = self.nq;
        let mut m = DMatrix::zeros(nq, nq);
        let mut h = DVector::zeros(nq);
        let mut jac = DMatrix::zeros(2, nq);
        for b in &self.bodies {
            jac.fill(0.0);
            jac[(0, 0)] = 1.0;
            jac[(1, 1)] = 1.0;
            let mut bias = [0.0, 0.0];
            for (f, v) in &b.terms {
                let phi = self.angle(*f, q);
                let rate = self.angle(*f, dq);
                let r = rotate_xz(phi, *v);
                // d/dφ of R(φ) v with R = [[c, s], [−s, c]]: (−s vx + c vz, −c vx − s vz).
                let (s, c) = phi.sin_cos();
                let dr = [-s * v[0] + c * v[1], -c * v[0] - s * v[1]];
                for &i in &self.frames[*f] {
                    jac[(0, i)] += dr[0];
                    jac[(1, i)] += dr[1];
                }
                // R'' = −R: the centripetal part of the CoM acceleration.
                bias[0] -= r[0] * rate * rate;
                bias[1] -= r[1] * rate * rate;
            }
            m += b.mass * jac.transpose() * &jac;
            let force = [-b.mass * bias[0], b.mass * (GRAVITY - bias[1])];
            for i in 0..nq {
                h[i] += jac[(0, i)] * force[0] + jac[(1, i)] * force[1];
            }
            if b.inertia > 0.0 {
                for &i in &self.frames[b.frame] {
                    for &j in &self.frames[b.frame] {
                        m[(i, j)] += b.inertia;
                    }
                }
            }
        }
        (m, h)
    }

    /// Generalised force of the thrust `u_t` along −z0 at P_G, the base torque `u_r` about y0,
    /// and the joint torques.
    pub fn input_force(&self, q: &[f64], u_t: f64, u_r: f64, tau: &[f64]) -> DVector<f64> {
        let mut f = DVector::zeros(self.nq);
        let theta0 = q[2];
        let (s, c) = theta0.sin_cos();
        // f0 = −u_t R0 e3: in (x, z), −u_t (sin θ0, cos θ0) (CONVENTIONS §1).
        let fx = -u_t * s;
        let fz = -u_t * c;
        f[0] += fx;
        f[1] += fz;
        // The point of application P0 + R(θ0) d_G moves with θ0.
        let dg = self.d_g;
        let dr = [-s * dg[0] + c * dg[1], -c * dg[0] - s * dg[1]];
        f[2] += fx * dr[0] + fz * dr[1] + u_r;
        for (j, t) in tau.iter().enumerate() {
            f[3 + j] += t;
        }
        f
    }

    /// Rigid pitch inertia about the system's CoM with the joints locked [kg m²]: the Schur
    /// complement of M over (x, z).
    pub fn locked_pitch_inertia(&self, q: &[f64]) -> f64 {
        let zero = vec![0.0; self.nq];
        let (m, _) = self.mass_and_bias(q, &zero);
        // Lock the joints: only x, z and θ0 move, so only M's top-left 3×3 block counts.
        let mm = m.fixed_view::<3, 3>(0, 0).into_owned();
        let mpp = nalgebra::Matrix2::new(mm[(0, 0)], mm[(0, 1)], mm[(1, 0)], mm[(1, 1)]);
        let mpt = nalgebra::Vector2::new(mm[(0, 2)], mm[(1, 2)]);
        match mpp.try_inverse() {
            Some(inv) => mm[(2, 2)] - (mpt.transpose() * inv * mpt)[(0, 0)],
            None => f64::NAN,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::station::assets;

    fn paper() -> Vehicle {
        assets::load_vehicle(None).unwrap().0
    }

    #[test]
    fn loaded_pitch_inertia_matches_the_hand_value() {
        // Arm hanging straight down: J0 + Σ (I_k + m_k r_k²) minus the CoM shift. With the
        // 6 cm offset the issue measured about 0.061 kg m², 0.053 without.
        let v = paper();
        let q = vec![0.0; 5];
        for (offset, expect) in [(0.0, 0.053), (0.06, 0.061)] {
            let p = PlantModel::new(
                &v,
                PlantParams {
                    attachment_offset_z: offset,
                    ..PlantParams::IDEAL
                },
            );
            let j = p.locked_pitch_inertia(&q);
            assert!((j - expect).abs() < 0.0015, "offset {offset}: {j}");
        }
    }

    #[test]
    fn hover_balances_gravity_and_mass_matrix_is_symmetric() {
        let v = paper();
        let p = PlantModel::new(&v, PlantParams::IDEAL);
        let q = vec![0.0, -1.0, 0.0, 0.3, 0.5];
        let (m, h) = p.mass_and_bias(&q, &[0.0; 5]);
        assert!((&m - m.transpose()).norm() < 1e-12);
        // Thrust m_s g, no base torque, and the arm's static joint torques cancel gravity at
        // the free coordinates x, z (and θ0 once u_r holds the arm's moment).
        let ms = v.total_mass();
        let f = p.input_force(&q, ms * GRAVITY, 0.0, &[0.0, 0.0]);
        let total = f + h;
        assert!(total[0].abs() < 1e-12 && total[1].abs() < 1e-9, "{total}");
    }
}
