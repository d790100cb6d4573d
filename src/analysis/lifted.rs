//! The sampled loop, lifted over the arm's command period.
//!
//! Base step h = half the propeller period (1 ms at 500 Hz). The plant is discretised exactly
//! with a zero-order hold over h: `[Φ Γ; 0 I] = exp([A B; 0 0] h)`. The controller is
//! memoryless, so delaying the measurement by d steps is the same as delaying its output
//! `v = K δX` by d steps: the state carries a line of the last d outputs.
//!
//! The loop is broken at the *latched* commands: U' = [u_prop at each propeller tick of the
//! period, u_arm at the arm tick]. Over one period N = arm period / h steps, the state
//! S = [δX, v_{k−1} … v_{k−d}] and the latched values the controller would produce, Y, are
//! linear in (S, U'):
//!   S⁺ = A_L S + B_L U',  Y = C_L S + D_L U'.
//! Closing it (U' = Y) gives the closed-loop monodromy A_L + B_L (I − D_L)⁻¹ C_L, whose
//! eigenvalues λ give s = ln λ / T. An extra latency of a whole periods is U'_m = Y_{m−a}:
//! the loop is unstable once some eigenvalue of G(z) = C_L (zI − A_L)⁻¹ B_L + D_L equals z^a on
//! the unit circle (the eigenloci form of the Nyquist criterion).

use super::{AnalysisError, Linearised, LoopConfig};
use nalgebra::{Complex, DMatrix, DVector};

type C64 = Complex<f64>;

/// The lifted loop.
#[derive(Debug, Clone)]
pub struct Lifted {
    pub a_l: DMatrix<f64>,
    pub b_l: DMatrix<f64>,
    pub c_l: DMatrix<f64>,
    pub d_l: DMatrix<f64>,
    /// The lifted period T [s].
    pub period: f64,
    /// Size of δX (the plant's state) at the top of S.
    pub nx: usize,
}

/// `[Φ Γ] = exp([A B; 0 0] h)`: the exact zero-order-hold discretisation.
pub fn zoh(a: &DMatrix<f64>, b: &DMatrix<f64>, h: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let nx = a.nrows();
    let nu = b.ncols();
    let mut m = DMatrix::zeros(nx + nu, nx + nu);
    m.view_mut((0, 0), (nx, nx)).copy_from(&(a * h));
    m.view_mut((0, nx), (nx, nu)).copy_from(&(b * h));
    let e = m.exp();
    (
        e.view((0, 0), (nx, nx)).into_owned(),
        e.view((0, nx), (nx, nu)).into_owned(),
    )
}

impl Lifted {
    pub fn new(lin: &Linearised, cfg: &LoopConfig) -> Self {
        let h = cfg.base_step();
        let (phi, gamma) = zoh(&lin.a, &lin.b, h);
        let nx = phi.nrows();
        let nu = gamma.ncols();
        let n_arm = nu - 2;
        let sp = LoopConfig::STEPS_PER_PROP;
        let steps = sp * cfg.arm_every();
        let n_prop_latches = steps / sp;
        let nl = 2 * n_prop_latches + n_arm;
        let d = cfg.latency_steps();
        let ns = nx + d * nu;
        // T = [P Q]: S_k = P S_0 + Q U'.
        let mut t = DMatrix::zeros(ns, ns + nl);
        for i in 0..ns {
            t[(i, i)] = 1.0;
        }
        let mut y = DMatrix::zeros(nl, ns + nl);
        // Which latched input drives each command channel at step k.
        let selector = |k: usize| {
            let mut e = DMatrix::zeros(nu, nl);
            let latch = k / sp;
            e[(0, 2 * latch)] = 1.0;
            e[(1, 2 * latch + 1)] = 1.0;
            for j in 0..n_arm {
                e[(2 + j, 2 * n_prop_latches + j)] = 1.0;
            }
            e
        };
        for k in 0..steps {
            // The controller's output now, from the measured plant state.
            let v_now = &lin.k * t.rows(0, nx);
            // v_{k−d}: the oldest entry of the line, or the current output without latency.
            let v_delayed = if d == 0 {
                v_now.clone()
            } else {
                t.rows(nx + (d - 1) * nu, nu).into_owned()
            };
            if k % sp == 0 {
                let latch = k / sp;
                y.rows_mut(2 * latch, 2).copy_from(&v_delayed.rows(0, 2));
            }
            if k == 0 {
                y.rows_mut(2 * n_prop_latches, n_arm)
                    .copy_from(&v_delayed.rows(2, n_arm));
            }
            let mut next = DMatrix::zeros(ns, ns + nl);
            let mut x_next = &phi * t.rows(0, nx);
            let e = selector(k);
            let drive = &gamma * e;
            {
                let mut q = x_next.columns_mut(ns, nl);
                q += &drive;
            }
            next.rows_mut(0, nx).copy_from(&x_next);
            if d > 0 {
                next.rows_mut(nx, nu).copy_from(&v_now);
                for i in 1..d {
                    let src = t.rows(nx + (i - 1) * nu, nu).into_owned();
                    next.rows_mut(nx + i * nu, nu).copy_from(&src);
                }
            }
            t = next;
        }
        Self {
            a_l: t.columns(0, ns).into_owned(),
            b_l: t.columns(ns, nl).into_owned(),
            c_l: y.columns(0, ns).into_owned(),
            d_l: y.columns(ns, nl).into_owned(),
            period: steps as f64 * h,
            nx,
        }
    }

    /// The closed-loop monodromy A_L + B_L (I − D_L)⁻¹ C_L.
    pub fn closed_loop(&self) -> Result<DMatrix<f64>, AnalysisError> {
        let nl = self.d_l.nrows();
        let i_d = DMatrix::identity(nl, nl) - &self.d_l;
        let sol = i_d
            .lu()
            .solve(&self.c_l)
            .ok_or(AnalysisError::NoConvergence)?;
        Ok(&self.a_l + &self.b_l * sol)
    }

    pub fn closed_loop_eigenvalues(&self) -> Result<Vec<C64>, AnalysisError> {
        eigenvalues(&self.closed_loop()?)
    }

    /// Extra latency [s] before the loop loses stability (assumes it is stable now); infinite
    /// when no crossing exists.
    pub fn delay_margin(&self) -> Result<f64, AnalysisError> {
        let (q, hess) = nalgebra::linalg::Hessenberg::new(self.a_l.clone()).unpack();
        if !hess.iter().all(|v| v.is_finite()) {
            return Err(AnalysisError::NoConvergence);
        }
        let bt = q.transpose() * &self.b_l;
        let ct = &self.c_l * &q;
        let eval = |theta: f64| -> Vec<C64> {
            let z = C64::from_polar(1.0, theta);
            let g = loop_transfer(&hess, &bt, &ct, &self.d_l, z);
            eigenvalues_complex(&g)
        };
        let above = |l: &[C64]| l.iter().filter(|v| v.norm() > 1.0).count();
        // θ over (0, π]: log-spaced from 0.005 Hz.
        let lo = (std::f64::consts::TAU * 0.005 * self.period).ln();
        let hi = std::f64::consts::PI.ln();
        let n = 120;
        let grid: Vec<f64> = (0..=n)
            .map(|i| (lo + (hi - lo) * i as f64 / n as f64).exp())
            .collect();
        let mut best = f64::INFINITY;
        let mut prev = (grid[0], eval(grid[0]));
        for &th in &grid[1..] {
            let cur = (th, eval(th));
            if above(&prev.1) != above(&cur.1) {
                // Bisect the crossing in θ.
                let (mut a, mut b) = (prev.0, cur.0);
                let na = above(&prev.1);
                for _ in 0..18 {
                    let m = 0.5 * (a + b);
                    if above(&eval(m)) == na {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                let th_c = 0.5 * (a + b);
                let l = eval(th_c);
                if let Some(lam) = l
                    .iter()
                    .min_by(|x, y| (x.norm() - 1.0).abs().total_cmp(&(y.norm() - 1.0).abs()))
                {
                    // λ = e^{jθa}: a = arg λ / θ, the first non-negative solution.
                    let mut arg = lam.arg();
                    if arg < 0.0 {
                        arg += std::f64::consts::TAU;
                    }
                    let periods = arg / th_c;
                    best = best.min(periods * self.period);
                }
            }
            prev = cur;
        }
        Ok(best)
    }
}

/// G(z) = C̃ (zI − H)⁻¹ B̃ + D for upper-Hessenberg H.
fn loop_transfer(
    h: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    z: C64,
) -> DMatrix<C64> {
    let n = h.nrows();
    let m = b.ncols();
    let mut a: DMatrix<C64> = h.map(|v| C64::new(-v, 0.0));
    for i in 0..n {
        a[(i, i)] += z;
    }
    let mut x: DMatrix<C64> = b.map(|v| C64::new(v, 0.0));
    // Gaussian elimination with partial pivoting between neighbouring rows (Hessenberg).
    for k in 0..n.saturating_sub(1) {
        if a[(k + 1, k)].norm() > a[(k, k)].norm() {
            a.swap_rows(k, k + 1);
            x.swap_rows(k, k + 1);
        }
        let piv = a[(k, k)];
        if piv.norm() == 0.0 {
            continue;
        }
        let f = a[(k + 1, k)] / piv;
        if f.norm() != 0.0 {
            for j in k..n {
                let v = a[(k, j)];
                a[(k + 1, j)] -= f * v;
            }
            for j in 0..m {
                let v = x[(k, j)];
                x[(k + 1, j)] -= f * v;
            }
        }
    }
    for k in (0..n).rev() {
        let piv = a[(k, k)];
        for j in 0..m {
            let mut s = x[(k, j)];
            for i in k + 1..n {
                s -= a[(k, i)] * x[(i, j)];
            }
            x[(k, j)] = if piv.norm() > 0.0 {
                s / piv
            } else {
                C64::new(f64::INFINITY, 0.0)
            };
        }
    }
    let cc: DMatrix<C64> = c.map(|v| C64::new(v, 0.0));
    cc * x + d.map(|v| C64::new(v, 0.0))
}

/// Eigenvalues of a real matrix, with an iteration limit (never hangs on NaN).
pub fn eigenvalues(m: &DMatrix<f64>) -> Result<Vec<C64>, AnalysisError> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(AnalysisError::NoConvergence);
    }
    let schur = nalgebra::linalg::Schur::try_new(m.clone(), 1e-14, 100_000)
        .ok_or(AnalysisError::NoConvergence)?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

fn eigenvalues_complex(m: &DMatrix<C64>) -> Vec<C64> {
    if !m.iter().all(|v| v.re.is_finite() && v.im.is_finite()) {
        return vec![C64::new(f64::INFINITY, 0.0)];
    }
    match nalgebra::linalg::Schur::try_new(m.clone(), 1e-14, 100_000) {
        Some(s) => s
            .eigenvalues()
            .map(|v| v.iter().copied().collect())
            .unwrap_or_default(),
        None => vec![C64::new(f64::INFINITY, 0.0)],
    }
}

/// An eigenvector of `m` for the eigenvalue `lambda`, by two steps of inverse iteration.
pub fn eigenvector(m: &DMatrix<f64>, lambda: C64) -> Option<DVector<C64>> {
    let n = m.nrows();
    let shift = lambda + C64::new(1e-9 * (1.0 + lambda.norm()), 1e-9);
    let mut a: DMatrix<C64> = m.map(|v| C64::new(v, 0.0));
    for i in 0..n {
        a[(i, i)] -= shift;
    }
    let lu = a.lu();
    let mut v = DVector::from_fn(n, |i, _| C64::new(1.0 + 0.1 * i as f64, 0.3));
    for _ in 0..3 {
        v = lu.solve(&v)?;
        let norm = v.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return None;
        }
        v /= C64::new(norm, 0.0);
    }
    Some(v)
}
