//! The fixed-size telemetry sample each tick fills.

use super::divergence::Alarm;
use super::failsafe::FailsafeEvent;
use super::phases::Phase;
use super::Flight;
use crate::control::Saturation;
use crate::flatness::FeedForwardMode;
use crate::link::ActuatorCommand;
use crate::vehicle::{MAX_ARMS, MAX_LINKS, MAX_ROTORS};

/// One tick's telemetry: fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: f64,
    pub tick: u64,
    pub phase: Phase,
    pub mode: FeedForwardMode,
    /// Plan time [s] (NaN outside the plan).
    pub plan_t: f64,
    /// Desired and measured P0 [m], world.
    pub p0_d: [f64; 3],
    pub p0: [f64; 3],
    /// Desired (eq. 10) and measured pitch [rad].
    pub theta0_d: f64,
    pub theta0: f64,
    pub roll: f64,
    /// Desired absolute link angles q^d, desired and measured relative joint angles [rad].
    pub q_d: [f64; MAX_LINKS],
    pub theta_d: [f64; MAX_LINKS],
    pub theta: [f64; MAX_LINKS],
    /// Nominal (mode's feed-forward) and commanded inputs.
    pub u_t_d: f64,
    pub u_r_d: f64,
    pub u_t: f64,
    pub u_r: [f64; 3],
    pub tau_d: [f64; MAX_LINKS],
    pub motor_cmd: [f64; MAX_LINKS],
    pub thrust: [f64; MAX_ROTORS],
    pub rotor_speed: [f64; MAX_ROTORS],
    pub saturation: Saturation,
    pub failsafe: Option<FailsafeEvent>,
    /// This tick's compute time [µs] and period error [µs], filled by the runner.
    pub compute_us: f64,
    pub period_error_us: f64,
    /// Ground-truth tracking errors of this tick, when it counts (the task's steady oscillation
    /// of a simulated or HIL vehicle), filled by the runner: end effector per arm (up to
    /// [`MAX_ARMS`]), P0, mean joint error [m, m, rad].
    pub tracked: bool,
    pub ee_error: [f64; MAX_ARMS],
    pub com_error: f64,
    pub joint_error: f64,
    /// The gains the controller used this tick (the GUI's tuning reads them back).
    pub gains: GainsEcho,
    /// Loop overruns so far (compute plus wake-up beyond the period), filled by the runner.
    pub overruns: u64,
    /// The links' health, filled by the runner: time since each link's last frame [s] and its
    /// error count.
    pub vtol_age: f64,
    pub arm_age: f64,
    pub vtol_errors: u64,
    pub arm_errors: u64,
    /// End effectors of up to [`MAX_ARMS`] arms in the x–z plane [m]: the reference's (forward kinematics of
    /// p0^d, θ0^d and q^d) and the measured state's, with the vehicle file's geometry; NaN when
    /// absent.
    pub ee_d: [[f64; 2]; MAX_ARMS],
    pub ee: [[f64; 2]; MAX_ARMS],
    /// Ground truth of a simulated vehicle, filled by the runner (NaN otherwise): P0 [m], pitch
    /// [rad], relative joint angles [rad], the end effectors (x, z) [m].
    pub true_p0: [f64; 3],
    pub true_theta0: f64,
    pub true_theta: [f64; MAX_LINKS],
    pub true_ee: [[f64; 2]; MAX_ARMS],
    /// Age of the state estimate [s], and whether the estimator runs on the IMU alone.
    pub state_age: f64,
    pub state_degraded: bool,
    /// The latest divergence alarm of the flight (it stays until the next), and how many have
    /// been raised: a sample whose count went up carries a new alarm.
    pub alarm: Option<Alarm>,
    pub alarms: u32,
    /// The last operator command the loop received (gains and mode aside) and how many so far:
    /// a sample whose count went up carries a new one (the record's command events).
    pub command: Option<super::CommandEcho>,
    pub commands: u32,
    /// The online thrust estimate (`estimation::thrust`): the effective mass [kg] and its σ
    /// [kg], the correction applied to the thrust feed-forward [-] (0.02: 2 % above the file's
    /// mass), and whether the correction is on.
    pub thrust_mass: f64,
    pub thrust_mass_std: f64,
    pub thrust_correction: f64,
    pub thrust_on: bool,
    /// A hardware link's board, streams and drops as they stand (`fly --json`'s `"link"`),
    /// filled by the runner; none in simulation. The window's vehicle panel shows it live.
    pub link: Option<crate::link::LinkCounts>,
}

/// The controller's gains as a sample carries them: the VTOL's, and each joint's in the
/// vehicle's link order (arms, then links).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainsEcho {
    pub vtol: crate::vehicle::VtolGains,
    pub k_p: [f64; MAX_LINKS],
    pub k_d: [f64; MAX_LINKS],
}

impl GainsEcho {
    pub fn zeros() -> Self {
        Self {
            vtol: crate::vehicle::VtolGains {
                k_p0_p: [0.0; 3],
                k_p0_d: [0.0; 3],
                k_r0_p: [0.0; 3],
                k_r0_d: [0.0; 3],
            },
            k_p: [0.0; MAX_LINKS],
            k_d: [0.0; MAX_LINKS],
        }
    }
}

impl Sample {
    pub fn empty() -> Self {
        Self {
            t: 0.0,
            tick: 0,
            phase: Phase::Disarmed,
            mode: FeedForwardMode::Dynamic,
            plan_t: f64::NAN,
            p0_d: [0.0; 3],
            p0: [0.0; 3],
            theta0_d: 0.0,
            theta0: 0.0,
            roll: 0.0,
            q_d: [0.0; MAX_LINKS],
            theta_d: [0.0; MAX_LINKS],
            theta: [0.0; MAX_LINKS],
            u_t_d: 0.0,
            u_r_d: 0.0,
            u_t: 0.0,
            u_r: [0.0; 3],
            tau_d: [0.0; MAX_LINKS],
            motor_cmd: [0.0; MAX_LINKS],
            thrust: [0.0; MAX_ROTORS],
            rotor_speed: [0.0; MAX_ROTORS],
            saturation: Saturation::default(),
            failsafe: None,
            compute_us: 0.0,
            period_error_us: 0.0,
            tracked: false,
            ee_error: [f64::NAN; MAX_ARMS],
            com_error: f64::NAN,
            joint_error: f64::NAN,
            gains: GainsEcho::zeros(),
            overruns: 0,
            vtol_age: f64::NAN,
            arm_age: f64::NAN,
            vtol_errors: 0,
            arm_errors: 0,
            ee_d: [[f64::NAN; 2]; MAX_ARMS],
            ee: [[f64::NAN; 2]; MAX_ARMS],
            true_p0: [f64::NAN; 3],
            true_theta0: f64::NAN,
            true_theta: [f64::NAN; MAX_LINKS],
            true_ee: [[f64::NAN; 2]; MAX_ARMS],
            state_age: f64::NAN,
            state_degraded: false,
            alarm: None,
            alarms: 0,
            command: None,
            commands: 0,
            thrust_mass: f64::NAN,
            thrust_mass_std: f64::NAN,
            thrust_correction: 0.0,
            thrust_on: false,
            link: None,
        }
    }
}

impl Flight {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn fill_sample(
        &self,
        t: f64,
        plan_t: f64,
        roll: f64,
        pitch: f64,
        saturation: Saturation,
        cmd: &ActuatorCommand,
        s: &mut Sample,
    ) {
        let n = self.vehicle.link_count();
        s.t = t;
        self.counters.fill(s);
        s.phase = self.phases.phase();
        s.mode = self.config.mode;
        s.plan_t = plan_t;
        s.p0 = [
            self.intake.state().p0.x,
            self.intake.state().p0.y,
            self.intake.state().p0.z,
        ];
        s.theta0 = pitch;
        s.roll = roll;
        s.theta[..n].copy_from_slice(&self.intake.state().theta);
        if let Some(nom) = self.reference.nominal() {
            s.p0_d = [nom.p0[0], 0.0, nom.p0[1]];
            s.theta0_d = nom.theta0;
            for (k, l) in self.ws.links.iter().enumerate() {
                s.q_d[k] = l.q;
                s.tau_d[k] = l.tau_ff;
            }
            s.theta_d[..n].copy_from_slice(&self.reference.joints().theta_d);
            s.u_t_d = nom.u_t_ff;
            s.u_r_d = nom.u_r_ff;
        } else {
            s.p0_d = [f64::NAN; 3];
            s.theta0_d = f64::NAN;
            s.u_t_d = f64::NAN;
            s.u_r_d = f64::NAN;
        }
        self.actuation.fill(cmd.armed, s);
        s.motor_cmd = cmd.motor;
        s.rotor_speed = cmd.rotor_speed;
        s.saturation = saturation;
        self.safety.fill(s);
        self.intake.fill(s);
        // End effectors by forward kinematics in the x–z plane: the measured state's (pitch and
        // relative joint angles) and the reference's (θ0^d and the absolute angles q^d).
        let v = &self.vehicle;
        let attachments = v.attachments();
        let mut q = [0.0; MAX_LINKS];
        v.absolute_from_relative(pitch, &self.intake.state().theta[..n], &mut q[..n]);
        v.end_effectors([s.p0[0], s.p0[2]], pitch, &attachments, &q[..n], &mut s.ee);
        if self.reference.nominal().is_some() {
            let q = crate::flatness::LinkNominal::gather(&self.ws.links, |l| l.q);
            let p0_d = [s.p0_d[0], s.p0_d[2]];
            v.end_effectors(p0_d, s.theta0_d, &attachments, &q[..n], &mut s.ee_d);
        } else {
            for (ee, _) in s.ee_d.iter_mut().zip(&v.arms) {
                *ee = [f64::NAN; 2];
            }
        }
    }
}
