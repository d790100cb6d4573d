//! The vehicle file's `[vtol]` table: the tk3 board that flies the rotors (CONVENTIONS §6.1):
//! the device and its minimum revision, the motor ids and the reversed ones, the baud rate, the
//! stream rates and the IMU's calibration `out = M · (scale · raw + b)` (the scales are the
//! device table's and cannot be set here).

use super::error::{finite, DescError};
use serde::Deserialize;

/// The devices a `[vtol]` table may name (the link's device table, `link::tk3::device`).
pub const VTOL_DEVICES: [&str; 5] = ["mkbl", "mkfl", "flymu", "chimera", "teensy"];
/// The baud rates a tk3 host sets; 0 leaves a USB CDC board's alone.
pub const VTOL_BAUDS: [u32; 5] = [57_600, 115_200, 500_000, 2_000_000, 0];
/// The fastest stream a board sends [Hz].
pub const MAX_STREAM_HZ: f64 = 2000.0;
/// The spin-up ramp's default duration [s], and its longest.
pub const DEFAULT_RAMP_S: f64 = 3.0;
pub const MAX_RAMP_S: f64 = 30.0;

/// One sensor's calibration in the board's axes: M (row-major) and b [SI].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisCalibration {
    pub m: [[f64; 3]; 3],
    pub b: [f64; 3],
}

impl Default for AxisCalibration {
    fn default() -> Self {
        Self {
            m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            b: [0.0; 3],
        }
    }
}

/// The validated `[vtol]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct VtolConfig {
    /// One of [`VTOL_DEVICES`]; default `mkfl`.
    pub device: String,
    /// The lowest revision accepted; `None`: the device table's.
    pub min_revision: Option<f64>,
    /// The board's motor id of each rotor, in rotor order; default 1..=N.
    pub motor_ids: Vec<u8>,
    /// Rotors (1-based) that run reversed: negative speeds. Default: the rotors that spin
    /// about −z0.
    pub reversed: Vec<usize>,
    /// One of [`VTOL_BAUDS`]; default 500000.
    pub baud: u32,
    /// Stream rates [Hz]: IMU (default 1000), magnetometer (0: off), motors (100), battery (1).
    pub imu_hz: f64,
    pub mag_hz: f64,
    pub motor_hz: f64,
    pub battery_hz: f64,
    pub gyro: AxisCalibration,
    pub acc: AxisCalibration,
    pub mag: AxisCalibration,
    /// The ICRA-era two-port mkfl 1.7: its second port (motors, battery), when the board is one.
    pub aux_port: Option<String>,
    /// The spin-up ramp [s] from the slowest speed to ground idle (`rotors.thrust_min` a
    /// rotor) after every motor spins, before take-off (serial link only); 0: none. Default 3.
    pub ramp_s: f64,
}

impl VtolConfig {
    /// The defaults for a vehicle whose rotors spin as `spins` (+1 about +z0).
    pub fn default_for(spins: &[f64]) -> Self {
        Self {
            device: "mkfl".into(),
            min_revision: None,
            motor_ids: (1..=spins.len() as u8).collect(),
            reversed: spins
                .iter()
                .enumerate()
                .filter(|(_, s)| **s < 0.0)
                .map(|(k, _)| k + 1)
                .collect(),
            baud: 500_000,
            imu_hz: 1000.0,
            mag_hz: 0.0,
            motor_hz: 100.0,
            battery_hz: 1.0,
            gyro: AxisCalibration::default(),
            acc: AxisCalibration::default(),
            mag: AxisCalibration::default(),
            aux_port: None,
            ramp_s: DEFAULT_RAMP_S,
        }
    }

    /// Whether rotor `k` (0-based) runs reversed.
    pub fn is_reversed(&self, k: usize) -> bool {
        self.reversed.contains(&(k + 1))
    }
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(super) struct CalibrationFile {
    m: Option<[[f64; 3]; 3]>,
    b: Option<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct VtolFile {
    device: Option<String>,
    min_revision: Option<f64>,
    motor_ids: Option<Vec<u8>>,
    reversed: Option<Vec<usize>>,
    baud: Option<u32>,
    imu_hz: Option<f64>,
    mag_hz: Option<f64>,
    motor_hz: Option<f64>,
    battery_hz: Option<f64>,
    #[serde(default)]
    gyro: CalibrationFile,
    #[serde(default)]
    acc: CalibrationFile,
    #[serde(default)]
    mag: CalibrationFile,
    aux_port: Option<String>,
    ramp_s: Option<f64>,
}

fn calibration(field: &str, f: CalibrationFile) -> Result<AxisCalibration, DescError> {
    let mut c = AxisCalibration::default();
    if let Some(m) = f.m {
        for (i, row) in m.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                finite(&format!("vtol.{field}.m[{i}][{j}]"), *v)?;
            }
        }
        c.m = m;
    }
    if let Some(b) = f.b {
        for (i, v) in b.iter().enumerate() {
            finite(&format!("vtol.{field}.b[{i}]"), *v)?;
        }
        c.b = b;
    }
    Ok(c)
}

fn rate(field: &str, v: Option<f64>, default: f64) -> Result<f64, DescError> {
    let v = v.unwrap_or(default);
    if !(v.is_finite() && (0.0..=MAX_STREAM_HZ).contains(&v)) {
        return Err(DescError::new(
            format!("vtol.{field}"),
            format!("a rate from 0 (off) to {MAX_STREAM_HZ} Hz (got {v})"),
        ));
    }
    Ok(v)
}

impl VtolFile {
    /// Validates against the vehicle's `spins` (one per rotor).
    pub(super) fn validate(self, spins: &[f64]) -> Result<VtolConfig, DescError> {
        let d = VtolConfig::default_for(spins);
        let device = self.device.unwrap_or(d.device);
        if !VTOL_DEVICES.contains(&device.as_str()) {
            return Err(DescError::new(
                "vtol.device",
                format!(
                    "unknown device `{device}` (one of {})",
                    VTOL_DEVICES.join(", ")
                ),
            ));
        }
        if let Some(r) = self.min_revision {
            if !(r.is_finite() && r > 0.0) {
                return Err(DescError::new(
                    "vtol.min_revision",
                    format!("must be a positive number (got {r})"),
                ));
            }
        }
        let motor_ids = self.motor_ids.unwrap_or(d.motor_ids);
        if motor_ids.len() != spins.len() {
            return Err(DescError::new(
                "vtol.motor_ids",
                format!(
                    "{} ids for {} rotors: one per rotor, in rotor order",
                    motor_ids.len(),
                    spins.len()
                ),
            ));
        }
        for (k, &id) in motor_ids.iter().enumerate() {
            // tk3's M frames carry the id in 4 bits, and LAAS's host drives at most 8.
            if !(1..=8).contains(&id) {
                return Err(DescError::new(
                    format!("vtol.motor_ids[{k}]"),
                    format!("a motor id from 1 to 8 (got {id})"),
                ));
            }
            if motor_ids[..k].contains(&id) {
                return Err(DescError::new(
                    format!("vtol.motor_ids[{k}]"),
                    format!("motor id {id} is already used"),
                ));
            }
        }
        let reversed = self.reversed.unwrap_or(d.reversed);
        for (k, &r) in reversed.iter().enumerate() {
            if r == 0 || r > spins.len() {
                return Err(DescError::new(
                    format!("vtol.reversed[{k}]"),
                    format!("a rotor from 1 to {} (got {r})", spins.len()),
                ));
            }
        }
        let baud = self.baud.unwrap_or(d.baud);
        if !VTOL_BAUDS.contains(&baud) {
            return Err(DescError::new(
                "vtol.baud",
                format!(
                    "{baud} is not a tk3 rate (57600, 115200, 500000, 2000000, or 0 for a USB CDC board)"
                ),
            ));
        }
        if let Some(a) = &self.aux_port {
            if device != "mkfl" || a.trim().is_empty() {
                return Err(DescError::new(
                    "vtol.aux_port",
                    format!(
                        "the second port of the ICRA-era mkfl 1.7 board: a port path or usb:SERIAL, with device = \"mkfl\" (got `{a}` for `{device}`)"
                    ),
                ));
            }
        }
        let ramp_s = self.ramp_s.unwrap_or(d.ramp_s);
        if !(ramp_s.is_finite() && (0.0..=MAX_RAMP_S).contains(&ramp_s)) {
            return Err(DescError::new(
                "vtol.ramp_s",
                format!(
                    "the spin-up ramp's duration, from 0 (none) to {MAX_RAMP_S} s (got {ramp_s})"
                ),
            ));
        }
        Ok(VtolConfig {
            device,
            min_revision: self.min_revision,
            motor_ids,
            reversed,
            baud,
            imu_hz: rate("imu_hz", self.imu_hz, d.imu_hz)?,
            mag_hz: rate("mag_hz", self.mag_hz, d.mag_hz)?,
            motor_hz: rate("motor_hz", self.motor_hz, d.motor_hz)?,
            battery_hz: rate("battery_hz", self.battery_hz, d.battery_hz)?,
            gyro: calibration("gyro", self.gyro)?,
            acc: calibration("acc", self.acc)?,
            mag: calibration("mag", self.mag)?,
            aux_port: self.aux_port,
            ramp_s,
        })
    }
}
