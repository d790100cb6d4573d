//! Advancing the simulator's own time: the RK4 step and running to a time.

use super::*;

impl Sim {
    /// Advances one physics step (RK4). Allocation-free.
    pub fn step(&mut self) {
        let h = self.h;
        let t = self.t;
        let [k0, k1, k2, k3] = &mut self.k;
        let (l, cmd, faults, stuck) = (&self.layout, &self.cmd, &self.faults, self.stuck_speed);
        let (x, xt, plant) = (&self.x, &mut self.xt, &mut self.plant);
        // k0 = f(t, x): x itself, whose kinematics the last contact update already computed
        // (unless x changed since).
        plant.derivative(l, cmd, faults, stuck, 0.0 * h, x, k0, self.kinematics_of_x);
        self.kinematics_of_x = false;
        // k_s = f(t + c h, x + c h k_{s−1}), with c h k as (c h) k.
        let mut stage = |c: f64, k_from: &[f64], k_s: &mut [f64]| {
            let ch = c * h;
            for ((xt, x), k) in xt.iter_mut().zip(x).zip(k_from) {
                *xt = x + ch * k;
            }
            plant.derivative(l, cmd, faults, stuck, ch, xt, k_s, false);
        };
        stage(0.5, k0, k1);
        stage(0.5, k1, k2);
        stage(1.0, k2, k3);
        // The measured state's sample inside this step, by RK4's dense output (model.rs,
        // `latency_samples`), from the stages before x moves on.
        if let Some([b0, b1, b2, b3]) = self.dense {
            let ks = k0.iter().zip(k1.iter()).zip(k2.iter()).zip(k3.iter());
            for ((xd, x), (((a, b), c), d)) in self.xd.iter_mut().zip(&self.x).zip(ks) {
                *xd = x + h * (b0 * a + b1 * b + b2 * c + b3 * d);
            }
        }
        // x += h/6 (k0 + 2 k1 + 2 k2 + k3), summed left to right.
        let h6 = h / 6.0;
        let ks = k0.iter().zip(k1.iter()).zip(k2.iter()).zip(k3.iter());
        for (x, (((a, b), c), d)) in self.x.iter_mut().zip(ks) {
            *x += h6 * (a + 2.0 * b + 2.0 * c + d);
        }
        // Renormalise the quaternion.
        let q = &mut self.x[Layout::Q..Layout::Q + 4];
        let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if norm > 0.0 {
            q.iter_mut().for_each(|v| *v /= norm);
        }
        self.t = t + h;
        // First-order-held commands move on with time.
        let c = &mut self.cmd;
        c.u_t += c.u_t_slope * h;
        c.u_r += c.u_r_slope * h;
        for (v, s) in c.joint.iter_mut().zip(&c.joint_slope) {
            *v += s * h;
        }
        if self.faults.battery_cut {
            self.battery_voltage = 0.0;
        }
        self.update_contacts(true);
        self.observe(self.draws);
    }

    /// Steps until the simulator's time reaches `t` [s].
    pub fn run_until(&mut self, t: f64) {
        while self.t + 0.5 * self.h <= t {
            self.step();
        }
    }
}
