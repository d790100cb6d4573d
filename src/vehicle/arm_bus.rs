//! The arm bus a vehicle file names (`[arm_bus]`): its Dynamixel protocol and baud rate, and the
//! servo models the station drives with their model numbers (CONVENTIONS §6.2). Pure data.

use super::error::DescError;

/// The Dynamixel protocol of an arm bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ArmProtocol {
    /// Protocol 1.0: the stock MX firmware, wheel mode, no bus watchdog.
    V1,
    /// Protocol 2.0: the MX(2.0) firmware, velocity mode, a bus watchdog.
    #[default]
    V2,
}

impl ArmProtocol {
    /// As the vehicle file and the command line write it: `1.0` or `2.0`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::V1 => "1.0",
            Self::V2 => "2.0",
        }
    }

    /// Parses `1.0`/`1` or `2.0`/`2`.
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "1.0" | "1" => Some(Self::V1),
            "2.0" | "2" => Some(Self::V2),
            _ => None,
        }
    }

    /// The other protocol.
    pub fn other(&self) -> Self {
        match self {
            Self::V1 => Self::V2,
            Self::V2 => Self::V1,
        }
    }
}

impl std::fmt::Display for ArmProtocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The MX servos the arm bus drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ServoModel {
    Mx28,
    Mx64,
    Mx106,
}

impl ServoModel {
    pub const ALL: [ServoModel; 3] = [Self::Mx28, Self::Mx64, Self::Mx106];

    /// The model's name, as the vehicle file writes it: `MX-28`, `MX-64`, `MX-106`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Mx28 => "MX-28",
            Self::Mx64 => "MX-64",
            Self::Mx106 => "MX-106",
        }
    }

    /// Parses a name (`MX-64`, case and a missing dash forgiven).
    pub fn parse(s: &str) -> Option<Self> {
        let n = s.trim().to_ascii_uppercase().replace('-', "");
        Self::ALL
            .into_iter()
            .find(|m| m.name().replace('-', "") == n)
    }

    /// The model number a servo of this model reports under `protocol` (CONVENTIONS §6.2): under
    /// 1.0 the stock firmware's (29, 310, 320), under 2.0 the MX(2.0) firmware's (30, 311, 321).
    ///
    /// ```
    /// # use pam_station::vehicle::{ArmProtocol, ServoModel};
    /// assert_eq!(ServoModel::Mx64.model_number(ArmProtocol::V1), 310);
    /// assert_eq!(ServoModel::Mx64.model_number(ArmProtocol::V2), 311);
    /// ```
    pub fn model_number(&self, protocol: ArmProtocol) -> u16 {
        let v1 = match self {
            Self::Mx28 => 29,
            Self::Mx64 => 310,
            Self::Mx106 => 320,
        };
        match protocol {
            ArmProtocol::V1 => v1,
            ArmProtocol::V2 => v1 + 1,
        }
    }

    /// The model and firmware protocol of a model number, if it is one of these.
    ///
    /// ```
    /// # use pam_station::vehicle::{ArmProtocol, ServoModel};
    /// assert_eq!(ServoModel::from_number(30), Some((ServoModel::Mx28, ArmProtocol::V2)));
    /// assert_eq!(ServoModel::from_number(1020), None); // an XM430
    /// ```
    pub fn from_number(number: u16) -> Option<(Self, ArmProtocol)> {
        Self::ALL.into_iter().find_map(|m| {
            [ArmProtocol::V1, ArmProtocol::V2]
                .into_iter()
                .find(|p| m.model_number(*p) == number)
                .map(|p| (m, p))
        })
    }
}

/// A model number as a person reads it: `MX-64 (2.0 firmware, model 311)`, or `model 1020`.
pub fn describe_model_number(number: u16) -> String {
    match ServoModel::from_number(number) {
        Some((m, ArmProtocol::V1)) => format!("{} (stock 1.0 firmware, model {number})", m.name()),
        Some((m, ArmProtocol::V2)) => format!("{}(2.0) (model {number})", m.name()),
        None => format!("model {number}, not an MX servo the station drives"),
    }
}

/// Default arm-bus rate [bps]: 1 Mbps, what a 250 Hz cycle needs.
pub const DEFAULT_ARM_BAUD: u32 = 1_000_000;

/// The arm bus of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArmBusSpec {
    /// The servos' protocol, default 2.0.
    pub protocol: ArmProtocol,
    /// The bus's rate [bps], default 1 000 000.
    pub baud: u32,
}

impl Default for ArmBusSpec {
    fn default() -> Self {
        Self {
            protocol: ArmProtocol::V2,
            baud: DEFAULT_ARM_BAUD,
        }
    }
}

/// `[arm_bus]` of a vehicle file.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ArmBusFile {
    protocol: String,
    baud: Option<u32>,
}

impl ArmBusFile {
    pub(super) fn validate(self) -> Result<ArmBusSpec, DescError> {
        let protocol = ArmProtocol::parse(&self.protocol).ok_or_else(|| {
            DescError::new(
                "arm_bus.protocol",
                format!(
                    "`{}` is not a Dynamixel protocol: \"1.0\" (the stock MX firmware) or \"2.0\" (MX(2.0))",
                    self.protocol
                ),
            )
        })?;
        let baud = self.baud.unwrap_or(DEFAULT_ARM_BAUD);
        if baud == 0 {
            return Err(DescError::new("arm_bus.baud", "must be positive [bps]"));
        }
        Ok(ArmBusSpec { protocol, baud })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_numbers_of_both_firmwares() {
        let table = [
            (ServoModel::Mx28, 29, 30),
            (ServoModel::Mx64, 310, 311),
            (ServoModel::Mx106, 320, 321),
        ];
        for (m, v1, v2) in table {
            assert_eq!(m.model_number(ArmProtocol::V1), v1);
            assert_eq!(m.model_number(ArmProtocol::V2), v2);
            assert_eq!(ServoModel::from_number(v1), Some((m, ArmProtocol::V1)));
            assert_eq!(ServoModel::from_number(v2), Some((m, ArmProtocol::V2)));
            assert_eq!(ServoModel::parse(m.name()), Some(m));
        }
        assert_eq!(ServoModel::parse("mx64"), Some(ServoModel::Mx64));
        assert_eq!(ServoModel::parse("XL-320"), None);
        assert_eq!(ServoModel::from_number(12), None);
        assert!(describe_model_number(311).contains("MX-64(2.0)"));
    }

    #[test]
    fn protocols_parse_or_are_named() {
        assert_eq!(ArmProtocol::parse("1.0"), Some(ArmProtocol::V1));
        assert_eq!(ArmProtocol::parse("2"), Some(ArmProtocol::V2));
        assert_eq!(ArmProtocol::parse("3.0"), None);
        assert_eq!(ArmProtocol::V1.other(), ArmProtocol::V2);
        let e = ArmBusFile {
            protocol: "1.5".into(),
            baud: None,
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("arm_bus.protocol"), "{e}");
    }
}
