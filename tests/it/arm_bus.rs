//! The arm bus at the bus level against the HIL's servos, in both protocols (CONVENTIONS §6.2):
//! the connect checks and their refusals (wrong protocol, wrong model, the shipped 57142 baud),
//! the 1.0 set-up and cycle, the scan that brings stock servos up, an overload, and the
//! station's own stop when the arm line is cut (1.0 has no bus watchdog). The full serial
//! flights are in `tests/hil.rs`.

use pam_station::hil::{Hil, ServoRegisters, ServoSetup};
use pam_station::link::serial::{
    alert_names, bus_config, check_budget, ArmBus, ArmReading, JointCalibration, SerialError,
    SerialLink,
};
use pam_station::link::{dxl1, ActuatorCommand, Link, LinkMeasurement};
use pam_station::sim::ModelKind;
use pam_station::station::workflows::{self as wf, ScanOptions};
use pam_station::vehicle::{ArmProtocol, Vehicle};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");

fn paper() -> Vehicle {
    Vehicle::from_toml(PAPER).unwrap()
}

/// The paper vehicle with its arm bus in `protocol`.
fn paper_on(protocol: &str) -> Vehicle {
    Vehicle::from_toml(&PAPER.replace("protocol = \"1.0\"", &format!("protocol = \"{protocol}\"")))
        .unwrap()
}

/// The servos' registers once `settled` holds of them, or after a second (a HIL on a loaded
/// machine can be some steps behind real time), for the caller to assert on.
fn registers_when(hil: &Hil, settled: impl Fn(&[ServoRegisters]) -> bool) -> Vec<ServoRegisters> {
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        // The HIL copies them every step (0.5 ms).
        std::thread::sleep(Duration::from_millis(5));
        let r = hil.servos.lock().unwrap().clone();
        if (!r.is_empty() && settled(&r)) || Instant::now() > deadline {
            return r;
        }
    }
}

fn registers(hil: &Hil) -> Vec<ServoRegisters> {
    registers_when(hil, |_| true)
}

/// One HIL at a time: each runs a real-time thread, and this file's timing (3 ms replies) is
/// the station's, not the machine's.
fn turn() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TURN.lock().unwrap_or_else(|p| p.into_inner())
}

fn start(v: &Vehicle, setup: ServoSetup) -> Hil {
    let options = pam_station::hil::HilOptions {
        servos: setup,
        ..pam_station::hil::HilOptions::for_vehicle(v)
    };
    Hil::start_with(v, ModelKind::Ideal, 1, options).expect("HIL")
}

/// Protocol 1.0 end to end at the bus level: the set-up in its order leaves each servo in wheel
/// mode with return delay 0, Torque Limit restored and the torque on; each cycle's Sync Write
/// and Bulk Read turn each servo the commanded way, positions unwrapped; the stop leaves speed
/// 0 and the torque off.
#[test]
fn protocol_1_set_up_cycle_and_stop_against_the_hil() {
    let _turn = turn();
    let v = paper();
    let hil = start(&v, ServoSetup::for_flight(&v));
    let before = registers(&hil);
    assert!(before
        .iter()
        .all(|r| !r.velocity_mode && r.return_delay == 250));
    let mut bus = ArmBus::open(&hil.arm_path, &bus_config(&v)).expect("set up");
    assert_eq!(bus.protocol(), ArmProtocol::V1);
    for r in registers_when(&hil, |r| r.iter().all(|r| r.torque_enable)) {
        assert!(
            r.velocity_mode && r.return_delay == 0 && r.torque_enable && r.torque_limit == 1023,
            "{r:?}"
        );
        assert_eq!(r.goal_speed, 0, "{r:?}");
    }
    // 100 units (1.19 rad/s) counter-clockwise on servo 1, clockwise on servo 2.
    // Still: most cycles answered within their 3 ms (a loaded machine may make the HIL late
    // for some); the last answered one is the start.
    let mut reading = ArmReading::default();
    let mut still = 0;
    for _ in 0..10 {
        still += bus.cycle(&[0, 0], &mut reading).unwrap() as usize;
        std::thread::sleep(Duration::from_millis(4));
    }
    assert!(still >= 5, "{still} of 10 cycles answered");
    let start_pos = reading.position;
    assert!((reading.velocity_unit - dxl1::SPEED_UNIT).abs() < 1e-15);
    let t0 = Instant::now();
    let mut answered = 0;
    while t0.elapsed() < Duration::from_millis(300) {
        answered += bus.cycle(&[100, -100], &mut reading).unwrap() as usize;
        std::thread::sleep(Duration::from_millis(4));
    }
    assert!(answered > 40, "{answered} cycles answered");
    let regs = registers_when(&hil, |r| r[0].goal_speed == 100);
    assert_eq!((regs[0].goal_speed, regs[1].goal_speed), (100, -100));
    let moved = [
        reading.position[0] - start_pos[0],
        reading.position[1] - start_pos[1],
    ];
    // 1.19 rad/s for about 0.3 s: about 230 ticks each way.
    assert!(moved[0] > 100 && moved[1] < -100, "{moved:?}");
    assert!(
        reading.velocity[0] > 50 && reading.velocity[1] < -50,
        "{reading:?}"
    );
    bus.stop().unwrap();
    for r in registers_when(&hil, |r| r.iter().all(|r| !r.torque_enable)) {
        assert!(r.goal_speed == 0 && !r.torque_enable, "{r:?}");
    }
}

/// Protocol 2.0 at the bus level: the MX(2.0) model numbers pass the connect check, and the
/// servos end up in velocity mode with their torque on.
#[test]
fn protocol_2_set_up_against_the_hil() {
    let _turn = turn();
    let v = paper_on("2.0");
    let hil = start(&v, ServoSetup::for_flight(&v));
    let mut bus = ArmBus::open(&hil.arm_path, &bus_config(&v)).expect("set up");
    assert_eq!(bus.protocol(), ArmProtocol::V2);
    let mut reading = ArmReading::default();
    let answered = (0..10)
        .filter(|_| {
            std::thread::sleep(Duration::from_millis(4));
            bus.cycle(&[0, 0], &mut reading) == Ok(true)
        })
        .count();
    assert!(answered >= 5, "{answered} of 10 cycles answered");
    for r in registers(&hil) {
        assert!(
            r.velocity_mode && r.torque_enable && r.return_delay == 0,
            "{r:?}"
        );
    }
}

/// A servo on the other protocol is refused by name, with the fix, either way round.
#[test]
fn a_servo_on_the_other_protocol_is_refused_with_the_fix() {
    let _turn = turn();
    for (file, servos) in [("1.0", ArmProtocol::V2), ("2.0", ArmProtocol::V1)] {
        let v = paper_on(file);
        let hil = start(
            &v,
            ServoSetup {
                protocol: servos,
                baud: 1_000_000,
            },
        );
        let e = ArmBus::open(&hil.arm_path, &bus_config(&v))
            .err()
            .expect("refused");
        let s = e.to_string();
        assert!(matches!(e, SerialError::Refused { .. }), "{s}");
        assert!(
            s.contains("servo 1: answers Protocol")
                && s.contains(&format!("not the {file}"))
                && s.contains(&format!("protocol = \"{servos}\"")),
            "{s}"
        );
        // Nothing was written: the servo is as shipped.
        assert!(registers(&hil).iter().all(|r| !r.velocity_mode));
    }
}

/// A servo of another model than the file names is refused by name, with the fix.
#[test]
fn a_servo_of_another_model_is_refused_with_the_fix() {
    let _turn = turn();
    let hil_vehicle = paper();
    let hil = start(&hil_vehicle, ServoSetup::for_flight(&hil_vehicle));
    let station =
        Vehicle::from_toml(&PAPER.replace("model = \"MX-28\"", "model = \"MX-106\"")).unwrap();
    let e = ArmBus::open(&hil.arm_path, &bus_config(&station))
        .err()
        .expect("refused");
    let s = e.to_string();
    assert!(matches!(e, SerialError::Refused { .. }), "{s}");
    assert!(
        s.contains("servo 2: is MX-28 (stock 1.0 firmware, model 29), but the vehicle file names an MX-106 (model 320 under Protocol 1.0)")
            && s.contains("fix:"),
        "{s}"
    );
}

/// The shipped 57142 baud cannot carry a 250 Hz cycle: refused with the numbers and the
/// command that fixes it, before the port is opened.
#[test]
fn the_shipped_baud_rate_is_refused_with_the_numbers_and_the_fix() {
    let e = check_budget(ArmProtocol::V1, 2, 57_142, "/dev/ttyUSB0").unwrap_err();
    let s = e.to_string();
    assert!(
        s.contains("47 bytes")
            && s.contains("8.2 ms at 57142 baud")
            && s.contains("pam-station arm-scan --arm /dev/ttyUSB0 --set-baud 1000000"),
        "{s}"
    );
    assert!(check_budget(ArmProtocol::V1, 2, 1_000_000, "p").unwrap() < 0.5e-3);
    assert!(check_budget(ArmProtocol::V2, 2, 1_000_000, "p").unwrap() < 1e-3);
    // From the vehicle file: refused before any port is touched.
    let v = Vehicle::from_toml(&PAPER.replace("baud = 1000000", "baud = 57142")).unwrap();
    let e = ArmBus::open("/nonexistent/port", &bus_config(&v))
        .err()
        .expect("refused");
    assert!(e.to_string().contains("8.2 ms at 57142 baud"), "{e}");
}

/// Stock servos (57142 bps, ID 1 and 2 here, joint mode): the station at 1 Mbps hears nothing
/// (the HIL honours the Baud Rate register); the scan finds them at 57600, moves them to
/// 1 Mbps and renumbers one, each change read back; then the bus comes up.
#[test]
fn the_scan_brings_stock_servos_up() {
    let _turn = turn();
    let v = paper();
    let hil = start(&v, ServoSetup::stock(ArmProtocol::V1));
    let e = ArmBus::open(&hil.arm_path, &bus_config(&v))
        .err()
        .expect("no answer at 1 Mbps");
    assert!(e.to_string().contains("did not answer"), "{e}");
    let options = ScanOptions {
        protocols: vec![ArmProtocol::V1, ArmProtocol::V2],
        bauds: vec![1_000_000, 57_600],
        max_id: 4,
    };
    let cancel = AtomicBool::new(false);
    let mut events = Vec::new();
    let found = wf::scan(&hil.arm_path, &options, &cancel, |e| events.push(e)).unwrap();
    let ids: Vec<_> = found
        .iter()
        .map(|f| (f.id, f.model_number, f.protocol, f.baud))
        .collect();
    assert_eq!(
        ids,
        [
            (1, 310, ArmProtocol::V1, 57_600),
            (2, 29, ArmProtocol::V1, 57_600)
        ]
    );
    assert!(found[0]
        .describe()
        .starts_with("ID 1: MX-64 (stock 1.0 firmware, model 310)"));
    let moved = wf::set_baud(&hil.arm_path, &found, 1_000_000, |_| {}).unwrap();
    assert!(moved.iter().all(|f| f.baud == 1_000_000));
    assert!(
        registers_when(&hil, |r| r.iter().all(|r| r.baud == 1_000_000))
            .iter()
            .all(|r| r.baud == 1_000_000)
    );
    // Renumber servo 2 to 7 and back (the command line insists on one servo on the bus).
    let seven = wf::set_id(&hil.arm_path, &moved[1], 7, |_| {}).unwrap();
    assert_eq!((seven.id, seven.model_number), (7, 29));
    let two = wf::set_id(&hil.arm_path, &seven, 2, |_| {}).unwrap();
    assert_eq!(two.id, 2);
    ArmBus::open(&hil.arm_path, &bus_config(&v)).expect("up at 1 Mbps");
    // A cancelled scan stops.
    cancel.store(true, Ordering::Relaxed);
    assert!(matches!(
        wf::scan(&hil.arm_path, &options, &cancel, |_| {}),
        Err(wf::ScanError::Cancelled)
    ));
}

/// An overload under 1.0: the overload bit in the servo's status, named; its alarm shutdown
/// leaves Torque Limit 0, which the set-up restores.
#[test]
fn an_overload_under_1_0_is_named_and_the_set_up_restores_the_torque_limit() {
    let _turn = turn();
    let v = paper();
    let hil = start(&v, ServoSetup::for_flight(&v));
    hil.faults.overload_id.store(2, Ordering::Relaxed);
    let r = registers_when(&hil, |r| r[1].torque_limit == 0);
    assert!(r[1].torque_limit == 0 && !r[1].torque_enable, "{r:?}");
    let mut bus = ArmBus::open(&hil.arm_path, &bus_config(&v)).expect("set up");
    let r = registers_when(&hil, |r| r[1].torque_enable);
    assert!(r[1].torque_limit == 1023 && r[1].torque_enable, "{r:?}");
    let mut reading = ArmReading::default();
    let answered = (0..10)
        .filter(|_| {
            std::thread::sleep(Duration::from_millis(4));
            bus.cycle(&[0, 0], &mut reading) == Ok(true)
        })
        .count();
    assert!(answered >= 5, "{answered} of 10 cycles answered");
    assert_eq!((reading.alerts[0], reading.alerts[1]), (0, 0x20));
    assert_eq!(alert_names(ArmProtocol::V1, reading.alerts[1]), "overload");
}

/// The arm line cut under 1.0: the servos stop answering (the arm link is lost), and the
/// flight's end stops the arm itself, seen at the HIL as speed 0, then torque off.
#[test]
fn the_arm_line_cut_under_1_0_ends_in_the_stations_own_stop() {
    let _turn = turn();
    let v = paper();
    let hil = start(&v, ServoSetup::for_flight(&v));
    let cal = [JointCalibration::default(); 2];
    let mut link = SerialLink::open(
        &v,
        &hil.vtol_path,
        &hil.arm_path,
        &cal,
        Some(hil.truth_addr),
    )
    .expect("link");
    assert!(
        link.warnings
            .iter()
            .any(|w| w.contains("no bus watchdog") && w.contains("kill switch")),
        "{:?}",
        link.warnings
    );
    let mut cmd = ActuatorCommand {
        armed: true,
        arm_due: true,
        ..ActuatorCommand::default()
    };
    cmd.motor[0] = 0.5;
    cmd.motor[1] = -0.5;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(200) {
        link.send(&cmd);
        std::thread::sleep(Duration::from_millis(4));
    }
    let r = registers(&hil);
    assert!(
        r[0].goal_speed > 0 && r[1].goal_speed < 0 && r[0].torque_enable,
        "{r:?}"
    );
    // The line cut: no answer from the servos.
    hil.faults.stall_servos.store(true, Ordering::Relaxed);
    let cut = Instant::now();
    let mut m = LinkMeasurement::default();
    while cut.elapsed() < Duration::from_millis(100) {
        link.send(&cmd);
        link.receive(&mut m);
        std::thread::sleep(Duration::from_millis(4));
    }
    // The servos still keep their last speed: 1.0 has no watchdog.
    let r = registers(&hil);
    assert!(r[0].goal_speed > 0, "{r:?}");
    // The flight ends (the arm-link failsafe lands it): the link is dropped.
    drop(link);
    for r in registers_when(&hil, |r| r.iter().all(|r| !r.torque_enable)) {
        assert!(r.goal_speed == 0 && !r.torque_enable, "{r:?}");
    }
}

/// ROBOTIS's own SDK (its Protocol 1.0 handler) as the host against the HIL's stock servos:
/// `tests/peer/robotis_sdk_dxl1.py`. The interpreter is `$PAM_PYTHON` or `python3`; without
/// it or without `dynamixel_sdk` (`pip install dynamixel-sdk==3.7.31`) the test says so and
/// passes on a developer's machine; under CI (`CI` set, where `.ci/run` installs the SDK) it
/// fails, so that the check never passes unmeasured there.
#[test]
fn robotis_sdk_as_the_host_against_the_hils_servos() {
    let python = std::env::var("PAM_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_sdk = std::process::Command::new(&python)
        .args(["-c", "import dynamixel_sdk"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_sdk {
        assert!(
            std::env::var_os("CI").is_none(),
            "{python} has no dynamixel_sdk under CI: .ci/run installs dynamixel-sdk==3.7.31"
        );
        eprintln!(
            "SKIPPED: {python} with dynamixel_sdk not found (pip install dynamixel-sdk==3.7.31, or set PAM_PYTHON)"
        );
        return;
    }
    let _turn = turn();
    let v = paper();
    let hil = start(&v, ServoSetup::stock(ArmProtocol::V1));
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/peer/robotis_sdk_dxl1.py"
    );
    let o = std::process::Command::new(&python)
        .args([script, &hil.arm_path, "57600"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        o.status.success() && out.contains("all checks passed"),
        "{out}"
    );
}
