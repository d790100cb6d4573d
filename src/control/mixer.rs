//! From the wrench `[u_t, u_r]` to rotor thrusts and speeds, with saturation priorities in the
//! spirit of PX4's sequential desaturation: the thrust and the pitch axis (the plane of the task)
//! are kept first, roll next, and yaw is given up first. When thrust and pitch cannot both fit
//! under the rotors' maximum, pitch wins and the collective makes room.

use crate::vehicle::Vehicle;

/// What the mixer had to give up this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Saturation {
    /// Fraction of each demanded component that was produced, 1 when unsaturated:
    /// thrust, roll, pitch, yaw.
    pub kept: [f64; 4],
    /// Any rotor at a limit after mixing.
    pub any_rotor_at_limit: bool,
}

impl Saturation {
    pub fn saturated(&self) -> bool {
        self.kept.iter().any(|k| *k < 1.0 - 1e-12)
    }
}

/// Preallocated mixer for one vehicle.
#[derive(Debug, Clone)]
pub struct Mixer {
    parts: [Vec<f64>; 4],
    f_min: f64,
    f_max: f64,
    k_f: f64,
}

impl Mixer {
    pub fn new(vehicle: &Vehicle) -> Self {
        let r = vehicle.rotors.count();
        Self {
            parts: [vec![0.0; r], vec![0.0; r], vec![0.0; r], vec![0.0; r]],
            f_min: vehicle.rotors.thrust_min,
            f_max: vehicle.rotors.thrust_max,
            k_f: vehicle.rotors.k_f,
        }
    }

    /// Thrusts [N] into `thrusts` and speeds [rad/s] into `speeds` for `wrench` =
    /// `[u_t, u_rx, u_ry, u_rz]`. Allocation-free.
    pub fn mix(
        &mut self,
        vehicle: &Vehicle,
        wrench: [f64; 4],
        thrusts: &mut [f64],
        speeds: &mut [f64],
    ) -> Saturation {
        let alloc = vehicle.allocation();
        for (axis, part) in self.parts.iter_mut().enumerate() {
            let mut w = [0.0; 4];
            w[axis] = wrench[axis];
            alloc.thrusts_from_wrench(w, part);
        }
        let (lo, hi) = (self.f_min, self.f_max);
        let mut kept = [0.0; 4];
        thrusts.iter_mut().for_each(|f| *f = 0.0);
        // Thrust first: as much collective as fits under the rotors' maximum.
        kept[0] = largest_fraction(thrusts, &self.parts[0], lo, hi);
        for (f, p) in thrusts.iter_mut().zip(&self.parts[0]) {
            *f += kept[0] * p;
        }
        // Then pitch, the plane of the task. When it does not fit on top of the collective, the
        // collective makes room (PX4 keeps attitude over thrust at the top end), as far as the
        // rotors' minimum allows.
        let over = thrusts
            .iter()
            .zip(&self.parts[2])
            .map(|(f, p)| f + p - hi)
            .fold(0.0, f64::max);
        let under = thrusts
            .iter()
            .zip(&self.parts[2])
            .map(|(f, p)| lo - (f + p))
            .fold(0.0, f64::max);
        let shift = if over > 0.0 && under <= 0.0 {
            let room = thrusts
                .iter()
                .zip(&self.parts[2])
                .map(|(f, p)| f + p - lo)
                .fold(f64::INFINITY, f64::min);
            -over.min(room.max(0.0))
        } else {
            0.0
        };
        if shift != 0.0 && wrench[0] != 0.0 {
            let total: f64 = self.parts[0].iter().sum();
            let n = thrusts.len() as f64;
            for (f, p) in thrusts.iter_mut().zip(&self.parts[0]) {
                *f += shift * p / (total / n);
            }
            kept[0] = (kept[0] * wrench[0] + shift * n) / wrench[0];
        }
        // Pitch, roll, yaw: each scaled to what still fits.
        for axis in [2usize, 1, 3] {
            let k = largest_fraction(thrusts, &self.parts[axis], lo, hi);
            kept[axis] = k;
            for (f, p) in thrusts.iter_mut().zip(&self.parts[axis]) {
                *f += k * p;
            }
        }
        let mut at_limit = false;
        for (f, w) in thrusts.iter_mut().zip(speeds.iter_mut()) {
            // Guard the rounding of the fractions.
            *f = f.clamp(0.0, hi);
            at_limit |= *f >= hi - 1e-9 || *f <= lo + 1e-9;
            *w = (*f / self.k_f).sqrt();
        }
        Saturation {
            kept,
            any_rotor_at_limit: at_limit,
        }
    }
}

/// Largest k in [0, 1] with `base + k · part` inside [lo, hi] for every rotor. A collective
/// thrust below `lo` is still allowed (it is the pilot's to cut), only the rotors' maximum binds
/// it; the torque axes must keep every rotor within [lo, hi] where the base allows.
fn largest_fraction(base: &[f64], part: &[f64], lo: f64, hi: f64) -> f64 {
    let mut k: f64 = 1.0;
    for (b, p) in base.iter().zip(part) {
        if *p > 0.0 {
            if b + p > hi {
                k = k.min(((hi - b) / p).max(0.0));
            }
        } else if *p < 0.0 && b + p < lo {
            let room = b - lo;
            k = k.min(if room > 0.0 { room / -p } else { 0.0 });
        }
    }
    k
}
