//! Truncated Taylor series ("jets"): exact derivatives without finite differences.
//!
//! A [`JetN<N>`] holds the normalised Taylor coefficients `c_k = f⁽ᵏ⁾(t)/k!`, k = 0..N−1, of a
//! function of time. Sums, products, quotients, sin/cos and atan2 of jets are exact to the
//! (N−1)-th derivative (Taylor-mode AD). [`Jet`], to the 4th derivative, is all that eq. (9)–(15)
//! need for a protocentric vehicle; the non-protocentric nominal solves its implicit pitch on
//! longer jets ([`HIGH_ORDER`], docs/flatness.md).

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

/// Number of coefficients of a [`Jet`]: value plus derivatives 1 to 4.
pub const ORDER: usize = 5;
/// Number of coefficients of the long jets of the non-protocentric nominal: value plus
/// derivatives 1 to 10 (docs/flatness.md, "Non-protocentric arms").
pub const HIGH_ORDER: usize = 11;
/// k! for k = 0..=20, exact in f64.
const FACTORIAL: [f64; 21] = [
    1.0,
    1.0,
    2.0,
    6.0,
    24.0,
    120.0,
    720.0,
    5040.0,
    40320.0,
    362880.0,
    3628800.0,
    39916800.0,
    479001600.0,
    6227020800.0,
    87178291200.0,
    1307674368000.0,
    20922789888000.0,
    355687428096000.0,
    6402373705728000.0,
    121645100408832000.0,
    2432902008176640000.0,
];

/// A function of time and its first N−1 derivatives, as Taylor coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JetN<const N: usize>(pub [f64; N]);

/// A function of time and its first four derivatives.
pub type Jet = JetN<ORDER>;

impl<const N: usize> Default for JetN<N> {
    fn default() -> Self {
        Self::ZERO
    }
}

impl<const N: usize> JetN<N> {
    pub const ZERO: JetN<N> = JetN([0.0; N]);

    /// A constant.
    pub fn constant(v: f64) -> Self {
        let mut c = [0.0; N];
        c[0] = v;
        JetN(c)
    }

    /// The affine function `a + b t` around the current time, as a jet: value `a`, rate `b`.
    pub fn affine(value: f64, rate: f64) -> Self {
        let mut c = [0.0; N];
        c[0] = value;
        if N > 1 {
            c[1] = rate;
        }
        JetN(c)
    }

    /// Builds a jet from derivatives `[f, f', f'', …]`.
    pub fn from_derivatives(d: [f64; N]) -> Self {
        let mut c = d;
        for (ck, fk) in c.iter_mut().zip(FACTORIAL) {
            *ck /= fk;
        }
        JetN(c)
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
    pub fn sin_cos(&self) -> (Self, Self) {
        let u = &self.0;
        let mut s = [0.0; N];
        let mut c = [0.0; N];
        (s[0], c[0]) = u[0].sin_cos();
        for k in 1..N {
            let (mut sk, mut ck) = (0.0, 0.0);
            for j in 1..=k {
                let ju = j as f64 * u[j];
                sk += ju * c[k - j];
                ck -= ju * s[k - j];
            }
            s[k] = sk / k as f64;
            c[k] = ck / k as f64;
        }
        (JetN(s), JetN(c))
    }

    /// Multiplies by a scalar.
    pub fn scale(self, a: f64) -> Self {
        let mut r = self.0;
        for x in &mut r {
            *x *= a;
        }
        JetN(r)
    }

    /// The same function with all derivatives set to zero.
    pub fn frozen(self) -> Self {
        Self::constant(self.0[0])
    }

    /// The time derivative. Its top coefficient would need the (N)-th derivative, which the jet
    /// does not carry: it is 0, so only the first N−1 coefficients of the result are exact.
    ///
    /// ```
    /// # use pam_station::flatness::Jet;
    /// let t = Jet::affine(2.0, 1.0);
    /// let y = (t * t * t).derivative(); // 3 t²
    /// assert_eq!(y.v(), 12.0);
    /// assert_eq!(y.d(1), 12.0);          // 6 t
    /// ```
    pub fn derivative(self) -> Self {
        let mut r = [0.0; N];
        for k in 0..N.saturating_sub(1) {
            r[k] = (k + 1) as f64 * self.0[k + 1];
        }
        JetN(r)
    }

    /// `atan2(y, x)` as a jet: the value from `f64::atan2`, the rest from
    /// `θ' = (x y' − y x') / (x² + y²)` integrated term by term. Only the first N−1 coefficients
    /// of `y'` and `x'` are exact, which is what θ's N coefficients need.
    ///
    /// ```
    /// # use pam_station::flatness::Jet;
    /// // The unit circle at angle ωt: atan2(sin ωt, cos ωt) = ωt, with ω = 2.
    /// let (s, c) = Jet::affine(0.3, 2.0).sin_cos();
    /// let theta = Jet::atan2(s, c);
    /// assert!((theta.v() - 0.3).abs() < 1e-15);
    /// assert!((theta.d(1) - 2.0).abs() < 1e-14);
    /// assert!(theta.d(2).abs() < 1e-13);
    /// ```
    pub fn atan2(y: Self, x: Self) -> Self {
        let rate = (x * y.derivative() - y * x.derivative()) / (x * x + y * y);
        let mut th = [0.0; N];
        th[0] = y.0[0].atan2(x.0[0]);
        for k in 1..N {
            th[k] = rate.0[k - 1] / k as f64;
        }
        JetN(th)
    }

    /// The first M coefficients (M ≤ N), or the jet padded with zero derivatives (M > N).
    pub fn resize<const M: usize>(self) -> JetN<M> {
        let mut r = [0.0; M];
        for (a, b) in r.iter_mut().zip(self.0) {
            *a = b;
        }
        JetN(r)
    }
}

impl<const N: usize> Add for JetN<N> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        let mut r = self.0;
        for (a, b) in r.iter_mut().zip(o.0) {
            *a += b;
        }
        JetN(r)
    }
}

impl<const N: usize> AddAssign for JetN<N> {
    fn add_assign(&mut self, o: Self) {
        for (a, b) in self.0.iter_mut().zip(o.0) {
            *a += b;
        }
    }
}

impl<const N: usize> Sub for JetN<N> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        self + (-o)
    }
}

impl<const N: usize> Neg for JetN<N> {
    type Output = Self;
    fn neg(self) -> Self {
        self.scale(-1.0)
    }
}

impl<const N: usize> Div for JetN<N> {
    type Output = Self;
    /// The quotient `self / o` by the recurrence `q_k = (a_k − Σ_{j≥1} b_j q_{k−j}) / b_0`.
    /// Infinite or NaN where `o.v() = 0`: callers check the denominator.
    fn div(self, o: Self) -> Self {
        let (a, b) = (&self.0, &o.0);
        let mut q = [0.0; N];
        for k in 0..N {
            let mut r = a[k];
            for j in 1..=k {
                r -= b[j] * q[k - j];
            }
            q[k] = r / b[0];
        }
        JetN(q)
    }
}

impl<const N: usize> Mul for JetN<N> {
    type Output = Self;
    /// Cauchy product of the series (Leibniz rule on the derivatives).
    fn mul(self, o: Self) -> Self {
        let (a, b) = (&self.0, &o.0);
        let mut r = [0.0; N];
        for k in 0..N {
            for j in 0..=k {
                r[k] += a[j] * b[k - j];
            }
        }
        JetN(r)
    }
}

/// A planar vector (x, z) of jets.
pub type Jet2 = [Jet; 2];

/// `R(q) v` for a constant body vector `v = (x, z)` and an angle jet `q` (CONVENTIONS §1), given
/// `(sin q, cos q)`.
pub fn rotate_xz<const N: usize>(sc: (JetN<N>, JetN<N>), v: [f64; 2]) -> [JetN<N>; 2] {
    let (s, c) = sc;
    [c.scale(v[0]) + s.scale(v[1]), c.scale(v[1]) - s.scale(v[0])]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_derivatives_match_closed_form() {
        // u(t) = 0.3 + 1.7 t + 0.4 t² at t = 0: compare with the chain rule by hand.
        let u = JetN([0.3, 1.7, 0.4, 0.0, 0.0]);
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
    fn quotient_and_atan2_match_closed_forms() {
        // y(t) = 0.4 + 0.9 t − 0.3 t², x(t) = −2 + 0.5 t + 0.2 t³ at t = 0, on long jets.
        let y =
            JetN::<11>::from_derivatives([0.4, 0.9, -0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let x =
            JetN::<11>::from_derivatives([-2.0, 0.5, 0.0, 1.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // The quotient times the denominator is the numerator, to every order.
        let back = y / x * x;
        for k in 0..11 {
            assert!((back.0[k] - y.0[k]).abs() < 1e-14, "coefficient {k}");
        }
        // atan2 against the chain rule: θ' = (x y' − y x')/(x² + y²), θ'' by hand.
        let th = JetN::atan2(y, x);
        let (y0, y1, y2, x0, x1, x2) = (0.4f64, 0.9, -0.6, -2.0f64, 0.5, 0.0);
        let r2 = x0 * x0 + y0 * y0;
        let n = x0 * y1 - y0 * x1;
        let dn = x0 * y2 - y0 * x2;
        let dr2 = 2.0 * (x0 * x1 + y0 * y1);
        assert!((th.v() - y0.atan2(x0)).abs() < 1e-15);
        assert!((th.d(1) - n / r2).abs() < 1e-14);
        assert!((th.d(2) - (dn * r2 - n * dr2) / (r2 * r2)).abs() < 1e-13);
        // tan θ = y/x holds as a series: sin θ · x − cos θ · y vanishes at every order.
        let (s, c) = th.sin_cos();
        let zero = s * x - c * y;
        for k in 0..11 {
            assert!(zero.0[k].abs() < 1e-13, "coefficient {k}: {}", zero.0[k]);
        }
    }

    #[test]
    fn long_jets_agree_with_short_ones() {
        let u = Jet::affine(0.3, 1.7) * Jet::affine(1.1, -0.4);
        let long: JetN<11> = u.resize();
        let (s, _) = u.sin_cos();
        let (sl, _) = long.sin_cos();
        assert_eq!(s.0[..], sl.0[..5]);
        assert_eq!(long.resize::<5>(), u);
    }

    #[test]
    fn product_is_leibniz() {
        let t = Jet::affine(1.5, 1.0);
        let p = t * t * t * t; // t⁴
        assert!((p.d(1) - 4.0 * 1.5f64.powi(3)).abs() < 1e-12);
        assert!((p.d(4) - 24.0).abs() < 1e-12);
    }
}
