//! The tk3 boards LAAS's host knows (`rotorcraft_comm_codels.c`, `rc_devices`): how a `?`
//! reply is matched, each board's minimum revision and IMU scales (CONVENTIONS §6.1).

use std::fmt;

/// A tk3 board.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Device {
    /// One brushless controller reached directly, not a flight board.
    Mkbl,
    /// tk3-mikrokopter's flight board (the paper's MikroKopter).
    Mkfl,
    Flymu,
    /// tk3-paparazzi, a USB CDC board.
    Chimera,
    /// Motors only, no IMU.
    Teensy,
}

/// How a device string is matched: an optional single character of any kind (sscanf's
/// `%*c`), a literal, then a revision (`%lf`).
struct Pattern {
    skip_one: bool,
    literal: &'static str,
}

/// One row of the device table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceInfo {
    pub device: Device,
    /// The lowest revision LAAS's host accepts.
    pub min_revision: f64,
    /// Gyroscope scale [rad/s per LSB]; `None`: the board has no IMU.
    pub gyro_scale: Option<f64>,
    /// Accelerometer scale [m/s² per LSB].
    pub acc_scale: Option<f64>,
    /// Magnetometer scale [T per LSB].
    pub mag_scale: Option<f64>,
}

impl Device {
    /// In LAAS's order, which is the matching order.
    pub const ALL: [Device; 5] = [
        Device::Mkbl,
        Device::Mkfl,
        Device::Flymu,
        Device::Chimera,
        Device::Teensy,
    ];

    /// The name in a vehicle file and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mkbl => "mkbl",
            Self::Mkfl => "mkfl",
            Self::Flymu => "flymu",
            Self::Chimera => "chimera",
            Self::Teensy => "teensy",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == s)
    }

    fn pattern(self) -> Pattern {
        match self {
            Self::Mkbl => Pattern {
                skip_one: true,
                literal: "mkbl",
            },
            d => Pattern {
                skip_one: false,
                literal: d.name(),
            },
        }
    }

    /// The device table's row.
    pub fn info(self) -> DeviceInfo {
        let mk = |device, min_revision| DeviceInfo {
            device,
            min_revision,
            gyro_scale: Some(1e-3),
            acc_scale: Some(1e-3),
            mag_scale: Some(1e-8),
        };
        match self {
            Self::Mkbl => mk(self, 1.8),
            Self::Mkfl => mk(self, 1.8),
            Self::Flymu => mk(self, 1.8),
            Self::Chimera => DeviceInfo {
                device: self,
                min_revision: 1.1,
                // ±1000 °/s and ±8 g over 16 bits.
                gyro_scale: Some(1000.0 * std::f64::consts::PI / 180.0 / 32768.0),
                acc_scale: Some(8.0 * 9.81 / 32768.0),
                mag_scale: Some(1e-8),
            },
            Self::Teensy => DeviceInfo {
                device: self,
                min_revision: 1.1,
                gyro_scale: None,
                acc_scale: None,
                mag_scale: None,
            },
        }
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The ICRA-era mkfl (2016): revision 1.7, two ports, no `q`. LAAS's host of that time
/// (Release 1.5, commit 3eadf92) accepted only it.
pub const ICRA_MKFL_REVISION: f64 = 1.7;

/// A board that answered `?`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Identified {
    pub device: Device,
    pub revision: f64,
}

/// Why a `?` reply is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentError {
    #[error("unsupported hardware device `{0}'")]
    Unknown(String),
    #[error("{device} revision {revision} is too old: {min} or newer is required{}", if *device == Device::Mkfl && (*revision - 1.7).abs() < 1e-9 { " (an ICRA-era mkfl 1.7 is taken on its two ports: name the second one with [vtol] aux_port or --vtol-aux)" } else { "" })]
    TooOld {
        device: Device,
        revision: f64,
        min: f64,
    },
}

/// C's `strtod` prefix as `%lf` reads it (after skipping white space): sign, digits, an
/// optional fraction, an optional exponent. Returns the value and the bytes used; `None`
/// without a digit. (`1.8.1` reads as 1.8.)
fn scan_double(s: &[u8]) -> Option<f64> {
    let mut i = 0;
    while i < s.len() && s[i].is_ascii_whitespace() {
        i += 1;
    }
    let begin = i;
    if i < s.len() && (s[i] == b'+' || s[i] == b'-') {
        i += 1;
    }
    let int_start = i;
    while i < s.len() && s[i].is_ascii_digit() {
        i += 1;
    }
    let mut digits = i - int_start;
    if i < s.len() && s[i] == b'.' {
        let f = i + 1;
        let mut j = f;
        while j < s.len() && s[j].is_ascii_digit() {
            j += 1;
        }
        digits += j - f;
        if digits > 0 {
            i = j;
        }
    }
    if digits == 0 {
        return None;
    }
    if i < s.len() && (s[i] == b'e' || s[i] == b'E') {
        let mut j = i + 1;
        if j < s.len() && (s[j] == b'+' || s[j] == b'-') {
            j += 1;
        }
        let d = j;
        while j < s.len() && s[j].is_ascii_digit() {
            j += 1;
        }
        if j > d {
            i = j;
        }
    }
    std::str::from_utf8(&s[begin..i]).ok()?.parse().ok()
}

/// Matches a `?` reply (without its `?`) against one device's pattern; the revision if it
/// matches.
fn scan(device: Device, reply: &[u8]) -> Option<f64> {
    let p = device.pattern();
    let mut s = reply;
    if p.skip_one {
        s = s.get(1..)?;
    }
    let rest = s.strip_prefix(p.literal.as_bytes())?;
    scan_double(rest)
}

/// Identifies a board from its `?` reply (without the `?`, cut at its first NUL), as LAAS's
/// host does: the first device whose pattern matches; a revision below its minimum is
/// refused. With `icra`, an `mkfl` of revision [`ICRA_MKFL_REVISION`] is accepted too.
///
/// ```
/// # use pam_station::link::tk3::device::{identify, Device};
/// let id = identify(b"mkfl1.8.1", false).unwrap();
/// assert_eq!((id.device, id.revision), (Device::Mkfl, 1.8));
/// assert!(identify(b"mkfl1.7", false).is_err());
/// assert_eq!(identify(b"Xmkbl2.0", false).unwrap().device, Device::Mkbl);
/// ```
pub fn identify(reply: &[u8], icra: bool) -> Result<Identified, IdentError> {
    let end = reply.iter().position(|&b| b == 0).unwrap_or(reply.len());
    let reply = &reply[..end];
    for device in Device::ALL {
        let Some(revision) = scan(device, reply) else {
            continue;
        };
        let mut min = device.info().min_revision;
        if icra && device == Device::Mkfl {
            min = min.min(ICRA_MKFL_REVISION);
        }
        // Written as LAAS's `rev < min`, so that the check reads the same.
        if revision < min || revision.is_nan() {
            return Err(IdentError::TooOld {
                device,
                revision,
                min,
            });
        }
        return Ok(Identified { device, revision });
    }
    Err(IdentError::Unknown(
        String::from_utf8_lossy(reply).into_owned(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_device_table_matches_as_sscanf_does() {
        let ok = |s: &[u8]| identify(s, false).map(|i| (i.device, i.revision));
        assert_eq!(ok(b"mkfl1.8"), Ok((Device::Mkfl, 1.8)));
        assert_eq!(ok(b"flymu1.8"), Ok((Device::Flymu, 1.8)));
        assert_eq!(ok(b"chimera1.1"), Ok((Device::Chimera, 1.1)));
        assert_eq!(ok(b"teensy1.2"), Ok((Device::Teensy, 1.2)));
        assert_eq!(ok(b"mkfl 2"), Ok((Device::Mkfl, 2.0)));
        assert_eq!(ok(b"mkfl1.9rc"), Ok((Device::Mkfl, 1.9)));
        assert_eq!(ok(b"mkfl2e0x"), Ok((Device::Mkfl, 2.0)));
        assert_eq!(ok(b"mkfl.9e1"), Ok((Device::Mkfl, 9.0)));
        // %*c takes any one character, and mkbl needs it.
        assert_eq!(ok(b"1mkbl1.8"), Ok((Device::Mkbl, 1.8)));
        assert!(matches!(ok(b"mkbl1.8"), Err(IdentError::Unknown(_))));
        assert!(matches!(ok(b"mkfl"), Err(IdentError::Unknown(_))));
        assert!(matches!(ok(b"mkfl."), Err(IdentError::Unknown(_))));
        assert!(matches!(ok(b"MKFL1.8"), Err(IdentError::Unknown(_))));
        assert!(matches!(ok(b" mkfl1.8"), Err(IdentError::Unknown(_))));
        assert!(matches!(ok(b"hello"), Err(IdentError::Unknown(_))));
        assert!(matches!(ok(b""), Err(IdentError::Unknown(_))));
        assert!(matches!(
            ok(b"chimera1.0"),
            Err(IdentError::TooOld {
                device: Device::Chimera,
                ..
            })
        ));
        assert!(matches!(ok(b"mkfl1.7"), Err(IdentError::TooOld { .. })));
        assert_eq!(
            identify(b"mkfl1.7", true).map(|i| i.device),
            Ok(Device::Mkfl)
        );
        assert!(identify(b"mkfl1.6", true).is_err());
        assert_eq!(ok(b"mkfl1.8\0garbage"), Ok((Device::Mkfl, 1.8)));
    }

    #[test]
    fn the_scales_are_the_tables() {
        let c = Device::Chimera.info();
        assert!((c.gyro_scale.unwrap() * 32768.0 - 1000f64.to_radians()).abs() < 1e-12);
        assert!((c.acc_scale.unwrap() * 32768.0 - 8.0 * 9.81).abs() < 1e-12);
        assert_eq!(Device::Mkfl.info().acc_scale, Some(1e-3));
        assert_eq!(Device::Teensy.info().gyro_scale, None);
    }
}
