//! What happened to the simulated vehicle (touchdowns, strikes, crashes), in a fixed ring.

use super::*;

/// What the simulator reports, not hides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SimEvent {
    /// A landing-gear foot touched down at this normal speed [m/s].
    Touchdown { t: f64, foot: usize, speed: f64 },
    /// A touchdown above [`contact::HARD_LANDING_SPEED`].
    HardLanding { t: f64, foot: usize, speed: f64 },
    /// Every foot left the ground.
    LiftOff { t: f64 },
    /// An arm link's end touched the ground.
    ArmStrike { t: f64, link: usize, speed: f64 },
    /// A rotor hub touched the ground: the vehicle has crashed.
    Crash { t: f64, rotor: usize, speed: f64 },
}

impl Sim {
    pub(super) fn push_event(&mut self, e: SimEvent) {
        self.events[self.event_count % EVENTS] = Some(e);
        self.event_count += 1;
    }

    /// Events so far (touchdowns, lift-offs, hard landings, arm strikes), oldest first; the ring
    /// keeps the last 64.
    pub fn events(&self) -> impl Iterator<Item = &SimEvent> {
        let n = self.event_count.min(EVENTS);
        let start = self.event_count - n;
        (start..self.event_count).filter_map(move |i| self.events[i % EVENTS].as_ref())
    }

    /// Number of events ever recorded.
    pub fn event_count(&self) -> usize {
        self.event_count
    }
}
