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

/// A warning when the port's FTDI latency timer is above 1 ms (the arm bus).
pub fn latency_warning(port: &str) -> Option<String> {
    let ms = latency_timer_ms(port)?;
    (ms > 1).then(|| {
        format!(
            "{port}: FTDI latency timer is {ms} ms, which makes 250 Hz impossible; fix: {}",
            latency_fix(port)
        )
    })
}

fn latency_fix(port: &str) -> String {
    let name = std::path::Path::new(port)
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("ttyUSB0");
    format!("echo 1 | sudo tee /sys/bus/usb-serial/devices/{name}/latency_timer")
}

/// The baud rate to open a port at: a tk3 rate, or, for 0 (a USB CDC board, which ignores
/// it), 115200 so that the line is not hung up by B0.
pub fn open_baud(baud: u32) -> u32 {
    if baud == 0 {
        115_200
    } else {
        baud
    }
}

/// As LAAS's `mk_open_tty`: ASYNC_LOW_LATENCY is tried first (a pseudo-terminal or a CDC port
/// has no such setting, and passes), then an ftdi_sio port's latency timer above 1 ms is
/// refused with the one-line fix.
pub fn low_latency(port: &TTYPort, path: &str) -> Result<(), SerialError> {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        // struct serial_struct is 72 bytes on Linux; `flags` is the int at offset 16.
        const TIOCGSERIAL: libc::c_ulong = 0x541E;
        const TIOCSSERIAL: libc::c_ulong = 0x541F;
        const ASYNC_LOW_LATENCY: i32 = 1 << 13;
        let mut ss = [0i32; 18];
        let fd = port.as_raw_fd();
        // SAFETY: the buffer is as large as the kernel's serial_struct; a failure leaves it.
        let got = unsafe { libc::ioctl(fd, TIOCGSERIAL as _, ss.as_mut_ptr()) } == 0;
        if got && ss[4] & ASYNC_LOW_LATENCY == 0 {
            ss[4] |= ASYNC_LOW_LATENCY;
            // SAFETY: as above; the kernel reads the struct it wrote.
            let _ = unsafe { libc::ioctl(fd, TIOCSSERIAL as _, ss.as_ptr()) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = port;
    check_latency(path, latency_timer_ms(path), "the VTOL line", "500 Hz")
}

/// Refuses a port whose FTDI latency timer (`ms`, read from sysfs; `None`: not an FTDI port,
/// e.g. a pseudo-terminal or a CDC board) is above 1 ms: the default 16 ms makes `rate`
/// impossible on `line` (CONVENTIONS §6.1, §6.2: both buses).
pub fn check_latency(
    path: &str,
    ms: Option<u32>,
    line: &str,
    rate: &str,
) -> Result<(), SerialError> {
    match ms {
        Some(ms) if ms > 1 => Err(SerialError::Refused {
            port: path.to_string(),
            reason: format!(
                "FTDI latency timer is {ms} ms, at most 1 ms for {line} (16 ms makes {rate} impossible); fix: {}",
                latency_fix(path)
            ),
        }),
        _ => Ok(()),
    }
}

/// One serial port of this machine.
#[derive(Debug, Clone, PartialEq)]
pub struct PortInfo {
    pub path: String,
    /// A USB adapter's ids and names.
    pub usb: Option<UsbIds>,
}

/// A USB serial adapter's vendor and product ids, serial number, maker and product.
#[derive(Debug, Clone, PartialEq)]
pub struct UsbIds {
    pub vid: u16,
    pub pid: u16,
    pub serial: Option<String>,
    pub maker: Option<String>,
    pub product: Option<String>,
}

/// The serial ports of this machine. Without libudev, serialport scans sysfs, and it panics
/// where `/sys/class/tty` is absent (a container): that is checked first.
pub fn list_ports() -> Result<Vec<PortInfo>, String> {
    #[cfg(target_os = "linux")]
    if !std::path::Path::new("/sys/class/tty").is_dir() {
        return Err("/sys/class/tty is absent: no serial ports can be listed here".into());
    }
    let ports = serialport::available_ports().map_err(|e| e.to_string())?;
    Ok(ports
        .into_iter()
        .map(|p| PortInfo {
            path: p.port_name,
            usb: match p.port_type {
                serialport::SerialPortType::UsbPort(u) => Some(UsbIds {
                    vid: u.vid,
                    pid: u.pid,
                    serial: u.serial_number,
                    maker: u.manufacturer,
                    product: u.product,
                }),
                _ => None,
            },
        })
        .collect())
}

/// The serial ports of this machine, for the GUI.
pub fn available_ports() -> Vec<String> {
    list_ports()
        .map(|v| v.into_iter().map(|p| p.path).collect())
        .unwrap_or_default()
}

/// A port named by its path, or by its USB adapter's serial number (`usb:SERIAL`).
pub fn resolve_port(name: &str) -> Result<String, SerialError> {
    let Some(serial) = name.strip_prefix("usb:") else {
        return Ok(name.to_string());
    };
    let ports = list_ports().map_err(|reason| SerialError::Open {
        port: name.to_string(),
        reason,
    })?;
    ports
        .into_iter()
        .find(|p| {
            p.usb
                .as_ref()
                .is_some_and(|u| u.serial.as_deref() == Some(serial))
        })
        .map(|p| p.path)
        .ok_or_else(|| SerialError::Open {
            port: name.to_string(),
            reason: format!(
                "no USB serial adapter with serial number `{serial}` (`pam-station ports` lists them)"
            ),
        })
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
        /// The device end: called with each write, and with nothing on a read that finds
        /// nothing; pushes its replies.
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
                // A read gives the device its turn too (a board streams unasked).
                (self.respond)(&[], &mut self.incoming);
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
