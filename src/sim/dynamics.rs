//! The plant's equations of motion: kinematics of a state, the servos' loops, and the state
//! derivative the integrator steps.

use super::*;

impl SimModel {
    /// Kinematics of the state `x` into the scratch.
    #[inline(always)]
    pub(super) fn kinematics(&mut self, x: &[f64], l: &Layout) {
        // The base's 13 entries as one slice (constant indices need no checks then).
        let (x, joints) = x.split_at(Layout::TH);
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
        // θ then θ̇, right after the base's entries.
        let (theta, rest) = joints.split_at(l.n);
        self.mb
            .kinematics(&r, &p, &v, theta, &rest[..l.n], &mut self.scratch.kin);
    }

    /// Servo inner-loop PI gains for a 2 ms response on the load each motor sees at the rest pose
    /// with a free base: J_k = 1 / (T M⁻¹ Tᵀ)_kk.
    pub(super) fn tune_servos(&mut self, x: &[f64], l: &Layout) {
        self.kinematics(x, l);
        self.mb.crba(&mut self.scratch);
        let d = self.mb.dofs();
        let n = l.n;
        // Columns of M⁻¹ for the joints.
        let mut inv = vec![0.0; n * n];
        let mut a = vec![0.0; d * d];
        let mut b = vec![0.0; d];
        for j in 0..n {
            a.copy_from_slice(&self.scratch.mass);
            b.iter_mut().for_each(|v| *v = 0.0);
            b[6 + j] = 1.0;
            if multibody::cholesky_solve(&mut a, &mut b, d) {
                for i in 0..n {
                    inv[i * n + j] = b[6 + i];
                }
            }
        }
        for k in 0..n {
            let s = self.servos[k];
            // Row k of T: a at k−1 (same arm), b at k.
            let (a, b) = s.transmission.coefficients();
            let mut row = vec![0.0; n];
            row[k] = b;
            if !s.first {
                row[k - 1] = a;
            }
            let mut g = 0.0;
            for i in 0..n {
                for j in 0..n {
                    g += row[i] * inv[i * n + j] * row[j];
                }
            }
            let j_eff = if g > 0.0 { 1.0 / g } else { 1e-3 };
            let k_p = j_eff / realistic::SERVO_INNER_TIME_CONSTANT;
            self.servos[k].k_p = k_p;
            self.servos[k].k_i = k_p * realistic::SERVO_INTEGRAL_RATE;
        }
    }

    /// dx/dt at state `x`, `dt` after the commands were set. With `kinematics_done`, the
    /// scratch already holds the kinematics of this very `x` (the step's first stage).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn derivative(
        &mut self,
        l: &Layout,
        cmd: &Commands,
        faults: &Faults,
        stuck_speed: f64,
        dt: f64,
        x: &[f64],
        dx: &mut [f64],
        kinematics_done: bool,
    ) {
        if !kinematics_done {
            self.kinematics(x, l);
        }
        let realistic = self.kind == ModelKind::Realistic;
        let powered = !faults.battery_cut;
        for f in self.f_ext.iter_mut() {
            *f = Force::ZERO;
        }
        // The base's actuation.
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
                let rotors = l.rotor()..l.rotor() + l.r;
                let lagged = realistic && !self.without.rotor_lag;
                // The rotors' forces summed in rotor order, as into f_ext[0] directly.
                let mut base = self.f_ext[0];
                let each = x[rotors.clone()]
                    .iter()
                    .zip(&mut dx[rotors])
                    .zip(&self.rotor_positions)
                    .zip(&self.spins)
                    .zip(&cmd.rotor_speed);
                for (i, ((((&w, dw), at), spin), &commanded)) in each.enumerate() {
                    let thrust = self.k_f * w * w;
                    let mut f = Force::at_point(Vector3::new(0.0, 0.0, -thrust), at);
                    // Drag torque opposes the propeller's spin.
                    f.n.z -= spin * self.drag_ratio * thrust;
                    base += f;
                    *dw = if faults.stuck_rotor == Some(i) {
                        (stuck_speed - w) / self.rotor_time_constant
                    } else if lagged {
                        let target = if powered { commanded } else { 0.0 };
                        (target.clamp(0.0, self.rotor_speed_max) - w) / self.rotor_time_constant
                    } else {
                        0.0
                    };
                }
                self.f_ext[0] = base;
            }
        }
        // Ground contact.
        for cp in &self.contacts {
            // Most points are in the air: their body's height, or their own, decides.
            if self.point_clear(cp) || self.point_height(cp) <= 0.0 {
                continue;
            }
            let (pos, vel) = self.point_state(cp);
            let normal = (contact::STIFFNESS * pos.z + contact::DAMPING * vel.z).max(0.0);
            let slip = Vector3::new(vel.x, vel.y, 0.0);
            let speed = slip.norm();
            let friction = if speed > 0.0 {
                -slip * (contact::FRICTION * normal / speed.max(contact::SLIP_SPEED))
            } else {
                Vector3::zeros()
            };
            let f_world = Vector3::new(friction.x, friction.y, -normal);
            let r = &self.scratch.kin.world_from_body[cp.body];
            self.f_ext[cp.body] += Force::at_point(r.transpose() * f_world, &cp.point);
        }
        // The joints.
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
                // Every per-joint slice exactly n long, so that indexing by k < n needs no checks.
                let servos = &self.servos[..n];
                let command = &cmd.joint[..n];
                let prescribed = &self.prescribed[..n];
                let motor_torque = &mut self.motor_torque[..n];
                let (integ, vref) = x[l.integ()..l.vref() + n].split_at(n);
                let (d_integ, d_vref) = dx[l.integ()..l.vref() + n].split_at_mut(n);
                let mut prev_rate = 0.0;
                for k in 0..n {
                    let s = servos[k];
                    let prev = if s.first { 0.0 } else { prev_rate };
                    let dphi = s.transmission.motor_from_joint(prev, dth[k]);
                    prev_rate = dth[k];
                    let alive = powered && faults.stalled_joint != Some(k);
                    let mut m = 0.0;
                    let mut di = 0.0;
                    let mut dv = 0.0;
                    if alive && !prescribed[k] {
                        match s.kind {
                            ActuatorKind::Torque => {
                                m = command[k].clamp(-s.torque_limit, s.torque_limit);
                            }
                            ActuatorKind::Velocity => {
                                // The command through the servo's first-order response, then its
                                // stiff PI velocity loop, with the motor's speed–torque line: no
                                // torque is left at the no-load speed.
                                let target = command[k].clamp(-s.velocity_limit, s.velocity_limit);
                                let v_ref = vref[k];
                                dv = (target - v_ref) / self.servo_time_constant;
                                let e = v_ref - dphi;
                                let raw = s.k_p * e + s.k_i * integ[k];
                                let avail = |dir: f64| {
                                    s.torque_limit
                                        * (1.0 - dir * dphi / s.velocity_limit).clamp(0.0, 1.0)
                                };
                                m = raw.clamp(-avail(-1.0), avail(1.0));
                                // Anti-windup: integrate only while unsaturated.
                                di = if m == raw { e } else { 0.0 };
                            }
                        }
                    } else {
                        // A dead servo's reference decays with it.
                        dv = -vref[k] / self.servo_time_constant;
                    }
                    d_vref[k] = dv;
                    motor_torque[k] = m;
                    d_integ[k] = di;
                }
                // τ = Tᵀ m: τ_k = b_k m_k + a_{k+1} m_{k+1} (same arm).
                self.transmissions
                    .joint_torque_from_motor(&self.motor_torque, &mut self.tau);
            }
        }
        // Gravity in base coordinates.
        let r0 = self.scratch.kin.world_from_body[0];
        let g_base = r0.transpose() * Vector3::new(0.0, 0.0, self.gravity);
        let motors = cmd.joints == JointInput::Motors;
        let joints = self.prescribed[..n]
            .iter_mut()
            .zip(&self.ideal_velocity[..n])
            .zip(&mut self.ddq[6..6 + n]);
        for ((prescribed, &ideal), ddq) in joints {
            *prescribed = motors && ideal;
            *ddq = 0.0; // prescribed joints keep their rate
        }
        let ok = self.mb.forward(
            &mut self.scratch,
            &g_base,
            &self.tau,
            &self.f_ext,
            &self.prescribed,
            &mut self.ddq,
        );
        if !ok {
            // A singular mass matrix cannot happen for validated bodies; freeze rather than NaN.
            dx.iter_mut().for_each(|v| *v = 0.0);
            return;
        }
        // The base's 13 entries as one slice each (constant indices need no checks then).
        let (xb, dxb) = (&x[..Layout::TH], &mut dx[..Layout::TH]);
        // Kinematics of the base: ṗ = R v_b, q̇ = ½ q ⊗ (0, ω_b).
        let v_b = Vector3::new(xb[Layout::V], xb[Layout::V + 1], xb[Layout::V + 2]);
        let p_dot = r0 * v_b;
        dxb[..3].copy_from_slice(p_dot.as_slice());
        let (qw, qx, qy, qz) = (
            xb[Layout::Q],
            xb[Layout::Q + 1],
            xb[Layout::Q + 2],
            xb[Layout::Q + 3],
        );
        let (wx, wy, wz) = (xb[Layout::W], xb[Layout::W + 1], xb[Layout::W + 2]);
        dxb[Layout::Q] = 0.5 * (-qx * wx - qy * wy - qz * wz);
        dxb[Layout::Q + 1] = 0.5 * (qw * wx + qy * wz - qz * wy);
        dxb[Layout::Q + 2] = 0.5 * (qw * wy + qz * wx - qx * wz);
        dxb[Layout::Q + 3] = 0.5 * (qw * wz + qx * wy - qy * wx);
        // Body-coordinate spatial acceleration is the rate of the body-coordinate velocity.
        dxb[Layout::W..Layout::W + 3].copy_from_slice(&self.ddq[..3]);
        dxb[Layout::V..Layout::V + 3].copy_from_slice(&self.ddq[3..6]);
        let (d_theta, d_rate) = dx[Layout::TH..Layout::TH + 2 * n].split_at_mut(n);
        let ddq_joints = &self.ddq[6..6 + n];
        // Two interleaved copies of a few entries: one loop, not two library memcpy calls.
        #[allow(clippy::manual_memcpy)]
        for k in 0..n {
            d_theta[k] = dth[k];
            d_rate[k] = ddq_joints[k];
        }
    }
}
