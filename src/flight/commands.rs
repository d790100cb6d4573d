//! The operator's commands to a flight, and the check of a step test before it is sent.

use super::failsafe::FailsafeReason;
use super::phases::Phase;
use super::{stop, Flight};
use crate::flatness::{FeedForwardMode, SegmentKind, Workspace};
use crate::vehicle::{Gains, Vehicle};

/// Commands from the operator to the loop.
#[derive(Debug, Clone, PartialEq)]
pub enum OperatorCommand {
    /// Arm and fly the whole plan without pauses: spool up, take off, the task, land, disarm.
    Fly,
    /// Arm on the ground: the rotors spool up to idle.
    Arm,
    /// Take off and unfold, then hold at the task's start pose.
    TakeOff,
    /// Start the task from its start pose.
    StartTask,
    /// Stop the task: return to its rest pose through a C⁴ transition, then hover.
    Stop,
    /// Fold and land (stopping the task first if it runs).
    Land,
    Disarm,
    Kill,
    Gains(Box<Gains>),
    FeedForward(FeedForwardMode),
    /// A step test while holding in hover: move flat output `output` (0 = x, 1 = z, 2 + k =
    /// link k's absolute angle) by `delta` [m or rad] through a C⁴ transition of `duration` [s],
    /// or at once when `duration` is 0 (a reference step: the feed-forward is the hover's at the
    /// new pose, the feedback alone moves the vehicle, as `tune --step` predicts), then hold.
    /// Refused unless holding in hover and feasible (see [`check_step`]). `Stop` returns to the
    /// hover pose.
    Step {
        output: usize,
        delta: f64,
        duration: f64,
    },
    /// Switch the online thrust estimate's correction of the thrust feed-forward on or off;
    /// the correction then moves at its bounded rate (`estimation::thrust`), never jumps.
    ThrustEstimator(bool),
}

/// An operator command as a sample echoes it (Copy, allocation-free): every command the loop
/// received but the gains and the feed-forward mode (which the sample carries themselves), so a
/// record can replay the flight (`pam-station replay`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandEcho {
    Fly,
    Arm,
    TakeOff,
    StartTask,
    Stop,
    Land,
    Disarm,
    Kill,
    Step {
        output: usize,
        delta: f64,
        duration: f64,
    },
    ThrustEstimator(bool),
}

impl CommandEcho {
    /// The echo of `cmd`; `None` for gains and the mode.
    pub fn of(cmd: &OperatorCommand) -> Option<Self> {
        Some(match cmd {
            OperatorCommand::Fly => Self::Fly,
            OperatorCommand::Arm => Self::Arm,
            OperatorCommand::TakeOff => Self::TakeOff,
            OperatorCommand::StartTask => Self::StartTask,
            OperatorCommand::Stop => Self::Stop,
            OperatorCommand::Land => Self::Land,
            OperatorCommand::Disarm => Self::Disarm,
            OperatorCommand::Kill => Self::Kill,
            OperatorCommand::Step {
                output,
                delta,
                duration,
            } => Self::Step {
                output: *output,
                delta: *delta,
                duration: *duration,
            },
            OperatorCommand::ThrustEstimator(on) => Self::ThrustEstimator(*on),
            OperatorCommand::Gains(_) | OperatorCommand::FeedForward(_) => return None,
        })
    }

    /// The command it echoes.
    pub fn command(&self) -> OperatorCommand {
        match *self {
            Self::Fly => OperatorCommand::Fly,
            Self::Arm => OperatorCommand::Arm,
            Self::TakeOff => OperatorCommand::TakeOff,
            Self::StartTask => OperatorCommand::StartTask,
            Self::Stop => OperatorCommand::Stop,
            Self::Land => OperatorCommand::Land,
            Self::Disarm => OperatorCommand::Disarm,
            Self::Kill => OperatorCommand::Kill,
            Self::Step {
                output,
                delta,
                duration,
            } => OperatorCommand::Step {
                output,
                delta,
                duration,
            },
            Self::ThrustEstimator(on) => OperatorCommand::ThrustEstimator(on),
        }
    }

    /// Its name in a record: `takeoff`, `step 0 0.1 2.0`, …
    pub fn name(&self) -> String {
        match self {
            Self::Fly => "fly".into(),
            Self::Arm => "arm".into(),
            Self::TakeOff => "takeoff".into(),
            Self::StartTask => "start-task".into(),
            Self::Stop => "stop".into(),
            Self::Land => "land".into(),
            Self::Disarm => "disarm".into(),
            Self::Kill => "kill".into(),
            Self::Step {
                output,
                delta,
                duration,
            } => format!("step {output} {delta:?} {duration:?}"),
            Self::ThrustEstimator(on) => {
                format!("thrust-estimator {}", if *on { "on" } else { "off" })
            }
        }
    }

    /// Reads [`CommandEcho::name`] back.
    pub fn parse(s: &str) -> Option<Self> {
        let mut w = s.split_whitespace();
        Some(match w.next()? {
            "fly" => Self::Fly,
            "arm" => Self::Arm,
            "takeoff" => Self::TakeOff,
            "start-task" => Self::StartTask,
            "stop" => Self::Stop,
            "land" => Self::Land,
            "disarm" => Self::Disarm,
            "kill" => Self::Kill,
            "step" => Self::Step {
                output: w.next()?.parse().ok()?,
                delta: w.next()?.parse().ok()?,
                duration: w.next()?.parse().ok()?,
            },
            "thrust-estimator" => match w.next()? {
                "on" => Self::ThrustEstimator(true),
                "off" => Self::ThrustEstimator(false),
                _ => return None,
            },
            _ => return None,
        })
    }
}

/// Checks a step test before it is sent: the output exists, the numbers are finite, and the
/// C⁴ transition from `task`'s rest pose (the hover) to the stepped pose is feasible for
/// `vehicle` (dynamic nominal). Pure; allocates.
pub fn check_step(
    vehicle: &Vehicle,
    task: &crate::flatness::Trajectory,
    output: usize,
    delta: f64,
    duration: f64,
) -> Result<(), String> {
    let n = vehicle.link_count();
    if output >= 2 + n || output >= stop::OUTPUTS {
        return Err(format!(
            "output {output} does not exist (x, z and {n} link angles)"
        ));
    }
    if !(delta.is_finite() && duration.is_finite() && duration >= 0.0) {
        return Err(
            "the step and its duration must be finite, the duration positive or 0 (a reference step)"
                .into(),
        );
    }
    let rest = stop::rest_targets(task);
    let mut target = rest;
    target[output] += delta;
    let mut tr = stop::Transition::new();
    tr.set_start_at_rest(task.form, &rest, n);
    tr.plan_to(0.0, duration, &target);
    let mut ws = Workspace::new(vehicle);
    let mut f = crate::flatness::Feasibility::new(vehicle);
    for i in 0..=200 {
        let t = duration * i as f64 / 200.0;
        tr.eval(t, &mut ws.flat);
        let nom = crate::flatness::from_flat_outputs(vehicle, t, FeedForwardMode::Dynamic, &mut ws)
            .map_err(|e| e.to_string())?;
        f.sample(vehicle, &nom, &ws.links, &ws.thrusts_dynamic);
    }
    let report = f.report();
    if report.is_feasible() {
        Ok(())
    } else {
        Err(report
            .violations()
            .map(|c| c.plain())
            .collect::<Vec<_>>()
            .join("; "))
    }
}

impl Flight {
    /// An operator command, between ticks.
    pub fn command(&mut self, cmd: OperatorCommand, t: f64) {
        self.counters.received(&cmd);
        let phase = self.phases.phase();
        match cmd {
            OperatorCommand::Fly | OperatorCommand::Arm => {
                if phase == Phase::Disarmed {
                    self.actuation.controller_mut().reset();
                    self.phases.clock_mut().arm(cmd == OperatorCommand::Fly);
                    self.safety.arm(t);
                    self.enter(Phase::SpoolUp, t);
                }
            }
            OperatorCommand::TakeOff => {
                if phase == Phase::Armed {
                    self.start_plan(t);
                }
            }
            OperatorCommand::StartTask => {
                if self.phases.before_task() {
                    self.phases.clock_mut().start_task();
                }
            }
            OperatorCommand::Stop => {
                if self.phases.stoppable() {
                    self.begin_stop(t);
                } else if self.phases.in_transfer() {
                    self.begin_hold(t);
                }
            }
            OperatorCommand::Step {
                output,
                delta,
                duration,
            } => {
                let n = self.vehicle.link_count();
                if self.phases.holding_hover()
                    && output < 2 + n
                    && delta.is_finite()
                    && duration.is_finite()
                    && duration >= 0.0
                {
                    let mut target = stop::rest_targets(self.plan.task());
                    target[output] += delta;
                    if self.phases.plan_step(
                        t,
                        duration,
                        &target,
                        &self.plan,
                        &self.vehicle,
                        &mut self.ws,
                    ) {
                        self.enter(Phase::StepTest, t);
                    }
                }
            }
            OperatorCommand::Land => match phase {
                Phase::Plan(SegmentKind::Task) | Phase::StepTest => {
                    self.phases.clock_mut().request_land();
                    self.begin_stop(t);
                }
                Phase::Plan(SegmentKind::Unfold) if self.phases.before_task() => {
                    // Holding at the task's start pose, which is also its end pose: fold.
                    self.phases.clock_mut().request_land();
                    self.phases.clock_mut().fold_now();
                }
                // Held after a Stop in a transfer: back to the last target, then fold and land.
                Phase::Stopping if self.phases.holding() => {
                    self.phases.clock_mut().request_land();
                    self.leave_hold(t);
                }
                // A transfer (a goto's) ends at rest by itself: finish it, then fold and land.
                Phase::Plan(SegmentKind::Takeoff)
                | Phase::Plan(SegmentKind::Unfold)
                | Phase::Plan(SegmentKind::Transfer)
                | Phase::Stopping
                | Phase::Plan(SegmentKind::Hover) => {
                    self.phases.clock_mut().request_land();
                }
                Phase::Armed | Phase::SpoolUp => self.enter(Phase::Disarmed, t),
                _ => {}
            },
            OperatorCommand::Disarm => {
                if matches!(
                    phase,
                    Phase::Landed | Phase::SpoolUp | Phase::Armed | Phase::Cut
                ) {
                    self.enter(Phase::Disarmed, t);
                }
            }
            OperatorCommand::Kill => self.fire(FailsafeReason::Kill, t),
            OperatorCommand::ThrustEstimator(on) => self.intake.set_thrust_on(on),
            OperatorCommand::Gains(g) => {
                // New gains are unproven until they fly calm (the divergence alarm's revert).
                self.actuation.controller_mut().set_gains(*g);
                self.safety.gains_changed(t);
            }
            OperatorCommand::FeedForward(m) => {
                if m != self.config.mode {
                    self.config.mode = m;
                    self.actuation.controller_mut().mode_changed();
                    // The rotor lead must not differentiate across the mode's jump.
                    self.reference.drop_lead();
                }
            }
        }
    }

    /// Records that the real-time code panicked: the motors are cut (the caller sends the cut).
    pub fn panicked(&mut self, t: f64) {
        self.fire(FailsafeReason::Panic, t);
    }
}
