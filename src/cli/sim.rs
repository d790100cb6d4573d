//! `pam-station sim`: open-loop replay of nominal inputs into the simulator (CONVENTIONS §4).

use super::{load_vehicle, push_num, read_source, Fail, Output};
use nalgebra::{UnitQuaternion, Vector3};
use pam_station::sim::{BaseInput, Commands, JointInput, ModelKind, Sim, SimConfig};
use pam_station::vehicle::Vehicle;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct SimArgs {
    /// Nominal CSV to replay (the output of `pam-station nominal`): u_t, u_r and tau_i_j are
    /// applied as ideal inputs, linearly interpolated between rows; the first row's state is
    /// the initial condition. Rows 0.5 ms to 1 s apart, evenly, spanning at most 7200 s.
    #[arg(long, value_name = "F.csv")]
    pub inputs: PathBuf,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Simulation model. Both apply the inputs through ideal actuators (u_t along −z0 at P_G,
    /// u_r about y0, joint torques directly); `realistic` adds its body imperfections (6 cm
    /// offset, mass mismatch of the seed).
    #[arg(long, value_enum, default_value = "ideal")]
    pub model: Model,
    /// Seed of the realistic model's mismatch.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the CSV here instead of standard output (never over the inputs). A replay that
    /// diverges (the state no longer finite) stops with exit 1, saying when, and leaves no file.
    #[arg(long, value_name = "F.csv")]
    pub out: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Model {
    Ideal,
    Realistic,
}

impl From<Model> for ModelKind {
    fn from(m: Model) -> Self {
        match m {
            Model::Ideal => ModelKind::Ideal,
            Model::Realistic => ModelKind::Realistic,
        }
    }
}

/// The longest replay [s]: two hours, more than any flight `nominal --plan` can describe
/// (`docs/safety.md`).
pub const MAX_REPLAY_S: f64 = 7200.0;

/// The replayed columns of a nominal CSV.
struct Inputs {
    t: Vec<f64>,
    /// Per row: x0, z0, dx0, dz0, theta0, dtheta0, u_t, u_r, then theta, dtheta, tau per link.
    rows: Vec<Vec<f64>>,
}

const BASE_COLUMNS: [&str; 8] = ["x0", "z0", "dx0", "dz0", "theta0", "dtheta0", "u_t", "u_r"];

fn parse_inputs(name: &str, text: &str, vehicle: &Vehicle) -> Result<Inputs, Fail> {
    let bad = |line: usize, what: String| Fail::BadInput(format!("{name}: line {line}: {what}"));
    let mut lines = text.lines().enumerate();
    let (_, header) = lines
        .next()
        .ok_or_else(|| Fail::BadInput(format!("{name}: empty file")))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |c: &str| {
        cols.iter().position(|h| *h == c).ok_or_else(|| {
            bad(
                1,
                format!("missing column `{c}` (expected the columns of `pam-station nominal`)"),
            )
        })
    };
    let t_col = find("t")?;
    let mut wanted = Vec::new();
    for c in BASE_COLUMNS {
        wanted.push(find(c)?);
    }
    for (i, j) in vehicle.link_indices() {
        let l = Vehicle::link_label(i, j);
        for c in ["theta", "dtheta", "tau"] {
            wanted.push(find(&format!("{c}_{l}"))?);
        }
    }
    let mut t = Vec::new();
    let mut rows = Vec::new();
    for (k, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != cols.len() {
            return Err(bad(
                k + 1,
                format!("{} fields, the header has {}", fields.len(), cols.len()),
            ));
        }
        let num = |c: usize| -> Result<f64, Fail> {
            let v: f64 = fields[c].trim().parse().map_err(|_| {
                bad(
                    k + 1,
                    format!("column `{}`: `{}` is not a number", cols[c], fields[c]),
                )
            })?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(bad(
                    k + 1,
                    format!("column `{}`: {v} is not finite", cols[c]),
                ))
            }
        };
        let tk = num(t_col)?;
        if let Some(prev) = t.last() {
            if tk <= *prev {
                return Err(bad(k + 1, format!("time {tk} does not increase")));
            }
        }
        t.push(tk);
        rows.push(
            wanted
                .iter()
                .map(|c| num(*c))
                .collect::<Result<Vec<_>, _>>()?,
        );
    }
    if t.len() < 2 {
        return Err(Fail::BadInput(format!(
            "{name}: needs at least two rows to replay"
        )));
    }
    let dt = t[1] - t[0];
    // The rows' rate within the rates `nominal --rate` writes (a little slack for rounding).
    let (min_dt, max_dt) = (1.0 / super::MAX_RATE_HZ, 1.0 / super::MIN_RATE_HZ);
    if !(dt >= min_dt * (1.0 - 1e-6) && dt <= max_dt * (1.0 + 1e-6)) {
        return Err(bad(
            3,
            format!("rows {dt} s apart: the spacing must be from {min_dt} to {max_dt} s"),
        ));
    }
    let span = t[t.len() - 1] - t[0];
    if span > MAX_REPLAY_S {
        return Err(Fail::BadInput(format!(
            "{name}: the rows span {span} s; a replay lasts at most {MAX_REPLAY_S} s"
        )));
    }
    for (k, w) in t.windows(2).enumerate() {
        if ((w[1] - w[0]) - dt).abs() > 1e-9 * dt.max(1.0) {
            return Err(bad(
                k + 3,
                format!(
                    "rows must be evenly spaced in time ({} s, then {} s)",
                    dt,
                    w[1] - w[0]
                ),
            ));
        }
    }
    Ok(Inputs { t, rows })
}

/// Output header: CONVENTIONS §4.
fn header(vehicle: &Vehicle) -> String {
    let mut h = String::from("t,x0,y0,z0,phi0,theta0,psi0,dx0,dy0,dz0,wx,wy,wz");
    for (i, j) in vehicle.link_indices() {
        let l = Vehicle::link_label(i, j);
        h.push_str(&format!(",theta_{l},dtheta_{l}"));
    }
    h
}

pub fn run(args: SimArgs) -> Result<(), Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    if let Some(out) = &args.out {
        super::refuse_overwrite(
            "--out",
            out,
            &[args.inputs.clone(), PathBuf::from(&vsource.name)],
        )?;
    }
    let source = read_source(&args.inputs)?;
    let inputs = parse_inputs(&source.name, &source.text, &vehicle)?;
    let n = vehicle.link_count();
    let dt = inputs.t[1] - inputs.t[0];
    // Whole physics steps per row, at about 1 kHz or finer.
    let substeps = (dt * 1000.0 - 1e-9).ceil().max(1.0);
    let mut sim = Sim::new(
        &vehicle,
        SimConfig {
            model: args.model.into(),
            seed: args.seed,
            physics_rate: substeps / dt,
            ..SimConfig::default()
        },
    );
    let first = &inputs.rows[0];
    let (theta, dtheta): (Vec<f64>, Vec<f64>) =
        (0..n).map(|k| (first[8 + 3 * k], first[9 + 3 * k])).unzip();
    sim.set_state(
        Vector3::new(first[0], 0.0, first[1]),
        Vector3::new(first[2], 0.0, first[3]),
        UnitQuaternion::from_euler_angles(0.0, first[4], 0.0),
        Vector3::new(0.0, first[5], 0.0),
        &theta,
        &dtheta,
    );
    let mut cmd = Commands::idle(&vehicle);
    cmd.base = BaseInput::Wrench;
    cmd.joints = JointInput::JointTorques;

    let mut out = Output::open(args.out.as_ref())?;
    let mut line = header(&vehicle);
    line.push('\n');
    out.write(line.as_bytes())?;
    let t0 = inputs.t[0];
    for (k, tk) in inputs.t.iter().enumerate() {
        let tr = sim.truth();
        let (roll, pitch, yaw) = tr.world_from_body.euler_angles();
        let state = [
            tr.p0_in_world.x,
            tr.p0_in_world.y,
            tr.p0_in_world.z,
            roll,
            pitch,
            yaw,
            tr.v0_in_world.x,
            tr.v0_in_world.y,
            tr.v0_in_world.z,
            tr.omega_in_body.x,
            tr.omega_in_body.y,
            tr.omega_in_body.z,
        ];
        let finite = state.iter().all(|v| v.is_finite())
            && tr.theta[..n]
                .iter()
                .chain(&tr.dtheta[..n])
                .all(|v| v.is_finite());
        if !finite {
            // The rows before stand on standard output; a file is not completed.
            out.abandon();
            return Err(Fail::Runtime(format!(
                "the replay diverged at t = {tk} s (row {} of {}): the simulated state is no longer finite",
                k + 1,
                inputs.t.len()
            )));
        }
        line.clear();
        for v in std::iter::once(*tk).chain(state) {
            push_num(&mut line, v);
            line.push(',');
        }
        for j in 0..n {
            push_num(&mut line, tr.theta[j]);
            line.push(',');
            push_num(&mut line, tr.dtheta[j]);
            line.push(',');
        }
        line.pop();
        line.push('\n');
        out.write(line.as_bytes())?;
        let Some(next) = inputs.rows.get(k + 1) else {
            break;
        };
        // First-order hold to the next row.
        let row = &inputs.rows[k];
        cmd.u_t = row[6];
        cmd.u_t_slope = (next[6] - row[6]) / dt;
        cmd.u_r = Vector3::new(0.0, row[7], 0.0);
        cmd.u_r_slope = Vector3::new(0.0, (next[7] - row[7]) / dt, 0.0);
        for j in 0..n {
            cmd.joint[j] = row[10 + 3 * j];
            cmd.joint_slope[j] = (next[10 + 3 * j] - row[10 + 3 * j]) / dt;
        }
        sim.set_commands(&cmd);
        sim.run_until(inputs.t[k + 1] - t0);
    }
    out.finish()
}
