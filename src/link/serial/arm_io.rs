//! The arm link's I/O: each new arm command becomes one bus cycle (the speeds out through each
//! joint's calibration; positions and velocities in, as relative joint angles), published into
//! the shared slot. One [`ArmIo::cycle`] is one turn of its thread. Under Protocol 1.0 (wheel
//! mode) the joint limits are the station's alone to enforce, and the thread stops the arm
//! itself on its way out: the servos have no bus watchdog.

use super::arm_bus::{joints_from_reading, ArmBus, ArmChecks, ArmReading, ReadCheck, ServoBounds};
use super::port::{Port, PortGone};
use super::slots::{IoSlots, Outbox};
use crate::link::{ActuatorCommand, MAX_LINKS};
use crate::vehicle::{ArmProtocol, JointCalibration, Transmissions};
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
    /// Each servo's speed limit [the bus's units]: under 2.0 the Velocity Limit written at
    /// set-up; under 1.0 (no such register) the station's own.
    limits: [i32; MAX_LINKS],
    /// Each joint's limits [rad] (1.0: enforced here), and the motor speeds' workspace.
    joint_limits: [(f64, f64); MAX_LINKS],
    rates: [f64; MAX_LINKS],
    /// Commands held at a joint limit (1.0), so far.
    pub(super) held_at_limit: u64,
    reading: ArmReading,
    check: ReadCheck,
    theta: [f64; MAX_LINKS],
    dtheta: [f64; MAX_LINKS],
}

/// Each servo's goal speed [the bus's units, which `to_units` gives] for the motor speeds
/// `motor` [rad/s] of `cmd`, in the motor frame through each joint's calibration: zero while
/// disarmed. Checked, never wrapped: a goal that does not fit the register (not finite, or
/// beyond it) is refused, that servo is sent 0, and it is counted in `counts.goals_refused`;
/// one beyond the servo's speed limit `limits[k]` is sent as the limit (`counts.goals_limited`).
fn goal_speeds(
    cmd: &ActuatorCommand,
    motor: &[f64],
    cal: &[JointCalibration],
    limits: &[i32],
    to_units: impl Fn(f64) -> Option<i32>,
    goal: &mut [i32],
    counts: &mut ArmChecks,
) {
    for (k, g) in goal.iter_mut().enumerate().take(MAX_LINKS) {
        let v = if cmd.armed {
            motor.get(k).copied().unwrap_or(0.0) * cal.get(k).map_or(1.0, |c| c.direction)
        } else {
            0.0
        };
        let limit = limits.get(k).copied().unwrap_or(i32::MAX).saturating_abs();
        *g = match to_units(v) {
            None => {
                counts.goals_refused += 1;
                0
            }
            Some(r) if r.saturating_abs() > limit => {
                counts.goals_limited += 1;
                r.clamp(-limit, limit)
            }
            Some(r) => r,
        };
    }
}

impl<P: Port> ArmIo<P> {
    /// The arm side over `bus`: each joint's transmission, calibration (a joint without one
    /// reads through the default) and bounds ([`super::arm_bus::servo_bounds`]).
    pub fn new(
        mut bus: ArmBus<P>,
        transmissions: Transmissions,
        cal: Vec<JointCalibration>,
        bounds: &[ServoBounds],
    ) -> Self {
        let n = transmissions.len().min(MAX_LINKS);
        let cal: Vec<JointCalibration> = (0..n)
            .map(|k| cal.get(k).copied().unwrap_or_default())
            .collect();
        let mut limits = [i32::MAX; MAX_LINKS];
        for (l, b) in limits.iter_mut().zip(bounds) {
            // 2.0: the limit set_up wrote (one that does not fit was refused there). 1.0: the
            // station's, at most the register's 1023 units.
            *l = bus
                .speed_units(b.velocity_limit)
                .unwrap_or(match bus.protocol() {
                    ArmProtocol::V2 => i32::MAX,
                    ArmProtocol::V1 => i32::from(crate::link::dxl1::SPEED_MAX),
                });
        }
        if bus.protocol() == ArmProtocol::V1 {
            // A 1.0 position is one turn: unwrap each servo's first reading to the turn
            // nearest the middle of its range through the calibration.
            let mut reference = [0i32; MAX_LINKS];
            for (k, r) in reference.iter_mut().enumerate().take(n) {
                let c = cal[k];
                let mid = bounds.get(k).map_or(0.0, |b| b.middle());
                let ticks = (c.direction * mid / crate::link::dxl1::POSITION_UNIT).round();
                *r = c.zero_ticks.saturating_add(ticks as i32);
            }
            bus.set_unwrap_reference(&reference[..n]);
        }
        let mut joint_limits = [(f64::NEG_INFINITY, f64::INFINITY); MAX_LINKS];
        for (d, s) in joint_limits.iter_mut().zip(bounds) {
            *d = (s.joint_min, s.joint_max);
        }
        Self {
            joint_limits,
            rates: [0.0; MAX_LINKS],
            held_at_limit: 0,
            bus,
            transmissions,
            cal,
            seq: 0,
            current: ActuatorCommand::default(),
            goal: [0; MAX_LINKS],
            limits,
            reading: ArmReading::default(),
            check: ReadCheck::new(bounds),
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
        let n = self.transmissions.len().min(MAX_LINKS);
        let mut motor = self.current.motor;
        if self.bus.protocol() == ArmProtocol::V1 {
            // Wheel mode has no angle limits: a joint at its limit may only come back.
            self.transmissions
                .joint_from_motor(&motor[..n], &mut self.rates[..n]);
            let mut held = false;
            for k in 0..n {
                let (lo, hi) = self.joint_limits[k];
                let th = self.theta[k];
                if (th >= hi && self.rates[k] > 0.0) || (th <= lo && self.rates[k] < 0.0) {
                    self.rates[k] = 0.0;
                    held = true;
                }
            }
            if held {
                self.held_at_limit += 1;
                self.transmissions
                    .motor_from_joint(&self.rates[..n], &mut motor[..n]);
            }
        }
        let bus = &self.bus;
        goal_speeds(
            &self.current,
            &motor[..n],
            &self.cal,
            &self.limits,
            |v| bus.speed_units(v),
            &mut self.goal[..n],
            &mut self.check.counts,
        );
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
                // A reading the servos cannot have given is refused whole, as if unanswered:
                // the previous angles stay and the link's age grows (the arm-link failsafe).
                let complete = complete
                    && self
                        .check
                        .check(&self.reading, &self.cal, n, t_sent, now)
                        .is_ok();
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
                    s.arm_checks = self.check.counts;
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
    let stop_guard = super::arm_stop::register(io.bus.protocol());
    while !stop.load(Ordering::Relaxed) {
        if stop_guard.requested() {
            // A signal or a panic ends the process: stop the arm first (1.0 only).
            let _ = io.bus.stop();
            stop_guard.done();
            break;
        }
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
    // Every way out (landed, cut, Kill, the link dropped): speed 0, then under 1.0 torque off.
    // The link's drop has already sent a disarm (speed 0) through the outbox.
    if io.bus.protocol() == ArmProtocol::V1 {
        let _ = io.bus.stop();
    }
    stop_guard.done();
}
