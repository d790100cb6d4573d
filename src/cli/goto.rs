//! `pam-station goto`: plans the transfer to a target (or a queue of waypoints) and prints
//! each one's shortest duration and binding limit (issue 30). It plans only.

use super::{load_site, load_vehicle, Fail};
use pam_station::flatness::transfer::{
    Split, Target, TransferOptions, BASE_COST_SCALE_M, DEFAULT_HOVER_Z0, JOINT_COST_SCALE_RAD,
};
use pam_station::station::goto::{self, GotoRow, Waypoint};
use pam_station::station::report::to_json_line;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct GotoArgs {
    /// End-effector target: arm 1's tip at X,Z [m], world frame (NED: z is negative above the
    /// ground), e.g. `--ee 0.3,-0.7`.
    #[arg(long, value_name = "X,Z", allow_hyphen_values = true, group = "target")]
    pub ee: Option<String>,
    /// Base target: P0 at X,Z [m], world frame; the arm holds its angles.
    #[arg(long, value_name = "X,Z", allow_hyphen_values = true, group = "target")]
    pub base: Option<String>,
    /// A queue of waypoints, flown in order, each rest to rest in its own shortest duration: a
    /// TOML file of `[[waypoint]]` tables, each with `ee = [x, z]` or `base = [x, z]` [m] and,
    /// for `ee`, an optional `split = "arm" | "base" | "both"` (default both).
    #[arg(long, value_name = "FILE", group = "target")]
    pub waypoints: Option<PathBuf>,
    /// What moves for an end-effector target: `arm` (the base holds; the arm's inverse
    /// kinematics), `base` (the arm holds its angles; the base moves by the end effector's
    /// offset) or `both` (least effort: minimise J = |ΔP0|²/(0.1 m)² + Σ_k Δθ_k²/(1 rad)² over
    /// the relative joint angles θ_k, P0 taking the rest of the move, so 10 cm of base travel
    /// costs as much as 1 rad of one joint; the cheapest feasible pose wins) [default: both].
    #[arg(long, value_enum, value_name = "S")]
    pub split: Option<SplitArg>,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Site file with the geofence [default: assets/sites/lab.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub site: Option<PathBuf>,
    /// The hover the transfers start from: P0 at X,Z [m] with every link hanging straight down,
    /// after taking off below it and unfolding [default: 0,-1].
    #[arg(long, value_name = "X,Z", allow_hyphen_values = true)]
    pub from: Option<String>,
    /// Print JSON: for `--ee` or `--base` one object {"target": {"ee"|"base": [x, z]},
    /// "split", "duration_s", "binding_limit": {"kind", "subject", "text"}}; for
    /// `--waypoints` an array of such objects, in order. A base target's split is "base". The
    /// kind is thrust_high, thrust_low, joint_angle, joint_velocity, joint_torque, pitch,
    /// ground, geofence, or shortest (nothing binds above the 0.1 s shortest transfer).
    #[arg(long)]
    pub json: bool,
}

/// `--split`'s values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitArg {
    Arm,
    Base,
    Both,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Arm => Split::Arm,
            SplitArg::Base => Split::Base,
            SplitArg::Both => Split::Both,
        }
    }
}

/// `X,Z` in metres, both finite.
fn point(flag: &str, text: &str) -> Result<[f64; 2], Fail> {
    let bad = || {
        Fail::BadInput(format!(
            "--{flag}: expected X,Z in metres, two finite numbers, e.g. 0.3,-0.7 (got `{text}`)"
        ))
    };
    let mut parts = text.split(',').map(|s| s.trim().parse::<f64>());
    match (parts.next(), parts.next(), parts.next()) {
        (Some(Ok(x)), Some(Ok(z)), None) if x.is_finite() && z.is_finite() => Ok([x, z]),
        _ => Err(bad()),
    }
}

pub fn run(args: GotoArgs) -> Result<(), Fail> {
    let (vehicle, _) = load_vehicle(args.vehicle.as_deref())?;
    let site = load_site(args.site.as_deref())?;
    let p0 = match &args.from {
        Some(f) => point("from", f)?,
        None => [0.0, DEFAULT_HOVER_Z0],
    };
    let split = args.split.map(Split::from);
    let (waypoints, where_, many) = match (&args.ee, &args.base, &args.waypoints) {
        (Some(ee), None, None) => {
            let target = Target::EndEffector(point("ee", ee)?);
            let split = split.unwrap_or_default();
            (vec![Waypoint { target, split }], None, false)
        }
        (None, Some(b), None) => {
            if let Some(s) = split {
                return Err(Fail::BadInput(format!(
                    "--split {s}: applies to an end-effector target (--ee) only; a base target moves the base"
                )));
            }
            let target = Target::Base(point("base", b)?);
            (
                vec![Waypoint {
                    target,
                    split: Split::Base,
                }],
                None,
                false,
            )
        }
        (None, None, Some(path)) => {
            if let Some(s) = split {
                return Err(Fail::BadInput(format!(
                    "--split {s}: a waypoint file gives each waypoint's split (`split = \"{s}\"`)"
                )));
            }
            let w = goto::load_waypoints(path)?;
            (w, Some(path.display().to_string()), true)
        }
        _ => {
            return Err(Fail::BadInput(
                "goto: give one target: --ee X,Z, --base X,Z or --waypoints FILE".into(),
            ))
        }
    };
    let start = goto::start_pose(&vehicle, p0);
    let plan = goto::plan_goto(
        &vehicle,
        &site,
        &start,
        &waypoints,
        &TransferOptions::default(),
        where_.as_deref(),
    )?;
    if args.json {
        let rows: Vec<GotoRow> = plan.transfers.iter().map(GotoRow::new).collect();
        match (many, rows.first()) {
            (false, Some(row)) => println!("{}", to_json_line(row)),
            _ => println!("{}", to_json_line(&rows)),
        }
        return Ok(());
    }
    println!(
        "goto: {} from the hover at P0 ({:.3}, {:.3}) m, every link hanging straight down; both's cost is |ΔP0|²/({BASE_COST_SCALE_M} m)² + Σ Δθ²/({JOINT_COST_SCALE_RAD} rad)²",
        vehicle.name, p0[0], p0[1]
    );
    for (i, t) in plan.transfers.iter().enumerate() {
        let label = if many {
            format!("waypoint {}: ", i + 1)
        } else {
            String::new()
        };
        println!("{label}{}", goto::describe(t));
        println!("  motion: {}", goto::describe_motion(&vehicle, t));
        if let Some(note) = goto::describe_headroom(&vehicle, t) {
            println!("  note: {note}");
        }
    }
    println!("flight: {}", goto::describe_flight(&plan));
    Ok(())
}
