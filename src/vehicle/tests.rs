use super::*;

const PAPER: &str = include_str!("../../assets/vehicles/paper-2dof.toml");
const DUAL: &str = include_str!("../../assets/vehicles/dual-3dof.toml");
const PAPER_GAINS: &str = include_str!("../../assets/gains/paper.toml");
const DUAL_GAINS: &str = include_str!("../../assets/gains/dual-3dof.toml");

fn paper() -> Vehicle {
    Vehicle::from_toml(PAPER).expect("paper vehicle")
}

/// The paper file with `from` replaced by `to` (exactly once).
fn edited(from: &str, to: &str) -> String {
    assert_eq!(
        PAPER.matches(from).count(),
        1,
        "edit target `{from}` must be unique"
    );
    PAPER.replace(from, to)
}

fn rejects(text: &str) -> DescError {
    match Vehicle::from_toml(text) {
        Ok(_) => panic!("accepted a bad vehicle file"),
        Err(e) => e,
    }
}

#[test]
fn paper_vehicle_matches_table_one() {
    let v = paper();
    assert_eq!(v.arms.len(), 1);
    assert_eq!(v.link_count(), 2);
    assert!((v.total_mass() - 1.568).abs() < 1e-12);
    assert_eq!(v.j0(), 0.03);
    assert_eq!(v.arms[0].links[0].d_bar(), [0.0, 0.29]);
    assert_eq!(v.arms[0].links[1].d_bar(), [0.0, 0.25]);
    assert_eq!(
        v.arms[0].links[1].actuator.transmission,
        Transmission::Belt {
            ratio: 1.0,
            sign: 1.0
        }
    );
    assert!(v.is_protocentric());
    // × layout: every rotor 0.2 m from P_G, none on the x axis.
    for p in &v.rotors.positions {
        assert!((p.xy().norm() - 0.2).abs() < 1e-12);
        assert!(p.y.abs() > 0.1);
    }
    assert_eq!(v.rotors.spins, vec![1.0, -1.0, 1.0, -1.0]);
}

#[test]
fn dual_vehicle_has_two_arms_of_three_links() {
    let v = Vehicle::from_toml(DUAL).expect("dual vehicle");
    assert_eq!(v.arms.len(), 2);
    assert!(v.arms.iter().all(|a| a.links.len() == 3));
    assert_eq!(v.rotors.count(), 6);
    Gains::from_toml(DUAL_GAINS, &v).expect("dual gains");
}

#[test]
fn allocation_round_trip_is_identity() {
    for text in [PAPER, DUAL] {
        let v = Vehicle::from_toml(text).unwrap();
        let a = v.allocation();
        let mut f = vec![0.0; a.count()];
        // Seeded pseudo-random wrenches (xorshift), no external crate.
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for _ in 0..200 {
            let w = [15.0 + 4.0 * rnd(), rnd(), rnd(), 0.1 * rnd()];
            a.thrusts_from_wrench(w, &mut f);
            let back = a.wrench_from_thrusts(&f);
            for k in 0..4 {
                assert!((back[k] - w[k]).abs() < 1e-12, "{k}: {back:?} vs {w:?}");
            }
        }
    }
}

#[test]
fn pitch_torque_loads_front_rotors() {
    // +u_ry (nose up, about +y) must come from the rotors ahead of P_G (x > 0).
    let v = paper();
    let mut f = [0.0; 4];
    v.allocation()
        .thrusts_from_wrench([0.0, 0.0, 1.0, 0.0], &mut f);
    for (p, fi) in v.rotors.positions.iter().zip(f) {
        assert_eq!(p.x > 0.0, fi > 0.0);
    }
}

#[test]
fn unknown_key_is_named() {
    let e = rejects(&edited("mass = 1.3 ", "mass = 1.3\nmas = 2.0 "));
    assert!(e.reason.contains("unknown field `mas`"), "{e}");
    assert_eq!(e.field, "base.mas");
    assert!(e.location.is_some());
}

#[test]
fn missing_field_is_named() {
    let e = rejects(&edited("k_f = 1.2e-5 ", "# no k_f "));
    assert!(e.reason.contains("missing field `k_f`"), "{e}");
    assert_eq!(e.field, "rotors");
}

#[test]
fn non_positive_mass_is_rejected() {
    let e = rejects(&edited("mass = 0.145 ", "mass = -0.145 "));
    assert_eq!(e.field, "arms[0].links[0].mass");
    assert!(e.reason.contains("positive"), "{e}");
}

#[test]
fn nan_is_rejected() {
    let e = rejects(&edited("inertia = 0.9e-3", "inertia = nan"));
    assert_eq!(e.field, "arms[0].links[1].inertia");
    assert!(e.reason.contains("finite"), "{e}");
}

#[test]
fn limits_out_of_order_are_rejected() {
    let e = rejects(&edited("thrust_max = 5.26 ", "thrust_max = 0.1 "));
    assert_eq!(e.field, "rotors.thrust_min");
    assert!(e.reason.contains("out of order"), "{e}");
    let e = rejects(&edited("joint_min_deg = -150.0", "joint_min_deg = 170.0"));
    assert_eq!(e.field, "arms[0].links[1].joint_min_deg");
}

#[test]
fn rest_pose_must_clear_the_ground() {
    // Link 1 straight down from 0.36 m: the elbow at 0.07 m is fine, but with link 2 pointing
    // down too the tip is 0.18 m below ground.
    let e = rejects(&edited("q_deg = [[12.0, -130.0]]", "q_deg = [[0.0, 0.0]]"));
    assert_eq!(e.field, "rest.q_deg[0][1]");
    assert!(e.reason.contains("clear"), "{e}");
}

#[test]
fn rest_pose_must_stand_on_the_feet() {
    let e = rejects(&edited("z0 = -0.36 ", "z0 = -0.5 "));
    assert_eq!(e.field, "rest.z0");
}

/// Issue 29: a link of zero length (d = d~ = 0) is refused, naming the link, as the other
/// degenerate vehicles are.
#[test]
fn zero_length_link_is_rejected() {
    let e = rejects(&edited(
        "d = [0.0, 0.125]\nd_tilde = [0.0, 0.125]",
        "d = [0.0, 0.0]\nd_tilde = [0.0, 0.0]",
    ));
    assert_eq!(e.field, "arms[0].links[1].d");
    assert!(e.reason.contains("link 1_2 has zero length"), "{e}");
    // A link whose CoM sits on its joint but which reaches a next joint is a vehicle.
    assert!(Vehicle::from_toml(&edited(
        "d = [0.0, 0.125]\nd_tilde = [0.0, 0.125]",
        "d = [0.0, 0.0]\nd_tilde = [0.0, 0.25]",
    ))
    .is_ok());
}

#[test]
fn belt_on_first_joint_is_rejected() {
    let e = rejects(&edited(
        "transmission = \"direct\"",
        "transmission = \"belt\"",
    ));
    assert_eq!(e.field, "arms[0].links[0].actuator.transmission");
}

#[test]
fn gains_joint_count_must_match() {
    let v = paper();
    Gains::from_toml(PAPER_GAINS, &v).expect("paper gains");
    let bad = PAPER_GAINS.replace("k_p = [1.8, 1.6]", "k_p = [1.8, 1.6, 1.0]");
    let e = Gains::from_toml(&bad, &v).unwrap_err();
    assert_eq!(e.field, "arms[0].k_p");
    assert!(e.reason.contains("3 joint gains"), "{e}");
    let e = Gains::from_toml(DUAL_GAINS, &v).unwrap_err();
    assert_eq!(e.field, "arms");
}

#[test]
fn gains_table_one() {
    let g = Gains::from_toml(PAPER_GAINS, &paper()).unwrap();
    assert_eq!(g.vtol.k_p0_p, [12.0; 3]);
    assert_eq!(g.vtol.k_p0_d, [7.0; 3]);
    assert_eq!(g.vtol.k_r0_p, [3.0; 3]);
    assert_eq!(g.vtol.k_r0_d, [0.3; 3]);
    assert_eq!(g.arms[0].k_p, vec![1.8, 1.6]);
}

#[test]
fn error_is_one_line() {
    let e = rejects(&edited("[rotors]", "[rotors\n"));
    let line = e.to_string();
    assert!(!line.contains('\n'), "{line}");
    assert!(line.starts_with("line "), "{line}");
}

/// The paper file with every line that starts with one of `prefixes` dropped, and `extra`
/// added after the line that starts with `after`.
fn without_lines(prefixes: &[&str], after: &str, extra: &str) -> String {
    let mut out = String::new();
    for line in PAPER.lines() {
        if prefixes.iter().any(|p| line.starts_with(p)) {
            continue;
        }
        out.push_str(line);
        out.push('\n');
        if line.starts_with(after) {
            out.push_str(extra);
        }
    }
    out
}

#[test]
fn more_rotors_than_the_station_flies_are_rejected() {
    let e = rejects(&edited("count = 4\n", "count = 10\n"));
    assert_eq!(e.field, "rotors.count");
    assert!(
        e.reason.contains("10 rotors, the station flies at most 8"),
        "{e}"
    );
    let positions = (0..10)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 10.0;
            format!("[{}, {}, -0.05]", 0.2 * a.cos(), 0.2 * a.sin())
        })
        .collect::<Vec<_>>()
        .join(", ");
    let spins = ["1.0", "-1.0"].repeat(5).join(", ");
    let custom = without_lines(
        &[
            "layout =",
            "count =",
            "radius =",
            "height =",
            "first_spin =",
        ],
        "[rotors]",
        &format!("layout = \"custom\"\npositions = [{positions}]\nspins = [{spins}]\n"),
    );
    let e = rejects(&custom);
    assert_eq!(e.field, "rotors.positions");
    assert_eq!(
        e.to_string(),
        "field `rotors.positions`: 10 rotors, the station flies at most 8"
    );
}

#[test]
fn more_arms_than_the_station_flies_are_rejected() {
    let arm = &PAPER[PAPER.find("[[arms]]").expect("an arm")..];
    let text = format!("{PAPER}\n{}", arm.repeat(MAX_ARMS));
    let e = rejects(&text);
    assert_eq!(e.field, "arms");
    assert!(
        e.reason.contains("5 arms, the station flies at most 4"),
        "{e}"
    );
}

#[test]
fn more_links_than_the_station_flies_are_rejected() {
    let link = &PAPER[PAPER
        .find("[[arms.links]]                      # link 2")
        .expect("link 2")..];
    let text = format!("{PAPER}\n{}", link.repeat(MAX_LINKS - 1));
    let e = rejects(&text);
    assert_eq!(e.field, "arms[0].links");
    assert!(e.reason.contains("13 links"), "{e}");
    assert!(e.reason.contains("at most 12"), "{e}");
}

#[test]
fn duplicate_servo_bus_ids_are_rejected() {
    let e = rejects(&edited("bus_id = 2", "bus_id = 1"));
    assert_eq!(e.field, "arms[0].links[1].actuator.bus_id");
    assert!(
        e.reason
            .contains("bus ID 1 is already used by arms[0].links[0]"),
        "{e}"
    );
}

#[test]
fn the_shipped_vehicles_fit_the_station() {
    for text in [PAPER, DUAL] {
        let v = Vehicle::from_toml(text).unwrap();
        assert!(v.arms.len() <= MAX_ARMS);
        assert!(v.link_count() <= MAX_LINKS);
        assert!(v.rotors.count() <= MAX_ROTORS);
    }
}

#[test]
fn servo_time_constants_are_read_and_checked() {
    let v = paper();
    let tau: Vec<f64> = v.arms[0]
        .links
        .iter()
        .map(|l| l.actuator.time_constant)
        .collect();
    assert_eq!(tau, [0.02, 0.02]);
    // Absent: not known, no lead.
    let text = edited("time_constant = 0.02\n", "");
    let v = Vehicle::from_toml(&text).unwrap();
    assert_eq!(v.arms[0].links[1].actuator.time_constant, 0.0);
    for bad in ["-0.01", "nan", "2.0"] {
        let text = edited(
            "time_constant = 0.02\n",
            &format!("time_constant = {bad}\n"),
        );
        let e = Vehicle::from_toml(&text).unwrap_err();
        assert_eq!(
            e.field, "arms[0].links[1].actuator.time_constant",
            "{bad}: {e}"
        );
    }
}

/// `[vtol] aux_port` names the ICRA-era mkfl 1.7's second port: taken with `mkfl`, refused
/// with another device or empty, naming the field.
#[test]
fn the_vtol_aux_port_is_the_icra_mkfls_only() {
    let v = Vehicle::from_toml(&edited(
        "device = \"mkfl\"",
        "device = \"mkfl\"\naux_port = \"usb:A5069RR4\"",
    ))
    .unwrap();
    assert_eq!(v.vtol.aux_port.as_deref(), Some("usb:A5069RR4"));
    let e = rejects(&edited(
        "device = \"mkfl\"",
        "device = \"flymu\"\naux_port = \"/dev/ttyUSB1\"",
    ));
    assert_eq!(e.field, "vtol.aux_port");
    assert!(e.reason.contains("mkfl 1.7"), "{e}");
    let e = rejects(&edited(
        "device = \"mkfl\"",
        "device = \"mkfl\"\naux_port = \" \"",
    ));
    assert_eq!(e.field, "vtol.aux_port");
}

#[test]
fn the_spin_up_ramp_is_three_seconds_unless_the_file_says() {
    assert_eq!(Vehicle::from_toml(PAPER).unwrap().vtol.ramp_s, 3.0);
    let v = Vehicle::from_toml(&edited("ramp_s = 3.0", "ramp_s = 0")).unwrap();
    assert_eq!(v.vtol.ramp_s, 0.0);
    for bad in ["-1", "nan", "31"] {
        let e = rejects(&edited("ramp_s = 3.0", &format!("ramp_s = {bad}")));
        assert_eq!(e.field, "vtol.ramp_s");
        assert!(e.reason.contains("0 (none) to 30 s"), "{e}");
    }
}

/// Issue 29: one gains writer beside its parser. What it writes reads back to the bit, for the
/// paper's gains and for gains nobody would type (17 significant digits, zeros).
#[test]
fn the_gains_writer_reads_back_to_the_bit() {
    let v = paper();
    let g = Gains::from_toml(PAPER_GAINS, &v).unwrap();
    let header = ["designed by a test".to_string(), "second line".to_string()];
    let text = g.to_toml(&v, &header);
    assert!(
        text.starts_with("# designed by a test\n# second line\n"),
        "{text}"
    );
    assert!(text.contains("# arm"), "{text}");
    assert_eq!(Gains::from_toml(&text, &v).unwrap(), g);
    let mut odd = g.clone();
    odd.vtol.k_p0_p = [0.1 + 0.2, 1.0 / 3.0, 0.0];
    odd.arms[0].k_d = vec![0.0; odd.arms[0].k_p.len()];
    assert_eq!(Gains::from_toml(&odd.to_toml(&v, &[]), &v).unwrap(), odd);
}
