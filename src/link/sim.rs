//! The in-process simulated vehicle behind [`Link`] and [`StateSource`].
//!
//! With the virtual clock the loop advances it in lock-step (`advance_to`), as fast as the CPU
//! allows; nothing is shared with another thread.

use super::{
    ActuatorCommand, BaseState, Link, LinkHealth, LinkMeasurement, StateSource, MAX_LINKS,
};
use crate::sim::{Commands, Sim, TrueState};
use crate::vehicle::Vehicle;

/// The simulator as a vehicle link and a state source at once.
#[derive(Debug, Clone)]
pub struct SimLink {
    sim: Sim,
    cmd: Commands,
    n: usize,
    r: usize,
    feet: usize,
    frames: u64,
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
        }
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
        if cmd.vtol_due || !cmd.armed {
            for i in 0..self.r {
                self.cmd.rotor_speed[i] = if cmd.armed { cmd.rotor_speed[i] } else { 0.0 };
            }
        }
        if cmd.arm_due || !cmd.armed {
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
        out.stamp = m.stamp;
        out.theta[..self.n].copy_from_slice(&m.theta[..self.n]);
        out.dtheta[..self.n].copy_from_slice(&m.dtheta[..self.n]);
        out.rotor_speed[..self.r].copy_from_slice(&m.rotor_speed);
        out.battery_voltage = m.battery_voltage;
        out.on_ground = m.contacts[..self.feet].iter().any(|c| *c);
        self.frames += 1;
        true
    }

    fn vtol_health(&self) -> LinkHealth {
        LinkHealth {
            last_rx: self.sim.time(),
            frames: self.frames,
            errors: 0,
            lost: false,
        }
    }

    fn arm_health(&self) -> LinkHealth {
        self.vtol_health()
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
        true
    }
}
