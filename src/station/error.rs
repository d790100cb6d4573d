//! The station's one error type: bad input (a flag, file or field, named in the message) or a
//! runtime failure. The front-ends map it to what they show: the command line to its exit code
//! (CONVENTIONS §4: 2 bad input, 1 runtime failure), the window to a message.

use crate::vehicle::DescError;

/// What went wrong, with what to name in the message.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// A description file that does not validate: the file, then the field and the reason.
    #[error("{file}: {error}")]
    File { file: String, error: DescError },
    /// A file that cannot be read.
    #[error("{file}: cannot read: {error}")]
    Read { file: String, error: std::io::Error },
    /// Any other bad input: a flag or a field, named in the message.
    #[error("{0}")]
    BadInput(String),
    /// A failure at run time: a thread that could not start, a port gone, a write that failed.
    #[error("{0}")]
    Runtime(String),
}

impl StationError {
    /// True for bad input (the operator can mend it), false for a runtime failure.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, StationError::Runtime(_))
    }

    /// The command line's exit code: 2 for bad input, 1 for a runtime failure.
    pub fn code(&self) -> i32 {
        if self.is_bad_input() {
            2
        } else {
            1
        }
    }
}
