//! The simulated vehicle: full 3D rigid-body dynamics of the aerial manipulator, its actuators,
//! ground contact, measurements and injected faults.
//!
//! Pure: time is the simulator's own, advanced by [`Sim::step`]; nothing reads a clock, the disk
//! or a channel. The simulator never uses `flatness/` or `link/`: it is the independent plant that
//! checks them. The two models are fixed in CONVENTIONS §5 and documented in `docs/simulation.md`.

pub mod multibody;
pub(crate) mod rng;
pub mod sensors;
pub mod spatial;

use crate::vehicle::{ActuatorKind, Vehicle, GRAVITY};
use multibody::{Body, Multibody, Scratch};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
pub use rng::Rng;
use spatial::{Force, Inertia, Motion};
use std::fmt;

/// Which simulation model (CONVENTIONS §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelKind {
    /// Protocentric, exact parameters, ideal actuators, exact undelayed state.
    Ideal,
    /// The real testbed's imperfections: actuator lags and limits, the belt, the 6 cm offset,
    /// ±5 % mass and inertia mismatch, encoders, measurement noise and latency.
    Realistic,
}

impl ModelKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Ideal => "ideal",
            Self::Realistic => "realistic",
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The realistic model's fixed imperfections (CONVENTIONS §5). Not to be tuned.
pub mod realistic {
    use nalgebra::{UnitQuaternion, Vector3};

    /// Mass and inertia mismatch: each body's mass and inertia scaled by 1 + U(−a, a).
    pub const MASS_MISMATCH: f64 = 0.05;
    /// The testbed's first joint sits this far below the VTOL CoM, along +z0 [m].
    pub const ATTACHMENT_OFFSET_Z: f64 = 0.06;
    /// Servo speed-response time constant [s]: the command is followed through a first-order
    /// filter with this time constant.
    pub const SERVO_TIME_CONSTANT: f64 = 0.02;
    /// Time constant of the servo's inner PI velocity loop on its load [s]: stiff, as a geared
    /// servo whose reflected rotor inertia dwarfs the link's.
    pub const SERVO_INNER_TIME_CONSTANT: f64 = 0.002;
    /// Integral corner of the servo's PI velocity loop [1/s].
    pub const SERVO_INTEGRAL_RATE: f64 = 5.0;
    /// Encoder resolution [ticks/rev].
    pub const ENCODER_TICKS: f64 = 4096.0;
    /// Dynamixel velocity unit: 0.229 rpm [rad/s].
    pub const VELOCITY_UNIT: f64 = 0.229 * std::f64::consts::TAU / 60.0;
    /// Measured-state latency [s].
    pub const STATE_LATENCY: f64 = 0.005;
    /// Measured-state noise σ: position [m], velocity [m/s], attitude [rad], rate [rad/s].
    pub const NOISE_POSITION: f64 = 0.001;
    pub const NOISE_VELOCITY: f64 = 0.01;
    pub const NOISE_ATTITUDE: f64 = 0.3 * std::f64::consts::PI / 180.0;
    pub const NOISE_RATE: f64 = 0.01;

    /// The real chain (CONVENTIONS §5, after the estimator issue): motion capture at 120 Hz with
    /// 1 mm / 0.3° noise and 8 ms latency, and an IMU at 1 kHz, into the UKF.
    pub const MOCAP_RATE: f64 = 120.0;
    pub const MOCAP_LATENCY: f64 = 0.008;
    pub const MOCAP_NOISE_POSITION: f64 = 0.001;
    pub const MOCAP_NOISE_ATTITUDE: f64 = 0.3 * std::f64::consts::PI / 180.0;
    pub const IMU_RATE: f64 = 1000.0;
    /// IMU white noise per sample: gyro [rad/s], accelerometer [m/s²]. §5 gives none; these are
    /// a hobby-grade MEMS IMU's (the estimator issue's note).
    pub const IMU_GYRO_NOISE: f64 = 0.003;
    pub const IMU_ACCEL_NOISE: f64 = 0.05;
    /// Constant IMU biases, each axis drawn per seed from U(−b, b): gyro [rad/s], accel [m/s²].
    pub const IMU_GYRO_BIAS: f64 = 0.02;
    pub const IMU_ACCEL_BIAS: f64 = 0.15;

    /// The IMU's constant biases for a seed: gyro [rad/s] and accelerometer [m/s²] (the same
    /// for the HIL's IMU and the in-process chain's).
    pub fn imu_biases(seed: u64) -> (Vector3<f64>, Vector3<f64>) {
        let mut r = super::Rng::new(seed ^ 0x1A2B);
        let mut v = |a: f64| Vector3::new(r.symmetric(a), r.symmetric(a), r.symmetric(a));
        let g = v(IMU_GYRO_BIAS);
        (g, v(IMU_ACCEL_BIAS))
    }

    /// What an ideal accelerometer on the base reads: the specific force in the body frame,
    /// f = R⁻¹ (a − g), with g = (0, 0, +9.81) in NED [m/s²].
    pub fn specific_force(
        world_from_body: &UnitQuaternion<f64>,
        accel_in_world: &Vector3<f64>,
    ) -> Vector3<f64> {
        let g = Vector3::new(0.0, 0.0, crate::vehicle::GRAVITY);
        world_from_body.inverse() * (accel_in_world - g)
    }
}

/// Ground contact parameters (compliant point contacts on z = 0).
pub mod contact {
    /// Normal stiffness per contact point [N/m]: a 1.6 kg vehicle sinks 1.3 mm on four feet.
    pub const STIFFNESS: f64 = 3000.0;
    /// Normal damping per contact point [N s/m] (about 0.7 of critical for a quarter vehicle).
    pub const DAMPING: f64 = 40.0;
    /// Coulomb friction coefficient.
    pub const FRICTION: f64 = 0.8;
    /// Below this sliding speed friction is viscous (regularised Coulomb) [m/s]. Smaller makes
    /// the feet stiff in shear: with 0.36 m legs, 0.02 m/s puts the base's pitch mode at RK4's
    /// stability limit at 1 kHz.
    pub const SLIP_SPEED: f64 = 0.1;
    /// A touchdown faster than this is a hard landing [m/s].
    pub const HARD_LANDING_SPEED: f64 = 1.0;
}

/// Simulator configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    pub model: ModelKind,
    /// Seed of the mass mismatch and the measurement noise.
    pub seed: u64,
    /// Physics rate [Hz], default 1000.
    pub physics_rate: f64,
    /// Gravity [m/s²] along +z_W, default 9.81 (tests turn it off).
    pub gravity: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            model: ModelKind::Ideal,
            seed: 1,
            physics_rate: 1000.0,
            gravity: GRAVITY,
        }
    }
}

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
}

/// What the simulator reports, not hides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimEvent {
    /// A landing-gear foot touched down at this normal speed [m/s].
    Touchdown { t: f64, foot: usize, speed: f64 },
    /// A touchdown above [`contact::HARD_LANDING_SPEED`].
    HardLanding { t: f64, foot: usize, speed: f64 },
    /// Every foot left the ground.
    LiftOff { t: f64 },
    /// An arm link's end touched the ground.
    ArmStrike { t: f64, link: usize, speed: f64 },
    /// A rotor hub touched the ground: the vehicle has crashed.
    Crash { t: f64, rotor: usize, speed: f64 },
}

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

/// One joint's actuator, as simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Servo {
    kind: ActuatorKind,
    /// Motor angle φ_k = a θ_{k−1} + b θ_k (a is 0 for the first joint of an arm).
    a: f64,
    b: f64,
    first: bool,
    velocity_limit: f64,
    torque_limit: f64,
    /// PI velocity-loop gains [N m s/rad], [N m/rad].
    k_p: f64,
    k_i: f64,
}

/// What a ground-contact point is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ContactKind {
    Foot,
    LinkEnd,
    /// A rotor hub: only touches the ground in a crash.
    Rotor,
}

/// A ground-contact point on a body.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ContactPoint {
    body: usize,
    point: Vector3<f64>,
    /// Foot, link or rotor index.
    index: usize,
    kind: ContactKind,
}

/// The plant: constant model plus preallocated scratch.
#[derive(Debug, Clone)]
struct Plant {
    mb: Multibody,
    kind: ModelKind,
    servos: Vec<Servo>,
    rotor_positions: Vec<Vector3<f64>>,
    spins: Vec<f64>,
    k_f: f64,
    drag_ratio: f64,
    rotor_speed_max: f64,
    rotor_time_constant: f64,
    d_g: Vector3<f64>,
    gravity: f64,
    contacts: Vec<ContactPoint>,
    scratch: Scratch,
    f_ext: Vec<Force>,
    ddq: Vec<f64>,
    tau: Vec<f64>,
    motor_torque: Vec<f64>,
    /// Joints whose rate the ideal model prescribes (velocity servos tracking exactly).
    ideal_velocity: Vec<bool>,
    /// Per derivative call: the joints prescribed under the current commands.
    prescribed: Vec<bool>,
    /// Joint-rate jumps of the ideal servos at a command change.
    jump: Vec<f64>,
}

/// State layout in the flat vector.
#[derive(Debug, Clone, Copy)]
struct Layout {
    n: usize,
    r: usize,
}

impl Layout {
    const P: usize = 0;
    const Q: usize = 3;
    const W: usize = 7;
    const V: usize = 10;
    const TH: usize = 13;
    fn dth(&self) -> usize {
        13 + self.n
    }
    fn rotor(&self) -> usize {
        13 + 2 * self.n
    }
    fn integ(&self) -> usize {
        13 + 2 * self.n + self.r
    }
    /// The servos' filtered velocity references.
    fn vref(&self) -> usize {
        13 + 3 * self.n + self.r
    }
    fn len(&self) -> usize {
        13 + 4 * self.n + self.r
    }
}

/// Capacity of the event ring.
const EVENTS: usize = 64;

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Sim {
    plant: Plant,
    layout: Layout,
    config: SimConfig,
    h: f64,
    t: f64,
    x: Vec<f64>,
    k: [Vec<f64>; 4],
    xt: Vec<f64>,
    cmd: Commands,
    faults: Faults,
    rng: Rng,
    /// Past true samples for the latency, newest at `ring_head`.
    ring: Vec<Measurement>,
    ring_head: usize,
    latency_steps: usize,
    measurement: Measurement,
    truth: TrueState,
    in_contact: Vec<bool>,
    events: [Option<SimEvent>; EVENTS],
    event_count: usize,
    battery_voltage: f64,
    stuck_speed: f64,
}

/// Battery: a 4S LiPo at 16.0 V under load; 0 V when cut.
const BATTERY_VOLTAGE: f64 = 16.0;

impl Sim {
    /// Builds the simulated vehicle at rest on the ground in the vehicle file's rest pose, at
    /// x = y = 0.
    pub fn new(vehicle: &Vehicle, config: SimConfig) -> Self {
        let mut rng = Rng::new(config.seed);
        let realistic = config.model == ModelKind::Realistic;
        let scale = |rng: &mut Rng| {
            if realistic {
                1.0 + rng.symmetric(realistic::MASS_MISMATCH)
            } else {
                1.0
            }
        };
        // Bodies: base, then each arm's links.
        let mut bodies = Vec::with_capacity(1 + vehicle.link_count());
        let mut base_inertia = Inertia::from_com(
            vehicle.base.mass * scale(&mut rng),
            Vector3::zeros(),
            vehicle.base.inertia * scale(&mut rng),
        );
        let mut servos = Vec::with_capacity(vehicle.link_count());
        let mut contacts: Vec<ContactPoint> = vehicle
            .base
            .feet
            .iter()
            .enumerate()
            .map(|(i, f)| ContactPoint {
                body: 0,
                point: *f,
                index: i,
                kind: ContactKind::Foot,
            })
            .collect();
        let offset_z = if realistic {
            realistic::ATTACHMENT_OFFSET_Z
        } else {
            0.0
        };
        let mut link_index = 0;
        let mut motor_masses: Vec<(usize, f64, Vector3<f64>)> = Vec::new();
        for arm in &vehicle.arms {
            let mut parent = 0usize;
            let mut joint = if realistic {
                Vector3::new(arm.attachment[0], 0.0, arm.attachment[1] + offset_z)
            } else {
                // The ideal model is the protocentric vehicle.
                Vector3::zeros()
            };
            for (j, link) in arm.links.iter().enumerate() {
                let d = Vector3::new(link.d[0], 0.0, link.d[1]);
                let db = link.d_bar();
                let d_bar = Vector3::new(db[0], 0.0, db[1]);
                // Only the pitch inertia is in the file; model the link as a slender body along
                // d̄: full inertia about y and x', a tenth of it about its own axis.
                let axis = if d_bar.norm() > 0.0 {
                    d_bar.normalize()
                } else {
                    Vector3::z()
                };
                let j_link = link.inertia * scale(&mut rng);
                let i_c = (Matrix3::identity() - axis * axis.transpose() * 0.9) * j_link;
                let inertia = Inertia::from_com(link.mass * scale(&mut rng), d, i_c);
                if link.motor_mass > 0.0 {
                    motor_masses.push((parent, link.motor_mass, joint));
                }
                bodies.push(Body {
                    parent: Some(parent),
                    joint_in_parent: joint,
                    inertia,
                    tip: d_bar,
                });
                let (a, b) = link.actuator.transmission.coefficients();
                servos.push(Servo {
                    kind: link.actuator.kind,
                    a,
                    b,
                    first: j == 0,
                    velocity_limit: link.actuator.velocity_limit,
                    torque_limit: link.actuator.torque_limit,
                    k_p: 0.0,
                    k_i: 0.0,
                });
                contacts.push(ContactPoint {
                    body: bodies.len(),
                    point: d_bar,
                    index: link_index,
                    kind: ContactKind::LinkEnd,
                });
                parent = bodies.len();
                joint = d_bar;
                link_index += 1;
            }
        }
        let mut all = Vec::with_capacity(bodies.len() + 1);
        // Motor masses ride on the body before their joint, as point masses.
        for (p, m, at) in &motor_masses {
            if *p == 0 {
                base_inertia += Inertia::point(*m, *at);
            }
        }
        all.push(Body {
            parent: None,
            joint_in_parent: Vector3::zeros(),
            inertia: base_inertia,
            tip: Vector3::zeros(),
        });
        all.extend(bodies);
        for (p, m, at) in &motor_masses {
            if *p > 0 {
                all[*p].inertia += Inertia::point(*m, *at);
            }
        }
        for (i, p) in vehicle.rotors.positions.iter().enumerate() {
            contacts.push(ContactPoint {
                body: 0,
                point: p + vehicle.base.d_g,
                index: i,
                kind: ContactKind::Rotor,
            });
        }
        let mb = Multibody { bodies: all };
        let n = mb.joints();
        let r = vehicle.rotors.count();
        let layout = Layout { n, r };
        let scratch = mb.scratch();
        let nb = mb.bodies.len();
        let mut plant = Plant {
            kind: config.model,
            servos,
            rotor_positions: vehicle
                .rotors
                .positions
                .iter()
                .map(|p| p + vehicle.base.d_g)
                .collect(),
            spins: vehicle.rotors.spins.clone(),
            k_f: vehicle.rotors.k_f,
            drag_ratio: vehicle.rotors.drag_ratio,
            rotor_speed_max: vehicle.rotors.speed_for_thrust(vehicle.rotors.thrust_max),
            rotor_time_constant: vehicle.rotors.time_constant,
            d_g: vehicle.base.d_g,
            gravity: config.gravity,
            contacts,
            scratch,
            f_ext: vec![Force::ZERO; nb],
            ddq: vec![0.0; 6 + n],
            tau: vec![0.0; n],
            motor_torque: vec![0.0; n],
            ideal_velocity: vec![false; n],
            prescribed: vec![false; n],
            jump: vec![0.0; n],
            mb,
        };
        for (k, s) in plant.servos.iter().enumerate() {
            plant.ideal_velocity[k] =
                config.model == ModelKind::Ideal && s.kind == ActuatorKind::Velocity;
        }

        // Initial state: at rest in the rest pose, sunk to the contacts' static deflection.
        let mut x = vec![0.0; layout.len()];
        let n_feet = vehicle.base.feet.len() as f64;
        let weight: f64 = plant.mb.bodies.iter().map(|b| b.inertia.m).sum::<f64>() * config.gravity;
        x[Layout::P + 2] = vehicle.rest.z0 + weight / (n_feet * contact::STIFFNESS);
        x[Layout::Q] = 1.0;
        let mut k = 0;
        for pose in &vehicle.rest.q {
            let mut prev = 0.0;
            for q in pose {
                x[Layout::TH + k] = q - prev;
                prev = *q;
                k += 1;
            }
        }
        plant.tune_servos(&x, &layout);

        let h = 1.0 / config.physics_rate;
        let latency_steps = if realistic {
            (realistic::STATE_LATENCY * config.physics_rate).round() as usize
        } else {
            0
        };
        let empty = Measurement {
            stamp: 0.0,
            available: true,
            p0_in_world: Vector3::zeros(),
            world_from_body: UnitQuaternion::identity(),
            v0_in_world: Vector3::zeros(),
            omega_in_body: Vector3::zeros(),
            theta: vec![0.0; n],
            dtheta: vec![0.0; n],
            motor_angle: vec![0.0; n],
            motor_velocity: vec![0.0; n],
            rotor_speed: vec![0.0; r],
            contacts: vec![false; plant.contacts.len()],
            battery_voltage: BATTERY_VOLTAGE,
        };
        let truth = TrueState::zeros(n, r);
        let len = layout.len();
        let mut sim = Sim {
            in_contact: vec![false; plant.contacts.len()],
            plant,
            layout,
            config,
            h,
            t: 0.0,
            x,
            k: [
                vec![0.0; len],
                vec![0.0; len],
                vec![0.0; len],
                vec![0.0; len],
            ],
            xt: vec![0.0; len],
            cmd: Commands::idle(vehicle),
            faults: Faults::default(),
            rng,
            ring: vec![empty.clone(); latency_steps + 1],
            ring_head: 0,
            latency_steps,
            measurement: empty,
            truth,
            events: [None; EVENTS],
            event_count: 0,
            battery_voltage: BATTERY_VOLTAGE,
            stuck_speed: 0.0,
        };
        sim.reset_history();
        sim
    }

    /// Fills the latency history with the current true state, so that the first measurements
    /// describe it (and not an empty buffer).
    fn reset_history(&mut self) {
        self.update_contacts(false);
        self.observe();
        let newest = self.ring[self.ring_head].clone();
        for i in 0..self.ring.len() {
            self.ring[i].clone_from(&newest);
        }
        self.measurement.clone_from(&newest);
    }

    /// Overrides the initial state: P0 position [m] and velocity [m/s] in the world, attitude,
    /// body rates [rad/s], relative joint angles [rad] and rates [rad/s].
    #[allow(clippy::too_many_arguments)]
    pub fn set_state(
        &mut self,
        p0_in_world: Vector3<f64>,
        v0_in_world: Vector3<f64>,
        world_from_body: UnitQuaternion<f64>,
        omega_in_body: Vector3<f64>,
        theta: &[f64],
        dtheta: &[f64],
    ) {
        let l = self.layout;
        self.x[Layout::P..Layout::P + 3].copy_from_slice(p0_in_world.as_slice());
        let q = world_from_body.quaternion();
        self.x[Layout::Q..Layout::Q + 4].copy_from_slice(&[q.w, q.i, q.j, q.k]);
        self.x[Layout::W..Layout::W + 3].copy_from_slice(omega_in_body.as_slice());
        let v_body = world_from_body.inverse() * v0_in_world;
        self.x[Layout::V..Layout::V + 3].copy_from_slice(v_body.as_slice());
        self.x[Layout::TH..Layout::TH + l.n].copy_from_slice(theta);
        self.x[l.dth()..l.dth() + l.n].copy_from_slice(dtheta);
        self.reset_history();
    }

    /// Time [s].
    pub fn time(&self) -> f64 {
        self.t
    }
    /// Physics step [s].
    pub fn step_size(&self) -> f64 {
        self.h
    }
    pub fn config(&self) -> &SimConfig {
        &self.config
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
        self.faults = faults;
    }

    /// The latest measurement, or `None` once the state stream has dropped.
    pub fn measurement(&self) -> Option<&Measurement> {
        self.measurement.available.then_some(&self.measurement)
    }

    /// The true state (ground truth).
    pub fn truth(&self) -> &TrueState {
        &self.truth
    }

    /// The true attachment of arm `arm`'s first joint in F0, as (x, z) [m] (the realistic model
    /// adds its offset).
    pub fn attachment(&self, arm: usize) -> [f64; 2] {
        let mut seen = 0;
        for b in &self.plant.mb.bodies[1..] {
            if b.parent == Some(0) {
                if seen == arm {
                    return [b.joint_in_parent.x, b.joint_in_parent.z];
                }
                seen += 1;
            }
        }
        [0.0, 0.0]
    }

    /// Motor torques [N m] of the last derivative evaluation (joint-motor mode).
    pub fn motor_torques(&self) -> &[f64] {
        &self.plant.motor_torque
    }

    /// Total mass of the simulated bodies [kg] (with the realistic model's mismatch).
    pub fn total_mass(&self) -> f64 {
        self.plant.mb.bodies.iter().map(|b| b.inertia.m).sum()
    }

    /// The multibody model and its scratch, for dynamics checks.
    pub fn multibody(&mut self) -> (&Multibody, &mut Scratch) {
        (&self.plant.mb, &mut self.plant.scratch)
    }

    /// Events so far (touchdowns, lift-offs, hard landings, arm strikes), oldest first; the ring
    /// keeps the last 64.
    pub fn events(&self) -> impl Iterator<Item = &SimEvent> {
        let n = self.event_count.min(EVENTS);
        let start = self.event_count - n;
        (start..self.event_count).filter_map(move |i| self.events[i % EVENTS].as_ref())
    }
    /// Number of events ever recorded.
    pub fn event_count(&self) -> usize {
        self.event_count
    }

    /// Kinetic and potential energy [J], and world linear and angular momentum, of the true state.
    pub fn energy_and_momentum(&mut self) -> (f64, f64, Vector3<f64>, Vector3<f64>) {
        let x = std::mem::take(&mut self.x);
        self.plant.kinematics(&x, &self.layout);
        self.x = x;
        let (kin, pot) = self
            .plant
            .mb
            .energy(&self.plant.scratch.kin, self.config.gravity);
        let (l, a) = self.plant.mb.momentum(&self.plant.scratch.kin);
        (kin, pot, l, a)
    }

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

    /// The ideal model's actuators take their commanded values at once.
    fn apply_ideal_commands(&mut self) {
        if self.config.model != ModelKind::Ideal {
            return;
        }
        let l = self.layout;
        let powered = !self.faults.battery_cut;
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
                let a = if s.first { 0.0 } else { s.a };
                (motor - a * prev_rate) / s.b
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

    fn push_event(&mut self, e: SimEvent) {
        self.events[self.event_count % EVENTS] = Some(e);
        self.event_count += 1;
    }

    /// Contact flags and events from the current state.
    fn update_contacts(&mut self, report: bool) {
        let x = std::mem::take(&mut self.x);
        self.plant.kinematics(&x, &self.layout);
        self.x = x;
        let feet_down = |s: &Sim| {
            s.in_contact
                .iter()
                .zip(&s.plant.contacts)
                .any(|(c, p)| *c && p.kind == ContactKind::Foot)
        };
        let was_on_ground = feet_down(self);
        for i in 0..self.plant.contacts.len() {
            let cp = self.plant.contacts[i];
            let (pos, vel) = self.plant.point_state(&cp);
            let touching = pos.z > 0.0;
            if report && touching && !self.in_contact[i] {
                let speed = vel.z.max(0.0);
                let e = if cp.kind == ContactKind::LinkEnd {
                    SimEvent::ArmStrike {
                        t: self.t,
                        link: cp.index,
                        speed,
                    }
                } else if cp.kind == ContactKind::Rotor {
                    SimEvent::Crash {
                        t: self.t,
                        rotor: cp.index,
                        speed,
                    }
                } else if speed > contact::HARD_LANDING_SPEED {
                    SimEvent::HardLanding {
                        t: self.t,
                        foot: cp.index,
                        speed,
                    }
                } else {
                    SimEvent::Touchdown {
                        t: self.t,
                        foot: cp.index,
                        speed,
                    }
                };
                self.push_event(e);
            }
            self.in_contact[i] = touching;
        }
        let on_ground = feet_down(self);
        if report && was_on_ground && !on_ground {
            self.push_event(SimEvent::LiftOff { t: self.t });
        }
    }

    /// Updates the truth and the measurement from the current state (kinematics already done).
    fn observe(&mut self) {
        let l = self.layout;
        let x = &self.x;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            x[Layout::Q],
            x[Layout::Q + 1],
            x[Layout::Q + 2],
            x[Layout::Q + 3],
        ));
        let v_body = Vector3::new(x[Layout::V], x[Layout::V + 1], x[Layout::V + 2]);
        let tr = &mut self.truth;
        tr.t = self.t;
        tr.p0_in_world = Vector3::new(x[0], x[1], x[2]);
        tr.world_from_body = q;
        tr.v0_in_world = q * v_body;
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

        // The newest true sample goes into the latency ring.
        self.ring_head = (self.ring_head + 1) % self.ring.len();
        let realistic = self.config.model == ModelKind::Realistic;
        {
            let m = &mut self.ring[self.ring_head];
            m.stamp = tr.t;
            m.available = true;
            m.p0_in_world = tr.p0_in_world;
            m.world_from_body = tr.world_from_body;
            m.v0_in_world = tr.v0_in_world;
            m.omega_in_body = tr.omega_in_body;
            m.rotor_speed.copy_from_slice(&tr.rotor_speed);
            m.contacts.copy_from_slice(&self.in_contact);
            m.battery_voltage = self.battery_voltage;
            // Encoders read the motors: φ = T θ, quantised in the realistic model.
            let mut prev = (0.0, 0.0);
            for k in 0..l.n {
                let s = &self.plant.servos[k];
                let a = if s.first { 0.0 } else { s.a };
                let mut phi = a * prev.0 + s.b * tr.theta[k];
                let mut dphi = a * prev.1 + s.b * tr.dtheta[k];
                if realistic {
                    let tick = std::f64::consts::TAU / realistic::ENCODER_TICKS;
                    phi = (phi / tick).round() * tick;
                    dphi = (dphi / realistic::VELOCITY_UNIT).round() * realistic::VELOCITY_UNIT;
                }
                m.motor_angle[k] = phi;
                m.motor_velocity[k] = dphi;
                prev = (tr.theta[k], tr.dtheta[k]);
            }
            // θ = T⁻¹ φ, from the encoder readings.
            let mut prev = (0.0, 0.0);
            for k in 0..l.n {
                let s = &self.plant.servos[k];
                let a = if s.first { 0.0 } else { s.a };
                m.theta[k] = (m.motor_angle[k] - a * prev.0) / s.b;
                m.dtheta[k] = (m.motor_velocity[k] - a * prev.1) / s.b;
                prev = (m.theta[k], m.dtheta[k]);
            }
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
        if realistic {
            let r = &mut self.rng;
            let mut noise = |s: f64| Vector3::new(r.gauss() * s, r.gauss() * s, r.gauss() * s);
            m.p0_in_world += noise(realistic::NOISE_POSITION);
            m.v0_in_world += noise(realistic::NOISE_VELOCITY);
            m.omega_in_body += noise(realistic::NOISE_RATE);
            let tilt = noise(realistic::NOISE_ATTITUDE);
            m.world_from_body *= UnitQuaternion::from_scaled_axis(tilt);
        }
    }
}

impl Plant {
    /// Kinematics of the state `x` into the scratch.
    fn kinematics(&mut self, x: &[f64], l: &Layout) {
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
        self.mb.kinematics(
            &r,
            &p,
            &v,
            &x[Layout::TH..Layout::TH + l.n],
            &x[l.dth()..l.dth() + l.n],
            &mut self.scratch.kin,
        );
    }

    /// World position and velocity of a contact point (kinematics already done).
    fn point_state(&self, cp: &ContactPoint) -> (Vector3<f64>, Vector3<f64>) {
        let kin = &self.scratch.kin;
        let r = &kin.world_from_body[cp.body];
        let v = &kin.v[cp.body];
        (
            kin.origin_in_world[cp.body] + r * cp.point,
            r * (v.v + v.w.cross(&cp.point)),
        )
    }

    /// Servo inner-loop PI gains for a 2 ms response on the load each motor sees at the rest pose
    /// with a free base: J_k = 1 / (T M⁻¹ Tᵀ)_kk.
    fn tune_servos(&mut self, x: &[f64], l: &Layout) {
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
            let mut row = vec![0.0; n];
            row[k] = s.b;
            if !s.first {
                row[k - 1] = s.a;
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

    /// dx/dt at state `x`, `dt` after the commands were set.
    #[allow(clippy::too_many_arguments)]
    fn derivative(
        &mut self,
        l: &Layout,
        cmd: &Commands,
        faults: &Faults,
        stuck_speed: f64,
        dt: f64,
        x: &[f64],
        dx: &mut [f64],
    ) {
        self.kinematics(x, l);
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
                for i in 0..l.r {
                    let w = x[l.rotor() + i];
                    let thrust = self.k_f * w * w;
                    let mut f =
                        Force::at_point(Vector3::new(0.0, 0.0, -thrust), &self.rotor_positions[i]);
                    // Drag torque opposes the propeller's spin.
                    f.n.z -= self.spins[i] * self.drag_ratio * thrust;
                    self.f_ext[0] += f;
                    dx[l.rotor() + i] = if faults.stuck_rotor == Some(i) {
                        (stuck_speed - w) / self.rotor_time_constant
                    } else if realistic {
                        let target = if powered { cmd.rotor_speed[i] } else { 0.0 };
                        (target.clamp(0.0, self.rotor_speed_max) - w) / self.rotor_time_constant
                    } else {
                        0.0
                    };
                }
            }
        }
        // Ground contact.
        for cp in &self.contacts {
            let (pos, vel) = self.point_state(cp);
            if pos.z <= 0.0 {
                continue;
            }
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
                let mut prev_rate = 0.0;
                for k in 0..n {
                    let s = self.servos[k];
                    let a = if s.first { 0.0 } else { s.a };
                    let dphi = a * prev_rate + s.b * dth[k];
                    prev_rate = dth[k];
                    let alive = powered && faults.stalled_joint != Some(k);
                    let mut m = 0.0;
                    let mut di = 0.0;
                    let mut dv = 0.0;
                    if alive && !self.prescribed[k] {
                        match s.kind {
                            ActuatorKind::Torque => {
                                m = cmd.joint[k].clamp(-s.torque_limit, s.torque_limit);
                            }
                            ActuatorKind::Velocity => {
                                // The command through the servo's first-order response, then its
                                // stiff PI velocity loop, with the motor's speed–torque line: no
                                // torque is left at the no-load speed.
                                let target =
                                    cmd.joint[k].clamp(-s.velocity_limit, s.velocity_limit);
                                let v_ref = x[l.vref() + k];
                                dv = (target - v_ref) / realistic::SERVO_TIME_CONSTANT;
                                let e = v_ref - dphi;
                                let raw = s.k_p * e + s.k_i * x[l.integ() + k];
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
                        dv = -x[l.vref() + k] / realistic::SERVO_TIME_CONSTANT;
                    }
                    dx[l.vref() + k] = dv;
                    self.motor_torque[k] = m;
                    dx[l.integ() + k] = di;
                }
                // τ = Tᵀ m: τ_k = b_k m_k + a_{k+1} m_{k+1} (same arm).
                for k in 0..n {
                    let s = self.servos[k];
                    let mut tau = s.b * self.motor_torque[k];
                    if k + 1 < n && !self.servos[k + 1].first {
                        tau += self.servos[k + 1].a * self.motor_torque[k + 1];
                    }
                    self.tau[k] = tau;
                }
            }
        }
        // Gravity in base coordinates.
        let r0 = self.scratch.kin.world_from_body[0];
        let g_base = r0.transpose() * Vector3::new(0.0, 0.0, self.gravity);
        let motors = cmd.joints == JointInput::Motors;
        for k in 0..n {
            self.prescribed[k] = motors && self.ideal_velocity[k];
            self.ddq[6 + k] = 0.0; // prescribed joints keep their rate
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
        // Kinematics of the base: ṗ = R v_b, q̇ = ½ q ⊗ (0, ω_b).
        let v_b = Vector3::new(x[Layout::V], x[Layout::V + 1], x[Layout::V + 2]);
        let p_dot = r0 * v_b;
        dx[..3].copy_from_slice(p_dot.as_slice());
        let (qw, qx, qy, qz) = (
            x[Layout::Q],
            x[Layout::Q + 1],
            x[Layout::Q + 2],
            x[Layout::Q + 3],
        );
        let (wx, wy, wz) = (x[Layout::W], x[Layout::W + 1], x[Layout::W + 2]);
        dx[Layout::Q] = 0.5 * (-qx * wx - qy * wy - qz * wz);
        dx[Layout::Q + 1] = 0.5 * (qw * wx + qy * wz - qz * wy);
        dx[Layout::Q + 2] = 0.5 * (qw * wy + qz * wx - qx * wz);
        dx[Layout::Q + 3] = 0.5 * (qw * wz + qx * wy - qy * wx);
        // Body-coordinate spatial acceleration is the rate of the body-coordinate velocity.
        dx[Layout::W..Layout::W + 3].copy_from_slice(&self.ddq[..3]);
        dx[Layout::V..Layout::V + 3].copy_from_slice(&self.ddq[3..6]);
        for k in 0..n {
            dx[Layout::TH + k] = dth[k];
            dx[l.dth() + k] = self.ddq[6 + k];
        }
    }
}

#[cfg(test)]
mod tests;
