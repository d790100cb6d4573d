//! The serial link's protocol logic against in-memory ports: what goes on the wire for given
//! commands (byte-exact against the codecs), what the telemetry becomes on the loop's side,
//! alerts, and a lost port. No thread, no sleep: each test turns the I/O loops by hand.

use super::arm_bus::ArmBus;
use super::arm_io::ArmIo;
use super::port::mem::MemPort;
use super::slots::{IoSlots, Outbox};
use super::vtol_io::VtolIo;
use super::*;
use crate::link::dxl::{self, inst, reg};
use crate::link::vtol_proto::{self as vp, kind};
use crate::link::{
    ActuatorCommand, BaseState, Link, LinkMeasurement, Plant, StateSource, MAX_LINKS,
};
use std::collections::VecDeque;

const PAPER: &str = include_str!("../../../assets/vehicles/paper-2dof.toml");

fn paper() -> Vehicle {
    Vehicle::from_toml(PAPER).unwrap()
}

type Responder = Box<dyn FnMut(&[u8], &mut VecDeque<u8>) + Send>;

fn silent() -> Responder {
    Box::new(|_: &[u8], _: &mut VecDeque<u8>| {})
}

fn frame(k: u8, payload: &[u8]) -> Vec<u8> {
    let mut w = [0u8; vp::MAX_WIRE];
    let n = vp::encode(k, payload, &mut w).unwrap();
    w[..n].to_vec()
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

#[test]
fn vtol_asks_for_its_streams_without_the_pose_under_mocap() {
    let periods = |io: &mut VtolIo<MemPort<Responder>>| {
        io.request_streams();
        std::mem::take(&mut io.port_mut().written)
    };
    let mut own = VtolIo::new(MemPort::new(silent()), 4, None);
    let (tx, _rx) = crossbeam_channel::bounded(1);
    let mut mocap = VtolIo::new(MemPort::new(silent()), 4, Some(tx));
    let expect = |pose: u32| -> Vec<u8> {
        [
            frame(kind::IMU_PERIOD, &1000u32.to_be_bytes()),
            frame(kind::MOTOR_PERIOD, &2000u32.to_be_bytes()),
            frame(kind::BATTERY_PERIOD, &100_000u32.to_be_bytes()),
            frame(kind::POSE_PERIOD, &pose.to_be_bytes()),
            frame(kind::TRUTH_PERIOD, &2000u32.to_be_bytes()),
        ]
        .concat()
    };
    assert_eq!(periods(&mut own), expect(1000));
    assert_eq!(periods(&mut mocap), expect(0));
}

/// Armed: GO once, then the speeds each VTOL tick (0.1 rad/s units, big-endian); disarmed: STOP
/// and no speeds.
#[test]
fn rotor_commands_go_out_as_go_speeds_and_stop_frames() {
    let (slots, outbox) = (
        Mutex::new(IoSlots::default()),
        Mutex::new(Outbox::default()),
    );
    let mut io = VtolIo::new(MemPort::new(silent()), 4, None);
    let w = [500.0, 512.34, 0.0, 1234.5];
    post(&outbox, armed(&w, &[]));
    io.poll(&slots, &outbox).unwrap();
    let mut payload = [0u8; 64];
    let len = vp::speeds_payload(&w, &mut payload);
    assert_eq!(len, 8);
    assert_eq!(
        &payload[..4],
        &[0x13, 0x88, 0x14, 0x03],
        "500.0 → 5000, 512.34 → 5123"
    );
    let mut expect = frame(kind::GO, &[]);
    expect.extend(frame(kind::SPEEDS, &payload[..len]));
    assert_eq!(std::mem::take(&mut io.port_mut().written), expect);
    // The same command again (no new sequence number): nothing.
    io.poll(&slots, &outbox).unwrap();
    assert!(io.port_mut().written.is_empty());
    // A tick without new rotor speeds (VTOL rate is half the loop's): nothing either.
    let mut c = armed(&w, &[]);
    c.vtol_due = false;
    post(&outbox, c);
    io.poll(&slots, &outbox).unwrap();
    assert!(io.port_mut().written.is_empty());
    post(&outbox, ActuatorCommand::default());
    io.poll(&slots, &outbox).unwrap();
    assert_eq!(
        std::mem::take(&mut io.port_mut().written),
        frame(kind::STOP, &[])
    );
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

/// What [`vtol_over_memory`] hands a test: the shared slots, an outbox, the VTOL's I/O side
/// and the loop's link.
type VtolOverMemory = (
    Arc<Mutex<IoSlots>>,
    Mutex<Outbox>,
    VtolIo<MemPort<Responder>>,
    SerialLink,
);

/// The VTOL side over an in-memory port that says nothing, and the loop side of its slots.
fn vtol_over_memory(v: &Vehicle) -> VtolOverMemory {
    let slots = Arc::new(Mutex::new(IoSlots::default()));
    let io = VtolIo::new(MemPort::new(silent()), 4, None);
    let link = loop_side(v, &slots);
    (slots, Mutex::new(Outbox::default()), io, link)
}

/// Motors, battery, pose and the HIL's truth frames reach the loop's measurement, state and
/// ground truth; a corrupted frame counts as an error.
#[test]
fn vtol_telemetry_reaches_the_measurement_state_and_truth() {
    let (slots, outbox, mut io, mut link) = vtol_over_memory(&paper());
    let mut p = [0u8; vp::MAX_BODY];
    let mut wire = Vec::new();
    let n = vp::motors_payload(7, true, &[100.0, 200.0, 300.0, 400.0], &mut p);
    wire.extend(frame(kind::MOTORS, &p[..n]));
    let bat = vp::Battery {
        stamp_us: 7,
        voltage: 15.5,
        current: 0.0,
    };
    let n = vp::battery_payload(&bat, &mut p);
    wire.extend(frame(kind::BATTERY, &p[..n]));
    let pose = vp::Pose {
        stamp_us: 7,
        position: [0.5, -0.25, -1.0],
        quaternion: [1.0, 0.0, 0.0, 0.0],
        velocity: [0.1, 0.0, 0.0],
        omega: [0.0, 0.2, 0.0],
    };
    let n = vp::pose_payload(&pose, &mut p);
    wire.extend(frame(kind::POSE, &p[..n]));
    let n = vp::truth_payload(
        7,
        [0.5, 0.0, -1.0],
        [1.0, 0.0, 0.0, 0.0],
        &[0.25, -0.5],
        &[[0.1, 0.0, -0.7], [0.2, 0.0, -0.5]],
        &[[0.0, 0.06]],
        &mut p,
    )
    .unwrap();
    wire.extend(frame(kind::TRUTH, &p[..n]));
    let mut bad = frame(kind::BATTERY, &[0; 10]);
    bad[3] ^= 0x01; // a payload byte: the CRC no longer matches
    wire.extend(bad);
    io.port_mut().incoming.extend(wire);
    io.poll(&slots, &outbox).unwrap();

    let mut m = LinkMeasurement::default();
    assert!(link.receive(&mut m));
    assert_eq!(&m.rotor_speed[..4], &[100.0, 200.0, 300.0, 400.0]);
    assert!((m.battery_voltage - 15.5).abs() < 1e-6);
    let mut b = BaseState::default();
    assert!(link.latest(&mut b));
    assert!((b.p0_in_world - nalgebra::Vector3::new(0.5, -0.25, -1.0)).norm() < 1e-7);
    assert!((b.omega_in_body.y - 0.2).abs() < 1e-7 && b.stamp > -1.0);
    let h = link.vtol_health();
    assert_eq!((h.frames, h.errors, h.lost), (4, 1, false));
    let t = link.truth().expect("the HIL streams its truth");
    assert_eq!((t.theta[0], t.theta[1]), (0.25, -0.5));
    assert!((t.link_ends[1] - nalgebra::Vector3::new(0.2, 0.0, -0.5)).norm() < 1e-7);
    assert!((link.attachment(0)[1] - 0.06).abs() < 1e-7);
    assert_eq!(link.attachment(3), [0.0, 0.0], "arms the HIL did not send");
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
    let mut vtol = VtolIo::new(MemPort::new(silent()), 4, None);
    vtol.poll(&slots, &outbox).unwrap();
    assert_eq!(link_health(&slots), (false, false), "silence is not a loss");
    vtol.port_mut().gone = true;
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

/// A telemetry stream with 1 % of its bytes corrupted (as `hil --corrupt 0.01` sends): every
/// corrupted frame is rejected and counted, never taken for a good one, and the decoder finds
/// the next frame, so the good ones keep arriving. (This was a real-time HIL flight; the
/// protocol logic needs no clock.)
#[test]
fn a_stream_with_one_percent_corrupted_bytes_loses_only_the_corrupted_frames() {
    let (slots, outbox, mut io, mut link) = vtol_over_memory(&paper());
    let mut p = [0u8; vp::MAX_BODY];
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng
    };
    let (mut sent, mut corrupted) = (0u64, 0u64);
    for k in 0..5000u32 {
        let speeds = [100.0 + f64::from(k % 7), 200.0, 300.0, 400.0];
        let n = vp::motors_payload(k, true, &speeds, &mut p);
        let mut f = frame(kind::MOTORS, &p[..n]);
        let mut hit = false;
        for b in f.iter_mut() {
            if next() % 100 == 0 {
                *b ^= 1 << (next() % 8);
                hit = true;
            }
        }
        sent += 1;
        corrupted += u64::from(hit);
        io.port_mut().incoming.extend(f);
        io.poll(&slots, &outbox).unwrap();
    }
    let mut m = LinkMeasurement::default();
    assert!(link.receive(&mut m));
    assert!(m.rotor_speed[1] == 200.0 && m.rotor_speed[3] == 400.0);
    let h = link.vtol_health();
    // Every clean frame arrives; a corrupted one may also wreck its neighbour's start marker,
    // so allow a few of those, but no more frames than were clean.
    assert!(corrupted > 500, "{corrupted} of {sent} frames corrupted");
    assert!(h.frames <= sent - corrupted, "{} frames taken", h.frames);
    assert!(
        h.frames >= sent - corrupted - corrupted / 5,
        "{} good frames of {} clean",
        h.frames,
        sent - corrupted
    );
    assert!(h.errors > 0 && !h.lost);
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
    let (slots, outbox) = (
        Mutex::new(IoSlots::default()),
        Mutex::new(Outbox::default()),
    );
    let mut vtol = VtolIo::new(MemPort::new(silent()), 1000, None);
    post(&outbox, armed(&[100.0; crate::link::MAX_ROTORS], &[]));
    vtol.poll(&slots, &outbox).unwrap();
    let mut payload = [0u8; 64];
    let len = vp::speeds_payload(&[100.0; crate::link::MAX_ROTORS], &mut payload);
    let mut expect = frame(kind::GO, &[]);
    expect.extend(frame(kind::SPEEDS, &payload[..len]));
    assert_eq!(vtol.port_mut().written, expect, "MAX_ROTORS speeds");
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
