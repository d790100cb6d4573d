//! LAAS's tk3, the VTOL line's protocol, byte for byte (CONVENTIONS §6.1,
//! `docs/protocol-vtol.md`). Each layer in its own file, after LAAS's host
//! (`rotorcraft-genom3`):
//! - [`codec`]: the framing (`tty.c`'s `mk_send_msg`, `mk_recv_msg`) and the message layer's
//!   types at their lengths, the velocity word;
//! - [`device`]: the boards (`rc_devices`): matching a `?` reply, minimum revisions, IMU scales;
//! - [`sync`]: time from sequence numbers (`mk_get_ts`) and measured stream rates;
//! - [`inbound`]: the host's message layer (`mk_comm_recv_msg`): scaled, stamped, counted;
//! - [`monitor`]: the watch on the streams' rates and the motors' flags, as the flight's.
//!
//! All of it is pure (time is passed in) and allocation-free; the station's I/O thread and the
//! HIL's emulated board (`hil::tk3_board`) share it.

pub mod codec;
pub mod connect;
pub mod device;
pub mod inbound;
pub mod monitor;
pub mod sync;

#[cfg(test)]
mod tests;
