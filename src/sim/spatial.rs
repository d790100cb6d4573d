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
    /// The same body expressed in the parent frame of `x` (Xᵀ I X).
    pub fn to_parent(&self, x: &Xform) -> Inertia {
        let p = x.parent_from_child();
        let ph = x.rotate(&self.h);
        let sr = skew(&x.r);
        let sph = skew(&ph);
        Inertia {
            m: self.m,
            h: x.r * self.m + ph,
            i_o: p * self.i_o * p.transpose() - sr * sr * self.m - sr * sph - sph * sr,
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
