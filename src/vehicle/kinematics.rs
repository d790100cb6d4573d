//! The conventions' maths in one place (CONVENTIONS §1): the station's size limits, the joint
//! transmissions (motor ↔ joint angles, rates and torques), relative ↔ absolute link angles, and
//! forward kinematics of the arms in the x–z plane.
//!
//! Every layer (simulator, controller, feasibility, flight loop, links, telemetry, GUI) calls
//! these functions instead of writing the maths out again. They are pure and allocate nothing:
//! they write into the caller's buffers, so the real-time loop may call them every tick.
//!
//! Index conventions: joint and link `k` of an arm are 0-based here; the paper's joint 1 is
//! index 0. "Flat" lists hold every joint of the vehicle, arms then links (as
//! [`Vehicle::link_indices`]).

use super::{Arm, Transmission, Vehicle};

/// Most arms a vehicle may have: the loop's and the telemetry's fixed-size buffers
/// (end-effector positions and errors) hold this many. Checked when a vehicle file is loaded.
pub const MAX_ARMS: usize = 4;
/// Most links (joints) over all arms of a vehicle, for the loop's fixed-size buffers. Checked
/// when a vehicle file is loaded.
pub const MAX_LINKS: usize = 12;
/// Most rotors a vehicle may have, for the loop's fixed-size buffers. Checked when a vehicle
/// file is loaded.
pub const MAX_ROTORS: usize = 8;

/// Rotates the body-frame planar vector `v = (x, z)` by the absolute angle `q`:
/// `R(q) v` with `R(q) = [[c, s], [−s, c]]` (CONVENTIONS §1).
///
/// ```
/// # use pam_station::vehicle::rotate_xz;
/// let p = rotate_xz(std::f64::consts::FRAC_PI_2, [0.0, 1.0]);
/// assert!((p[0] - 1.0).abs() < 1e-12 && p[1].abs() < 1e-12); // a link at +90° points along +x
/// ```
pub fn rotate_xz(q: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = q.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}

impl Transmission {
    /// Coefficients `(a, b)` of the motor angle `φ_k = a θ_{k−1} + b θ_k` (CONVENTIONS §1):
    /// a direct joint has `a = 0`, a belt `a = 1`; `b` is sign · ratio.
    ///
    /// ```
    /// # use pam_station::vehicle::Transmission;
    /// let belt = Transmission::Belt { ratio: 2.0, sign: -1.0 };
    /// assert_eq!(belt.coefficients(), (1.0, -2.0));
    /// ```
    pub fn coefficients(&self) -> (f64, f64) {
        match *self {
            Transmission::Direct { ratio, sign } => (0.0, sign * ratio),
            Transmission::Belt { ratio, sign } => (1.0, sign * ratio),
        }
    }

    /// Motor angle [rad] (or rate [rad/s]) of joint k from the relative joint angles (or rates)
    /// of joints k−1 and k: `φ_k = a θ_{k−1} + b θ_k` (CONVENTIONS §1, the belt: φ2 = θ1 + θ2).
    /// Pass `theta_prev = 0` for the first joint of an arm.
    ///
    /// ```
    /// # use pam_station::vehicle::Transmission;
    /// let belt = Transmission::Belt { ratio: 1.0, sign: 1.0 };
    /// assert_eq!(belt.motor_from_joint(0.25, 0.5), 0.75); // φ2 = θ1 + θ2
    /// ```
    pub fn motor_from_joint(&self, theta_prev: f64, theta: f64) -> f64 {
        let (a, b) = self.coefficients();
        a * theta_prev + b * theta
    }

    /// Relative joint angle [rad] (or rate [rad/s]) of joint k from its motor angle (or rate)
    /// and the joint angle (or rate) of joint k−1: `θ_k = (φ_k − a θ_{k−1}) / b`, the inverse of
    /// [`Transmission::motor_from_joint`] (CONVENTIONS §1). Pass `theta_prev = 0` for the first
    /// joint of an arm.
    ///
    /// ```
    /// # use pam_station::vehicle::Transmission;
    /// let belt = Transmission::Belt { ratio: 1.0, sign: 1.0 };
    /// assert_eq!(belt.joint_from_motor(0.25, 0.75), 0.5); // θ2 = φ2 − θ1
    /// ```
    pub fn joint_from_motor(&self, theta_prev: f64, phi: f64) -> f64 {
        let (a, b) = self.coefficients();
        (phi - a * theta_prev) / b
    }
}

/// `φ = T θ` over a chain: `at(k)` gives joint k's transmission and whether it starts an arm
/// (then θ_{k−1} is 0). Writes `motor[k]` where `mask(k)`; θ_{k−1} is read whatever the mask.
fn motor_from_joint_chain(
    n: usize,
    at: impl Fn(usize) -> (bool, Transmission),
    mask: impl Fn(usize) -> bool,
    joint: &[f64],
    motor: &mut [f64],
) {
    let mut prev = 0.0;
    for k in 0..n.min(joint.len()).min(motor.len()) {
        let (first, t) = at(k);
        if first {
            prev = 0.0;
        }
        if mask(k) {
            motor[k] = t.motor_from_joint(prev, joint[k]);
        }
        prev = joint[k];
    }
}

/// `θ = T⁻¹ φ` over a chain (see [`motor_from_joint_chain`]), solved from the root.
fn joint_from_motor_chain(
    n: usize,
    at: impl Fn(usize) -> (bool, Transmission),
    motor: &[f64],
    joint: &mut [f64],
) {
    let mut prev = 0.0;
    for k in 0..n.min(joint.len()).min(motor.len()) {
        let (first, t) = at(k);
        if first {
            prev = 0.0;
        }
        joint[k] = t.joint_from_motor(prev, motor[k]);
        prev = joint[k];
    }
}

/// `m = T⁻ᵀ τ` over a chain, solved from each arm's tip: `τ_k = b_k m_k + a_{k+1} m_{k+1}`, so
/// `m_k = (τ_k − a_{k+1} m_{k+1}) / b_k` (CONVENTIONS §1, virtual work). Only joints with
/// `mask(k)` are solved and written; a joint outside the mask contributes no motor torque to
/// the one before it (the solve restarts there).
fn motor_torque_from_joint_chain(
    n: usize,
    at: impl Fn(usize) -> (bool, Transmission),
    mask: impl Fn(usize) -> bool,
    tau: &[f64],
    motor: &mut [f64],
) {
    let mut m_next = 0.0;
    let mut a_next = 0.0;
    for k in (0..n.min(tau.len()).min(motor.len())).rev() {
        let (first, t) = at(k);
        let (a, b) = t.coefficients();
        if mask(k) {
            let m = (tau[k] - a_next * m_next) / b;
            motor[k] = m;
            m_next = m;
        } else {
            m_next = 0.0;
        }
        a_next = a;
        if first {
            // The next joint down the list is on another arm.
            m_next = 0.0;
            a_next = 0.0;
        }
    }
}

/// `τ = Tᵀ m` over a chain: `τ_k = b_k m_k + a_{k+1} m_{k+1}`, the second term only when joint
/// k+1 is on the same arm (CONVENTIONS §1).
fn joint_torque_from_motor_chain(
    n: usize,
    at: impl Fn(usize) -> (bool, Transmission),
    motor: &[f64],
    tau: &mut [f64],
) {
    let n = n.min(tau.len()).min(motor.len());
    for k in 0..n {
        let (_, b) = at(k).1.coefficients();
        let mut t = b * motor[k];
        if k + 1 < n {
            let (next_first, next) = at(k + 1);
            if !next_first {
                t += next.coefficients().0 * motor[k + 1];
            }
        }
        tau[k] = t;
    }
}

impl Arm {
    fn joint_at(&self, k: usize) -> (bool, Transmission) {
        (k == 0, self.links[k].actuator.transmission)
    }

    /// Motor angles [rad] (or rates [rad/s]) of this arm from its relative joint angles (or
    /// rates): `φ = T θ`, `φ_k = a_k θ_{k−1} + b_k θ_k` (CONVENTIONS §1). Writes
    /// `min(links, joint.len(), motor.len())` values.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut phi = [0.0; 2];
    /// v.arms[0].motor_from_joint(&[0.25, 0.5], &mut phi);
    /// assert_eq!(phi, [0.25, 0.75]); // φ1 = θ1, φ2 = θ1 + θ2 (the belt)
    /// ```
    pub fn motor_from_joint(&self, joint: &[f64], motor: &mut [f64]) {
        self.motor_from_joint_where(joint, |_| true, motor);
    }

    /// [`Arm::motor_from_joint`] for the joints with `mask(k)` only (the others are left as they
    /// are). θ_{k−1} is read whatever the mask, so `joint` must hold every joint's value.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut phi = [9.0; 2];
    /// v.arms[0].motor_from_joint_where(&[0.25, 0.5], |k| k == 1, &mut phi);
    /// assert_eq!(phi, [9.0, 0.75]);
    /// ```
    pub fn motor_from_joint_where(
        &self,
        joint: &[f64],
        mask: impl Fn(usize) -> bool,
        motor: &mut [f64],
    ) {
        motor_from_joint_chain(self.links.len(), |k| self.joint_at(k), mask, joint, motor);
    }

    /// Relative joint angles [rad] (or rates [rad/s]) of this arm from its motor angles (or
    /// rates): `θ = T⁻¹ φ`, solved from the root, `θ_k = (φ_k − a_k θ_{k−1}) / b_k`
    /// (CONVENTIONS §1).
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut theta = [0.0; 2];
    /// v.arms[0].joint_from_motor(&[0.25, 0.75], &mut theta);
    /// assert_eq!(theta, [0.25, 0.5]); // θ2 = φ2 − φ1
    /// ```
    pub fn joint_from_motor(&self, motor: &[f64], joint: &mut [f64]) {
        joint_from_motor_chain(self.links.len(), |k| self.joint_at(k), motor, joint);
    }

    /// Motor torques [N m] of this arm from its joint torques: `m = T⁻ᵀ τ`, solved from the tip,
    /// `τ_k = b_k m_k + a_{k+1} m_{k+1}` (CONVENTIONS §1, by virtual work: m2 = τ2, m1 = τ1 − τ2).
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut m = [0.0; 2];
    /// v.arms[0].motor_torque_from_joint(&[0.25, 0.125], &mut m);
    /// assert_eq!(m, [0.125, 0.125]); // m1 = τ1 − τ2, m2 = τ2
    /// ```
    pub fn motor_torque_from_joint(&self, tau: &[f64], motor: &mut [f64]) {
        self.motor_torque_from_joint_where(tau, |_| true, motor);
    }

    /// [`Arm::motor_torque_from_joint`] for the joints with `mask(k)` only (the others are left
    /// as they are). A joint outside the mask (e.g. a velocity servo, which takes no torque
    /// command) passes no motor torque back: the solve restarts below it.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut m = [9.0; 2];
    /// v.arms[0].motor_torque_from_joint_where(&[0.25, 0.125], |k| k == 0, &mut m);
    /// assert_eq!(m, [0.25, 9.0]); // joint 2 is left out, so m1 = τ1
    /// ```
    pub fn motor_torque_from_joint_where(
        &self,
        tau: &[f64],
        mask: impl Fn(usize) -> bool,
        motor: &mut [f64],
    ) {
        motor_torque_from_joint_chain(self.links.len(), |k| self.joint_at(k), mask, tau, motor);
    }

    /// Joint torques [N m] of this arm from its motor torques: `τ = Tᵀ m`,
    /// `τ_k = b_k m_k + a_{k+1} m_{k+1}` (CONVENTIONS §1), the inverse of
    /// [`Arm::motor_torque_from_joint`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut tau = [0.0; 2];
    /// v.arms[0].joint_torque_from_motor(&[0.125, 0.125], &mut tau);
    /// assert_eq!(tau, [0.25, 0.125]); // τ1 = m1 + m2, τ2 = m2
    /// ```
    pub fn joint_torque_from_motor(&self, motor: &[f64], tau: &mut [f64]) {
        joint_torque_from_motor_chain(self.links.len(), |k| self.joint_at(k), motor, tau);
    }

    /// Relative joint angles [rad] (or rates [rad/s]) of this arm from its absolute link angles
    /// (or rates) and the base pitch θ0 (or θ̇0): `θ_k = q_k − q_{k−1}`, `q_0 = θ0`
    /// (CONVENTIONS §1, Sec. IV).
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut theta = [0.0; 2];
    /// v.arms[0].relative_from_absolute(0.25, &[0.5, 1.5], &mut theta);
    /// assert_eq!(theta, [0.25, 1.0]);
    /// ```
    pub fn relative_from_absolute(&self, theta0: f64, q: &[f64], theta: &mut [f64]) {
        let mut prev = theta0;
        for ((t, q), _) in theta.iter_mut().zip(q).zip(&self.links) {
            *t = q - prev;
            prev = *q;
        }
    }

    /// Absolute link angles [rad] (or rates [rad/s]) of this arm from the base pitch θ0 (or θ̇0)
    /// and its relative joint angles (or rates): `q_k = θ0 + Σ_{i≤k} θ_i` (CONVENTIONS §1), the
    /// inverse of [`Arm::relative_from_absolute`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut q = [0.0; 2];
    /// v.arms[0].absolute_from_relative(0.25, &[0.25, 1.0], &mut q);
    /// assert_eq!(q, [0.5, 1.5]);
    /// ```
    pub fn absolute_from_relative(&self, theta0: f64, theta: &[f64], q: &mut [f64]) {
        let mut sum = 0.0;
        for (j, ((q, t), _)) in q.iter_mut().zip(theta).zip(&self.links).enumerate() {
            // θ0 + (θ_1 + … + θ_k): the sum of the relative angles first, as the loop's
            // telemetry has always computed it.
            sum = if j == 0 { *t } else { sum + t };
            *q = theta0 + sum;
        }
    }

    /// Forward kinematics in the world x–z plane [m] (eq. 12, CONVENTIONS §1): the first joint
    /// at `p0 + R(θ0) attachment`, then each link's end at the previous point plus `R(q_k) d̄_k`,
    /// with the absolute link angles `q` [rad] (a missing angle counts as 0). Writes the first
    /// joint to `points[0]` and the end of link k to `points[k + 1]`, as many as fit, and
    /// returns the tip (the end effector). `attachment` is the arm's first joint in F0, as
    /// (x, z) [m]: [`Arm::attachment`], or a plant's true one.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let arm = &v.arms[0];
    /// let mut pts = [[0.0; 2]; 3];
    /// let half_pi = std::f64::consts::FRAC_PI_2;
    /// let tip = arm.joint_positions([1.0, -1.0], 0.0, arm.attachment, &[0.0, half_pi], &mut pts);
    /// // Link 1 (0.29 m) hangs straight down (+z), link 2 (0.25 m) points along +x.
    /// assert!((tip[0] - 1.25).abs() < 1e-12 && (tip[1] - (-1.0 + 0.29)).abs() < 1e-12);
    /// assert_eq!(pts[2], tip);
    /// ```
    pub fn joint_positions(
        &self,
        p0: [f64; 2],
        theta0: f64,
        attachment: [f64; 2],
        q: &[f64],
        points: &mut [[f64; 2]],
    ) -> [f64; 2] {
        let att = rotate_xz(theta0, attachment);
        let mut p = [p0[0] + att[0], p0[1] + att[1]];
        if let Some(o) = points.first_mut() {
            *o = p;
        }
        for (k, link) in self.links.iter().enumerate() {
            let d = rotate_xz(q.get(k).copied().unwrap_or(0.0), link.d_bar());
            p = [p[0] + d[0], p[1] + d[1]];
            if let Some(o) = points.get_mut(k + 1) {
                *o = p;
            }
        }
        p
    }

    /// The tip of the last link in the world x–z plane [m]: [`Arm::joint_positions`] without
    /// the intermediate points.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let tip = v.arms[0].end_effector([0.0, -1.0], 0.0, [0.0, 0.0], &[0.0, 0.0]);
    /// assert!((tip[1] - (-1.0 + 0.29 + 0.25)).abs() < 1e-12); // hanging straight down
    /// ```
    pub fn end_effector(
        &self,
        p0: [f64; 2],
        theta0: f64,
        attachment: [f64; 2],
        q: &[f64],
    ) -> [f64; 2] {
        self.joint_positions(p0, theta0, attachment, q, &mut [])
    }
}

/// The transmissions of every joint of a vehicle as one flat list (arms then links), with where
/// each arm starts: a fixed-size `Copy` value that an I/O thread can own. From
/// [`Vehicle::transmissions`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transmissions {
    len: usize,
    first: [bool; MAX_LINKS],
    joint: [Transmission; MAX_LINKS],
}

impl Transmissions {
    fn at(&self, k: usize) -> (bool, Transmission) {
        (self.first[k], self.joint[k])
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Joint k's transmission, and whether it is the first joint of its arm.
    pub fn get(&self, k: usize) -> Option<(bool, Transmission)> {
        (k < self.len).then(|| self.at(k))
    }

    /// Flat `φ = T θ` for angles [rad] or rates [rad/s] (CONVENTIONS §1); see
    /// [`Arm::motor_from_joint`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut phi = [0.0; 2];
    /// v.transmissions().motor_from_joint(&[0.25, 0.5], &mut phi);
    /// assert_eq!(phi, [0.25, 0.75]);
    /// ```
    pub fn motor_from_joint(&self, joint: &[f64], motor: &mut [f64]) {
        motor_from_joint_chain(self.len, |k| self.at(k), |_| true, joint, motor);
    }

    /// Flat `θ = T⁻¹ φ` for angles [rad] or rates [rad/s] (CONVENTIONS §1); see
    /// [`Arm::joint_from_motor`]. A hardware link applies each motor's calibration first.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut theta = [0.0; 2];
    /// v.transmissions().joint_from_motor(&[0.25, 0.75], &mut theta);
    /// assert_eq!(theta, [0.25, 0.5]);
    /// ```
    pub fn joint_from_motor(&self, motor: &[f64], joint: &mut [f64]) {
        joint_from_motor_chain(self.len, |k| self.at(k), motor, joint);
    }

    /// Flat `m = T⁻ᵀ τ` [N m] (CONVENTIONS §1); see [`Arm::motor_torque_from_joint`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut m = [0.0; 2];
    /// v.transmissions().motor_torque_from_joint(&[0.25, 0.125], &mut m);
    /// assert_eq!(m, [0.125, 0.125]);
    /// ```
    pub fn motor_torque_from_joint(&self, tau: &[f64], motor: &mut [f64]) {
        motor_torque_from_joint_chain(self.len, |k| self.at(k), |_| true, tau, motor);
    }

    /// Flat `τ = Tᵀ m` [N m] (CONVENTIONS §1); see [`Arm::joint_torque_from_motor`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut tau = [0.0; 2];
    /// v.transmissions().joint_torque_from_motor(&[0.125, 0.125], &mut tau);
    /// assert_eq!(tau, [0.25, 0.125]);
    /// ```
    pub fn joint_torque_from_motor(&self, motor: &[f64], tau: &mut [f64]) {
        joint_torque_from_motor_chain(self.len, |k| self.at(k), motor, tau);
    }
}

impl Vehicle {
    /// Every joint's transmission as one flat list (arms then links); see [`Transmissions`].
    ///
    /// ```
    /// # use pam_station::vehicle::{Transmission, Vehicle};
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let t = v.transmissions();
    /// assert_eq!(t.len(), 2);
    /// assert_eq!(t.get(1), Some((false, Transmission::Belt { ratio: 1.0, sign: 1.0 })));
    /// ```
    pub fn transmissions(&self) -> Transmissions {
        let mut t = Transmissions {
            len: 0,
            first: [false; MAX_LINKS],
            joint: [Transmission::Direct {
                ratio: 1.0,
                sign: 1.0,
            }; MAX_LINKS],
        };
        // A validated vehicle has at most MAX_LINKS links (file.rs).
        for (k, (i, j)) in self.link_indices().take(MAX_LINKS).enumerate() {
            t.first[k] = j == 0;
            t.joint[k] = self.arms[i].links[j].actuator.transmission;
            t.len = k + 1;
        }
        t
    }

    /// Flat relative joint angles [rad] (or rates [rad/s]) of every arm from the absolute link
    /// angles (or rates) and the base pitch θ0 (or θ̇0): `θ_k = q_k − q_{k−1}`, `q_0 = θ0` for
    /// each arm (CONVENTIONS §1); see [`Arm::relative_from_absolute`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut theta = [0.0; 2];
    /// v.relative_from_absolute(0.25, &[0.5, 1.5], &mut theta);
    /// assert_eq!(theta, [0.25, 1.0]);
    /// ```
    pub fn relative_from_absolute(&self, theta0: f64, q: &[f64], theta: &mut [f64]) {
        let mut k = 0;
        for arm in &self.arms {
            let end = (k + arm.links.len()).min(q.len()).min(theta.len());
            if k >= end {
                break;
            }
            arm.relative_from_absolute(theta0, &q[k..end], &mut theta[k..end]);
            k += arm.links.len();
        }
    }

    /// Flat absolute link angles [rad] (or rates [rad/s]) of every arm from the base pitch θ0
    /// (or θ̇0) and the relative joint angles (or rates): `q_k = θ0 + Σ_{i≤k} θ_i` along each arm
    /// (CONVENTIONS §1); see [`Arm::absolute_from_relative`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut q = [0.0; 2];
    /// v.absolute_from_relative(0.25, &[0.25, 1.0], &mut q);
    /// assert_eq!(q, [0.5, 1.5]);
    /// ```
    pub fn absolute_from_relative(&self, theta0: f64, theta: &[f64], q: &mut [f64]) {
        let mut k = 0;
        for arm in &self.arms {
            let end = (k + arm.links.len()).min(q.len()).min(theta.len());
            if k >= end {
                break;
            }
            arm.absolute_from_relative(theta0, &theta[k..end], &mut q[k..end]);
            k += arm.links.len();
        }
    }

    /// The rest pose's relative joint angles [rad], flat: [`RestPose::q`](super::RestPose) on a
    /// level base (θ0 = 0).
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut theta = [0.0; 2];
    /// v.rest_joint_angles(&mut theta);
    /// assert!((theta[0] - v.rest.q[0][0]).abs() < 1e-12);
    /// ```
    pub fn rest_joint_angles(&self, theta: &mut [f64]) {
        let mut k = 0;
        for (arm, q) in self.arms.iter().zip(&self.rest.q) {
            let end = (k + arm.links.len()).min(theta.len());
            if k >= end {
                break;
            }
            arm.relative_from_absolute(0.0, q, &mut theta[k..end]);
            k += arm.links.len();
        }
    }

    /// The file's attachment of each arm's first joint in F0, as (x, z) [m]; unused entries are
    /// zero. For [`Vehicle::end_effectors`].
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// assert_eq!(v.attachments()[0], [0.0, 0.0]); // protocentric
    /// ```
    pub fn attachments(&self) -> [[f64; 2]; MAX_ARMS] {
        let mut a = [[0.0; 2]; MAX_ARMS];
        for (o, arm) in a.iter_mut().zip(&self.arms) {
            *o = arm.attachment;
        }
        a
    }

    /// End effectors (each arm's last link tip) in the world x–z plane [m], by forward
    /// kinematics from P0 `p0` = (x, z) [m], the pitch θ0 [rad], each arm's attachment in F0
    /// (`attachments[i]`, the file's from [`Vehicle::attachments`] or a plant's true ones) and
    /// the flat absolute link angles `q` [rad] (eq. 12, CONVENTIONS §1; see
    /// [`Arm::joint_positions`]). Writes `ee[i]` for each arm that fits in both `ee` and
    /// `attachments`; allocates nothing.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut ee = [[f64::NAN; 2]; 1];
    /// let q = [std::f64::consts::FRAC_PI_2; 2]; // the whole arm along +x
    /// v.end_effectors([0.0, -1.0], 0.0, &v.attachments(), &q, &mut ee);
    /// assert!((ee[0][0] - 0.54).abs() < 1e-12 && (ee[0][1] + 1.0).abs() < 1e-12);
    /// ```
    pub fn end_effectors(
        &self,
        p0: [f64; 2],
        theta0: f64,
        attachments: &[[f64; 2]],
        q: &[f64],
        ee: &mut [[f64; 2]],
    ) {
        let mut k = 0;
        for ((arm, att), out) in self.arms.iter().zip(attachments).zip(ee.iter_mut()) {
            let q_arm = q.get(k..).unwrap_or(&[]);
            *out = arm.end_effector(p0, theta0, *att, q_arm);
            k += arm.links.len();
        }
    }

    /// The rate of the arms' first moment about P0 in the world x–z plane, `Σ m_i ṙ_i` [kg m/s]:
    /// r_i from P0 to each link's CoM and to each motor mass (at its joint), with the file's
    /// masses and attachments, from the pitch θ0 and its rate θ̇0 and the flat relative joint
    /// angles and rates (eq. 12–13, CONVENTIONS §1). `d/dt R(q) v = q̇ R'(q) v` with
    /// `R'(q) v = (−s v_x + c v_z, −c v_x − s v_z)`. The system's CoM then moves at
    /// `ṗ_C = ṗ_0 + Σ m_i ṙ_i / m_s`. Allocates nothing.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// // Hanging straight down, the whole arm swinging at 1 rad/s about its first joint:
    /// // 0.145 kg · 0.145 m/s + 0.123 kg · (0.29 + 0.125) m/s along +x.
    /// let h = v.arms_first_moment_rate(0.0, 0.0, &[0.0, 0.0], &[1.0, 0.0]);
    /// assert!((h[0] - 0.07207).abs() < 1e-12 && h[1].abs() < 1e-12);
    /// ```
    pub fn arms_first_moment_rate(
        &self,
        theta0: f64,
        dtheta0: f64,
        theta: &[f64],
        dtheta: &[f64],
    ) -> [f64; 2] {
        let turn = |q: f64, dq: f64, v: [f64; 2]| {
            let (s, c) = q.sin_cos();
            [dq * (-s * v[0] + c * v[1]), dq * (-c * v[0] - s * v[1])]
        };
        let mut out = [0.0; 2];
        let mut k = 0;
        for arm in &self.arms {
            // The first joint turns with the base.
            let mut joint = turn(theta0, dtheta0, arm.attachment);
            let (mut q, mut dq) = (theta0, dtheta0);
            for link in &arm.links {
                let (t, dt) = (
                    theta.get(k).copied().unwrap_or(0.0),
                    dtheta.get(k).copied().unwrap_or(0.0),
                );
                q += t;
                dq += dt;
                let com = turn(q, dq, link.d);
                for a in 0..2 {
                    out[a] += link.motor_mass * joint[a] + link.mass * (joint[a] + com[a]);
                }
                let next = turn(q, dq, link.d_bar());
                joint = [joint[0] + next[0], joint[1] + next[1]];
                k += 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::Vehicle;
    use super::*;

    const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
    const DUAL: &str = include_str!("../../assets/vehicles/dual-3dof.toml");

    fn vehicles() -> Vec<Vehicle> {
        let mut v = vec![
            Vehicle::from_toml(PAPER).expect("paper"),
            Vehicle::from_toml(DUAL).expect("dual"),
        ];
        // A geared, reversed belt as well.
        assert_eq!(PAPER.matches("ratio = 1.0\nsign = 1\n").count(), 1);
        let geared = PAPER.replace("ratio = 1.0\nsign = 1\n", "ratio = 2.5\nsign = -1\n");
        v.push(Vehicle::from_toml(&geared).expect("geared"));
        v
    }

    /// A seeded spread of values in [−1, 1].
    fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn belt_joint_sign_regression() {
        let v = Vehicle::from_toml(PAPER).expect("paper");
        let t = v.transmissions();
        let (th1, th2) = (0.3, -0.7);
        let mut phi = [0.0; 2];
        t.motor_from_joint(&[th1, th2], &mut phi);
        assert_eq!(phi, [th1, th1 + th2], "φ1 = θ1, φ2 = θ1 + θ2");
        let (tau1, tau2) = (0.26, 0.094);
        let mut m = [0.0; 2];
        t.motor_torque_from_joint(&[tau1, tau2], &mut m);
        assert_eq!(m, [tau1 - tau2, tau2], "m1 = τ1 − τ2, m2 = τ2");
    }

    #[test]
    fn transmission_round_trips_are_identity() {
        for v in vehicles() {
            let t = v.transmissions();
            let n = t.len();
            for seed in 0..20 {
                let theta = values(n, seed);
                let (mut phi, mut back) = (vec![0.0; n], vec![0.0; n]);
                t.motor_from_joint(&theta, &mut phi);
                t.joint_from_motor(&phi, &mut back);
                for (a, b) in theta.iter().zip(&back) {
                    assert!((a - b).abs() < 1e-12, "{}: T⁻¹T θ ≠ θ", v.name);
                }
                let (mut m, mut tau) = (vec![0.0; n], vec![0.0; n]);
                t.motor_torque_from_joint(&theta, &mut m);
                t.joint_torque_from_motor(&m, &mut tau);
                for (a, b) in theta.iter().zip(&tau) {
                    assert!((a - b).abs() < 1e-12, "{}: Tᵀ T⁻ᵀ τ ≠ τ", v.name);
                }
                // Per arm agrees with flat.
                let mut k = 0;
                let mut phi_arm = vec![0.0; n];
                for arm in &v.arms {
                    let e = k + arm.links.len();
                    arm.motor_from_joint(&theta[k..e], &mut phi_arm[k..e]);
                    k = e;
                }
                assert_eq!(phi, phi_arm);
            }
        }
    }

    #[test]
    fn transmission_conserves_virtual_work() {
        // τ·θ̇ = m·φ̇: the transmission neither makes nor loses power.
        for v in vehicles() {
            let t = v.transmissions();
            let n = t.len();
            for seed in 0..20 {
                let dtheta = values(n, 100 + seed);
                let tau = values(n, 200 + seed);
                let (mut dphi, mut m) = (vec![0.0; n], vec![0.0; n]);
                t.motor_from_joint(&dtheta, &mut dphi);
                t.motor_torque_from_joint(&tau, &mut m);
                let p_joint: f64 = tau.iter().zip(&dtheta).map(|(a, b)| a * b).sum();
                let p_motor: f64 = m.iter().zip(&dphi).map(|(a, b)| a * b).sum();
                assert!((p_joint - p_motor).abs() < 1e-12, "{}", v.name);
            }
        }
    }

    #[test]
    fn masked_torque_solve_restarts_at_a_left_out_joint() {
        let v = Vehicle::from_toml(PAPER).expect("paper");
        let mut m = [0.0; 2];
        v.arms[0].motor_torque_from_joint_where(&[0.3, 0.1], |k| k == 0, &mut m);
        assert_eq!(m, [0.3, 0.0]);
    }

    #[test]
    fn relative_and_absolute_round_trip() {
        for v in vehicles() {
            let n = v.link_count();
            let q = values(n, 7);
            let (mut theta, mut back) = (vec![0.0; n], vec![0.0; n]);
            v.relative_from_absolute(0.2, &q, &mut theta);
            v.absolute_from_relative(0.2, &theta, &mut back);
            for (a, b) in q.iter().zip(&back) {
                assert!((a - b).abs() < 1e-12);
            }
            // Each arm starts from θ0.
            let mut k = 0;
            for arm in &v.arms {
                assert_eq!(theta[k], q[k] - 0.2);
                k += arm.links.len();
            }
        }
    }

    #[test]
    fn forward_kinematics_matches_a_hand_computed_pose() {
        let v = Vehicle::from_toml(PAPER).expect("paper");
        let arm = &v.arms[0];
        // Base at (0.1, −1.0) pitched 30°, arm attached 6 cm below P0; links at 30° and 90°.
        let (th0, att) = (30f64.to_radians(), [0.0, 0.06]);
        let q = [30f64.to_radians(), 90f64.to_radians()];
        let (s, c) = (0.5, 3f64.sqrt() / 2.0);
        // R(θ) (x, z) = (c x + s z, −s x + c z).
        let j1 = [0.1 + s * 0.06, -1.0 + c * 0.06];
        let j2 = [j1[0] + s * 0.29, j1[1] + c * 0.29];
        let tip = [j2[0] + 0.25, j2[1]];
        let mut pts = [[0.0; 2]; 3];
        let got = arm.joint_positions([0.1, -1.0], th0, att, &q, &mut pts);
        for (a, b) in [j1, j2, tip].iter().zip(&pts) {
            assert!(
                (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12,
                "{a:?} {b:?}"
            );
        }
        assert_eq!(got, pts[2]);
        let mut ee = [[0.0; 2]; MAX_ARMS];
        let mut atts = v.attachments();
        atts[0] = att;
        v.end_effectors([0.1, -1.0], th0, &atts, &q, &mut ee);
        assert_eq!(ee[0], got);
    }

    #[test]
    fn dual_arm_end_effectors_use_each_arms_own_angles() {
        let v = Vehicle::from_toml(DUAL).expect("dual");
        let n = v.link_count();
        let q = values(n, 11);
        let mut ee = [[0.0; 2]; MAX_ARMS];
        v.end_effectors([0.0, -1.0], 0.1, &v.attachments(), &q, &mut ee);
        let mut k = 0;
        for (i, arm) in v.arms.iter().enumerate() {
            let tip = arm.end_effector([0.0, -1.0], 0.1, arm.attachment, &q[k..]);
            assert_eq!(ee[i], tip);
            k += arm.links.len();
        }
    }
}
