//! Flying a record again: its vehicle, gains, task, feed-forward mode, simulated vehicle and
//! faults from its metadata, and every operator command, gain change and feed-forward switch
//! at the tick it took effect (the record's event lines), so that the replay's rows are the
//! record's (`pam-station replay RECORD`).

use super::goto::{parse_waypoints, GotoRequest};
use super::setup::{key, MAX_RATE_HZ, MIN_RATE_HZ};
use super::{
    parse_fault, FlightRequest, IdentifiedInput, Input, LinkChoice, Source, StationError,
    TaskInput, DEFAULT_RATES,
};
use crate::flatness::{FeedForwardMode, Trajectory};
use crate::flight::{CommandEcho, OperatorCommand};
use crate::link::StatePath;
use crate::sim::{Imperfections, ModelKind};
use crate::telemetry::Record;
use crate::vehicle::{Gains, Vehicle};

/// The physics rate of records without `physics_rate_hz` [Hz].
pub const PHYSICS_RATE_BEFORE: f64 = 1000.0;

fn bad(path: &std::path::Path, field: &str, why: impl std::fmt::Display) -> StationError {
    StationError::BadInput(format!("{}: field `{field}`: {why}", path.display()))
}

/// A metadata value written over several lines (a file's text), joined back.
fn text(record: &Record, k: &str) -> Option<String> {
    let lines: Vec<&str> = record
        .metadata
        .iter()
        .filter(|(key, _)| key == k)
        .map(|(_, v)| v.as_str())
        .collect();
    (!lines.is_empty()).then(|| lines.join("\n"))
}

/// The gains a record's gain event sets: `k_p0_p=[x,y,z] … k_p=[…] k_d=[…]`, the joints in the
/// vehicle's link order.
pub fn parse_gains_event(detail: &str, base: &Gains, vehicle: &Vehicle) -> Result<Gains, String> {
    let mut g = base.clone();
    let mut joints_p = None;
    let mut joints_d = None;
    for item in detail.split_whitespace() {
        let (name, list) = item
            .split_once('=')
            .ok_or_else(|| format!("`{item}` is not NAME=[…]"))?;
        let values: Vec<f64> = list
            .trim_start_matches('[')
            .trim_end_matches(']')
            .split(',')
            .filter(|v| !v.is_empty())
            .map(|v| {
                v.parse::<f64>()
                    .map_err(|_| format!("{name}: `{v}` is not a number"))
            })
            .collect::<Result<_, _>>()?;
        if values.iter().any(|v| !v.is_finite()) {
            return Err(format!("{name}: not finite"));
        }
        let three = |v: &[f64]| -> Result<[f64; 3], String> {
            v.try_into()
                .map_err(|_| format!("{name}: 3 values expected, got {}", v.len()))
        };
        match name {
            "k_p0_p" => g.vtol.k_p0_p = three(&values)?,
            "k_p0_d" => g.vtol.k_p0_d = three(&values)?,
            "k_r0_p" => g.vtol.k_r0_p = three(&values)?,
            "k_r0_d" => g.vtol.k_r0_d = three(&values)?,
            "k_p" => joints_p = Some(values),
            "k_d" => joints_d = Some(values),
            other => return Err(format!("unknown gain `{other}`")),
        }
    }
    let n = vehicle.link_count();
    for (values, which) in [(joints_p, 0), (joints_d, 1)] {
        let Some(values) = values else { continue };
        if values.len() != n {
            return Err(format!(
                "{} joint gains for a vehicle with {n} links",
                values.len()
            ));
        }
        let mut k = 0;
        for arm in &mut g.arms {
            let dst = if which == 0 {
                &mut arm.k_p
            } else {
                &mut arm.k_d
            };
            for v in dst.iter_mut() {
                *v = values[k];
                k += 1;
            }
        }
    }
    Ok(g)
}

/// The record's `station` of a flown `goto` (`goto --fly`).
pub const GOTO_STATION: &str = "goto --fly";

/// The metadata value `k`, which a replay needs.
fn required<'a>(
    path: &std::path::Path,
    record: &'a Record,
    k: &str,
) -> Result<&'a str, StationError> {
    record
        .meta(k)
        .ok_or_else(|| bad(path, k, "missing: this record cannot be replayed"))
}

/// The goto a record flew (`goto_from` and `goto`), planned again when it is replayed; `None`
/// for a record of a designed trajectory. A goto record from before its targets were written is
/// refused: it keeps its final hold, not its transfers.
fn goto_request(
    path: &std::path::Path,
    record: &Record,
) -> Result<Option<GotoRequest>, StationError> {
    let Some(from) = record.meta(key::GOTO_FROM) else {
        if record
            .meta(key::STATION)
            .is_some_and(|s| s.starts_with(GOTO_STATION))
        {
            return Err(bad(
                path,
                key::GOTO_FROM,
                "missing: a goto flight from before its targets were recorded keeps its final hold, not its transfers, so it cannot be replayed",
            ));
        }
        return Ok(None);
    };
    let xz: Vec<f64> = from
        .split_whitespace()
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|_| {
            bad(
                path,
                key::GOTO_FROM,
                format!("`{from}` is not `x z` in metres"),
            )
        })?;
    let from = match xz[..] {
        [x, z] if x.is_finite() && z.is_finite() => [x, z],
        _ => {
            return Err(bad(
                path,
                key::GOTO_FROM,
                format!("`{from}` is not `x z` in metres"),
            ))
        }
    };
    let text = text(record, key::GOTO).ok_or_else(|| bad(path, key::GOTO, "missing"))?;
    let waypoints = parse_waypoints(&text).map_err(|e| bad(path, key::GOTO, e))?;
    Ok(Some(GotoRequest {
        from,
        waypoints,
        options: crate::flatness::transfer::TransferOptions::default(),
        file: None,
    }))
}

/// The designed trajectory a record flew (`trajectory_text`, at the record's `duration_s`),
/// and its text.
fn designed_task(
    path: &std::path::Path,
    record: &Record,
    vehicle: &Vehicle,
) -> Result<(Trajectory, String), StationError> {
    let get = |k: &str| required(path, record, k);
    let task_text = text(record, key::TRAJECTORY_TEXT)
        .ok_or_else(|| bad(path, key::TRAJECTORY_TEXT, "missing"))?;
    let mut task = Trajectory::from_toml(&task_text, vehicle)
        .map_err(|e| bad(path, key::TRAJECTORY_TEXT, e))?;
    let duration: f64 = get(key::DURATION)?
        .parse()
        .map_err(|_| bad(path, key::DURATION, "not a number"))?;
    if !(duration.is_finite() && duration >= 0.0) {
        return Err(bad(
            path,
            key::DURATION,
            format!("{duration} is not a duration in seconds"),
        ));
    }
    if (duration - task.envelope.duration).abs() > 1e-12 {
        task = task
            .with_duration(duration)
            .map_err(|e| bad(path, key::DURATION, e))?;
    }
    Ok((task, task_text))
}

/// The request that flies `record` (read from `path`) again, with every command at the tick it
/// took effect and the record's own compensation; it records nothing unless the caller sets
/// `record`. A record of a flight over the
/// serial links, or one without the metadata (an older format), is refused naming the field.
pub fn from_record(path: &std::path::Path, record: &Record) -> Result<FlightRequest, StationError> {
    let get = |k: &str| required(path, record, k);
    let goto = goto_request(path, record)?;
    if get(key::LINK)? != "sim" {
        return Err(bad(
            path,
            key::LINK,
            "the flight was over the serial links; a replay flies the simulated vehicle only",
        ));
    }
    let vehicle_text =
        text(record, key::VEHICLE).ok_or_else(|| bad(path, key::VEHICLE, "missing"))?;
    let file_vehicle = Vehicle::from_toml(&vehicle_text).map_err(|e| bad(path, key::VEHICLE, e))?;
    // The identified values the flight applied to its vehicle, applied again.
    let identified = match text(record, key::IDENTIFIED) {
        Some(t) => Some(super::identify::UsedIdentified {
            params: crate::vehicle::IdentifiedParams::from_toml(&t, &file_vehicle)
                .map_err(|e| bad(path, key::IDENTIFIED, e))?,
            source: Source {
                name: record
                    .meta(key::IDENTIFIED_FILE)
                    .unwrap_or("(recorded)")
                    .to_string(),
                dir: None,
                text: t,
            },
        }),
        None => None,
    };
    let vehicle = match &identified {
        Some(u) => u.params.apply(&file_vehicle),
        None => file_vehicle.clone(),
    };
    let gains_text = text(record, key::GAINS).ok_or_else(|| bad(path, key::GAINS, "missing"))?;
    let gains = Gains::from_toml(&gains_text, &vehicle).map_err(|e| bad(path, key::GAINS, e))?;
    let mode: FeedForwardMode = get(key::FEEDFORWARD)?
        .parse()
        .map_err(|e| bad(path, key::FEEDFORWARD, e))?;
    let model = match get(key::MODEL)? {
        "ideal" => ModelKind::Ideal,
        "realistic" => ModelKind::Realistic,
        other => {
            return Err(bad(
                path,
                key::MODEL,
                format!("`{other}` is not ideal or realistic"),
            ))
        }
    };
    let seed: u64 = get(key::SEED)?
        .parse()
        .map_err(|_| bad(path, key::SEED, "not a whole number"))?;
    let state = match record.meta(key::STATE).unwrap_or("sim") {
        "mocap" => StatePath::Mocap,
        _ => StatePath::Sim,
    };
    let without = match text(record, key::WITHOUT) {
        Some(w) if !w.trim().is_empty() => {
            Imperfections::parse(w.trim()).map_err(|e| bad(path, key::WITHOUT, e))?
        }
        _ => Imperfections::default(),
    };
    let vtol_rate: f64 = get(key::VTOL_RATE)?
        .parse()
        .map_err(|_| bad(path, key::VTOL_RATE, "not a number"))?;
    // The arm's rate is not recorded: the default, which every front-end flies.
    let rates = (vtol_rate, DEFAULT_RATES.1);
    let every = vtol_rate / rates.1;
    if !((MIN_RATE_HZ..=MAX_RATE_HZ).contains(&vtol_rate)
        && every >= 1.0
        && (every - every.round()).abs() < 1e-9)
    {
        return Err(bad(
            path,
            key::VTOL_RATE,
            format!(
                "{vtol_rate} Hz is not a propeller rate from {MIN_RATE_HZ} to {MAX_RATE_HZ} Hz that the arm's {} Hz divides",
                rates.1
            ),
        ));
    }
    // As written: the flight's request parses them (and leaves the kills to the schedule,
    // where they are operator commands at their ticks). Checked here, naming the field.
    let faults: Vec<String> = record
        .meta(key::FAULTS)
        .unwrap_or("")
        .split_whitespace()
        .map(str::to_string)
        .collect();
    for f in &faults {
        parse_fault(f, &vehicle).map_err(|e| bad(path, key::FAULTS, e))?;
    }
    let recorded = super::RecordedMeta::from_record(record);
    let lag_compensation =
        crate::flight::LagCompensation::parse(recorded.lag_compensation_or_before())
            .map_err(|e| bad(path, key::LAG_COMPENSATION, e))?;
    let thrust_estimator = match recorded.thrust_estimator_or_before() {
        "off" => false,
        "on" => true,
        other => {
            return Err(bad(
                path,
                key::THRUST_ESTIMATOR,
                format!("`{other}` is neither on nor off"),
            ))
        }
    };
    let physics_rate_hz = match record.meta(key::PHYSICS_RATE) {
        None => PHYSICS_RATE_BEFORE,
        Some(v) => {
            let r: f64 = v
                .parse()
                .map_err(|_| bad(path, key::PHYSICS_RATE, format!("`{v}` is not a number")))?;
            // Through the mocap chain the IMU samples the truth every millisecond.
            let least = match state {
                StatePath::Sim => 100.0,
                StatePath::Mocap => crate::sim::realistic::IMU_RATE,
            };
            if !(least..=100_000.0).contains(&r) {
                return Err(bad(
                    path,
                    key::PHYSICS_RATE,
                    format!(
                        "{r} Hz is outside {least}–100000 Hz for state `{}`",
                        state.as_str()
                    ),
                ));
            }
            r
        }
    };
    let mut schedule = Vec::new();
    let mut current = gains.clone();
    for e in record.events() {
        let cmd = match e.kind.as_str() {
            "command" => CommandEcho::parse(&e.detail)
                .ok_or_else(|| bad(path, "event", format!("unknown command `{}`", e.detail)))?
                .command(),
            "feedforward" => OperatorCommand::FeedForward(
                e.detail.parse().map_err(|why| bad(path, "event", why))?,
            ),
            "gains" => {
                current = parse_gains_event(&e.detail, &current, &vehicle).map_err(|why| {
                    bad(path, "event", format!("gains at tick {}: {why}", e.tick))
                })?;
                OperatorCommand::Gains(Box::new(current.clone()))
            }
            // A goto's target, written as its transfer starts: what the plan flies, not a command.
            "target" => continue,
            other => return Err(bad(path, "event", format!("unknown kind `{other}`"))),
        };
        schedule.push((e.tick, cmd));
    }
    if schedule.is_empty() {
        return Err(bad(
            path,
            "event",
            "no command events (a record from before they were written): fly it with `fly` instead",
        ));
    }
    let choice = LinkChoice::Sim {
        model,
        seed,
        state,
        without,
        physics_rate: Some(physics_rate_hz),
    };
    let named = |k: &str, text: String| Source {
        name: record.meta(k).unwrap_or("").to_string(),
        dir: None,
        text,
    };
    let task = match goto {
        // Planned again on the same model (the record's vehicle and identified values).
        Some(g) => TaskInput::Goto(g),
        None => {
            let (task, task_text) = designed_task(path, record, &vehicle)?;
            TaskInput::Given(task, named(key::TRAJECTORY_FILE, task_text))
        }
    };
    let mut request = FlightRequest::new(task, mode, choice);
    request.vehicle = Input::Given(file_vehicle, named(key::VEHICLE_FILE, vehicle_text));
    request.gains = Input::Given(gains, named(key::GAINS_FILE, gains_text));
    request.identified = identified.map_or(IdentifiedInput::Off, IdentifiedInput::Given);
    // The site flown in; records from before it was written flew the lab's, every front-end's
    // default.
    request.site = match text(record, key::SITE) {
        Some(t) => Input::Given(
            crate::vehicle::Site::from_toml(&t).map_err(|e| bad(path, key::SITE, e))?,
            named(key::SITE_FILE, t),
        ),
        None => Input::File(None),
    };
    request.rates = rates;
    request.faults = faults;
    request.station = Some(format!("replay of {}", path.display()));
    // As the record flew: its commands (the loop starts nothing itself), its compensation.
    request.stability_check = false;
    request.lag_compensation = Some(lag_compensation);
    request.run.schedule = schedule;
    request.run.thrust_estimator = thrust_estimator;
    request.run.autostart = false;
    Ok(request)
}
