//! The flatness and the simulator agree (issue 3): trajectory (b) as a pure sine, its dynamic
//! nominal inputs replayed open-loop with `pam-station sim`, follows the flat trajectory to
//! < 1 mm and < 0.1° over the first 0.5 s. Both are independent: the simulator is a 3D
//! floating-base multibody that never uses the flatness code.

use std::path::PathBuf;
use std::process::Command;

fn pam(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pam-station"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run pam-station")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pam-station-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn read_csv(p: &PathBuf) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(p).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    (header, rows)
}

fn col(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap()
}

#[test]
fn open_loop_replay_follows_the_flat_trajectory() {
    let nominal = scratch("b.csv");
    let replay = scratch("b-sim.csv");
    let o = pam(&[
        "nominal",
        "-t",
        "b",
        "--ramp",
        "0",
        "--rate",
        "1000",
        "--duration",
        "1",
        "--out",
        nominal.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = pam(&[
        "sim",
        "--inputs",
        nominal.to_str().unwrap(),
        "--out",
        replay.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (hn, n) = read_csv(&nominal);
    let (hs, s) = read_csv(&replay);
    assert_eq!(
        hs.join(","),
        "t,x0,y0,z0,phi0,theta0,psi0,dx0,dy0,dz0,wx,wy,wz,theta_1_1,dtheta_1_1,theta_1_2,dtheta_1_2"
    );
    assert_eq!(n.len(), s.len());
    let (mut pos, mut ang): (f64, f64) = (0.0, 0.0);
    for (rn, rs) in n.iter().zip(&s).take_while(|(r, _)| r[0] <= 0.5 + 1e-9) {
        assert_eq!(rn[0], rs[0]);
        pos = pos
            .max((rn[col(&hn, "x0")] - rs[col(&hs, "x0")]).abs())
            .max((rn[col(&hn, "z0")] - rs[col(&hs, "z0")]).abs())
            .max(rs[col(&hs, "y0")].abs());
        for c in ["theta0", "theta_1_1", "theta_1_2"] {
            ang = ang.max((rn[col(&hn, c)] - rs[col(&hs, c)]).abs());
        }
        ang = ang
            .max(rs[col(&hs, "phi0")].abs())
            .max(rs[col(&hs, "psi0")].abs());
    }
    assert!(pos < 1e-3, "position error {pos} m");
    assert!(
        ang < 0.1f64.to_radians(),
        "angle error {} deg",
        ang.to_degrees()
    );
    // In practice the two agree far closer than the criterion; this pins it.
    assert!(pos < 1e-6 && ang < 1e-5, "pos {pos} m, angle {ang} rad");
}

#[test]
fn replay_of_a_bad_file_names_file_and_line() {
    let bad = scratch("bad.csv");
    std::fs::write(&bad, "t,x0\n0.0,1.0\n").unwrap();
    let o = pam(&["sim", "--inputs", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad.csv: line 1: missing column `z0`"), "{e}");

    let nominal = scratch("short.csv");
    let o = pam(&[
        "nominal",
        "-t",
        "a",
        "--rate",
        "10",
        "--duration",
        "0",
        "--out",
        nominal.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    let text = std::fs::read_to_string(&nominal).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[3] = lines[3].replacen("0.", "x.", 1);
    std::fs::write(&nominal, lines.join("\n")).unwrap();
    let o = pam(&["sim", "--inputs", nominal.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("line 4: column `t`") && e.contains("not a number"),
        "{e}"
    );
}
