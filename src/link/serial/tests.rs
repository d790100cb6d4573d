//! The serial link's protocol logic against in-memory ports: what goes on the wire for given
//! commands (byte-exact against the codecs), what the telemetry becomes on the loop's side,
//! alerts, and a lost port. No thread, no sleep: each test turns the I/O loops by hand.

use super::arm_bus::ArmBus;
use super::arm_io::ArmIo;
use super::port::mem::MemPort;
use super::slots::{IoSlots, Outbox};
use super::vtol_io::VtolIo;
use super::*;
use crate::hil::tk3_board::{BoardFaults, BoardIdentity, BoardSensors, Tk3Board};
use crate::link::dxl::{self, inst, reg};
use crate::link::tk3::codec::{
    parse_host, velocity_word, Deframer, Framed, HostMsg, Message, Stream, SLOWEST_HZ,
};
use crate::link::tk3::connect::{ConnectError, Host, MotorsState, StartFailure, Tk3Setup};
use crate::link::tk3::device::{Device, IdentError, Identified};
use crate::link::tk3::inbound::Reading;
use crate::link::{
    ActuatorCommand, BaseState, Link, LinkMeasurement, Plant, StateSource, MAX_LINKS,
};
use std::collections::VecDeque;

const PAPER: &str = include_str!("../../../assets/vehicles/paper-2dof.toml");

/// The paper's vehicle on a Protocol 2.0 bus: these tests are of the 2.0 bus (1.0 is tested
/// against the HIL's servos in `tests/it/arm_bus.rs`).
fn paper() -> Vehicle {
    Vehicle::from_toml(&PAPER.replace("protocol = \"1.0\"", "protocol = \"2.0\"")).unwrap()
}

type Responder = Box<dyn FnMut(&[u8], &mut VecDeque<u8>) + Send>;

fn silent() -> Responder {
    Box::new(|_: &[u8], _: &mut VecDeque<u8>| {})
}

/// The paper's vehicle with the IMU at 200 Hz: the start's 80 % rate check then holds on a
/// loaded machine, where an in-memory board is only polled every millisecond or so.
fn paper_slow_imu() -> Vehicle {
    Vehicle::from_toml(&PAPER.replace("imu_hz = 1000.0", "imu_hz = 200.0")).unwrap()
}

/// The HIL's own tk3 board (`hil::tk3_board`) behind an in-memory port, on the ground: each
/// write is received, and each read first lets it stream what is due. Its rotors follow their
/// ESCs' targets at once; `acc` is what its accelerometer reads.
fn board_port(
    name: &str,
    ident: Option<&str>,
    faults: BoardFaults,
    acc: [f64; 3],
) -> MemPort<Responder> {
    let mut id = BoardIdentity::from_name(name).unwrap();
    if let Some(i) = ident {
        id.ident = i.into();
    }
    let mut board = Tk3Board::new(
        id,
        4,
        BoardFaults {
            imu_rate_factor: 1.0,
            ..faults
        },
    );
    let t0 = std::time::Instant::now();
    MemPort::new(Box::new(move |b: &[u8], out: &mut VecDeque<u8>| {
        respond(&mut board, false, b, t0.elapsed().as_secs_f64(), acc, out)
    }) as Responder)
}

/// The messages in what the station wrote.
fn host_messages(written: &[u8]) -> Vec<Vec<u8>> {
    let mut d = Deframer::new();
    let mut v = Vec::new();
    for &b in written {
        if let Some(Framed::Message(m)) = d.push(b) {
            v.push(m.to_vec());
        }
    }
    assert_eq!(d.counters.outside, 0, "a station byte outside a frame");
    v
}

/// One turn of an in-memory board: the station's bytes `b` received on its main port (or on
/// the ICRA-era board's second, `aux`), its ESCs updated, what is due streamed on the ground with
/// the rotors at their targets, and that port's output drained into `out`.
fn respond(
    board: &mut Tk3Board,
    aux: bool,
    b: &[u8],
    now: f64,
    acc: [f64; 3],
    out: &mut VecDeque<u8>,
) {
    if aux {
        board.receive_aux(b, now);
    } else {
        board.receive(b, now);
    }
    board.update(now);
    let mut s = BoardSensors {
        acc,
        battery_v: 15.5,
        ..Default::default()
    };
    for k in 0..4 {
        s.rotor_hz[k] = board.rotor_target_hz(k, now);
    }
    board.stream(now, &s);
    if aux {
        out.extend(board.out.aux.drain(..));
    } else {
        out.extend(board.out.main.drain(..));
    }
}

/// A host connected to a board, as `SerialLink::open` connects it.
fn connected(
    v: &Vehicle,
    port: MemPort<Responder>,
) -> Result<Host<MemPort<Responder>>, ConnectError> {
    Host::connect(port, "mem", Tk3Setup::from_vehicle(v, 500.0))
}

/// Turns the VTOL side until `done` holds of the slots (at most `secs`).
fn turn_until(
    io: &mut VtolIo<MemPort<Responder>>,
    slots: &Mutex<IoSlots>,
    outbox: &Mutex<Outbox>,
    secs: f64,
    done: impl Fn(&IoSlots) -> bool,
) -> bool {
    let t0 = std::time::Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        io.poll(slots, outbox).unwrap();
        if done(&slots.lock().unwrap()) {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_micros(500));
    }
    false
}

fn packet(id: u8, instruction: u8, params: &[u8]) -> Vec<u8> {
    let mut w = [0u8; dxl::MAX_PACKET];
    let n = dxl::encode(id, instruction, params, &mut w).unwrap();
    w[..n].to_vec()
}

/// Emulated servos on the in-memory bus: every instruction to an ID is answered OK; a Sync
/// Read returns each servo's (velocity, position); servo `alert_id` reports `hw_error`.
struct Servos {
    ids: Vec<u8>,
    present: Arc<Mutex<Vec<(i32, i32)>>>,
    alert_id: u8,
    hw_error: u8,
    rx: dxl::Decoder,
}

impl Servos {
    fn reply(&self, id: u8, data: &[u8], out: &mut VecDeque<u8>) {
        let alert = if id == self.alert_id { 0x80 } else { 0 };
        let params: Vec<u8> = std::iter::once(alert).chain(data.iter().copied()).collect();
        out.extend(packet(id, inst::STATUS, &params));
    }

    fn respond(&mut self, bytes: &[u8], out: &mut VecDeque<u8>) {
        for &b in bytes {
            let Some(p) = self.rx.push(b) else { continue };
            let (id, instruction, params) = (p.id, p.instruction, p.params.to_vec());
            match instruction {
                inst::SYNC_READ => {
                    for &sid in &params[4..] {
                        if let Some(j) = self.ids.iter().position(|i| *i == sid) {
                            let (v, x) = self.present.lock().unwrap()[j];
                            let d: Vec<u8> =
                                v.to_le_bytes().into_iter().chain(x.to_le_bytes()).collect();
                            self.reply(sid, &d, out);
                        }
                    }
                }
                inst::SYNC_WRITE => {}
                // MX-64(2.0), model 311, firmware 44.
                inst::PING if self.ids.contains(&id) => self.reply(id, &[0x37, 0x01, 44], out),
                inst::READ if u16::from_le_bytes([params[0], params[1]]) == reg::HARDWARE_ERROR => {
                    let e = if id == self.alert_id {
                        self.hw_error
                    } else {
                        0
                    };
                    self.reply(id, &[e], out);
                }
                _ if self.ids.contains(&id) => self.reply(id, &[], out),
                _ => {}
            }
        }
    }
}

fn servos(present: Vec<(i32, i32)>, alert_id: u8, hw_error: u8) -> Responder {
    moving_servos(Arc::new(Mutex::new(present)), alert_id, hw_error)
}

/// As [`servos`], reading (velocity, position) from `present`, which the test may change.
fn moving_servos(present: Arc<Mutex<Vec<(i32, i32)>>>, alert_id: u8, hw_error: u8) -> Responder {
    let mut s = Servos {
        ids: vec![1, 2],
        present,
        alert_id,
        hw_error,
        rx: dxl::Decoder::new(),
    };
    Box::new(move |b: &[u8], out: &mut VecDeque<u8>| s.respond(b, out))
}

fn armed(rotors: &[f64], motors: &[f64]) -> ActuatorCommand {
    let mut c = ActuatorCommand {
        armed: true,
        ..ActuatorCommand::default()
    };
    c.rotor_speed[..rotors.len()].copy_from_slice(rotors);
    c.motor[..motors.len()].copy_from_slice(motors);
    c
}

fn post(outbox: &Mutex<Outbox>, cmd: ActuatorCommand) {
    let mut o = outbox.lock().unwrap();
    o.cmd = cmd;
    o.vtol_seq += 1;
    o.arm_seq += 1;
}

/// A serial link's loop side over `slots` (no thread, no port), its clock started.
fn loop_side(v: &Vehicle, slots: &Arc<Mutex<IoSlots>>) -> SerialLink {
    let mut l = SerialLink::from_slots(
        v,
        slots.clone(),
        Arc::new(Mutex::new(Outbox::default())),
        Arc::new(AtomicBool::new(false)),
        Arc::new(EstimatorCell::default()),
    );
    l.advance_to(0.0);
    l
}

/// A cycle is a Sync Write of Goal Velocity (address 104, 4 bytes per servo, in 0.229 rpm
/// through each joint's direction) then a Sync Read of Present Velocity + Position.
#[test]
fn servo_commands_go_out_as_one_sync_write_then_a_sync_read() {
    let cal = vec![
        JointCalibration::default(),
        JointCalibration {
            zero_ticks: 2048,
            direction: -1.0,
        },
    ];
    let v = paper();
    let bus = ArmBus::with_port(MemPort::new(servos(vec![(0, 0); 2], 0, 0)), &[1, 2]);
    let mut io = ArmIo::new(bus, v.transmissions(), cal, &servo_bounds(&v));
    let (slots, outbox) = (
        Mutex::new(IoSlots::default()),
        Mutex::new(Outbox::default()),
    );
    post(&outbox, armed(&[], &[1.0, 0.5]));
    assert!(io.take_command(&outbox));
    io.cycle(&slots).unwrap();
    // 1.0 rad/s = 41.70 units → 42; 0.5 rad/s reversed = −20.85 → −21.
    let unit = dxl::VELOCITY_UNIT;
    assert_eq!(((1.0 / unit).round(), (-0.5 / unit).round()), (42.0, -21.0));
    let mut write = vec![104, 0, 4, 0, 1];
    write.extend(42i32.to_le_bytes());
    write.push(2);
    write.extend((-21i32).to_le_bytes());
    let mut expect = packet(dxl::BROADCAST, inst::SYNC_WRITE, &write);
    expect.extend(packet(
        dxl::BROADCAST,
        inst::SYNC_READ,
        &[128, 0, 8, 0, 1, 2],
    ));
    assert_eq!(io.bus_mut().port_mut().written, expect);
    // Disarmed: zero velocity to both.
    io.bus_mut().port_mut().written.clear();
    post(&outbox, ActuatorCommand::default());
    assert!(io.take_command(&outbox) && !io.take_command(&outbox));
    io.cycle(&slots).unwrap();
    let zero = packet(
        dxl::BROADCAST,
        inst::SYNC_WRITE,
        &[104, 0, 4, 0, 1, 0, 0, 0, 0, 2, 0, 0, 0, 0],
    );
    assert_eq!(io.bus_mut().port_mut().written[..zero.len()], zero[..]);
}

/// Raw readings become relative joint angles through the calibration and the belt:
/// φ = direction (ticks − zero) · unit, θ1 = φ1, θ2 = φ2 − θ1 (CONVENTIONS §1).
#[test]
fn servo_readings_become_relative_joint_angles_on_the_loop_side() {
    let v = paper();
    let cal = vec![
        JointCalibration {
            zero_ticks: 1000,
            direction: 1.0,
        },
        JointCalibration {
            zero_ticks: 3000,
            direction: -1.0,
        },
    ];
    // φ1 = +200 ticks, φ2 = −(2900 − 3000) = +100 ticks; velocities 10 and −4 units.
    let present = vec![(10, 1200), (4, 2900)];
    let bus = ArmBus::with_port(MemPort::new(servos(present, 0, 0)), &[1, 2]);
    let mut io = ArmIo::new(bus, v.transmissions(), cal, &servo_bounds(&v));
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let outbox = Mutex::new(Outbox::default());
    let mut link = loop_side(&v, &slots);
    let mut m = LinkMeasurement::default();
    assert!(!link.receive(&mut m), "nothing heard yet");
    post(&outbox, ActuatorCommand::default());
    io.take_command(&outbox);
    io.cycle(&slots).unwrap();
    assert!(link.receive(&mut m));
    let (p, u) = (dxl::POSITION_UNIT, dxl::VELOCITY_UNIT);
    let expect = [200.0 * p, 100.0 * p - 200.0 * p];
    let rates = [10.0 * u, -4.0 * u - 10.0 * u];
    for k in 0..2 {
        assert!((m.theta[k] - expect[k]).abs() < 1e-12, "θ{}", k + 1);
        assert!((m.dtheta[k] - rates[k]).abs() < 1e-12, "θ̇{}", k + 1);
    }
    assert_eq!(link.arm_health().frames, 2, "two status packets");
    assert!(link.arm_health().last_rx > -1.0 && !link.arm_health().lost);
}

/// Connect: `?` first, the board's reply matched, then the periods as LAAS sends them
/// (`b`, `m`, `i`, `c`, each 1e6 / rate µs, the magnetometer off), then the gravity check.
#[test]
fn connect_identifies_the_board_then_sends_the_periods() {
    let v = paper_slow_imu();
    let h = connected(
        &v,
        board_port("mkfl", None, BoardFaults::default(), [0.0, 0.0, -9.81]),
    )
    .unwrap();
    assert_eq!(
        (h.identified.device, h.identified.revision),
        (Device::Mkfl, 1.8)
    );
    let m = host_messages(&h.port.written);
    assert_eq!(m[0], b"?");
    let periods: Vec<(Stream, u32)> = m[1..5]
        .iter()
        .map(|x| match parse_host(x) {
            Ok(HostMsg::Period(s, us)) => (s, us),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        periods,
        [
            (Stream::Battery, 1_000_000),
            (Stream::Motor, 10_000),
            (Stream::Imu, 5_000),
            (Stream::Mag, 0)
        ]
    );
}

/// The refusals, each naming what to fix: an unknown device, a revision too old, another
/// device than the file's, a board upside down for its calibration, a line too slow.
#[test]
fn connect_refuses_what_is_not_the_files_board() {
    let v = paper_slow_imu();
    let up = [0.0, 0.0, -9.81];
    let e = connected(
        &v,
        board_port("mkfl", Some("hello"), BoardFaults::default(), up),
    )
    .err();
    assert!(
        matches!(&e, Some(ConnectError::Device { error: IdentError::Unknown(s), .. }) if s == "hello"),
        "{e:?}"
    );
    let e = connected(
        &v,
        board_port("mkfl", Some("mkfl1.7"), BoardFaults::default(), up),
    )
    .err();
    assert!(
        matches!(
            &e,
            Some(ConnectError::Device {
                error: IdentError::TooOld { .. },
                ..
            })
        ),
        "{e:?}"
    );
    assert!(e.unwrap().to_string().contains("1.8 or newer"));
    let e = connected(&v, board_port("flymu", None, BoardFaults::default(), up)).err();
    assert!(
        matches!(
            &e,
            Some(ConnectError::OtherDevice {
                board: Device::Flymu,
                file: Device::Mkfl,
                ..
            })
        ),
        "{e:?}"
    );
    let e = connected(
        &v,
        board_port("mkfl", None, BoardFaults::default(), [0.0, 0.0, 9.81]),
    )
    .err();
    assert!(matches!(&e, Some(ConnectError::Gravity { .. })), "{e:?}");
    assert!(e.as_ref().unwrap().is_bad_input() && e.unwrap().to_string().contains("fix:"));
    // 1 kHz of IMU does not fit 115200 baud: refused with the numbers, before any byte.
    let mut s = Tk3Setup::from_vehicle(&paper(), 500.0);
    s.baud = 115_200;
    let e = crate::link::tk3::connect::line_budget("mem", &s)
        .unwrap_err()
        .to_string();
    assert!(e.contains("carries 11520") && e.contains("bytes/s"), "{e}");
    s.baud = 0;
    assert!(
        crate::link::tk3::connect::line_budget("mem", &s).is_ok(),
        "a USB CDC port is not checked"
    );
}

/// The ICRA-era board (`mkfl1.7`) on its two in-memory ports, sharing one HIL board: the main
/// port's responder and the second port's, each draining its own port's output.
fn icra_ports(acc: [f64; 3]) -> (MemPort<Responder>, MemPort<Responder>, Arc<Mutex<Tk3Board>>) {
    let board = Arc::new(Mutex::new(Tk3Board::new(
        BoardIdentity::from_name("mkfl1.7").unwrap(),
        4,
        BoardFaults {
            imu_rate_factor: 1.0,
            ..Default::default()
        },
    )));
    let t0 = std::time::Instant::now();
    let port = |aux: bool| {
        let board = board.clone();
        MemPort::new(Box::new(move |b: &[u8], out: &mut VecDeque<u8>| {
            let now = t0.elapsed().as_secs_f64();
            respond(&mut board.lock().unwrap(), aux, b, now, acc, out)
        }) as Responder)
    };
    (port(false), port(true), board)
}

/// The ICRA-era board connects as LAAS's 2016 host connected it (Release 1.5): `?` on each
/// port, the motor and battery periods on the second port and the IMU's on the main one (the
/// board refuses either on the wrong port, so no refusal means each went where it belongs),
/// the gravity check on the main port's IMU; then every motor's `M` and the battery arrive
/// through the second port, and `w` goes out on the main one. Without the second port the
/// connection is refused, naming the fix.
#[test]
fn the_icra_board_connects_on_two_ports() {
    let v = Vehicle::from_toml(&PAPER.replace("imu_hz = 1000.0", "imu_hz = 200.0").replace(
        "device = \"mkfl\"",
        "device = \"mkfl\"\naux_port = \"/dev/ttyUSB1\"",
    ))
    .unwrap();
    let setup = Tk3Setup::from_vehicle(&v, 500.0);
    assert!(setup.icra && (setup.min_revision - 1.7).abs() < 1e-12);
    let (main, aux, board) = icra_ports([0.0, 0.0, -9.81]);
    let mut h = Host::connect_with_aux(main, "mem", Some((aux, "mem-aux")), setup.clone())
        .expect("the ICRA board connects");
    assert_eq!(h.identified.device, Device::Mkfl);
    assert!((h.identified.revision - 1.7).abs() < 1e-9);
    assert_eq!(
        board.lock().unwrap().counts.refused,
        0,
        "a message on the wrong port"
    );
    let (mut motors, mut battery, mut imu) = ([0u32; 4], 0u32, 0u32);
    let t0 = std::time::Instant::now();
    while t0.elapsed().as_secs_f64() < 0.5 {
        h.poll(|r, _, _| match r {
            Reading::Motor { index } => motors[*index] += 1,
            Reading::Battery { .. } => battery += 1,
            Reading::Imu { .. } => imu += 1,
            _ => {}
        })
        .unwrap();
        std::thread::sleep(std::time::Duration::from_micros(500));
    }
    assert!(motors.iter().all(|&n| n >= 10), "M per motor: {motors:?}");
    // The battery at 1 Hz: its first `B` answers the period at once, during the connection.
    assert!(
        (battery >= 1 || h.inbound.battery_volts.is_some()) && imu >= 20,
        "B {battery}, I {imu}"
    );
    // What each port carried: the periods split, `?` on both.
    let aux_sent = host_messages(&h.aux.as_ref().unwrap().port.written);
    let main_sent = host_messages(&h.port.written);
    let types = |v: &[Vec<u8>]| v.iter().map(|m| m[0]).collect::<Vec<u8>>();
    assert_eq!(types(&aux_sent), b"?bm");
    assert!(
        types(&main_sent).starts_with(b"?ic"),
        "{:?}",
        types(&main_sent)
    );
    h.velocity(&[60.0; 4]);
    assert_eq!(host_messages(&h.port.written).last().unwrap()[0], b'w');
    assert_eq!(
        host_messages(&h.aux.as_ref().unwrap().port.written).len(),
        3
    );
    // No second port: refused before any byte.
    let (main, _, _) = icra_ports([0.0, 0.0, -9.81]);
    let e = Host::connect_with_aux(main, "mem", None, setup).err();
    assert!(matches!(e, Some(ConnectError::NoAuxPort { .. })), "{e:?}");
    assert!(e.unwrap().to_string().contains("aux_port"));
}

/// The start, the servo and the stop over the HIL's board: `g<id>` to each motor until all
/// spin with the streams at rate; then one `w` word per motor in Hz, signed by the file's
/// reversed list; a non-finite command holds the last words; the disarm sends the slowest
/// word in all 8 slots, then `x`, and waits until nothing spins.
#[test]
fn start_servo_and_stop_as_laas_does() {
    let v = Vehicle::from_toml(
        &PAPER
            .replace("imu_hz = 1000.0", "imu_hz = 200.0")
            .replace("ramp_s = 3.0", "ramp_s = 0.5"),
    )
    .unwrap();
    let h = connected(
        &v,
        board_port("mkfl", None, BoardFaults::default(), [0.0, 0.0, -9.81]),
    )
    .unwrap();
    let (slots, outbox) = (
        Mutex::new(IoSlots::default()),
        Mutex::new(Outbox::default()),
    );
    let mut io = VtolIo::new(h, None);
    io.host.port.written.clear();
    outbox.lock().unwrap().start_seq += 1;
    let words = |written: &[u8]| -> Vec<Vec<i16>> {
        host_messages(written)
            .iter()
            .filter_map(|x| match parse_host(x) {
                Ok(HostMsg::Velocity(w)) => Some(w.iter().collect()),
                _ => None,
            })
            .collect()
    };
    // Every motor spins first (no `w` yet), then the spin-up ramp.
    assert!(turn_until(&mut io, &slots, &outbox, 10.0, |s| s.vtol.state
        == MotorsState::Ramping));
    let ramp_began = std::time::Instant::now();
    let started = std::mem::take(&mut io.host.port.written);
    let m = host_messages(&started);
    for id in 1..=4u8 {
        assert!(m.iter().any(|x| x[..] == [b'g', id]), "g{id} sent");
    }
    // The ramp's first `w`, at the slowest speed, goes out as the last motor spins.
    let first = words(&started);
    assert_eq!(first.len(), 1, "{first:?}");
    assert_eq!(first[0][0], velocity_word(SLOWEST_HZ));
    assert!(turn_until(&mut io, &slots, &outbox, 5.0, |s| s.vtol.state
        == MotorsState::Running));
    // The ramp takes its `ramp_s` (a stall only lengthens it) ...
    assert!(ramp_began.elapsed().as_secs_f64() >= 0.45);
    // ... from the slowest speed to ground idle (0.2 N a rotor), never slowing, each rotor in
    // its own direction.
    let ramp = words(&std::mem::take(&mut io.host.port.written));
    assert!(ramp.len() >= 2, "{} ramp frames", ramp.len());
    let speed = |w: i16| 5e5 / f64::from(w).abs();
    let idle = io.host.setup.ramp_hz(f64::INFINITY);
    let idle_expected = v.rotors.speed_for_thrust(0.2) / std::f64::consts::TAU;
    assert!(
        (idle - idle_expected).abs() < 1e-9 && idle > SLOWEST_HZ + 1.0,
        "idle {idle} Hz"
    );
    assert!(speed(ramp[0][0]) < SLOWEST_HZ + 0.3 * (idle - SLOWEST_HZ));
    assert_eq!(ramp.last().unwrap()[0], velocity_word(idle));
    for pair in ramp.windows(2) {
        assert!(speed(pair[1][0]) >= speed(pair[0][0]) - 1e-9);
        assert_eq!(pair[1][0].signum(), 1);
        assert_eq!(pair[1][1].signum(), -1);
    }
    let hz = std::f64::consts::TAU * 60.0;
    post(&outbox, armed(&[hz; 4], &[]));
    io.poll(&slots, &outbox).unwrap();
    assert_eq!(
        words(&io.host.port.written),
        vec![vec![8333, -8333, 8333, -8333]]
    );
    io.host.port.written.clear();
    post(&outbox, armed(&[f64::NAN, hz, hz, hz], &[]));
    io.poll(&slots, &outbox).unwrap();
    assert_eq!(
        words(&io.host.port.written),
        vec![vec![8333, -8333, 8333, -8333]]
    );
    assert_eq!(slots.lock().unwrap().vtol.nonfinite_commands, 1);
    // The measurement: every rotor at +60 Hz in its own direction, the battery.
    assert!(turn_until(&mut io, &slots, &outbox, 2.0, |s| {
        s.meas.rotor_speed[..4].iter().all(|w| (w - hz).abs() < 1.0)
    }));
    let mut link = loop_side(&v, &Arc::new(Mutex::new(*slots.lock().unwrap())));
    let mut meas = LinkMeasurement::default();
    assert!(link.receive(&mut meas));
    assert!((meas.battery_voltage - 15.5).abs() < 1e-9);
    io.host.port.written.clear();
    post(&outbox, ActuatorCommand::default());
    assert!(turn_until(&mut io, &slots, &outbox, 5.0, |s| s.vtol.state
        == MotorsState::Idle));
    let m = host_messages(&io.host.port.written);
    assert_eq!(m[0], Message::words(b'w', &[32767; 8]).unwrap().as_bytes());
    assert_eq!(m[1], b"x");
    assert!(!io.host.any_spinning());
}

/// A motor that raises emergency after its `g` fails the start, naming it; every motor is sent
/// `x`.
#[test]
fn a_motor_in_emergency_fails_the_start_naming_it() {
    let v = paper_slow_imu();
    let faults = BoardFaults {
        fail_motor: 3,
        ..Default::default()
    };
    let h = connected(&v, board_port("mkfl", None, faults, [0.0, 0.0, -9.81])).unwrap();
    let (slots, outbox) = (
        Mutex::new(IoSlots::default()),
        Mutex::new(Outbox::default()),
    );
    let mut io = VtolIo::new(h, None);
    outbox.lock().unwrap().start_seq += 1;
    assert!(turn_until(&mut io, &slots, &outbox, 10.0, |s| matches!(
        s.vtol.state,
        MotorsState::Failed(_)
    )));
    let state = slots.lock().unwrap().vtol.state;
    assert_eq!(
        state,
        MotorsState::Failed(StartFailure::Emergency { rotor: 3, id: 3 })
    );
    assert!(host_messages(&io.host.port.written)
        .iter()
        .any(|m| m == b"x"));
    assert!(StartFailure::Emergency { rotor: 3, id: 3 }
        .to_string()
        .contains("rotor 3"));
}

/// With the HIL, the ground truth and the stand-in pose come from its side channel: they reach
/// the loop's state and truth.
#[test]
fn the_truth_side_channel_reaches_the_state_and_the_truth() {
    let v = paper();
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let mut link = loop_side(&v, &slots);
    let mut server = crate::link::truth::TruthServer::bind().unwrap();
    link.truth_client = Some(TruthClient::start(server.addr).unwrap());
    link.state_from_truth = true;
    let mut f = TruthFrame {
        links: 2,
        arms: 1,
        pose_valid: true,
        pose_p0: [0.5, -0.25, -1.0],
        pose_omega: [0.0, 0.2, 0.0],
        ..Default::default()
    };
    f.theta[..2].copy_from_slice(&[0.25, -0.5]);
    f.link_ends[1] = [0.2, 0.0, -0.5];
    f.attachments[0] = [0.0, 0.06];
    let mut b = BaseState::default();
    let t0 = std::time::Instant::now();
    while !link.latest(&mut b) && t0.elapsed().as_secs() < 5 {
        server.step(t0.elapsed().as_secs_f64(), &f);
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    assert!((b.p0_in_world - nalgebra::Vector3::new(0.5, -0.25, -1.0)).norm() < 1e-12);
    assert!((b.omega_in_body.y - 0.2).abs() < 1e-12 && b.stamp > -1.0);
    let t = link.truth().expect("the HIL's truth");
    assert_eq!((t.theta[0], t.theta[1]), (0.25, -0.5));
    assert!((t.link_ends[1] - nalgebra::Vector3::new(0.2, 0.0, -0.5)).norm() < 1e-12);
    assert!((link.attachment(0)[1] - 0.06).abs() < 1e-12);
    assert_eq!(link.attachment(3), [0.0, 0.0], "arms the HIL did not send");
}

/// Corrupted bytes (as `hil --corrupt 0.01` sends): tk3 has no checksum, so what it catches is
/// what the message layer and the plausibility checks catch. Nothing panics, every message is
/// taken or dropped by a counted cause, and the good ones keep arriving.
#[test]
fn a_corrupted_stream_is_counted_by_cause_and_never_panics() {
    let v = paper();
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let outbox = Mutex::new(Outbox::default());
    let host = Host::assume(
        MemPort::new(silent()),
        "mem",
        Tk3Setup::from_vehicle(&v, 500.0),
        Identified {
            device: Device::Mkfl,
            revision: 1.8,
        },
    );
    let mut io = VtolIo::new(host, None);
    let mut link = loop_side(&v, &slots);
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let mut wire = [0u8; crate::link::tk3::codec::MAX_WIRE];
    for k in 0..5000u32 {
        let m = Message::motor(&crate::link::tk3::codec::MotorRaw {
            seq: (k / 4) as u8,
            state: 0x20 | (k % 4 + 1) as u8,
            period: 5000,
            throttle: 100,
            current_ma: 500,
        });
        let n = m.frame(&mut wire);
        for b in wire[..n].iter_mut() {
            if next() % 100 == 0 {
                *b ^= 1 << (next() % 8);
            }
        }
        io.host.port.incoming.extend(&wire[..n]);
        io.poll(&slots, &outbox).unwrap();
    }
    let s = slots.lock().unwrap().vtol;
    let c = s.counts;
    assert_eq!(
        c.taken + c.unknown_type + c.wrong_length + c.duplicate + c.implausible + c.unexpected,
        s.frames.messages
    );
    assert!(
        c.taken > 3500 && c.wrong_length + c.implausible + c.unknown_type > 0,
        "{c:?}"
    );
    let mut m = LinkMeasurement::default();
    assert!(link.receive(&mut m));
    assert!(link.vtol_health().errors > 0 && !link.vtol_health().lost);
}

/// A servo in alert: the alert bit in its status makes the bus read Hardware Error Status,
/// and the flight's events name the error.
#[test]
fn servo_alerts_are_read_and_named() {
    let v = paper();
    let bus = ArmBus::with_port(MemPort::new(servos(vec![(0, 2048); 2], 2, 0x20)), &[1, 2]);
    let mut io = ArmIo::new(
        bus,
        v.transmissions(),
        vec![JointCalibration::default(); 2],
        &servo_bounds(&v),
    );
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let outbox = Mutex::new(Outbox::default());
    let mut link = loop_side(&v, &slots);
    io.take_command(&outbox);
    io.cycle(&slots).unwrap();
    let mut m = LinkMeasurement::default();
    link.receive(&mut m);
    let events = link.events();
    assert_eq!(
        events[0], "servo of joint 2: hardware alert: overload",
        "{events:?}"
    );
    assert!(events.iter().all(|e| !e.contains("joint 1")));
}

/// Setting a servo up that is in alert fails, naming the servo, the step and the error.
#[test]
fn servo_setup_refuses_a_servo_in_alert() {
    let port = MemPort::new(servos(vec![(0, 0); 2], 2, 0x24));
    let e = ArmBus::set_up(port, "mem", &[1, 2], &[6.6, 5.8])
        .err()
        .expect("refused");
    assert_eq!(
        e.to_string(),
        "mem: servo 2 ping: hardware alert: overheating, overload"
    );
    // Healthy servos: every step answered, the velocity limit written in raw units.
    let bus = ArmBus::set_up(
        MemPort::new(servos(vec![(0, 0); 2], 0, 0)),
        "mem",
        &[1, 2],
        &[6.6, 5.8],
    )
    .expect("set up");
    let limit = (6.6 / dxl::VELOCITY_UNIT).round() as i32;
    let mut write = reg::VELOCITY_LIMIT.to_le_bytes().to_vec();
    write.extend(limit.to_le_bytes());
    let expect = packet(1, inst::WRITE, &write);
    let w = &bus.port().written;
    assert!(
        w.windows(expect.len()).any(|x| x == expect),
        "velocity limit {limit} written"
    );
}

/// A port that goes away is a lost link on the loop's side, on either bus.
#[test]
fn a_port_that_goes_away_is_a_lost_link() {
    let v = paper();
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let outbox = Mutex::new(Outbox::default());
    let link_health = |slots: &Arc<Mutex<IoSlots>>| {
        let mut l = loop_side(&v, slots);
        let mut m = LinkMeasurement::default();
        l.receive(&mut m);
        (l.vtol_health().lost, l.arm_health().lost)
    };
    let host = Host::assume(
        MemPort::new(silent()),
        "mem",
        Tk3Setup::from_vehicle(&v, 500.0),
        Identified {
            device: Device::Mkfl,
            revision: 1.8,
        },
    );
    let mut vtol = VtolIo::new(host, None);
    vtol.poll(&slots, &outbox).unwrap();
    assert_eq!(link_health(&slots), (false, false), "silence is not a loss");
    vtol.host.port.gone = true;
    assert_eq!(vtol.poll(&slots, &outbox), Err(PortGone));
    assert_eq!(link_health(&slots), (true, false));
    let mut port = MemPort::new(servos(vec![(0, 0); 2], 0, 0));
    port.gone = true;
    let mut arm = ArmIo::new(
        ArmBus::with_port(port, &[1, 2]),
        v.transmissions(),
        vec![JointCalibration::default(); 2],
        &servo_bounds(&v),
    );
    assert_eq!(arm.cycle(&slots), Err(PortGone));
    assert_eq!(link_health(&slots), (true, true));
}

/// The arm thread may read the outbox a tick late. Between arm ticks (250 Hz of 500) the loop's
/// command has zeros for the servos; they must never overwrite the arm tick's command, or the
/// servos are sent a zero velocity while armed (seen: 15–50 of 7,600 arm cycles per HIL flight).
#[test]
fn a_vtol_tick_never_overwrites_the_servos_command_regression() {
    let v = paper();
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let outbox = Arc::new(Mutex::new(Outbox::default()));
    let mut l = SerialLink::from_slots(
        &v,
        slots,
        outbox.clone(),
        Arc::new(AtomicBool::new(false)),
        Arc::new(EstimatorCell::default()),
    );
    let arm_tick = |motor: [f64; 2]| {
        let mut c = ActuatorCommand {
            armed: true,
            arm_due: true,
            ..ActuatorCommand::default()
        };
        c.motor[..2].copy_from_slice(&motor);
        c
    };
    let vtol_tick = ActuatorCommand {
        armed: true,
        arm_due: false,
        ..ActuatorCommand::default()
    };
    l.send(&arm_tick([1.5, -0.5]));
    l.send(&vtol_tick);
    {
        let o = outbox.lock().unwrap();
        assert_eq!(&o.cmd.motor[..2], &[1.5, -0.5]);
        assert_eq!((o.vtol_seq, o.arm_seq), (2, 1));
    }
    // The outbox busy on an arm tick: the command waits, and the next (VTOL) tick delivers it.
    {
        let _held = outbox.lock().unwrap();
        l.send(&arm_tick([0.7, 0.2]));
    }
    l.send(&vtol_tick);
    let o = outbox.lock().unwrap();
    assert_eq!(&o.cmd.motor[..2], &[0.7, 0.2]);
    assert_eq!((o.vtol_seq, o.arm_seq), (3, 2));
    drop(o);
    // A disarm always reaches the servos.
    l.send(&ActuatorCommand::default());
    let o = outbox.lock().unwrap();
    assert_eq!(&o.cmd.motor[..2], &[0.0, 0.0]);
    assert_eq!(o.arm_seq, 3);
}

/// The paper's servos' bounds: joint 1 direct (±110°), joint 2 on the belt (φ2 = θ1 + θ2, so
/// ±260°), each widened by a turn; speed limits 6.6 and 5.8 rad/s.
#[test]
fn servo_bounds_follow_the_joint_limits_through_the_belt() {
    let b = servo_bounds(&paper());
    let deg = |d: f64| d.to_radians();
    let turn = std::f64::consts::TAU;
    assert_eq!(b.len(), 2);
    assert!((b[0].phi_max - (deg(110.0) + turn)).abs() < 1e-12, "{b:?}");
    assert!((b[0].phi_min + deg(110.0) + turn).abs() < 1e-12);
    assert!((b[1].phi_max - (deg(260.0) + turn)).abs() < 1e-12);
    assert!((b[1].phi_min + deg(260.0) + turn).abs() < 1e-12);
    assert_eq!((b[0].velocity_limit, b[1].velocity_limit), (6.6, 5.8));
}

/// The read check's arithmetic at its edges, with explicit instants: `i32::MIN`/`MAX` ticks are
/// out of range (never wrapped into range), a wrap from `i32::MAX` to `i32::MIN` is no small
/// move, a jump keeps the last accepted reading as the reference, and a move that takes its
/// time is accepted.
#[test]
fn the_read_check_refuses_extremes_wraps_and_jumps() {
    use super::arm_bus::{ReadCheck, Refusal};
    use std::time::Duration;
    let v = paper();
    let cal = [JointCalibration::default(); 2];
    let mut check = ReadCheck::new(&servo_bounds(&v));
    let t0 = Instant::now();
    let ms = |m: u64| t0 + Duration::from_millis(m);
    let reading = |p1: i32, p2: i32| ArmReading {
        position: {
            let mut p = [0; MAX_LINKS];
            p[..2].copy_from_slice(&[p1, p2]);
            p
        },
        ..ArmReading::default()
    };
    // Extremes: out of range, counted per joint, and never a reference.
    for (p1, p2) in [(i32::MIN, 2048), (2048, i32::MAX), (i32::MAX, i32::MIN)] {
        assert_eq!(
            check.check(&reading(p1, p2), &cal, 2, ms(0), ms(1)),
            Err(Refusal::OutOfRange)
        );
    }
    assert_eq!(check.counts.out_of_range, 4);
    // With zero_ticks at the extremes, the difference does not wrap either.
    let far = [JointCalibration {
        zero_ticks: i32::MAX,
        direction: 1.0,
    }; 2];
    assert_eq!(
        check.check(&reading(i32::MIN, i32::MIN), &far, 2, ms(0), ms(1)),
        Err(Refusal::OutOfRange)
    );
    assert_eq!(check.counts.out_of_range, 6);
    // A first reading in range is the reference.
    assert_eq!(
        check.check(&reading(2148, 1998), &cal, 2, ms(0), ms(1)),
        Ok(())
    );
    // 4 ms later: 17 ticks at 6.6 rad/s; twice that plus 8 may pass, a turn may not.
    assert_eq!(
        check.check(&reading(2170, 1998), &cal, 2, ms(4), ms(5)),
        Ok(())
    );
    assert_eq!(
        check.check(&reading(2170 + 4096, 1998), &cal, 2, ms(8), ms(9)),
        Err(Refusal::ImpossibleJump)
    );
    assert_eq!(check.counts.impossible_jumps, 1);
    // The reference stayed at 2170 (sent at 4 ms): back near it is fine.
    assert_eq!(
        check.check(&reading(2180, 2000), &cal, 2, ms(12), ms(13)),
        Ok(())
    );
    // A turn is possible in 0.5 s (2 × 6.6 rad/s × 0.5 s = 6.6 rad > 2π).
    assert_eq!(
        check.check(&reading(2180 + 4096, 2000), &cal, 2, ms(500), ms(513)),
        Ok(())
    );
    assert_eq!(
        (check.counts.out_of_range, check.counts.impossible_jumps),
        (6, 1)
    );
    // A Present Velocity far beyond the limit is out of range too.
    let mut r = reading(2180 + 4096, 2000);
    r.velocity[1] = 100_000;
    assert_eq!(
        check.check(&r, &cal, 2, ms(520), ms(521)),
        Err(Refusal::OutOfRange)
    );
}

/// A status packet with a valid CRC but an impossible position (a bit flipped before the CRC
/// was computed: a servo's own fault, or a forged packet) is rejected and counted: the joint
/// keeps its last value, the sample is stale as an unanswered read would be, and the link's
/// events say how many were rejected.
#[test]
fn an_impossible_position_in_a_valid_packet_is_rejected_and_counted() {
    let v = paper();
    let present = Arc::new(Mutex::new(vec![(0, 2048 + 100), (0, 2048 - 50)]));
    let bus = ArmBus::with_port(MemPort::new(moving_servos(present.clone(), 0, 0)), &[1, 2]);
    let mut io = ArmIo::new(
        bus,
        v.transmissions(),
        vec![JointCalibration::default(); 2],
        &servo_bounds(&v),
    );
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let outbox = Mutex::new(Outbox::default());
    let mut link = loop_side(&v, &slots);
    let mut m = LinkMeasurement::default();
    io.take_command(&outbox);
    io.cycle(&slots).unwrap();
    assert!(link.receive(&mut m));
    let (theta, heard) = (m.theta, link.arm_health().last_rx);
    let p = dxl::POSITION_UNIT;
    assert!((theta[0] - 100.0 * p).abs() < 1e-12 && (theta[1] + 150.0 * p).abs() < 1e-12);

    // Servo 2's position with bit 20 flipped: 2^20 ticks (256 turns) in a few microseconds.
    present.lock().unwrap()[1].1 = (2048 - 50) ^ (1 << 20);
    io.cycle(&slots).unwrap();
    assert!(link.receive(&mut m));
    assert_eq!(
        link.arm_health().frames,
        4,
        "both packets decoded (valid CRC)"
    );
    assert_eq!(&m.theta[..2], &theta[..2], "the last accepted angles stay");
    assert_eq!(
        link.arm_health().last_rx,
        heard,
        "stale, as an unanswered read"
    );
    let checks = link.arm_checks();
    // 2^20 ticks beyond the zero is also far outside joint 2's range.
    assert_eq!((checks.out_of_range, checks.impossible_jumps), (1, 0));

    // Within the range (φ2 = 4950 ticks, 435°) but 5000 ticks from the last reading, which
    // at 2 × 5.8 rad/s takes 0.66 s, not the microseconds between these cycles: impossible.
    present.lock().unwrap()[1].1 = 2048 - 50 + 5000;
    io.cycle(&slots).unwrap();
    assert!(link.receive(&mut m));
    assert_eq!(&m.theta[..2], &theta[..2]);
    assert_eq!(link.arm_health().last_rx, heard);
    assert_eq!(link.arm_checks().impossible_jumps, 1);
    let events = link.events();
    assert!(
        events.contains(&"arm reads rejected: 1 out of range, 1 impossible jumps; arm goals: 0 refused (not a number or beyond the register), 0 held at the velocity limit".to_string()),
        "{events:?}"
    );

    // Back where it was (plus a tick): accepted, fresh again.
    present.lock().unwrap()[1].1 = 2048 - 49;
    io.cycle(&slots).unwrap();
    assert!(link.receive(&mut m));
    assert!(
        (m.theta[1] + 149.0 * p).abs() < 1e-12,
        "θ2 = φ2 − θ1 = (−49 − 100) ticks"
    );
    assert!(link.arm_health().last_rx > heard);
}

/// Goals are checked before they go out: one that does not fit the 4-byte register (NaN,
/// infinite, beyond `i32`) is refused (that servo gets 0), one beyond the servo's Velocity Limit
/// is sent as the limit; both are counted. Never a wrap or a silent saturation.
#[test]
fn goals_that_do_not_fit_are_refused_or_held_at_the_limit_and_counted() {
    let v = paper();
    let bus = ArmBus::with_port(MemPort::new(servos(vec![(0, 2048); 2], 0, 0)), &[1, 2]);
    let mut io = ArmIo::new(
        bus,
        v.transmissions(),
        vec![JointCalibration::default(); 2],
        &servo_bounds(&v),
    );
    let (slots, outbox) = (
        Mutex::new(IoSlots::default()),
        Mutex::new(Outbox::default()),
    );
    let limit2 = dxl::velocity_to_register(5.8).unwrap();
    let limit1 = dxl::velocity_to_register(6.6).unwrap();
    assert_eq!((limit1, limit2), (275, 242));
    let sync_write = |g1: i32, g2: i32| {
        let mut w = vec![104, 0, 4, 0, 1];
        w.extend(g1.to_le_bytes());
        w.push(2);
        w.extend(g2.to_le_bytes());
        packet(dxl::BROADCAST, inst::SYNC_WRITE, &w)
    };
    for (motors, expect, refused, limited) in [
        ([f64::NAN, -100.0], (0, -limit2), 1, 1),
        ([f64::INFINITY, 3e9 * dxl::VELOCITY_UNIT], (0, 0), 3, 1),
        (
            [7.0, 4.0],
            (limit1, dxl::velocity_to_register(4.0).unwrap()),
            3,
            2,
        ),
    ] {
        post(&outbox, armed(&[], &motors));
        assert!(io.take_command(&outbox));
        io.bus_mut().port_mut().written.clear();
        io.cycle(&slots).unwrap();
        let w = sync_write(expect.0, expect.1);
        assert_eq!(
            &io.bus_mut().port_mut().written[..w.len()],
            &w[..],
            "{motors:?}"
        );
        let c = slots.lock().unwrap().arm_checks;
        assert_eq!(
            (c.goals_refused, c.goals_limited),
            (refused, limited),
            "{motors:?}"
        );
    }
}

/// Set-up refuses what the bus cannot hold: a velocity limit beyond the 4-byte register (or not
/// positive), and more servos than its buffers (MAX_LINKS).
#[test]
fn servo_setup_refuses_limits_and_counts_that_do_not_fit() {
    let healthy = || MemPort::new(servos(vec![(0, 0); 2], 0, 0));
    for bad in [1e300, f64::NAN, -1.0, 0.0] {
        let e = ArmBus::set_up(healthy(), "mem", &[1, 2], &[6.6, bad])
            .err()
            .expect("refused");
        assert!(
            e.to_string().starts_with("mem: servo 2 velocity limit: ")
                && e.to_string().contains("does not fit the register"),
            "{e}"
        );
    }
    let ids: Vec<u8> = (1..=MAX_LINKS as u8 + 1).collect();
    let e = ArmBus::set_up(healthy(), "mem", &ids, &vec![6.6; ids.len()])
        .err()
        .expect("refused");
    assert_eq!(
        e.to_string(),
        format!("mem: cannot open: 13 servos, the arm bus drives at most {MAX_LINKS}")
    );
}

/// The per-rotor and per-joint buffers are MAX_ROTORS and MAX_LINKS long: counts beyond them
/// (which a loaded vehicle never has) are cut to that size, never indexed past it.
#[test]
fn counts_beyond_the_buffers_are_cut_not_indexed_past() {
    let ids: Vec<u8> = (1..=40).collect();
    let mut bus = ArmBus::with_port(MemPort::new(silent()), &ids);
    let mut reading = ArmReading::default();
    // A goal slice shorter than the servos: the rest get 0; no servo answers.
    assert_eq!(bus.cycle(&[5], &mut reading), Ok(false));
    let mut write = vec![104, 0, 4, 0];
    for id in 1..=MAX_LINKS as u8 {
        write.push(id);
        write.extend((if id == 1 { 5i32 } else { 0 }).to_le_bytes());
    }
    let expect = packet(dxl::BROADCAST, inst::SYNC_WRITE, &write);
    assert_eq!(&bus.port().written[..expect.len()], &expect[..]);
}

/// Both buses refuse an FTDI latency timer above 1 ms, with the one-line fix; a port without
/// one (a pseudo-terminal, a CDC board) and one at 1 ms pass.
#[test]
fn an_ftdi_latency_timer_above_1_ms_is_refused_on_either_bus() {
    let e = port::check_latency("/dev/ttyUSB3", Some(16), "the arm bus", "the 250 Hz cycle")
        .expect_err("16 ms is refused");
    let s = e.to_string();
    assert!(
        s.contains("/dev/ttyUSB3")
            && s.contains("16 ms")
            && s.contains("the arm bus")
            && s.contains("echo 1 | sudo tee /sys/bus/usb-serial/devices/ttyUSB3/latency_timer"),
        "{s}"
    );
    assert!(matches!(e, SerialError::Refused { .. }));
    assert!(port::check_latency("/dev/ttyUSB3", Some(1), "the arm bus", "x").is_ok());
    assert!(port::check_latency("/dev/pts/4", None, "the VTOL line", "500 Hz").is_ok());
}

/// A board with no IMU (`teensy`) cannot feed the station's UKF: the motion-capture chain is
/// refused before any port is opened, naming the reason and the fix.
#[test]
fn a_board_without_an_imu_cannot_fly_the_mocap_chain() {
    let v = Vehicle::from_toml(&PAPER.replace("device = \"mkfl\"", "device = \"teensy\"")).unwrap();
    let mocap = crate::link::natnet::ReceiverConfig {
        local: "127.0.0.1:0".parse().unwrap(),
        multicast: None,
        server: Some("127.0.0.1:1510".parse().unwrap()),
        body: crate::link::natnet::BodySelector::Id(1),
        axes: crate::link::natnet::Axes::YUp,
        default_latency: 0.0,
        plausibility: crate::link::natnet::Plausibility::default(),
    };
    let e = SerialLink::open_with_state(
        &v,
        "/nonexistent-vtol",
        "/nonexistent-arm",
        &[],
        Some(mocap),
        None,
    )
    .err()
    .expect("refused");
    let text = e.to_string();
    assert!(matches!(e, SerialError::Refused { .. }), "{text}");
    assert!(
        text.contains("has no IMU") && text.contains("fix:"),
        "{text}"
    );
}
