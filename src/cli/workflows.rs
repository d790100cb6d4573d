//! Workflows before the first flight: joint calibration and the motor test.

use super::{load_vehicle, read_source, Fail};
use pam_station::flatness::{from_flat_outputs, FeedForwardMode, Jet, Workspace};
use pam_station::link::dxl;
use pam_station::link::serial::{bus_ids_and_limits, transmissions, ArmBus, ArmReading};
use pam_station::link::vtol_proto::{self as vp, kind};
use pam_station::link::MAX_LINKS;
use pam_station::vehicle::{calibration_to_toml, JointCalibration, Vehicle};
#[allow(unused_imports)]
use std::io::BufRead as _;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// The arm bus's serial port.
    #[arg(long, value_name = "PATH")]
    pub arm: String,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Write the calibration here [default: the file the vehicle names, or
    /// assets/calibration/<vehicle>.toml].
    #[arg(long, value_name = "F")]
    pub out: Option<PathBuf>,
    /// Take the joint angles from motion capture instead of the rest pose: the NatNet server's
    /// command address. The base's rigid body is `--body`, each link's `<body>_link_<i>_<j>`,
    /// defined with its axes aligned with the base's at zero joint angles. The arm may then be
    /// in any pose.
    #[arg(long, value_name = "ADDR")]
    pub mocap: Option<std::net::SocketAddr>,
    /// With `--mocap`: the base's rigid body.
    #[arg(long, default_value = "pam", value_name = "NAME")]
    pub body: String,
    /// With `--mocap`: the motion capture's axes.
    #[arg(long, value_enum, default_value = "y-up")]
    pub axes: super::fly::AxesArg,
}

#[derive(clap::Args, Debug)]
pub struct MotorTestArgs {
    /// The VTOL's serial port.
    #[arg(long, value_name = "PATH")]
    pub vtol: String,
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Test speed [rad/s]: low, well below lift-off.
    #[arg(long, default_value_t = 150.0, value_name = "RAD_S")]
    pub speed: f64,
    /// Confirm that the propellers are off or the vehicle is tied down (otherwise asked on the
    /// terminal).
    #[arg(long)]
    pub yes: bool,
}

/// Relative joint angles θ [rad] of the rest pose on a level base.
fn rest_joint_angles(v: &Vehicle) -> Vec<f64> {
    let mut theta = Vec::new();
    for pose in &v.rest.q {
        let mut prev = 0.0;
        for q in pose {
            theta.push(q - prev);
            prev = *q;
        }
    }
    theta
}

/// Motor angles [rad] of the relative joint angles θ: φ = T θ (through the belt).
fn motor_angles(v: &Vehicle, theta: &[f64]) -> Vec<f64> {
    let tr = transmissions(v);
    (0..theta.len())
        .map(|k| {
            let (first, t) = tr[k];
            let (a, b) = t.coefficients();
            let prev = if first || k == 0 { 0.0 } else { theta[k - 1] };
            (if first { 0.0 } else { a }) * prev + b * theta[k]
        })
        .collect()
}

/// Gravity torques at the motors with the absolute link angles `q` on a level base [N m]
/// (eq. 14 with the derivatives zero).
fn motor_loads(v: &Vehicle, q: &[f64]) -> Vec<f64> {
    let mut ws = Workspace::new(v);
    ws.flat.p = [Jet::constant(0.0), Jet::constant(v.rest.z0)];
    for (o, q) in ws.flat.q.iter_mut().zip(q) {
        *o = Jet::constant(*q);
    }
    let n = v.link_count();
    let (mut vel, mut tq) = (vec![0.0; n], vec![0.0; n]);
    if from_flat_outputs(v, 0.0, FeedForwardMode::Dynamic, &mut ws).is_ok() {
        pam_station::flatness::feasibility::motor_rates_and_torques(
            v, &ws.links, &mut vel, &mut tq,
        );
    }
    tq
}

pub fn calibrate(args: CalibrateArgs) -> Result<(), Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    let (ids, limits) = bus_ids_and_limits(&vehicle);
    let n = ids.len();
    let mut bus =
        ArmBus::open(&args.arm, &ids, &limits).map_err(|e| Fail::Runtime(e.to_string()))?;
    if args.mocap.is_none() {
        println!(
            "calibrating `{}` with the arm held in its rest pose ({}), servos holding still",
            vehicle.name,
            vehicle
                .rest
                .q
                .iter()
                .flatten()
                .map(|q| format!("{:.0}°", q.to_degrees()))
                .collect::<Vec<_>>()
                .join(", ")
        );
    } else {
        println!(
            "calibrating `{}` from motion capture, servos holding still",
            vehicle.name
        );
    }
    // Hold still for half a second, then average 25 readings (100 ms).
    let goal = [0i32; MAX_LINKS];
    let mut reading = ArmReading::default();
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(500) {
        let _ = bus.cycle(&goal[..n], &mut reading);
        std::thread::sleep(Duration::from_millis(4));
    }
    let mut sum = vec![0i64; n];
    let mut count = 0;
    for _ in 0..25 {
        if bus.cycle(&goal[..n], &mut reading) == Ok(true) {
            for (s, p) in sum.iter_mut().zip(&reading.position) {
                *s += *p as i64;
            }
            count += 1;
        }
        std::thread::sleep(Duration::from_millis(4));
    }
    if count == 0 {
        return Err(Fail::Runtime(format!(
            "{}: the servos gave no readings",
            args.arm
        )));
    }
    // The joint angles: the rest pose's, or what the motion capture sees.
    let (theta, source) = match args.mocap {
        None => (rest_joint_angles(&vehicle), "the vehicle's rest pose"),
        Some(server) => {
            use pam_station::link::natnet::{capture, joint_angle, Axes};
            let mut names = vec![args.body.clone()];
            for (i, j) in vehicle.link_indices() {
                names.push(format!("{}_link_{}_{}", args.body, i + 1, j + 1));
            }
            let axes = match args.axes {
                super::fly::AxesArg::YUp => Axes::YUp,
                super::fly::AxesArg::ZUp => Axes::ZUp,
                super::fly::AxesArg::Ned => Axes::Ned,
            };
            let poses = capture(server, &names, axes, 60, Duration::from_secs(5))
                .map_err(|e| Fail::Runtime(format!("--mocap: {e}")))?;
            let mut theta = Vec::with_capacity(n);
            let mut k = 1;
            for arm in &vehicle.arms {
                for j in 0..arm.links.len() {
                    let before = if j == 0 { &poses[0].1 } else { &poses[k - 1].1 };
                    theta.push(joint_angle(before, &poses[k].1));
                    k += 1;
                }
            }
            (theta, "motion capture (60 frames)")
        }
    };
    println!(
        "joint angles from {source}: {}",
        theta
            .iter()
            .map(|t| format!("{:.2}°", t.to_degrees()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let expected = motor_angles(&vehicle, &theta);
    // Absolute angles on a level base, for the gravity loads.
    let mut q_abs = Vec::with_capacity(n);
    let mut k = 0;
    for arm in &vehicle.arms {
        let mut acc = 0.0;
        for _ in &arm.links {
            acc += theta[k];
            q_abs.push(acc);
            k += 1;
        }
    }
    let loads = motor_loads(&vehicle, &q_abs);
    let mut joints = Vec::with_capacity(n);
    for k in 0..n {
        let raw = (sum[k] as f64 / count as f64).round() as i32;
        // Direction from the gravity load: the servo must push the way gravity needs.
        let stall = vehicle
            .link_indices()
            .nth(k)
            .map_or(1.0, |(i, j)| vehicle.arms[i].links[j].actuator.torque_limit);
        let expected_load = loads[k] / stall * 1000.0; // 0.1 % units
        let measured = bus.read_load(ids[k]).unwrap_or(0) as f64;
        let (direction, how) = if expected_load.abs() > 20.0 && measured.abs() > 10.0 {
            (
                if measured.signum() == expected_load.signum() {
                    1.0
                } else {
                    -1.0
                },
                format!(
                    "load {:+.1} % for {:+.1} % expected",
                    measured / 10.0,
                    expected_load / 10.0
                ),
            )
        } else {
            (
                1.0,
                "direction unchecked: no gravity load in this pose".to_string(),
            )
        };
        let zero = raw - (direction * expected[k] / dxl::POSITION_UNIT).round() as i32;
        println!(
            "  servo {} (joint {}): reads {raw} ticks at {:.1}°, zero {zero} ticks, direction {:+} ({how})",
            ids[k],
            k + 1,
            expected[k].to_degrees(),
            direction as i32
        );
        joints.push(JointCalibration {
            zero_ticks: zero,
            direction,
        });
    }
    let out = match args.out {
        Some(p) => p,
        None => match &vehicle.calibration_file {
            Some(f) => vsource.dir.clone().unwrap_or_default().join(f),
            None => PathBuf::from(format!("assets/calibration/{}.toml", vehicle.name)),
        },
    };
    let text = calibration_to_toml(
        &vehicle,
        &joints,
        if args.mocap.is_some() {
            "Measured by `pam-station calibrate --mocap`: joint angles from motion capture."
        } else {
            "Measured by `pam-station calibrate` in the vehicle's rest pose."
        },
    );
    if let Some(dir) = out.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)
                .map_err(|e| Fail::Runtime(format!("{}: {e}", dir.display())))?;
        }
    }
    std::fs::write(&out, text).map_err(|e| Fail::Runtime(format!("{}: {e}", out.display())))?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Loads the calibration for a serial flight: `path`, else the vehicle's file, else defaults.
pub fn load_calibration(
    path: Option<&std::path::Path>,
    vehicle: &Vehicle,
    vehicle_dir: Option<&std::path::Path>,
) -> Result<Vec<JointCalibration>, Fail> {
    let p = match (path, &vehicle.calibration_file) {
        (Some(p), _) => p.to_path_buf(),
        (None, Some(f)) => vehicle_dir.unwrap_or(std::path::Path::new("")).join(f),
        (None, None) => {
            eprintln!("warning: `{}` has no joint calibration; using encoder zero {} ticks (run `pam-station calibrate`)", vehicle.name, pam_station::vehicle::DEFAULT_ZERO_TICKS);
            return Ok(vec![JointCalibration::default(); vehicle.link_count()]);
        }
    };
    if path.is_none() && !p.exists() {
        eprintln!(
            "warning: {} does not exist yet; using encoder zero {} ticks (run `pam-station calibrate`)",
            p.display(),
            pam_station::vehicle::DEFAULT_ZERO_TICKS
        );
        return Ok(vec![JointCalibration::default(); vehicle.link_count()]);
    }
    let source = read_source(&p)?;
    pam_station::vehicle::calibration_from_toml(&source.text, vehicle)
        .map_err(|e| Fail::BadInput(format!("{}: {e}", source.name)))
}

pub fn motor_test(args: MotorTestArgs) -> Result<i32, Fail> {
    let (vehicle, _) = load_vehicle(args.vehicle.as_deref())?;
    let speed = super::check_flag("speed", args.speed, 0.0, true)?;
    let lift = vehicle
        .rotors
        .speed_for_thrust(vehicle.total_mass() * 9.81 / vehicle.rotors.count() as f64 / 2.0);
    if speed > lift {
        return Err(Fail::BadInput(format!(
            "--speed: {speed} rad/s is too fast for a motor test (keep it below {lift:.0} rad/s, half the hover thrust)"
        )));
    }
    if !args.yes {
        print!("Spin each rotor alone at {speed} rad/s for 1 s. Propellers off or the vehicle tied down? Type yes: ");
        let _ = std::io::stdout().flush();
        let mut line = String::new();
        let _ = std::io::stdin().read_line(&mut line);
        if line.trim() != "yes" {
            return Err(Fail::BadInput(
                "motor test not confirmed (type yes, or pass --yes)".into(),
            ));
        }
    }
    let mut port = serialport::new(&args.vtol, vp::BAUD)
        .timeout(Duration::from_millis(2))
        .open_native()
        .map_err(|e| Fail::Runtime(format!("{}: cannot open: {e}", args.vtol)))?;
    let r = vehicle.rotors.count();
    let mut wire = [0u8; vp::MAX_WIRE];
    let mut payload = [0u8; 64];
    let mut send = |port: &mut serialport::TTYPort, k: u8, p: &[u8]| {
        if let Some(n) = vp::encode(k, p, &mut wire) {
            let _ = port.write_all(&wire[..n]);
        }
    };
    send(&mut port, kind::MOTOR_PERIOD, &20_000u32.to_be_bytes());
    let mut rx = vp::Decoder::new();
    let mut buf = [0u8; 256];
    let mut failures = 0;
    println!("motor test at {speed} rad/s, 1 s each (rotor order and spin direction from the motor telemetry)");
    for i in 0..r {
        let mut cmd = vec![0.0; r];
        cmd[i] = speed;
        send(&mut port, kind::GO, &[]);
        let start = Instant::now();
        let mut last = vec![0.0; r];
        let mut seen = false;
        while start.elapsed() < Duration::from_secs(1) {
            let len = vp::speeds_payload(&cmd, &mut payload);
            send(&mut port, kind::SPEEDS, &payload[..len]);
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_millis(20) {
                let k = port.read(&mut buf).unwrap_or_default();
                for &b in &buf[..k] {
                    if let Some((kd, p)) = rx.push(b) {
                        let mut s = vec![0.0; r];
                        if kd == kind::MOTORS
                            && vp::parse_motors(p, &mut s).is_some()
                            && start.elapsed() > Duration::from_millis(500)
                        {
                            last = s;
                            seen = true;
                        }
                    }
                }
            }
        }
        send(&mut port, kind::STOP, &[]);
        std::thread::sleep(Duration::from_millis(300));
        let spinning: Vec<usize> = (0..r).filter(|&j| last[j].abs() > 0.3 * speed).collect();
        let order_ok = seen && spinning == [i];
        let direction_ok = seen && last[i] > 0.0;
        let verdict = match (seen, order_ok, direction_ok) {
            (false, _, _) => "FAIL: no motor telemetry".to_string(),
            (_, false, _) => format!(
                "FAIL: commanded rotor {} but rotors {:?} spin",
                i + 1,
                spinning.iter().map(|j| j + 1).collect::<Vec<_>>()
            ),
            (_, _, false) => format!(
                "FAIL: rotor {} spins backwards ({:.0} rad/s)",
                i + 1,
                last[i]
            ),
            _ => format!("ok ({:.0} rad/s)", last[i]),
        };
        if !(order_ok && direction_ok) {
            failures += 1;
        }
        let spin = if vehicle.rotors.spins[i] > 0.0 {
            "clockwise"
        } else {
            "counter-clockwise"
        };
        let p = vehicle.rotors.positions[i];
        println!(
            "  rotor {} at ({:+.2}, {:+.2}) m, spins {spin} seen from above: {verdict}",
            i + 1,
            p.x,
            p.y
        );
    }
    if failures > 0 {
        println!("{failures} of {r} rotors failed: check the wiring before flying");
        Ok(1)
    } else {
        println!("all {r} rotors in order and spinning the right way");
        Ok(0)
    }
}
