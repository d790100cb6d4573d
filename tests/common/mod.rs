//! Shared fixtures for the integration tests.
#![allow(dead_code)]

use pam_station::flatness::{Plan, Trajectory};
use pam_station::vehicle::Vehicle;

pub const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
pub const DUAL: &str = include_str!("../../assets/vehicles/dual-3dof.toml");
pub const PAPER_GAINS: &str = include_str!("../../assets/gains/paper.toml");
pub const DUAL_GAINS: &str = include_str!("../../assets/gains/dual-3dof.toml");

pub fn paper() -> Vehicle {
    Vehicle::from_toml(PAPER).expect("paper vehicle parses")
}

pub fn dual() -> Vehicle {
    Vehicle::from_toml(DUAL).expect("dual vehicle parses")
}

/// The vehicle of `text` with arm i attached at `a[i]` (x, z) in F0 [m]: each arm's
/// `attachment` line is replaced, or added under its `[[arms]]` header.
pub fn with_attachments(text: &str, a: &[[f64; 2]]) -> Vehicle {
    let mut out = String::new();
    let mut arm = 0;
    for line in text.lines() {
        if line.trim_start().starts_with("attachment") {
            continue;
        }
        out += line;
        out += "\n";
        if line.trim() == "[[arms]]" {
            out += &format!("attachment = [{:?}, {:?}]\n", a[arm][0], a[arm][1]);
            arm += 1;
        }
    }
    assert_eq!(arm, a.len(), "one attachment per arm");
    let v = Vehicle::from_toml(&out).unwrap();
    for (arm, a) in v.arms.iter().zip(a) {
        assert_eq!(arm.attachment, *a);
    }
    v
}

pub fn preset(name: &str) -> &'static str {
    match name {
        "a" => include_str!("../../assets/trajectories/a.toml"),
        "b" => include_str!("../../assets/trajectories/b.toml"),
        "c" => include_str!("../../assets/trajectories/c.toml"),
        _ => panic!("no preset {name}"),
    }
}

pub fn task(vehicle: &Vehicle, name: &str, ramp: Option<f64>) -> Plan {
    let mut t = Trajectory::from_toml(preset(name), vehicle).expect("preset parses");
    if let Some(r) = ramp {
        t = t.with_ramp(r).expect("ramp");
    }
    Plan::task_only(t)
}

/// The number after `"key": ` in a flat JSON text (its first occurrence), NaN if it is not a
/// number (`null`).
pub fn num(json: &str, key: &str) -> f64 {
    let k = format!("\"{key}\": ");
    let i = json
        .find(&k)
        .unwrap_or_else(|| panic!("no {key} in {json}"))
        + k.len();
    let rest = &json[i..];
    let end = rest.find([',', '}']).unwrap();
    rest[..end].trim().parse().unwrap_or(f64::NAN)
}

/// The `pam-station` binary of this build.
pub fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_pam-station"))
}

/// Runs `pam-station ARGS` from the repository's root.
pub fn run(args: &[&str]) -> std::process::Output {
    bin()
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run pam-station")
}

pub fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A scratch file unique to this test process, in a folder named for `tag`.
pub fn scratch_in(tag: &str, name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("pam-station-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}
