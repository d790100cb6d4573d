//! What drives the simulated vehicle: its commands (base and joints), and the faults injected
//! into it.

use super::*;

/// What drives the base.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BaseInput {
    /// Rotor speed commands [rad/s], as the VTOL link sends them.
    RotorSpeeds,
    /// An ideal wrench: u_t along −z0 through P_G, and u_r (open-loop replay).
    Wrench,
}

/// What drives the joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointInput {
    /// Per motor, in its own kind: a velocity [rad/s] or a torque [N m] at the motor.
    Motors,
    /// Joint torques [N m] applied directly, whatever the actuators (open-loop replay).
    JointTorques,
}

/// Commands, held until the next call of [`Sim::set_commands`]. Wrench and joint-torque values
/// may carry a slope, so that a replay holds its inputs to first order between rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Commands {
    pub base: BaseInput,
    pub rotor_speed: Vec<f64>,
    pub u_t: f64,
    pub u_r: Vector3<f64>,
    pub joints: JointInput,
    /// Motor command (velocity or torque, per actuator kind) or joint torque, per joint.
    pub joint: Vec<f64>,
    /// d/dt of u_t [N/s], u_r [N m/s] and joint torques [N m/s], for first-order hold.
    pub u_t_slope: f64,
    pub u_r_slope: Vector3<f64>,
    pub joint_slope: Vec<f64>,
}

impl Commands {
    /// Everything off: rotors stopped, motors at zero velocity or torque.
    pub fn idle(vehicle: &Vehicle) -> Self {
        let n = vehicle.link_count();
        Self {
            base: BaseInput::RotorSpeeds,
            rotor_speed: vec![0.0; vehicle.rotors.count()],
            u_t: 0.0,
            u_r: Vector3::zeros(),
            joints: JointInput::Motors,
            joint: vec![0.0; n],
            u_t_slope: 0.0,
            u_r_slope: Vector3::zeros(),
            joint_slope: vec![0.0; n],
        }
    }
}

/// Injected faults, for the loop's failsafe tests. Plain parameters: set them at any time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// The measured state stops updating (same sample repeated).
    pub state_freeze: bool,
    /// The measured state stops arriving (no sample).
    pub state_drop: bool,
    /// This rotor's speed sticks at its value when the fault starts.
    pub stuck_rotor: Option<usize>,
    /// This joint's servo shuts down (overload): its motor gives no torque.
    pub stalled_joint: Option<usize>,
    /// The battery is disconnected: rotors spin down, servos go limp.
    pub battery_cut: bool,
    /// A point mass [kg] rigidly attached at the end effector (the last link's tip) of the first
    /// arm: a grasped payload. 0 by default.
    pub payload_kg: f64,
}

impl Sim {
    /// Holds new commands until the next call. Allocation-free.
    pub fn set_commands(&mut self, cmd: &Commands) {
        self.cmd.base = cmd.base;
        self.cmd.rotor_speed.copy_from_slice(&cmd.rotor_speed);
        self.cmd.u_t = cmd.u_t;
        self.cmd.u_r = cmd.u_r;
        self.cmd.joints = cmd.joints;
        self.cmd.joint.copy_from_slice(&cmd.joint);
        self.cmd.u_t_slope = cmd.u_t_slope;
        self.cmd.u_r_slope = cmd.u_r_slope;
        self.cmd.joint_slope.copy_from_slice(&cmd.joint_slope);
        self.apply_ideal_commands();
    }

    /// The ideal model's actuators take their commanded values at once; so do the realistic
    /// model's rotors and velocity servos whose lag is switched off (`SimConfig::without`).
    pub(super) fn apply_ideal_commands(&mut self) {
        let l = self.layout;
        let powered = !self.faults.battery_cut;
        let ideal = self.config.model == ModelKind::Ideal;
        if ideal || self.config.without.rotor_lag {
            for i in 0..l.r {
                if self.faults.stuck_rotor == Some(i) {
                    continue;
                }
                let w = if powered {
                    self.cmd.rotor_speed[i]
                } else {
                    0.0
                };
                self.x[l.rotor() + i] = w.clamp(0.0, self.plant.rotor_speed_max);
            }
        }
        if !ideal && !self.config.without.servo_lag {
            return;
        }
        if self.cmd.joints != JointInput::Motors {
            return;
        }
        // Velocity servos track their command exactly: set the joint rates, and let the rest of
        // the vehicle take the reaction impulse (momentum is conserved).
        let mut any = false;
        let mut prev_rate = 0.0;
        for k in 0..l.n {
            let s = self.plant.servos[k];
            let current = self.x[l.dth() + k];
            let rate = if self.plant.ideal_velocity[k] {
                let motor = if powered && self.faults.stalled_joint != Some(k) {
                    self.cmd.joint[k]
                } else {
                    0.0
                };
                let prev = if s.first { 0.0 } else { prev_rate };
                s.transmission.joint_from_motor(prev, motor)
            } else {
                current
            };
            self.plant.jump[k] = rate - current;
            any |= self.plant.ideal_velocity[k] && rate != current;
            prev_rate = rate;
        }
        if !any {
            return;
        }
        let x = std::mem::take(&mut self.x);
        self.plant.kinematics(&x, &l);
        self.x = x;
        // The jump changes the velocities: the kinematics no longer describe `x`.
        self.kinematics_of_x = false;
        let p = &mut self.plant;
        for v in p.ddq.iter_mut() {
            *v = 0.0;
        }
        if p.mb
            .velocity_jump(&mut p.scratch, &p.ideal_velocity, &p.jump, &mut p.ddq)
        {
            for k in 0..3 {
                self.x[Layout::W + k] += p.ddq[k];
                self.x[Layout::V + k] += p.ddq[3 + k];
            }
            for k in 0..l.n {
                self.x[l.dth() + k] += if p.ideal_velocity[k] {
                    p.jump[k]
                } else {
                    p.ddq[6 + k]
                };
            }
        }
    }

    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// Sets the faults; takes effect at the next step.
    pub fn set_faults(&mut self, faults: Faults) {
        if faults.stuck_rotor != self.faults.stuck_rotor {
            if let Some(i) = faults.stuck_rotor {
                self.stuck_speed = self.x[self.layout.rotor() + i.min(self.layout.r - 1)];
            }
        }
        if faults.payload_kg != self.faults.payload_kg && faults.payload_kg.is_finite() {
            // The payload rides on the first arm's last link, at its tip: the link's spatial
            // inertia gains a point mass there (the plant's model is otherwise unchanged).
            if let Some(k) = self.plant.payload_body {
                let delta = faults.payload_kg - self.faults.payload_kg;
                let b = &mut self.plant.mb.bodies[k];
                b.inertia += Inertia::point(delta, b.tip);
            }
        }
        self.faults = faults;
    }
}
