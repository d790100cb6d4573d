//! The arm link's I/O: each new arm command becomes one bus cycle (Goal Velocity out through
//! each joint's calibration; positions and velocities in, as relative joint angles), published
//! into the shared slot. One [`ArmIo::cycle`] is one turn of its thread.

use super::arm_bus::{joints_from_reading, ArmBus, ArmReading};
use super::port::{Port, PortGone};
use super::slots::{IoSlots, Outbox};
use crate::link::dxl;
use crate::link::{ActuatorCommand, MAX_LINKS};
use crate::vehicle::{JointCalibration, Transmissions};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Longest time between arm-bus cycles without a new command.
const ARM_IDLE_PERIOD: Duration = Duration::from_millis(4);

/// The arm side of the link (preallocated).
pub(super) struct ArmIo<P: Port> {
    bus: ArmBus<P>,
    transmissions: Transmissions,
    cal: Vec<JointCalibration>,
    seq: u64,
    current: ActuatorCommand,
    goal: [i32; MAX_LINKS],
    reading: ArmReading,
    theta: [f64; MAX_LINKS],
    dtheta: [f64; MAX_LINKS],
}

/// Goal Velocity [raw units] of each motor for `cmd`, in the motor frame through each joint's
/// calibration: zero while disarmed.
pub(super) fn goal_velocities(cmd: &ActuatorCommand, cal: &[JointCalibration], goal: &mut [i32]) {
    for (k, g) in goal.iter_mut().enumerate() {
        let v = if cmd.armed {
            cmd.motor[k] * cal[k].direction
        } else {
            0.0
        };
        *g = (v / dxl::VELOCITY_UNIT)
            .round()
            .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
    }
}

impl<P: Port> ArmIo<P> {
    pub fn new(bus: ArmBus<P>, transmissions: Transmissions, cal: Vec<JointCalibration>) -> Self {
        Self {
            bus,
            transmissions,
            cal,
            seq: 0,
            current: ActuatorCommand::default(),
            goal: [0; MAX_LINKS],
            reading: ArmReading::default(),
            theta: [0.0; MAX_LINKS],
            dtheta: [0.0; MAX_LINKS],
        }
    }

    #[cfg(test)]
    pub(crate) fn bus_mut(&mut self) -> &mut ArmBus<P> {
        &mut self.bus
    }

    /// Takes the newest arm command from `outbox`; false if there is none since the last one.
    pub fn take_command(&mut self, outbox: &Mutex<Outbox>) -> bool {
        let cmd = outbox
            .lock()
            .ok()
            .and_then(|o| (o.arm_seq != self.seq).then(|| (o.arm_seq, o.cmd)));
        match cmd {
            Some((s, c)) => {
                self.seq = s;
                self.current = c;
                true
            }
            None => false,
        }
    }

    /// One bus cycle with the current command; what it read goes into `slots`. `Err` when the
    /// port is gone (then `slots` says so).
    pub fn cycle(&mut self, slots: &Mutex<IoSlots>) -> Result<(), PortGone> {
        let n = self.transmissions.len();
        goal_velocities(&self.current, &self.cal, &mut self.goal[..n]);
        let t_sent = Instant::now();
        match self.bus.cycle(&self.goal[..n], &mut self.reading) {
            Err(PortGone) => {
                if let Ok(mut s) = slots.lock() {
                    s.arm_lost = true;
                }
                Err(PortGone)
            }
            Ok(complete) => {
                let now = Instant::now();
                let c = self.bus.counters();
                if complete {
                    joints_from_reading(
                        &self.reading,
                        &self.transmissions,
                        &self.cal,
                        &mut self.theta[..n],
                        &mut self.dtheta[..n],
                    );
                }
                if let Ok(mut s) = slots.lock() {
                    s.arm_counters = c;
                    for k in 0..n {
                        s.arm_alerts[k] |= self.reading.alerts[k];
                    }
                    if complete {
                        s.meas.theta[..n].copy_from_slice(&self.theta[..n]);
                        s.meas.dtheta[..n].copy_from_slice(&self.dtheta[..n]);
                        s.arm_rx = Some(now);
                        s.arm_rtt = (now - t_sent).as_secs_f64();
                    }
                }
                Ok(())
            }
        }
    }
}

/// The arm's I/O thread: a cycle per new arm command (250 Hz from the loop), and at least every
/// 4 ms without one, so that the readings stay fresh and the bus watchdog stays fed while
/// disarmed.
pub(super) fn arm_thread<P: Port>(
    mut io: ArmIo<P>,
    slots: &Mutex<IoSlots>,
    outbox: &Mutex<Outbox>,
    stop: &AtomicBool,
) {
    let mut last_cycle = Instant::now() - ARM_IDLE_PERIOD;
    while !stop.load(Ordering::Relaxed) {
        if !io.take_command(outbox) && last_cycle.elapsed() < ARM_IDLE_PERIOD {
            std::thread::sleep(Duration::from_micros(200));
            continue;
        }
        last_cycle = Instant::now();
        if let Ok(mut s) = slots.lock() {
            s.arm_poll = Some(last_cycle);
        }
        if io.cycle(slots).is_err() {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
