//! Serial ports: opening one (exclusively), the FTDI latency timer, the ports of this machine,
//! and the small [`Port`] trait the I/O loops are written against, so that their protocol logic
//! runs against an in-memory port in the tests.

use super::SerialError;
use serialport::{SerialPort, TTYPort};
use std::io::{Read, Write};
use std::time::Duration;

/// A byte stream to a device. A read that finds nothing within the port's timeout returns an
/// error of kind `TimedOut`; any other error means the port is gone.
pub trait Port: Read + Write + Send {
    /// Drops what has been received but not read yet.
    fn clear_input(&mut self) {}
}

impl Port for TTYPort {
    fn clear_input(&mut self) {
        let _ = self.clear(serialport::ClearBuffer::Input);
    }
}

/// The port went away (unplugged, or the other end closed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortGone;

/// Opens `port` at `baud` with a 1 ms read timeout.
pub fn open(port: &str, baud: u32) -> Result<TTYPort, SerialError> {
    // Exclusive by default: a second station cannot open a vehicle that is being flown.
    serialport::new(port, baud)
        .timeout(Duration::from_millis(1))
        .open_native()
        .map_err(|e| SerialError::Open {
            port: port.to_string(),
            reason: match e.kind() {
                serialport::ErrorKind::NoDevice => {
                    format!("{e} (unplugged, or already in use by another program)")
                }
                _ => e.to_string(),
            },
        })
}

/// On Linux, the FTDI latency timer of a USB serial port [ms], if it has one.
pub fn latency_timer_ms(port: &str) -> Option<u32> {
    let name = std::path::Path::new(port).file_name()?.to_str()?;
    let path = format!("/sys/bus/usb-serial/devices/{name}/latency_timer");
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// A warning when the port's FTDI latency timer is above 1 ms.
pub fn latency_warning(port: &str) -> Option<String> {
    let ms = latency_timer_ms(port)?;
    (ms > 1).then(|| {
        let name = std::path::Path::new(port)
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("ttyUSB0");
        format!(
            "{port}: FTDI latency timer is {ms} ms, which makes 250 Hz impossible; fix: echo 1 | sudo tee /sys/bus/usb-serial/devices/{name}/latency_timer"
        )
    })
}

/// The serial ports of this machine, for the GUI.
pub fn available_ports() -> Vec<String> {
    serialport::available_ports()
        .map(|v| v.into_iter().map(|p| p.port_name).collect())
        .unwrap_or_default()
}

/// An in-memory port for the tests: what the station writes is logged and handed to a
/// responder (the emulated device), whose replies the station then reads. Nothing waits: a read
/// with nothing to read times out at once.
#[cfg(test)]
pub(crate) mod mem {
    use std::collections::VecDeque;
    use std::io::{Error, ErrorKind, Read, Result, Write};

    pub struct MemPort<F> {
        /// Every byte the station wrote, in order.
        pub written: Vec<u8>,
        /// Bytes waiting to be read by the station.
        pub incoming: VecDeque<u8>,
        /// The device end: called with each write, pushes its replies.
        pub respond: F,
        /// The port is gone: reads and writes fail.
        pub gone: bool,
    }

    impl<F: FnMut(&[u8], &mut VecDeque<u8>)> MemPort<F> {
        pub fn new(respond: F) -> Self {
            Self {
                written: Vec::new(),
                incoming: VecDeque::new(),
                respond,
                gone: false,
            }
        }
    }

    impl<F: FnMut(&[u8], &mut VecDeque<u8>)> Read for MemPort<F> {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize> {
            if self.gone {
                return Err(Error::from(ErrorKind::BrokenPipe));
            }
            if self.incoming.is_empty() {
                return Err(Error::from(ErrorKind::TimedOut));
            }
            let n = buf.len().min(self.incoming.len());
            for (d, s) in buf.iter_mut().zip(self.incoming.drain(..n)) {
                *d = s;
            }
            Ok(n)
        }
    }

    impl<F: FnMut(&[u8], &mut VecDeque<u8>)> Write for MemPort<F> {
        fn write(&mut self, buf: &[u8]) -> Result<usize> {
            if self.gone {
                return Err(Error::from(ErrorKind::BrokenPipe));
            }
            self.written.extend_from_slice(buf);
            (self.respond)(buf, &mut self.incoming);
            Ok(buf.len())
        }
        fn flush(&mut self) -> Result<()> {
            Ok(())
        }
    }

    impl<F: FnMut(&[u8], &mut VecDeque<u8>) + Send> super::Port for MemPort<F> {
        fn clear_input(&mut self) {
            self.incoming.clear();
        }
    }
}
