//! The flags that choose the vehicle a command flies, shared by every command that flies one
//! (`fly`, `identify`): `--link` and the serial link's ports, where the state comes from, the
//! motion capture, the HIL's truth, and the joint calibration. One parser, one set of errors.

use super::{AxesArg, Fail};
use pam_station::link::natnet::{BodySelector, Plausibility, ReceiverConfig};
use pam_station::link::StatePath;
use pam_station::sim::{Imperfections, ModelKind};
use pam_station::station::{self, LinkChoice};
use pam_station::vehicle::Vehicle;
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkArg {
    /// The in-process simulated vehicle.
    Sim,
    /// Serial ports: the VTOL (`--vtol`) and the arm bus (`--arm`), e.g. from `pam-station hil`.
    Serial,
}

#[derive(clap::Args, Debug, Clone)]
pub struct LinkArgs {
    /// Which vehicle flies.
    #[arg(long, value_enum, default_value = "sim")]
    pub link: LinkArg,
    /// The VTOL's serial port (with `--link serial`): a path, or `usb:SERIAL`.
    #[arg(long, value_name = "PATH")]
    pub vtol: Option<String>,
    /// The ICRA-era board's second port (`mkfl1.7`: motors and battery), over the vehicle
    /// file's `[vtol] aux_port` (with `--link serial`).
    #[arg(long, value_name = "PATH")]
    pub vtol_aux: Option<String>,
    /// The arm bus's serial port (with `--link serial`).
    #[arg(long, value_name = "PATH")]
    pub arm: Option<String>,
    /// Joint calibration file (with `--link serial`) [default: the one the vehicle names].
    #[arg(long, value_name = "F")]
    pub calibration: Option<PathBuf>,
    /// Where the base's state comes from [default: `sim` with `--link sim`; `mocap` with
    /// `--link serial`, the real rig's chain, which needs `--natnet`]. With `--link sim`,
    /// `mocap` is the simulated cameras and IMU through the UKF. `--state sim` over
    /// `--link serial` flies on the HIL's stand-in pose and needs `--truth`.
    #[arg(long, value_enum)]
    pub state: Option<StatePath>,
    /// With `--link serial`: the HIL's truth side channel (it prints `truth: 127.0.0.1:Q`):
    /// the ground truth to measure the error against, and the stand-in pose that `--state sim`
    /// flies on. A real board streams neither.
    #[arg(long, value_name = "ADDR")]
    pub truth: Option<std::net::SocketAddr>,
    /// With `--state mocap` over `--link serial`: the NatNet server's command address (Motive:
    /// HOST:1510; the HIL prints its own). Its frames are received unicast on an ephemeral port.
    #[arg(long, value_name = "ADDR")]
    pub natnet: Option<std::net::SocketAddr>,
    /// With `--natnet`: receive the frames from this multicast group on port 1511 instead
    /// (Motive's multicast default is 239.255.42.99).
    #[arg(long, value_name = "GROUP")]
    pub natnet_multicast: Option<std::net::Ipv4Addr>,
    /// With `--natnet`: the rigid body to follow, by name or by ID.
    #[arg(long, default_value = "pam", value_name = "NAME|ID")]
    pub body: String,
    /// With `--natnet`: the motion capture's axes.
    #[arg(long, value_enum, default_value = "y-up")]
    pub axes: AxesArg,
}

impl LinkArgs {
    /// Where the state comes from: over serial the real rig's chain (motion capture + the
    /// board's IMU) unless the stand-in pose is asked for.
    pub fn state(&self) -> StatePath {
        self.state.unwrap_or(match self.link {
            LinkArg::Sim => StatePath::Sim,
            LinkArg::Serial => StatePath::Mocap,
        })
    }

    pub fn is_serial(&self) -> bool {
        self.link == LinkArg::Serial
    }

    /// The loop's clock for this link: a serial vehicle flies in real time, the simulator as
    /// fast as it computes.
    pub fn clock(&self) -> pam_station::flight::runner::Clock {
        match self.link {
            LinkArg::Serial => pam_station::flight::runner::Clock::Wall,
            LinkArg::Sim => pam_station::flight::runner::Clock::Virtual,
        }
    }

    /// The link these flags choose, every flag checked before anything opens: the simulated
    /// vehicle (`model`, `seed`, `without`), or the serial ports with the state path's receiver.
    pub fn choice(
        &self,
        vehicle: &Vehicle,
        model: ModelKind,
        seed: u64,
        without: Imperfections,
    ) -> Result<LinkChoice, Fail> {
        let state = self.state();
        match self.link {
            LinkArg::Sim => {
                if self.natnet.is_some() || self.natnet_multicast.is_some() {
                    return Err(Fail::BadInput(
                        "--natnet: the in-process simulator has its own simulated cameras; a NatNet server is for --link serial".into(),
                    ));
                }
                for (flag, given) in [
                    ("--vtol", self.vtol.is_some()),
                    ("--vtol-aux", self.vtol_aux.is_some()),
                    ("--arm", self.arm.is_some()),
                    ("--truth", self.truth.is_some()),
                    ("--calibration", self.calibration.is_some()),
                ] {
                    if given {
                        return Err(Fail::BadInput(format!(
                            "{flag}: a serial link's flag; add --link serial to fly the ports"
                        )));
                    }
                }
                Ok(LinkChoice::Sim {
                    model,
                    seed,
                    state,
                    without,
                    physics_rate: None,
                })
            }
            LinkArg::Serial => {
                if state == StatePath::Sim && self.truth.is_none() {
                    return Err(Fail::BadInput(
                        "--state sim over --link serial flies on the HIL's stand-in pose, which only its truth side channel carries: add --truth ADDR (`pam-station hil` prints it as `truth:`), or fly a real rig with --state mocap --natnet ADDR".into(),
                    ));
                }
                if without != Imperfections::default() {
                    return Err(Fail::BadInput(
                        "--without/--only: switch the simulated vehicle's imperfections, not the hardware's (use --link sim)".into(),
                    ));
                }
                let mocap = match state {
                    StatePath::Sim => None,
                    StatePath::Mocap => Some(self.natnet_config(vehicle)?),
                };
                let (Some(vtol), Some(arm)) = (self.vtol.clone(), self.arm.clone()) else {
                    return Err(Fail::BadInput(
                        "--link serial needs --vtol PATH and --arm PATH".into(),
                    ));
                };
                Ok(LinkChoice::Serial {
                    vtol,
                    vtol_aux: self.vtol_aux.clone(),
                    arm,
                    mocap,
                    truth: self.truth,
                })
            }
        }
    }

    /// The joints' calibration a serial flight needs (none for the simulator), loaded from
    /// `--calibration` or the file the vehicle names (beside the vehicle file, in
    /// `vehicle_dir`); its warning is printed.
    pub fn joints(
        &self,
        vehicle: &Vehicle,
        vehicle_dir: Option<&std::path::Path>,
    ) -> Result<Vec<pam_station::vehicle::JointCalibration>, Fail> {
        if !self.is_serial() {
            return Ok(Vec::new());
        }
        let cal = station::load_calibration(self.calibration.as_deref(), vehicle, vehicle_dir)?;
        if let Some(w) = &cal.warning {
            eprintln!("warning: {w}");
        }
        Ok(cal.joints)
    }

    /// The motion-capture receiver `--state mocap` asks for over the serial links.
    fn natnet_config(&self, vehicle: &Vehicle) -> Result<ReceiverConfig, Fail> {
        let Some(server) = self.natnet else {
            return Err(Fail::BadInput(
                if self.natnet_multicast.is_some() {
                    "--natnet-multicast needs --natnet ADDR too: the server's command address, the only sender whose frames are trusted"
                } else {
                    "--state mocap needs --natnet ADDR (the server's command address)"
                }
                .into(),
            ));
        };
        let local = match self.natnet_multicast {
            Some(_) => "0.0.0.0:1511".parse(),
            None if server.ip().is_loopback() => "127.0.0.1:0".parse(),
            None => "0.0.0.0:0".parse(),
        }
        .map_err(|e| Fail::Runtime(format!("natnet address: {e}")))?;
        Ok(ReceiverConfig {
            local,
            multicast: self.natnet_multicast,
            server: Some(server),
            body: match self.body.parse::<i32>() {
                Ok(id) => BodySelector::Id(id),
                Err(_) => BodySelector::Name(self.body.clone()),
            },
            axes: self.axes.into(),
            default_latency: 0.0,
            plausibility: Plausibility::for_vehicle(vehicle),
        })
    }
}
