//! pam-station: a ground station for protocentric aerial manipulators (PAMs).
//!
//! The data path flows one way: [`vehicle`] description → [`flatness`] (nominal states and
//! inputs, Sec. IV of the paper) → [`control`] (Sec. III) → [`flight`] (the real-time loop) →
//! [`link`] (the simulated vehicle, or the hardware over serial ports and motion capture through
//! the [`estimation`] UKF), with [`telemetry`] off the loop. [`station`] is the layer both
//! front-ends call, the command line and the window. `docs/architecture.md` draws it.

// `!(x > 0.0)` is how the math rejects NaN along with the bad values; index loops mirror the
// equations' subscripts.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

pub mod alloc_count;
pub mod analysis;
pub mod control;
pub mod estimation;
pub mod flatness;
pub mod flight;
pub mod hil;
pub mod identification;
pub mod link;
pub mod sim;
pub mod station;
pub mod telemetry;
pub mod vehicle;
