//! What a flight is configured with: rates, limits, the geofence, the links' status for the
//! arming checks.

use crate::flatness::FeedForwardMode;
use nalgebra::Vector3;
use std::fmt;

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
    /// Which actuator and measurement lags the commands lead (`docs/control.md`, "Lag
    /// compensation"), default [`LAG_COMPENSATION_DEFAULT`].
    pub lag_compensation: LagCompensation,
}

/// The lag compensation's parts (`docs/control.md`, "Lag compensation"):
/// - `servo`: a velocity servo's command gets τ_s θ̈^d on top of eq. (8), τ_s from the
///   vehicle file's `actuator.time_constant` (at the motor, through the transmission);
/// - `rotor`: the thrust and base-torque feed-forward lead by τ_r d/dt of themselves, τ_r the
///   file's `rotors.time_constant`;
/// - `latency`: the measured state is predicted forward over its age (the tick's time less the
///   measurement's stamp) at its measured rates before the controller closes the loop on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LagCompensation {
    pub servo: bool,
    pub rotor: bool,
    pub latency: bool,
}

impl LagCompensation {
    pub const NONE: LagCompensation = LagCompensation {
        servo: false,
        rotor: false,
        latency: false,
    };
    pub const ALL: LagCompensation = LagCompensation {
        servo: true,
        rotor: true,
        latency: true,
    };
    /// The names of the parts, as `--lag-compensation` takes them.
    pub const PARTS: [&'static str; 3] = ["servo", "rotor", "latency"];

    /// From `none`, `all`, or a comma-separated list of [`LagCompensation::PARTS`].
    pub fn parse(text: &str) -> Result<Self, String> {
        let text = text.trim();
        match text {
            "none" | "off" => return Ok(Self::NONE),
            "all" | "on" => return Ok(Self::ALL),
            _ => {}
        }
        let mut c = Self::NONE;
        for part in text.split(',').map(str::trim) {
            match part {
                "servo" => c.servo = true,
                "rotor" => c.rotor = true,
                "latency" => c.latency = true,
                "" => return Err("an empty part in the list".into()),
                other => {
                    return Err(format!(
                        "unknown part `{other}` (expected none, all, or a list of {})",
                        Self::PARTS.join(", ")
                    ))
                }
            }
        }
        Ok(c)
    }

    pub fn any(&self) -> bool {
        self.servo || self.rotor || self.latency
    }
}

impl fmt::Display for LagCompensation {
    /// `none`, `all`, or the parts on, comma-separated: what [`LagCompensation::parse`] reads.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if *self == Self::NONE {
            return f.write_str("none");
        }
        if *self == Self::ALL {
            return f.write_str("all");
        }
        let on = [self.servo, self.rotor, self.latency];
        let parts: Vec<&str> = Self::PARTS
            .iter()
            .zip(on)
            .filter_map(|(p, on)| on.then_some(*p))
            .collect();
        f.write_str(&parts.join(","))
    }
}

/// What flights on a vehicle with lags compensate unless told otherwise (`--lag-compensation`):
/// the part measured to help, the servo lead (`docs/control.md`, "Lag compensation": on the
/// realistic model's measured state it takes Table II's identified dynamic (b) from 16.0 to
/// 3.3 mm). The rotor lead and the latency prediction are exact alone; beside it they help (c)
/// and cost (b) (`docs/results.md`). The station applies it per link (`LinkChoice::lag_compensation`): not on
/// the ideal model, nor on the motion-capture chain, where it measured worse.
pub const LAG_COMPENSATION_DEFAULT: LagCompensation = LagCompensation {
    servo: true,
    rotor: false,
    latency: false,
};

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
    /// What the VTOL board's monitors raise (hardware links only).
    pub vtol_alarm: Option<crate::link::VtolAlarm>,
}

impl LinkStatus {
    pub const OK: LinkStatus = LinkStatus {
        vtol_ok: true,
        arm_ok: true,
        vtol_alarm: None,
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
            // The paper's controller: the station turns the compensation on for the links
            // whose plant has lags (`LinkChoice::lag_compensation`).
            lag_compensation: LagCompensation::NONE,
        }
    }
}
