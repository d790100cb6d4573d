//! Workflows before the first flight: joint calibration and the motor test.

use super::{load_vehicle, Fail};
use pam_station::link::serial::{bus_ids_and_limits, ArmBus, ArmReading, SerialError};
use pam_station::link::vtol_proto::{self as vp, kind};
use pam_station::link::MAX_LINKS;
use pam_station::station::calibration as cal;
use pam_station::vehicle::calibration_to_toml;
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
    pub axes: super::AxesArg,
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

pub fn calibrate(args: CalibrateArgs) -> Result<(), Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    let (ids, limits) = bus_ids_and_limits(&vehicle);
    let n = ids.len();
    let mut bus = ArmBus::open(&args.arm, &ids, &limits).map_err(|e| match e {
        SerialError::Open { .. } => Fail::BadInput(e.to_string()),
        _ => Fail::Runtime(e.to_string()),
    })?;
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
        None => (cal::rest_joint_angles(&vehicle), "the vehicle's rest pose"),
        Some(server) => {
            let names = cal::mocap_body_names(&vehicle, &args.body);
            let poses = pam_station::link::natnet::capture(
                server,
                &names,
                args.axes.into(),
                60,
                Duration::from_secs(5),
            )
            .map_err(|e| Fail::Runtime(format!("--mocap: {e}")))?;
            let attitudes: Vec<_> = poses.iter().map(|p| p.1).collect();
            let theta = cal::joint_angles_from_poses(&vehicle, &attitudes);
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
    let mean_ticks: Vec<f64> = sum.iter().map(|s| *s as f64 / count as f64).collect();
    let loads: Vec<Option<i32>> = ids
        .iter()
        .map(|id| bus.read_load(*id).map(i32::from))
        .collect();
    let results = cal::calibrate_joints(&vehicle, &mean_ticks, &theta, &loads);
    for (k, r) in results.iter().enumerate() {
        println!(
            "  servo {} (joint {}): reads {} ticks at {:.1}°, zero {} ticks, direction {:+} ({})",
            ids[k],
            k + 1,
            r.raw_ticks,
            r.motor_angle.to_degrees(),
            r.calibration.zero_ticks,
            r.calibration.direction as i32,
            r.how
        );
    }
    let joints: Vec<_> = results.iter().map(|r| r.calibration).collect();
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
        .map_err(|e| Fail::BadInput(format!("{}: cannot open: {e}", args.vtol)))?;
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
