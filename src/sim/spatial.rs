//! Spatial vector algebra (Featherstone, "Rigid Body Dynamics Algorithms", ch. 2), in body
//! coordinates. Motion vectors are `[ω; v]`, force vectors `[n; f]`, both about the frame origin.

use nalgebra::{Matrix3, Vector3};
use std::ops::{Add, AddAssign, Sub};

/// A spatial motion vector: angular velocity ω and the linear velocity v of the frame origin.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    pub w: Vector3<f64>,
    pub v: Vector3<f64>,
}

/// A spatial force: moment n about the frame origin and force f.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Force {
    pub n: Vector3<f64>,
    pub f: Vector3<f64>,
}

impl Motion {
    pub const ZERO: Motion = Motion {
        w: Vector3::new(0.0, 0.0, 0.0),
        v: Vector3::new(0.0, 0.0, 0.0),
    };
    pub fn new(w: Vector3<f64>, v: Vector3<f64>) -> Self {
        Self { w, v }
    }
    /// `self ×m m` (RBDA eq. 2.31).
    #[inline]
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion {
            w: self.w.cross(&m.w),
            v: self.w.cross(&m.v) + self.v.cross(&m.w),
        }
    }
    /// `self ×f f` (RBDA eq. 2.32).
    #[inline]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            n: self.w.cross(&f.n) + self.v.cross(&f.f),
            f: self.w.cross(&f.f),
        }
    }
    pub fn scale(&self, a: f64) -> Motion {
        Motion {
            w: self.w * a,
            v: self.v * a,
        }
    }
    /// Power `self · f`.
    pub fn dot(&self, f: &Force) -> f64 {
        self.w.dot(&f.n) + self.v.dot(&f.f)
    }
    /// `self + v ×m (S q̇)` for a joint about y (S q̇ = [0, q̇, 0; 0]): the same to the bit as
    /// `self + v.cross_motion(&Motion::new((0, q̇, 0), 0))` for finite values. That cross product
    /// is `[ω × e_y q̇; v × e_y q̇] = [(−ω_z q̇, 0, ω_x q̇); (−v_z q̇, 0, v_x q̇)]`; its y entries and
    /// the other terms are exact zero products, left out.
    #[inline]
    pub fn add_cross_joint(&self, v: &Motion, qd: f64) -> Motion {
        Motion {
            w: Vector3::new(self.w.x - v.w.z * qd, self.w.y, self.w.z + v.w.x * qd),
            v: Vector3::new(self.v.x - v.v.z * qd, self.v.y, self.v.z + v.v.x * qd),
        }
    }
}

impl Force {
    pub const ZERO: Force = Force {
        n: Vector3::new(0.0, 0.0, 0.0),
        f: Vector3::new(0.0, 0.0, 0.0),
    };
    /// A pure force `f` applied at the point `at` (body coordinates).
    #[inline]
    pub fn at_point(f: Vector3<f64>, at: &Vector3<f64>) -> Force {
        Force { n: at.cross(&f), f }
    }
}

impl Add for Motion {
    type Output = Motion;
    fn add(self, o: Motion) -> Motion {
        Motion {
            w: self.w + o.w,
            v: self.v + o.v,
        }
    }
}
impl Add for Force {
    type Output = Force;
    fn add(self, o: Force) -> Force {
        Force {
            n: self.n + o.n,
            f: self.f + o.f,
        }
    }
}
impl Sub for Force {
    type Output = Force;
    fn sub(self, o: Force) -> Force {
        Force {
            n: self.n - o.n,
            f: self.f - o.f,
        }
    }
}
impl AddAssign for Force {
    fn add_assign(&mut self, o: Force) {
        self.n += o.n;
        self.f += o.f;
    }
}

/// A Plücker transform from a parent frame to a child frame across a revolute joint about y:
/// the child sits at `r` (parent coordinates) with orientation `parent_from_child = R_y(θ)`,
/// stored as (cos θ, sin θ) so that applying it costs a planar rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Xform {
    pub cos: f64,
    pub sin: f64,
    pub r: Vector3<f64>,
}

impl Xform {
    pub fn identity() -> Self {
        Self {
            cos: 1.0,
            sin: 0.0,
            r: Vector3::zeros(),
        }
    }
    /// A joint at `r` turned by `theta` about y.
    pub fn revolute_y(theta: f64, r: Vector3<f64>) -> Self {
        let (sin, cos) = theta.sin_cos();
        Self { cos, sin, r }
    }
    /// `R_y(θ) v`.
    #[inline]
    pub fn rotate(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.cos * v.x + self.sin * v.z,
            v.y,
            -self.sin * v.x + self.cos * v.z,
        )
    }
    /// `R_y(θ)ᵀ v`.
    #[inline]
    pub fn unrotate(&self, v: &Vector3<f64>) -> Vector3<f64> {
        Vector3::new(
            self.cos * v.x - self.sin * v.z,
            v.y,
            self.sin * v.x + self.cos * v.z,
        )
    }
    /// parent_from_child as a matrix.
    pub fn parent_from_child(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.cos, 0.0, self.sin, 0.0, 1.0, 0.0, -self.sin, 0.0, self.cos,
        )
    }
    /// `a · parent_from_child` for any `a` (e.g. world_from_parent → world_from_child), the same
    /// to the bit as the full product `a * self.parent_from_child()` for finite values: nalgebra
    /// sums entry (i, j) as `(a_i0 P_0j + a_i1 P_1j) + a_i2 P_2j`; only the exact `a · 0` terms
    /// of R_y(θ)'s zeros are left out (and `a · 1`), the others keep that order.
    #[inline]
    pub fn right_of(&self, a: &Matrix3<f64>) -> Matrix3<f64> {
        let (c, s) = (self.cos, self.sin);
        let mut out = *a;
        for i in 0..3 {
            // Column 0 of P is (c, 0, −s), column 2 is (s, 0, c); column 1 is e_y.
            out[(i, 0)] = a[(i, 0)] * c + a[(i, 2)] * -s;
            out[(i, 2)] = a[(i, 0)] * s + a[(i, 2)] * c;
        }
        out
    }
    /// Motion from parent to child coordinates: `ω_c = Eω`, `v_c = E(v − r × ω)`, E = Pᵀ.
    #[inline]
    pub fn motion_to_child(&self, m: &Motion) -> Motion {
        Motion {
            w: self.unrotate(&m.w),
            v: self.unrotate(&(m.v - self.r.cross(&m.w))),
        }
    }
    /// Force from child to parent coordinates (Xᵀ f): `f_p = P f`, `n_p = P n + r × f_p`.
    #[inline]
    pub fn force_to_parent(&self, f: &Force) -> Force {
        let fp = self.rotate(&f.f);
        Force {
            n: self.rotate(&f.n) + self.r.cross(&fp),
            f: fp,
        }
    }
}

/// A rigid-body spatial inertia about the frame origin: mass m, first moment h = m c, and the
/// rotational inertia I_o about the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertia {
    pub m: f64,
    pub h: Vector3<f64>,
    pub i_o: Matrix3<f64>,
}

/// `[a]×`, the cross-product matrix.
#[inline]
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// `[a]× [b]×` (rows), the same to the bit as `skew(a) * skew(b)` for finite values: with
/// `[a]× = [[0, −a_z, a_y], [a_z, 0, −a_x], [−a_y, a_x, 0]]`, the inner index k = i and k = j
/// meet a zero diagonal, which leaves two terms on the diagonal and one off it, summed in the
/// order of k as nalgebra does; only those exact zero products are left out.
#[inline]
pub fn skew_skew(a: &Vector3<f64>, b: &Vector3<f64>) -> [[f64; 3]; 3] {
    let (ax, ay, az) = (a.x, a.y, a.z);
    let (bx, by, bz) = (b.x, b.y, b.z);
    [
        [-az * bz + ay * -by, ay * bx, -az * -bx],
        [-ax * -by, az * -bz + -ax * bx, az * by],
        [ax * bz, -ay * -bz, -ay * by + ax * -bx],
    ]
}

/// `[a]× w`, the same to the bit as `skew(a) * w` for finite values (nalgebra's row sums
/// `(S_i0 w_0 + S_i1 w_1) + S_i2 w_2` without the zero diagonal's term).
#[inline]
pub fn skew_mul(a: &Vector3<f64>, w: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(
        -a.z * w.y + a.y * w.z,
        a.z * w.x + -a.x * w.z,
        -a.y * w.x + a.x * w.y,
    )
}

impl Inertia {
    pub fn zero() -> Self {
        Self {
            m: 0.0,
            h: Vector3::zeros(),
            i_o: Matrix3::zeros(),
        }
    }
    /// From mass, CoM `c` and the inertia about the CoM `i_c` (parallel-axis theorem).
    pub fn from_com(m: f64, c: Vector3<f64>, i_c: Matrix3<f64>) -> Self {
        let sc = skew(&c);
        Self {
            m,
            h: c * m,
            i_o: i_c - sc * sc * m,
        }
    }
    /// A point mass at `p`.
    pub fn point(m: f64, p: Vector3<f64>) -> Self {
        Self::from_com(m, p, Matrix3::zeros())
    }
    /// Momentum `I v`: `n = I_o ω + h × v`, `f = m v − h × ω`.
    #[inline]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        Force {
            n: self.i_o * v.w + self.h.cross(&v.v),
            f: v.v * self.m - self.h.cross(&v.w),
        }
    }
    /// The same body expressed in the parent frame of `x` (Xᵀ I X, RBDA eq. 2.66 with E = Pᵀ):
    /// `m` stays, `h_p = m r + P h`, `I_p = P I Pᵀ − m [r]×[r]× − [r]×[Ph]× − [Ph]×[r]×`.
    ///
    /// Specialised for the planar rotation R_y(θ) and the skew matrices' zero diagonals, and the
    /// same to the bit as the generic products (`reference::to_parent`) for finite values: every
    /// entry sums the same nonzero terms in nalgebra's order `(t_0 + t_1) + t_2` over the inner
    /// index, and only exact zero products (`x · 0`, where a structural zero of P or of a skew
    /// matrix meets x) and `x · 1` are left out.
    #[inline]
    pub fn to_parent(&self, x: &Xform) -> Inertia {
        let (c, s) = (x.cos, x.sin);
        let i = &self.i_o;
        // A = P I: row 0 of P is (c, 0, s), row 1 is e_y, row 2 is (−s, 0, c).
        let mut a = [[0.0; 3]; 3];
        for j in 0..3 {
            a[0][j] = c * i[(0, j)] + s * i[(2, j)];
            a[1][j] = i[(1, j)];
            a[2][j] = -s * i[(0, j)] + c * i[(2, j)];
        }
        // P I Pᵀ = A Pᵀ: column 0 of Pᵀ is (c, 0, s), column 1 is e_y, column 2 is (−s, 0, c).
        let mut pip = [[0.0; 3]; 3];
        for (row, a) in pip.iter_mut().zip(&a) {
            row[0] = a[0] * c + a[2] * s;
            row[1] = a[1];
            row[2] = a[0] * -s + a[2] * c;
        }
        let ph = x.rotate(&self.h);
        let m = self.m;
        let rr = skew_skew(&x.r, &x.r);
        let rp = skew_skew(&x.r, &ph);
        let pr = skew_skew(&ph, &x.r);
        let mut i_o = Matrix3::zeros();
        for r in 0..3 {
            for col in 0..3 {
                // ((P I Pᵀ − ([r]×[r]×) m) − [r]×[Ph]×) − [Ph]×[r]×, as the generic expression
                // evaluates left to right.
                i_o[(r, col)] = pip[r][col] - rr[r][col] * m - rp[r][col] - pr[r][col];
            }
        }
        Inertia {
            m,
            h: x.r * m + ph,
            i_o,
        }
    }
    /// Kinetic energy ½ vᵀ I v.
    pub fn kinetic_energy(&self, v: &Motion) -> f64 {
        0.5 * v.dot(&self.mul_motion(v))
    }
}

impl AddAssign for Inertia {
    fn add_assign(&mut self, o: Inertia) {
        self.m += o.m;
        self.h += o.h;
        self.i_o += o.i_o;
    }
}
