//! The flight: phases along the flight plan, safety, and one control tick.
//!
//! [`Flight::tick`] is what the real-time thread calls at the VTOL rate: it reads the latest
//! measurements, decides the phase and any failsafe, runs the nominal (flatness), the controller
//! and the mixer, and returns the commands and a fixed-size telemetry sample. It allocates
//! nothing, does no I/O and never panics on bad data: an error becomes a safe command and a flag.
//!
//! [`Flight`] is a composition by owner: the measurement intake (`intake.rs`), the phase
//! machine and its plan clock (`phases.rs`, `plan_clock.rs`), the reference and its hold
//! (`reference.rs`, `hold.rs`), the actuation (`actuation.rs`), the safety and its calm gains
//! (`safety.rs`, `calm.rs`) and the counters (`counters.rs`). Each owns its state and the
//! methods that touch only it; what touches several parts is on `Flight` and borrows them: the
//! tick's stages (`tick.rs`), the operator's commands (`commands.rs`), the sample (`sample.rs`).

mod actuation;
pub mod arming;
mod calm;
mod commands;
mod config;
mod counters;
pub mod divergence;
mod failsafe;
mod hold;
mod intake;
mod phases;
mod plan_clock;
mod reference;
pub mod runner;
mod safety;
mod sample;
pub mod stats;
mod stop;
mod tick;

pub use commands::{check_step, CommandEcho, OperatorCommand};
pub use config::{
    FlightConfig, Geofence, LagCompensation, LinkStatus, LAG_COMPENSATION_DEFAULT,
    THRUST_ESTIMATOR_DEFAULT,
};
pub use divergence::{Alarm, AlarmAction};
pub use failsafe::{FailsafeEvent, FailsafeReason};
pub use phases::Phase;
pub use sample::{GainsEcho, Sample};

use actuation::Actuation;
use counters::Counters;
use intake::Intake;
use phases::PhaseMachine;
use reference::Reference;
use safety::Safety;

use crate::control::ControlState;
use crate::estimation::thrust::ThrustEstimator;
use crate::flatness::{Nominal, Plan, Workspace};
use crate::vehicle::{Gains, Vehicle};
use crate::vehicle::{MAX_LINKS, MAX_ROTORS};

/// The flight: the constant vehicle and plan, the configuration (the operator may switch its
/// feed-forward mode), the flatness workspace the parts evaluate in, and the parts that own
/// the rest of its state.
pub struct Flight {
    vehicle: Vehicle,
    /// The vehicle with every arm attached at P0: the nominal a tick falls back to when the
    /// offset's pitch does not converge there (eq. 10 is then explicit, and always exists
    /// while the vehicle is not in free fall).
    protocentric: Vehicle,
    /// Ticks whose nominal fell back to the protocentric one.
    nominal_fallbacks: u32,
    plan: Plan,
    config: FlightConfig,
    /// Preallocated flatness workspace: the nominal's links (read with it), and scratch for the
    /// stop's feasibility check and the hold's torques.
    ws: Workspace,
    /// The phase, the plan's clock, the stop transition and the landing's progress.
    phases: PhaseMachine,
    /// The nominal, the joint references, the rotor lead's memory and the hold pose.
    reference: Reference,
    /// The controller, the mixer and what they commanded.
    actuation: Actuation,
    /// The failsafe latch and the divergence alarm's state.
    safety: Safety,
    /// The measured state, its staleness, its latency prediction and the thrust estimate.
    intake: Intake,
    /// The ticks, the operator commands received, and whether the sample is filled.
    counters: Counters,
}

/// Why a flight cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlightError {
    #[error("the loop supports at most {MAX_ROTORS} rotors and {MAX_LINKS} links (vehicle has {0} and {1})")]
    TooLarge(usize, usize),
    #[error("the arm rate must divide the VTOL rate (got {0} Hz and {1} Hz)")]
    Rates(f64, f64),
}

impl Flight {
    pub fn new(
        vehicle: Vehicle,
        gains: Gains,
        plan: Plan,
        config: FlightConfig,
    ) -> Result<Self, FlightError> {
        let (r, n) = (vehicle.rotors.count(), vehicle.link_count());
        if r > MAX_ROTORS || n > MAX_LINKS {
            return Err(FlightError::TooLarge(r, n));
        }
        let ratio = config.vtol_rate / config.arm_rate;
        if !(ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9) {
            return Err(FlightError::Rates(config.vtol_rate, config.arm_rate));
        }
        Ok(Self {
            ws: Workspace::new(&vehicle),
            reference: Reference::new(n),
            actuation: Actuation::new(&vehicle, gains.clone()),
            phases: PhaseMachine::new(&vehicle, &plan),
            safety: Safety::new(gains),
            intake: Intake::new(&vehicle, config.thrust_estimator),
            counters: Counters::new(ratio.round() as u64),
            protocentric: {
                let mut p = vehicle.clone();
                for arm in &mut p.arms {
                    arm.attachment = [0.0, 0.0];
                }
                p
            },
            nominal_fallbacks: 0,
            vehicle,
            plan,
            config,
        })
    }

    pub fn phase(&self) -> Phase {
        self.phases.phase()
    }
    pub fn failsafe(&self) -> Option<FailsafeEvent> {
        self.safety.failsafe()
    }
    /// How many ticks flew the protocentric nominal because the vehicle's own (its arms
    /// attached off P0) could not be computed there: a plan checked at its samples whose
    /// pitch stopped converging between them.
    pub fn nominal_fallbacks(&self) -> u32 {
        self.nominal_fallbacks
    }
    /// The divergence alarms raised so far (the first [`divergence::MAX_ALARMS`]).
    pub fn alarms(&self) -> &[Alarm] {
        self.safety.alarms()
    }
    /// The gains the controller flies now.
    pub fn gains(&self) -> &Gains {
        self.actuation.gains()
    }
    pub fn plan(&self) -> &Plan {
        &self.plan
    }
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }
    pub fn config(&self) -> &FlightConfig {
        &self.config
    }
    /// Whether [`Flight::tick`] fills its telemetry sample (default true). Off, the sample is
    /// left as it was; every command, failsafe and estimate is the same either way.
    pub fn set_sampling(&mut self, on: bool) {
        self.counters.set_sampling(on);
    }
    /// The state the controller flies on (the estimate, or the simulator's measured state).
    pub fn state(&self) -> &ControlState {
        self.intake.state()
    }

    /// Plan time [s] (where along the flight plan the reference is).
    pub fn plan_time(&self) -> f64 {
        self.phases.clock().t()
    }
    /// The online thrust estimate, and whether it corrects the thrust feed-forward now.
    pub fn thrust_estimate(&self) -> (&ThrustEstimator, bool) {
        self.intake.thrust()
    }
    /// The last nominal evaluated (dynamic state, mode's inputs) and its links.
    pub fn nominal(&self) -> Option<(&Nominal, &Workspace)> {
        self.reference.nominal().map(|n| (n, &self.ws))
    }
}

#[cfg(test)]
mod tests;
