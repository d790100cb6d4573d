//! Which vehicle the station flies, and the link to it: the simulated vehicle in-process, or the
//! hardware (or the HIL simulator) over serial ports. Both sit behind the one [`Plant`] seam the
//! loop flies.

use super::StationError;
use crate::link::estimator::EstimatorMonitor;
use crate::link::serial::{SerialError, SerialLink};
use crate::link::sim::SimLink;
use crate::link::{
    ActuatorCommand, BaseState, FaultKind, GroundTruth, Link, LinkHealth, LinkMeasurement, Plant,
    StatePath, StateSource,
};
use crate::sim::{Imperfections, ModelKind, Sim, SimConfig};
use crate::vehicle::{JointCalibration, Vehicle};

/// What the vehicle is. (Built once per flight, so the serial variant's size does not matter.)
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum LinkChoice {
    /// The simulated vehicle, in-process.
    Sim {
        model: ModelKind,
        seed: u64,
        /// Where the base's state comes from.
        state: StatePath,
        /// The realistic model's imperfections switched off (`--without`, `--only`).
        without: Imperfections,
        /// The physics rate [Hz]; `None`: [`flight_physics_rate`] for `state` (a replay flies
        /// its record's).
        physics_rate: Option<f64>,
    },
    /// The hardware (or the HIL simulator) over two serial ports; the state from the vehicle's
    /// own stream (`None`), or from motion capture fused with the IMU by the station.
    Serial {
        vtol: String,
        /// The ICRA-era board's second port (`--vtol-aux`), over the vehicle file's
        /// `[vtol] aux_port`.
        vtol_aux: Option<String>,
        arm: String,
        mocap: Option<crate::link::natnet::ReceiverConfig>,
        /// The HIL's truth side channel (`--truth`): the ground truth, and the stand-in pose
        /// that `--state sim` flies on.
        truth: Option<std::net::SocketAddr>,
    },
}

impl LinkChoice {
    /// The model the closed-loop analysis checks this link's flights on: the simulator's, or
    /// the realistic model for hardware (its lags and latency are the testbed's).
    pub fn analysis_model(&self) -> (ModelKind, StatePath) {
        match self {
            Self::Sim { model, state, .. } => (*model, *state),
            Self::Serial { .. } => (ModelKind::Realistic, self.state()),
        }
    }

    /// The lag compensation a flight on this link makes unless told otherwise, where it was
    /// measured to help (`docs/control.md`, "Lag compensation"):
    /// [`crate::flight::LAG_COMPENSATION_DEFAULT`] on the realistic model's measured state and
    /// on hardware without motion capture; none on the ideal model, whose actuators have no lag
    /// (CONVENTIONS §5), on a realistic model without its servo lag (`--without servo-lag`), and
    /// on the motion-capture + IMU chain, where every part measured worse than none.
    pub fn lag_compensation(&self) -> crate::flight::LagCompensation {
        match self {
            Self::Sim {
                model: ModelKind::Ideal,
                ..
            } => crate::flight::LagCompensation::NONE,
            _ if self.state() == StatePath::Mocap => crate::flight::LagCompensation::NONE,
            // A plant whose servos follow their command exactly has no lag to lead.
            Self::Sim { without, .. } if without.servo_lag => crate::flight::LagCompensation::NONE,
            _ => crate::flight::LAG_COMPENSATION_DEFAULT,
        }
    }

    /// The state path this link flies on.
    pub fn state(&self) -> StatePath {
        match self {
            LinkChoice::Sim { state, .. } => *state,
            LinkChoice::Serial { mocap, .. } => {
                if mocap.is_some() {
                    StatePath::Mocap
                } else {
                    StatePath::Sim
                }
            }
        }
    }
}

/// Either vehicle, behind the one `Plant` seam the loop flies.
pub enum AnyLink {
    Sim(Box<SimLink>),
    Serial(Box<SerialLink>),
}

macro_rules! both {
    ($self:expr, $l:ident => $e:expr) => {
        match $self {
            AnyLink::Sim($l) => $e,
            AnyLink::Serial($l) => $e,
        }
    };
}

impl Link for AnyLink {
    fn send(&mut self, cmd: &ActuatorCommand) {
        both!(self, l => l.send(cmd))
    }
    fn receive(&mut self, out: &mut LinkMeasurement) -> bool {
        both!(self, l => l.receive(out))
    }
    fn vtol_health(&self) -> LinkHealth {
        both!(self, l => l.vtol_health())
    }
    fn arm_health(&self) -> LinkHealth {
        both!(self, l => l.arm_health())
    }
    fn vtol_alarm(&self) -> Option<crate::link::VtolAlarm> {
        both!(self, l => l.vtol_alarm())
    }
    fn link_counts(&self) -> Option<crate::link::LinkCounts> {
        both!(self, l => l.link_counts())
    }
    fn advance_to(&mut self, t: f64) {
        both!(self, l => l.advance_to(t))
    }
}

impl StateSource for AnyLink {
    fn latest(&mut self, out: &mut BaseState) -> bool {
        both!(self, l => l.latest(out))
    }
}

impl Plant for AnyLink {
    fn truth(&mut self) -> Option<&GroundTruth> {
        both!(self, l => Plant::truth(l.as_mut()))
    }
    fn attachment(&self, arm: usize) -> [f64; 2] {
        both!(self, l => Plant::attachment(l.as_ref(), arm))
    }
    fn inject(&mut self, fault: FaultKind) -> bool {
        both!(self, l => Plant::inject(l.as_mut(), fault))
    }
    fn events(&self) -> Vec<String> {
        both!(self, l => Plant::events(l.as_ref()))
    }
    fn start_motors(&mut self) -> Result<(), String> {
        both!(self, l => Plant::start_motors(l.as_mut()))
    }
}

/// An open link, with what the operator should know of it.
pub struct Connected {
    pub link: AnyLink,
    /// Set-up warnings (an FTDI latency timer above 1 ms, a servo's velocity limit…).
    pub warnings: Vec<String>,
    /// The estimator's health, with motion capture (serial, or the simulator's chain).
    pub estimator: Option<EstimatorMonitor>,
}

/// The in-process simulated vehicle, at rest on the ground.
pub fn sim_link(vehicle: &Vehicle, model: ModelKind, seed: u64, state: StatePath) -> SimLink {
    sim_link_without(vehicle, model, seed, state, Imperfections::default())
}

/// [`sim_link`] with some of the realistic model's imperfections switched off.
pub fn sim_link_without(
    vehicle: &Vehicle,
    model: ModelKind,
    seed: u64,
    state: StatePath,
    without: Imperfections,
) -> SimLink {
    sim_link_with(
        vehicle,
        SimConfig {
            without,
            ..SimConfig::seeded(model, seed)
        },
        state,
    )
}

/// The physics rate a simulated flight steps at [Hz]: [`SimConfig::FLIGHT_PHYSICS_RATE`] with
/// the simulator's measured state, the IMU's 1 kHz through the motion-capture chain (its IMU
/// samples the truth every millisecond). Records say which (`physics_rate_hz`).
pub fn flight_physics_rate(state: StatePath) -> f64 {
    match state {
        StatePath::Sim => SimConfig::FLIGHT_PHYSICS_RATE,
        StatePath::Mocap => crate::sim::realistic::IMU_RATE,
    }
}

/// The in-process simulated vehicle of any configuration (`sweep` sizes its imperfections),
/// at [`flight_physics_rate`] (`config.physics_rate` is set accordingly).
pub fn sim_link_with(vehicle: &Vehicle, config: SimConfig, state: StatePath) -> SimLink {
    sim_link_at(vehicle, config, state, flight_physics_rate(state))
}

/// [`sim_link_with`] at a given physics rate [Hz] (a replay flies its record's). Through the
/// motion-capture chain the rate must be 1 kHz or more ([`SimLink::with_state`]).
pub fn sim_link_at(
    vehicle: &Vehicle,
    config: SimConfig,
    state: StatePath,
    physics_rate: f64,
) -> SimLink {
    let config = SimConfig {
        physics_rate,
        ..config
    };
    SimLink::with_state(vehicle, Sim::new(vehicle, config), state)
}

/// Opens the chosen link. The simulated vehicle connects at once; serial ports are opened and
/// the servos set up (up to a second or so: a window calls this on a worker thread).
pub fn connect(
    choice: &LinkChoice,
    vehicle: &Vehicle,
    calibration: &[JointCalibration],
) -> Result<Connected, StationError> {
    match choice {
        LinkChoice::Sim {
            model,
            seed,
            state,
            without,
            physics_rate,
        } => {
            let config = SimConfig {
                without: *without,
                ..SimConfig::seeded(*model, *seed)
            };
            let rate = physics_rate.unwrap_or_else(|| flight_physics_rate(*state));
            let link = sim_link_at(vehicle, config, *state, rate);
            let estimator = link.estimator_status().map(EstimatorMonitor::in_process);
            Ok(Connected {
                link: AnyLink::Sim(Box::new(link)),
                warnings: Vec::new(),
                estimator,
            })
        }
        LinkChoice::Serial {
            vtol,
            vtol_aux,
            arm,
            mocap,
            truth,
        } => {
            let with_aux;
            let vehicle = match vtol_aux {
                Some(a) => {
                    let mut v = vehicle.clone();
                    v.vtol.aux_port = Some(a.clone());
                    with_aux = v;
                    &with_aux
                }
                None => vehicle,
            };
            let l =
                SerialLink::open_with_state(vehicle, vtol, arm, calibration, mocap.clone(), *truth)
                    .map_err(|e| match &e {
                        // A port that cannot be opened, a board or a file the station refuses:
                        // the operator's to mend.
                        SerialError::Open { .. }
                        | SerialError::Refused { .. }
                        | SerialError::Truth { .. } => StationError::BadInput(e.to_string()),
                        SerialError::Vtol(c) if c.is_bad_input() => {
                            StationError::BadInput(e.to_string())
                        }
                        SerialError::Vtol(_)
                        | SerialError::Servo { .. }
                        | SerialError::Start { .. } => StationError::Runtime(e.to_string()),
                    })?;
            Ok(Connected {
                warnings: l.warnings.clone(),
                estimator: l.estimator_monitor(),
                link: AnyLink::Serial(Box::new(l)),
            })
        }
    }
}
