//! The in-process simulated vehicle behind [`Link`] and [`StateSource`].
//!
//! With the virtual clock the loop advances it in lock-step (`advance_to`), as fast as the CPU
//! allows; nothing is shared with another thread.

use super::{
    ActuatorCommand, BaseState, FaultKind, Link, LinkHealth, LinkMeasurement, Plant, StateSource,
    MAX_LINKS,
};
use crate::sim::{Commands, Faults, Sim, TrueState};
use crate::vehicle::Vehicle;

/// Faults of the link itself (the simulator's own faults are in [`crate::sim::Faults`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkFaults {
    /// The VTOL link goes silent both ways.
    pub vtol_lost: bool,
    /// The arm bus goes silent both ways.
    pub arm_lost: bool,
    /// The state source hands out NaN.
    pub nan_state: bool,
    /// The battery reads this voltage instead [V].
    pub battery_override: Option<f64>,
}

/// The VTOL's own watchdog stops the motors after this long without commands [s]
/// (CONVENTIONS §6).
pub const VTOL_WATCHDOG: f64 = 0.5;
/// The servos' bus watchdog stops them after this long without commands [s].
pub const ARM_WATCHDOG: f64 = 0.1;

/// The simulator as a vehicle link and a state source at once.
#[derive(Debug, Clone)]
pub struct SimLink {
    sim: Sim,
    cmd: Commands,
    n: usize,
    r: usize,
    feet: usize,
    frames: u64,
    faults: LinkFaults,
    last_vtol_rx: f64,
    last_arm_rx: f64,
    last_vtol_cmd: f64,
    last_arm_cmd: f64,
    sim_faults: Faults,
}

impl SimLink {
    pub fn new(vehicle: &Vehicle, sim: Sim) -> Self {
        Self {
            cmd: Commands::idle(vehicle),
            n: vehicle.link_count().min(MAX_LINKS),
            r: vehicle.rotors.count(),
            feet: vehicle.base.feet.len(),
            sim,
            frames: 0,
            faults: LinkFaults::default(),
            last_vtol_rx: 0.0,
            last_arm_rx: 0.0,
            last_vtol_cmd: 0.0,
            last_arm_cmd: 0.0,
            sim_faults: Faults::default(),
        }
    }

    pub fn set_faults(&mut self, faults: LinkFaults) {
        self.faults = faults;
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }
    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }
    /// Ground truth.
    pub fn truth(&self) -> &TrueState {
        self.sim.truth()
    }
}

impl Link for SimLink {
    fn send(&mut self, cmd: &ActuatorCommand) {
        let now = self.sim.time();
        if !self.faults.vtol_lost {
            self.last_vtol_cmd = now;
        }
        if !self.faults.arm_lost {
            self.last_arm_cmd = now;
        }
        if self.faults.vtol_lost {
            // The vehicle's watchdog: no commands for 0.5 s, motors stop.
            if now - self.last_vtol_cmd >= VTOL_WATCHDOG {
                self.cmd.rotor_speed.iter_mut().for_each(|w| *w = 0.0);
            }
        } else if cmd.vtol_due || !cmd.armed {
            for i in 0..self.r {
                self.cmd.rotor_speed[i] = if cmd.armed { cmd.rotor_speed[i] } else { 0.0 };
            }
        }
        if self.faults.arm_lost {
            if now - self.last_arm_cmd >= ARM_WATCHDOG {
                self.cmd.joint.iter_mut().for_each(|w| *w = 0.0);
            }
        } else if cmd.arm_due || !cmd.armed {
            for k in 0..self.n {
                self.cmd.joint[k] = if cmd.armed { cmd.motor[k] } else { 0.0 };
            }
        }
        self.sim.set_commands(&self.cmd);
    }

    fn receive(&mut self, out: &mut LinkMeasurement) -> bool {
        let Some(m) = self.sim.measurement() else {
            return false;
        };
        if self.faults.vtol_lost && self.faults.arm_lost {
            return false;
        }
        if !self.faults.vtol_lost {
            self.last_vtol_rx = self.sim.time();
        }
        if !self.faults.arm_lost {
            self.last_arm_rx = self.sim.time();
        }
        out.stamp = m.stamp;
        out.theta[..self.n].copy_from_slice(&m.theta[..self.n]);
        out.dtheta[..self.n].copy_from_slice(&m.dtheta[..self.n]);
        out.rotor_speed[..self.r].copy_from_slice(&m.rotor_speed);
        out.battery_voltage = self.faults.battery_override.unwrap_or(m.battery_voltage);
        out.on_ground = m.contacts[..self.feet].iter().any(|c| *c);
        self.frames += 1;
        true
    }

    fn vtol_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.last_vtol_rx,
            frames: self.frames,
            errors: 0,
            lost: false,
        }
    }

    fn arm_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.last_arm_rx,
            frames: self.frames,
            errors: 0,
            lost: false,
        }
    }

    /// Steps the simulator until its clock reaches `t` [s].
    fn advance_to(&mut self, t: f64) {
        self.sim.run_until(t);
    }
}

impl StateSource for SimLink {
    fn latest(&mut self, out: &mut BaseState) -> bool {
        let Some(m) = self.sim.measurement() else {
            return false;
        };
        out.stamp = m.stamp;
        out.p0_in_world = m.p0_in_world;
        out.v0_in_world = m.v0_in_world;
        out.world_from_body = m.world_from_body;
        out.omega_in_body = m.omega_in_body;
        if self.faults.nan_state {
            out.p0_in_world.x = f64::NAN;
        }
        true
    }
}

impl Plant for SimLink {
    fn truth(&mut self) -> Option<&TrueState> {
        Some(self.sim.truth())
    }

    fn attachment(&self, arm: usize) -> [f64; 2] {
        self.sim.attachment(arm)
    }

    fn inject(&mut self, fault: FaultKind) -> bool {
        let f = &mut self.sim_faults;
        match fault {
            FaultKind::StateFreeze => f.state_freeze = true,
            FaultKind::StateDrop => f.state_drop = true,
            FaultKind::StuckRotor(i) => f.stuck_rotor = Some(i),
            FaultKind::StallJoint(k) => f.stalled_joint = Some(k),
            FaultKind::BatteryCut => f.battery_cut = true,
            FaultKind::BatteryLow => self.faults.battery_override = Some(13.0),
            FaultKind::VtolLinkLoss => self.faults.vtol_lost = true,
            FaultKind::ArmLinkLoss => self.faults.arm_lost = true,
            FaultKind::NanState => self.faults.nan_state = true,
            FaultKind::LoopPanic | FaultKind::Kill => return false,
        }
        let sf = self.sim_faults;
        self.sim.set_faults(sf);
        true
    }

    fn events(&self) -> Vec<String> {
        self.sim.events().map(|e| format!("{e:?}")).collect()
    }
}
