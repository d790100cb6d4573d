//! The VTOL link's I/O on tk3 (CONVENTIONS §6.1): the host's start, servo and stop steps
//! ([`crate::link::tk3::connect`]) turned by the loop's commands; IMU, motors and battery in.
//! One pass of [`VtolIo::poll`] is one turn of its thread.

use super::port::{Port, PortGone};
use super::slots::{ImuMsg, IoSlots, Outbox};
use crate::link::tk3::codec::Message;
use crate::link::tk3::connect::{Host, MotorsState, StartProgress, STOP_TIMEOUT_S};
use crate::link::tk3::inbound::Reading;
use crate::link::tk3::monitor::VtolMonitor;
use crate::link::VtolAlarm;
use crate::link::MAX_ROTORS;
use std::f64::consts::TAU;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// While stopping, `x` is sent again this often [s] until no motor spins.
const STOP_RESEND_S: f64 = 0.1;

/// The VTOL side of the link (preallocated).
pub(super) struct VtolIo<P: Port> {
    pub host: Host<P>,
    /// The last command's and start request's sequence numbers.
    seq: u64,
    start_seq: u64,
    state: MotorsState,
    /// The loop has armed since the start: its disarm is the stop.
    armed_seen: bool,
    /// When the stop began, and `x` was last sent [s].
    stop_since: f64,
    last_x: f64,
    /// The last finite speeds [Hz, magnitudes], held when a command is not.
    hold: [f64; MAX_ROTORS],
    nonfinite: u64,
    /// IMU samples for the station's estimator, with motion capture.
    imu_tx: Option<crossbeam_channel::Sender<ImuMsg>>,
    /// The watch on the streams and the motors, and whether a motor alarm's `x` went out.
    monitor: VtolMonitor,
    motor_alarm_stopped: bool,
    /// When the spin-up ramp began, and its `w` was last sent [s].
    ramp_since: f64,
    last_ramp_w: f64,
}

impl<P: Port> VtolIo<P> {
    /// The VTOL side over a connected host.
    pub fn new(host: Host<P>, imu_tx: Option<crossbeam_channel::Sender<ImuMsg>>) -> Self {
        Self {
            host,
            seq: 0,
            start_seq: 0,
            state: MotorsState::Idle,
            armed_seen: false,
            stop_since: 0.0,
            last_x: 0.0,
            hold: [0.0; MAX_ROTORS],
            nonfinite: 0,
            imu_tx,
            monitor: VtolMonitor::default(),
            motor_alarm_stopped: false,
            ramp_since: 0.0,
            last_ramp_w: f64::NEG_INFINITY,
        }
    }

    fn begin_stop(&mut self) {
        self.host.begin_stop();
        let now = self.host.now();
        self.stop_since = now;
        self.last_x = now;
        self.state = MotorsState::Stopping;
    }

    /// Whether the motors may still be turning (the thread's exit stops them).
    pub fn motors_engaged(&self) -> bool {
        matches!(
            self.state,
            MotorsState::Starting
                | MotorsState::Ramping
                | MotorsState::Running
                | MotorsState::Stopping
        ) || self.host.any_spinning()
    }

    /// One step of the spin-up ramp (CONVENTIONS §6.1's start, then `[vtol] ramp_s` from the
    /// slowest speed to ground idle): `w` at the command rate, then `Running` at idle.
    fn ramp_step(&mut self) {
        let now = self.host.now();
        let elapsed = now - self.ramp_since;
        let setup = &self.host.setup;
        let done = elapsed >= setup.ramp_s;
        let period = 1.0 / setup.command_hz.max(1.0);
        if !done && now - self.last_ramp_w < period {
            return;
        }
        let hz = setup.ramp_hz(elapsed);
        let r = setup.rotors.min(MAX_ROTORS);
        self.hold = [hz; MAX_ROTORS];
        let hold = self.hold;
        self.host.velocity(&hold[..r]);
        self.last_ramp_w = now;
        if done {
            self.state = MotorsState::Running;
        }
    }

    /// The loop's newest command, as the current step takes it.
    fn command(&mut self, outbox: &Mutex<Outbox>) {
        let Some((seq, start, c)) = outbox.lock().ok().map(|o| (o.vtol_seq, o.start_seq, o.cmd))
        else {
            return;
        };
        if start != self.start_seq {
            self.start_seq = start;
            if matches!(self.state, MotorsState::Idle | MotorsState::Failed(_)) {
                self.host.begin_start();
                self.state = MotorsState::Starting;
                self.armed_seen = false;
            }
        }
        if seq == self.seq {
            return;
        }
        self.seq = seq;
        if self.state != MotorsState::Running {
            return;
        }
        if c.armed {
            self.armed_seen = true;
            if c.vtol_due {
                let r = self.host.setup.rotors.min(MAX_ROTORS);
                let speeds = &c.rotor_speed[..r];
                // A non-finite command never reaches the codec: the last speeds hold.
                if speeds.iter().all(|w| w.is_finite()) {
                    for (h, w) in self.hold.iter_mut().zip(speeds) {
                        *h = w.abs() / TAU;
                    }
                } else {
                    self.nonfinite += 1;
                }
                let hold = self.hold;
                self.host.velocity(&hold[..r]);
            }
        } else if self.armed_seen {
            self.begin_stop();
        } else {
            // Started and ramped, not yet armed: ground idle keeps the ESCs fed.
            self.hold = [self.host.setup.ramp_hz(f64::INFINITY); MAX_ROTORS];
            let hold = self.hold;
            self.host
                .velocity(&hold[..self.host.setup.rotors.min(MAX_ROTORS)]);
        }
    }

    /// One turn: the newest command through the current step, then whatever has arrived,
    /// published into `slots`. `Err` when the port is gone (then `slots` says so).
    pub fn poll(&mut self, slots: &Mutex<IoSlots>, outbox: &Mutex<Outbox>) -> Result<(), PortGone> {
        self.command(outbox);
        let (rotors, ids, sign) = (
            self.host.setup.rotors.min(MAX_ROTORS),
            self.host.setup.ids,
            self.host.setup.sign,
        );
        let epoch = Instant::now() - Duration::from_secs_f64(self.host.now());
        let imu_tx = &self.imu_tx;
        // Gathered here and published under one lock at the end of the turn: the slots are
        // shared with the estimator, which must never wait behind this thread.
        let mut rx_at: Option<Instant> = None;
        let mut speeds: [Option<f64>; MAX_ROTORS] = [None; MAX_ROTORS];
        let mut battery: Option<f64> = None;
        let polled = self.host.poll(|r, inbound, _now| {
            let at = Instant::now();
            rx_at = Some(at);
            match *r {
                Reading::Imu { stamp, gyro, acc } => {
                    if let Some(tx) = imu_tx {
                        let stamp = epoch + Duration::from_secs_f64(stamp.max(0.0));
                        let _ = tx.try_send((at, stamp, gyro, acc));
                    }
                }
                Reading::Motor { index } => {
                    let m = inbound.motors[index];
                    for k in 0..rotors {
                        if ids[k] as usize == index + 1 {
                            // Signed by the rotor's own direction: a motor wired backwards
                            // reads negative.
                            speeds[k] = Some(m.velocity_hz * TAU * sign[k]);
                        }
                    }
                }
                Reading::Battery { volts } => battery = Some(volts),
                Reading::Mag { .. } | Reading::Clock { .. } | Reading::Ident(_) => {}
            }
        });
        if polled.is_err() {
            if let Ok(mut s) = slots.lock() {
                s.vtol_lost = true;
                s.vtol_poll = Some(Instant::now());
                if self.state == MotorsState::Starting {
                    s.vtol.state =
                        MotorsState::Failed(crate::link::tk3::connect::StartFailure::PortGone);
                }
            }
            if self.state == MotorsState::Starting {
                self.state = MotorsState::Failed(crate::link::tk3::connect::StartFailure::PortGone);
            }
            return Err(PortGone);
        }
        match self.state {
            MotorsState::Starting => match self.host.start_step() {
                StartProgress::Running => {}
                StartProgress::Done => {
                    self.ramp_since = self.host.now();
                    self.last_ramp_w = f64::NEG_INFINITY;
                    self.state = MotorsState::Ramping;
                    self.ramp_step();
                }
                StartProgress::Failed(f) => self.state = MotorsState::Failed(f),
            },
            MotorsState::Ramping => self.ramp_step(),
            MotorsState::Stopping => {
                let now = self.host.now();
                if !self.host.any_spinning() || now - self.stop_since > STOP_TIMEOUT_S {
                    self.state = MotorsState::Idle;
                } else if now - self.last_x >= STOP_RESEND_S {
                    self.host.send(&Message::stop(None));
                    self.last_x = now;
                }
            }
            _ => {}
        }
        let status = self.host.status(self.state, self.nonfinite);
        let alarm = self.monitor.update(&status, &ids, rotors, self.host.now());
        // A motor in emergency, or stopped while the motors run: `x` at once (the flight cuts
        // too). While starting, the start decides (it waits out an earlier emergency).
        let motor_alarm = matches!(
            alarm,
            Some(VtolAlarm::MotorEmergency { .. } | VtolAlarm::MotorStopped { .. })
        );
        if motor_alarm && !self.motor_alarm_stopped {
            match self.state {
                MotorsState::Ramping | MotorsState::Running => self.begin_stop(),
                MotorsState::Idle | MotorsState::Failed(_) => self.host.send(&Message::stop(None)),
                MotorsState::Starting | MotorsState::Stopping => {}
            }
            self.motor_alarm_stopped = self.state != MotorsState::Starting;
        } else if !motor_alarm {
            self.motor_alarm_stopped = false;
        }
        let seen_battery = self.host.inbound.battery_volts;
        if let Ok(mut s) = slots.lock() {
            s.vtol = status;
            s.vtol_alarm = alarm;
            s.vtol_poll = Some(Instant::now());
            if rx_at.is_some() {
                s.vtol_rx = rx_at;
            }
            for (d, v) in s.meas.rotor_speed.iter_mut().zip(&speeds) {
                if let Some(v) = v {
                    *d = *v;
                }
            }
            if let Some(v) = battery {
                s.meas.battery_voltage = v;
            }
            // A reading taken while connecting (the first `B` answers the periods at once).
            if s.meas.battery_voltage == 0.0 {
                if let Some(v) = seen_battery {
                    s.meas.battery_voltage = v;
                }
            }
        }
        Ok(())
    }

    /// Stops the motors and waits until none spins (at most [`STOP_TIMEOUT_S`]).
    pub fn stop_motors(&mut self, slots: &Mutex<IoSlots>, outbox: &Mutex<Outbox>) {
        if !self.motors_engaged() {
            self.host.send(&Message::stop(None));
            return;
        }
        self.begin_stop();
        while self.state == MotorsState::Stopping {
            if self.poll(slots, outbox).is_err() {
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

/// The VTOL's I/O thread: [`VtolIo::poll`] until `stop`, then the motors stopped.
pub(super) fn vtol_thread<P: Port>(
    mut io: VtolIo<P>,
    slots: &Mutex<IoSlots>,
    outbox: &Mutex<Outbox>,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        if io.poll(slots, outbox).is_err() {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    io.stop_motors(slots, outbox);
}
