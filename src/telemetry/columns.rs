//! What each column of a flight record is measured in (`docs/telemetry.md`, "Columns"): the SI
//! unit of its values as written, and where a browser of signals files it.

/// The SI unit of a record column's values as written (angles in rad), `-` for a fraction, a
/// flag or a count, `""` for a text column (`phase`, `failsafe`) and `?` for a column this
/// version does not know.
///
/// ```
/// use pam_station::telemetry::columns::unit;
/// assert_eq!(unit("theta_1_2"), "rad");
/// assert_eq!(unit("f_3"), "N");
/// assert_eq!(unit("ee_error_1"), "m");
/// assert_eq!(unit("period_error_us"), "µs");
/// ```
pub fn unit(column: &str) -> &'static str {
    let c = column;
    let starts = |p: &str| c.starts_with(p);
    match c {
        "phase" | "failsafe" => "",
        "tick" | "tracked" | "overruns" | "vtol_errors" | "arm_errors" | "state_degraded"
        | "thrust_correction" => "-",
        "t" | "plan_t" | "failsafe_t" | "vtol_age" | "arm_age" | "state_age" => "s",
        "period_error_us" | "compute_us" => "µs",
        "u_t_d" | "u_t" => "N",
        "u_r_d" | "u_rx" | "u_ry" | "u_rz" => "N m",
        "roll" | "joint_error" => "rad",
        "com_error" => "m",
        "thrust_mass_kg" | "thrust_mass_std_kg" => "kg",
        _ if starts("kept_") => "-",
        _ if starts("theta") || starts("q_d_") || starts("true_theta") => "rad",
        _ if starts("tau_d_") => "N m",
        // The motor command is a velocity or a torque, as the joint's actuator takes it.
        _ if starts("motor_cmd_") => "rad/s or N m",
        _ if starts("f_") => "N",
        _ if starts("w_") => "rad/s",
        _ if starts("ee_") || starts("true_ee_") => "m",
        "x0_d" | "z0_d" | "x0" | "z0" | "true_x0" | "true_z0" => "m",
        _ => "?",
    }
}

/// A column's name with its unit, as a CSV header or an axis writes it: `x0 [m]`, `tick [-]`;
/// a text column keeps its bare name.
pub fn with_unit(column: &str) -> String {
    match unit(column) {
        "" => column.to_string(),
        u => format!("{column} [{u}]"),
    }
}

/// Where a browser files a column: its group (base, arms, end effectors, rotors, tracking,
/// estimator, links, loop) and, for a link or an end effector, which one (`arm 1 link 2`,
/// `arm 1`).
pub fn group(column: &str) -> (&'static str, Option<String>) {
    let c = column;
    let tail = |prefixes: &[&str]| prefixes.iter().find_map(|p| c.strip_prefix(p));
    if let Some(l) = tail(&["q_d_", "theta_d_", "true_theta_", "tau_d_", "motor_cmd_"])
        .or_else(|| c.strip_prefix("theta_").filter(|l| !l.starts_with('d')))
    {
        return ("arms and links", Some(link_name(l)));
    }
    if let Some(a) = tail(&[
        "ee_x_d_",
        "ee_z_d_",
        "ee_x_",
        "ee_z_",
        "true_ee_x_",
        "true_ee_z_",
    ]) {
        return ("end effectors", Some(format!("arm {a}")));
    }
    let g = match c {
        "x0_d" | "z0_d" | "x0" | "z0" | "theta0_d" | "theta0" | "roll" | "true_x0" | "true_z0"
        | "true_theta0" => "base",
        "u_t_d" | "u_r_d" | "u_t" | "u_rx" | "u_ry" | "u_rz" => "base inputs",
        "tracked" | "com_error" | "joint_error" => "tracking errors",
        "state_age" | "state_degraded" | "thrust_mass_kg" | "thrust_mass_std_kg"
        | "thrust_correction" => "estimator",
        "vtol_age" | "arm_age" | "vtol_errors" | "arm_errors" => "links",
        _ if c.starts_with("ee_error_") => "tracking errors",
        _ if c.starts_with("f_") || c.starts_with("w_") || c.starts_with("kept_") => "rotors",
        _ => "loop",
    };
    (g, None)
}

/// `1_2` → `arm 1 link 2`.
fn link_name(label: &str) -> String {
    match label.split_once('_') {
        Some((arm, link)) => format!("arm {arm} link {link}"),
        None => format!("link {label}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every column a record of the dual-arm vehicle writes has a known unit and a group.
    #[test]
    fn every_written_column_has_a_unit() {
        let v = crate::vehicle::Vehicle::from_toml(include_str!(
            "../../assets/vehicles/dual-3dof.toml"
        ))
        .unwrap();
        let dir = std::env::temp_dir().join(format!("pam-columns-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("h.rec");
        let w = crate::telemetry::RecordWriter::create(&path, &v, &[]).unwrap();
        drop(w);
        let text = std::fs::read_to_string(&path).unwrap();
        let header = text.lines().find(|l| l.starts_with("tick,")).unwrap();
        for c in header.split(',') {
            assert_ne!(unit(c), "?", "{c}");
        }
        assert_eq!(with_unit("x0"), "x0 [m]");
        assert_eq!(with_unit("phase"), "phase");
        assert_eq!(
            group("theta_1_2"),
            ("arms and links", Some("arm 1 link 2".into()))
        );
        assert_eq!(group("theta_d_1_1").1.as_deref(), Some("arm 1 link 1"));
        assert_eq!(group("theta0").0, "base");
        assert_eq!(group("ee_x_d_1"), ("end effectors", Some("arm 1".into())));
        assert_eq!(group("ee_error_1").0, "tracking errors");
        assert_eq!(group("w_4").0, "rotors");
        assert_eq!(group("vtol_age").0, "links");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
