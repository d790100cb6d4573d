//! The divergence alarm's detector (`docs/safety.md`, "Divergence alarm"): a growing
//! oscillation of the pitch or position error, and an actuator held at its limit. Pure and
//! allocation-free; the loop feeds it once per tick and decides what an alarm does.
//!
//! **Growing oscillation.** Each watched error (pitch θ0 − θ0^d, and P0's x and z errors) goes
//! through a band-pass ([`HIGH_PASS_HZ`] to [`LOW_PASS_HZ`]) that removes steady offsets and the
//! measurement noise. Its zero crossings (with a hysteresis of [`HYSTERESIS`] of the channel's floor)
//! split it into half-cycles; each half-cycle leaves its peak |e| and its duration. An alarm
//! needs the last [`PEAKS`] half-cycle peaks, which span [`PERIODS`] periods, to
//! - grow: every peak larger than the one a period before (the same sign, so a residual offset
//!   cannot fake it);
//! - grow fast enough: `(last / first)^(1/PERIODS) − 1 ≥` [`MIN_GROWTH_PER_PERIOD`];
//! - be one oscillation: the half-cycles' durations within a factor [`MAX_HALF_PERIOD_SPREAD`] of
//!   each other, at a frequency in [[`MIN_HZ`], [`MAX_HZ`]];
//! - be visible: the last peak above the channel's floor ([`FLOOR`]).
//!
//! A damped transient (take-off, Stop, a step) has shrinking peaks. A task's ramp-in grows its
//! errors over one task period (3 s at 1/3 Hz: two half-cycles, not the six this needs), but
//! with lightly damped gains it drives a 1 Hz mode up over three periods: a window that began
//! during a ramp or a transition raises no alarm ([`Detector::reference_ramping`]). The
//! realistic model's noise (CONVENTIONS §5: 0.3° attitude, 1 mm position) stays seven to ten
//! times under the floors after the filter.
//!
//! **Saturation.** Any rotor at its thrust limit (minimum or maximum) or any arm motor command at
//! its velocity or torque limit, continuously for more than [`SATURATION_HOLD`].
//!
//! Each kind latches for its episode: an oscillation alarm re-arms after [`REARM_CALM`] of calm
//! (every channel under its floor, nothing growing), a saturation alarm after
//! [`SATURATION_REARM`] with no actuator at a limit.

use crate::vehicle::{MAX_LINKS, MAX_ROTORS};

/// Periods an oscillation must grow over: 3 (issue 13).
/// How many reference frequencies the detector knows ([`Detector::forced`]).
pub const FORCED: usize = 4;
/// A window within this fraction of a reference frequency is the task's forced response.
pub const FORCED_BAND: f64 = 0.25;

pub const PERIODS: usize = 3;
/// Half-cycle peaks in the window: 2 per period, plus the first.
pub const PEAKS: usize = 2 * PERIODS + 1;
/// Least growth of the peaks per period [-], default 0.08 (8 %/period, ζ ≈ −0.012). A mode
/// growing slower takes over 9 periods (9 s at 1 Hz) to double: time for the operator to see it.
/// Noise-driven beats of a well-damped loop do not grow monotonically over 3 periods by as much.
pub const MIN_GROWTH_PER_PERIOD: f64 = 0.08;
/// The watched channels' floors [rad, m, m]: pitch 1°, x and z 1 cm. Below them an oscillation
/// is not alarmed (but still counts against calm). They are seven to ten times the envelope the
/// realistic model's noise leaves after the filter in hover (0.06–0.14° of pitch, about 1 mm of
/// x and z with K^D_R0 = 0.8), and 1/60 of the tilt limit.
pub const FLOOR: [f64; CHANNELS] = [0.017_453_292_519_943_295, 0.01, 0.01];
/// Band of the oscillations watched [Hz]: 0.2 to 5 (the vehicle's modes are near 1 Hz).
pub const MIN_HZ: f64 = 0.2;
pub const MAX_HZ: f64 = 5.0;
/// Largest ratio between the window's half-cycle durations [-], default 2.
pub const MAX_HALF_PERIOD_SPREAD: f64 = 2.0;
/// The band-pass: a first-order high-pass (removes offsets, e.g. the mass mismatch's height
/// error) and two first-order low-passes (remove the measurement noise) [Hz].
pub const HIGH_PASS_HZ: f64 = 0.1;
pub const LOW_PASS_HZ: f64 = 5.0;
/// Zero-crossing hysteresis, as a fraction of the channel's floor: 0.02 (0.02° of pitch, 0.2 mm),
/// under the realistic model's filtered noise, so a growing mode fills its window of peaks
/// well before it reaches the floor.
pub const HYSTERESIS: f64 = 0.02;
/// A rotor or servo at its limit longer than this raises the saturation alarm [s]: 0.5.
pub const SATURATION_HOLD: f64 = 0.5;
/// Calm needed before the oscillation alarm re-arms [s]: 5.
pub const REARM_CALM: f64 = 5.0;
/// Time with no actuator at a limit before the saturation alarm re-arms [s]: 2.
pub const SATURATION_REARM: f64 = 2.0;
/// An envelope under this fraction of its floor is numerical dust, for
/// [`Detector::flew_calm`]: 1e-9 (a noise-free simulation's unstable mode starts near there).
pub const RESOLUTION: f64 = 1e-9;
/// The envelope's trend for [`Detector::flew_calm`]: growing when it is more than
/// `TREND_RATIO` times what it was `TREND_TIME` seconds ago (2 and 5: a mode growing 15 %/s).
/// Noise makes it fluctuate by less, most of the time; it only delays the proof.
pub const TREND_RATIO: f64 = 2.0;
pub const TREND_TIME: f64 = 5.0;
/// The trend's samples, one a second: now and each of the last `TREND_TIME` seconds.
const TREND_SAMPLES: usize = TREND_TIME as usize + 1;
/// Time constant of the envelope's decay [s]: 1 (a period of the 1 Hz mode).
const ENVELOPE_TIME: f64 = 1.0;
/// A half-cycle longer than this ends the window: the signal is not oscillating [s].
const LONGEST_HALF: f64 = 0.5 / MIN_HZ;

/// Watched channels: pitch, x, z.
pub const CHANNELS: usize = 3;

/// What oscillates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// The pitch error θ0 − θ0^d [rad].
    Pitch,
    /// P0's horizontal error x0 − x0^d [m].
    X,
    /// P0's vertical error z0 − z0^d [m].
    Z,
}

impl Channel {
    pub const ALL: [Channel; CHANNELS] = [Channel::Pitch, Channel::X, Channel::Z];
    pub fn as_str(&self) -> &'static str {
        match self {
            Channel::Pitch => "pitch",
            Channel::X => "horizontal position",
            Channel::Z => "vertical position",
        }
    }
    /// The amplitude in the unit the operator reads: "±4.2°", "±3.1 cm".
    pub fn amplitude_text(&self, amplitude: f64) -> String {
        match self {
            Channel::Pitch => format!("±{:.1}°", amplitude.to_degrees()),
            Channel::X | Channel::Z => format!("±{:.1} cm", amplitude * 100.0),
        }
    }
}

/// Which limit an actuator is at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Limit {
    #[default]
    None,
    /// A rotor at its minimum thrust.
    Min,
    /// A rotor at its maximum thrust.
    Max,
    /// An arm motor commanded at its velocity limit.
    Velocity,
    /// An arm motor commanded at its torque limit.
    Torque,
}

/// An actuator, numbered from 0 in the vehicle's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actuator {
    Rotor(usize),
    /// An arm motor, in the vehicle's link order (arms, then links).
    Motor(usize),
}

/// What the detector found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Finding {
    Oscillation {
        channel: Channel,
        /// Growth of the peaks per period [-] (0.35: 35 %).
        growth_per_period: f64,
        frequency_hz: f64,
        /// The last half-cycle's peak [rad or m].
        amplitude: f64,
    },
    Saturation {
        actuator: Actuator,
        limit: Limit,
        /// How long it has been at the limit [s].
        held_s: f64,
    },
}

/// What an alarm did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlarmAction {
    /// Reported only: a saturation, or an oscillation with the gains the flight armed with.
    AlarmOnly,
    /// Reported only: the gains were changed in flight, but those flying had flown calm (or are
    /// the set an earlier alarm reverted to).
    GainsFlewCalm,
    /// Reported only: the gains changed, but no set has flown calm yet to go back to.
    NoStableSet,
    /// Reported only: the revert is switched off (`FlightConfig::revert_on_divergence`).
    RevertOff,
    /// The gains were reverted to the last set that flew calm.
    RevertedGains,
}

/// The gains flying must fly calm this long before they count as stable (the set an alarm
/// reverts to) [s]: 10.
pub const PROVE_TIME: f64 = 10.0;

/// How many alarms a flight keeps (later ones are counted, not kept): 32.
pub const MAX_ALARMS: usize = 32;

/// The alarms of a flight, in a fixed array: the loop never allocates for them.
#[derive(Debug, Clone, Copy)]
pub struct AlarmLog {
    items: [Alarm; MAX_ALARMS],
    len: usize,
    /// All alarms raised, kept or not.
    pub raised: u32,
}

impl Default for AlarmLog {
    fn default() -> Self {
        Self::new()
    }
}

impl AlarmLog {
    pub const fn new() -> Self {
        const BLANK: Alarm = Alarm {
            t: f64::NAN,
            finding: Finding::Saturation {
                actuator: Actuator::Rotor(0),
                limit: Limit::None,
                held_s: 0.0,
            },
            action: AlarmAction::AlarmOnly,
        };
        Self {
            items: [BLANK; MAX_ALARMS],
            len: 0,
            raised: 0,
        }
    }
    pub fn push(&mut self, alarm: Alarm) {
        if self.len < MAX_ALARMS {
            self.items[self.len] = alarm;
            self.len += 1;
        }
        self.raised = self.raised.saturating_add(1);
    }
    pub fn as_slice(&self) -> &[Alarm] {
        &self.items[..self.len]
    }
    pub fn last(&self) -> Option<Alarm> {
        self.as_slice().last().copied()
    }
}

/// An alarm the loop raised: when, what, and what it did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alarm {
    /// Since the start of the flight [s].
    pub t: f64,
    pub finding: Finding,
    pub action: AlarmAction,
}

impl Alarm {
    /// `oscillation` or `saturation` (the `kind` of `fly --json`'s alarms).
    pub fn kind(&self) -> &'static str {
        match self.finding {
            Finding::Oscillation { .. } => "oscillation",
            Finding::Saturation { .. } => "saturation",
        }
    }

    /// In plain words with units, e.g. "pitch oscillation growing 35 %/period at 1.1 Hz
    /// (±4.2°) — gains reverted to the last stable set". Allocates: not for the tick.
    pub fn detail(&self) -> String {
        let what = match self.finding {
            Finding::Oscillation {
                channel,
                growth_per_period,
                frequency_hz,
                amplitude,
            } => format!(
                "{} oscillation growing {:.0} %/period at {:.1} Hz ({})",
                channel.as_str(),
                growth_per_period * 100.0,
                frequency_hz,
                channel.amplitude_text(amplitude)
            ),
            Finding::Saturation {
                actuator,
                limit,
                held_s,
            } => {
                let who = match actuator {
                    Actuator::Rotor(k) => format!("rotor {}", k + 1),
                    Actuator::Motor(k) => format!("arm motor {}", k + 1),
                };
                let at = match limit {
                    Limit::Min => "its minimum thrust",
                    Limit::Max => "its maximum thrust",
                    Limit::Velocity => "its velocity limit",
                    Limit::Torque => "its torque limit",
                    Limit::None => "a limit",
                };
                format!("{who} held at {at} for {held_s:.1} s")
            }
        };
        let action = match (self.action, self.finding) {
            (AlarmAction::RevertedGains, _) => "gains reverted to the last stable set",
            (AlarmAction::AlarmOnly, Finding::Oscillation { .. }) => {
                "alarm only: the gains were not changed in flight"
            }
            (AlarmAction::GainsFlewCalm, _) => {
                "alarm only: the gains flying had already flown calm"
            }
            (AlarmAction::NoStableSet, _) => {
                "alarm only: no gains have flown calm yet to go back to"
            }
            (AlarmAction::RevertOff, _) => "alarm only: the revert is off",
            (AlarmAction::AlarmOnly, Finding::Saturation { .. }) => "alarm only",
        };
        format!("{what} — {action}")
    }

    /// The banner's text: "ALARM at t = 12.34 s: …".
    pub fn banner(&self) -> String {
        format!("ALARM at t = {:.2} s: {}", self.t, self.detail())
    }
}

/// A window of peaks that grows as an alarm needs.
struct Window {
    growth: f64,
    frequency: f64,
    amplitude: f64,
    /// Its duration [s].
    span: f64,
}

/// The filters' coefficients for one tick of `dt`: the same for every channel.
struct Coefficients {
    low: f64,
    high: f64,
    decay: f64,
}

impl Coefficients {
    fn new(dt: f64) -> Self {
        let a = |hz: f64| 1.0 - (-dt * 2.0 * std::f64::consts::PI * hz).exp();
        Self {
            low: a(LOW_PASS_HZ),
            high: a(HIGH_PASS_HZ),
            decay: (-dt / ENVELOPE_TIME).exp(),
        }
    }
}

/// One watched error: its band-pass, the half-cycle being measured and the window of peaks.
#[derive(Debug, Clone, Copy)]
struct Tracker {
    started: bool,
    low1: f64,
    low2: f64,
    slow: f64,
    /// Side of the last crossing (+1, −1; 0 before the first).
    side: f64,
    peak: f64,
    last_cross: f64,
    /// Peaks and durations of the last half-cycles, oldest first.
    peaks: [f64; PEAKS],
    halves: [f64; PEAKS],
    count: usize,
    /// Decaying peak hold of |band-passed error|.
    envelope: f64,
    /// The last window grew (at any amplitude).
    growing: bool,
}

impl Tracker {
    const fn new() -> Self {
        Self {
            started: false,
            low1: 0.0,
            low2: 0.0,
            slow: 0.0,
            side: 0.0,
            peak: 0.0,
            last_cross: 0.0,
            peaks: [0.0; PEAKS],
            halves: [0.0; PEAKS],
            count: 0,
            envelope: 0.0,
            growing: false,
        }
    }

    /// One sample `e` at `t` after `dt`; a finished window's (growth, frequency, amplitude) when
    /// it grows.
    fn update(&mut self, t: f64, k: &Coefficients, e: f64, floor: f64) -> Option<Window> {
        if !self.started {
            *self = Self::new();
            self.started = true;
            (self.low1, self.low2, self.slow) = (e, e, e);
            self.last_cross = t;
        }
        self.low1 += k.low * (e - self.low1);
        self.low2 += k.low * (self.low1 - self.low2);
        self.slow += k.high * (e - self.slow);
        let x = self.low2 - self.slow;
        self.envelope = x.abs().max(self.envelope * k.decay);
        self.peak = self.peak.max(x.abs());
        let hysteresis = HYSTERESIS * floor;
        let mut found = None;
        let crossed = if self.side >= 0.0 {
            x < -hysteresis
        } else {
            x > hysteresis
        };
        if crossed {
            if self.side != 0.0 {
                self.push(self.peak, t - self.last_cross);
                found = self.evaluate(floor);
            }
            self.side = if x > 0.0 { 1.0 } else { -1.0 };
            self.peak = x.abs();
            self.last_cross = t;
        } else if t - self.last_cross > LONGEST_HALF {
            // Too slow to be an oscillation of the band: start the window again.
            self.count = 0;
            self.growing = false;
        }
        found
    }

    fn push(&mut self, peak: f64, half: f64) {
        if self.count == PEAKS {
            self.peaks.copy_within(1.., 0);
            self.halves.copy_within(1.., 0);
            self.count -= 1;
        }
        self.peaks[self.count] = peak;
        self.halves[self.count] = half;
        self.count += 1;
    }

    /// The window's verdict: `Some` when it grows as an alarm needs, `growing` when it grows
    /// at any amplitude.
    fn evaluate(&mut self, floor: f64) -> Option<Window> {
        self.growing = false;
        if self.count < PEAKS {
            return None;
        }
        let p = &self.peaks;
        let rises = (0..PEAKS - 2).all(|i| p[i + 2] > p[i]);
        let growth = (p[PEAKS - 1] / p[0]).powf(1.0 / PERIODS as f64) - 1.0;
        let (lo, hi, sum) = self
            .halves
            .iter()
            .fold((f64::INFINITY, 0.0f64, 0.0), |(lo, hi, s), h| {
                (lo.min(*h), hi.max(*h), s + h)
            });
        let frequency = 0.5 * PEAKS as f64 / sum;
        let one_oscillation =
            hi <= MAX_HALF_PERIOD_SPREAD * lo && (MIN_HZ..=MAX_HZ).contains(&frequency);
        self.growing = rises && growth >= MIN_GROWTH_PER_PERIOD && one_oscillation;
        let amplitude = p[PEAKS - 1];
        (self.growing && amplitude >= floor).then_some(Window {
            growth,
            frequency,
            amplitude,
            span: sum,
        })
    }
}

/// The detector: a tracker per channel, a timer per actuator, and the latches.
#[derive(Debug, Clone)]
pub struct Detector {
    trackers: [Tracker; CHANNELS],
    /// Since when each actuator (rotors, then motors) has been at its limit [s]; NaN: it is not.
    since: [f64; MAX_ROTORS + MAX_LINKS],
    /// Each channel's envelope at the last [`TREND_TIME`] whole seconds, oldest first (see
    /// [`Detector::flew_calm`]), how many are filled, and when the last was taken.
    trend: [[f64; TREND_SAMPLES]; CHANNELS],
    trend_count: usize,
    trend_t: f64,
    /// The last time the reference's amplitude was ramping [s] (see
    /// [`Detector::reference_ramping`]).
    ramping_at: f64,
    /// The reference's own frequencies now [Hz] (0: none), see [`Detector::forced`].
    forced_hz: [f64; FORCED],
    oscillation_latched: bool,
    saturation_latched: bool,
    /// Since when the flight has been calm / free of saturation [s].
    calm_since: f64,
    unsaturated_since: f64,
}

impl Default for Detector {
    fn default() -> Self {
        Self::new()
    }
}

impl Detector {
    pub fn new() -> Self {
        Self {
            trackers: [Tracker::new(); CHANNELS],
            since: [f64::NAN; MAX_ROTORS + MAX_LINKS],
            trend: [[0.0; TREND_SAMPLES]; CHANNELS],
            trend_count: 0,
            trend_t: f64::NAN,
            ramping_at: f64::NEG_INFINITY,
            forced_hz: [0.0; FORCED],
            oscillation_latched: false,
            saturation_latched: false,
            calm_since: f64::NAN,
            unsaturated_since: f64::NAN,
        }
    }

    /// Forgets everything (not flying, or a new flight).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// How long the flight has been calm at `t` [s]: every channel under its floor and nothing
    /// growing, while watched; 0 when it is not calm or not watched.
    pub fn calm_for(&self, t: f64) -> f64 {
        if self.calm_since.is_nan() {
            0.0
        } else {
            t - self.calm_since
        }
    }

    /// Notes that at `t` the reference's oscillation is ramping in (a task's ramp) or the
    /// reference moves through a transition (Stop, a step test). A growing window of peaks that
    /// began before then is the reference's growth, not the loop's: it raises no alarm. (With
    /// lightly damped gains, a task's 3 s ramp-in drives the 1 Hz mode up over three periods.)
    pub fn reference_ramping(&mut self, t: f64) {
        self.ramping_at = t;
    }

    /// The frequencies [Hz] the reference oscillates at now (a task's sinusoids; none outside
    /// the task). A window at one of them (within [`FORCED_BAND`]) is the forced response of the
    /// tracking, whose envelope breathes with the task, not a mode of the loop: no alarm. The
    /// loop's own modes are the analysis's (`docs/control.md`); the designed gains put none
    /// there.
    pub fn forced(&mut self, hz: &[f64]) {
        self.forced_hz = [0.0; FORCED];
        for (f, h) in self.forced_hz.iter_mut().zip(hz) {
            *f = *h;
        }
    }

    fn is_forced(forced: &[f64; FORCED], f: f64) -> bool {
        forced
            .iter()
            .any(|h| *h > 0.0 && (f - h).abs() <= FORCED_BAND * h)
    }

    /// How long the gains flying have flown calm at `t` [s]: [`Detector::calm_for`], but 0
    /// while any channel's envelope is more than [`TREND_RATIO`] times what it was
    /// [`TREND_TIME`] ago (and above [`RESOLUTION`] of its floor). An unstable mode that starts
    /// far under the floor (a noise-free simulation) grows for many seconds before it crosses
    /// the zero-crossing hysteresis; its envelope's trend shows it from the start.
    pub fn flew_calm(&self, t: f64) -> f64 {
        let growing =
            self.trackers
                .iter()
                .zip(&self.trend)
                .zip(FLOOR)
                .any(|((tr, past), floor)| {
                    tr.envelope > RESOLUTION * floor && tr.envelope > TREND_RATIO * past[0]
                });
        if growing || self.trend_count < TREND_SAMPLES {
            0.0
        } else {
            self.calm_for(t)
        }
    }

    /// One tick at `t` [s], `dt` after the last: the errors of [`Channel::ALL`] (NaN: not
    /// watched now, e.g. on the ground or without a reference), each rotor's and each arm
    /// motor's limit. At most one finding per tick, oscillation first; a latched kind finds
    /// nothing until it re-arms.
    pub fn update(
        &mut self,
        t: f64,
        dt: f64,
        errors: [f64; CHANNELS],
        rotors: &[Limit],
        motors: &[Limit],
    ) -> Option<Finding> {
        let watched = errors.iter().all(|e| e.is_finite());
        let forced = self.forced_hz;
        let k = Coefficients::new(dt);
        let mut found = None;
        let mut quiet = watched;
        for ((tracker, e), (channel, floor)) in self
            .trackers
            .iter_mut()
            .zip(errors)
            .zip(Channel::ALL.into_iter().zip(FLOOR))
        {
            if !watched {
                tracker.started = false;
                continue;
            }
            if let Some(w) = tracker.update(t, &k, e, floor) {
                // A window that began while the reference ramped shows the ramp, not the loop.
                let after_ramp = t - w.span > self.ramping_at;
                if found.is_none() && after_ramp && !Self::is_forced(&forced, w.frequency) {
                    found = Some(Finding::Oscillation {
                        channel,
                        growth_per_period: w.growth,
                        frequency_hz: w.frequency,
                        amplitude: w.amplitude,
                    });
                }
            }
            quiet &= tracker.envelope < floor && !tracker.growing;
        }
        if !watched {
            self.trend_count = 0;
            self.trend_t = f64::NAN;
        } else if self.trend_t.is_nan() || t - self.trend_t >= 1.0 {
            self.trend_t = t;
            for (past, tracker) in self.trend.iter_mut().zip(&self.trackers) {
                past.copy_within(1.., 0);
                past[past.len() - 1] = tracker.envelope;
            }
            self.trend_count = (self.trend_count + 1).min(TREND_SAMPLES);
        }
        if !quiet {
            self.calm_since = f64::NAN;
        } else if self.calm_since.is_nan() {
            self.calm_since = t;
        }
        if self.oscillation_latched && self.calm_for(t) >= REARM_CALM {
            self.oscillation_latched = false;
        }
        let found = match found {
            Some(f) if !self.oscillation_latched => {
                self.oscillation_latched = true;
                Some(f)
            }
            _ => None,
        };

        // Saturation: each actuator's time at its limit.
        let mut worst: Option<(usize, f64)> = None;
        let mut any = false;
        let all = rotors.iter().chain(motors).take(self.since.len());
        for (k, (since, limit)) in self.since.iter_mut().zip(all).enumerate() {
            if *limit == Limit::None {
                *since = f64::NAN;
                continue;
            }
            any = true;
            if since.is_nan() {
                *since = t;
            }
            let held = t - *since;
            if worst.is_none_or(|(_, h)| held > h) {
                worst = Some((k, held));
            }
        }
        if any {
            self.unsaturated_since = f64::NAN;
        } else if self.unsaturated_since.is_nan() {
            self.unsaturated_since = t;
        }
        if self.saturation_latched
            && !self.unsaturated_since.is_nan()
            && t - self.unsaturated_since >= SATURATION_REARM
        {
            self.saturation_latched = false;
        }
        if found.is_some() || self.saturation_latched {
            return found;
        }
        match worst {
            Some((k, held)) if held > SATURATION_HOLD => {
                self.saturation_latched = true;
                let (actuator, limit) = if k < rotors.len() {
                    (Actuator::Rotor(k), rotors[k])
                } else {
                    (Actuator::Motor(k - rotors.len()), motors[k - rotors.len()])
                };
                Some(Finding::Saturation {
                    actuator,
                    limit,
                    held_s: held,
                })
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Actuator, Channel, Detector, Finding, Limit, FLOOR};

    /// Feeds `f(t)` as the pitch error at 500 Hz for `seconds`; the first finding's time.
    fn first_alarm(seconds: f64, f: impl Fn(f64) -> f64) -> Option<(f64, Finding)> {
        let mut d = Detector::new();
        let dt = 0.002;
        let none: [Limit; 0] = [];
        (0..(seconds / dt) as usize).find_map(|k| {
            let t = k as f64 * dt;
            d.update(t, dt, [f(t), 0.0, 0.0], &none, &none)
                .map(|found| (t, found))
        })
    }

    #[test]
    fn a_growing_oscillation_is_found_with_its_rate_and_frequency() {
        // 35 %/period at 1.1 Hz from 0.5°.
        let (f, g) = (1.1, 0.35f64);
        let sigma = f * g.ln_1p();
        let (t, found) = first_alarm(20.0, |t| {
            0.5f64.to_radians() * (sigma * t).exp() * (2.0 * std::f64::consts::PI * f * t).sin()
        })
        .expect("an alarm");
        let Finding::Oscillation {
            channel,
            growth_per_period,
            frequency_hz,
            amplitude,
        } = found
        else {
            panic!("{found:?}")
        };
        assert_eq!(channel, Channel::Pitch);
        assert!((growth_per_period - g).abs() < 0.03, "{growth_per_period}");
        assert!((frequency_hz - f).abs() < 0.03, "{frequency_hz}");
        assert!(amplitude >= FLOOR[0]);
        // It needs 3.5 periods of peaks above the floor's reach, no more than two periods later.
        let above = (FLOOR[0] / 0.5f64.to_radians()).ln() / sigma;
        assert!(t > 3.0 / f && t < above + 2.5 / f, "t = {t}, above {above}");
    }

    #[test]
    fn damped_steady_and_slowly_growing_oscillations_are_not() {
        let s = |t: f64| (2.0 * std::f64::consts::PI * t).sin();
        // Damped (ζ = 0.05), steady at 4°, growing 4 %/period, and growing but under the floor.
        assert!(first_alarm(30.0, |t| 0.2 * (-0.3 * t).exp() * s(t)).is_none());
        assert!(first_alarm(30.0, |t| 0.07 * s(t)).is_none());
        assert!(first_alarm(30.0, |t| 0.02 * (0.04f64.ln_1p() * t).exp() * s(t)).is_none());
        assert!(first_alarm(8.0, |t| 1e-4 * (0.3 * t).exp() * s(t)).is_none());
    }

    #[test]
    fn a_window_that_began_while_the_reference_ramped_raises_no_alarm() {
        // A 1 Hz oscillation whose amplitude follows a ramp up to 3°, from 5 s to 9 s.
        let f = |t: f64| {
            let e = ((t - 5.0) / 4.0).clamp(0.0, 1.0);
            3f64.to_radians() * (0.05 + e) * (2.0 * std::f64::consts::PI * t).sin()
        };
        let mut found = [None, None];
        for (ramping, found) in [false, true].into_iter().zip(&mut found) {
            let mut d = Detector::new();
            let none: [Limit; 0] = [];
            for k in 0..10_000 {
                let t = k as f64 * 0.002;
                if ramping && (5.0..=9.0).contains(&t) {
                    d.reference_ramping(t);
                }
                if let Some(f) = d.update(t, 0.002, [f(t), 0.0, 0.0], &none, &none) {
                    found.get_or_insert((t, f));
                }
            }
        }
        assert!(found[0].is_some(), "unmarked, the ramp looks like growth");
        assert!(found[1].is_none(), "{:?}", found[1]);
    }

    #[test]
    fn an_update_is_cheap_next_to_the_period() {
        let mut d = Detector::new();
        let (rotors, motors) = ([Limit::None; 4], [Limit::None; 2]);
        let n = 200_000;
        let start = std::time::Instant::now();
        for k in 0..n {
            let t = k as f64 * 0.002;
            let e = 0.01 * (6.0 * t).sin();
            std::hint::black_box(d.update(t, 0.002, [e, e, e], &rotors, &motors));
        }
        let us = start.elapsed().as_secs_f64() * 1e6 / n as f64;
        eprintln!("Detector::update: {us:.3} µs");
        // Debug builds are slower; the loop's period is 2000 µs.
        assert!(us < 20.0, "{us} µs");
    }

    #[test]
    fn saturation_held_half_a_second_fires_once_per_episode() {
        let mut d = Detector::new();
        let dt = 0.002;
        let mut fired = Vec::new();
        for k in 0..5000 {
            let t = k as f64 * dt;
            // Rotor 2 at its maximum from 1 s to 1.4 s (too short), then from 2 s to 5 s, and
            // again from 8 s.
            let at = (1.0..1.4).contains(&t) || (2.0..5.0).contains(&t) || t >= 8.0;
            let mut rotors = [Limit::None; 4];
            if at {
                rotors[1] = Limit::Max;
            }
            if let Some(f) = d.update(t, dt, [0.0; 3], &rotors, &[Limit::None; 2]) {
                fired.push((t, f));
            }
        }
        assert_eq!(fired.len(), 2, "{fired:?}");
        assert!((fired[0].0 - 2.5).abs() < 0.01 && (fired[1].0 - 8.5).abs() < 0.01);
        assert!(matches!(
            fired[0].1,
            Finding::Saturation {
                actuator: Actuator::Rotor(1),
                limit: Limit::Max,
                ..
            }
        ));
    }
}
