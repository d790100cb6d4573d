//! The loop's own counters, and what they put in the telemetry sample.

use super::commands::{CommandEcho, OperatorCommand};
use super::sample::Sample;

/// What the loop counts: its ticks and which of them command the arm, the last tick's time,
/// the operator commands received (the last one echoed in the sample), and whether the tick
/// fills its sample at all. Nothing the loop decides reads them but the arm's turn and the
/// tick's length.
pub(super) struct Counters {
    /// Ticks started so far.
    tick: u64,
    /// The arm is commanded every `arm_every` ticks (the VTOL rate over the arm rate).
    arm_every: u64,
    /// The last tick's time [s].
    last_t: f64,
    /// Fill the tick's telemetry sample (default); off when nobody reads it (a headless
    /// flight: `RunSpec::unread`). Nothing the loop decides reads the sample.
    sampling: bool,
    /// The last operator command received (the gains and mode aside), and how many so far.
    last_command: Option<CommandEcho>,
    commands: u32,
}

impl Counters {
    pub(super) fn new(arm_every: u64) -> Self {
        Self {
            tick: 0,
            arm_every,
            last_t: 0.0,
            sampling: true,
            last_command: None,
            commands: 0,
        }
    }

    /// Starts the tick at `t` [s]: its length since the last one [s] (never negative), and
    /// whether the arm is commanded in it.
    pub(super) fn start_tick(&mut self, t: f64) -> (f64, bool) {
        let dt = (t - self.last_t).max(0.0);
        self.last_t = t;
        let arm_due = self.tick.is_multiple_of(self.arm_every);
        self.tick += 1;
        (dt, arm_due)
    }

    /// Counts an operator command, and remembers it for the sample's echo (gains and mode have
    /// none).
    pub(super) fn received(&mut self, cmd: &OperatorCommand) {
        if let Some(e) = CommandEcho::of(cmd) {
            self.last_command = Some(e);
            self.commands = self.commands.wrapping_add(1);
        }
    }

    pub(super) fn sampling(&self) -> bool {
        self.sampling
    }

    pub(super) fn set_sampling(&mut self, on: bool) {
        self.sampling = on;
    }

    /// Their part of the tick's sample: the tick's number and the command echo.
    pub(super) fn fill(&self, s: &mut Sample) {
        s.tick = self.tick - 1;
        s.command = self.last_command;
        s.commands = self.commands;
    }
}
