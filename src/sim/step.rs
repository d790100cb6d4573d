//! Advancing the simulator's own time: the RK4 step and running to a time.

use super::*;

impl Sim {
    /// Advances one physics step (RK4). Allocation-free.
    pub fn step(&mut self) {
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
            self.plant.derivative(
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
        self.observe();
    }

    /// Steps until the simulator's time reaches `t` [s].
    pub fn run_until(&mut self, t: f64) {
        while self.t + 0.5 * self.h <= t {
            self.step();
        }
    }
}
