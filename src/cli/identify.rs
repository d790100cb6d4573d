//! `pam-station identify`: the identification flight that identifies the vehicle's mass
//! properties (`docs/identification.md`).

use super::{load_gains, load_trajectory, load_vehicle, Fail};
use pam_station::identification::{Identification, Quantity};
use pam_station::sim::{Imperfections, ModelKind};
use pam_station::station::identify::{self as ident, IdentificationSpec, Truth};
use pam_station::vehicle::Vehicle;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct IdentifyArgs {
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Gains file the identification flight flies [default: the one the vehicle file names].
    #[arg(long, value_name = "G")]
    pub gains: Option<PathBuf>,
    /// Simulation model (identification is what the realistic model's mismatch calls for).
    #[arg(long, value_enum, default_value = "realistic")]
    pub model: super::sim::Model,
    /// Seed of the realistic model's mismatch and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The vehicle that flies the identification flight, and where its state comes from: on a real rig
    /// (`--link serial`) the state always comes through the UKF, motion capture + the board's
    /// IMU (`--state mocap --natnet ADDR`).
    #[command(flatten)]
    pub links: super::link_args::LinkArgs,
    /// The excitation to fly instead of the built-in one: a preset name or a trajectory file
    /// (its task is what the estimator sees, with the unfolding and folding around it).
    #[arg(long, value_name = "T")]
    pub excitation: Option<String>,
    /// Write the identified parameters here [default: beside the joint calibration,
    /// `<vehicle>-identified.toml` in the folder of the file the vehicle's `calibration` names].
    #[arg(long, value_name = "F")]
    pub out: Option<PathBuf>,
    /// Estimate and print, but write no file.
    #[arg(long)]
    pub no_write: bool,
    /// Keep the identification flight's record here (read it with `pam-station inspect`).
    #[arg(long, value_name = "F")]
    pub record: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// No progress bar (one shows on standard error when it is a terminal).
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: IdentifyArgs) -> Result<i32, Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    let (gains, gsource) = load_gains(args.gains.as_deref(), &vehicle, &vsource)?;
    let site = super::load_site(None)?;
    let task = match &args.excitation {
        Some(t) => {
            let (task, source) = load_trajectory(t, &vehicle)?;
            // The operator's excitation: a refusal names its file.
            ident::check_feasible(&vehicle, &task)
                .map_err(|e| Fail::BadInput(format!("--excitation {}: {e}", source.name)))?;
            task
        }
        None => ident::excitation(&vehicle, args.links.state()),
    };
    let model = ModelKind::from(args.model);
    let choice = args
        .links
        .choice(&vehicle, model, args.seed, Imperfections::default())?;
    let joints = args.links.joints(&vehicle, vsource.dir.as_deref())?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| ident::identified_path(&vehicle, &vsource));
    if let Some(r) = &args.record {
        super::refuse_overwrite("--record", r, std::slice::from_ref(&out))?;
    }
    let source = ident::link_source(&choice);
    let bar = super::progress::Bar::new(1000, "‰ of the identification flight", args.quiet);
    let outcome = ident::fly_identification(
        IdentificationSpec {
            vehicle: vehicle.clone(),
            vehicle_source: vsource.clone(),
            gains,
            gains_source: gsource,
            site,
            choice,
            joints,
            task,
            record: args.record.clone(),
        },
        |f| bar.set((f * 1000.0) as usize),
    );
    bar.finish();
    let outcome = match outcome? {
        ident::IdentificationEnd::Done(o) => o,
        ident::IdentificationEnd::Failsafe(why) => {
            eprintln!("error: {why}");
            return Ok(4);
        }
    };
    let id = &outcome.identification;
    let params = ident::params_of(
        &vehicle,
        id,
        &source,
        &pam_station::telemetry::record::utc_now(),
    );
    let mut written = None;
    if let Some(p) = &params {
        if !args.no_write {
            ident::write_params(p, &out).map_err(|e| Fail::BadInput(format!("--out {e}")))?;
            written = Some(out.clone());
        }
    }
    let missing = id.properties.not_identified();
    if args.json {
        println!(
            "{}",
            json(
                outcome.estimator_s,
                &vehicle,
                id,
                outcome.truth.as_ref(),
                &source,
                written.as_ref(),
                &missing
            )
        );
    } else {
        for line in ident::report_lines(&vehicle, &outcome, &source) {
            println!("{line}");
        }
        match (&written, &params) {
            (Some(p), _) => println!("wrote {}", p.display()),
            (None, Some(_)) => println!("no file written (--no-write)"),
            (None, None) => {}
        }
    }
    if !missing.is_empty() {
        eprintln!(
            "error: the identification data do not identify everything, so no file was written: {}",
            ident::unidentified_report(id)
        );
        return Ok(1);
    }
    Ok(0)
}

/// A quantity's values for JSON: `null` when not identified.
fn vals<const N: usize>(q: &Quantity<N>, std: bool) -> serde_json::Value {
    if !q.status.is_identified() {
        return serde_json::Value::Null;
    }
    let v = if std { q.std } else { q.value };
    if N == 1 {
        fin(v[0])
    } else {
        serde_json::Value::Array(v.iter().map(|x| fin(*x)).collect())
    }
}

fn fin(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn pair(v: [f64; 2]) -> serde_json::Value {
    serde_json::json!([fin(v[0]), fin(v[1])])
}

fn json(
    estimator_s: f64,
    vehicle: &Vehicle,
    id: &Identification,
    truth: Option<&Truth>,
    source: &str,
    written: Option<&PathBuf>,
    missing: &[String],
) -> String {
    let p = &id.properties;
    let links: Vec<_> = p.arms.iter().flat_map(|a| a.links.iter()).collect();
    let arms: Vec<_> = p
        .arms
        .iter()
        .map(|a| {
            serde_json::json!({
                "attachment_offset_m": vals(&a.attachment, false),
                "attachment_offset_std_m": vals(&a.attachment, true),
                "link_first_moments_kg_m": a.links.iter().map(|l| vals(&l.first_moment, false)).collect::<Vec<_>>(),
                "link_first_moments_std_kg_m": a.links.iter().map(|l| vals(&l.first_moment, true)).collect::<Vec<_>>(),
                "link_masses_kg": a.links.iter().map(|l| vals(&l.mass, false)).collect::<Vec<_>>(),
                "link_masses_std_kg": a.links.iter().map(|l| vals(&l.mass, true)).collect::<Vec<_>>(),
            })
        })
        .collect();
    let first = p.arms.first();
    let v = serde_json::json!({
        "vehicle": vehicle.name,
        "source": source,
        "total_mass_kg": vals(&p.total_mass, false),
        "total_mass_std_kg": vals(&p.total_mass, true),
        "attachment_offset_m": first.map(|a| vals(&a.attachment, false)),
        "attachment_offset_std_m": first.map(|a| vals(&a.attachment, true)),
        "link_first_moments_kg_m": links.iter().map(|l| vals(&l.first_moment, false)).collect::<Vec<_>>(),
        "link_first_moments_std_kg_m": links.iter().map(|l| vals(&l.first_moment, true)).collect::<Vec<_>>(),
        "link_masses_kg": links.iter().map(|l| vals(&l.mass, false)).collect::<Vec<_>>(),
        "condition_number": fin(id.estimate.condition_number),
        "latency_s": id.latency,
        "samples": id.samples,
        "span_s": id.span,
        "residual_rms_n": pair(id.estimate.residual_rms),
        "estimator_s": estimator_s,
        "arms": arms,
        "identified": missing.is_empty(),
        "not_identified": missing,
        "file": written.map(|p| p.display().to_string()),
        "nominal": {
            "total_mass_kg": vehicle.total_mass(),
            "attachment_offset_m": vehicle.arms.first().map(|a| a.attachment),
            "link_first_moments_kg_m": vehicle.arms.iter().flat_map(|a| a.links.iter()).map(|l| [l.mass * l.d[0], l.mass * l.d[1]]).collect::<Vec<_>>(),
        },
        "truth": truth.map(|t| serde_json::json!({
            "total_mass_kg": t.total_mass,
            "attachment_offset_m": t.attachments.first(),
            "link_first_moments_kg_m": t.link_first_moments,
            "link_masses_kg": t.link_masses,
        })),
    });
    v.to_string()
}
