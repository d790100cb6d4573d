//! The command-line edge: reads files, parses flags, writes outputs, maps errors to exit codes
//! (CONVENTIONS §4: 0 success, 1 runtime failure, 2 bad input).

pub mod fly;
pub mod goto;
pub mod hil;
pub mod identify;
pub mod inspect;
pub mod link_args;
pub mod nominal;
pub mod plot;
pub mod ports;
pub mod progress;
pub mod replay;
pub mod sim;
pub mod sweep;
pub mod tk3;
pub mod tune;
pub mod workflows;

pub use pam_station::station::{
    load_gains, load_site, load_trajectory, load_vehicle, read_source, StationError as Fail,
};
use std::io::Write;
use std::path::PathBuf;

/// The motion capture's axes, as `--axes` names them.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AxesArg {
    /// Motive's default: Y up.
    YUp,
    /// Z up, x forward.
    ZUp,
    /// Already north-east-down.
    Ned,
}

impl From<AxesArg> for pam_station::link::natnet::Axes {
    fn from(a: AxesArg) -> Self {
        use pam_station::link::natnet::Axes;
        match a {
            AxesArg::YUp => Axes::YUp,
            AxesArg::ZUp => Axes::ZUp,
            AxesArg::Ned => Axes::Ned,
        }
    }
}

/// A switch flag's value (`--thrust-estimator on|off`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnOff {
    On,
    Off,
}

impl OnOff {
    pub fn is_on(self) -> bool {
        self == OnOff::On
    }
}

/// `--lag-compensation`'s value: `none`, `all`, or a list of `servo`, `rotor`, `latency`.
pub fn parse_lag(text: &str) -> Result<pam_station::flight::LagCompensation, String> {
    pam_station::flight::LagCompensation::parse(text)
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

pub use pam_station::station::setup::{MAX_RATE_HZ, MIN_RATE_HZ};

/// Checks a rate flag [Hz]: finite and within [[`MIN_RATE_HZ`], [`MAX_RATE_HZ`]].
pub fn check_rate(flag: &str, v: f64) -> Result<f64, Fail> {
    if v.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&v) {
        Ok(v)
    } else {
        Err(Fail::BadInput(format!(
            "--{flag}: a rate from {MIN_RATE_HZ} to {MAX_RATE_HZ} Hz (got {v:?})"
        )))
    }
}

/// Checks a time flag [s]: finite, at least 0 and at most `max`.
pub fn check_time(flag: &str, v: f64, max: f64) -> Result<f64, Fail> {
    let v = check_flag(flag, v, 0.0, false)?;
    if v > max {
        return Err(Fail::BadInput(format!(
            "--{flag}: at most {max} s (got {v:?})"
        )));
    }
    Ok(v)
}

pub use pam_station::station::refuse_overwrite;

/// `--identified F` / `--no-identified` as the request takes them.
pub fn identified_input(
    file: &Option<PathBuf>,
    off: bool,
) -> pam_station::station::IdentifiedInput {
    use pam_station::station::IdentifiedInput;
    match (file, off) {
        (_, true) => IdentifiedInput::Off,
        (Some(p), false) => IdentifiedInput::File(p.clone()),
        (None, false) => IdentifiedInput::Auto,
    }
}

/// A flight flown by [`fly_recorded`], read back.
pub struct Flown {
    /// The station's model of the vehicle as flown (identified values applied).
    pub vehicle: pam_station::vehicle::Vehicle,
    pub gains: pam_station::vehicle::Gains,
    /// A goto's plan, on that model ([`pam_station::station::TaskInput::Goto`]).
    pub goto: Option<pam_station::station::goto::GotoPlan>,
    pub outcome: pam_station::station::FlightOutcome,
    pub record: pam_station::telemetry::Record,
}

/// Flies `request` recorded to `keep` (the operator's `--record`) or to a scratch record named
/// for `tag` and removed after, and reads the record back: what `goto --fly` and `tune --step
/// --fly` measure from, with the station's model of the vehicle and the gains as flown.
/// Warnings go to standard error.
pub fn fly_recorded(
    mut request: pam_station::station::FlightRequest,
    keep: Option<&std::path::Path>,
    tag: &str,
) -> Result<Flown, Fail> {
    let scratch = std::env::temp_dir().join(format!("pam-{tag}-{}.rec", std::process::id()));
    let path = keep.map_or_else(|| scratch.clone(), std::path::Path::to_path_buf);
    request.record = Some(path.clone());
    let mut prepared = pam_station::station::prepare(request)?;
    for w in &prepared.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(u) = &prepared.identified {
        eprintln!("identified: flying the values of {}", u.source.name);
    }
    let goto = prepared.goto.take();
    let (vehicle, gains) = (prepared.setup.vehicle.clone(), prepared.setup.gains.clone());
    let outcome = prepared.fly()?;
    let read = outcome
        .record
        .as_deref()
        .map(pam_station::telemetry::read_record_file);
    if keep.is_none() {
        let _ = std::fs::remove_file(&scratch);
    }
    let record = match read {
        Some(Ok(r)) => r,
        Some(Err(e)) => return Err(Fail::Runtime(format!("{}: {e}", path.display()))),
        None => {
            return Err(Fail::Runtime(format!(
                "the flight's record was not written: {}",
                outcome.record_error.as_deref().unwrap_or("no reason given")
            )))
        }
    };
    Ok(Flown {
        vehicle,
        gains,
        goto,
        outcome,
        record,
    })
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
                if p.is_dir() {
                    return Err(Fail::BadInput(format!(
                        "--out {}: is a directory; name a file",
                        p.display()
                    )));
                }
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

    /// Stops writing after a failure: standard output gets what was written so far, a file's
    /// partial copy is removed (the final name is never written).
    pub fn abandon(self) {
        match self {
            Output::Stdout(mut w) => {
                let _ = w.flush();
            }
            Output::File { w, partial, .. } => {
                drop(w);
                let _ = std::fs::remove_file(partial);
            }
            Output::Closed => {}
        }
    }

    pub fn finish(mut self) -> Result<(), Fail> {
        match &mut self {
            Output::Stdout(w) => {
                let r = w.flush();
                self.check(r)
            }
            Output::File { w, partial, path } => {
                let done = w
                    .flush()
                    .and_then(|()| w.get_ref().sync_all())
                    .map_err(|e| Fail::Runtime(format!("{}: {e}", partial.display())))
                    .and_then(|()| {
                        std::fs::rename(&*partial, &*path)
                            .map_err(|e| Fail::Runtime(format!("--out {}: {e}", path.display())))
                    });
                if done.is_err() {
                    // Nothing half-written is left behind; the final name was never touched.
                    let _ = std::fs::remove_file(&*partial);
                }
                done
            }
            Output::Closed => Ok(()),
        }
    }
}
