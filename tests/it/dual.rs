//! The dual-arm vehicle (two arms of three torque-controlled joints) flies its wave: its arms
//! hold still on the ground, its 250 Hz torque loop tracks as well as a 500 Hz one, and ten
//! minutes on the realistic model end without a failsafe or an arm strike (issue 13, item 6).

use crate::common::num;
use pam_station::flatness::{holding_torques, Workspace};
use pam_station::sim::{Commands, JointInput, ModelKind, Sim, SimConfig};
use std::process::Command;

const VEHICLE: &str = "assets/vehicles/dual-3dof.toml";
const WAVE: &str = "tests/data/dual-wave.toml";

/// `fly --json` on the dual vehicle: exit code, stdout (the JSON), stderr (the events).
fn fly(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_pam-station"))
        .args(["fly", "--json", "-t", WAVE, "--vehicle", VEHICLE])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run pam-station");
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(out.starts_with('{'), "stdout {out}, stderr {err}");
    (o.status.code(), out, err)
}

/// Simulator events that mean something hit the ground that should not have.
fn impacts(events: &str) -> Vec<&str> {
    events
        .lines()
        .filter(|l| l.contains("ArmStrike") || l.contains("Crash") || l.contains("HardLanding"))
        .collect()
}

/// On the ground in its rest pose (folded above the base), the arm stays put under the gravity
/// torques of that pose and falls without them: a torque joint's "hold still" is not a zero
/// command.
#[test]
fn holding_torques_keep_the_resting_arm_up_and_zero_torque_drops_it() {
    let v = crate::common::dual();
    let n = v.link_count();
    let mut theta = vec![0.0; n];
    v.rest_joint_angles(&mut theta);
    let mut q = vec![0.0; n];
    v.absolute_from_relative(0.0, &theta, &mut q);
    let mut ws = Workspace::new(&v);
    let mut tau = vec![0.0; n];
    holding_torques(&v, &q, &mut ws, &mut tau);
    let drift = |torques: &[f64]| {
        let mut sim = Sim::new(&v, SimConfig::seeded(ModelKind::Ideal, 1));
        let mut cmd = Commands::idle(&v);
        cmd.joints = JointInput::JointTorques;
        cmd.joint.copy_from_slice(torques);
        sim.set_commands(&cmd);
        sim.run_until(0.5);
        let t = &sim.truth().theta;
        t.iter()
            .zip(&theta)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    };
    let held = drift(&tau);
    let limp = drift(&vec![0.0; n]);
    assert!(held < 1e-3, "held: the arm moved {held} rad in 0.5 s");
    assert!(
        limp > 100.0 * held.max(1e-5),
        "limp {limp} rad, held {held} rad"
    );
}

/// The ideal model tracks the dual wave as the paper's vehicle tracks its presets (< 5 mm), and
/// the 250 Hz arm rate costs little against 500 Hz: the joints' sampled PD is well inside its
/// stability bound (with the former gains, the 4 ms hold made a 125 Hz limit cycle, 19 mm). No
/// arm touches the ground, from spool-up to disarm.
#[test]
fn the_dual_wave_tracks_within_5_mm_on_the_ideal_model() {
    let mut ee = [0.0; 2];
    for (i, rate) in ["250", "500"].iter().enumerate() {
        let (code, j, err) = fly(&["--arm-rate", rate]);
        assert_eq!(code, Some(0), "{j} {err}");
        assert!(j.contains("\"failsafe\": null"), "{j}");
        assert!(
            impacts(&err).is_empty(),
            "arm at {rate} Hz: {:?}",
            impacts(&err)
        );
        // The hold on the ground and in the descents runs in the tick too.
        assert_eq!(num(&j, "allocations"), 0.0, "arm at {rate} Hz: {j}");
        ee[i] = num(&j, "ee_error_mean_m");
        let joint = num(&j, "joint_error_mean_rad");
        assert!(
            joint < 0.1f64.to_radians(),
            "arm at {rate} Hz: joint error {joint} rad"
        );
    }
    assert!(ee[0] < 5e-3, "mean EE error {} m", ee[0]);
    assert!(
        ee[0] < 2.0 * ee[1],
        "250 Hz: {} m, 500 Hz: {} m",
        ee[0],
        ee[1]
    );
}

/// Ten minutes of the wave on the realistic model (5 ms latency, the 6 cm offset, mass mismatch),
/// seeds 1–5, on the virtual clock: no failsafe, no arm strike or crash from spool-up to disarm,
/// and the joints track to well under a degree (the former gains' limit cycle left 8°).
#[test]
fn ten_minutes_of_the_dual_wave_on_the_realistic_model_hold() {
    let flights: Vec<_> = (1..=5)
        .map(|seed| {
            std::thread::spawn(move || {
                let seed = seed.to_string();
                let args = ["--model", "realistic", "--duration", "600", "--seed", &seed];
                (seed.clone(), fly(&args))
            })
        })
        .collect();
    for f in flights {
        let (seed, (code, j, err)) = f.join().unwrap();
        assert_eq!(code, Some(0), "seed {seed}: {j}");
        assert!(j.contains("\"failsafe\": null"), "seed {seed}: {j}");
        assert!(num(&j, "duration_s") > 600.0, "seed {seed}: {j}");
        assert!(impacts(&err).is_empty(), "seed {seed}: {:?}", impacts(&err));
        let joint = num(&j, "joint_error_mean_rad");
        assert!(
            joint < 1f64.to_radians(),
            "seed {seed}: joint error {joint} rad"
        );
    }
}
