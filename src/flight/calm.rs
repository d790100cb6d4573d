//! The gains a divergence alarm reverts to (`docs/safety.md`, "Divergence alarm").

use super::divergence::{AlarmAction, Detector, PROVE_TIME};
use crate::control::Controller;
use crate::vehicle::Gains;

/// What the revert of gains changed in flight knows: the last set that flew calm for
/// [`PROVE_TIME`] (when `known`), since when the set flying now has flown unproven, and whether
/// the operator changed the gains since arming.
pub(super) struct CalmGains {
    /// The last gains that flew calm for [`PROVE_TIME`], when `known`.
    gains: Gains,
    known: bool,
    /// Since when the controller's gains have flown, while they have not yet proved calm.
    unproven_since: Option<f64>,
    /// The operator changed the gains since arming.
    changed: bool,
}

impl CalmGains {
    /// Nothing proved yet; `gains` (the flight's first) hold the place of the calm set without
    /// counting as one.
    pub(super) fn new(gains: Gains) -> Self {
        Self {
            gains,
            known: false,
            unproven_since: None,
            changed: false,
        }
    }

    /// Arming at `t` [s]: the gains flying start unproven, none is known calm, none changed.
    pub(super) fn armed(&mut self, t: f64) {
        self.known = false;
        self.unproven_since = Some(t);
        self.changed = false;
    }

    /// The operator's new gains at `t` [s]: unproven until they fly calm.
    pub(super) fn changed(&mut self, t: f64) {
        self.unproven_since = Some(t);
        self.changed = true;
    }

    /// What an oscillation alarm does: reverts `controller` to the calm set when the gains
    /// changed in flight and the set flying has not proved itself, and `revert` allows it
    /// (`FlightConfig::revert_on_divergence`); else says why not.
    pub(super) fn on_oscillation(
        &mut self,
        revert: bool,
        controller: &mut Controller,
    ) -> AlarmAction {
        if !revert {
            AlarmAction::RevertOff
        } else if !self.changed {
            AlarmAction::AlarmOnly
        } else if self.unproven_since.is_none() {
            AlarmAction::GainsFlewCalm
        } else if !self.known {
            AlarmAction::NoStableSet
        } else {
            controller.set_gains_from(&self.gains);
            self.unproven_since = None;
            AlarmAction::RevertedGains
        }
    }

    /// Gains that flew calm for [`PROVE_TIME`] by `t` [s] (as `detector` saw them) become the
    /// set an alarm reverts to.
    pub(super) fn promote(&mut self, t: f64, detector: &Detector, controller: &Controller) {
        if let Some(t0) = self.unproven_since {
            let calm = detector.flew_calm(t).min(t - t0);
            if calm >= PROVE_TIME {
                self.gains.copy_from(controller.gains());
                self.known = true;
                self.unproven_since = None;
            }
        }
    }
}
