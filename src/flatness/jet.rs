//! Truncated Taylor series ("jets") to the 4th order: exact derivatives without finite differences.
//!
//! A [`Jet`] holds the normalised Taylor coefficients `c_k = f⁽ᵏ⁾(t)/k!`, k = 0..=4, of a function
//! of time. Sums, products and sin/cos of jets are exact to the 4th derivative (Taylor-mode AD),
//! which is all that eq. (9)–(15) need.

use std::ops::{Add, AddAssign, Mul, Neg, Sub};

/// Number of coefficients: value plus derivatives 1 to 4.
pub const ORDER: usize = 5;
const FACTORIAL: [f64; ORDER] = [1.0, 1.0, 2.0, 6.0, 24.0];

/// A function of time and its first four derivatives, as Taylor coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Jet(pub [f64; ORDER]);

impl Jet {
    pub const ZERO: Jet = Jet([0.0; ORDER]);

    /// A constant.
    pub fn constant(v: f64) -> Self {
        let mut c = [0.0; ORDER];
        c[0] = v;
        Jet(c)
    }

    /// The affine function `a + b t` around the current time, as a jet: value `a`, rate `b`.
    pub fn affine(value: f64, rate: f64) -> Self {
        Jet([value, rate, 0.0, 0.0, 0.0])
    }

    /// Builds a jet from derivatives `[f, f', f'', f''', f'''']`.
    pub fn from_derivatives(d: [f64; ORDER]) -> Self {
        let mut c = d;
        for (ck, fk) in c.iter_mut().zip(FACTORIAL) {
            *ck /= fk;
        }
        Jet(c)
    }

    /// The k-th time derivative.
    ///
    /// ```
    /// # use pam_station::flatness::Jet;
    /// let t = Jet::affine(2.0, 1.0);     // the clock at t = 2 s
    /// let y = t * t * t;                 // t³
    /// assert_eq!(y.d(1), 12.0);          // 3 t²
    /// assert_eq!(y.d(3), 6.0);
    /// ```
    pub fn d(&self, k: usize) -> f64 {
        self.0[k] * FACTORIAL[k]
    }

    /// Value.
    pub fn v(&self) -> f64 {
        self.0[0]
    }

    /// `(sin u, cos u)` by the Taylor recurrences
    /// `s_k = (1/k) Σ j u_j c_{k−j}`, `c_k = −(1/k) Σ j u_j s_{k−j}`.
    pub fn sin_cos(&self) -> (Jet, Jet) {
        let u = &self.0;
        let mut s = [0.0; ORDER];
        let mut c = [0.0; ORDER];
        (s[0], c[0]) = u[0].sin_cos();
        for k in 1..ORDER {
            let (mut sk, mut ck) = (0.0, 0.0);
            for j in 1..=k {
                let ju = j as f64 * u[j];
                sk += ju * c[k - j];
                ck -= ju * s[k - j];
            }
            s[k] = sk / k as f64;
            c[k] = ck / k as f64;
        }
        (Jet(s), Jet(c))
    }

    /// Multiplies by a scalar.
    pub fn scale(self, a: f64) -> Jet {
        let mut r = self.0;
        for x in &mut r {
            *x *= a;
        }
        Jet(r)
    }

    /// The same function with all derivatives set to zero.
    pub fn frozen(self) -> Jet {
        Jet::constant(self.0[0])
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        let mut r = self.0;
        for (a, b) in r.iter_mut().zip(o.0) {
            *a += b;
        }
        Jet(r)
    }
}

impl AddAssign for Jet {
    fn add_assign(&mut self, o: Jet) {
        for (a, b) in self.0.iter_mut().zip(o.0) {
            *a += b;
        }
    }
}

impl Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        self + (-o)
    }
}

impl Neg for Jet {
    type Output = Jet;
    fn neg(self) -> Jet {
        self.scale(-1.0)
    }
}

impl Mul for Jet {
    type Output = Jet;
    /// Cauchy product of the series (Leibniz rule on the derivatives).
    fn mul(self, o: Jet) -> Jet {
        let (a, b) = (&self.0, &o.0);
        let mut r = [0.0; ORDER];
        for k in 0..ORDER {
            for j in 0..=k {
                r[k] += a[j] * b[k - j];
            }
        }
        Jet(r)
    }
}

/// A planar vector (x, z) of jets.
pub type Jet2 = [Jet; 2];

/// `R(q) v` for a constant body vector `v = (x, z)` and an angle jet `q` (CONVENTIONS §1), given
/// `(sin q, cos q)`.
pub fn rotate_xz(sc: (Jet, Jet), v: [f64; 2]) -> Jet2 {
    let (s, c) = sc;
    [c.scale(v[0]) + s.scale(v[1]), c.scale(v[1]) - s.scale(v[0])]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_derivatives_match_closed_form() {
        // u(t) = 0.3 + 1.7 t + 0.4 t² at t = 0: compare with the chain rule by hand.
        let u = Jet([0.3, 1.7, 0.4, 0.0, 0.0]);
        let (s, c) = u.sin_cos();
        let (u0, u1, u2) = (0.3f64, 1.7, 0.8); // u, u', u''
        assert!((s.d(1) - u0.cos() * u1).abs() < 1e-14);
        assert!((s.d(2) - (u0.cos() * u2 - u0.sin() * u1 * u1)).abs() < 1e-14);
        assert!((c.d(1) + u0.sin() * u1).abs() < 1e-14);
        // sin² + cos² = 1 holds as a series: all derivatives vanish.
        let one = s * s + c * c;
        assert!((one.v() - 1.0).abs() < 1e-15);
        for k in 1..ORDER {
            assert!(one.d(k).abs() < 1e-12, "derivative {k}: {}", one.d(k));
        }
    }

    #[test]
    fn product_is_leibniz() {
        let t = Jet::affine(1.5, 1.0);
        let p = t * t * t * t; // t⁴
        assert!((p.d(1) - 4.0 * 1.5f64.powi(3)).abs() < 1e-12);
        assert!((p.d(4) - 24.0).abs() < 1e-12);
    }
}
