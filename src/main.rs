//! `pam-station`: command-line entry point. See `pam-station --help`.

mod app;
mod cli;

use clap::{Parser, Subcommand};

/// Counts allocations per thread, so that `fly --json` can prove the real-time thread makes none.
#[global_allocator]
static ALLOCATOR: pam_station::alloc_count::CountingAllocator =
    pam_station::alloc_count::CountingAllocator;

/// Exits with `code` when it is not 0 (4: the flight ended in a failsafe).
fn exit_with(code: i32) {
    if code != 0 {
        std::process::exit(code);
    }
}

/// Ground station for protocentric aerial manipulators (PAMs): a multirotor with robot arms
/// attached at its centre of mass, after "Dynamic Decentralized Control for Protocentric Aerial
/// Manipulators".
///
/// Units are SI and radians; only names ending in `_deg` are in degrees. Frames are NED.
/// Exit codes: 0 success, 1 runtime failure, 2 bad input (flag, file or field), 4 the flight
/// ended in a failsafe.
#[derive(Parser, Debug)]
#[command(name = "pam-station", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

// Parsed once at start-up and matched at once: the size of its largest variant costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
enum Command {
    /// The ground station's window (also what a bare `pam-station` opens): design and preview
    /// a trajectory, arm and fly it on the simulated vehicle (or the hardware over serial
    /// ports), tune the gains live, and inspect recorded flights. Every flight is recorded into
    /// the flights folder. Kill: the red button, or Ctrl+Shift+K from anywhere.
    Gui(app::GuiArgs),
    /// Nominal states and inputs of a trajectory (Sec. IV, eq. 9–17) as CSV, with a
    /// feasibility report on standard error.
    ///
    /// Columns: t, x0, z0, dx0, dz0, ddx0, ddz0, theta0, dtheta0, ddtheta0, u_t, u_r, then per
    /// arm i and link j: q_i_j (absolute), theta_i_j, dtheta_i_j, ddtheta_i_j (relative), tau_i_j,
    /// then the rotor thrusts f_1 … f_R [N]. The state columns are the dynamic nominal; the input
    /// columns (u_t, u_r, tau, f) are the chosen feed-forward mode's.
    Nominal(cli::nominal::NominalArgs),
    /// Open-loop replay of a nominal CSV into the simulator, to see the flatness and the
    /// simulator agree.
    ///
    /// Output columns: t, x0, y0, z0, phi0, theta0, psi0 (roll, pitch, yaw), dx0, dy0, dz0
    /// (world), wx, wy, wz (body rates), then theta_i_j, dtheta_i_j per link. The open loop is
    /// unstable: expect agreement over the first half second or so, not more.
    Sim(cli::sim::SimArgs),
    /// Fly a whole flight under the decentralized controller: spool-up, take-off, unfold, the
    /// task, hover, fold, land, disarm; the simulated vehicle, or a serial one (`--link serial`).
    ///
    /// Reports the end-effector tracking error over the steady oscillation (ground truth), the
    /// loop's statistics and any failsafe. Exit code 4 when the flight ended in a failsafe.
    Fly(cli::fly::FlyArgs),
    /// Plan the transfer to a target, as the window's click to fly will: the end effector
    /// (`--ee X,Z`) or P0 (`--base X,Z`) to a point of the world x–z plane (NED), or a queue of
    /// `--waypoints`, each rest to rest (C⁴: derivatives 1–4 zero at both ends) in the shortest
    /// duration for which every limit of the feasibility check, the site's geofence and the
    /// ground clearance (0.05 m, every point of the vehicle) hold. Prints each one's duration and binding limit, and the whole
    /// flight (take-off, unfold, the transfers, hold 2 s, fold, land). With `--fly`, flies it
    /// (`fly`'s `--link`, `--model`, `--seed`, `--identified` …) and prints the end effector's
    /// distance to the target over the hold.
    ///
    /// Exit 2 when a target is refused: the message names the split and the binding constraint
    /// (out of reach, a joint limit, the site's geofence, the ground, or a limit no duration
    /// satisfies), and for a waypoint file the file and the waypoint's field. Exit 1 when a
    /// flown target was not reached (within 2 cm, slower than 1 cm/s, for 0.5 s of the hold).
    Goto(cli::goto::GotoArgs),
    /// The paper's Table II in simulation: trajectories (a), (b), (c) × the three feed-forward
    /// modes, 30 s of oscillation each with a 3 s ramp; the realistic model averages seeds 1–5.
    Compare(cli::fly::CompareArgs),
    /// Parameter studies: one trajectory and mode over a range of seeds and varied parameters
    /// (the realistic model's imperfection sizes, the gains, the task's amplitude and
    /// frequency), on every core; CSV and JSON rows, a summary with percentiles and failure
    /// rates by parameter bin, and its figure. `--emit-jobs` and `--collect` split it over a
    /// cluster (`docs/sweeps.md`).
    Sweep(cli::sweep::SweepArgs),
    /// Figures from flight records (SVG or PNG): the end effector in the x–z plane, reference
    /// against flown (`--kind ee`); the pitch, joint angles and end-effector error over time
    /// (`series`); one panel per feed-forward mode (`modes`).
    Plot(cli::plot::PlotArgs),
    /// The closed loop's stability: linearised about hover (or a task's instants) in exact
    /// discrete time, 500 Hz propellers and 250 Hz arm with zero-order hold and the state
    /// latency; prints the modes (frequency, damping), the delay margin, each loop's gain
    /// margins and the inertia margin. With `--out`, designs gains for the vehicle (ζ ≥ 0.3,
    /// ≥ 30 ms of delay margin on the realistic lags) and writes them, margins as comments.
    /// With `--step x|z|q1…`, predicts a reference step's response (rise time, overshoot,
    /// settling time), and with `--fly` flies it and compares.
    ///
    /// Exit 2 when the gains leave a mode unstable (one line on stderr names the mode); with
    /// `--fly`, exit 1 when the step was not flown or the flight ended in a failsafe.
    Tune(cli::tune::TuneArgs),
    /// Hardware-in-the-loop simulator: the simulated vehicle behind two pseudo-terminals that
    /// answer as the MikroKopter and the Dynamixel servos would, and a NatNet motion-capture
    /// server on loopback. Prints `vtol: PATH`, `arm: PATH` and `natnet: ADDR`, then runs in real
    /// time until stopped (Ctrl-C). Fly it with `pam-station fly --link serial --vtol PATH --arm
    /// PATH`, and `--state mocap --natnet ADDR` for the station's estimator.
    Hil(cli::hil::HilArgs),
    /// Recorded flights (`fly --record`): each one's metrics (the fields of `fly --json`), its
    /// metadata and its phase and failsafe events; several side by side in a Table II-style
    /// comparison; `--csv` exports every time series at full rate.
    Inspect(cli::inspect::InspectArgs),
    /// Fly a recorded flight again on the simulated vehicle (virtual clock): its vehicle,
    /// gains, task, mode, model, seed and faults from the record's metadata, and every operator
    /// command, gain change and feed-forward switch at the tick it took effect. `inspect` prints
    /// this command for each record. Exit code 4 when the replay ended in a failsafe.
    Replay(cli::replay::ReplayArgs),
    /// Joint calibration before the first flight: with the arm held in the vehicle's rest pose,
    /// records each servo's encoder zero and checks its direction against the gravity load, into
    /// the calibration file that the vehicle file names.
    Calibrate(cli::workflows::CalibrateArgs),
    /// Identify the vehicle's mass properties before the first flight: a short identification
    /// flight (hover, then an excitation of the arm and the base, checked for feasibility),
    /// and least squares on the floating base's force equation, linear in the total mass, the
    /// arm's attachment offset and each link's first moment. Prints each estimate ± σ against
    /// the vehicle file (and, in simulation, the plant's truth) and the condition number;
    /// writes the identified-parameters file beside the joint calibration, which `fly` then
    /// applies (`--no-identified` not to). The vehicle file is never changed.
    ///
    /// Exit 1 when the data do not identify every parameter (no file is written), 2 on bad
    /// input (an infeasible excitation among them), 4 when the flight ended in a failsafe.
    Identify(cli::identify::IdentifyArgs),
    /// Motor test before the first flight: spins each rotor alone, in order, at low speed for
    /// 1 s, after a confirmation, and checks the order and spin direction against the motor
    /// telemetry. Exit code 1 when a rotor fails.
    MotorTest(cli::workflows::MotorTestArgs),
    /// The station's own tk3 codec (the VTOL line's protocol, `docs/protocol-vtol.md`), with no
    /// port: `tk3 encode TYPE [VALUES...]` prints the frame the station writes, `tk3 decode HEX`
    /// the messages the framing completes. Standard output carries only lowercase hex; texts
    /// and counters go to standard error. Exit 0.
    Tk3(cli::tk3::Tk3Args),
    /// The serial ports of this machine, with their USB vendor and product ids and serial
    /// numbers. `--vtol` and `--arm` take a path or `usb:SERIAL`, the adapter's serial number.
    Ports,
    /// Find the arm's servos, as Dynamixel Wizard does: every standard baud rate under either
    /// protocol, every ID; lists each servo's ID, model, firmware, protocol and baud.
    /// `--set-id N` renumbers the only servo on the bus, `--set-baud B` moves every servo found
    /// to B; each change is read back. Exit 1 when no servo answers.
    ArmScan(cli::workflows::ArmScanArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Nominal(args)) => cli::nominal::run(args),
        Some(Command::Sim(args)) => cli::sim::run(args),
        Some(Command::Fly(args)) => cli::fly::run_fly(args).map(exit_with),
        Some(Command::Goto(args)) => cli::goto::run(args).map(exit_with),
        Some(Command::Compare(args)) => cli::fly::run_compare(args).map(exit_with),
        Some(Command::Sweep(args)) => cli::sweep::run(args),
        Some(Command::Plot(args)) => cli::plot::run(args),
        Some(Command::Tune(args)) => cli::tune::run(args).map(exit_with),
        Some(Command::Hil(args)) => cli::hil::run(args),
        Some(Command::Inspect(args)) => cli::inspect::run(args),
        Some(Command::Replay(args)) => cli::replay::run(args).map(exit_with),
        Some(Command::Calibrate(args)) => cli::workflows::calibrate(args),
        Some(Command::Identify(args)) => cli::identify::run(args).map(exit_with),
        Some(Command::MotorTest(args)) => cli::workflows::motor_test(args).map(exit_with),
        Some(Command::Tk3(args)) => cli::tk3::run(args),
        Some(Command::Ports) => cli::ports::run(),
        Some(Command::ArmScan(args)) => cli::workflows::arm_scan(args),
        Some(Command::Gui(args)) => app::run(args),
        None => app::run(app::GuiArgs {
            trajectory: "c".into(),
            ..Default::default()
        }),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(e.code());
    }
}
