//! Workflows before the first flight: the arm's scan (IDs, baud), joint calibration and the
//! motor test.

use super::{load_vehicle, Fail};
use pam_station::link::serial::{bus_config, ArmBus, ArmReading, SerialError};
use pam_station::link::tk3::codec::Message;
use pam_station::link::tk3::connect::{Host, Tk3Setup};
use pam_station::link::MAX_LINKS;
use pam_station::station::calibration as cal;
use pam_station::vehicle::calibration_to_toml;
#[allow(unused_imports)]
use std::io::BufRead as _;
use std::io::Write;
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
    /// The VTOL's serial port: a path, or `usb:SERIAL`.
    #[arg(long, value_name = "PATH")]
    pub vtol: String,
    /// The ICRA-era board's second port (`mkfl1.7`: motors and battery), over the vehicle
    /// file's `[vtol] aux_port`.
    #[arg(long, value_name = "PATH")]
    pub vtol_aux: Option<String>,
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

#[derive(clap::Args, Debug)]
pub struct ArmScanArgs {
    /// The arm bus's serial port.
    #[arg(long, value_name = "PATH")]
    pub arm: String,
    /// Scan only this protocol: 1.0 or 2.0 [default: both].
    #[arg(long, value_name = "1.0|2.0")]
    pub protocol: Option<String>,
    /// Scan only this rate [bps] [default: every standard rate].
    #[arg(long, value_name = "BPS")]
    pub baud: Option<u32>,
    /// Ping IDs 0 to this one [0–252].
    #[arg(long, default_value_t = 252, value_name = "ID")]
    pub max_id: u8,
    /// Renumber the servo found to this ID (with exactly one servo on the bus).
    #[arg(long, value_name = "N")]
    pub set_id: Option<u8>,
    /// Move every servo found to this rate [bps], e.g. 1000000.
    #[arg(long, value_name = "BPS")]
    pub set_baud: Option<u32>,
}

/// `pam-station arm-scan`: the station's scan workflow, printed as it goes.
pub fn arm_scan(args: ArmScanArgs) -> Result<(), Fail> {
    use pam_station::station::workflows::{self as wf, ScanError, ScanEvent, ScanOptions};
    use pam_station::vehicle::ArmProtocol;
    let mut options = ScanOptions {
        max_id: args.max_id,
        ..ScanOptions::default()
    };
    if args.max_id > 252 {
        return Err(Fail::BadInput(format!(
            "--max-id: an ID is 0 to 252 (got {})",
            args.max_id
        )));
    }
    if let Some(p) = &args.protocol {
        let p = ArmProtocol::parse(p)
            .ok_or_else(|| Fail::BadInput(format!("--protocol: `{p}` is not 1.0 or 2.0")))?;
        options.protocols = vec![p];
    }
    if let Some(b) = args.baud {
        options.bauds = vec![b];
    }
    if let Some(w) = pam_station::link::serial::port::latency_warning(&args.arm) {
        eprintln!("warning: {w}");
    }
    let fail = |e: ScanError| match e {
        ScanError::Open { .. } | ScanError::Refused(_) => Fail::BadInput(e.to_string()),
        _ => Fail::Runtime(e.to_string()),
    };
    let show = |e: ScanEvent| match e {
        ScanEvent::Trying { protocol, baud } => {
            eprintln!("scanning Protocol {protocol} at {baud} bps");
        }
        ScanEvent::Found(f) => println!("found {}", f.describe()),
        ScanEvent::Changed(f) => println!("read back {}", f.describe()),
    };
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let found = wf::scan(&args.arm, &options, &cancel, show).map_err(fail)?;
    if found.is_empty() {
        return Err(Fail::Runtime(format!(
            "{}: no servo answered (check the servos' power, the adapter's wiring and that nothing else has the port open)",
            args.arm
        )));
    }
    println!("{} servo(s) on {}", found.len(), args.arm);
    let mut found = found;
    if let Some(id) = args.set_id {
        if found.len() != 1 {
            return Err(Fail::BadInput(format!(
                "--set-id {id}: {} servos answered; connect only the one to renumber (servos with the same ID would all take the new one)",
                found.len()
            )));
        }
        let f = wf::set_id(&args.arm, &found[0], id, show).map_err(fail)?;
        println!("servo {} is now ID {}", found[0].id, f.id);
        found = vec![f];
    }
    if let Some(b) = args.set_baud {
        let moved = wf::set_baud(&args.arm, &found, b, show).map_err(fail)?;
        println!("{} servo(s) now at {b} bps", moved.len());
    }
    Ok(())
}

pub fn calibrate(args: CalibrateArgs) -> Result<(), Fail> {
    let (vehicle, vsource) = load_vehicle(args.vehicle.as_deref())?;
    let config = bus_config(&vehicle);
    let ids = config.ids.clone();
    let n = ids.len();
    let mut bus = ArmBus::open(&args.arm, &config).map_err(|e| match e {
        SerialError::Open { .. } | SerialError::Refused { .. } => Fail::BadInput(e.to_string()),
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
    // Speed 0, and under 1.0 (no bus watchdog) torque off: the arm rests in its pose.
    let _ = bus.stop();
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
    let (mut vehicle, _) = load_vehicle(args.vehicle.as_deref())?;
    if let Some(a) = &args.vtol_aux {
        vehicle.vtol.aux_port = Some(a.clone());
    }
    let speed = super::check_flag("speed", args.speed, 0.0, true)?;
    let lift = vehicle.rotors.speed_for_thrust(
        vehicle.total_mass() * pam_station::vehicle::GRAVITY / vehicle.rotors.count() as f64 / 2.0,
    );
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
    let path = pam_station::link::serial::resolve_port(&args.vtol)
        .map_err(|e| Fail::BadInput(e.to_string()))?;
    let setup = Tk3Setup::from_vehicle(&vehicle, pam_station::link::serial::COMMAND_HZ);
    let port = pam_station::link::serial::port::open(
        &path,
        pam_station::link::serial::port::open_baud(setup.baud),
    )
    .map_err(|e| Fail::BadInput(e.to_string()))?;
    pam_station::link::serial::port::low_latency(&port, &path)
        .map_err(|e| Fail::BadInput(e.to_string()))?;
    let mut host = pam_station::link::serial::connect_vtol(&vehicle, port, &path, setup).map_err(
        |e| match &e {
            pam_station::link::serial::SerialError::Vtol(c) if !c.is_bad_input() => {
                Fail::Runtime(e.to_string())
            }
            _ => Fail::BadInput(e.to_string()),
        },
    )?;
    let r = host.setup.rotors;
    let mut failures = 0;
    println!("motor test at {speed} rad/s, 1 s each (rotor order and spin direction from the motor telemetry)");
    // Polls the board for `d`, keeping the latest measured speed of every rotor [rad/s],
    // signed by its own direction (a motor wired backwards reads negative).
    let run = |host: &mut Host<_>, d: Duration, hz: &[f64], last: &mut [f64]| -> bool {
        let t0 = Instant::now();
        let mut seen = false;
        let mut sent = Instant::now() - Duration::from_secs(1);
        while t0.elapsed() < d {
            if !hz.is_empty() && sent.elapsed() >= Duration::from_millis(20) {
                host.velocity(hz);
                sent = Instant::now();
            }
            if host.poll(|_, _, _| {}).is_err() {
                return seen;
            }
            for (k, l) in last.iter_mut().enumerate() {
                let m = host.motor(k);
                if m.reports > 0 {
                    *l = m.velocity_hz * std::f64::consts::TAU * host.setup.sign[k];
                    seen = true;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        seen
    };
    for i in 0..r {
        let id = host.setup.ids[i];
        let mut last = vec![0.0; r];
        // The ESC's own start: open-loop spin-up, then spinning.
        host.send(&Message::start(Some(id)));
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) && !host.motor(i).spinning {
            if host.poll(|_, _, _| {}).is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let started = host.motor(i).spinning;
        let mut cmd = vec![0.0; r];
        cmd[i] = speed / std::f64::consts::TAU;
        let mut seen = false;
        if started {
            // Half a second to settle, then the reading.
            run(&mut host, Duration::from_millis(500), &cmd, &mut last);
            seen = run(&mut host, Duration::from_millis(500), &cmd, &mut last);
        }
        host.send(&Message::stop(Some(id)));
        let mut rest = vec![0.0; r];
        run(&mut host, Duration::from_millis(300), &[], &mut rest);
        let spinning: Vec<usize> = (0..r).filter(|&j| last[j].abs() > 0.3 * speed).collect();
        let order_ok = seen && spinning == [i];
        let direction_ok = seen && last[i] > 0.0;
        let verdict = match (started, seen, order_ok, direction_ok) {
            (false, _, _, _) => format!("FAIL: motor {id} did not start"),
            (_, false, _, _) => "FAIL: no motor telemetry".to_string(),
            (_, _, false, _) => format!(
                "FAIL: commanded rotor {} but rotors {:?} spin",
                i + 1,
                spinning.iter().map(|j| j + 1).collect::<Vec<_>>()
            ),
            (_, _, _, false) => format!(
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
    host.begin_stop();
    if failures > 0 {
        println!("{failures} of {r} rotors failed: check the wiring before flying");
        Ok(1)
    } else {
        println!("all {r} rotors in order and spinning the right way");
        Ok(0)
    }
}
