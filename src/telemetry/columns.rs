//! What each column of a flight record is measured in (`docs/telemetry.md`, "Columns"): the SI
//! unit of its values as written, where a browser of signals files it, and how a live sample
//! gives its value.

use crate::flight::Sample;
use crate::vehicle::{Vehicle, MAX_ARMS};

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

/// A numeric column's value in a live sample, resolved once from the column's name for a
/// vehicle, then read per sample without a lookup: what the record writer writes in that
/// column (tested against it).
#[derive(Clone, Copy)]
pub enum Field {
    Scalar(fn(&Sample) -> f64),
    /// A link's, a rotor's or an arm's value: the accessor and the index.
    Indexed(fn(&Sample, usize) -> f64, usize),
}

impl Field {
    pub fn get(&self, s: &Sample) -> f64 {
        match self {
            Field::Scalar(f) => f(s),
            Field::Indexed(f, k) => f(s, *k),
        }
    }

    /// The field of `column` for `vehicle`; `None` for a text column (`phase`, `failsafe`)
    /// and for a column the vehicle's records do not have.
    pub fn of(column: &str, vehicle: &Vehicle) -> Option<Field> {
        if let Some(f) = scalar(column) {
            return Some(Field::Scalar(f));
        }
        let links: Vec<String> = vehicle
            .link_indices()
            .map(|(i, j)| Vehicle::link_label(i, j))
            .collect();
        type Of = fn(&Sample, usize) -> f64;
        let per_link: [(&str, Of); 6] = [
            ("q_d_", |s, k| s.q_d[k]),
            ("theta_d_", |s, k| s.theta_d[k]),
            ("tau_d_", |s, k| s.tau_d[k]),
            ("motor_cmd_", |s, k| s.motor_cmd[k]),
            ("true_theta_", |s, k| s.true_theta[k]),
            ("theta_", |s, k| s.theta[k]),
        ];
        for (prefix, f) in per_link {
            if let Some(k) = column
                .strip_prefix(prefix)
                .and_then(|l| links.iter().position(|x| x == l))
            {
                return Some(Field::Indexed(f, k));
            }
        }
        let rotors = vehicle.rotors.count();
        let arms = vehicle.arms.len().min(MAX_ARMS);
        let numbered: [(&str, usize, Of); 9] = [
            ("f_", rotors, |s, k| s.thrust[k]),
            ("w_", rotors, |s, k| s.rotor_speed[k]),
            ("ee_error_", arms, |s, a| s.ee_error[a]),
            ("ee_x_d_", arms, |s, a| s.ee_d[a][0]),
            ("ee_z_d_", arms, |s, a| s.ee_d[a][1]),
            ("ee_x_", arms, |s, a| s.ee[a][0]),
            ("ee_z_", arms, |s, a| s.ee[a][1]),
            ("true_ee_x_", arms, |s, a| s.true_ee[a][0]),
            ("true_ee_z_", arms, |s, a| s.true_ee[a][1]),
        ];
        for (prefix, count, f) in numbered {
            let k = column
                .strip_prefix(prefix)
                .and_then(|n| n.parse::<usize>().ok())
                .filter(|n| (1..=count).contains(n));
            if let Some(k) = k {
                return Some(Field::Indexed(f, k - 1));
            }
        }
        None
    }
}

/// The field of a column that is one value of every sample, whatever the vehicle.
fn scalar(column: &str) -> Option<fn(&Sample) -> f64> {
    let f: fn(&Sample) -> f64 = match column {
        "tick" => |s| s.tick as f64,
        "t" => |s| s.t,
        "plan_t" => |s| s.plan_t,
        "x0_d" => |s| s.p0_d[0],
        "z0_d" => |s| s.p0_d[2],
        "x0" => |s| s.p0[0],
        "z0" => |s| s.p0[2],
        "theta0_d" => |s| s.theta0_d,
        "theta0" => |s| s.theta0,
        "roll" => |s| s.roll,
        "u_t_d" => |s| s.u_t_d,
        "u_r_d" => |s| s.u_r_d,
        "u_t" => |s| s.u_t,
        "u_rx" => |s| s.u_r[0],
        "u_ry" => |s| s.u_r[1],
        "u_rz" => |s| s.u_r[2],
        "kept_thrust" => |s| s.saturation.kept[0],
        "kept_roll" => |s| s.saturation.kept[1],
        "kept_pitch" => |s| s.saturation.kept[2],
        "kept_yaw" => |s| s.saturation.kept[3],
        "failsafe_t" => |s| s.failsafe.map_or(f64::NAN, |f| f.t),
        "period_error_us" => |s| s.period_error_us,
        "compute_us" => |s| s.compute_us,
        "tracked" => |s| if s.tracked { 1.0 } else { 0.0 },
        "com_error" => |s| s.com_error,
        "joint_error" => |s| s.joint_error,
        "overruns" => |s| s.overruns as f64,
        "vtol_age" => |s| s.vtol_age,
        "arm_age" => |s| s.arm_age,
        "vtol_errors" => |s| s.vtol_errors as f64,
        "arm_errors" => |s| s.arm_errors as f64,
        "state_age" => |s| s.state_age,
        "state_degraded" => |s| if s.state_degraded { 1.0 } else { 0.0 },
        "true_x0" => |s| s.true_p0[0],
        "true_z0" => |s| s.true_p0[2],
        "true_theta0" => |s| s.true_theta0,
        "thrust_mass_kg" => |s| s.thrust_mass,
        "thrust_mass_std_kg" => |s| s.thrust_mass_std,
        "thrust_correction" => |s| s.thrust_correction,
        _ => return None,
    };
    Some(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every numeric column's field reads, from a sample, the number the record writer wrote
    /// in that column: the sample's fields are all distinct, so a mix-up cannot pass.
    #[test]
    fn each_field_reads_what_the_record_writes() {
        let v = crate::vehicle::Vehicle::from_toml(include_str!(
            "../../assets/vehicles/dual-3dof.toml"
        ))
        .unwrap();
        let mut s = Sample::empty();
        let mut x = 0.0;
        let mut next = || {
            x += 1.0;
            x * 0.5
        };
        s.tick = 7;
        s.t = next();
        s.plan_t = next();
        s.p0_d = [next(), next(), next()];
        s.p0 = [next(), next(), next()];
        s.theta0_d = next();
        s.theta0 = next();
        s.roll = next();
        s.u_t_d = next();
        s.u_r_d = next();
        s.u_t = next();
        s.u_r = [next(), next(), next()];
        for k in 0..crate::vehicle::MAX_LINKS {
            for a in [
                &mut s.q_d,
                &mut s.theta_d,
                &mut s.theta,
                &mut s.tau_d,
                &mut s.motor_cmd,
                &mut s.true_theta,
            ] {
                a[k] = next();
            }
        }
        for k in 0..s.thrust.len() {
            s.thrust[k] = next();
            s.rotor_speed[k] = next();
        }
        s.saturation.kept = [next(), next(), next(), next()];
        s.period_error_us = next();
        s.compute_us = next();
        s.tracked = true;
        for a in 0..MAX_ARMS {
            s.ee_error[a] = next();
            s.ee_d[a] = [next(), next()];
            s.ee[a] = [next(), next()];
            s.true_ee[a] = [next(), next()];
        }
        s.com_error = next();
        s.joint_error = next();
        s.overruns = 3;
        s.vtol_age = next();
        s.arm_age = next();
        s.vtol_errors = 4;
        s.arm_errors = 5;
        s.state_age = next();
        s.true_p0 = [next(), next(), next()];
        s.true_theta0 = next();
        s.thrust_mass = next();
        s.thrust_mass_std = next();
        s.thrust_correction = next();
        let dir = std::env::temp_dir().join(format!("pam-fields-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.rec");
        let mut w = crate::telemetry::RecordWriter::create(&path, &v, &[]).unwrap();
        w.row(&s).unwrap();
        w.flush().unwrap();
        drop(w);
        let r = crate::telemetry::read_record_file(&path).unwrap();
        let mut checked = 0;
        for c in &r.columns {
            let Some(written) = r.values(c) else {
                assert!(Field::of(c, &v).is_none(), "{c} is text");
                continue;
            };
            let field = Field::of(c, &v).unwrap_or_else(|| panic!("{c} has no field"));
            let (a, b) = (field.get(&s), written[0]);
            assert!(a == b || (a.is_nan() && b.is_nan()), "{c}: {a} vs {b}");
            checked += 1;
        }
        assert!(checked > 80, "{checked} columns");
        assert_eq!(r.columns.join(","), crate::telemetry::record::header(&v));
        assert!(Field::of("f_9", &v).is_none() && Field::of("theta_3_1", &v).is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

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
        let text = crate::telemetry::record::read_text(&path).unwrap();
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
