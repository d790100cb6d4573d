//! Closed-loop eigenvalues as named modes: frequency, damping, what moves.

use super::lifted::{eigenvector, Lifted};
use super::Linearised;
use nalgebra::Complex;

/// For a mode's name, one radian of an angle counts as this much motion [m]: about the size of
/// the vehicle, so that a joint swinging while the base recoils is named after the joint.
pub const ANGLE_LENGTH: f64 = 0.2;

/// Modes faster than this [Hz] are the actuators' lags and the latency line, not the vehicle's.
pub const FAST_MODE_HZ: f64 = 6.0;

/// What a mode is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeKind {
    /// The vehicle moves: x, z, pitch, a joint, or a coupling of them.
    Plant,
    /// The rotors' and servos' lags and the latency line (fast).
    Fast,
}

/// One closed-loop mode (one per complex-conjugate pair).
#[derive(Debug, Clone, PartialEq)]
pub struct Mode {
    /// "x", "z", "pitch", "joint 1.2", or "pitch–x" when two coordinates share it.
    pub name: String,
    pub kind: ModeKind,
    /// Continuous-time equivalent s = ln λ / T [1/s].
    pub s_re: f64,
    pub s_im: f64,
    /// Damped frequency |Im s|/2π [Hz] (0 for a real mode).
    pub frequency_hz: f64,
    /// ζ = −Re s / |s| (1 for a stable real mode, negative when it grows).
    pub damping: f64,
    /// |λ| of the lifted loop (> 1: unstable).
    pub magnitude: f64,
    /// The coordinates' share of the mode's motion (angles counted at [`ANGLE_LENGTH`]), largest
    /// first.
    pub participation: Vec<(String, f64)>,
}

impl Mode {
    /// Re s [1/s]: positive grows.
    pub fn growth_rate(&self) -> f64 {
        self.s_re
    }
}

pub(super) fn classify(lifted: &Lifted, lin: &Linearised, eig: &[Complex<f64>]) -> Vec<Mode> {
    let t = lifted.period;
    let a_cl = lifted.closed_loop().ok();
    let nq = lin.layout.nq;
    let mut modes = Vec::new();
    for lam in eig {
        if lam.im < -1e-12 {
            continue; // the conjugate of one we keep
        }
        let mag = lam.norm();
        if mag < 1e-9 {
            continue; // a pure delay: no dynamics
        }
        let s = lam.ln() / t;
        let abs_s = s.norm();
        let damping = if abs_s > 0.0 { -s.re / abs_s } else { 0.0 };
        let frequency_hz = s.im.abs() / std::f64::consts::TAU;
        let natural_hz = abs_s / std::f64::consts::TAU;
        let mut participation: Vec<(String, f64)> = Vec::new();
        // Only the vehicle's modes are worth an eigenvector (each one is a complex LU).
        let slow = natural_hz < FAST_MODE_HZ;
        if let Some(v) = a_cl
            .as_ref()
            .filter(|_| slow)
            .and_then(|m| eigenvector(m, *lam))
        {
            let w: Vec<f64> = (0..nq)
                .map(|i| {
                    let scale = if i < 2 { 1.0 } else { ANGLE_LENGTH };
                    scale * scale * v[i].norm_sqr()
                })
                .collect();
            let total: f64 = w.iter().sum();
            if total > 0.0 {
                participation = w
                    .iter()
                    .enumerate()
                    .map(|(i, x)| (lin.names[i].clone(), x / total))
                    .collect();
                participation.sort_by(|a, b| b.1.total_cmp(&a.1));
            }
        }
        let kind = if natural_hz >= FAST_MODE_HZ {
            ModeKind::Fast
        } else {
            ModeKind::Plant
        };
        let name = match (kind, participation.as_slice()) {
            (ModeKind::Fast, _) => "fast (lags, latency)".to_string(),
            (_, [first, second, ..]) if second.1 >= 0.25 => format!("{}–{}", first.0, second.0),
            (_, [first, ..]) => first.0.clone(),
            (_, []) => "unnamed".to_string(),
        };
        modes.push(Mode {
            name,
            kind,
            s_re: s.re,
            s_im: s.im.abs(),
            frequency_hz,
            damping,
            magnitude: mag,
            participation,
        });
    }
    modes.sort_by(|a, b| a.damping.total_cmp(&b.damping));
    modes
}
