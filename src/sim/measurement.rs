//! What the simulator shows: the measured state (with the realistic model's latency,
//! quantisation and noise) and the ground truth.

use super::*;

/// The state as the controller sees it (CONVENTIONS §5).
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Time of the true state this sample describes [s] (older than now by the latency).
    pub stamp: f64,
    /// False once the state stream has dropped (fault).
    pub available: bool,
    pub p0_in_world: Vector3<f64>,
    pub world_from_body: UnitQuaternion<f64>,
    pub v0_in_world: Vector3<f64>,
    pub omega_in_body: Vector3<f64>,
    /// Relative joint angles [rad] and rates [rad/s], from the motor encoders.
    pub theta: Vec<f64>,
    pub dtheta: Vec<f64>,
    /// Motor angles [rad] and rates [rad/s] as the encoders read them.
    pub motor_angle: Vec<f64>,
    pub motor_velocity: Vec<f64>,
    /// Rotor speeds [rad/s].
    pub rotor_speed: Vec<f64>,
    /// Contact flags: the feet, then each link's end in the vehicle's order, then each rotor
    /// hub.
    pub contacts: Vec<bool>,
    /// Battery voltage [V].
    pub battery_voltage: f64,
}

/// The true state (ground truth), for metrics and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct TrueState {
    pub t: f64,
    pub p0_in_world: Vector3<f64>,
    pub world_from_body: UnitQuaternion<f64>,
    pub v0_in_world: Vector3<f64>,
    pub omega_in_body: Vector3<f64>,
    pub theta: Vec<f64>,
    pub dtheta: Vec<f64>,
    pub rotor_speed: Vec<f64>,
    /// World position of each link's distal end (next joint or tip) [m].
    pub link_ends: Vec<Vector3<f64>>,
}

impl TrueState {
    /// A state with `n` joints and `r` rotors, all zero, level (a preallocated buffer).
    pub fn zeros(n: usize, r: usize) -> Self {
        Self {
            t: 0.0,
            p0_in_world: Vector3::zeros(),
            world_from_body: UnitQuaternion::identity(),
            v0_in_world: Vector3::zeros(),
            omega_in_body: Vector3::zeros(),
            theta: vec![0.0; n],
            dtheta: vec![0.0; n],
            rotor_speed: vec![0.0; r],
            link_ends: vec![Vector3::zeros(); n],
        }
    }
}

impl Sim {
    /// Fills the latency history with the current true state, so that the first measurements
    /// describe it (and not an empty buffer).
    pub(super) fn reset_history(&mut self) {
        self.xd.clone_from(&self.x);
        self.update_contacts(false);
        self.observe(1);
        let newest = self.ring[self.ring_head].clone();
        for i in 0..self.ring.len() {
            self.ring[i].clone_from(&newest);
        }
        self.measurement.clone_from(&newest);
    }

    /// Updates the truth and the measurement from the current state (kinematics already done),
    /// after `samples` 1 kHz measurement instants (the last one is shown).
    pub(super) fn observe(&mut self, samples: usize) {
        let l = self.layout;
        let (q, v0_in_world) = pose_of(&self.x);
        let x = &self.x;
        let tr = &mut self.truth;
        tr.t = self.t;
        tr.p0_in_world = Vector3::new(x[0], x[1], x[2]);
        tr.world_from_body = q;
        tr.v0_in_world = v0_in_world;
        tr.omega_in_body = Vector3::new(x[Layout::W], x[Layout::W + 1], x[Layout::W + 2]);
        tr.theta.copy_from_slice(&x[Layout::TH..Layout::TH + l.n]);
        tr.dtheta.copy_from_slice(&x[l.dth()..l.dth() + l.n]);
        tr.rotor_speed
            .copy_from_slice(&x[l.rotor()..l.rotor() + l.r]);
        let kin = &self.plant.scratch.kin;
        for k in 0..l.n {
            let b = &self.plant.mb.bodies[k + 1];
            tr.link_ends[k] = kin.origin_in_world[k + 1] + kin.world_from_body[k + 1] * b.tip;
        }

        // The newest sample goes into the latency ring: the step's end state, or its dense
        // output at the sampled instant inside the step.
        self.ring_head = (self.ring_head + 1) % self.ring.len();
        let realistic = self.config.model == ModelKind::Realistic;
        {
            let (xs, (q, v0_in_world)) = match self.dense {
                Some(_) => (&self.xd, pose_of(&self.xd)),
                None => (&self.x, (tr.world_from_body, tr.v0_in_world)),
            };
            let m = &mut self.ring[self.ring_head];
            m.stamp = tr.t - self.sample_lag;
            m.available = true;
            m.p0_in_world = Vector3::new(xs[0], xs[1], xs[2]);
            m.world_from_body = q;
            m.v0_in_world = v0_in_world;
            m.omega_in_body = Vector3::new(xs[Layout::W], xs[Layout::W + 1], xs[Layout::W + 2]);
            m.rotor_speed
                .copy_from_slice(&xs[l.rotor()..l.rotor() + l.r]);
            m.contacts.copy_from_slice(&self.in_contact);
            m.battery_voltage = self.battery_voltage;
            // Encoders read the motors: φ = T θ, quantised in the realistic model.
            let t = &self.plant.transmissions;
            t.motor_from_joint(&xs[Layout::TH..Layout::TH + l.n], &mut m.motor_angle);
            t.motor_from_joint(&xs[l.dth()..l.dth() + l.n], &mut m.motor_velocity);
            if realistic && !self.config.without.encoders {
                let tick = std::f64::consts::TAU / realistic::ENCODER_TICKS;
                for phi in m.motor_angle.iter_mut() {
                    *phi = (*phi / tick).round() * tick;
                }
                for dphi in m.motor_velocity.iter_mut() {
                    *dphi = (*dphi / realistic::VELOCITY_UNIT).round() * realistic::VELOCITY_UNIT;
                }
            }
            // θ = T⁻¹ φ, from the encoder readings.
            t.joint_from_motor(&m.motor_angle, &mut m.theta);
            t.joint_from_motor(&m.motor_velocity, &mut m.dtheta);
        }
        if self.faults.state_drop {
            self.measurement.available = false;
            return;
        }
        if self.faults.state_freeze {
            return;
        }
        let len = self.ring.len();
        let src = &self.ring[(self.ring_head + len - self.latency_steps % len) % len];
        let m = &mut self.measurement;
        m.stamp = src.stamp;
        m.available = true;
        m.p0_in_world = src.p0_in_world;
        m.world_from_body = src.world_from_body;
        m.v0_in_world = src.v0_in_world;
        m.omega_in_body = src.omega_in_body;
        m.theta.copy_from_slice(&src.theta);
        m.dtheta.copy_from_slice(&src.dtheta);
        m.motor_angle.copy_from_slice(&src.motor_angle);
        m.motor_velocity.copy_from_slice(&src.motor_velocity);
        m.rotor_speed.copy_from_slice(&src.rotor_speed);
        m.contacts.copy_from_slice(&src.contacts);
        m.battery_voltage = src.battery_voltage;
        if realistic && !self.config.without.noise {
            let r = &mut self.rng;
            // The 1 kHz samples inside this step that nobody is shown still draw their noise.
            for _ in 1..samples {
                for _ in 0..12 {
                    r.gauss();
                }
            }
            let k = self.config.sizes.noise_scale();
            let mut noise = |s: f64| {
                let s = s * k;
                Vector3::new(r.gauss() * s, r.gauss() * s, r.gauss() * s)
            };
            m.p0_in_world += noise(realistic::NOISE_POSITION);
            m.v0_in_world += noise(realistic::NOISE_VELOCITY);
            m.omega_in_body += noise(realistic::NOISE_RATE);
            let tilt = noise(realistic::NOISE_ATTITUDE);
            m.world_from_body *= UnitQuaternion::from_scaled_axis(tilt);
        }
    }

    /// The latest measurement, or `None` once the state stream has dropped.
    pub fn measurement(&self) -> Option<&Measurement> {
        self.measurement.available.then_some(&self.measurement)
    }

    /// The true state (ground truth).
    pub fn truth(&self) -> &TrueState {
        &self.truth
    }
}

/// The base's attitude and world velocity in a state vector (its quaternion normalised).
fn pose_of(x: &[f64]) -> (UnitQuaternion<f64>, Vector3<f64>) {
    let q = UnitQuaternion::from_quaternion(Quaternion::new(
        x[Layout::Q],
        x[Layout::Q + 1],
        x[Layout::Q + 2],
        x[Layout::Q + 3],
    ));
    let v_body = Vector3::new(x[Layout::V], x[Layout::V + 1], x[Layout::V + 2]);
    (q, q * v_body)
}
