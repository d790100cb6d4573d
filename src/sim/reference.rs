//! The simulator's physics step as it was before the specialised fast path: the generic spatial
//! algebra (full 3 × 3 products, the dense mass matrix), kept verbatim and test-only, so that the
//! tests can prove the fast path bit-exact (`fast_path_matches_reference_*` in `tests.rs`).
//!
//! Nothing here may be "improved": it is the specification the fast path must reproduce bit for
//! bit. It has its own scratch, so running it never touches the fast path's.

use super::multibody::{Body, Kinematics, Multibody};
use super::spatial::{skew, Force, Inertia, Motion, Xform};
use super::*;

/// The reference algorithms' scratch (the old `multibody::Scratch`).
#[derive(Debug, Clone)]
pub(super) struct RefScratch {
    pub kin: Kinematics,
    a: Vec<Motion>,
    f: Vec<Force>,
    composite: Vec<Inertia>,
    pub mass: Vec<f64>,
    bias: Vec<f64>,
    sys: Vec<f64>,
    rhs: Vec<f64>,
    dd: Vec<f64>,
    free: Vec<usize>,
    y: Vec<[f64; 6]>,
}

impl RefScratch {
    pub fn new(mb: &Multibody) -> Self {
        let nb = mb.bodies.len();
        let d = mb.dofs();
        Self {
            kin: Kinematics {
                x: vec![Xform::identity(); nb],
                world_from_body: vec![Matrix3::identity(); nb],
                origin_in_world: vec![Vector3::zeros(); nb],
                v: vec![Motion::ZERO; nb],
                dtheta: vec![0.0; nb - 1],
            },
            dd: vec![0.0; nb - 1],
            a: vec![Motion::ZERO; nb],
            f: vec![Force::ZERO; nb],
            composite: vec![Inertia::zero(); nb],
            mass: vec![0.0; d * d],
            bias: vec![0.0; d],
            sys: vec![0.0; d * d],
            rhs: vec![0.0; d],
            free: Vec::with_capacity(d),
            y: vec![[0.0; 6]; nb - 1],
        }
    }
}

/// The old `Inertia::to_parent`: Xᵀ I X with full 3 × 3 products.
pub(super) fn to_parent(i: &Inertia, x: &Xform) -> Inertia {
    let p = x.parent_from_child();
    let ph = x.rotate(&i.h);
    let sr = skew(&x.r);
    let sph = skew(&ph);
    Inertia {
        m: i.m,
        h: x.r * i.m + ph,
        i_o: p * i.i_o * p.transpose() - sr * sr * i.m - sr * sph - sph * sr,
    }
}

fn joint_motion(rate: f64) -> Motion {
    Motion::new(Vector3::new(0.0, rate, 0.0), Vector3::zeros())
}

/// The old `Multibody::kinematics`.
pub(super) fn kinematics(
    mb: &Multibody,
    world_from_base: &Matrix3<f64>,
    base_in_world: &Vector3<f64>,
    base_velocity: &Motion,
    theta: &[f64],
    dtheta: &[f64],
    kin: &mut Kinematics,
) {
    kin.world_from_body[0] = *world_from_base;
    kin.origin_in_world[0] = *base_in_world;
    kin.v[0] = *base_velocity;
    for i in 1..mb.bodies.len() {
        let b: &Body = &mb.bodies[i];
        let p = b.parent.unwrap_or(0);
        let x = Xform::revolute_y(theta[i - 1], b.joint_in_parent);
        kin.world_from_body[i] = kin.world_from_body[p] * x.parent_from_child();
        kin.origin_in_world[i] =
            kin.origin_in_world[p] + kin.world_from_body[p] * b.joint_in_parent;
        kin.v[i] = x.motion_to_child(&kin.v[p]) + joint_motion(dtheta[i - 1]);
        kin.x[i] = x;
    }
    kin.dtheta.copy_from_slice(dtheta);
}

/// The old `Multibody::rnea`.
pub(super) fn rnea(
    mb: &Multibody,
    s: &mut RefScratch,
    g_in_base: &Vector3<f64>,
    base_accel: &Motion,
    ddtheta: &[f64],
    f_ext: &[Force],
    tau: &mut [f64],
) {
    let kin = &s.kin;
    s.a[0] = Motion::new(base_accel.w, base_accel.v - g_in_base);
    for i in 0..mb.bodies.len() {
        if i > 0 {
            let p = mb.bodies[i].parent.unwrap_or(0);
            let qd = joint_motion(kin.dtheta[i - 1]);
            s.a[i] = kin.x[i].motion_to_child(&s.a[p])
                + joint_motion(ddtheta[i - 1])
                + kin.v[i].cross_motion(&qd);
        }
        let inertia = &mb.bodies[i].inertia;
        s.f[i] = inertia.mul_motion(&s.a[i]) + kin.v[i].cross_force(&inertia.mul_motion(&kin.v[i]))
            - f_ext[i];
    }
    for i in (1..mb.bodies.len()).rev() {
        tau[6 + i - 1] = s.f[i].n.y;
        let p = mb.bodies[i].parent.unwrap_or(0);
        let up = kin.x[i].force_to_parent(&s.f[i]);
        s.f[p] += up;
    }
    let f0 = s.f[0];
    tau[..3].copy_from_slice(f0.n.as_slice());
    tau[3..6].copy_from_slice(f0.f.as_slice());
}

/// The old `Multibody::crba`.
pub(super) fn crba(mb: &Multibody, s: &mut RefScratch) {
    let d = mb.dofs();
    let nb = mb.bodies.len();
    for (c, b) in s.composite.iter_mut().zip(&mb.bodies) {
        *c = b.inertia;
    }
    for i in (1..nb).rev() {
        let p = mb.bodies[i].parent.unwrap_or(0);
        let up = to_parent(&s.composite[i], &s.kin.x[i]);
        s.composite[p] += up;
    }
    let m = &mut s.mass;
    m.iter_mut().for_each(|v| *v = 0.0);
    let c0 = &s.composite[0];
    let hx = skew(&c0.h);
    for r in 0..3 {
        for c in 0..3 {
            m[r * d + c] = c0.i_o[(r, c)];
            m[r * d + 3 + c] = hx[(r, c)];
            m[(3 + r) * d + c] = -hx[(r, c)];
        }
        m[(3 + r) * d + 3 + r] = c0.m;
    }
    for i in 1..nb {
        let di = 6 + i - 1;
        let mut f = s.composite[i].mul_motion(&joint_motion(1.0));
        m[di * d + di] = f.n.y;
        let mut j = i;
        while let Some(p) = mb.bodies[j].parent {
            f = s.kin.x[j].force_to_parent(&f);
            j = p;
            if j == 0 {
                let col = [f.n.x, f.n.y, f.n.z, f.f.x, f.f.y, f.f.z];
                for (r, v) in col.iter().enumerate() {
                    m[r * d + di] = *v;
                    m[di * d + r] = *v;
                }
                break;
            }
            let dj = 6 + j - 1;
            m[dj * d + di] = f.n.y;
            m[di * d + dj] = f.n.y;
        }
    }
}

/// The old `Multibody::forward`.
#[allow(clippy::too_many_arguments)]
pub(super) fn forward(
    mb: &Multibody,
    s: &mut RefScratch,
    g_in_base: &Vector3<f64>,
    tau_joint: &[f64],
    f_ext: &[Force],
    prescribed: &[bool],
    ddq: &mut [f64],
) -> bool {
    let d = mb.dofs();
    let zero = Motion::ZERO;
    let mut bias = std::mem::take(&mut s.bias);
    let mut dd = std::mem::take(&mut s.dd);
    for k in 0..mb.joints() {
        dd[k] = if prescribed[k] { ddq[6 + k] } else { 0.0 };
    }
    rnea(mb, s, g_in_base, &zero, &dd, f_ext, &mut bias);
    s.dd = dd;
    crba(mb, s);
    for r in 0..d {
        let tau = if r < 6 { 0.0 } else { tau_joint[r - 6] };
        s.rhs[r] = tau - bias[r];
    }
    s.bias = bias;
    let ok = solve_free(mb, s, prescribed);
    if ok {
        ddq[..6].copy_from_slice(&s.rhs[..6]);
        for k in 0..mb.joints() {
            if !prescribed[k] {
                ddq[6 + k] = s.rhs[6 + k];
            }
        }
    }
    ok
}

/// The old `Multibody::solve_free`.
fn solve_free(mb: &Multibody, s: &mut RefScratch, prescribed: &[bool]) -> bool {
    let d = mb.dofs();
    let c0 = s.composite[0];
    if !(c0.m > 0.0) {
        return false;
    }
    let hx = skew(&c0.h);
    let i_c = c0.i_o + hx * hx / c0.m;
    let Some(i_c_inv) = i_c.try_inverse() else {
        return false;
    };
    let a_inv = |v: &[f64; 6]| -> [f64; 6] {
        let u = Vector3::new(v[0], v[1], v[2]);
        let w = Vector3::new(v[3], v[4], v[5]);
        let x = i_c_inv * (u - hx * w / c0.m);
        let y = (w + hx * x) / c0.m;
        [x.x, x.y, x.z, y.x, y.y, y.z]
    };
    s.free.clear();
    s.free.extend((0..mb.joints()).filter(|k| !prescribed[*k]));
    let f = s.free.len();
    for (a, &k) in s.free.iter().enumerate() {
        let mut col = [0.0; 6];
        for (r, c) in col.iter_mut().enumerate() {
            *c = s.mass[r * d + 6 + k];
        }
        s.y[a] = a_inv(&col);
    }
    let rb = [s.rhs[0], s.rhs[1], s.rhs[2], s.rhs[3], s.rhs[4], s.rhs[5]];
    let z = a_inv(&rb);
    for (a, &k) in s.free.iter().enumerate() {
        let mut t = s.rhs[6 + k];
        for r in 0..6 {
            t -= s.mass[r * d + 6 + k] * z[r];
        }
        s.dd[a] = t;
        for (b, &l) in s.free.iter().enumerate() {
            let mut v = s.mass[(6 + k) * d + 6 + l];
            for r in 0..6 {
                v -= s.mass[r * d + 6 + k] * s.y[b][r];
            }
            s.sys[a * f + b] = v;
        }
    }
    if !cholesky_solve(&mut s.sys[..f * f], &mut s.dd[..f], f) {
        return false;
    }
    let mut base = z;
    for (a, &k) in s.free.iter().enumerate() {
        let qdd = s.dd[a];
        s.rhs[6 + k] = qdd;
        for r in 0..6 {
            base[r] -= s.y[a][r] * qdd;
        }
    }
    s.rhs[..6].copy_from_slice(&base);
    true
}

/// The old `Multibody::velocity_jump`.
pub(super) fn velocity_jump(
    mb: &Multibody,
    s: &mut RefScratch,
    prescribed: &[bool],
    jump: &[f64],
    dq: &mut [f64],
) -> bool {
    let d = mb.dofs();
    crba(mb, s);
    for r in 0..d {
        let mut rhs = 0.0;
        for k in (0..mb.joints()).filter(|k| prescribed[*k]) {
            rhs -= s.mass[r * d + 6 + k] * jump[k];
        }
        s.rhs[r] = rhs;
    }
    if !solve_free(mb, s, prescribed) {
        return false;
    }
    for r in 0..6 {
        dq[r] += s.rhs[r];
    }
    for k in 0..mb.joints() {
        if !prescribed[k] {
            dq[6 + k] += s.rhs[6 + k];
        }
    }
    true
}

/// The old `multibody::cholesky_solve`.
pub(super) fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    fn dot(x: &[f64], y: &[f64]) -> f64 {
        x.iter().zip(y).map(|(p, q)| p * q).sum()
    }
    for j in 0..n {
        let (done, rest) = a.split_at_mut(j * n);
        let row_j = &mut rest[..n];
        for k in 0..j {
            let row_k = &done[k * n..k * n + n];
            row_j[k] = (row_j[k] - dot(&row_j[..k], &row_k[..k])) * row_k[k];
        }
        let diag = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if !(diag > 0.0) {
            return false;
        }
        row_j[j] = 1.0 / diag.sqrt();
    }
    for i in 0..n {
        let row = &a[i * n..i * n + n];
        b[i] = (b[i] - dot(&row[..i], &b[..i])) * row[i];
    }
    for i in (0..n).rev() {
        let mut v = b[i];
        for k in i + 1..n {
            v -= a[k * n + i] * b[k];
        }
        b[i] = v * a[i * n + i];
    }
    true
}

impl SimModel {
    /// The old `SimModel::kinematics`, into the reference scratch.
    pub(super) fn kinematics_ref(&self, x: &[f64], l: &Layout, kin: &mut Kinematics) {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            x[Layout::Q],
            x[Layout::Q + 1],
            x[Layout::Q + 2],
            x[Layout::Q + 3],
        ));
        let r = q.to_rotation_matrix().into_inner();
        let p = Vector3::new(x[0], x[1], x[2]);
        let v = Motion::new(
            Vector3::new(x[Layout::W], x[Layout::W + 1], x[Layout::W + 2]),
            Vector3::new(x[Layout::V], x[Layout::V + 1], x[Layout::V + 2]),
        );
        kinematics(
            &self.mb,
            &r,
            &p,
            &v,
            &x[Layout::TH..Layout::TH + l.n],
            &x[l.dth()..l.dth() + l.n],
            kin,
        );
    }

    /// The old `SimModel::point_state`.
    fn point_state_ref(kin: &Kinematics, cp: &ContactPoint) -> (Vector3<f64>, Vector3<f64>) {
        let r = &kin.world_from_body[cp.body];
        let v = &kin.v[cp.body];
        (
            kin.origin_in_world[cp.body] + r * cp.point,
            r * (v.v + v.w.cross(&cp.point)),
        )
    }

    /// The old `SimModel::derivative`.
    #[allow(clippy::too_many_arguments)]
    fn derivative_ref(
        &mut self,
        rs: &mut RefScratch,
        l: &Layout,
        cmd: &Commands,
        faults: &Faults,
        stuck_speed: f64,
        dt: f64,
        x: &[f64],
        dx: &mut [f64],
    ) {
        self.kinematics_ref(x, l, &mut rs.kin);
        let realistic = self.kind == ModelKind::Realistic;
        let powered = !faults.battery_cut;
        for f in self.f_ext.iter_mut() {
            *f = Force::ZERO;
        }
        match cmd.base {
            BaseInput::Wrench => {
                let u_t = cmd.u_t + cmd.u_t_slope * dt;
                let u_r = cmd.u_r + cmd.u_r_slope * dt;
                self.f_ext[0] += Force::at_point(Vector3::new(0.0, 0.0, -u_t), &self.d_g);
                self.f_ext[0].n += u_r;
                for i in 0..l.r {
                    dx[l.rotor() + i] = 0.0;
                }
            }
            BaseInput::RotorSpeeds => {
                for i in 0..l.r {
                    let w = x[l.rotor() + i];
                    let thrust = self.k_f * w * w;
                    let mut f =
                        Force::at_point(Vector3::new(0.0, 0.0, -thrust), &self.rotor_positions[i]);
                    f.n.z -= self.spins[i] * self.drag_ratio * thrust;
                    self.f_ext[0] += f;
                    dx[l.rotor() + i] = if faults.stuck_rotor == Some(i) {
                        (stuck_speed - w) / self.rotor_time_constant
                    } else if realistic && !self.without.rotor_lag {
                        let target = if powered { cmd.rotor_speed[i] } else { 0.0 };
                        (target.clamp(0.0, self.rotor_speed_max) - w) / self.rotor_time_constant
                    } else {
                        0.0
                    };
                }
            }
        }
        for cp in &self.contacts {
            let (pos, vel) = Self::point_state_ref(&rs.kin, cp);
            if pos.z <= 0.0 {
                continue;
            }
            let normal = (contact::STIFFNESS * pos.z + contact::DAMPING * vel.z).max(0.0);
            let slip = Vector3::new(vel.x, vel.y, 0.0);
            let speed = slip.norm();
            let friction = if speed > 0.0 {
                -slip * (contact::FRICTION * normal / speed.max(contact::SLIP_SPEED))
            } else {
                Vector3::zeros()
            };
            let f_world = Vector3::new(friction.x, friction.y, -normal);
            let r = &rs.kin.world_from_body[cp.body];
            self.f_ext[cp.body] += Force::at_point(r.transpose() * f_world, &cp.point);
        }
        let n = l.n;
        let dth = &x[l.dth()..l.dth() + n];
        match cmd.joints {
            JointInput::JointTorques => {
                for k in 0..n {
                    self.tau[k] = cmd.joint[k] + cmd.joint_slope[k] * dt;
                    dx[l.integ() + k] = 0.0;
                    dx[l.vref() + k] = 0.0;
                }
            }
            JointInput::Motors => {
                let mut prev_rate = 0.0;
                for k in 0..n {
                    let s = self.servos[k];
                    let prev = if s.first { 0.0 } else { prev_rate };
                    let dphi = s.transmission.motor_from_joint(prev, dth[k]);
                    prev_rate = dth[k];
                    let alive = powered && faults.stalled_joint != Some(k);
                    let mut m = 0.0;
                    let mut di = 0.0;
                    let mut dv = 0.0;
                    if alive && !self.prescribed[k] {
                        match s.kind {
                            ActuatorKind::Torque => {
                                m = cmd.joint[k].clamp(-s.torque_limit, s.torque_limit);
                            }
                            ActuatorKind::Velocity => {
                                let target =
                                    cmd.joint[k].clamp(-s.velocity_limit, s.velocity_limit);
                                let v_ref = x[l.vref() + k];
                                dv = (target - v_ref) / self.servo_time_constant;
                                let e = v_ref - dphi;
                                let raw = s.k_p * e + s.k_i * x[l.integ() + k];
                                let avail = |dir: f64| {
                                    s.torque_limit
                                        * (1.0 - dir * dphi / s.velocity_limit).clamp(0.0, 1.0)
                                };
                                m = raw.clamp(-avail(-1.0), avail(1.0));
                                di = if m == raw { e } else { 0.0 };
                            }
                        }
                    } else {
                        dv = -x[l.vref() + k] / self.servo_time_constant;
                    }
                    dx[l.vref() + k] = dv;
                    self.motor_torque[k] = m;
                    dx[l.integ() + k] = di;
                }
                self.transmissions
                    .joint_torque_from_motor(&self.motor_torque, &mut self.tau);
            }
        }
        let r0 = rs.kin.world_from_body[0];
        let g_base = r0.transpose() * Vector3::new(0.0, 0.0, self.gravity);
        let motors = cmd.joints == JointInput::Motors;
        for k in 0..n {
            self.prescribed[k] = motors && self.ideal_velocity[k];
            self.ddq[6 + k] = 0.0;
        }
        let ok = forward(
            &self.mb,
            rs,
            &g_base,
            &self.tau,
            &self.f_ext,
            &self.prescribed,
            &mut self.ddq,
        );
        if !ok {
            dx.iter_mut().for_each(|v| *v = 0.0);
            return;
        }
        let v_b = Vector3::new(x[Layout::V], x[Layout::V + 1], x[Layout::V + 2]);
        let p_dot = r0 * v_b;
        dx[..3].copy_from_slice(p_dot.as_slice());
        let (qw, qx, qy, qz) = (
            x[Layout::Q],
            x[Layout::Q + 1],
            x[Layout::Q + 2],
            x[Layout::Q + 3],
        );
        let (wx, wy, wz) = (x[Layout::W], x[Layout::W + 1], x[Layout::W + 2]);
        dx[Layout::Q] = 0.5 * (-qx * wx - qy * wy - qz * wz);
        dx[Layout::Q + 1] = 0.5 * (qw * wx + qy * wz - qz * wy);
        dx[Layout::Q + 2] = 0.5 * (qw * wy + qz * wx - qx * wz);
        dx[Layout::Q + 3] = 0.5 * (qw * wz + qx * wy - qy * wx);
        dx[Layout::W..Layout::W + 3].copy_from_slice(&self.ddq[..3]);
        dx[Layout::V..Layout::V + 3].copy_from_slice(&self.ddq[3..6]);
        for k in 0..n {
            dx[Layout::TH + k] = dth[k];
            dx[l.dth() + k] = self.ddq[6 + k];
        }
    }
}

impl Sim {
    /// The old `Sim::step`, on the reference algorithms and scratch.
    pub(super) fn step_ref(&mut self, rs: &mut RefScratch) {
        let h = self.h;
        let len = self.layout.len();
        let t = self.t;
        let stages = [(0.0, 0usize), (0.5, 0), (0.5, 1), (1.0, 2)];
        for (s, &(c, from)) in stages.iter().enumerate() {
            for i in 0..len {
                self.xt[i] = if s == 0 {
                    self.x[i]
                } else {
                    self.x[i] + c * h * self.k[from][i]
                };
            }
            let (_, tail) = self.k.split_at_mut(s);
            self.plant.derivative_ref(
                rs,
                &self.layout,
                &self.cmd,
                &self.faults,
                self.stuck_speed,
                c * h,
                &self.xt,
                &mut tail[0],
            );
        }
        for i in 0..len {
            self.x[i] +=
                h / 6.0 * (self.k[0][i] + 2.0 * self.k[1][i] + 2.0 * self.k[2][i] + self.k[3][i]);
        }
        let q = &mut self.x[Layout::Q..Layout::Q + 4];
        let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if norm > 0.0 {
            q.iter_mut().for_each(|v| *v /= norm);
        }
        self.t = t + h;
        let c = &mut self.cmd;
        c.u_t += c.u_t_slope * h;
        c.u_r += c.u_r_slope * h;
        for (v, s) in c.joint.iter_mut().zip(&c.joint_slope) {
            *v += s * h;
        }
        if self.faults.battery_cut {
            self.battery_voltage = 0.0;
        }
        self.update_contacts_ref(rs, true);
        self.observe_ref(rs);
    }

    /// The old `Sim::update_contacts`.
    fn update_contacts_ref(&mut self, rs: &mut RefScratch, report: bool) {
        let x = std::mem::take(&mut self.x);
        self.plant.kinematics_ref(&x, &self.layout, &mut rs.kin);
        self.x = x;
        let feet_down = |s: &Sim| {
            s.in_contact
                .iter()
                .zip(&s.plant.contacts)
                .any(|(c, p)| *c && p.kind == ContactKind::Foot)
        };
        let was_on_ground = feet_down(self);
        for i in 0..self.plant.contacts.len() {
            let cp = self.plant.contacts[i];
            let (pos, vel) = SimModel::point_state_ref(&rs.kin, &cp);
            let touching = pos.z > 0.0;
            if report && touching && !self.in_contact[i] {
                let speed = vel.z.max(0.0);
                let e = if cp.kind == ContactKind::LinkEnd {
                    SimEvent::ArmStrike {
                        t: self.t,
                        link: cp.index,
                        speed,
                    }
                } else if cp.kind == ContactKind::Rotor {
                    SimEvent::Crash {
                        t: self.t,
                        rotor: cp.index,
                        speed,
                    }
                } else if speed > contact::HARD_LANDING_SPEED {
                    SimEvent::HardLanding {
                        t: self.t,
                        foot: cp.index,
                        speed,
                    }
                } else {
                    SimEvent::Touchdown {
                        t: self.t,
                        foot: cp.index,
                        speed,
                    }
                };
                self.push_event(e);
            }
            self.in_contact[i] = touching;
        }
        let on_ground = feet_down(self);
        if report && was_on_ground && !on_ground {
            self.push_event(SimEvent::LiftOff { t: self.t });
        }
    }

    /// The old `Sim::observe`.
    fn observe_ref(&mut self, rs: &RefScratch) {
        let l = self.layout;
        let x = &self.x;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            x[Layout::Q],
            x[Layout::Q + 1],
            x[Layout::Q + 2],
            x[Layout::Q + 3],
        ));
        let v_body = Vector3::new(x[Layout::V], x[Layout::V + 1], x[Layout::V + 2]);
        let tr = &mut self.truth;
        tr.t = self.t;
        tr.p0_in_world = Vector3::new(x[0], x[1], x[2]);
        tr.world_from_body = q;
        tr.v0_in_world = q * v_body;
        tr.omega_in_body = Vector3::new(x[Layout::W], x[Layout::W + 1], x[Layout::W + 2]);
        tr.theta.copy_from_slice(&x[Layout::TH..Layout::TH + l.n]);
        tr.dtheta.copy_from_slice(&x[l.dth()..l.dth() + l.n]);
        tr.rotor_speed
            .copy_from_slice(&x[l.rotor()..l.rotor() + l.r]);
        let kin = &rs.kin;
        for k in 0..l.n {
            let b = &self.plant.mb.bodies[k + 1];
            tr.link_ends[k] = kin.origin_in_world[k + 1] + kin.world_from_body[k + 1] * b.tip;
        }
        self.ring_head = (self.ring_head + 1) % self.ring.len();
        let realistic = self.config.model == ModelKind::Realistic;
        {
            let m = &mut self.ring[self.ring_head];
            m.stamp = tr.t;
            m.available = true;
            m.p0_in_world = tr.p0_in_world;
            m.world_from_body = tr.world_from_body;
            m.v0_in_world = tr.v0_in_world;
            m.omega_in_body = tr.omega_in_body;
            m.rotor_speed.copy_from_slice(&tr.rotor_speed);
            m.contacts.copy_from_slice(&self.in_contact);
            m.battery_voltage = self.battery_voltage;
            let t = &self.plant.transmissions;
            t.motor_from_joint(&tr.theta, &mut m.motor_angle);
            t.motor_from_joint(&tr.dtheta, &mut m.motor_velocity);
            if realistic && !self.config.without.encoders {
                let tick = std::f64::consts::TAU / realistic::ENCODER_TICKS;
                for phi in m.motor_angle.iter_mut() {
                    *phi = (*phi / tick).round() * tick;
                }
                for dphi in m.motor_velocity.iter_mut() {
                    *dphi = (*dphi / realistic::VELOCITY_UNIT).round() * realistic::VELOCITY_UNIT;
                }
            }
            t.joint_from_motor(&m.motor_angle, &mut m.theta);
            t.joint_from_motor(&m.motor_velocity, &mut m.dtheta);
        }
        if self.faults.state_drop {
            self.measurement.available = false;
            return;
        }
        if self.faults.state_freeze {
            return;
        }
        let len = self.ring.len();
        let src = &self.ring[(self.ring_head + len - self.latency_steps % len) % len];
        let m = &mut self.measurement;
        m.stamp = src.stamp;
        m.available = true;
        m.p0_in_world = src.p0_in_world;
        m.world_from_body = src.world_from_body;
        m.v0_in_world = src.v0_in_world;
        m.omega_in_body = src.omega_in_body;
        m.theta.copy_from_slice(&src.theta);
        m.dtheta.copy_from_slice(&src.dtheta);
        m.motor_angle.copy_from_slice(&src.motor_angle);
        m.motor_velocity.copy_from_slice(&src.motor_velocity);
        m.rotor_speed.copy_from_slice(&src.rotor_speed);
        m.contacts.copy_from_slice(&src.contacts);
        m.battery_voltage = src.battery_voltage;
        if realistic && !self.config.without.noise {
            let r = &mut self.rng;
            let k = self.config.sizes.noise_scale();
            let mut noise = |s: f64| {
                let s = s * k;
                Vector3::new(r.gauss() * s, r.gauss() * s, r.gauss() * s)
            };
            m.p0_in_world += noise(realistic::NOISE_POSITION);
            m.v0_in_world += noise(realistic::NOISE_VELOCITY);
            m.omega_in_body += noise(realistic::NOISE_RATE);
            let tilt = noise(realistic::NOISE_ATTITUDE);
            m.world_from_body *= UnitQuaternion::from_scaled_axis(tilt);
        }
    }
}
