//! The operator's stop: a C⁴ return from wherever the reference is (moving) to the task's rest
//! pose, as one degree-9 polynomial per flat output that matches the value and derivatives 1–4
//! at the start and comes to rest (derivatives 1–4 zero) at the end. Allocation-free.

use crate::flatness::{FlatOutputs, Form, JetN, Trajectory};
use crate::vehicle::MAX_LINKS;

/// Default length of the stop transition [s].
pub const DURATION: f64 = 3.0;

/// Shortest length of a hold's braking transition [s], lengthened ×1.5 while infeasible, up to
/// four tries (1.01 s).
pub const BRAKE_DURATION: f64 = 0.3;

/// Flat outputs a transition moves: x, z, and up to `MAX_LINKS` link angles.
pub const OUTPUTS: usize = 2 + MAX_LINKS;

/// `task`'s rest pose: every output at its offset.
pub fn rest_targets(task: &Trajectory) -> [f64; OUTPUTS] {
    let mut t = [0.0; OUTPUTS];
    t[0] = task.x.offset;
    t[1] = task.z.offset;
    for (k, q) in task.q.iter().take(MAX_LINKS).enumerate() {
        t[2 + k] = q.offset;
    }
    t
}

#[derive(Debug, Clone)]
pub struct Transition {
    pub t0: f64,
    pub duration: f64,
    form: Form,
    count: usize,
    /// Start jets (derivatives with respect to time) of each output.
    start: [[f64; 5]; OUTPUTS],
    /// Polynomial coefficients in s = (t − t0)/duration.
    coeffs: [[f64; 10]; OUTPUTS],
}

impl Default for Transition {
    fn default() -> Self {
        Self::new()
    }
}

/// Falling factorial i (i−1) … (i−k+1).
fn falling(i: usize, k: usize) -> f64 {
    (0..k).map(|j| (i - j) as f64).product()
}

impl Transition {
    pub fn new() -> Self {
        Self {
            t0: 0.0,
            duration: DURATION,
            form: Form::Base,
            count: 0,
            start: [[0.0; 5]; OUTPUTS],
            coeffs: [[0.0; 10]; OUTPUTS],
        }
    }

    /// Starts at rest at `pose` (x, z, then link angles) with `links` links.
    pub fn set_start_at_rest(&mut self, form: Form, pose: &[f64; OUTPUTS], links: usize) {
        self.form = form;
        self.count = 2 + links.min(MAX_LINKS);
        for k in 0..self.count {
            self.start[k] = [pose[k], 0.0, 0.0, 0.0, 0.0];
        }
    }

    /// Remembers where the reference is now: every output's value and derivatives 1–4.
    pub fn set_start(&mut self, from: &FlatOutputs) {
        self.form = from.form;
        self.count = 2 + from.q.len().min(MAX_LINKS);
        for (k, jet) in from
            .p
            .iter()
            .chain(from.q.iter())
            .take(self.count)
            .enumerate()
        {
            for d in 0..5 {
                self.start[k][d] = jet.d(d);
            }
        }
    }

    /// Plans the transition from the remembered start to `task`'s rest pose (every output at its
    /// offset), starting at `t0` [s] and lasting `duration` [s].
    pub fn plan(&mut self, t0: f64, duration: f64, task: &Trajectory) {
        self.plan_to(t0, duration, &rest_targets(task));
    }

    /// Plans a braking transition of `duration` [s] from the remembered start, at rest where
    /// each output's start speed carries it in half the duration (y + ẏ T/2), but never past
    /// `limit` (the end of the motion it brakes, a transfer's target) in its direction of motion.
    pub fn plan_brake(&mut self, t0: f64, duration: f64, limit: &[f64; OUTPUTS]) {
        let mut targets = [0.0; OUTPUTS];
        for k in 0..self.count {
            let [y, v, ..] = self.start[k];
            let coast = y + v * duration / 2.0;
            targets[k] = if v > 0.0 {
                coast.min(limit[k].max(y))
            } else {
                coast.max(limit[k].min(y))
            };
        }
        self.plan_to(t0, duration, &targets);
    }

    /// Plans the transition from the remembered start to `targets` (x, z, then each link's
    /// absolute angle), at rest there. A `duration` of 0 is a reference step: at `t0` the
    /// outputs jump to `targets`, every derivative zero (the step test's, `tune --step`).
    pub fn plan_to(&mut self, t0: f64, duration: f64, targets: &[f64; OUTPUTS]) {
        self.t0 = t0;
        self.duration = duration;
        for k in 0..self.count {
            let target = targets[k];
            let c = &mut self.coeffs[k];
            // At s = 0: c_d = T^d y^(d)(t0) / d!.
            let mut fact = 1.0;
            for d in 0..5 {
                if d > 0 {
                    fact *= d as f64;
                }
                c[d] = self.start[k][d] * duration.powi(d as i32) / fact;
            }
            // At s = 1: p(1) = target, p^(d)(1) = 0 for d = 1..4. Solve for c_5..c_9 by
            // Gaussian elimination on the 5 × 5 falling-factorial system.
            let mut a = [[0.0; 6]; 5];
            for d in 0..5 {
                for (j, i) in (5..10).enumerate() {
                    a[d][j] = falling(i, d);
                }
                let known: f64 = (0..5)
                    .filter(|&i| i >= d)
                    .map(|i| falling(i, d) * c[i])
                    .sum();
                a[d][5] = if d == 0 { target } else { 0.0 } - known;
            }
            for col in 0..5 {
                let piv = (col..5)
                    .max_by(|x, y| a[*x][col].abs().total_cmp(&a[*y][col].abs()))
                    .unwrap_or(col);
                a.swap(col, piv);
                let p = a[col][col];
                for r in 0..5 {
                    if r != col {
                        let f = a[r][col] / p;
                        for j in col..6 {
                            a[r][j] -= f * a[col][j];
                        }
                    }
                }
            }
            for j in 0..5 {
                c[5 + j] = a[j][5] / a[j][j];
            }
        }
    }

    /// The flat outputs at time `t` into `out`, and into its high-order outputs when it has
    /// them. The polynomial matches the start to the 4th derivative only: its 5th jumps there.
    pub fn eval(&self, t: f64, out: &mut FlatOutputs) {
        out.form = self.form;
        self.eval_jets(t, &mut out.p, &mut out.q);
        if let Some(h) = &mut out.high {
            self.eval_jets(t, &mut h.p, &mut h.q);
        }
    }

    fn eval_jets<const N: usize>(&self, t: f64, p: &mut [JetN<N>; 2], q: &mut [JetN<N>]) {
        let sj = if t - self.t0 >= self.duration {
            JetN::constant(1.0)
        } else if self.duration <= 0.0 {
            // A reference step, before its instant: still at the start.
            JetN::constant(0.0)
        } else {
            let s = ((t - self.t0) / self.duration).clamp(0.0, 1.0);
            JetN::affine(s, 1.0 / self.duration)
        };
        for k in 0..self.count {
            let c = &self.coeffs[k];
            let mut y = JetN::constant(c[9]);
            for i in (0..9).rev() {
                y = y * sj + JetN::constant(c[i]);
            }
            if k < 2 {
                p[k] = y;
            } else if let Some(o) = q.get_mut(k - 2) {
                *o = y;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Transition;

    #[test]
    fn a_zero_duration_is_a_reference_step() {
        let mut tr = Transition::new();
        let mut pose = [0.0; super::OUTPUTS];
        pose[1] = -1.0;
        tr.set_start_at_rest(crate::flatness::Form::Base, &pose, 2);
        let mut target = pose;
        target[1] += 0.05;
        target[3] = 0.2;
        tr.plan_to(4.0, 0.0, &target);
        let mut out = crate::flatness::FlatOutputs::new(2);
        tr.eval(3.999, &mut out);
        assert_eq!((out.p[1].v(), out.q[1].v()), (-1.0, 0.0), "before the step");
        for t in [4.0, 4.5, 100.0] {
            tr.eval(t, &mut out);
            assert!((out.p[1].v() + 0.95).abs() < 1e-12 && (out.q[1].v() - 0.2).abs() < 1e-12);
            for j in out.p.iter().chain(&out.q) {
                for d in 1..5 {
                    assert_eq!(j.d(d), 0.0, "derivative {d} at {t}");
                }
            }
        }
    }
    use crate::flatness::{Envelope, FlatOutputs, Form, Sinusoid, Trajectory};

    #[test]
    fn matches_the_start_to_fourth_order_and_ends_at_rest() {
        let s = |o: f64, a: f64| Sinusoid {
            offset: o,
            amplitude: a,
            omega: 2.0,
            phase: 0.3,
        };
        let task = Trajectory {
            name: "t".into(),
            form: Form::Base,
            envelope: Envelope {
                ramp: 1.0,
                duration: 5.0,
            },
            x: s(0.1, 0.5),
            z: s(-1.0, 0.1),
            q: vec![s(0.2, 0.6), s(-0.1, 0.9)],
        };
        let mut from = FlatOutputs::new(2);
        task.eval(3.3, &mut from);
        let mut tr = Transition::new();
        tr.set_start(&from);
        tr.plan(10.0, 2.5, &task);
        let mut out = FlatOutputs::new(2);
        tr.eval(10.0, &mut out);
        for (a, b) in from.p.iter().chain(&from.q).zip(out.p.iter().chain(&out.q)) {
            for d in 0..5 {
                assert!(
                    (a.d(d) - b.d(d)).abs() < 1e-9 * (1.0 + a.d(d).abs()),
                    "d{d}"
                );
            }
        }
        tr.eval(12.5 - 1e-12, &mut out);
        assert!((out.p[0].v() - 0.1).abs() < 1e-9 && (out.q[1].v() + 0.1).abs() < 1e-9);
        for j in out.p.iter().chain(&out.q) {
            for d in 1..5 {
                assert!(j.d(d).abs() < 1e-6, "derivative {d} = {}", j.d(d));
            }
        }
    }
}
