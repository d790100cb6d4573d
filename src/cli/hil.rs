//! `pam-station hil`: the hardware-in-the-loop simulator on pseudo-terminals.

use super::{load_vehicle, Fail};
use pam_station::hil::{Hil, HilFaults, ServoSetup};
use pam_station::sim::ModelKind;
use pam_station::station::faults::MAX_FAULT_T_S;
use pam_station::vehicle::ArmProtocol;
use std::io::Write;
use std::path::PathBuf;

/// The longest motion-capture gap `--mocap-gap` injects [s]: a minute, far beyond the 50 ms
/// after which the state is stale (`docs/safety.md`).
pub const MAX_MOCAP_GAP_S: f64 = 60.0;

#[derive(clap::Args, Debug)]
#[command(allow_negative_numbers = true)]
pub struct HilArgs {
    /// Vehicle file [default: assets/vehicles/paper-2dof.toml, built in if absent].
    #[arg(long, value_name = "F")]
    pub vehicle: Option<PathBuf>,
    /// Simulation model.
    #[arg(long, value_enum, default_value = "realistic")]
    pub model: super::sim::Model,
    /// Seed of the realistic model's mismatch and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Corrupt this fraction of the bytes it sends [0–1], for fault tests.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub corrupt: f64,
    /// The servos stop answering this many seconds after the start (at most 7200), for fault
    /// tests.
    #[arg(long, value_name = "S")]
    pub stall_servos_after: Option<f64>,
    /// The servo with this bus ID reports an overload from the start (2.0: a hardware alert,
    /// torque off; 1.0: the overload bit in every status, torque off and Torque Limit 0, as the
    /// real alarm shutdown does).
    #[arg(long, value_name = "ID")]
    pub overload_servo: Option<u8>,
    /// The servos' protocol: 1.0 (stock MX firmware) or 2.0 (MX(2.0)) [default: the vehicle
    /// file's `[arm_bus] protocol`].
    #[arg(long, value_name = "1.0|2.0")]
    pub arm_protocol: Option<String>,
    /// The rate the servos' Baud Rate register starts at [bps]: a standard Dynamixel rate.
    /// Default: stock, 57142 under 1.0 (register 34), 57600 under 2.0 (register 1), as shipped:
    /// `pam-station arm-scan --set-baud 1000000` first, as on a new arm. The servos answer only
    /// a station whose port is at their rate.
    #[arg(long, value_name = "BPS")]
    pub arm_baud: Option<u32>,
    /// This rotor (1-based) is wired backwards: its speed telemetry is negative.
    #[arg(long, value_name = "N")]
    pub reverse_rotor: Option<u64>,
    /// A motion-capture gap: AT seconds after the start (at most 7200), for DURATION seconds
    /// (at most 60), e.g. `12:0.3`.
    #[arg(long, value_name = "AT:DURATION")]
    pub mocap_gap: Option<String>,
    /// From T seconds after the start (at most 7200) to the end, a second socket on 127.0.0.1
    /// sends every NatNet client forged traffic at 60 Hz: frames numbered 0x7FFFFFFF, frames
    /// numbered as the next real one with the body 1 m away, a SERVER_INFO with a 0 Hz clock, a
    /// model definition giving `pam` another ID, and random bytes (seeded).
    #[arg(long, value_name = "T")]
    pub mocap_forge_at: Option<f64>,
    /// At T seconds after the start (at most 7200) the NatNet server numbers its frames from 0
    /// again, as a restarted Motive does (same socket).
    #[arg(long, value_name = "T")]
    pub mocap_restart_at: Option<f64>,
    /// From T seconds after the start (at most 7200) to the end, the NatNet server's own socket
    /// also sends every client random datagrams, 4 a second on average (seeded).
    #[arg(long, value_name = "T")]
    pub mocap_garbage_at: Option<f64>,
    /// The tk3 board on the VTOL terminal, as it answers `?`: `mkfl` (`?mkfl1.8`), `flymu`
    /// (`?flymu1.8`), `chimera` (`?chimera1.1`, its own IMU scales), or `mkfl1.7`, the ICRA-era
    /// two-port board, which also prints `vtol-aux: PATH` [default: the vehicle file's].
    #[arg(long, value_name = "D")]
    pub vtol_device: Option<String>,
    /// Answer `?` with this string instead (for refusal tests), at the device's scales.
    #[arg(long, value_name = "STR")]
    pub vtol_ident: Option<String>,
    /// Motor N (1-based) raises emergency 0.2 s after its `g`, for fault tests.
    #[arg(long, value_name = "N")]
    pub fail_motor: Option<usize>,
    /// The IMU streams at F times the requested rate (0.7: too slow), for fault tests.
    #[arg(long, value_name = "F")]
    pub imu_rate_factor: Option<f64>,
    /// The IMU stream stops T seconds (at most 7200) after every motor spins, for fault tests.
    /// The station's spin-up ramp is the first `[vtol] ramp_s` of them (3 s in
    /// `paper-2dof.toml`), so the flight's own time is T minus the ramp.
    #[arg(long, value_name = "T")]
    pub imu_stop_after_spin: Option<f64>,
}

pub fn run(args: HilArgs) -> Result<(), Fail> {
    let corrupt = super::check_flag("corrupt", args.corrupt, 0.0, false)?;
    if corrupt > 1.0 {
        return Err(Fail::BadInput(format!(
            "--corrupt: a fraction from 0 to 1 (got {corrupt})"
        )));
    }
    let stall_after = args
        .stall_servos_after
        .map(|a| super::check_time("stall-servos-after", a, MAX_FAULT_T_S))
        .transpose()?;
    let gap = match &args.mocap_gap {
        Some(spec) => Some(parse_gap(spec)?),
        None => None,
    };
    let at = |flag: &str, v: Option<f64>| {
        v.map(|t| super::check_time(flag, t, MAX_FAULT_T_S))
            .transpose()
    };
    let forge_at = at("mocap-forge-at", args.mocap_forge_at)?;
    let restart_at = at("mocap-restart-at", args.mocap_restart_at)?;
    let garbage_at = at("mocap-garbage-at", args.mocap_garbage_at)?;
    let (vehicle, _) = load_vehicle(args.vehicle.as_deref())?;
    let mut options = pam_station::hil::HilOptions::for_vehicle(&vehicle);
    if let Some(d) = &args.vtol_device {
        options.board =
            pam_station::hil::tk3_board::BoardIdentity::from_name(d).ok_or_else(|| {
                Fail::BadInput(format!(
                    "--vtol-device {d}: one of mkfl, flymu, chimera, mkfl1.7"
                ))
            })?;
    }
    if let Some(s) = &args.vtol_ident {
        if s.len() > 63 {
            return Err(Fail::BadInput(format!(
                "--vtol-ident: at most 63 bytes, what a tk3 message holds (got {})",
                s.len()
            )));
        }
        options.board.ident = s.clone();
    }
    let rotors = vehicle.rotors.count();
    if let Some(n) = args.fail_motor {
        if n == 0 || n > rotors {
            return Err(Fail::BadInput(format!(
                "--fail-motor: a motor from 1 to {rotors} (got {n})"
            )));
        }
        options.board_faults.fail_motor = n;
    }
    if let Some(r) = args.reverse_rotor {
        if r == 0 || r > rotors as u64 {
            return Err(Fail::BadInput(format!(
                "--reverse-rotor: a rotor from 1 to {rotors} (got {r})"
            )));
        }
    }
    if let Some(id) = args.overload_servo {
        let (ids, _) = pam_station::link::serial::bus_ids_and_limits(&vehicle);
        if !ids.contains(&id) {
            let list: Vec<String> = ids.iter().map(u8::to_string).collect();
            return Err(Fail::BadInput(format!(
                "--overload-servo: {id} is not a servo on this vehicle's bus (IDs {})",
                list.join(", ")
            )));
        }
    }
    if let Some(f) = args.imu_rate_factor {
        let f = super::check_flag("imu-rate-factor", f, 0.0, true)?;
        if f > 2.0 {
            return Err(Fail::BadInput(format!(
                "--imu-rate-factor: above 0 and at most 2 (got {f})"
            )));
        }
        options.board_faults.imu_rate_factor = f;
    }
    options.board_faults.imu_stop_after_spin = at("imu-stop-after-spin", args.imu_stop_after_spin)?;
    let protocol = match &args.arm_protocol {
        None => vehicle.arm_bus.protocol,
        Some(p) => ArmProtocol::parse(p)
            .ok_or_else(|| Fail::BadInput(format!("--arm-protocol: `{p}` is not 1.0 or 2.0")))?,
    };
    let mut setup = ServoSetup::stock(protocol);
    if let Some(b) = args.arm_baud {
        if pam_station::hil::servos::baud_register(protocol, b).is_none() {
            return Err(Fail::BadInput(format!(
                "--arm-baud: {b} bps is not a rate of the Protocol {protocol} Baud Rate register"
            )));
        }
        setup.baud = b;
    }
    options.servos = setup;
    let hil = Hil::start_with(&vehicle, ModelKind::from(args.model), args.seed, options)
        .map_err(|e| Fail::Runtime(format!("cannot open pseudo-terminals: {e}")))?;
    // Said before the paths, so that whoever reads them can read this too.
    match &hil.realtime {
        Ok(()) => eprintln!(
            "hil: real time: SCHED_FIFO {}",
            pam_station::link::realtime::HIL_PRIORITY
        ),
        Err(e) => eprintln!(
            "hil: real time refused, the simulated vehicle runs at normal priority and may fall behind on a loaded machine: {e}"
        ),
    }
    hil.faults.corrupt_ppm.store(
        (corrupt * 1e6).round() as u64,
        std::sync::atomic::Ordering::Relaxed,
    );
    if let Some(r) = args.reverse_rotor {
        hil.faults
            .reversed_rotor
            .store(r, std::sync::atomic::Ordering::Relaxed);
    }
    if let Some(id) = args.overload_servo {
        hil.faults
            .overload_id
            .store(id as u64, std::sync::atomic::Ordering::Relaxed);
    }
    if let Some(after) = stall_after {
        let faults = hil.faults.clone();
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs_f64(after));
            faults
                .stall_servos
                .store(true, std::sync::atomic::Ordering::Relaxed);
        });
    }
    if let Some((at, dur)) = gap {
        let faults = hil.faults.clone();
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs_f64(at));
            faults.mocap_gap_ms.store(
                (dur * 1e3).round() as u64,
                std::sync::atomic::Ordering::Relaxed,
            );
        });
    }
    type Switch = fn(&HilFaults) -> &std::sync::atomic::AtomicBool;
    let switches: [(Option<f64>, Switch); 3] = [
        (forge_at, |f| &f.mocap_forge),
        (restart_at, |f| &f.mocap_restart),
        (garbage_at, |f| &f.mocap_garbage),
    ];
    for (at, switch) in switches {
        if let Some(at) = at {
            let faults = hil.faults.clone();
            std::thread::spawn(move || {
                std::thread::sleep(std::time::Duration::from_secs_f64(at));
                switch(&faults).store(true, std::sync::atomic::Ordering::Relaxed);
            });
        }
    }
    let mut out = std::io::stdout();
    let _ = writeln!(out, "vtol: {}", hil.vtol_path);
    let _ = writeln!(out, "arm: {}", hil.arm_path);
    let _ = writeln!(out, "natnet: {}", hil.natnet);
    let _ = writeln!(out, "truth: {}", hil.truth_addr);
    if let Some(p) = &hil.vtol_aux_path {
        let _ = writeln!(out, "vtol-aux: {p}");
    }
    let _ = writeln!(out, "arm servos: Protocol {protocol}, {} bps", setup.baud);
    let _ = out.flush();
    // Run until the process is stopped.
    loop {
        std::thread::sleep(std::time::Duration::from_secs(3600));
    }
}

/// `--mocap-gap AT:DURATION` [s], each bounded.
fn parse_gap(spec: &str) -> Result<(f64, f64), Fail> {
    let bad = || {
        Fail::BadInput(format!(
            "--mocap-gap {spec}: expected AT:DURATION in seconds, e.g. 12:0.3"
        ))
    };
    let (at, dur) = spec.split_once(':').ok_or_else(bad)?;
    let at: f64 = at.trim().parse().map_err(|_| bad())?;
    let dur: f64 = dur.trim().parse().map_err(|_| bad())?;
    if !(at.is_finite() && at >= 0.0 && dur.is_finite() && dur > 0.0) {
        return Err(bad());
    }
    if at > MAX_FAULT_T_S || dur > MAX_MOCAP_GAP_S {
        return Err(Fail::BadInput(format!(
            "--mocap-gap {spec}: AT at most {MAX_FAULT_T_S} s, DURATION at most {MAX_MOCAP_GAP_S} s"
        )));
    }
    Ok((at, dur))
}
