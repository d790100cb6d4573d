//! Rotor allocation: the map between per-rotor thrusts and the wrench `[u_t, u_r]`.
//!
//! The wrench is `[u_t, u_rx, u_ry, u_rz]`: total thrust [N] along −z0 and the torque about the
//! centre of actuation P_G in F0 [N m]. A rotor at `r = (x, y, z)` from P_G with thrust `f` along
//! −z0 gives the moment `r × (0, 0, −f) = (−y f, x f, 0)`, and its drag gives `−spin · κ · f`
//! about z0 (the reaction opposes the propeller's rotation; κ = k_m/k_f).
//! Control reuses this; the saturating mixer lives there.

use super::error::DescError;
use super::Rotors;
use nalgebra::{DMatrix, Matrix4};

/// The allocation matrix `A` (wrench = A f) and its pseudo-inverse, fixed at load time.
#[derive(Debug, Clone, PartialEq)]
pub struct Allocation {
    /// Column i of A: the wrench of rotor i per newton of thrust.
    effect: Vec<[f64; 4]>,
    /// Row i of A⁺ = Aᵀ(AAᵀ)⁻¹: thrust of rotor i per unit of each wrench component.
    inverse: Vec<[f64; 4]>,
}

impl Allocation {
    pub(super) fn new(rotors: &Rotors) -> Result<Self, DescError> {
        let n = rotors.positions.len();
        let effect: Vec<[f64; 4]> = rotors
            .positions
            .iter()
            .zip(&rotors.spins)
            .map(|(r, s)| [1.0, -r.y, r.x, -s * rotors.drag_ratio])
            .collect();
        let a = DMatrix::from_fn(4, n, |row, col| effect[col][row]);
        let aat: Matrix4<f64> = Matrix4::from_fn(|r, c| (a.row(r) * a.row(c).transpose())[(0, 0)]);
        // A full-rank A is what lets the base produce any thrust and torque: a layout that
        // cannot (e.g. all rotors on a line) is rejected here, not discovered in flight.
        let aat_inv = aat
            .try_inverse()
            .filter(|m| m.iter().all(|v| v.is_finite()))
            .ok_or_else(|| {
                DescError::new(
                    "rotors",
                    "this layout cannot produce independent thrust, roll, pitch and yaw (singular allocation)",
                )
            })?;
        let pinv = a.transpose() * aat_inv;
        let inverse = (0..n)
            .map(|i| [pinv[(i, 0)], pinv[(i, 1)], pinv[(i, 2)], pinv[(i, 3)]])
            .collect();
        Ok(Self { effect, inverse })
    }

    /// Number of rotors.
    pub fn count(&self) -> usize {
        self.effect.len()
    }

    /// Least-norm thrusts [N] that produce `wrench` (no saturation). `thrusts.len()` must be the
    /// rotor count; extra entries are left alone.
    ///
    /// ```
    /// # use pam_station::vehicle::Vehicle;
    /// # let v = Vehicle::from_toml(include_str!("../../assets/vehicles/paper-2dof.toml")).unwrap();
    /// let mut f = [0.0; 4];
    /// v.allocation().thrusts_from_wrench([16.0, 0.0, 0.0, 0.0], &mut f);
    /// assert!(f.iter().all(|fi| (fi - 4.0).abs() < 1e-12)); // pure thrust: equal shares
    /// ```
    pub fn thrusts_from_wrench(&self, wrench: [f64; 4], thrusts: &mut [f64]) {
        for (f, row) in thrusts.iter_mut().zip(&self.inverse) {
            *f = row.iter().zip(&wrench).map(|(a, b)| a * b).sum();
        }
    }

    /// The wrench `[u_t, u_rx, u_ry, u_rz]` that `thrusts` [N] produce.
    pub fn wrench_from_thrusts(&self, thrusts: &[f64]) -> [f64; 4] {
        let mut w = [0.0; 4];
        for (f, col) in thrusts.iter().zip(&self.effect) {
            for k in 0..4 {
                w[k] += col[k] * f;
            }
        }
        w
    }

    /// Wrench per newton of rotor `i`'s thrust.
    pub fn effect(&self, i: usize) -> [f64; 4] {
        self.effect[i]
    }
}
