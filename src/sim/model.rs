//! Building the simulated vehicle from a vehicle file: bodies, servos, contacts, and the
//! realistic model's draws.

use super::*;

impl Sim {
    /// Builds the simulated vehicle at rest on the ground in the vehicle file's rest pose, at
    /// x = y = 0.
    pub fn new(vehicle: &Vehicle, config: SimConfig) -> Self {
        let mut rng = Rng::new(config.seed);
        let realistic = config.model == ModelKind::Realistic;
        let off = config.without;
        let scale = |rng: &mut Rng| {
            if realistic {
                // Drawn even when switched off, so that the rest of the seed's stream is the same.
                let s = 1.0 + rng.symmetric(config.sizes.mass_mismatch());
                if off.mass_mismatch {
                    1.0
                } else {
                    s
                }
            } else {
                1.0
            }
        };
        // Bodies: base, then each arm's links.
        let mut bodies = Vec::with_capacity(1 + vehicle.link_count());
        let mut base_inertia = Inertia::from_com(
            vehicle.base.mass * scale(&mut rng),
            Vector3::zeros(),
            vehicle.base.inertia * scale(&mut rng),
        );
        let mut servos = Vec::with_capacity(vehicle.link_count());
        let mut contacts: Vec<ContactPoint> = vehicle
            .base
            .feet
            .iter()
            .enumerate()
            .map(|(i, f)| ContactPoint::new(0, *f, i, ContactKind::Foot))
            .collect();
        let offset_z = if realistic && !off.offset {
            config.sizes.offset()
        } else {
            0.0
        };
        let mut link_index = 0;
        let mut motor_masses: Vec<(usize, f64, Vector3<f64>)> = Vec::new();
        for arm in &vehicle.arms {
            let mut parent = 0usize;
            let mut joint = if realistic {
                Vector3::new(arm.attachment[0], 0.0, arm.attachment[1] + offset_z)
            } else {
                // The ideal model is the protocentric vehicle.
                Vector3::zeros()
            };
            for (j, link) in arm.links.iter().enumerate() {
                let d = Vector3::new(link.d[0], 0.0, link.d[1]);
                let db = link.d_bar();
                let d_bar = Vector3::new(db[0], 0.0, db[1]);
                // Only the pitch inertia is in the file; model the link as a slender body along
                // d̄: full inertia about y and x', a tenth of it about its own axis.
                let axis = if d_bar.norm() > 0.0 {
                    d_bar.normalize()
                } else {
                    Vector3::z()
                };
                let j_link = link.inertia * scale(&mut rng);
                let i_c = (Matrix3::identity() - axis * axis.transpose() * 0.9) * j_link;
                let inertia = Inertia::from_com(link.mass * scale(&mut rng), d, i_c);
                if link.motor_mass > 0.0 {
                    motor_masses.push((parent, link.motor_mass, joint));
                }
                bodies.push(Body {
                    parent: Some(parent),
                    joint_in_parent: joint,
                    inertia,
                    tip: d_bar,
                });
                servos.push(Servo {
                    kind: link.actuator.kind,
                    transmission: link.actuator.transmission,
                    first: j == 0,
                    velocity_limit: link.actuator.velocity_limit,
                    torque_limit: link.actuator.torque_limit,
                    k_p: 0.0,
                    k_i: 0.0,
                });
                contacts.push(ContactPoint::new(
                    bodies.len(),
                    d_bar,
                    link_index,
                    ContactKind::LinkEnd,
                ));
                parent = bodies.len();
                joint = d_bar;
                link_index += 1;
            }
        }
        let mut all = Vec::with_capacity(bodies.len() + 1);
        // Motor masses ride on the body before their joint, as point masses.
        for (p, m, at) in &motor_masses {
            if *p == 0 {
                base_inertia += Inertia::point(*m, *at);
            }
        }
        all.push(Body {
            parent: None,
            joint_in_parent: Vector3::zeros(),
            inertia: base_inertia,
            tip: Vector3::zeros(),
        });
        all.extend(bodies);
        for (p, m, at) in &motor_masses {
            if *p > 0 {
                all[*p].inertia += Inertia::point(*m, *at);
            }
        }
        for (i, p) in vehicle.rotors.positions.iter().enumerate() {
            contacts.push(ContactPoint::new(
                0,
                p + vehicle.base.d_g,
                i,
                ContactKind::Rotor,
            ));
        }
        let mb = Multibody { bodies: all };
        let n = mb.joints();
        let r = vehicle.rotors.count();
        let layout = Layout { n, r };
        let scratch = mb.scratch();
        let nb = mb.bodies.len();
        let mut plant = SimModel {
            kind: config.model,
            without: config.without,
            servos,
            transmissions: vehicle.transmissions(),
            rotor_positions: vehicle
                .rotors
                .positions
                .iter()
                .map(|p| p + vehicle.base.d_g)
                .collect(),
            spins: vehicle.rotors.spins.clone(),
            k_f: vehicle.rotors.k_f,
            drag_ratio: vehicle.rotors.drag_ratio,
            rotor_speed_max: vehicle.rotors.speed_for_thrust(vehicle.rotors.thrust_max),
            rotor_time_constant: if realistic {
                config.sizes.rotor_lag(vehicle.rotors.time_constant)
            } else {
                vehicle.rotors.time_constant
            },
            servo_time_constant: config.sizes.servo_lag(),
            d_g: vehicle.base.d_g,
            gravity: config.gravity,
            contacts,
            scratch,
            f_ext: vec![Force::ZERO; nb],
            ddq: vec![0.0; 6 + n],
            tau: vec![0.0; n],
            motor_torque: vec![0.0; n],
            ideal_velocity: vec![false; n],
            prescribed: vec![false; n],
            jump: vec![0.0; n],
            // Body k + 1 is link k; the first arm's links come first.
            payload_body: vehicle
                .arms
                .first()
                .filter(|a| !a.links.is_empty())
                .map(|a| a.links.len()),
            mb,
        };
        for (k, s) in plant.servos.iter().enumerate() {
            // Ideal servos track their command exactly; so do the realistic model's with their
            // lag switched off (the response and the inner loop on the load: the servo as a
            // velocity source).
            let exact = config.model == ModelKind::Ideal || config.without.servo_lag;
            plant.ideal_velocity[k] = exact && s.kind == ActuatorKind::Velocity;
        }

        // Initial state: at rest in the rest pose, sunk to the contacts' static deflection.
        let mut x = vec![0.0; layout.len()];
        let n_feet = vehicle.base.feet.len() as f64;
        let weight: f64 = plant.mb.bodies.iter().map(|b| b.inertia.m).sum::<f64>() * config.gravity;
        x[Layout::P + 2] = vehicle.rest.z0 + weight / (n_feet * contact::STIFFNESS);
        x[Layout::Q] = 1.0;
        vehicle.rest_joint_angles(&mut x[Layout::TH..Layout::TH + n]);
        plant.tune_servos(&x, &layout);

        let h = 1.0 / config.physics_rate;
        let latency = if realistic && !off.latency {
            config.sizes.state_latency()
        } else {
            0.0
        };
        let (latency_steps, dense, sample_lag) = latency_samples(latency, h);
        let draws = ((h * realistic::MEASUREMENT_RATE).round() as usize).max(1);
        let empty = Measurement {
            stamp: 0.0,
            available: true,
            p0_in_world: Vector3::zeros(),
            world_from_body: UnitQuaternion::identity(),
            v0_in_world: Vector3::zeros(),
            omega_in_body: Vector3::zeros(),
            theta: vec![0.0; n],
            dtheta: vec![0.0; n],
            motor_angle: vec![0.0; n],
            motor_velocity: vec![0.0; n],
            rotor_speed: vec![0.0; r],
            contacts: vec![false; plant.contacts.len()],
            battery_voltage: BATTERY_VOLTAGE,
        };
        let truth = TrueState::zeros(n, r);
        let len = layout.len();
        let mut sim = Sim {
            in_contact: vec![false; plant.contacts.len()],
            plant,
            layout,
            config,
            h,
            t: 0.0,
            x,
            k: [
                vec![0.0; len],
                vec![0.0; len],
                vec![0.0; len],
                vec![0.0; len],
            ],
            xt: vec![0.0; len],
            cmd: Commands::idle(vehicle),
            faults: Faults::default(),
            rng,
            ring: vec![empty.clone(); latency_steps + 1],
            ring_head: 0,
            latency_steps,
            dense,
            sample_lag,
            xd: vec![0.0; len],
            draws,
            measurement: empty,
            truth,
            events: [None; EVENTS],
            event_count: 0,
            battery_voltage: BATTERY_VOLTAGE,
            stuck_speed: 0.0,
            kinematics_of_x: false,
        };
        sim.reset_history();
        sim
    }
}

/// Where the measured state's samples lie for a latency `latency` [s] at step `h` [s]: whole
/// steps back, RK4's dense-output weights at the instant inside a step (when the latency is not
/// a whole number of steps) and how long before its step's end that instant is [s].
///
/// The weights are classical RK4's third-order continuous extension at θ ∈ (0, 1):
/// b₁ = θ − 3θ²/2 + 2θ³/3, b₂ = b₃ = θ² − 2θ³/3, b₄ = −θ²/2 + 2θ³/3 (Hairer, Nørsett and
/// Wanner, *Solving ODEs I*, II.6), so x(t + θh) ≈ x + h Σ bᵢ kᵢ from the step's own stages.
pub(super) fn latency_samples(latency: f64, h: f64) -> (usize, Option<[f64; 4]>, f64) {
    let m = latency / h;
    let whole = m.round();
    if (m - whole).abs() < 1e-6 {
        return (whole as usize, None, 0.0);
    }
    let steps = m.floor();
    let frac = m - steps;
    let th = 1.0 - frac;
    let (t2, t3) = (th * th, th * th * th);
    let b23 = t2 - 2.0 * t3 / 3.0;
    let weights = [
        th - 1.5 * t2 + 2.0 * t3 / 3.0,
        b23,
        b23,
        -0.5 * t2 + 2.0 * t3 / 3.0,
    ];
    (steps as usize, Some(weights), frac * h)
}
