//! pam-station: a ground station for protocentric aerial manipulators (PAMs).
//!
//! The data path flows one way: [`vehicle`] description → [`flatness`] (nominal states and
//! inputs, Sec. IV of the paper) → control → link → telemetry → app. The later stages arrive
//! with their issues.

pub mod flatness;
pub mod sim;
pub mod vehicle;
