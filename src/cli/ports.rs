//! `pam-station ports`: the serial ports of this machine, with their USB vendor and product ids
//! and serial numbers (name a port `usb:SERIAL` to follow its adapter wherever it is plugged).

use super::Fail;
use pam_station::link::serial::port::list_ports;

pub fn run() -> Result<(), Fail> {
    let ports = list_ports().map_err(Fail::Runtime)?;
    if ports.is_empty() {
        eprintln!("no serial ports");
    }
    for p in ports {
        match p.usb {
            Some(u) => println!(
                "{}  usb {:04x}:{:04x}  serial {}  {}{}",
                p.path,
                u.vid,
                u.pid,
                u.serial.as_deref().unwrap_or("-"),
                u.maker.as_deref().unwrap_or(""),
                u.product.map(|s| format!(" {s}")).unwrap_or_default()
            ),
            None => println!("{}", p.path),
        }
    }
    Ok(())
}
