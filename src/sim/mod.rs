//! The simulated vehicle: full 3D rigid-body dynamics of the aerial manipulator, its actuators,
//! ground contact, measurements and injected faults.
//!
//! Pure: time is the simulator's own, advanced by [`Sim::step`]; nothing reads a clock, the disk
//! or a channel. The simulator never uses `flatness/` or `link/`: it is the independent plant that
//! checks them. The two models are fixed in CONVENTIONS §5 and documented in `docs/simulation.md`.

mod commands;
pub mod contact;
mod dynamics;
mod events;
mod measurement;
mod model;
pub mod multibody;
pub mod realistic;
pub(crate) mod rng;
pub mod sensors;
pub mod spatial;
mod step;

pub use commands::{BaseInput, Commands, Faults, JointInput};
pub use events::SimEvent;
pub use measurement::{Measurement, TrueState};

use crate::vehicle::{ActuatorKind, Transmission, Transmissions, Vehicle, GRAVITY};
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

/// Simulator configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    pub model: ModelKind,
    /// Seed of the mass mismatch and the measurement noise.
    pub seed: u64,
    /// Physics rate [Hz], default 1000. Below 1 kHz the measured state (1 kHz, with its
    /// latency) is sampled inside the steps by RK4's dense output; see
    /// [`SimConfig::FLIGHT_PHYSICS_RATE`].
    pub physics_rate: f64,
    /// Gravity [m/s²] along +z_W, default 9.81 (tests turn it off).
    pub gravity: f64,
    /// Imperfections of the realistic model switched off, for analysis (CONVENTIONS §5:
    /// `--without`); none by default. The ideal model has none to switch.
    pub without: Imperfections,
    /// The realistic model's imperfection sizes, for parameter studies (`pam-station sweep`):
    /// each `None` (the default) is the frozen model's value of CONVENTIONS §5.
    pub sizes: Sizes,
}

/// Explicit overrides of the realistic model's imperfection sizes, for parameter studies
/// (`docs/sweeps.md`). The model stays frozen: every field defaults to `None`, which is the
/// value of CONVENTIONS §5 (the constants of [`realistic`], or the vehicle file's rotor lag).
/// Only the realistic model reads them; an imperfection switched off (`without`) stays off.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sizes {
    /// Half-width of the mass and inertia mismatch, a fraction: each body scaled by
    /// 1 + U(−a, a) [-], default 0.05. The seed's draws are the same whatever `a`: a scales them.
    pub mass_mismatch: Option<f64>,
    /// Measured-state latency [s], default 0.005; any value (between physics steps the
    /// sample is RK4's dense output).
    pub state_latency: Option<f64>,
    /// Servo speed-response time constant [s], default 0.02.
    pub servo_lag: Option<f64>,
    /// Rotor speed-response time constant [s], default the vehicle file's (0.02).
    pub rotor_lag: Option<f64>,
    /// The first joint's attachment offset along +z0 [m], default 0.06.
    pub offset: Option<f64>,
    /// Scale of the measured state's noise σ (every component) [-], default 1.
    pub noise_scale: Option<f64>,
}

impl Sizes {
    /// The mass-mismatch half-width in force [-].
    pub fn mass_mismatch(&self) -> f64 {
        self.mass_mismatch.unwrap_or(realistic::MASS_MISMATCH)
    }
    /// The measured-state latency in force [s].
    pub fn state_latency(&self) -> f64 {
        self.state_latency.unwrap_or(realistic::STATE_LATENCY)
    }
    /// The servo time constant in force [s].
    pub fn servo_lag(&self) -> f64 {
        self.servo_lag.unwrap_or(realistic::SERVO_TIME_CONSTANT)
    }
    /// The rotor time constant in force [s], given the vehicle file's.
    pub fn rotor_lag(&self, vehicle_time_constant: f64) -> f64 {
        self.rotor_lag.unwrap_or(vehicle_time_constant)
    }
    /// The attachment offset in force [m].
    pub fn offset(&self) -> f64 {
        self.offset.unwrap_or(realistic::ATTACHMENT_OFFSET_Z)
    }
    /// The noise scale in force [-].
    pub fn noise_scale(&self) -> f64 {
        self.noise_scale.unwrap_or(1.0)
    }
}

/// The realistic model's imperfections that can be switched off one at a time (CONVENTIONS
/// §5, `--without`, `--only`). The actuators' limits and the belt are the model itself and
/// stay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Imperfections {
    /// ±5 % mass and inertia mismatch (the draws still consume the seed's stream).
    pub mass_mismatch: bool,
    /// The velocity servos' response: their 20 ms lag and their inner loop on the load (off,
    /// a servo tracks its command exactly, as the ideal model's).
    pub servo_lag: bool,
    /// The rotors' 20 ms speed response.
    pub rotor_lag: bool,
    /// The +6 cm attachment offset.
    pub offset: bool,
    /// The measured state's 5 ms latency.
    pub latency: bool,
    /// The measured state's noise.
    pub noise: bool,
    /// Encoder and velocity quantisation.
    pub encoders: bool,
}

impl Imperfections {
    /// The names `--without` takes, in order.
    pub const NAMES: [&'static str; 7] = [
        "mass",
        "servo-lag",
        "rotor-lag",
        "offset",
        "latency",
        "noise",
        "encoders",
    ];

    /// Every imperfection switched off.
    pub const ALL: Self = Self {
        mass_mismatch: true,
        servo_lag: true,
        rotor_lag: true,
        offset: true,
        latency: true,
        noise: true,
        encoders: true,
    };

    /// Switched off: every imperfection but those `list` names (`--only`).
    pub fn only(list: &str) -> Result<Self, String> {
        let keep = Self::parse(list)?.flags();
        let mut out = Self::ALL;
        for (slot, keep) in out.flags_mut().into_iter().zip(keep) {
            if keep {
                *slot = false;
            }
        }
        Ok(out)
    }

    fn flags(&self) -> [bool; 7] {
        [
            self.mass_mismatch,
            self.servo_lag,
            self.rotor_lag,
            self.offset,
            self.latency,
            self.noise,
            self.encoders,
        ]
    }

    fn flags_mut(&mut self) -> [&mut bool; 7] {
        [
            &mut self.mass_mismatch,
            &mut self.servo_lag,
            &mut self.rotor_lag,
            &mut self.offset,
            &mut self.latency,
            &mut self.noise,
            &mut self.encoders,
        ]
    }

    /// Parses a comma-separated list of names (e.g. `mass,noise`).
    pub fn parse(list: &str) -> Result<Self, String> {
        let mut out = Self::default();
        for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match name {
                "mass" => out.mass_mismatch = true,
                "servo-lag" => out.servo_lag = true,
                "rotor-lag" => out.rotor_lag = true,
                "offset" => out.offset = true,
                "latency" => out.latency = true,
                "noise" => out.noise = true,
                "encoders" => out.encoders = true,
                other => {
                    return Err(format!(
                        "unknown imperfection `{other}` (expected {})",
                        Self::NAMES.join(", ")
                    ))
                }
            }
        }
        Ok(out)
    }

    /// The switched-off names, comma-separated ("" when none).
    pub fn names(&self) -> String {
        Self::NAMES
            .iter()
            .zip(self.flags())
            .filter(|(_, f)| *f)
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(",")
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            model: ModelKind::Ideal,
            seed: 1,
            physics_rate: 1000.0,
            gravity: GRAVITY,
            without: Imperfections::default(),
            sizes: Sizes::default(),
        }
    }
}

impl SimConfig {
    /// The physics rate of a simulated flight [Hz]: the propellers' command rate (500 Hz), so
    /// that every command holds for whole steps. The frozen models keep their 1 kHz measured
    /// state with its 5 ms latency (CONVENTIONS §5): each sample falls inside a step and is
    /// read off RK4's dense output. A flight through the motion-capture chain integrates at
    /// 1 kHz instead, since its IMU samples the truth every millisecond.
    pub const FLIGHT_PHYSICS_RATE: f64 = 500.0;

    /// `model` with `seed`, at the default rate and gravity.
    pub fn seeded(model: ModelKind, seed: u64) -> Self {
        Self {
            model,
            seed,
            ..Self::default()
        }
    }
}

/// One joint's actuator, as simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Servo {
    kind: ActuatorKind,
    /// Motor angle φ_k = a θ_{k−1} + b θ_k (CONVENTIONS §1).
    transmission: Transmission,
    /// The first joint of its arm (θ_{k−1} is then 0).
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
    /// |point| (1 + 10⁻⁶): no rotation takes the point farther than this from its body's
    /// origin, whatever the rounding ([`SimModel::point_clear`]).
    reach: f64,
}

impl ContactPoint {
    fn new(body: usize, point: Vector3<f64>, index: usize, kind: ContactKind) -> Self {
        Self {
            body,
            point,
            index,
            kind,
            reach: point.norm() * (1.0 + 1e-6),
        }
    }
}

/// The simulated vehicle's model: constant parameters plus preallocated scratch (not the
/// loop's `link::Plant` seam).
#[derive(Debug, Clone)]
struct SimModel {
    mb: Multibody,
    kind: ModelKind,
    /// The realistic model's imperfections switched off.
    without: Imperfections,
    servos: Vec<Servo>,
    /// The servos' transmissions as one chain, for the maps over every joint.
    transmissions: Transmissions,
    rotor_positions: Vec<Vector3<f64>>,
    spins: Vec<f64>,
    k_f: f64,
    drag_ratio: f64,
    rotor_speed_max: f64,
    rotor_time_constant: f64,
    /// The servos' speed-response time constant [s] (realistic model).
    servo_time_constant: f64,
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
    /// The body a payload fault attaches to: the first arm's last link (none without arms).
    payload_body: Option<usize>,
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
    plant: SimModel,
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
    /// Past true samples for the latency, newest at `ring_head`: one per step, each describing
    /// the instant `sample_lag` before its step's end.
    ring: Vec<Measurement>,
    ring_head: usize,
    /// Whole steps between the newest sample and the one the measurement shows.
    latency_steps: usize,
    /// RK4's dense-output weights at the sampled instant inside a step, when the latency is not
    /// a whole number of steps (`None`: the samples are the steps' end states).
    dense: Option<[f64; 4]>,
    /// How long before its step's end a ring sample lies [s] (0 without `dense`).
    sample_lag: f64,
    /// The state at the sampled instant inside the last step (with `dense`).
    xd: Vec<f64>,
    /// Measured-state samples (1 kHz) per physics step: the noise of each is drawn, the last
    /// one's is shown, so the noise stream does not depend on the physics rate.
    draws: usize,
    measurement: Measurement,
    truth: TrueState,
    in_contact: Vec<bool>,
    events: [Option<SimEvent>; EVENTS],
    event_count: usize,
    battery_voltage: f64,
    stuck_speed: f64,
    /// The plant's kinematics scratch holds the kinematics of `x` (set by the contact update
    /// that ends a step, cleared by whatever changes `x`'s pose or velocities or hands the
    /// scratch out): the next step's first RK4 stage then reuses them.
    kinematics_of_x: bool,
}

/// Battery: a 4S LiPo at 16.0 V under load; 0 V when cut.
const BATTERY_VOLTAGE: f64 = 16.0;

impl Sim {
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

    /// Adds `d_omega_in_body` [rad/s] to the base's body rates at once: an impulsive kick, for
    /// ring-down tests of the closed loop.
    pub fn kick(&mut self, d_omega_in_body: Vector3<f64>) {
        self.kinematics_of_x = false;
        for (w, d) in self.x[Layout::W..Layout::W + 3]
            .iter_mut()
            .zip(d_omega_in_body.iter())
        {
            *w += d;
        }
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
        self.kinematics_of_x = false;
        (&self.plant.mb, &mut self.plant.scratch)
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
}

#[cfg(test)]
mod reference;
#[cfg(test)]
mod tests;
