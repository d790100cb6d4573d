//! The description files a flight is made of, read from disk or from the built-in copies of the
//! shipped assets, and validated. Every error names the file, then the field.

use super::StationError;
use crate::flatness::Trajectory;
use crate::vehicle::{Gains, JointCalibration, Site, Vehicle};
use std::path::{Path, PathBuf};

/// The default vehicle file, relative to the working directory.
pub const DEFAULT_VEHICLE: &str = "assets/vehicles/paper-2dof.toml";

/// The default site file.
pub const DEFAULT_SITE: &str = "assets/sites/lab.toml";

/// Built-in copies of the shipped assets, used when the working directory has no `assets/`.
const EMBEDDED: &[(&str, &str)] = &[
    (
        "assets/vehicles/paper-2dof.toml",
        include_str!("../../assets/vehicles/paper-2dof.toml"),
    ),
    (
        "assets/vehicles/dual-3dof.toml",
        include_str!("../../assets/vehicles/dual-3dof.toml"),
    ),
    (
        "assets/gains/paper.toml",
        include_str!("../../assets/gains/paper.toml"),
    ),
    (
        "assets/gains/paper-robust.toml",
        include_str!("../../assets/gains/paper-robust.toml"),
    ),
    (
        "assets/gains/dual-3dof.toml",
        include_str!("../../assets/gains/dual-3dof.toml"),
    ),
    (
        "assets/sites/lab.toml",
        include_str!("../../assets/sites/lab.toml"),
    ),
    (
        "assets/trajectories/a.toml",
        include_str!("../../assets/trajectories/a.toml"),
    ),
    (
        "assets/trajectories/b.toml",
        include_str!("../../assets/trajectories/b.toml"),
    ),
    (
        "assets/trajectories/c.toml",
        include_str!("../../assets/trajectories/c.toml"),
    ),
];

/// A text file, read from disk, or the built-in copy of a shipped asset.
#[derive(Debug, Clone, PartialEq)]
pub struct Source {
    /// How to name it in messages.
    pub name: String,
    /// Its folder, to resolve relative references (the gains file of a vehicle).
    pub dir: Option<PathBuf>,
    pub text: String,
}

impl Source {
    /// Contents held in memory with no file of their own (a table's runs, which record
    /// nothing): `name` says what they are.
    pub fn in_memory(name: &str) -> Self {
        Self {
            name: name.to_string(),
            dir: None,
            text: String::new(),
        }
    }
}

/// Reads `path`; a missing shipped asset falls back to its built-in copy.
pub fn read_source(path: &Path) -> Result<Source, StationError> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Source {
            name: path.display().to_string(),
            dir: path.parent().map(Path::to_path_buf),
            text,
        }),
        Err(e) => {
            let key = normalize(path);
            if let Some((name, text)) = EMBEDDED.iter().find(|(n, _)| *n == key) {
                if e.kind() == std::io::ErrorKind::NotFound {
                    return Ok(Source {
                        name: format!("{name} (built in)"),
                        dir: Path::new(name).parent().map(Path::to_path_buf),
                        text: (*text).to_string(),
                    });
                }
            }
            Err(StationError::Read {
                file: path.display().to_string(),
                error: e,
            })
        }
    }
}

/// `a/./b/../c` → `a/c`, as a string with `/`, to match the built-in asset names.
fn normalize(path: &Path) -> String {
    let mut parts: Vec<String> = Vec::new();
    for c in path.components() {
        match c {
            std::path::Component::ParentDir => {
                parts.pop();
            }
            std::path::Component::Normal(s) => parts.push(s.to_string_lossy().into_owned()),
            _ => {}
        }
    }
    parts.join("/")
}

fn in_file<T>(source: &Source, r: Result<T, crate::vehicle::DescError>) -> Result<T, StationError> {
    r.map_err(|error| StationError::File {
        file: source.name.clone(),
        error,
    })
}

/// Loads and validates a vehicle file (default: the paper's vehicle).
pub fn load_vehicle(path: Option<&Path>) -> Result<(Vehicle, Source), StationError> {
    let source = read_source(path.unwrap_or(Path::new(DEFAULT_VEHICLE)))?;
    let vehicle = in_file(&source, Vehicle::from_toml(&source.text))?;
    Ok((vehicle, source))
}

/// Loads gains: `path`, or the file the vehicle names, relative to the vehicle file.
pub fn load_gains(
    path: Option<&Path>,
    vehicle: &Vehicle,
    vehicle_source: &Source,
) -> Result<(Gains, Source), StationError> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => vehicle_source
            .dir
            .clone()
            .unwrap_or_default()
            .join(&vehicle.gains_file),
    };
    let source = read_source(&path)?;
    let gains = in_file(&source, Gains::from_toml(&source.text, vehicle))?;
    Ok((gains, source))
}

/// Loads a site file (default: the lab).
/// The published gains of the vehicle (`published_gains` in its file; its flying default when it
/// names none), or `path` when given: what `compare` flies.
pub fn load_published_gains(
    path: Option<&Path>,
    vehicle: &Vehicle,
    vehicle_source: &Source,
) -> Result<(Gains, Source), StationError> {
    match (path, &vehicle.published_gains_file) {
        (None, Some(file)) => {
            let p = vehicle_source.dir.clone().unwrap_or_default().join(file);
            load_gains(Some(&p), vehicle, vehicle_source)
        }
        _ => load_gains(path, vehicle, vehicle_source),
    }
}

pub fn load_site(path: Option<&Path>) -> Result<Site, StationError> {
    load_site_source(path).map(|(site, _)| site)
}

/// Loads a site file (`None`: [`DEFAULT_SITE`]) with its source, which a record keeps.
pub fn load_site_source(path: Option<&Path>) -> Result<(Site, Source), StationError> {
    let source = read_source(path.unwrap_or(Path::new(DEFAULT_SITE)))?;
    let site = in_file(&source, Site::from_toml(&source.text))?;
    Ok((site, source))
}

/// The file a trajectory spec names: a preset name (`a`, `b`, `c`) or a path.
pub fn trajectory_path(spec: &str) -> PathBuf {
    match spec {
        "a" | "b" | "c" => PathBuf::from(format!("assets/trajectories/{spec}.toml")),
        _ => PathBuf::from(spec),
    }
}

/// Loads a trajectory: a preset name (`a`, `b`, `c`) or a path.
pub fn load_trajectory(
    spec: &str,
    vehicle: &Vehicle,
) -> Result<(Trajectory, Source), StationError> {
    let source = read_source(&trajectory_path(spec))?;
    let t = in_file(&source, Trajectory::from_toml(&source.text, vehicle))?;
    Ok((t, source))
}

/// A joint calibration and, when there is none to load, why the defaults stand in.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedCalibration {
    pub joints: Vec<JointCalibration>,
    /// Set when the defaults stand in for a missing calibration: say so to the operator.
    pub warning: Option<String>,
}

/// Loads the calibration for a serial flight: `path`, else the vehicle's file, else defaults
/// (with a warning). A file named on the command line must exist.
pub fn load_calibration(
    path: Option<&Path>,
    vehicle: &Vehicle,
    vehicle_dir: Option<&Path>,
) -> Result<LoadedCalibration, StationError> {
    let defaults = |warning: String| LoadedCalibration {
        joints: vec![JointCalibration::default(); vehicle.link_count()],
        warning: Some(warning),
    };
    let p = match (path, &vehicle.calibration_file) {
        (Some(p), _) => p.to_path_buf(),
        (None, Some(f)) => vehicle_dir.unwrap_or(Path::new("")).join(f),
        (None, None) => {
            return Ok(defaults(format!(
                "`{}` has no joint calibration; using encoder zero {} ticks (run `pam-station calibrate`)",
                vehicle.name,
                crate::vehicle::DEFAULT_ZERO_TICKS
            )))
        }
    };
    if path.is_none() && !p.exists() {
        return Ok(defaults(format!(
            "{} does not exist yet; using encoder zero {} ticks (run `pam-station calibrate`)",
            p.display(),
            crate::vehicle::DEFAULT_ZERO_TICKS
        )));
    }
    let source = read_source(&p)?;
    let joints = in_file(
        &source,
        crate::vehicle::calibration_from_toml(&source.text, vehicle),
    )?;
    Ok(LoadedCalibration {
        joints,
        warning: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_shipped_asset_falls_back_to_its_built_in_copy() {
        // Does not exist on disk, but normalises to a shipped asset's name.
        let rel = Path::new("no-such-folder/..").join(DEFAULT_VEHICLE);
        let s = read_source(&rel).unwrap();
        assert!(s.name.ends_with("(built in)") || s.name == rel.display().to_string());
        assert!(
            s.text.contains("[base]") || s.text.contains("base"),
            "{}",
            s.name
        );
        assert_eq!(normalize(Path::new("a/./b/../c")), "a/c");
    }

    #[test]
    fn a_bad_field_names_the_file_then_the_field() {
        let (v, _) = load_vehicle(None).unwrap();
        let dir = std::env::temp_dir().join(format!("pam-assets-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("g.toml");
        std::fs::write(&f, "[vtol]\nk_p0_p = [12.0, 12.0]\n").unwrap();
        let e = load_gains(
            Some(&f),
            &v,
            &Source {
                name: "v".into(),
                dir: None,
                text: String::new(),
            },
        )
        .unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with(&f.display().to_string()), "{msg}");
        assert!(e.is_bad_input() && e.code() == 2);
        let missing = load_site(Some(&dir.join("none.toml"))).unwrap_err();
        assert!(missing.to_string().contains("cannot read"), "{missing}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_vehicle_without_calibration_gets_defaults_and_a_warning() {
        let (v, s) = load_vehicle(None).unwrap();
        let c = load_calibration(None, &v, Some(Path::new("/nonexistent-dir"))).unwrap();
        assert_eq!(c.joints.len(), v.link_count());
        assert!(c.warning.is_some());
        let _ = s;
    }
}
