//! The station: the one layer both front-ends call, the command line (`cli/`) and the window
//! (`app/`). It turns files into a flight and a flight into a report:
//!
//! - [`assets`]: the description files (vehicle, gains, site, trajectory, calibration), read
//!   from disk or from the built-in copies, each error naming the file and the field;
//! - [`setup`]: one flight ([`FlightSetup`]) and its record's metadata ([`RecordMeta`]);
//! - [`connect`]: which vehicle, and the link to it ([`LinkChoice`], [`AnyLink`]);
//! - [`readiness`]: the arming checks and the plan they approve;
//! - [`request`]: a flight as the operator asks for it ([`FlightRequest`] → [`prepare`] →
//!   [`PreparedFlight`]), every file read once, the setup and record metadata derived once;
//! - [`run`]: the one way to fly ([`PreparedFlight::start`] → [`RunningFlight`] →
//!   [`FlightOutcome`]), whose handle never blocks its caller;
//! - [`report`]: one [`RunSummary`], as `fly --json` prints it and `inspect` reads it back;
//! - [`compare`]: the paper's Table II in simulation;
//! - [`figures`]: figures from records and sweeps (SVG, PNG);
//! - [`sweep`]: parameter studies over seeds, imperfection sizes, gains and the task;
//! - [`calibration`]: the joint calibration's maths;
//! - [`identify`]: the identification flight that identifies the mass properties, and the
//!   identified-parameters file a flight applies;
//! - [`goto`]: click to fly's targets and waypoint files, planned into transfers and one
//!   whole flight (nothing flies).
//!
//! Below it: `flight` (the loop), `link` (the seam to the vehicle), `telemetry`, and the pure
//! maths (`vehicle`, `flatness`, `control`, `sim`, `estimation`). `docs/architecture.md` draws
//! the layers.

pub mod assets;
pub mod calibration;
pub mod compare;
pub mod connect;
mod error;
pub mod faults;
pub mod figures;
pub mod flights;
pub mod goto;
pub mod identify;
pub mod readiness;
pub mod replay;
pub mod report;
pub mod request;
pub mod run;
pub mod setup;
pub mod stability;
pub mod step;
pub mod sweep;
pub mod workflows;

pub use assets::{
    load_calibration, load_gains, load_published_gains, load_site, load_trajectory, load_vehicle,
    read_source, LoadedCalibration, Source, DEFAULT_SITE, DEFAULT_VEHICLE,
};
pub use connect::{connect, sim_link, AnyLink, Connected, LinkChoice};
pub use error::StationError;
pub use faults::parse_fault;
pub use readiness::{readiness, readiness_cached, PlanChecks, Readiness};
pub use report::RunSummary;
pub use request::{
    prepare, FlightRequest, IdentifiedInput, Input, JointsInput, PreparedFlight, TaskInput,
};
pub use run::{FlightOutcome, RunningFlight, StartFailed, StartOptions};
pub use setup::{
    companion, is_rrd, on_off, text_record_path, FlightSetup, LinkKind, Pacing, RecordMeta,
    RecordedMeta, DEFAULT_RATES,
};

/// Whether two paths name the same existing file (same device and inode: symbolic and hard
/// links included). A path that does not exist is no file's other name.
pub fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// Refuses an output path that is one of the inputs (writing it would destroy the input);
/// `flag` names the output in the message (`--out`, the window's field).
pub fn refuse_overwrite(
    flag: &str,
    out: &std::path::Path,
    inputs: &[std::path::PathBuf],
) -> Result<(), StationError> {
    match inputs.iter().find(|i| same_file(out, i)) {
        Some(i) => Err(StationError::BadInput(format!(
            "{flag} {}: is the input {}; writing it would destroy it (choose another path)",
            out.display(),
            i.display()
        ))),
        None => Ok(()),
    }
}

/// Reads a flight record; an `.rrd` is read through its companion text record.
pub fn load_record(path: &std::path::Path) -> Result<crate::telemetry::Record, StationError> {
    let text = text_record_path(path);
    if is_rrd(path) && !text.exists() {
        return Err(StationError::BadInput(format!(
            "{}: no companion record {} beside it (inspect reads that one)",
            path.display(),
            text.display()
        )));
    }
    crate::telemetry::read_record_file(&text)
        .map_err(|e| StationError::BadInput(format!("{}: {e}", text.display())))
}
