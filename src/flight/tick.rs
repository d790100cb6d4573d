//! One control tick at the VTOL rate, in its stages: the intake (the measurements and the
//! thrust estimate), the safety (the monitors), the transitions (the phase machine, failsafes)
//! and the commands (the nominal, the controller and the mixer), then the divergence alarm and
//! the sample. What here touches several of the flight's parts is on `Flight` and borrows them;
//! each part's own work is in its file.

use super::config::LinkStatus;
use super::divergence::{self, Limit};
use super::failsafe::{alarm_acts, FailsafeReason, Response, Watch, MONITORS};
use super::intake::Measured;
use super::phases::Phase;
use super::safety::AlarmInput;
use super::sample::Sample;
use super::{hold, Flight};
use crate::control::Saturation;
use crate::flatness::{Nominal, SegmentKind};
use crate::link::{ActuatorCommand, BaseState, LinkMeasurement};
use crate::vehicle::{GRAVITY, MAX_LINKS, MAX_ROTORS};
use nalgebra::Vector3;

/// Descent rate after the plan's end until touchdown [m/s].
const LANDING_SETTLE_RATE: f64 = 0.1;

impl Flight {
    /// One tick at time `t` [s] with the latest measurements (`None` when absent).
    /// Allocation-free.
    pub fn tick(
        &mut self,
        t: f64,
        link: Option<&LinkMeasurement>,
        base: Option<&BaseState>,
        links: LinkStatus,
        cmd: &mut ActuatorCommand,
        sample: &mut Sample,
    ) {
        let (dt, arm_due) = self.counters.start_tick(t);
        let m = self.intake.take(
            t,
            link,
            base,
            self.vehicle.link_count(),
            self.config.stale_state,
            sample,
        );
        // Safety decides; the controller only computes.
        self.watch_safety(t, &m, links);
        self.advance_phase(t, dt, &m);
        // The online thrust estimate: the last tick's thrust against the measured acceleration,
        // in free flight along the plan only (not the take-off or the landing, where the ground
        // carries part of the weight); then the feed-forward's correction moves toward it at
        // its bounded rate.
        let free = m.fresh && m.finite && !m.on_ground && self.phases.free_flight();
        self.intake.estimate_thrust(
            t,
            m.pitch,
            base,
            free,
            self.actuation.thrusts(),
            &self.vehicle,
        );
        self.intake.apply_thrust(dt);
        // The state the controller sees: predicted over its latency, when compensated: on the
        // thrusts the mixer gave last tick, in free flight.
        let mixed = self.actuation.mixed().filter(|_| !m.on_ground);
        self.intake.predict(
            t,
            self.config.lag_compensation.latency,
            self.config.stale_state,
            mixed,
            self.vehicle.total_mass(),
        );

        let (saturation, plan_t, controlled) = self.command_phase(t, dt, arm_due, cmd);
        self.watch_divergence(t, dt, m.pitch, controlled && cmd.armed, arm_due, cmd);
        if self.counters.sampling() {
            self.fill_sample(t, plan_t, m.roll, m.pitch, saturation, cmd, sample);
        }
    }

    /// The monitors, in their order of priority (`failsafe::MONITORS`): the first that fires
    /// decides.
    fn watch_safety(&mut self, t: f64, m: &Measured, links: LinkStatus) {
        if self.phases.flying() {
            let watch = Watch {
                finite: m.finite,
                roll: m.roll,
                pitch: m.pitch,
                links,
                fresh: m.fresh,
                phase: self.phases.phase(),
                fired: self.safety.fired(),
                inside: self
                    .config
                    .geofence
                    .is_none_or(|g| g.contains(&self.intake.state().p0)),
                battery: m.battery,
                alarm: links
                    .vtol_alarm
                    .filter(|a| alarm_acts(self.phases.phase(), a)),
            };
            if let Some(reason) = MONITORS
                .iter()
                .find_map(|monitor| (monitor.check)(&watch, &self.config))
            {
                self.fire(reason, t);
            }
        }
    }

    /// The phase transitions of this tick: the plan's clock, the stop, the cut's disarm, the
    /// blind descent, and the disarm after a touchdown.
    fn advance_phase(&mut self, t: f64, dt: f64, m: &Measured) {
        match self.phases.phase() {
            Phase::SpoolUp if t - self.phases.since() >= self.config.spool_up => {
                if self.phases.clock().auto() {
                    self.start_plan(t);
                } else {
                    self.enter(Phase::Armed, t);
                }
            }
            Phase::Plan(_) => {
                let ended = self.phases.advance_plan(dt, &self.plan);
                if ended {
                    // Keep descending gently from the plan's end until the feet are down: the
                    // model's ground pose is never exact.
                    self.phases
                        .land_from([self.intake.state().p0.x, self.plan.eval_z_end()]);
                    self.enter(Phase::Landed, t);
                }
            }
            Phase::Stopping if self.phases.stop_done(t) && !self.phases.holding() => {
                // Back at the task's rest pose: go on with the plan's hover.
                self.phases.resume_after_stop(&self.plan);
            }
            Phase::Cut if t - self.phases.since() >= self.config.auto_disarm => {
                // The motors have been off for a while: the vehicle is down; disarm.
                self.enter(Phase::Disarmed, t);
            }
            Phase::BlindDescent => {
                if m.fresh && m.finite {
                    let p0 = self.intake.state().p0;
                    self.phases.land_from([p0.x, p0.z]);
                    self.enter(Phase::EmergencyLand, t);
                } else if t - self.phases.since() > self.config.blind_time {
                    self.enter(Phase::Cut, t);
                }
            }
            _ => {}
        }
        if self
            .phases
            .watch_touchdown(t, m.on_ground, self.config.auto_disarm)
        {
            self.enter(Phase::Disarmed, t);
        }
    }

    /// Enters `phase` at `t` [s]: a hold in the new phase keeps the pose the arm has when it
    /// begins (hold.rs), and the rotor lead never differentiates across a change of reference.
    pub(super) fn enter(&mut self, phase: Phase, t: f64) {
        self.phases.enter(phase, t);
        self.reference.new_phase();
    }

    /// The take-off, from the plan's start.
    pub(super) fn start_plan(&mut self, t: f64) {
        self.phases.restart_plan();
        self.enter(Phase::Plan(SegmentKind::Takeoff), t);
    }

    /// Starts the C⁴ return from the current reference to the task's rest pose (checked for
    /// feasibility, lengthened up to twice if needed).
    pub(super) fn begin_stop(&mut self, t: f64) {
        // The stop's reference starts afresh (from the plan's pose, not a step test's target):
        // no rotor lead across it.
        self.reference.drop_lead();
        self.phases
            .plan_stop(t, &self.plan, &self.vehicle, &mut self.ws);
        self.enter(Phase::Stopping, t);
    }

    /// The operator's Stop during a goto's transfer: a C⁴ brake from the plan's reference, at
    /// rest short of the transfer's target, then a hold there until Land.
    pub(super) fn begin_hold(&mut self, t: f64) {
        self.reference.drop_lead();
        self.phases
            .plan_hold(t, &self.plan, &self.vehicle, &mut self.ws);
        self.enter(Phase::Stopping, t);
    }

    /// From the hold: the C⁴ return to the task's rest pose (the goto's last target), then on
    /// along the plan, whose hover folds and lands once a landing is requested.
    pub(super) fn leave_hold(&mut self, t: f64) {
        self.reference.drop_lead();
        self.phases
            .plan_leave_hold(t, &self.plan, &self.vehicle, &mut self.ws);
        self.enter(Phase::Stopping, t);
    }

    /// Fires the failsafe `reason` at `t` [s]: latched (the first of the flight stays), then
    /// its response (`FailsafeReason::response`).
    pub(super) fn fire(&mut self, reason: FailsafeReason, t: f64) {
        self.safety.latch(reason, t);
        match reason.response() {
            Response::Enter(next) => {
                if next == Phase::EmergencyLand {
                    let p0 = self.intake.state().p0;
                    self.phases.land_from([p0.x, p0.z]);
                }
                self.enter(next, t);
            }
            Response::LandAlongPlan => {
                self.phases.clock_mut().land_along_plan();
                if self.phases.stoppable() {
                    self.begin_stop(t);
                } else if self.phases.holding() {
                    self.leave_hold(t);
                } else if self.phases.before_task() {
                    self.phases.clock_mut().fold_now();
                }
            }
        }
    }

    /// This tick's commands for its phase: the saturation, the plan time (NaN outside the
    /// plan) and whether the controller and mixer made them (what the divergence alarm watches).
    fn command_phase(
        &mut self,
        t: f64,
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> (Saturation, f64, bool) {
        let r = self.vehicle.rotors.count();
        cmd.vtol_due = true;
        cmd.arm_due = arm_due;
        cmd.rotor_speed = [0.0; MAX_ROTORS];
        cmd.motor = [0.0; MAX_LINKS];
        let mut saturation = Saturation::default();
        let mut plan_t = f64::NAN;
        self.reference.set_nominal(None);
        // Set again by the mixer, when this tick's phase mixes.
        self.actuation.start_tick();
        // The phases whose commands come from the controller and mixer (the alarm watches them).
        let controlled = self.phases.controlled();
        match self.phases.phase() {
            Phase::Disarmed | Phase::Cut => {
                cmd.armed = false;
            }
            // On the ground: rotors at idle, servos holding still (after a touchdown too, until
            // the disarm).
            Phase::SpoolUp | Phase::Armed => self.equal_speeds(self.actuation.idle_speed(), cmd),
            Phase::Landed if self.phases.touched_down() => {
                self.equal_speeds(self.actuation.idle_speed(), cmd)
            }
            Phase::Stopping | Phase::StepTest => {
                cmd.armed = true;
                saturation = self.track(t, None, dt, arm_due, cmd);
            }
            Phase::BlindDescent => {
                // The best known mass: the file's, corrected by the thrust estimate.
                let m = self.intake.mass(self.vehicle.total_mass());
                let f = self.config.blind_thrust * m * GRAVITY / r as f64;
                self.equal_speeds(self.vehicle.rotors.speed_for_thrust(f), cmd);
            }
            Phase::Landed => {
                cmd.armed = true;
                saturation = self.descend(t, LANDING_SETTLE_RATE, dt, arm_due, cmd);
            }
            Phase::Plan(_) => {
                cmd.armed = true;
                let tau = self.phases.clock().t().min(self.plan.duration());
                plan_t = tau;
                saturation = self.track(t, Some(tau), dt, arm_due, cmd);
            }
            Phase::EmergencyLand => {
                cmd.armed = true;
                saturation = self.descend(t, self.config.descent_rate, dt, arm_due, cmd);
            }
        }
        if cmd
            .rotor_speed
            .iter()
            .chain(cmd.motor.iter())
            .any(|v| !v.is_finite())
        {
            self.fire(FailsafeReason::NotANumber, t);
            cmd.armed = false;
            cmd.rotor_speed = [0.0; MAX_ROTORS];
            cmd.motor = [0.0; MAX_LINKS];
        }
        (saturation, plan_t, controlled)
    }

    /// The divergence alarm: gathers this tick's errors, actuator limits, the reference's
    /// ramp-in and its own frequencies for the safety's detector (`docs/safety.md`,
    /// "Divergence alarm"). Allocation-free.
    fn watch_divergence(
        &mut self,
        t: f64,
        dt: f64,
        pitch: f64,
        controlled: bool,
        arm_due: bool,
        cmd: &ActuatorCommand,
    ) {
        let (r, n) = (self.vehicle.rotors.count(), self.vehicle.link_count());
        let mut errors = [f64::NAN; divergence::CHANNELS];
        let mut rotors = [Limit::None; MAX_ROTORS];
        if controlled {
            if let Some(nom) = self.reference.nominal() {
                errors = [
                    pitch - nom.theta0,
                    self.intake.state().p0.x - nom.p0[0],
                    self.intake.state().p0.z - nom.p0[1],
                ];
            }
            let (lo, hi) = (
                self.vehicle.rotors.thrust_min,
                self.vehicle.rotors.thrust_max,
            );
            for (limit, f) in rotors.iter_mut().zip(self.actuation.thrusts()) {
                // The mixer clamps into [lo, hi]: at a bound means at the limit.
                *limit = if *f >= hi - 1e-9 {
                    Limit::Max
                } else if *f <= lo + 1e-9 {
                    Limit::Min
                } else {
                    Limit::None
                };
            }
        }
        self.safety
            .motor_limits(controlled, arm_due, &cmd.motor, &self.vehicle);
        // The task's ramp-in, and the operator's transitions (Stop, a step test).
        let ramp = self.plan.task().envelope.ramp;
        let ramping = self.phases.ramping(t, ramp);
        // The task's own frequencies are its forced response, not the loop's modes.
        let mut hz = [0.0; divergence::FORCED];
        let mut count = 0;
        if self.phases.phase() == Phase::Plan(SegmentKind::Task) {
            let task = self.plan.task();
            for s in [&task.x, &task.z].into_iter().chain(task.q.iter()) {
                let f = s.omega / std::f64::consts::TAU;
                if s.amplitude != 0.0 && count < hz.len() && !hz[..count].contains(&f) {
                    hz[count] = f;
                    count += 1;
                }
            }
        }
        let input = AlarmInput {
            errors,
            rotors: &rotors[..r],
            links: n,
            ramping,
            forced: &hz[..count],
        };
        self.safety.watch_divergence(
            t,
            dt,
            &input,
            self.config.revert_on_divergence,
            self.actuation.controller_mut(),
        );
    }

    /// Armed, every rotor at `speed` [rad/s], the arm holding still (hold.rs).
    fn equal_speeds(&mut self, speed: f64, cmd: &mut ActuatorCommand) {
        let r = self.vehicle.rotors.count();
        cmd.armed = true;
        cmd.rotor_speed[..r].iter_mut().for_each(|w| *w = speed);
        cmd.motor = [0.0; MAX_LINKS];
        self.hold_arm(cmd);
    }

    /// The motor commands of a hold into `cmd`: torque joints by the hold's references
    /// (hold.rs) and eq. (7), velocity servos at zero velocity. Allocation-free.
    fn hold_arm(&mut self, cmd: &mut ActuatorCommand) {
        if !hold::has_torque_joints(&self.vehicle) {
            return;
        }
        self.reference
            .hold(&self.vehicle, self.intake.state(), &mut self.ws);
        self.actuation.joint_commands(
            &self.vehicle,
            self.intake.predicted(),
            self.reference.joints(),
            cmd,
        );
        hold::hold_velocity_servos_in(&self.vehicle, cmd);
    }

    /// The controller on a nominal at reference time `at` [s] (`plan`: on the plan's clock, not
    /// a stop transition's), then the mixer.
    fn control(
        &mut self,
        nominal: &Nominal,
        at: (f64, bool),
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        let mut ff = nominal.lift(&self.vehicle);
        self.reference
            .lead_rotors(&mut ff, at, &self.config, &self.vehicle);
        // The thrust feed-forward with the estimated mass (1 with the estimate off).
        ff.f0_d *= self.intake.thrust_scale();
        // Minimal mode turns the absolute link references into relative ones with the measured
        // base pitch (CONVENTIONS §3).
        let measured = (
            nalgebra::Rotation3::from_matrix_unchecked(self.intake.state().r0)
                .euler_angles()
                .1,
            self.intake.state().omega0.y,
        );
        self.reference
            .track(&self.vehicle, nominal, &self.ws.links, measured);
        self.reference
            .lead_servos(nominal, &self.ws.links, &self.config, &self.vehicle);
        self.actuation.update(
            &self.vehicle,
            self.intake.predicted(),
            &ff,
            self.reference.joints(),
            dt,
        );
        self.actuation.actuate(&self.vehicle, arm_due, cmd)
    }

    /// Follows the flight plan at plan time `tau`, or the operator's stop transition (`None`):
    /// flat outputs, nominal, controller, mixer.
    fn track(
        &mut self,
        t: f64,
        tau: Option<f64>,
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        let at = match tau {
            Some(tau) => {
                self.plan.eval(tau, &mut self.ws.flat);
                tau
            }
            None => {
                self.phases.eval_stop(t, &mut self.ws.flat);
                t
            }
        };
        let mode = self.config.mode;
        let nominal =
            match crate::flatness::from_flat_outputs(&self.vehicle, at, mode, &mut self.ws) {
                Ok(n) => Ok(n),
                // A plan checked at its samples whose offset pitch stopped converging between them:
                // this tick flies the protocentric nominal of the same flat outputs (the offset's
                // correction is a few per cent of the pitch), and says so.
                Err(_) => {
                    self.nominal_fallbacks = self.nominal_fallbacks.saturating_add(1);
                    crate::flatness::from_flat_outputs(&self.protocentric, at, mode, &mut self.ws)
                }
            };
        match nominal {
            Ok(nominal) => {
                let saturation = self.control(&nominal, (at, tau.is_some()), dt, arm_due, cmd);
                self.reference.set_nominal(Some(nominal));
                saturation
            }
            // Not even that (free fall): the state is sound, the feed-forward is lost. Land
            // from here, this tick already.
            Err(_) => {
                self.fire(FailsafeReason::Nominal, t);
                self.descend(t, self.config.descent_rate, dt, arm_due, cmd)
            }
        }
    }

    /// Vertical descent at `rate` [m/s] from where it began (the phase machine's), arm held.
    fn descend(
        &mut self,
        t: f64,
        rate: f64,
        dt: f64,
        arm_due: bool,
        cmd: &mut ActuatorCommand,
    ) -> Saturation {
        // The file's mass, corrected by the thrust estimate.
        let m_s = self.intake.mass(self.vehicle.total_mass());
        let [x, z] = self.phases.descent(t, rate, self.vehicle.rest.z0 + 0.05);
        let ff = crate::flatness::FeedForward3d {
            p0_d: Vector3::new(x, 0.0, z),
            dp0_d: Vector3::new(0.0, 0.0, rate),
            f0_d: -m_s * GRAVITY * Vector3::z(),
            r0_d: nalgebra::Matrix3::identity(),
            omega0_d: Vector3::zeros(),
            u_r_d: Vector3::zeros(),
        };
        // Hold the arm where it was when the descent began (hold.rs).
        self.reference
            .hold(&self.vehicle, self.intake.state(), &mut self.ws);
        self.reference.drop_lead();
        self.actuation.update(
            &self.vehicle,
            self.intake.predicted(),
            &ff,
            self.reference.joints(),
            dt,
        );
        let sat = self.actuation.actuate(&self.vehicle, arm_due, cmd);
        // Servos in velocity mode hold still; torque joints keep their PD output.
        hold::hold_velocity_servos_in(&self.vehicle, cmd);
        sat
    }
}
