//! The identification flight and the identified-parameters file (`pam-station identify`,
//! `docs/identification.md`): a hover, then an excitation of the arm and the base designed here
//! and checked by the feasibility sweep; flown through the one way to fly ([`super::start`]),
//! recorded, and read back into the estimator of [`crate::identification`]. The values go to a
//! file beside the joint calibration, named for the vehicle; the vehicle file is never changed.

use super::{
    FlightRequest, IdentifiedInput, Input, JointsInput, LinkChoice, Source, StationError,
    TaskInput, DEFAULT_RATES,
};
use crate::flatness::{
    sweep, Envelope, FeedForwardMode, Form, Plan, PlanParams, Pose, Sinusoid, Trajectory, Workspace,
};
use crate::flight::runner::Clock;
use crate::identification::{
    identify_latency_search, rotor_thrust, FlightData, Identification, Options, RotorModel,
};
use crate::sim::{Imperfections, ModelKind, Sim, SimConfig};
use crate::telemetry::Record;
use crate::vehicle::{
    Gains, IdentifiedArm, IdentifiedLink, IdentifiedParams, JointCalibration, Site, Vehicle,
};
use std::path::{Path, PathBuf};

/// The identification task's ramp-in and ramp-out [s], and its hold at full amplitude [s]: 29 s
/// in all, and with the hover after it 30 s of data, on the simulator's measured state.
pub const EXCITATION_RAMP_S: f64 = 2.0;
pub const EXCITATION_HOLD_S: f64 = 25.0;

/// The hold on the motion-capture chain (`--state mocap`, in-process or over serial) [s]. The
/// UKF's position error is coloured, in the band the regressor's second derivative passes, so
/// the same σ takes more data. Over the tk3 HIL with the 25 s hold, link 1_1's first moment came
/// out at σ = 0.316 g·m (seed 1) and 0.328 g·m (seed 2) for the 0.315 g·m it needs; with 45 s,
/// 0.231–0.295 g·m on seeds 1–5 (up to 0.94 of the limit, and σ varies by several per cent from
/// run to run over the HIL). σ falls as 1/√T: 60 s leaves a fifth of the limit in hand
/// (`docs/identification.md`, "On the motion-capture chain").
pub const CHAIN_EXCITATION_HOLD_S: f64 = 60.0;

/// The heave amplitude of the excitation [m]: 5 cm on the measured state; 2 cm on the chain,
/// whose longer hold reaches, at t = 33.2 s, a phase of the incommensurate sinusoids that asks
/// a rotor for 5.29 N at 5 cm (its maximum is 5.26 N), 5.20 N at 2 cm. The heave only helps the
/// total mass, whose σ is already a hundredth of what it needs.
const EXCITATION_HEAVE_M: f64 = 0.05;
const CHAIN_EXCITATION_HEAVE_M: f64 = 0.02;

/// The plan's segments whose samples the estimator uses: the identification task (from hover,
/// the excitation ramps in, holds and ramps out) and the hover after it; the take-off,
/// unfolding, folding and landing around it are not the identification's.
pub const CALIBRATION_SEGMENTS: [&str; 2] = ["task", "hover"];

/// The identification flight's excitation for `vehicle`: from hover at 1 m with the arm hanging, each
/// flat output one sinusoid at its own frequency (so that no parameter's regressor column is a
/// combination of the others'): P0 ±0.12 m in x at 4.5 rad/s (it pitches the base about
/// ±14°, which is what shows the attachment offset), ±5 cm in z at 2.7 rad/s (2 cm on the
/// motion-capture chain, whose hold is longer), each link
/// ±60–70° (within 55 % of its joint range) at 2.5, 3.3, … rad/s. Larger amplitudes ask the
/// rotors for more than 5.26 N (`docs/identification.md`).
pub fn excitation(vehicle: &Vehicle, state: crate::link::StatePath) -> Trajectory {
    const LINK_OMEGA: [f64; 6] = [2.5, 3.3, 2.9, 3.7, 2.2, 4.1];
    const LINK_AMPLITUDE_DEG: [f64; 2] = [60.0, 70.0];
    const LINK_PHASE: [f64; 3] = [0.0, 0.5, 1.1];
    let (hold, heave) = match state {
        crate::link::StatePath::Sim => (EXCITATION_HOLD_S, EXCITATION_HEAVE_M),
        crate::link::StatePath::Mocap => (CHAIN_EXCITATION_HOLD_S, CHAIN_EXCITATION_HEAVE_M),
    };
    let mut q = Vec::new();
    for arm in &vehicle.arms {
        for (j, link) in arm.links.iter().enumerate() {
            let k = q.len();
            let range = link.joint_min.abs().min(link.joint_max.abs());
            let amplitude = LINK_AMPLITUDE_DEG[j.min(1)].to_radians().min(0.55 * range);
            q.push(Sinusoid {
                offset: 0.0,
                amplitude,
                omega: LINK_OMEGA[k % LINK_OMEGA.len()],
                phase: LINK_PHASE[j % LINK_PHASE.len()],
            });
        }
    }
    Trajectory {
        name: "identify".into(),
        form: Form::Base,
        envelope: Envelope {
            ramp: EXCITATION_RAMP_S,
            duration: hold,
        },
        x: Sinusoid {
            offset: 0.0,
            amplitude: 0.12,
            omega: 4.5,
            phase: 0.0,
        },
        z: Sinusoid {
            offset: -1.0,
            amplitude: heave,
            omega: 2.7,
            phase: 0.3,
        },
        q,
    }
}

/// Where a vehicle's identified parameters live: beside its joint calibration (the folder of
/// the file its `calibration` names, else the vehicle file's own), as `<name>-identified.toml`.
pub fn identified_path(vehicle: &Vehicle, vehicle_source: &Source) -> PathBuf {
    let dir = vehicle_source.dir.clone().unwrap_or_default();
    let dir = match &vehicle.calibration_file {
        Some(f) => dir.join(f).parent().map(Path::to_path_buf).unwrap_or(dir),
        None => dir,
    };
    dir.join(format!("{}-identified.toml", vehicle.name))
}

/// Loads an identified-parameters file for `vehicle`; a file for another vehicle, or with a
/// non-finite or out-of-range field, is refused naming the file and the field.
pub fn load_identified(
    path: &Path,
    vehicle: &Vehicle,
) -> Result<(IdentifiedParams, Source), StationError> {
    let source = super::read_source(path)?;
    let p =
        IdentifiedParams::from_toml(&source.text, vehicle).map_err(|error| StationError::File {
            file: source.name.clone(),
            error,
        })?;
    Ok((p, source))
}

/// The identified values a flight uses.
#[derive(Debug, Clone)]
pub struct UsedIdentified {
    pub params: IdentifiedParams,
    pub source: Source,
}

/// Which identified values a flight of `vehicle` over `link` uses: `explicit` (which must
/// exist), else the vehicle's file when present, unless `disabled`. A file identified on
/// another simulated vehicle (model or seed) is not used unless named explicitly: the warning
/// says so.
pub fn for_flight(
    vehicle: &Vehicle,
    vehicle_source: &Source,
    explicit: Option<&Path>,
    disabled: bool,
    link: &str,
    warnings: &mut Vec<String>,
) -> Result<Option<UsedIdentified>, StationError> {
    if disabled {
        return Ok(None);
    }
    let path = match explicit {
        Some(p) => p.to_path_buf(),
        None => {
            let p = identified_path(vehicle, vehicle_source);
            if !p.exists() {
                return Ok(None);
            }
            p
        }
    };
    let (params, source) = load_identified(&path, vehicle)?;
    if params.source != link {
        let msg = format!(
            "{}: identified on `{}`, this flight is `{link}`",
            source.name, params.source
        );
        if explicit.is_none() {
            warnings.push(format!(
                "{msg}: flying the vehicle file's values (name it with --identified to use it anyway)"
            ));
            return Ok(None);
        }
        warnings.push(format!("{msg}: used as asked"));
    }
    Ok(Some(UsedIdentified { params, source }))
}

/// How a link names itself in an identified file's `source`.
pub fn link_source(choice: &LinkChoice) -> String {
    match choice {
        LinkChoice::Sim { model, seed, .. } => format!("sim {model} seed {seed}"),
        LinkChoice::Serial { .. } => "serial".into(),
    }
}

/// The realistic plant's truth, to compare with (simulation only).
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub total_mass: f64,
    /// Per arm, the first joint in F0 (x, z) [m].
    pub attachments: Vec<[f64; 2]>,
    /// Per link (flat order), its mass [kg] and first moment m·d (x, z) [kg m].
    pub link_masses: Vec<f64>,
    pub link_first_moments: Vec<[f64; 2]>,
}

/// The simulated vehicle's true mass properties for `model` and `seed` (the draws are the
/// seed's, so a fresh simulator has the flight's).
pub fn sim_truth(vehicle: &Vehicle, model: ModelKind, seed: u64, without: Imperfections) -> Truth {
    let mut sim = Sim::new(
        vehicle,
        SimConfig {
            without,
            ..SimConfig::seeded(model, seed)
        },
    );
    let total_mass = sim.total_mass();
    let attachments = (0..vehicle.arms.len()).map(|i| sim.attachment(i)).collect();
    let (mb, _) = sim.multibody();
    // Bodies: the base, then each link in the vehicle's order; h = m c in the link frame.
    let links = &mb.bodies[1..];
    Truth {
        total_mass,
        attachments,
        link_masses: links.iter().map(|b| b.inertia.m).collect(),
        link_first_moments: links
            .iter()
            .map(|b| [b.inertia.h.x, b.inertia.h.z])
            .collect(),
    }
}

/// The rotor lag and the candidate state latencies the estimator assumes for a link: the
/// vehicle file's rotor time constant (none on the ideal model, whose rotors follow at once),
/// and a latency searched from 0 to 15 ms (none on the ideal model).
pub fn link_timing(choice: &LinkChoice, vehicle: &Vehicle) -> (f64, Vec<f64>) {
    let ideal = matches!(
        choice,
        LinkChoice::Sim {
            model: ModelKind::Ideal,
            ..
        }
    );
    if ideal {
        (0.0, vec![0.0])
    } else {
        let without = match choice {
            LinkChoice::Sim { without, .. } => *without,
            LinkChoice::Serial { .. } => Imperfections::default(),
        };
        let lag = if without.rotor_lag {
            0.0
        } else {
            vehicle.rotors.time_constant
        };
        let latencies = if without.latency {
            vec![0.0]
        } else {
            (0..=15).map(|i| i as f64 * 1e-3).collect()
        };
        (lag, latencies)
    }
}

/// The estimator's kernel σ on the motion-capture chain [s]: wider than the default 0.08 s.
/// The UKF's position error is not white like the measured-state stand-in's: it sits at 0.2–3 Hz,
/// in the band of the regressor's second derivative, so the default kernel passes it into the
/// force equation and the first moments' σ grows about twice as large as on the stand-in (seed 2:
/// link 1_1's σ 1.11 of the 1.5 % it may have). At 0.12 s the worst σ of seeds 1–5 is 0.93 of its
/// limit (seed 2). Wider would cut σ further (0.81 at 0.15 s) but lengthens the offset's bias
/// (`docs/identification.md`, "On the motion-capture chain").
pub const CHAIN_FILTER_SIGMA: f64 = 0.12;

/// The estimator's options for an identification flight flown over `choice`: the defaults on the
/// simulator's measured state and on a serial link without motion capture, the wider kernel
/// [`CHAIN_FILTER_SIGMA`] on the motion-capture chain (in-process or over serial).
pub fn estimator_options(choice: &LinkChoice) -> Options {
    match choice.state() {
        crate::link::StatePath::Mocap => Options {
            filter_sigma: CHAIN_FILTER_SIGMA,
            ..Options::default()
        },
        crate::link::StatePath::Sim => Options::default(),
    }
}

/// What an identification flight that leaves quantities unidentified says: each quantity with why (its σ
/// against the σ it needs, or the signal that does not move it), the data's condition number,
/// and what would help.
pub fn unidentified_report(id: &Identification) -> String {
    format!(
        "the identification flight left {} unidentified (condition number {:.2}, latency {:.0} ms); a longer or richer excitation would help: a longer hold, or larger amplitudes of what moves it, as far as the feasibility check allows (`identify --excitation FILE`)",
        id.properties.not_identified().join("; "),
        id.estimate.condition_number,
        id.latency * 1e3
    )
}

/// The estimator's data from an identification flight's record: the rows of [`CALIBRATION_SEGMENTS`] (one
/// contiguous stretch), the measured P0, pitch and joint angles, and the thrust from the
/// commanded rotor speeds through the rotor model (run over the whole record, so that its lag
/// starts from the flight's own history).
pub fn data_from_record(
    record: &Record,
    vehicle: &Vehicle,
    rotor_lag: f64,
) -> Result<FlightData, StationError> {
    let col = |name: &str| {
        record.values(name).ok_or_else(|| {
            StationError::Runtime(format!(
                "the identification flight's record has no `{name}` column"
            ))
        })
    };
    let t = col("t")?;
    let n = t.len();
    let rows: Vec<usize> = (0..n)
        .filter(|&i| {
            record
                .text("phase", i)
                .is_some_and(|p| CALIBRATION_SEGMENTS.contains(&p))
        })
        .collect();
    let (Some(&first), Some(&last)) = (rows.first(), rows.last()) else {
        return Err(StationError::Runtime(
            "the identification flight's record has no sample of the task".into(),
        ));
    };
    if last + 1 - first != rows.len() {
        return Err(StationError::Runtime(
            "the identification flight left its plan during the task: no contiguous data".into(),
        ));
    }
    let dt = if last > first {
        (t[last] - t[first]) / (last - first) as f64
    } else {
        1.0 / DEFAULT_RATES.0
    };
    let r = vehicle.rotors.count();
    let speeds: Vec<&[f64]> = (1..=r)
        .map(|k| col(&format!("w_{k}")))
        .collect::<Result<_, _>>()?;
    let u_t = rotor_thrust(&RotorModel::of(vehicle, rotor_lag), dt, &speeds);
    let slice = |v: &[f64]| v[first..=last].to_vec();
    let theta = vehicle
        .link_indices()
        .map(|(i, j)| col(&format!("theta_{}", Vehicle::link_label(i, j))).map(&slice))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(FlightData {
        dt,
        x0: slice(col("x0")?),
        z0: slice(col("z0")?),
        theta0: slice(col("theta0")?),
        theta,
        u_t: slice(&u_t),
    })
}

/// Identifies from an identification flight's record with the estimator's `options`, the latency searched
/// among `latencies`.
pub fn identify_record(
    record: &Record,
    vehicle: &Vehicle,
    rotor_lag: f64,
    latencies: &[f64],
    options: &Options,
) -> Result<Identification, StationError> {
    let data = data_from_record(record, vehicle, rotor_lag)?;
    identify_latency_search(vehicle, &data, options, latencies)
        .map_err(|e| StationError::Runtime(format!("the identification data cannot be used: {e}")))
}

/// The feasibility of the whole identification flight from the rest pose; infeasible is bad input
/// (the excitation asks for more than the vehicle can do), named limit by limit.
pub fn check_feasible(vehicle: &Vehicle, task: &Trajectory) -> Result<(), StationError> {
    let plan = Plan::flight(
        vehicle,
        task.clone(),
        &Pose::rest(vehicle, 0.0),
        &PlanParams::default(),
    )
    .map_err(|e| {
        StationError::BadInput(format!("the identification flight cannot be planned: {e}"))
    })?;
    let mut ws = Workspace::new(vehicle);
    let report = sweep(
        vehicle,
        &plan,
        FeedForwardMode::Dynamic,
        100.0,
        &mut ws,
        |_, _| {},
    )
    .map_err(|e| StationError::BadInput(format!("the identification flight: {e}")))?;
    if !report.is_feasible() {
        let why: Vec<String> = report.violations().map(|c| c.plain()).collect();
        return Err(StationError::BadInput(format!(
            "the identification flight fails its feasibility check: {}",
            why.join("; ")
        )));
    }
    Ok(())
}

/// What an identification flight flies.
pub struct IdentificationSpec {
    pub vehicle: Vehicle,
    pub vehicle_source: Source,
    pub gains: Gains,
    pub gains_source: Source,
    pub site: Site,
    pub choice: LinkChoice,
    /// The joint calibration (serial links).
    pub joints: Vec<JointCalibration>,
    pub task: Trajectory,
    /// Keep the identification flight's record here; `None`: a temporary file, removed after.
    pub record: Option<PathBuf>,
}

/// A finished identification flight.
#[derive(Debug, Clone)]
pub struct IdentificationOutcome {
    pub identification: Identification,
    /// The plant's truth, on a simulated vehicle.
    pub truth: Option<Truth>,
    /// The flight's length [s].
    pub flight_s: f64,
    /// The estimator's time on this machine (reading the record, the latency search) [s].
    pub estimator_s: f64,
    /// The kept record.
    pub record: Option<PathBuf>,
}

/// How an identification flight ended, when nothing was wrong with its inputs.
#[derive(Debug, Clone)]
pub enum IdentificationEnd {
    Done(Box<IdentificationOutcome>),
    /// The flight ended in a failsafe (what and when): nothing identified.
    Failsafe(String),
}

/// Flies the identification flight (checked for feasibility first) and identifies from its record.
/// `progress` gets the fraction of the flight done, now and then.
pub fn fly_identification(
    spec: IdentificationSpec,
    mut progress: impl FnMut(f64),
) -> Result<IdentificationEnd, StationError> {
    let IdentificationSpec {
        vehicle,
        vehicle_source,
        gains,
        gains_source,
        site,
        choice,
        joints,
        task,
        record,
    } = spec;
    check_feasible(&vehicle, &task)?;
    let (kept, path) = match record {
        Some(p) => (true, p),
        None => (
            false,
            std::env::temp_dir().join(format!(
                "pam-identify-{}-{}.rec",
                std::process::id(),
                TEMP_COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            )),
        ),
    };
    let simulated = matches!(choice, LinkChoice::Sim { .. });
    let mut request = FlightRequest::new(
        TaskInput::Given(
            task.clone(),
            Source {
                name: "(identify's excitation)".into(),
                dir: None,
                text: task.to_toml(&vehicle),
            },
        ),
        FeedForwardMode::Dynamic,
        choice.clone(),
    );
    request.vehicle = Input::Given(vehicle.clone(), vehicle_source);
    request.gains = Input::Given(gains, gains_source);
    request.site = Input::Given(site, Source::in_memory("the identification's site"));
    // The identification flight flies the vehicle file's values: it is what finds new ones.
    request.identified = IdentifiedInput::Off;
    request.joints = JointsInput::Given(joints);
    request.record = Some(path.clone());
    request.station = Some("identify".into());
    request.run.clock = if simulated {
        Clock::Virtual
    } else {
        Clock::Wall
    };
    let prepared = super::prepare(request)?;
    let connected = prepared.connect()?;
    let mut flight = prepared.start(connected.link).map_err(|f| f.error)?;
    let expected = {
        let plan = Plan::flight(
            &vehicle,
            flight.setup().task.clone(),
            &Pose::rest(&vehicle, 0.0),
            &PlanParams::default(),
        );
        plan.map_or(1.0, |p| p.duration()) * DEFAULT_RATES.0
    };
    let outcome = loop {
        if let Some(o) = flight.try_finish() {
            break o;
        }
        progress((flight.telemetry().written as f64 / expected).min(1.0));
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let result = (|| {
        let outcome = outcome?;
        if let Some(e) = &outcome.record_error {
            return Err(StationError::Runtime(format!(
                "the identification flight's record: {e}"
            )));
        }
        if let Some(f) = outcome.report.failsafe {
            return Ok(IdentificationEnd::Failsafe(format!(
                "the identification flight ended in a failsafe ({}) at t = {:.2} s: nothing identified, no file written",
                f.reason.as_str(),
                f.t
            )));
        }
        progress(1.0);
        let rec = crate::telemetry::read_record_file(&path)
            .map_err(|e| StationError::Runtime(format!("{}: {e}", path.display())))?;
        let mut done = identify_from_record(&rec, &vehicle, &choice, outcome.report.duration)?;
        done.record = kept.then(|| path.clone());
        Ok(IdentificationEnd::Done(Box::new(done)))
    })();
    if !kept {
        let _ = std::fs::remove_file(&path);
    }
    result
}

static TEMP_COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Identifies `vehicle` from the record of an identification flight flown over `choice` for `flight_s`
/// seconds: with the link's lag and latencies, the estimator timed, and the plant's truth on a
/// simulated vehicle. The outcome names no kept record.
pub fn identify_from_record(
    rec: &Record,
    vehicle: &Vehicle,
    choice: &LinkChoice,
    flight_s: f64,
) -> Result<IdentificationOutcome, StationError> {
    let (lag, latencies) = link_timing(choice, vehicle);
    let clock = std::time::Instant::now();
    let identification =
        identify_record(rec, vehicle, lag, &latencies, &estimator_options(choice))?;
    let estimator_s = clock.elapsed().as_secs_f64();
    let truth = match choice {
        LinkChoice::Sim {
            model,
            seed,
            without,
            ..
        } => Some(sim_truth(vehicle, *model, *seed, *without)),
        LinkChoice::Serial { .. } => None,
    };
    Ok(IdentificationOutcome {
        identification,
        truth,
        flight_s,
        estimator_s,
        record: None,
    })
}

/// `value ± σ` in `scale` units, or why it is not identified (its numbers mean nothing then).
fn pm<const N: usize>(q: &crate::identification::Quantity<N>, scale: f64, digits: usize) -> String {
    if let crate::identification::Status::NotIdentified(why) = &q.status {
        return format!("not identified: {why};");
    }
    let parts: Vec<String> = (0..N)
        .map(|i| {
            format!(
                "{:.*} ± {:.*}",
                digits,
                q.value[i] * scale,
                digits,
                q.std[i] * scale
            )
        })
        .collect();
    if N == 1 {
        parts.join("")
    } else {
        format!("({})", parts.join(", "))
    }
}

/// The human-readable report: each estimate ± σ against the file's value and, in simulation,
/// the plant's truth.
pub fn report_lines(
    vehicle: &Vehicle,
    outcome: &IdentificationOutcome,
    source: &str,
) -> Vec<String> {
    let (id, truth) = (&outcome.identification, outcome.truth.as_ref());
    let (estimator_s, flight_s) = (outcome.estimator_s, outcome.flight_s);
    let p = &id.properties;
    let mut out = vec![format!(
        "identification of `{}` ({source}): {:.1} s flight, {} filtered samples over {:.1} s, state latency {:.0} ms, condition number {:.1}",
        vehicle.name,
        flight_s,
        id.samples,
        id.span,
        id.latency * 1e3,
        id.estimate.condition_number
    )];
    let t = |f: &dyn Fn(&Truth) -> String| {
        truth.map_or(String::new(), |tr| format!(", truth {}", f(tr)))
    };
    out.push(format!(
        "  total mass        {} g   (file {:.1} g{})",
        pm(&p.total_mass, 1e3, 1),
        vehicle.total_mass() * 1e3,
        t(&|tr| format!("{:.1} g", tr.total_mass * 1e3))
    ));
    let mut k = 0;
    for (i, (a, va)) in p.arms.iter().zip(&vehicle.arms).enumerate() {
        out.push(format!(
            "  arm {} attachment {} mm   (file ({:.1}, {:.1}) mm{})",
            i + 1,
            pm(&a.attachment, 1e3, 1),
            va.attachment[0] * 1e3,
            va.attachment[1] * 1e3,
            t(&|tr| {
                let x = tr.attachments.get(i).copied().unwrap_or([f64::NAN; 2]);
                format!("({:.1}, {:.1}) mm", x[0] * 1e3, x[1] * 1e3)
            })
        ));
        for (j, (l, vl)) in a.links.iter().zip(&va.links).enumerate() {
            let kk = k;
            out.push(format!(
                "  link {}_{} m·d      {} g·m   (file ({:.2}, {:.2}) g·m{})",
                i + 1,
                j + 1,
                pm(&l.first_moment, 1e3, 2),
                vl.mass * vl.d[0] * 1e3,
                vl.mass * vl.d[1] * 1e3,
                t(&|tr| {
                    let x = tr
                        .link_first_moments
                        .get(kk)
                        .copied()
                        .unwrap_or([f64::NAN; 2]);
                    format!("({:.2}, {:.2}) g·m", x[0] * 1e3, x[1] * 1e3)
                })
            ));
            out.push(format!(
                "  link {}_{} mass     {} g   (file {:.1} g{})",
                i + 1,
                j + 1,
                pm(&l.mass, 1e3, 1),
                vl.mass * 1e3,
                t(&|tr| format!(
                    "{:.1} g",
                    tr.link_masses.get(kk).copied().unwrap_or(f64::NAN) * 1e3
                ))
            ));
            k += 1;
        }
    }
    out.push(format!(
        "  residual RMS: x {:.3} N, z {:.3} N; the estimator took {:.0} ms",
        id.estimate.residual_rms[0],
        id.estimate.residual_rms[1],
        estimator_s * 1e3
    ));
    out
}

/// Writes `params` to `path` whole: a temporary file beside it, then renamed over it, so that a
/// crash never leaves half a file for the next flight to refuse.
pub fn write_params(params: &IdentifiedParams, path: &Path) -> Result<(), String> {
    let text = params.to_toml()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("{}: cannot create its folder: {e}", path.display()))?;
    }
    let tmp = path.with_extension("toml.partial");
    std::fs::write(&tmp, text).map_err(|e| format!("{}: cannot write: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("{}: cannot write: {e}", path.display())
    })
}

/// The identified-parameters file's contents from an identification in which every quantity
/// is identified; `None` otherwise (no file is written from data that do not excite them).
pub fn params_of(
    vehicle: &Vehicle,
    id: &Identification,
    source: &str,
    date: &str,
) -> Option<IdentifiedParams> {
    let p = &id.properties;
    if !p.all_identified() {
        return None;
    }
    Some(IdentifiedParams {
        vehicle: vehicle.name.clone(),
        source: source.to_string(),
        date: date.to_string(),
        total_mass_kg: p.total_mass.value[0],
        total_mass_std_kg: p.total_mass.std[0],
        condition_number: id.estimate.condition_number,
        arms: p
            .arms
            .iter()
            .map(|a| IdentifiedArm {
                attachment_m: a.attachment.value,
                attachment_std_m: a.attachment.std,
                links: a
                    .links
                    .iter()
                    .map(|l| IdentifiedLink {
                        mass_kg: l.mass.value[0],
                        first_moment_kg_m: l.first_moment.value,
                        first_moment_std_kg_m: l.first_moment.std,
                    })
                    .collect(),
            })
            .collect(),
    })
}

/// Identifies each seed's simulated plant (`compare --identify`): the built-in identification flight on
/// `model` and `state`, flown with `gains` (the vehicle's flying default: an identification flight hovers,
/// and Table I's gains are unstable in hover on the realistic model), every seed on its own
/// thread. Returns, per seed, the identified values, for a flight's model of the vehicle. A
/// flight that ends in a failsafe or leaves a quantity unidentified stops it, naming the seed.
pub fn identify_seeds(
    vehicle: &Vehicle,
    vehicle_source: &Source,
    (gains, gains_source): (&Gains, &Source),
    site: &Site,
    (model, state): (ModelKind, crate::link::StatePath),
    seeds: &[u64],
) -> Result<Vec<(u64, UsedIdentified)>, StationError> {
    let task = excitation(vehicle, state);
    super::compare::run_jobs(
        seeds,
        None,
        |&seed| {
            let spec = IdentificationSpec {
                vehicle: vehicle.clone(),
                vehicle_source: vehicle_source.clone(),
                gains: gains.clone(),
                gains_source: gains_source.clone(),
                site: site.clone(),
                choice: LinkChoice::Sim {
                    model,
                    seed,
                    state,
                    without: Imperfections::default(),
                    physics_rate: None,
                },
                joints: Vec::new(),
                task: task.clone(),
                record: None,
            };
            let outcome = match fly_identification(spec, |_| {})? {
                IdentificationEnd::Done(o) => o,
                IdentificationEnd::Failsafe(why) => {
                    return Err(StationError::Runtime(format!(
                        "seed {seed}: the identification flight ended in a failsafe: {why}"
                    )))
                }
            };
            let params =
                params_of(vehicle, &outcome.identification, "compare", "").ok_or_else(|| {
                    StationError::Runtime(format!(
                        "seed {seed} ({} state): {}",
                        state.as_str(),
                        unidentified_report(&outcome.identification)
                    ))
                })?;
            let source = Source {
                name: format!("identified in-process, seed {seed}"),
                dir: None,
                text: params.to_toml().unwrap_or_default(),
            };
            Ok((seed, UsedIdentified { params, source }))
        },
        |_, _, _| {},
    )
}
