//! The arming checks: whether a vehicle may arm for a flight, and the plan it would fly from
//! its measured ground pose. Nothing here starts anything.

use super::{FlightSetup, StationError};
use crate::flatness::{sweep, FeedForwardMode, Plan, PlanParams, Pose, Trajectory, Workspace};
use crate::flight::FlightConfig;
use crate::link::{BaseState, LinkMeasurement, Plant};
use crate::vehicle::Vehicle;

/// Sweeps `plan`'s dynamic nominal at `rate` [Hz] through the feasibility check, and finds
/// the first plan time [s] at which P0 leaves `site`'s geofence, if it does: what the arming
/// checks ask of a whole flight.
pub fn check_in_site(
    vehicle: &Vehicle,
    plan: &Plan,
    site: &crate::vehicle::Site,
    rate: f64,
) -> Result<(crate::flatness::FeasibilityReport, Option<f64>), crate::flatness::FlatnessError> {
    let mut ws = Workspace::new(vehicle);
    let mut outside = None;
    let feasibility = sweep(
        vehicle,
        plan,
        FeedForwardMode::Dynamic,
        rate,
        &mut ws,
        |n, _| {
            if outside.is_none() && !site.contains([n.p0[0], 0.0, n.p0[1]]) {
                outside = Some(n.t);
            }
        },
    )?;
    Ok((feasibility, outside))
}

/// Whether a vehicle may arm for a flight of `setup`'s task, and the plan it would fly.
pub struct Readiness {
    /// The whole flight, anchored at the measured ground pose.
    pub plan: Plan,
    pub config: FlightConfig,
    /// "not ready because …": empty when the vehicle may arm.
    pub not_ready: Vec<String>,
}

/// Reads the vehicle's latest measurements (waiting up to `wait` for the first ones), plans the
/// flight from its ground pose and runs the arming checks. Never starts anything.
pub fn readiness<P: Plant>(
    setup: &FlightSetup,
    mode: FeedForwardMode,
    link: &mut P,
    wait: std::time::Duration,
) -> Result<Readiness, StationError> {
    readiness_cached(setup, mode, link, wait, &mut None)
}

/// The plan and its sweep for the arming checks, kept while the vehicle, the task, the site and
/// the ground pose (to 1 cm) stay the same: an idle station re-checks every half second, and
/// the sweep is the costly part (a few ms). Arming itself always plans afresh.
#[derive(Debug, Clone)]
pub struct PlanChecks {
    vehicle: Vehicle,
    task: Trajectory,
    goto: Option<Vec<crate::flatness::transfer::Transfer>>,
    site: crate::vehicle::Site,
    plan_params: PlanParams,
    ground_cm: i64,
    plan: Plan,
    feasibility: crate::flatness::FeasibilityReport,
    outside: Option<f64>,
}

/// [`readiness`], reusing `cache` when it is for the same flight.
pub fn readiness_cached<P: Plant>(
    setup: &FlightSetup,
    mode: FeedForwardMode,
    link: &mut P,
    wait: std::time::Duration,
    cache: &mut Option<PlanChecks>,
) -> Result<Readiness, StationError> {
    let v = &setup.vehicle;
    // The plan is anchored at the measured ground pose: wait for the vehicle's first readings.
    let (mut meas, mut base) = (LinkMeasurement::default(), BaseState::default());
    let waiting = std::time::Instant::now();
    let (have_link, have_state) = loop {
        link.advance_to(0.0);
        let l = link.receive(&mut meas);
        let b = link.latest(&mut base);
        // The battery streams at 10 Hz: wait for its first reading too.
        if l && b && meas.battery_voltage > 0.0 {
            break (true, true);
        }
        if waiting.elapsed() >= wait {
            break (l, b);
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    let ground_cm = (base.p0_in_world.x * 100.0).round() as i64;
    let fresh = cache.as_ref().is_some_and(|c| {
        c.ground_cm == ground_cm
            && c.vehicle == *v
            && c.task == setup.task
            && c.goto == setup.goto
            && c.site == setup.site
            && c.plan_params == setup.pacing.plan
    });
    if !fresh {
        let mut ground = Pose::rest(v, base.p0_in_world.x);
        ground.z0 = v.rest.z0;
        let plan = setup.plan(&ground).map_err(|e| {
            StationError::BadInput(format!("trajectory `{}`: {e}", setup.task.name))
        })?;
        // Arming checks: the whole plan must be feasible and stay inside the geofence.
        let (feasibility, outside) = check_in_site(v, &plan, &setup.site, 100.0).map_err(|e| {
            StationError::BadInput(format!("trajectory `{}`: {e}", setup.task.name))
        })?;
        *cache = Some(PlanChecks {
            vehicle: v.clone(),
            task: setup.task.clone(),
            goto: setup.goto.clone(),
            site: setup.site.clone(),
            plan_params: setup.pacing.plan,
            ground_cm,
            plan,
            feasibility,
            outside,
        });
    }
    let Some(checks) = cache.as_ref() else {
        return Err(StationError::Runtime(
            "the arming checks have no plan".into(),
        ));
    };
    let (plan, feasibility, outside) = (&checks.plan, &checks.feasibility, checks.outside);
    let config = FlightConfig {
        mode,
        vtol_rate: setup.rates.0,
        arm_rate: setup.rates.1,
        geofence: Some(crate::flight::Geofence {
            min: setup.site.geofence_min,
            max: setup.site.geofence_max,
        }),
        spool_up: setup.pacing.spool_up,
        auto_disarm: setup.pacing.auto_disarm,
        ..FlightConfig::default()
    };
    let timeout = config.link_timeout;
    let healthy = |h: crate::link::LinkHealth| !h.lost && -h.last_rx <= timeout;
    let status = crate::flight::LinkStatus {
        vtol_ok: healthy(link.vtol_health()),
        arm_ok: healthy(link.arm_health()),
        vtol_alarm: link.vtol_alarm(),
    };
    let not_ready = crate::flight::arming::not_ready(&crate::flight::arming::ArmingInput {
        vehicle: v,
        config: &config,
        plan,
        feasibility,
        leaves_geofence_at: outside,
        status,
        base: have_state.then_some(&base),
        link: have_link.then_some(&meas),
        now: 0.0,
    });
    Ok(Readiness {
        plan: plan.clone(),
        config,
        not_ready,
    })
}
