//! The integration tests, gathered in one binary (issue 29): one link of the dependency tree
//! instead of one per file. The real-time flights over the HIL's pseudo-terminals stay in their
//! own binary (`tests/hil.rs`), so that no other test shares the two cores with them.
//!
//! Each module was a file of its own in `tests/`; the tests run as `it::<module>::<name>`, for
//! example `cargo test --release --test it flight::`.

#[path = "../common/mod.rs"]
mod common;

mod alloc;
mod analysis;
mod arm_bus;
mod cli;
mod dual;
mod flatness;
mod flight;
mod identify;
mod lag;
mod lagrangian;
mod sim_agreement;
mod station;
mod telemetry;
mod threads;
mod thrust;
mod tk3;
