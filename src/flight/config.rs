//! What a flight is configured with: rates, limits, the geofence, the links' status for the
//! arming checks.

use super::*;

/// Loop and safety settings. Defaults are CONVENTIONS §2 and the failsafe table of
/// `docs/safety.md`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightConfig {
    pub mode: FeedForwardMode,
    /// Propeller command rate [Hz], default 500; the loop ticks at this rate.
    pub vtol_rate: f64,
    /// Arm command rate [Hz], default 250 (every other tick).
    pub arm_rate: f64,
    /// Rotors idle after arming before take-off [s], default 1.
    pub spool_up: f64,
    /// Disarm this long after touchdown [s], default 2.
    pub auto_disarm: f64,
    /// The state is stale after [s], default 0.05.
    pub stale_state: f64,
    /// Largest tolerated |roll| or |pitch| [rad], default 60°.
    pub max_tilt: f64,
    /// Blind descent: fraction of hover thrust [-] and longest duration [s], defaults 0.9 and 2.
    pub blind_thrust: f64,
    pub blind_time: f64,
    /// Emergency descent rate once the state is back [m/s], default 0.3.
    pub descent_rate: f64,
    /// Battery below this is low [V], default 13.6 (4S at 3.4 V per cell).
    pub battery_low: f64,
    /// A link is lost after this much silence [s], default 0.1.
    pub link_timeout: f64,
    /// The box P0 must stay in (the site's), if any.
    pub geofence: Option<Geofence>,
    /// A growing-oscillation alarm reverts gains changed in flight to the last set that flew
    /// calm (`docs/safety.md`, "Divergence alarm"), default true; false: alarm only.
    pub revert_on_divergence: bool,
    /// Correct the thrust feed-forward with the online thrust estimate (`docs/control.md`,
    /// "Online thrust estimate"), default [`THRUST_ESTIMATOR_DEFAULT`]. The estimate runs and is
    /// recorded either way; off, the feed-forward keeps the file's mass.
    pub thrust_estimator: bool,
}

/// Whether flights correct their thrust feed-forward with the online estimate unless told
/// otherwise (`--thrust-estimator`): measured in `docs/control.md`.
pub const THRUST_ESTIMATOR_DEFAULT: bool = true;

/// An axis-aligned box in the world frame [m] (NED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geofence {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Geofence {
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }
}

/// Whether each link is alive, as the runner sees it from the links' health.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkStatus {
    pub vtol_ok: bool,
    pub arm_ok: bool,
}

impl LinkStatus {
    pub const OK: LinkStatus = LinkStatus {
        vtol_ok: true,
        arm_ok: true,
    };
}

impl Default for FlightConfig {
    fn default() -> Self {
        Self {
            mode: FeedForwardMode::Dynamic,
            vtol_rate: 500.0,
            arm_rate: 250.0,
            spool_up: 1.0,
            auto_disarm: 2.0,
            stale_state: 0.05,
            max_tilt: 60f64.to_radians(),
            blind_thrust: 0.9,
            blind_time: 2.0,
            descent_rate: 0.3,
            battery_low: 13.6,
            link_timeout: 0.1,
            geofence: None,
            revert_on_divergence: true,
            thrust_estimator: THRUST_ESTIMATOR_DEFAULT,
        }
    }
}
