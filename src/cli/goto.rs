//! `pam-station goto`: plans the transfer to a target (or a queue of waypoints) and prints
//! each one's shortest duration and binding limit (issue 30); with `--fly`, flies it and says
//! whether the target was reached.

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
    /// ground, geofence, nominal (with the arms attached off P0, as identified, the base
    /// pitch's nominal does not converge for a faster transfer), or shortest (nothing binds
    /// above the 0.1 s shortest transfer). With `--fly` the transfers are planned on the
    /// station's model of the vehicle, identified values applied.
    #[arg(long)]
    pub json: bool,
    /// Fly it: take off below the start, unfold, fly the transfers, hold 2 s at the last
    /// pose, fold and land, on `--link` (default the simulator). Prints the end effector's
    /// distance to the target averaged over the hold (JSON: `final_ee_error_m`, from the
    /// ground truth where the link has it). Exit 1 when the target was not reached: within
    /// 2 cm, slower than 1 cm/s, for 0.5 s of the hold.
    #[arg(long)]
    pub fly: bool,
    /// Gains file (with `--fly`) [default: the one the vehicle file names].
    #[arg(long, value_name = "G", requires = "fly")]
    pub gains: Option<PathBuf>,
    /// The simulated vehicle (with `--fly`): `ideal` or `realistic` (lags, latency, offset,
    /// noise).
    #[arg(long, value_enum, default_value = "ideal", requires = "fly")]
    pub model: super::sim::Model,
    /// The simulator's seed (with `--fly`).
    #[arg(long, default_value_t = 1, requires = "fly")]
    pub seed: u64,
    #[command(flatten)]
    pub links: super::link_args::LinkArgs,
    /// Identified parameters for the station's model (with `--fly`) [default: the vehicle's
    /// file, when identified on this link].
    #[arg(
        long,
        value_name = "F",
        conflicts_with = "no_identified",
        requires = "fly"
    )]
    pub identified: Option<PathBuf>,
    /// Fly the vehicle file's values, even when identified ones exist (with `--fly`).
    #[arg(long, requires = "fly")]
    pub no_identified: bool,
    /// Keep the flight's record here (`F.rrd`: also a Rerun recording) [default: a scratch
    /// file, removed after].
    #[arg(long, value_name = "F", requires = "fly")]
    pub record: Option<PathBuf>,
    /// Stream the flight to a live viewer (`spawn` starts one).
    #[arg(long, value_name = "URL", requires = "fly", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    pub viewer: Option<String>,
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

pub fn run(args: GotoArgs) -> Result<i32, Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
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
    let request = goto::GotoRequest {
        from: p0,
        waypoints,
        options: TransferOptions::default(),
        file: where_,
    };
    // Flown, the station plans on its model of the vehicle (identified values applied);
    // otherwise on the vehicle file's values.
    let (vehicle, plan, arrival) = if args.fly {
        let (model, plan, arrival) = fly(&args, vehicle, vsource, request)?;
        (model, plan, Some(arrival))
    } else {
        let site = load_site(args.site.as_deref())?;
        let plan = request.plan(&vehicle, &site)?;
        (vehicle, plan, None)
    };
    if args.json {
        let mut rows: Vec<GotoRow> = plan.transfers.iter().map(GotoRow::new).collect();
        if let (Some(a), Some(last)) = (&arrival, rows.last_mut()) {
            last.final_ee_error_m = Some(a.mean_error_m);
        }
        match (many, rows.first()) {
            (false, Some(row)) => println!("{}", to_json_line(row)),
            _ => println!("{}", to_json_line(&rows)),
        }
        return Ok(exit_of(arrival.as_ref()));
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
    if let Some(a) = &arrival {
        println!(
            "flown: the end effector ({}) was {:.1} mm from the target on average over the {:.0} s hold; {}",
            if a.from_truth { "ground truth" } else { "the station's estimate" },
            a.mean_error_m * 1e3,
            pam_station::flatness::transfer::HOLD_S,
            if a.reached {
                format!(
                    "reached (within {:.0} cm, slower than {:.0} cm/s, for {} s)",
                    goto::REACHED_WITHIN_M * 100.0,
                    goto::REACHED_SLOWER_THAN_M_S * 100.0,
                    goto::REACHED_FOR_S
                )
            } else {
                "NOT reached".to_string()
            }
        );
    }
    Ok(exit_of(arrival.as_ref()))
}

/// 1 when a flown target was not reached, else 0.
fn exit_of(arrival: Option<&goto::Arrival>) -> i32 {
    match arrival {
        Some(a) if !a.reached => {
            eprintln!("goto: the target was not reached");
            1
        }
        _ => 0,
    }
}

/// Flies the goto through the station's request, as `fly` does: the station plans it on its
/// model of the vehicle. Returns that model, its plan, and the arrival read back from the
/// flight's record (the operator's, or a scratch one).
fn fly(
    args: &GotoArgs,
    vehicle: pam_station::vehicle::Vehicle,
    vsource: pam_station::station::Source,
    goto_request: goto::GotoRequest,
) -> Result<(pam_station::vehicle::Vehicle, goto::GotoPlan, goto::Arrival), Fail> {
    use pam_station::station::{FlightRequest, Input, JointsInput, TaskInput};
    let model = pam_station::sim::ModelKind::from(args.model);
    let choice = args.links.choice(
        &vehicle,
        model,
        args.seed,
        pam_station::sim::Imperfections::default(),
    )?;
    let mut request = FlightRequest::new(
        TaskInput::Goto(goto_request),
        pam_station::flatness::FeedForwardMode::Dynamic,
        choice,
    );
    request.vehicle = Input::Given(vehicle, vsource);
    request.gains = Input::File(args.gains.clone());
    request.site = Input::File(args.site.clone());
    request.identified = super::identified_input(&args.identified, args.no_identified);
    request.joints = JointsInput::File(args.links.calibration.clone());
    request.station = Some(pam_station::station::replay::GOTO_STATION.to_string());
    request.viewer = args.viewer.clone();
    request.run.clock = args.links.clock();
    let flown = super::fly_recorded(request, args.record.as_deref(), "goto")?;
    eprintln!("the flight {}", flown.outcome.outcome());
    let plan = flown
        .goto
        .ok_or_else(|| Fail::Runtime("goto: the flight had no goto plan".into()))?;
    let target = goto::final_ee_target(&flown.vehicle, &plan)
        .ok_or_else(|| Fail::BadInput("goto: no target".into()))?;
    let arrival = goto::arrival(&flown.record, target).unwrap_or(goto::Arrival {
        mean_error_m: f64::NAN,
        reached: false,
        from_truth: false,
    });
    Ok((flown.vehicle, plan, arrival))
}
