//! The seam between the real-time loop and the vehicle: [`Link`] (actuator commands out, the
//! vehicle's own sensors in), [`StateSource`] (the base's pose and twist, along a
//! [`StatePath`]: the simulator's or the vehicle's stand-in, or motion capture fused with the
//! IMU by the station's estimator) and [`Plant`] (both, plus what a simulated vehicle adds: its
//! [`GroundTruth`] and fault injection). This file holds only the traits and the messages.
//!
//! The loop never does I/O itself: a hardware link runs its own I/O threads and exchanges
//! preallocated latest-value slots with the loop. The implementations:
//! - [`sim`]: the in-process simulator (the simulator itself never imports this module);
//! - [`serial`]: the hardware (or the HIL) over two serial ports, with the protocols
//!   [`tk3`] (the VTOL's board) and [`dxl`] / [`dxl1`] (the Dynamixel arm bus, Protocol 2.0 /
//!   1.0), and the HIL's [`truth`] side channel;
//! - [`natnet`]: the motion-capture client; [`estimator`]: the station's UKF behind the seam,
//!   shared by both chains.

pub mod dxl;
pub mod dxl1;
pub mod estimator;
pub mod natnet;
pub mod realtime;
pub mod serial;
pub mod sim;
pub mod tk3;
pub mod truth;

use nalgebra::{UnitQuaternion, Vector3};

/// Most arms, links and rotors a vehicle may have for the loop's fixed-size buffers (the
/// vehicle's limits, checked when its file is loaded).
pub use crate::vehicle::{MAX_ARMS, MAX_LINKS, MAX_ROTORS};

/// Where the base's state comes from (`--state`).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StatePath {
    /// The stand-in for mocap + estimator: in-process, the simulator's measured state; over
    /// serial, the HIL's stand-in pose and twist, from its truth side channel (`--truth`).
    #[default]
    Sim,
    /// Motion capture fused with the IMU by the station's UKF: over serial, NatNet frames
    /// (`--natnet`) and the VTOL's IMU; in-process, the simulator's cameras and IMU.
    Mocap,
}

impl StatePath {
    /// The `--state` value.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Mocap => "mocap",
        }
    }
}

/// Ground truth of a simulated vehicle (the in-process simulator, or the HIL over the wire):
/// what the loop's tracking metrics and the telemetry read. Fixed-size, filled in place.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruth {
    pub p0_in_world: Vector3<f64>,
    pub world_from_body: UnitQuaternion<f64>,
    /// Relative joint angles θ_k [rad] (the first `links`).
    pub theta: [f64; MAX_LINKS],
    /// World position of each link's distal end (next joint or tip) [m].
    pub link_ends: [Vector3<f64>; MAX_LINKS],
    /// Joints the vehicle has.
    pub links: usize,
}

impl GroundTruth {
    /// Level at the origin, every joint at zero, for a vehicle with `links` joints (at most
    /// [`MAX_LINKS`]).
    pub fn new(links: usize) -> Self {
        Self {
            p0_in_world: Vector3::zeros(),
            world_from_body: UnitQuaternion::identity(),
            theta: [0.0; MAX_LINKS],
            link_ends: [Vector3::zeros(); MAX_LINKS],
            links: links.min(MAX_LINKS),
        }
    }
}

/// One tick's commands to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorCommand {
    /// Motors may turn. When false, rotors are commanded to stop and servos to hold still.
    pub armed: bool,
    /// New rotor speeds this tick (VTOL rate) [rad/s].
    pub vtol_due: bool,
    pub rotor_speed: [f64; MAX_ROTORS],
    /// New arm commands this tick (arm rate): per motor, a velocity [rad/s] or a torque [N m]
    /// by actuator kind.
    pub arm_due: bool,
    pub motor: [f64; MAX_LINKS],
}

impl Default for ActuatorCommand {
    fn default() -> Self {
        Self {
            armed: false,
            vtol_due: true,
            rotor_speed: [0.0; MAX_ROTORS],
            arm_due: true,
            motor: [0.0; MAX_LINKS],
        }
    }
}

/// The vehicle's own sensors, as the link last received them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkMeasurement {
    /// Time of the reading on the loop's clock [s].
    pub stamp: f64,
    /// Relative joint angles [rad] and rates [rad/s] from the motor encoders.
    pub theta: [f64; MAX_LINKS],
    pub dtheta: [f64; MAX_LINKS],
    pub rotor_speed: [f64; MAX_ROTORS],
    pub battery_voltage: f64,
    /// Any landing-gear foot on the ground.
    pub on_ground: bool,
}

impl Default for LinkMeasurement {
    fn default() -> Self {
        Self {
            stamp: f64::NEG_INFINITY,
            theta: [0.0; MAX_LINKS],
            dtheta: [0.0; MAX_LINKS],
            rotor_speed: [0.0; MAX_ROTORS],
            battery_voltage: 0.0,
            on_ground: false,
        }
    }
}

/// The base's state as the estimator (or the simulator) gives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseState {
    /// Time of the state on the loop's clock [s].
    pub stamp: f64,
    pub p0_in_world: Vector3<f64>,
    pub v0_in_world: Vector3<f64>,
    pub world_from_body: UnitQuaternion<f64>,
    pub omega_in_body: Vector3<f64>,
    /// The estimator runs on the IMU alone (no recent motion-capture pose).
    pub degraded: bool,
}

impl Default for BaseState {
    fn default() -> Self {
        Self {
            stamp: f64::NEG_INFINITY,
            p0_in_world: Vector3::zeros(),
            v0_in_world: Vector3::zeros(),
            world_from_body: UnitQuaternion::identity(),
            omega_in_body: Vector3::zeros(),
            degraded: false,
        }
    }
}

/// Health of a link.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkHealth {
    /// Time of the last frame received [s].
    pub last_rx: f64,
    pub frames: u64,
    pub errors: u64,
    /// The port is gone.
    pub lost: bool,
}

/// A stream whose rate the flight watches (the battery's never is: its voltage feeds the
/// low-battery checks).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchedStream {
    Imu,
    Mag,
    Motor,
}

impl WatchedStream {
    pub fn label(&self) -> &'static str {
        match self {
            Self::Imu => "IMU",
            Self::Mag => "magnetometer",
            Self::Motor => "motor",
        }
    }
}

/// What a hardware VTOL link raises about its board (issue 27's monitors; CONVENTIONS §4):
/// a stream below 80 % of its rate for more than 0.2 s, or a motor in emergency or stopped
/// while it should spin. The flight decides what to do (`flight::failsafe`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VtolAlarm {
    /// Both rates [Hz].
    Rate {
        stream: WatchedStream,
        measured: f64,
        requested: f64,
    },
    /// Rotor (1-based) and the board's motor id.
    MotorEmergency { rotor: u8, id: u8 },
    /// Neither starting nor spinning while the motors run.
    MotorStopped { rotor: u8, id: u8 },
}

impl std::fmt::Display for VtolAlarm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Rate {
                stream,
                measured,
                requested,
            } => write!(
                f,
                "the {} stream runs at {measured:.0} Hz, below 80 % of its {requested:.0} Hz",
                stream.label()
            ),
            Self::MotorEmergency { rotor, id } => {
                write!(f, "rotor {rotor} (motor {id}) is in emergency")
            }
            Self::MotorStopped { rotor, id } => {
                write!(
                    f,
                    "rotor {rotor} (motor {id}) is neither starting nor spinning"
                )
            }
        }
    }
}

/// One board stream over a flight: requested and measured rates [Hz], samples lost.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamCounts {
    pub requested_hz: f64,
    pub measured_hz: f64,
    pub lost: u64,
}

/// What a hardware link measured of its board and bus, for the flight's report (`fly --json`'s
/// `"link"`; CONVENTIONS §4): the board, the streams, and what was dropped, by cause.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkCounts {
    /// The tk3 board's device (`mkfl`, …) and the revision it answered.
    pub device: &'static str,
    pub revision: f64,
    /// The arm bus's Dynamixel protocol: `1.0` or `2.0`.
    pub arm_protocol: &'static str,
    /// IMU, magnetometer, motors, battery.
    pub streams: [StreamCounts; 4],
    /// Repeated sequence numbers, dropped.
    pub duplicates: u64,
    /// What was dropped, by cause.
    pub dropped: DropCounts,
}

/// What a tk3 link dropped, by cause: the message layer's (an unknown type, a known one at
/// another length, an implausible value, a sensor the board should not have), then the
/// framing's (aborted `!` and restarted `^` frames, over-long ones, bytes outside any frame).
/// `fly --json`'s `"link"."dropped"`, field for field.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct DropCounts {
    pub unknown_type: u64,
    pub wrong_length: u64,
    pub implausible: u64,
    pub unexpected: u64,
    pub aborted: u64,
    pub restarted: u64,
    pub overlong: u64,
    pub outside_bytes: u64,
}

/// Actuator commands out, the vehicle's sensors in. Implementations never block.
pub trait Link {
    /// Hands over this tick's commands (latest value wins).
    fn send(&mut self, cmd: &ActuatorCommand);
    /// Copies the latest measurement; false if none has arrived yet.
    fn receive(&mut self, out: &mut LinkMeasurement) -> bool;
    fn vtol_health(&self) -> LinkHealth;
    fn arm_health(&self) -> LinkHealth;
    /// What the VTOL board's monitors raise now (a hardware link's; none in simulation).
    fn vtol_alarm(&self) -> Option<VtolAlarm> {
        None
    }
    /// What a hardware link measured of its board and bus (none in simulation): a copy of what
    /// its I/O threads last handed over, so the tick may ask (no allocation, no lock).
    fn link_counts(&self) -> Option<LinkCounts> {
        None
    }
    /// A simulated vehicle under the virtual clock steps to `t` [s]; real links ignore it.
    fn advance_to(&mut self, _t: f64) {}
}

/// The base's pose and twist. Never blocks.
pub trait StateSource {
    /// Copies the latest state; false if none is available (never, or dropped).
    fn latest(&mut self, out: &mut BaseState) -> bool;
}

/// A fault to inject into a plant at a time [s since the start of the flight].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    StateFreeze,
    StateDrop,
    StuckRotor(usize),
    StallJoint(usize),
    BatteryCut,
    /// The battery reads low (13.0 V) but still powers the vehicle.
    BatteryLow,
    VtolLinkLoss,
    ArmLinkLoss,
    NanState,
    /// The flight code panics inside the tick (tests the panic cut; the loop handles it).
    LoopPanic,
    /// The operator's kill switch (the loop handles it).
    Kill,
    /// A point mass [kg] is added at the end effector of the first arm (a grasped payload;
    /// `payload@T:KG`).
    Payload(f64),
}

/// A vehicle the loop can fly: a link and a state source, plus what a simulator adds.
pub trait Plant: Link + StateSource + Send {
    /// Ground truth, when the vehicle is simulated (for the tracking metrics).
    fn truth(&mut self) -> Option<&GroundTruth> {
        None
    }
    /// The true attachment of arm `arm`'s first joint in F0, as (x, z) [m].
    fn attachment(&self, _arm: usize) -> [f64; 2] {
        [0.0, 0.0]
    }
    /// Injects a fault; false if this plant cannot produce it.
    fn inject(&mut self, _fault: FaultKind) -> bool {
        false
    }
    /// What happened to the vehicle (touchdowns, strikes…), as text, when known.
    fn events(&self) -> Vec<String> {
        Vec::new()
    }
    /// Starts the motors before the flight (a tk3 board's start step: every motor spinning,
    /// the streams at rate); blocks, and says why it failed. A simulated vehicle needs none.
    fn start_motors(&mut self) -> Result<(), String> {
        Ok(())
    }
}
