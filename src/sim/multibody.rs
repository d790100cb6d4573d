//! The aerial manipulator as a floating-base multibody: RNEA, CRBA and forward dynamics by
//! Cholesky, all in body coordinates (Featherstone, RBDA ch. 5–6).
//!
//! Body 0 is the VTOL base (6 DoF). Every other body is a link on a revolute joint about its
//! parent's y axis. Generalized velocities are `[ω_b (3), v_b (3), θ̇ (n)]`: the base's spatial
//! velocity in its own frame, then the relative joint rates.

use super::spatial::{skew_mul, skew_skew, Force, Inertia, Motion, Xform};
use nalgebra::{Matrix3, Vector3};

/// One body of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// Parent body (the base has none).
    pub parent: Option<usize>,
    /// The joint's position in the parent frame [m] (its axis is the parent's y).
    pub joint_in_parent: Vector3<f64>,
    /// Spatial inertia in the body's own frame (origin at its joint).
    pub inertia: Inertia,
    /// The body's distal point (next joint or tip) in its own frame [m].
    pub tip: Vector3<f64>,
}

/// The tree: constant after construction.
#[derive(Debug, Clone, PartialEq)]
pub struct Multibody {
    pub bodies: Vec<Body>,
}

/// Per-body kinematics, recomputed for each state.
#[derive(Debug, Clone)]
pub struct Kinematics {
    /// Parent → body transform.
    pub x: Vec<Xform>,
    /// World orientation and origin of each body.
    pub world_from_body: Vec<Matrix3<f64>>,
    pub origin_in_world: Vec<Vector3<f64>>,
    /// Spatial velocity in body coordinates.
    pub v: Vec<Motion>,
    /// Joint rates θ̇ (copied from the state).
    pub dtheta: Vec<f64>,
}

/// Preallocated scratch for the algorithms.
#[derive(Debug, Clone)]
pub struct Scratch {
    pub kin: Kinematics,
    a: Vec<Motion>,
    f: Vec<Force>,
    composite: Vec<Inertia>,
    /// Mass matrix, row-major dofs × dofs (filled by [`Multibody::crba`]; the forward dynamics
    /// use its blocks below instead).
    pub mass: Vec<f64>,
    /// Bias forces C(q, q̇) incl. gravity and external forces.
    pub bias: Vec<f64>,
    /// The mass matrix's base–joint block: entry k is column 6 + k's base rows, M[0..6][6 + k].
    b: Vec<[f64; 6]>,
    /// The joint block M[6..][6..], row-major joints × joints.
    dj: Vec<f64>,
    sys: Vec<f64>,
    rhs: Vec<f64>,
    dd: Vec<f64>,
    free: Vec<usize>,
    /// A⁻¹ B, 6 × (free joints), column-major.
    y: Vec<[f64; 6]>,
}

impl Multibody {
    pub fn dofs(&self) -> usize {
        6 + self.bodies.len() - 1
    }
    pub fn joints(&self) -> usize {
        self.bodies.len() - 1
    }

    pub fn scratch(&self) -> Scratch {
        let nb = self.bodies.len();
        let d = self.dofs();
        Scratch {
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
            b: vec![[0.0; 6]; nb - 1],
            dj: vec![0.0; (nb - 1) * (nb - 1)],
            sys: vec![0.0; d * d],
            rhs: vec![0.0; d],
            free: Vec::with_capacity(d),
            y: vec![[0.0; 6]; nb - 1],
        }
    }

    /// Positions, orientations and velocities of every body.
    #[inline(always)]
    pub fn kinematics(
        &self,
        world_from_base: &Matrix3<f64>,
        base_in_world: &Vector3<f64>,
        base_velocity: &Motion,
        theta: &[f64],
        dtheta: &[f64],
        kin: &mut Kinematics,
    ) {
        // Every per-body slice exactly nb long (per-joint nb − 1), so that indexing by the body
        // needs no checks; only the parent's index is checked.
        let nb = self.bodies.len();
        let (bodies, theta, dtheta) = (&self.bodies[..nb], &theta[..nb - 1], &dtheta[..nb - 1]);
        let world_from_body = &mut kin.world_from_body[..nb];
        let origin_in_world = &mut kin.origin_in_world[..nb];
        let (v, xs) = (&mut kin.v[..nb], &mut kin.x[..nb]);
        world_from_body[0] = *world_from_base;
        origin_in_world[0] = *base_in_world;
        v[0] = *base_velocity;
        for i in 1..nb {
            let b = &bodies[i];
            let p = b.parent.unwrap_or(0);
            let x = Xform::revolute_y(theta[i - 1], b.joint_in_parent);
            let r_p = world_from_body[p];
            // R_i = R_p R_y(θ), by the planar product (bit-equal to the full one).
            world_from_body[i] = x.right_of(&r_p);
            origin_in_world[i] = origin_in_world[p] + r_p * b.joint_in_parent;
            v[i] = x.motion_to_child(&v[p]) + joint_motion(dtheta[i - 1]);
            xs[i] = x;
        }
        kin.dtheta.copy_from_slice(dtheta);
    }

    /// Inverse dynamics (RNEA): generalized forces `tau` (dofs) that give the generalized
    /// accelerations `[a_b; θ̈]` against gravity `g_in_base` and external forces `f_ext` (one per
    /// body, body coordinates). Needs [`Multibody::kinematics`] first.
    #[inline(always)]
    pub fn rnea(
        &self,
        s: &mut Scratch,
        g_in_base: &Vector3<f64>,
        base_accel: &Motion,
        ddtheta: &[f64],
        f_ext: &[Force],
        tau: &mut [f64],
    ) {
        let kin = &s.kin;
        // Every per-body slice exactly nb long (per-joint nb − 1): no checks but the parent's.
        let nb = self.bodies.len();
        let (bodies, f_ext, ddtheta) = (&self.bodies[..nb], &f_ext[..nb], &ddtheta[..nb - 1]);
        let (xs, v, dtheta) = (&kin.x[..nb], &kin.v[..nb], &kin.dtheta[..nb - 1]);
        let (a, f) = (&mut s.a[..nb], &mut s.f[..nb]);
        let tau_joints = &mut tau[6..6 + nb - 1];
        // Gravity as a fictitious upward acceleration of the base (RBDA §5.3).
        a[0] = Motion::new(base_accel.w, base_accel.v - g_in_base);
        for i in 0..nb {
            if i > 0 {
                let p = bodies[i].parent.unwrap_or(0);
                // a_i = X_i a_p + S q̈_i + v_i ×m S q̇_i (RBDA eq. 5.7 with the joint's S = e_ωy).
                a[i] = (xs[i].motion_to_child(&a[p]) + joint_motion(ddtheta[i - 1]))
                    .add_cross_joint(&v[i], dtheta[i - 1]);
            }
            // f_i = I_i a_i + v_i ×f I_i v_i − f_ext,i (RBDA eq. 5.9).
            let inertia = &bodies[i].inertia;
            f[i] =
                inertia.mul_motion(&a[i]) + v[i].cross_force(&inertia.mul_motion(&v[i])) - f_ext[i];
        }
        for i in (1..nb).rev() {
            tau_joints[i - 1] = f[i].n.y;
            let p = bodies[i].parent.unwrap_or(0);
            let up = xs[i].force_to_parent(&f[i]);
            f[p] += up;
        }
        let f0 = f[0];
        tau[..3].copy_from_slice(f0.n.as_slice());
        tau[3..6].copy_from_slice(f0.f.as_slice());
    }

    /// The composite inertias (CRBA's backward pass, RBDA §6.2) and from them the mass matrix's
    /// joint columns, into `s.composite`, `s.b` and `s.dj`; the base block is `s.composite[0]`
    /// itself, `[[I_o, [h]×], [−[h]×, m 1]]`. Needs [`Multibody::kinematics`] first.
    #[inline(always)]
    fn composite_blocks(&self, s: &mut Scratch) {
        let nb = self.bodies.len();
        let n = nb - 1;
        // Every per-body slice exactly nb long: no checks but the parents'.
        let (bodies, xs) = (&self.bodies[..nb], &s.kin.x[..nb]);
        let composite = &mut s.composite[..nb];
        let (b_cols, dj) = (&mut s.b[..n], &mut s.dj[..n * n]);
        for (c, b) in composite.iter_mut().zip(bodies) {
            *c = b.inertia;
        }
        for i in (1..nb).rev() {
            let p = bodies[i].parent.unwrap_or(0);
            let up = composite[i].to_parent(&xs[i]);
            composite[p] += up;
        }
        // Bodies on different branches do not couple: their entries stay 0.
        dj.iter_mut().for_each(|v| *v = 0.0);
        for i in 1..nb {
            let di = i - 1;
            // F = I^c_i S_i, carried to each ancestor j: M_ji = S_jᵀ F (RBDA Table 6.2).
            let mut f = composite[i].mul_motion(&joint_motion(1.0));
            dj[di * n + di] = f.n.y;
            let mut j = i;
            while let Some(p) = bodies[j].parent {
                f = xs[j].force_to_parent(&f);
                j = p;
                if j == 0 {
                    b_cols[di] = [f.n.x, f.n.y, f.n.z, f.f.x, f.f.y, f.f.z];
                    break;
                }
                let ancestor = j - 1;
                dj[ancestor * n + di] = f.n.y;
                dj[di * n + ancestor] = f.n.y;
            }
        }
    }

    /// The joint-space mass matrix by the composite-rigid-body algorithm, into `s.mass`.
    pub fn crba(&self, s: &mut Scratch) {
        self.composite_blocks(s);
        let d = self.dofs();
        let n = self.joints();
        let m = &mut s.mass;
        m.iter_mut().for_each(|v| *v = 0.0);
        // Base block: [[I_o, [h]×], [−[h]×, m 1]].
        let c0 = &s.composite[0];
        let hx = super::spatial::skew(&c0.h);
        for r in 0..3 {
            for c in 0..3 {
                m[r * d + c] = c0.i_o[(r, c)];
                m[r * d + 3 + c] = hx[(r, c)];
                m[(3 + r) * d + c] = -hx[(r, c)];
            }
            m[(3 + r) * d + 3 + r] = c0.m;
        }
        for k in 0..n {
            for (r, v) in s.b[k].iter().enumerate() {
                m[r * d + 6 + k] = *v;
                m[(6 + k) * d + r] = *v;
            }
            for l in 0..n {
                m[(6 + k) * d + 6 + l] = s.dj[k * n + l];
            }
        }
    }

    /// Forward dynamics: generalized accelerations `ddq` from joint forces `tau_joint` and
    /// external forces, with the joints flagged in `prescribed` held at the accelerations
    /// already in `ddq` (hybrid dynamics). Needs [`Multibody::kinematics`] first.
    /// Returns false when the mass matrix is not positive definite (never for valid bodies).
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        s: &mut Scratch,
        g_in_base: &Vector3<f64>,
        tau_joint: &[f64],
        f_ext: &[Force],
        prescribed: &[bool],
        ddq: &mut [f64],
    ) -> bool {
        let (d, n) = (self.dofs(), self.joints());
        let zero = Motion::ZERO;
        let (prescribed, tau_joint) = (&prescribed[..n], &tau_joint[..n]);
        let mut bias = std::mem::take(&mut s.bias);
        // Prescribed accelerations enter the bias: C' = RNEA with q̈_P and the rest zero.
        let mut dd = std::mem::take(&mut s.dd);
        for ((v, &p), &a) in dd[..n].iter_mut().zip(prescribed).zip(&ddq[6..6 + n]) {
            *v = if p { a } else { 0.0 };
        }
        self.rnea(s, g_in_base, &zero, &dd, f_ext, &mut bias);
        s.dd = dd;
        self.composite_blocks(s);
        // rhs = τ − C, the base's τ being 0.
        let (rhs, c) = (&mut s.rhs[..d], &bias[..d]);
        for r in 0..6 {
            rhs[r] = 0.0 - c[r];
        }
        for ((v, &c), &tau) in rhs[6..].iter_mut().zip(&c[6..]).zip(tau_joint) {
            *v = tau - c;
        }
        s.bias = bias;
        let ok = self.solve_free(s, prescribed);
        if ok {
            ddq[..6].copy_from_slice(&s.rhs[..6]);
            let free = ddq[6..6 + n]
                .iter_mut()
                .zip(&s.rhs[6..6 + n])
                .zip(prescribed);
            for ((v, &a), &p) in free {
                if !p {
                    *v = a;
                }
            }
        }
        ok
    }

    /// Solves `M_FF x_F = rhs_F` in place in `s.rhs` (dofs long; the prescribed joints' entries
    /// are ignored), with F the base and the free joints, using the mass matrix's blocks from
    /// [`Multibody::composite_blocks`].
    ///
    /// The base block A is the composite rigid-body inertia of the whole vehicle, so A⁻¹ is
    /// analytic (a 3×3 inverse about the CoM); the joints are eliminated by the Schur
    /// complement S = D − Bᵀ A⁻¹ B, only (free joints)² large. Cheaper than a dense Cholesky of
    /// M_FF, and exact.
    #[inline(always)]
    fn solve_free(&self, s: &mut Scratch, prescribed: &[bool]) -> bool {
        let n = self.joints();
        let c0 = s.composite[0];
        if !(c0.m > 0.0) {
            return false;
        }
        let (h, m) = (c0.h, c0.m);
        // I_c = I_o + H H / m with H = [h]× (the rotational inertia about the CoM).
        let hh = skew_skew(&h, &h);
        let mut i_c = c0.i_o;
        for r in 0..3 {
            for c in 0..3 {
                i_c[(r, c)] = c0.i_o[(r, c)] + hh[r][c] / m;
            }
        }
        let Some(i_c_inv) = i_c.try_inverse() else {
            return false;
        };
        // A⁻¹ [u; w] = [x; (w + H x)/m] with x = I_c⁻¹ (u − H w / m).
        let a_inv = |v: &[f64; 6]| -> [f64; 6] {
            let u = Vector3::new(v[0], v[1], v[2]);
            let w = Vector3::new(v[3], v[4], v[5]);
            let x = i_c_inv * (u - skew_mul(&h, &w) / m);
            let y = (w + skew_mul(&h, &x)) / m;
            [x.x, x.y, x.z, y.x, y.y, y.z]
        };
        s.free.clear();
        s.free
            .extend((0..self.joints()).filter(|k| !prescribed[*k]));
        let f = s.free.len();
        // Slices cut to their sizes, so that only the free joints' indices k are checked.
        let free = &s.free[..f];
        let (b_cols, dj, y) = (&s.b[..n], &s.dj[..n * n], &mut s.y[..f]);
        let (rhs, sys, dd) = (&mut s.rhs[..6 + n], &mut s.sys[..f * f], &mut s.dd[..f]);
        // Y = A⁻¹ B_F, z = A⁻¹ r_b.
        for (ya, &k) in y.iter_mut().zip(free) {
            *ya = a_inv(&b_cols[k]);
        }
        let z = a_inv(&[rhs[0], rhs[1], rhs[2], rhs[3], rhs[4], rhs[5]]);
        // S = D − Bᵀ Y and t = r_J − Bᵀ z.
        for (a, &k) in free.iter().enumerate() {
            let bk = &b_cols[k];
            let mut t = rhs[6 + k];
            for r in 0..6 {
                t -= bk[r] * z[r];
            }
            dd[a] = t;
            for (b, &l) in free.iter().enumerate() {
                let mut v = dj[k * n + l];
                let yb = &y[b];
                for r in 0..6 {
                    v -= bk[r] * yb[r];
                }
                sys[a * f + b] = v;
            }
        }
        if !cholesky_solve(sys, dd, f) {
            return false;
        }
        // q̈_F = S⁻¹ t, then the base's a = z − Y q̈_F.
        let mut base = z;
        for ((&k, &qdd), ya) in free.iter().zip(dd.iter()).zip(y.iter()) {
            rhs[6 + k] = qdd;
            for r in 0..6 {
                base[r] -= ya[r] * qdd;
            }
        }
        rhs[..6].copy_from_slice(&base);
        true
    }

    /// The momentum-conserving change of the free generalized velocities when the prescribed
    /// joint rates jump by `jump` (an impulse through the joints): `M_FF Δq̇_F = −M_FP Δq̇_P`.
    /// Adds Δq̇_F to `dq` (dofs). Needs [`Multibody::kinematics`] first.
    pub fn velocity_jump(
        &self,
        s: &mut Scratch,
        prescribed: &[bool],
        jump: &[f64],
        dq: &mut [f64],
    ) -> bool {
        let d = self.dofs();
        let n = self.joints();
        self.composite_blocks(s);
        for r in 0..d {
            let mut rhs = 0.0;
            for k in (0..n).filter(|k| prescribed[*k]) {
                // M[r][6 + k]: the base rows from the joint columns, the joint rows from D.
                let m_rk = if r < 6 {
                    s.b[k][r]
                } else {
                    s.dj[(r - 6) * n + k]
                };
                rhs -= m_rk * jump[k];
            }
            s.rhs[r] = rhs;
        }
        if !self.solve_free(s, prescribed) {
            return false;
        }
        for r in 0..6 {
            dq[r] += s.rhs[r];
        }
        for k in 0..self.joints() {
            if !prescribed[k] {
                dq[6 + k] += s.rhs[6 + k];
            }
        }
        true
    }

    /// Kinetic and potential energy [J] (gravity `g` along +z_W).
    pub fn energy(&self, kin: &Kinematics, g: f64) -> (f64, f64) {
        let mut kinetic = 0.0;
        let mut potential = 0.0;
        for (i, b) in self.bodies.iter().enumerate() {
            kinetic += b.inertia.kinetic_energy(&kin.v[i]);
            if b.inertia.m > 0.0 {
                let com =
                    kin.origin_in_world[i] + kin.world_from_body[i] * (b.inertia.h / b.inertia.m);
                potential -= b.inertia.m * g * com.z;
            }
        }
        (kinetic, potential)
    }

    /// Total linear momentum and angular momentum about the world origin, in world coordinates.
    pub fn momentum(&self, kin: &Kinematics) -> (Vector3<f64>, Vector3<f64>) {
        let mut lin = Vector3::zeros();
        let mut ang = Vector3::zeros();
        for (i, b) in self.bodies.iter().enumerate() {
            let h = b.inertia.mul_motion(&kin.v[i]);
            let r = &kin.world_from_body[i];
            let f = r * h.f;
            lin += f;
            ang += r * h.n + kin.origin_in_world[i].cross(&f);
        }
        (lin, ang)
    }
}

/// `S θ̇` for a joint about y.
#[inline]
fn joint_motion(rate: f64) -> Motion {
    Motion::new(Vector3::new(0.0, rate, 0.0), Vector3::zeros())
}

/// Solves `A x = b` in place for a symmetric positive-definite `A` (row-major n × n): `b`
/// becomes x. Returns false if A is not positive definite. Only the lower triangle is read; it
/// is overwritten with L (and the diagonal with 1/L_jj).
pub fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    #[inline]
    fn dot(x: &[f64], y: &[f64]) -> f64 {
        x.iter().zip(y).map(|(p, q)| p * q).sum()
    }
    // The vehicles' one or two free joints, unrolled: the loops below with the same operations
    // in the same order, `dot` of no terms being the empty sum and of one term `e + x y`.
    let e: f64 = std::iter::empty::<f64>().sum();
    match (n, a, b) {
        (1, [a0], [b0]) => {
            let diag = *a0 - e;
            if !(diag > 0.0) {
                return false;
            }
            *a0 = 1.0 / diag.sqrt();
            *b0 = (*b0 - e) * *a0;
            *b0 *= *a0;
            true
        }
        (2, [a0, _, a2, a3], [b0, b1]) => {
            let diag = *a0 - e;
            if !(diag > 0.0) {
                return false;
            }
            *a0 = 1.0 / diag.sqrt();
            // L_10, then the second diagonal (the upper triangle is never read).
            *a2 = (*a2 - e) * *a0;
            let diag = *a3 - (e + *a2 * *a2);
            if !(diag > 0.0) {
                return false;
            }
            *a3 = 1.0 / diag.sqrt();
            // L y = b, then Lᵀ x = y.
            *b0 = (*b0 - e) * *a0;
            *b1 = (*b1 - (e + *a2 * *b0)) * *a3;
            *b1 *= *a3;
            *b0 = (*b0 - *a2 * *b1) * *a0;
            true
        }
        (_, a, b) => cholesky_general(a, b, n, dot),
    }
}

/// [`cholesky_solve`]'s general case.
fn cholesky_general(
    a: &mut [f64],
    b: &mut [f64],
    n: usize,
    dot: fn(&[f64], &[f64]) -> f64,
) -> bool {
    for j in 0..n {
        let (done, rest) = a.split_at_mut(j * n);
        let row_j = &mut rest[..n];
        // L_jk for k < j, then the diagonal.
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
    // L y = b, then Lᵀ x = y.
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
