//! The command-line edge: reads files, parses flags, writes outputs, maps errors to exit codes
//! (CONVENTIONS §4: 0 success, 1 runtime failure, 2 bad input).

pub mod fly;
pub mod hil;
pub mod inspect;
pub mod nominal;
pub mod sim;
pub mod workflows;

use pam_station::flatness::Trajectory;
use pam_station::vehicle::{DescError, Gains, Vehicle};
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The default vehicle file, relative to the working directory.
pub const DEFAULT_VEHICLE: &str = "assets/vehicles/paper-2dof.toml";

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

/// A failure with its exit code.
#[derive(Debug)]
pub enum Fail {
    /// Exit 2: a flag, file or field, named in the message.
    BadInput(String),
    /// Exit 1.
    Runtime(String),
}

impl Fail {
    pub fn code(&self) -> i32 {
        match self {
            Fail::BadInput(_) => 2,
            Fail::Runtime(_) => 1,
        }
    }
}

impl fmt::Display for Fail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fail::BadInput(m) | Fail::Runtime(m) => f.write_str(m),
        }
    }
}

/// A text file, read from disk, or the built-in copy of a shipped asset.
pub struct Source {
    /// How to name it in messages.
    pub name: String,
    /// Its folder, to resolve relative references (the gains file of a vehicle).
    pub dir: Option<PathBuf>,
    pub text: String,
}

/// Reads `path`; a missing shipped asset falls back to its built-in copy.
pub fn read_source(path: &Path) -> Result<Source, Fail> {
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
            Err(Fail::BadInput(format!(
                "{}: cannot read: {e}",
                path.display()
            )))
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

fn desc_fail(source: &Source, e: DescError) -> Fail {
    Fail::BadInput(format!("{}: {e}", source.name))
}

/// Loads and validates a vehicle file (default: the paper's vehicle).
pub fn load_vehicle(path: Option<&Path>) -> Result<(Vehicle, Source), Fail> {
    let source = read_source(path.unwrap_or(Path::new(DEFAULT_VEHICLE)))?;
    let vehicle = Vehicle::from_toml(&source.text).map_err(|e| desc_fail(&source, e))?;
    Ok((vehicle, source))
}

/// Loads gains: `path`, or the file the vehicle names, relative to the vehicle file.
pub fn load_gains(
    path: Option<&Path>,
    vehicle: &Vehicle,
    vehicle_source: &Source,
) -> Result<(Gains, Source), Fail> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => vehicle_source
            .dir
            .clone()
            .unwrap_or_default()
            .join(&vehicle.gains_file),
    };
    let source = read_source(&path)?;
    let gains = Gains::from_toml(&source.text, vehicle).map_err(|e| desc_fail(&source, e))?;
    Ok((gains, source))
}

/// The default site file.
pub const DEFAULT_SITE: &str = "assets/sites/lab.toml";

/// Loads a site file (default: the lab).
pub fn load_site(path: Option<&Path>) -> Result<pam_station::vehicle::Site, Fail> {
    let source = read_source(path.unwrap_or(Path::new(DEFAULT_SITE)))?;
    pam_station::vehicle::Site::from_toml(&source.text).map_err(|e| desc_fail(&source, e))
}

/// Loads a trajectory: a preset name (`a`, `b`, `c`) or a path.
pub fn load_trajectory(spec: &str, vehicle: &Vehicle) -> Result<(Trajectory, Source), Fail> {
    let path = match spec {
        "a" | "b" | "c" => PathBuf::from(format!("assets/trajectories/{spec}.toml")),
        _ => PathBuf::from(spec),
    };
    let source = read_source(&path)?;
    let t = Trajectory::from_toml(&source.text, vehicle).map_err(|e| desc_fail(&source, e))?;
    Ok((t, source))
}

/// Checks a numeric flag: finite and within [min, ∞) (or (min, ∞) when `strict`).
pub fn check_flag(flag: &str, v: f64, min: f64, strict: bool) -> Result<f64, Fail> {
    let ok = v.is_finite() && if strict { v > min } else { v >= min };
    if ok {
        Ok(v)
    } else {
        let rel = if strict { "above" } else { "at least" };
        Err(Fail::BadInput(format!(
            "--{flag}: must be a finite number {rel} {min} (got {v})"
        )))
    }
}

/// Formats an f64 so that it parses back to the same value (shortest round-trip form).
pub fn push_num(out: &mut String, v: f64) {
    use std::fmt::Write;
    let _ = write!(out, "{v:?}");
}

/// Standard output, or a file written beside its final name and renamed when complete.
pub enum Output {
    Stdout(std::io::BufWriter<std::io::Stdout>),
    File {
        w: std::io::BufWriter<std::fs::File>,
        partial: PathBuf,
        path: PathBuf,
    },
    /// The reader went away (`| head`): stop writing, quietly.
    Closed,
}

impl Output {
    pub fn open(path: Option<&PathBuf>) -> Result<Self, Fail> {
        match path {
            None => Ok(Output::Stdout(std::io::BufWriter::new(std::io::stdout()))),
            Some(p) => {
                let mut partial = p.clone().into_os_string();
                partial.push(".partial");
                let partial = PathBuf::from(partial);
                let f = std::fs::File::create(&partial).map_err(|e| {
                    Fail::BadInput(format!("--out {}: cannot create: {e}", p.display()))
                })?;
                Ok(Output::File {
                    w: std::io::BufWriter::new(f),
                    partial,
                    path: p.clone(),
                })
            }
        }
    }

    pub fn write(&mut self, bytes: &[u8]) -> Result<(), Fail> {
        let r = match self {
            Output::Stdout(w) => w.write_all(bytes),
            Output::File { w, .. } => w.write_all(bytes),
            Output::Closed => return Ok(()),
        };
        self.check(r)
    }

    fn check(&mut self, r: std::io::Result<()>) -> Result<(), Fail> {
        match r {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
                *self = Output::Closed;
                Ok(())
            }
            Err(e) => Err(Fail::Runtime(format!("writing the CSV: {e}"))),
        }
    }

    pub fn finish(mut self) -> Result<(), Fail> {
        match &mut self {
            Output::Stdout(w) => {
                let r = w.flush();
                self.check(r)
            }
            Output::File { w, partial, path } => {
                w.flush()
                    .and_then(|()| w.get_ref().sync_all())
                    .map_err(|e| Fail::Runtime(format!("{}: {e}", partial.display())))?;
                std::fs::rename(&*partial, &*path)
                    .map_err(|e| Fail::Runtime(format!("{}: {e}", path.display())))
            }
            Output::Closed => Ok(()),
        }
    }
}
