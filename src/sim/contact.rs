//! Ground contact: compliant point contacts on z = 0, their parameters, and the contact flags
//! and events of a state.

use super::*;

/// Normal stiffness per contact point [N/m]: a 1.6 kg vehicle sinks 1.3 mm on four feet.
pub const STIFFNESS: f64 = 3000.0;
/// Normal damping per contact point [N s/m] (about 0.7 of critical for a quarter vehicle).
pub const DAMPING: f64 = 40.0;
/// Coulomb friction coefficient.
pub const FRICTION: f64 = 0.8;
/// Below this sliding speed friction is viscous (regularised Coulomb) [m/s]. Smaller makes
/// the feet stiff in shear: with 0.36 m legs, 0.02 m/s puts the base's pitch mode at RK4's
/// stability limit at 1 kHz.
pub const SLIP_SPEED: f64 = 0.1;
/// A touchdown faster than this is a hard landing [m/s].
pub const HARD_LANDING_SPEED: f64 = 1.0;

impl Sim {
    /// Contact flags and events from the current state.
    pub(super) fn update_contacts(&mut self, report: bool) {
        let x = std::mem::take(&mut self.x);
        self.plant.kinematics(&x, &self.layout);
        self.x = x;
        // The next step's first stage starts from this state: it reuses these kinematics.
        self.kinematics_of_x = true;
        let mut was_on_ground = false;
        let mut on_ground = false;
        for i in 0..self.plant.contacts.len() {
            let cp = self.plant.contacts[i];
            let touching = !self.plant.point_clear(&cp) && self.plant.point_height(&cp) > 0.0;
            if cp.kind == ContactKind::Foot {
                was_on_ground |= self.in_contact[i];
                on_ground |= touching;
            }
            if report && touching && !self.in_contact[i] {
                let (_, vel) = self.plant.point_state(&cp);
                let speed = vel.z.max(0.0);
                let e = if cp.kind == ContactKind::LinkEnd {
                    SimEvent::ArmStrike {
                        t: self.t,
                        link: cp.index,
                        speed,
                    }
                } else if cp.kind == ContactKind::Rotor {
                    SimEvent::Crash {
                        t: self.t,
                        rotor: cp.index,
                        speed,
                    }
                } else if speed > contact::HARD_LANDING_SPEED {
                    SimEvent::HardLanding {
                        t: self.t,
                        foot: cp.index,
                        speed,
                    }
                } else {
                    SimEvent::Touchdown {
                        t: self.t,
                        foot: cp.index,
                        speed,
                    }
                };
                self.push_event(e);
            }
            self.in_contact[i] = touching;
        }
        if report && was_on_ground && !on_ground {
            self.push_event(SimEvent::LiftOff { t: self.t });
        }
    }
}

impl SimModel {
    /// Whether a contact point is certainly above the ground (its world z < 0, NED) from its
    /// body's origin alone: the origin is higher than the point's reach. Then its
    /// [`SimModel::point_height`] is negative too, without computing it: |(R p)_z| ≤ |R_2·| |p|,
    /// R's rows are unit to a few ulps and the sum's rounding adds a few more, far inside the
    /// reach's 10⁻⁶ margin (and a NaN origin is never clear).
    #[inline]
    pub(super) fn point_clear(&self, cp: &ContactPoint) -> bool {
        self.scratch.kin.origin_in_world[cp.body].z + cp.reach < 0.0
    }

    /// A contact point's depth below the ground, the world z of [`SimModel::point_state`]'s
    /// position (kinematics already done). The same to the bit: nalgebra sums the row of
    /// `R p` as `(R_20 p_x + R_21 p_y) + R_22 p_z`, then adds the origin's z.
    #[inline]
    pub(super) fn point_height(&self, cp: &ContactPoint) -> f64 {
        let kin = &self.scratch.kin;
        let r = &kin.world_from_body[cp.body];
        let p = &cp.point;
        kin.origin_in_world[cp.body].z + (r[(2, 0)] * p.x + r[(2, 1)] * p.y + r[(2, 2)] * p.z)
    }

    /// World position and velocity of a contact point (kinematics already done).
    pub(super) fn point_state(&self, cp: &ContactPoint) -> (Vector3<f64>, Vector3<f64>) {
        let kin = &self.scratch.kin;
        let r = &kin.world_from_body[cp.body];
        let v = &kin.v[cp.body];
        (
            kin.origin_in_world[cp.body] + r * cp.point,
            r * (v.v + v.w.cross(&cp.point)),
        )
    }
}
