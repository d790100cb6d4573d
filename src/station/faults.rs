//! Fault specs as the operator writes them (`KIND@T`, `fly --fault`), for fault tests in
//! simulation.

use super::StationError;
use crate::link::FaultKind;
use crate::vehicle::Vehicle;

/// The fault kinds `--fault` takes, for messages and help.
pub const FAULT_KINDS: &str = "state-freeze, state-drop, stuck-rotor, stall-joint, battery-cut, battery-low, vtol-link-loss, arm-link-loss, nan-state, loop-panic, kill, payload";

/// The heaviest payload `payload@T:KG` may add: the vehicle's weight with it at most this
/// fraction of the rotors' total maximum thrust, so that the loop keeps some thrust to control
/// with (for the paper's vehicle, 0.36 kg).
pub const MAX_PAYLOAD_THRUST_FRACTION: f64 = 0.9;

/// The largest payload [kg] `vehicle` may be given (`payload@T:KG`).
///
/// ```
/// # use pam_station::station::{faults::max_payload, load_vehicle};
/// let (v, _) = load_vehicle(None).unwrap();
/// assert!((max_payload(&v) - 0.362).abs() < 1e-3); // 0.9 · 4 · 5.26 N / g − 1.568 kg
/// ```
pub fn max_payload(vehicle: &Vehicle) -> f64 {
    let thrust = vehicle.rotors.count() as f64 * vehicle.rotors.thrust_max;
    (MAX_PAYLOAD_THRUST_FRACTION * thrust / crate::vehicle::GRAVITY - vehicle.total_mass()).max(0.0)
}

/// The latest time a fault may be set for [s since the start]: two hours, longer than any
/// flight (a task lasts at most [`crate::flatness::MAX_TASK_S`]; take-off and landing add
/// minutes). `docs/safety.md`.
pub const MAX_FAULT_T_S: f64 = 7200.0;

/// Parses `KIND@T` or `KIND:N@T` (N counts rotors or joints from 1), or `payload@T:KG`: the
/// time [s since the start of the flight] and the fault.
///
/// ```
/// # use pam_station::station::{faults::parse_fault, load_vehicle};
/// # use pam_station::link::FaultKind;
/// let (v, _) = load_vehicle(None).unwrap();
/// assert_eq!(parse_fault("stuck-rotor:2@12.5", &v).unwrap(), (12.5, FaultKind::StuckRotor(1)));
/// ```
pub fn parse_fault(spec: &str, vehicle: &Vehicle) -> Result<(f64, FaultKind), StationError> {
    let bad = |why: &str| StationError::BadInput(format!("--fault {spec}: {why}"));
    let (kind, at) = spec
        .split_once('@')
        .ok_or_else(|| bad("expected KIND@T, e.g. state-freeze@5"))?;
    // A payload carries its mass after the time: payload@T:KG.
    let (at, kg) = match (kind, at.split_once(':')) {
        ("payload", Some((at, kg))) => (at, Some(kg)),
        ("payload", None) => return Err(bad("expected payload@T:KG, e.g. payload@20:0.1")),
        _ => (at, None),
    };
    let t: f64 = at.parse().map_err(|_| bad("T must be a time in seconds"))?;
    if !(t.is_finite() && t >= 0.0) {
        return Err(bad("T must be a time in seconds, at least 0"));
    }
    if t > MAX_FAULT_T_S {
        return Err(bad(&format!(
            "T must be at most {MAX_FAULT_T_S} s, longer than any flight"
        )));
    }
    let (name, index) = match kind.split_once(':') {
        Some((n, i)) => (
            n,
            Some(
                i.parse::<usize>()
                    .map_err(|_| bad("the index after `:` must be a whole number from 1"))?,
            ),
        ),
        None => (kind, None),
    };
    let one_based = |i: Option<usize>, count: usize, what: &str| -> Result<usize, StationError> {
        let i = i.unwrap_or(1);
        if i == 0 || i > count {
            Err(bad(&format!("{what} {i} does not exist (1 to {count})")))
        } else {
            Ok(i - 1)
        }
    };
    let k = match name {
        "state-freeze" => FaultKind::StateFreeze,
        "state-drop" => FaultKind::StateDrop,
        "stuck-rotor" => FaultKind::StuckRotor(one_based(index, vehicle.rotors.count(), "rotor")?),
        "stall-joint" => FaultKind::StallJoint(one_based(index, vehicle.link_count(), "joint")?),
        "battery-cut" => FaultKind::BatteryCut,
        "battery-low" => FaultKind::BatteryLow,
        "vtol-link-loss" => FaultKind::VtolLinkLoss,
        "arm-link-loss" => FaultKind::ArmLinkLoss,
        "nan-state" => FaultKind::NanState,
        "loop-panic" => FaultKind::LoopPanic,
        "kill" => FaultKind::Kill,
        "payload" => {
            if index.is_some() {
                return Err(bad("expected payload@T:KG (a payload takes no index)"));
            }
            let kg: f64 = kg
                .unwrap_or("")
                .parse()
                .map_err(|_| bad("KG must be a mass in kilograms"))?;
            let cap = max_payload(vehicle);
            if !(kg.is_finite() && kg > 0.0) {
                return Err(bad("KG must be a mass in kilograms, above 0"));
            }
            if kg > cap {
                return Err(bad(&format!(
                    "KG must be at most {cap:.3} kg: with it the vehicle would weigh more than {:.0} % of its rotors' maximum thrust",
                    MAX_PAYLOAD_THRUST_FRACTION * 100.0
                )));
            }
            FaultKind::Payload(kg)
        }
        _ => return Err(bad(&format!("unknown kind ({FAULT_KINDS})"))),
    };
    Ok((t, k))
}

/// Whether a serial link can produce this fault here: over the hardware only the operator's
/// kill and the loop's own panic can be injected.
pub fn injectable_over_serial(kind: FaultKind) -> bool {
    matches!(kind, FaultKind::Kill | FaultKind::LoopPanic)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_parses_and_bad_specs_name_the_flag() {
        let (v, _) = super::super::load_vehicle(None).unwrap();
        for k in FAULT_KINDS.split(", ").filter(|k| *k != "payload") {
            assert!(parse_fault(&format!("{k}@1"), &v).is_ok(), "{k}");
        }
        assert_eq!(
            parse_fault("payload@12.5:0.1", &v).unwrap(),
            (12.5, FaultKind::Payload(0.1))
        );
        assert_eq!(
            parse_fault("stall-joint:2@0", &v).unwrap(),
            (0.0, FaultKind::StallJoint(1))
        );
        for (spec, why) in [
            ("kill", "expected KIND@T"),
            ("kill@-1", "at least 0"),
            ("kill@nan", "at least 0"),
            ("kill@x", "a time in seconds"),
            ("stuck-rotor:0@1", "rotor 0 does not exist (1 to 4)"),
            ("stuck-rotor:5@1", "rotor 5 does not exist (1 to 4)"),
            ("stall-joint:x@1", "whole number"),
            ("melt@1", "unknown kind"),
            ("kill@7200.5", "at most 7200 s"),
            ("kill@1e300", "at most 7200 s"),
            ("payload@3", "expected payload@T:KG"),
            ("payload@3:", "a mass in kilograms"),
            ("payload@3:x", "a mass in kilograms"),
            ("payload@3:-0.1", "above 0"),
            ("payload@3:0", "above 0"),
            ("payload@3:nan", "above 0"),
            ("payload@3:inf", "above 0"),
            ("payload@3:0.5", "at most 0.362 kg"),
            ("payload@x:0.1", "a time in seconds"),
            ("payload:2@3", "a payload takes no index"),
        ] {
            let e = parse_fault(spec, &v).unwrap_err();
            assert!(e.is_bad_input(), "{spec}");
            let m = e.to_string();
            assert!(
                m.starts_with(&format!("--fault {spec}: ")) && m.contains(why),
                "{m}"
            );
        }
    }
}
