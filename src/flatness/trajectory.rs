//! Sinusoidal flat-output trajectories with a C⁴ envelope (CONVENTIONS §3).
//!
//! The flat outputs are `y = [x, z, q_r]` (Sec. IV, Fact 1): a position in the x–z plane (P0's,
//! or arm 1's end effector's) and the absolute link angles q from z_W. Each is
//! `offset + amplitude · e(t) · sin(ω t + phase)`.

use super::jet::{rotate_xz, Jet, Jet2, JetN, HIGH_ORDER};
use crate::vehicle::{finite_field as finite, parse_toml, DescError, Vehicle};
use serde::Deserialize;

/// The longest task [s]: ramp-in, hold and ramp-out together (one hour). `docs/safety.md`.
pub const MAX_TASK_S: f64 = 3600.0;
/// The longest ramp-in (and ramp-out) [s].
pub const MAX_RAMP_S: f64 = 600.0;
/// The fastest oscillation a flat output may ask for, |ω| [rad/s] (about 16 Hz, far beyond
/// what the rotors and servos follow; the feasibility check then names what is exceeded).
pub const MAX_OMEGA_RAD_S: f64 = 100.0;

/// Checks an angular rate field: finite and |ω| ≤ [`MAX_OMEGA_RAD_S`].
fn omega_field(name: &str, w: f64) -> Result<f64, DescError> {
    let w = finite(name, w)?;
    if w.abs() > MAX_OMEGA_RAD_S {
        return Err(DescError::new(
            name,
            format!("at most {MAX_OMEGA_RAD_S} rad/s in magnitude (got {w:?})"),
        ));
    }
    Ok(w)
}

/// Which point the position outputs describe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Form {
    /// y = [p0_xz, q_r]: the VTOL CoM.
    Base,
    /// y_e = [p_e_xz, q_r]: the tip of arm 1's last link (Fact 1). P0 follows from the geometry.
    EndEffector,
}

/// One flat output: `offset + amplitude · e(t) · sin(omega t + phase)`. SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sinusoid {
    /// [m] or [rad].
    pub offset: f64,
    /// [m] or [rad].
    pub amplitude: f64,
    /// [rad/s].
    pub omega: f64,
    /// [rad].
    pub phase: f64,
}

/// The C⁴ envelope: a degree-9 smoothstep ramp-in over `ramp`, a hold of `duration`, a ramp-out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// Ramp time [s]; 0 gives the pure sine (e ≡ 1).
    pub ramp: f64,
    /// Hold time at full amplitude [s].
    pub duration: f64,
}

/// Degree-9 smoothstep `s(x) = 126x⁵ − 420x⁶ + 540x⁷ − 315x⁸ + 70x⁹`, whose derivatives 1–4
/// vanish at x = 0 and x = 1, applied to the jet `x` (of any order). Outside [0, 1] it is
/// clamped to 0 or 1.
///
/// ```
/// # use pam_station::flatness::{smoothstep9, Jet};
/// let s = smoothstep9(Jet::affine(0.5, 1.0));
/// assert!((s.v() - 0.5).abs() < 1e-15);
/// assert!((s.d(1) - 630.0 / 256.0).abs() < 1e-12); // peak rate 2.46 at mid-way
/// ```
pub fn smoothstep9<const N: usize>(x: JetN<N>) -> JetN<N> {
    if x.v() <= 0.0 {
        return JetN::ZERO;
    }
    if x.v() >= 1.0 {
        return JetN::constant(1.0);
    }
    // Horner: x⁵ (126 + x(−420 + x(540 + x(−315 + 70x)))).
    let mut p = JetN::constant(70.0);
    for c in [-315.0, 540.0, -420.0, 126.0] {
        p = p * x + JetN::constant(c);
    }
    let x2 = x * x;
    x2 * x2 * x * p
}

/// Peak of s'(x) for the degree-9 smoothstep: 630/256. A transition of size Δ over T seconds
/// peaks at the rate 2.46 Δ/T.
pub const SMOOTHSTEP9_PEAK_RATE: f64 = 630.0 / 256.0;

impl Envelope {
    /// Total length of the task: ramp-in + hold + ramp-out [s].
    pub fn total(&self) -> f64 {
        2.0 * self.ramp + self.duration
    }

    /// e(t) as a jet at task time `t`. At a join (t = ramp, t = ramp + duration) the jet is the
    /// hold's: derivatives 1–4 agree on both sides, the 5th and higher do not.
    pub fn eval(&self, t: f64) -> Jet {
        self.eval_n(t)
    }

    /// [`Envelope::eval`] on jets of N coefficients.
    pub fn eval_n<const N: usize>(&self, t: f64) -> JetN<N> {
        if self.ramp <= 0.0 {
            return JetN::constant(1.0);
        }
        let r = self.ramp;
        let end = self.total();
        if t < r {
            smoothstep9(JetN::affine(t / r, 1.0 / r))
        } else if t <= r + self.duration {
            JetN::constant(1.0)
        } else {
            smoothstep9(JetN::affine((end - t) / r, -1.0 / r))
        }
    }
}

impl Sinusoid {
    /// The output at time `t` with envelope value `e`, exact to the jet's order.
    pub fn eval<const N: usize>(&self, t: f64, e: JetN<N>) -> JetN<N> {
        self.eval_with(t, e, (self.omega * t).sin_cos())
    }

    /// As [`Sinusoid::eval`], given `(sin ωt, cos ωt)`: outputs that share ω and have no phase
    /// share one sin/cos.
    fn eval_with<const N: usize>(&self, t: f64, e: JetN<N>, (s_wt, c_wt): (f64, f64)) -> JetN<N> {
        if self.amplitude == 0.0 {
            return JetN::constant(self.offset);
        }
        // sin(u), u = ωt + φ; its derivatives are ω^k sin(u + kπ/2).
        let (s, c) = if self.phase == 0.0 {
            (s_wt, c_wt)
        } else {
            (self.omega * t + self.phase).sin_cos()
        };
        let w = self.omega;
        let w2 = w * w;
        let first = [
            s,
            w * c,
            -w2 * s / 2.0,
            -w2 * w * c / 6.0,
            w2 * w2 * s / 24.0,
        ];
        let mut sine = [0.0; N];
        for k in 0..N {
            // Beyond the 4th: c_k = ω^k sin(u + kπ/2)/k! = −ω² c_{k−2} / (k (k−1)).
            sine[k] = match first.get(k) {
                Some(c) => *c,
                None => -w2 * sine[k - 2] / (k * (k - 1)) as f64,
            };
        }
        JetN::constant(self.offset) + (e * JetN(sine)).scale(self.amplitude)
    }
}

/// sin/cos of ωt, recomputed only when ω changes from one output to the next.
struct SharedClock {
    t: f64,
    omega: f64,
    sc: (f64, f64),
}

impl SharedClock {
    fn new(t: f64) -> Self {
        Self {
            t,
            omega: f64::NAN,
            sc: (0.0, 1.0),
        }
    }
    fn eval<const N: usize>(&mut self, s: &Sinusoid, e: JetN<N>) -> JetN<N> {
        if s.omega != self.omega {
            self.omega = s.omega;
            self.sc = (s.omega * self.t).sin_cos();
        }
        s.eval_with(self.t, e, self.sc)
    }
}

/// A whole task: the flat outputs of every link, and the envelope.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub name: String,
    pub form: Form,
    pub envelope: Envelope,
    pub x: Sinusoid,
    pub z: Sinusoid,
    /// Absolute link angles, in the vehicle's order (arms, then links).
    pub q: Vec<Sinusoid>,
}

/// Flat outputs at one instant, as jets.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatOutputs {
    pub form: Form,
    /// Position (x, z) [m] of P0 or of the end effector, per `form`.
    pub p: [Jet; 2],
    /// Absolute link angles [rad].
    pub q: Vec<Jet>,
    /// The same outputs to the 10th derivative, when asked for ([`FlatOutputs::with_high_order`]):
    /// the non-protocentric nominal needs them (docs/flatness.md). The trajectory, the plan and
    /// the stop fill them; a caller that sets `p` and `q` by hand leaves them stale, and the
    /// nominal then takes the derivatives above the 4th as zero.
    pub high: Option<HighFlat>,
}

/// Flat outputs to the 10th derivative ([`HIGH_ORDER`] coefficients).
#[derive(Debug, Clone, PartialEq)]
pub struct HighFlat {
    pub p: [JetN<HIGH_ORDER>; 2],
    pub q: Vec<JetN<HIGH_ORDER>>,
}

impl FlatOutputs {
    pub fn new(link_count: usize) -> Self {
        Self {
            form: Form::Base,
            p: [Jet::ZERO; 2],
            q: vec![Jet::ZERO; link_count],
            high: None,
        }
    }

    /// As [`FlatOutputs::new`], with the high-order outputs allocated too.
    pub fn with_high_order(link_count: usize) -> Self {
        Self {
            high: Some(HighFlat {
                p: [JetN::ZERO; 2],
                q: vec![JetN::ZERO; link_count],
            }),
            ..Self::new(link_count)
        }
    }

    /// True when the high-order outputs exist and agree with `p` and `q` (their first five
    /// coefficients are computed by the same operations, so they agree bit for bit).
    pub fn high_is_current(&self) -> bool {
        self.high.as_ref().is_some_and(|h| {
            let same = |a: &Jet, b: &JetN<HIGH_ORDER>| a.0[..] == b.0[..a.0.len()];
            same(&self.p[0], &h.p[0])
                && same(&self.p[1], &h.p[1])
                && self.q.len() == h.q.len()
                && self.q.iter().zip(&h.q).all(|(a, b)| same(a, b))
        })
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TrajectoryFile {
    name: String,
    #[serde(default = "base_form")]
    form: Form,
    omega: f64,
    ramp: f64,
    duration: f64,
    x: PositionFile,
    z: PositionFile,
    arms: Vec<ArmFile>,
}

fn base_form() -> Form {
    Form::Base
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PositionFile {
    offset: f64,
    amplitude: f64,
    omega: Option<f64>,
    #[serde(default)]
    phase_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmFile {
    links: Vec<AngleFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AngleFile {
    offset_deg: f64,
    amplitude_deg: f64,
    omega: Option<f64>,
    #[serde(default)]
    phase_deg: f64,
}

impl Trajectory {
    /// Parses a trajectory and checks that it has one output per link of `vehicle`.
    pub fn from_toml(text: &str, vehicle: &Vehicle) -> Result<Self, DescError> {
        let f: TrajectoryFile = parse_toml(text)?;
        let omega = omega_field("omega", f.omega)?;
        let envelope = Envelope {
            ramp: finite("ramp", f.ramp)?,
            duration: finite("duration", f.duration)?,
        };
        envelope.check()?;
        let pos = |name: &str, p: &PositionFile| -> Result<Sinusoid, DescError> {
            Ok(Sinusoid {
                offset: finite(&format!("{name}.offset"), p.offset)?,
                amplitude: finite(&format!("{name}.amplitude"), p.amplitude)?,
                omega: omega_field(&format!("{name}.omega"), p.omega.unwrap_or(omega))?,
                phase: finite(&format!("{name}.phase_deg"), p.phase_deg)?.to_radians(),
            })
        };
        let x = pos("x", &f.x)?;
        let z = pos("z", &f.z)?;
        if f.arms.len() != vehicle.arms.len() {
            return Err(DescError::new(
                "arms",
                format!(
                    "outputs for {} arms, but vehicle `{}` has {}",
                    f.arms.len(),
                    vehicle.name,
                    vehicle.arms.len()
                ),
            ));
        }
        let mut q = Vec::with_capacity(vehicle.link_count());
        for (i, (arm, varm)) in f.arms.iter().zip(&vehicle.arms).enumerate() {
            if arm.links.len() != varm.links.len() {
                return Err(DescError::new(
                    format!("arms[{i}].links"),
                    format!(
                        "{} link outputs, but arm {} of vehicle `{}` has {} links",
                        arm.links.len(),
                        i + 1,
                        vehicle.name,
                        varm.links.len()
                    ),
                ));
            }
            for (j, l) in arm.links.iter().enumerate() {
                let at = |k: &str| format!("arms[{i}].links[{j}].{k}");
                q.push(Sinusoid {
                    offset: finite(&at("offset_deg"), l.offset_deg)?.to_radians(),
                    amplitude: finite(&at("amplitude_deg"), l.amplitude_deg)?.to_radians(),
                    omega: omega_field(&at("omega"), l.omega.unwrap_or(omega))?,
                    phase: finite(&at("phase_deg"), l.phase_deg)?.to_radians(),
                });
            }
        }
        Ok(Self {
            name: f.name,
            form: f.form,
            envelope,
            x,
            z,
            q,
        })
    }

    /// The trajectory as a trajectory file that [`Trajectory::from_toml`] reads back to the same
    /// values, with each link's outputs grouped by arm as `vehicle` has them. Angles are written
    /// in degrees, as the file format has them.
    pub fn to_toml(&self, vehicle: &Vehicle) -> String {
        let form = match self.form {
            Form::Base => "base",
            Form::EndEffector => "end_effector",
        };
        // `{:?}` prints the shortest text that parses back to the same f64.
        let mut s = format!(
            "# Written by pam-station. Each flat output is offset + amplitude · e(t) · sin(omega t + phase).\n\
             name = {:?}\nform = \"{form}\"\nomega = {:?}                 # [rad/s], default of every output\n\
             ramp = {:?}                  # [s]\nduration = {:?}              # [s]\n",
            self.name, self.x.omega, self.envelope.ramp, self.envelope.duration
        );
        for (key, p) in [("x", &self.x), ("z", &self.z)] {
            s += &format!(
                "\n[{key}]\noffset = {:?}               # [m]\namplitude = {:?}            # [m]\nomega = {:?}                # [rad/s]\nphase_deg = {:?}\n",
                p.offset,
                p.amplitude,
                p.omega,
                p.phase.to_degrees()
            );
        }
        let mut k = 0;
        for arm in &vehicle.arms {
            s += "\n[[arms]]\nlinks = [\n";
            for _ in &arm.links {
                if let Some(q) = self.q.get(k) {
                    s += &format!(
                        "  {{ offset_deg = {:?}, amplitude_deg = {:?}, omega = {:?}, phase_deg = {:?} }},\n",
                        q.offset.to_degrees(),
                        q.amplitude.to_degrees(),
                        q.omega,
                        q.phase.to_degrees()
                    );
                }
                k += 1;
            }
            s += "]\n";
        }
        s
    }

    /// Replaces the ramp [s] (CLI `--ramp`).
    pub fn with_ramp(mut self, ramp: f64) -> Result<Self, DescError> {
        self.envelope.ramp = ramp;
        self.envelope.check()?;
        Ok(self)
    }

    /// Replaces the hold time [s] (CLI `--duration`).
    pub fn with_duration(mut self, duration: f64) -> Result<Self, DescError> {
        self.envelope.duration = duration;
        self.envelope.check()?;
        Ok(self)
    }

    /// Task length [s].
    pub fn total(&self) -> f64 {
        self.envelope.total()
    }

    /// Evaluates every flat output at task time `t` into `out`, and into its high-order outputs
    /// when it has them (allocation-free).
    pub fn eval(&self, t: f64, out: &mut FlatOutputs) {
        out.form = self.form;
        self.eval_jets(t, &mut out.p, &mut out.q);
        if let Some(h) = &mut out.high {
            self.eval_jets(t, &mut h.p, &mut h.q);
        }
    }

    fn eval_jets<const N: usize>(&self, t: f64, p: &mut [JetN<N>; 2], q: &mut [JetN<N>]) {
        let e = self.envelope.eval_n(t);
        let mut clock = SharedClock::new(t);
        *p = [clock.eval(&self.x, e), clock.eval(&self.z, e)];
        for (o, s) in q.iter_mut().zip(&self.q) {
            *o = clock.eval(s, e);
        }
    }
}

impl Envelope {
    fn check(&self) -> Result<(), DescError> {
        if !(self.ramp.is_finite() && self.ramp >= 0.0) {
            return Err(DescError::new(
                "ramp",
                format!("must be zero or positive seconds (got {})", self.ramp),
            ));
        }
        if self.ramp > MAX_RAMP_S {
            return Err(DescError::new(
                "ramp",
                format!("at most {MAX_RAMP_S} s (got {:?})", self.ramp),
            ));
        }
        if !(self.duration.is_finite() && self.duration >= 0.0) {
            return Err(DescError::new(
                "duration",
                format!("must be zero or positive seconds (got {})", self.duration),
            ));
        }
        if self.total() > MAX_TASK_S {
            return Err(DescError::new(
                "duration",
                format!(
                    "the task (ramp-in, {:?} s, ramp-out) lasts at most {MAX_TASK_S} s (got {:?} s)",
                    self.duration,
                    self.total()
                ),
            ));
        }
        Ok(())
    }
}

impl FlatOutputs {
    /// P0 from the flat outputs: itself, or (Fact 1) p0 = p_e − Σ R(q_i) d̄_i along arm 1, with
    /// `sc` the sines and cosines of the absolute link angles q. Arm 1's attachment is not
    /// subtracted: it depends on θ0 (the nominal does it, docs/flatness.md).
    pub(super) fn base_position(&self, vehicle: &Vehicle, sc: &[(Jet, Jet)]) -> Jet2 {
        base_position(self.form, self.p, vehicle, sc)
    }
}

/// [`FlatOutputs::base_position`] for jets of any order.
pub(super) fn base_position<const N: usize>(
    form: Form,
    p: [JetN<N>; 2],
    vehicle: &Vehicle,
    sc: &[(JetN<N>, JetN<N>)],
) -> [JetN<N>; 2] {
    match form {
        Form::Base => p,
        Form::EndEffector => {
            let mut p = p;
            if let Some(arm) = vehicle.arms.first() {
                for (link, sc) in arm.links.iter().zip(sc) {
                    let d_bar = rotate_xz(*sc, link.d_bar());
                    p = [p[0] - d_bar[0], p[1] - d_bar[1]];
                }
            }
            p
        }
    }
}
