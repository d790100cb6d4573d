//! Workflows before the first flight: the arm's scan (IDs, baud), joint calibration and the
//! motor test.

use super::{load_vehicle, Fail};
use pam_station::station::workflows as wf;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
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
#[command(allow_negative_numbers = true)]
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
    #[arg(long, default_value_t = wf::MOTOR_TEST_SPEED, value_name = "RAD_S")]
    pub speed: f64,
    /// Confirm that the propellers are off or the vehicle is tied down (otherwise asked on the
    /// terminal).
    #[arg(long)]
    pub yes: bool,
}

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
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
    use pam_station::station::workflows::{ScanError, ScanEvent, ScanOptions};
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
    let cancel = AtomicBool::new(false);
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
    let reference = match args.mocap {
        None => wf::JointReference::RestPose,
        Some(server) => wf::JointReference::Mocap {
            server,
            body: args.body.clone(),
            axes: args.axes.into(),
        },
    };
    let cancel = AtomicBool::new(false);
    let done = wf::calibrate_joints(&vehicle, &args.arm, &reference, &cancel, print_event)
        .map_err(workflow_fail)?;
    let out = args
        .out
        .unwrap_or_else(|| wf::default_calibration_path(&vehicle, vsource.dir.as_deref()));
    done.write(&vehicle, &out).map_err(workflow_fail)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// A workflow's progress on standard output, one line each (a rotor's indented).
fn print_event(e: wf::WorkflowEvent) {
    match e {
        wf::WorkflowEvent::Line(l) if l.starts_with("servo ") => println!("  {l}"),
        wf::WorkflowEvent::Line(l) => println!("{l}"),
        wf::WorkflowEvent::Rotor(r) => println!("  {}", r.text),
    }
}

fn workflow_fail(e: wf::WorkflowError) -> Fail {
    match e {
        wf::WorkflowError::BadInput(m) => Fail::BadInput(m),
        e => Fail::Runtime(e.to_string()),
    }
}

pub fn motor_test(args: MotorTestArgs) -> Result<i32, Fail> {
    let (mut vehicle, _) = load_vehicle(args.vehicle.as_deref())?;
    if let Some(a) = &args.vtol_aux {
        vehicle.vtol.aux_port = Some(a.clone());
    }
    let speed = super::check_flag("speed", args.speed, 0.0, true)?;
    let lift = wf::motor_test_speed_limit(&vehicle);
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
    let cancel = AtomicBool::new(false);
    let checks =
        wf::motor_test(&vehicle, &args.vtol, speed, &cancel, print_event).map_err(workflow_fail)?;
    let failures = checks.iter().filter(|c| !c.ok).count();
    let r = checks.len();
    if failures > 0 {
        println!("{failures} of {r} rotors failed: check the wiring before flying");
        Ok(1)
    } else {
        println!("all {r} rotors in order and spinning the right way");
        Ok(0)
    }
}
