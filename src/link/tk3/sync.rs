//! Time from sequence numbers (CONVENTIONS §6.1): LAAS's `mk_get_ts`, after Olson's passive
//! synchronisation (IROS 2010), and the measured rate of a stream. Pure: the arrival time is
//! passed in [s, any monotonic clock].

/// One sequence-numbered source's clock (a stream, or one motor's `M`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassiveSync {
    /// The last sequence number, once one has arrived.
    seq: Option<u8>,
    /// Arrival of the last sample [s].
    last: f64,
    /// The remote time [s].
    remote: f64,
    /// The largest (remote − arrival) seen, drifting down [s]; −∞ until anchored.
    offset: f64,
    /// The running median of 1 / inter-arrival time and its adaptive step.
    rmed: f64,
    rerr: f64,
    rgain: f64,
}

impl Default for PassiveSync {
    fn default() -> Self {
        Self::new()
    }
}

/// What one sample gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped {
    /// The sample's time on the arrival clock [s].
    pub stamp: f64,
    /// Samples lost since the previous one (0 when consecutive).
    pub lost: u32,
}

/// Above this many sequence numbers between two samples, more than 255 may have been lost:
/// the offset starts over.
pub const MAX_SEQ_GAP: u8 = 16;
/// Assumed drift of the board's clock: 0.1 %.
pub const CLOCK_DRIFT: f64 = 0.001;
/// A stamp more than this before the arrival re-anchors the offset [s]: the board is not
/// sending at the requested rate.
pub const MAX_LAG: f64 = 0.005;
/// At or below this requested rate [Hz], the arrival time is the stamp.
pub const MIN_SYNC_RATE: f64 = 0.1;

impl PassiveSync {
    pub fn new() -> Self {
        Self {
            seq: None,
            last: 0.0,
            remote: 0.0,
            offset: f64::NEG_INFINITY,
            rmed: 0.0,
            rerr: 0.0,
            rgain: 0.0,
        }
    }

    /// Forgets the offset (new periods sent), keeping the rate estimate.
    pub fn reset_offset(&mut self) {
        self.offset = f64::NEG_INFINITY;
    }

    /// Whether `seq` repeats the last sample's: a duplicate, to drop.
    pub fn is_duplicate(&self, seq: u8) -> bool {
        self.seq == Some(seq)
    }

    /// The running median of the instantaneous rate [Hz].
    pub fn median_rate(&self) -> f64 {
        self.rmed
    }

    /// Time of the last sample's arrival [s], if any.
    pub fn last_arrival(&self) -> Option<f64> {
        self.seq.map(|_| self.last)
    }

    /// Stamps a sample `seq` that arrived at `arrival` [s], for a stream requested at `rate`
    /// [Hz], as `mk_get_ts`; `lprate` is the stream's measured rate, low-passed here (gain 0.1).
    /// A duplicate returns `None` and changes nothing.
    pub fn stamp(&mut self, seq: u8, arrival: f64, rate: f64, lprate: &mut f64) -> Option<Stamped> {
        if self.is_duplicate(seq) {
            return None;
        }
        let ats = arrival;
        // The first sample has no inter-arrival time: it only anchors.
        if self.seq.is_some() {
            // The running median of 1 / Δt: a step that doubles while the estimate stays on one
            // side, and halves otherwise (not below 0.01).
            let df = 1.0 / (ats - self.last);
            if df > self.rmed {
                self.rerr = (3.0 * self.rerr + 1.0) / 4.0;
            } else {
                self.rerr = (3.0 * self.rerr - 1.0) / 4.0;
            }
            if self.rerr.abs() > 0.75 {
                self.rgain *= 2.0;
            } else {
                self.rgain /= 2.0;
            }
            if self.rgain < 0.01 {
                self.rgain = 0.01;
            }
            if df > self.rmed {
                self.rmed += self.rgain;
            } else {
                self.rmed -= self.rgain;
            }
            *lprate += 0.1 * (self.rmed - *lprate);
        }

        let ds = self.seq.map_or(0, |s| seq.wrapping_sub(s));
        let lost = u32::from(ds.saturating_sub(1));
        if ds > MAX_SEQ_GAP {
            self.offset = f64::NEG_INFINITY;
        } else if rate > MIN_SYNC_RATE {
            self.offset -= CLOCK_DRIFT * ds as f64 / rate;
        } else {
            self.offset = 0.0;
        }
        self.last = ats;
        self.seq = Some(seq);
        if rate > MIN_SYNC_RATE {
            self.remote += ds as f64 / rate;
        } else {
            self.remote = ats;
        }
        if self.remote - ats > self.offset {
            self.offset = self.remote - ats;
        }
        let stamp = if ats - (self.remote - self.offset) > MAX_LAG {
            self.offset = self.remote - ats;
            ats
        } else {
            self.remote - self.offset
        };
        Some(Stamped { stamp, lost })
    }
}

/// A stream's requested and measured rates [Hz].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamRate {
    pub requested: f64,
    /// The low-passed running median; 0 once the last sample is older than
    /// [`SILENT_PERIODS`] requested periods.
    pub measured: f64,
}

/// A stream silent for this many requested periods measures 0 (the median alone would never
/// see a stream that stops).
pub const SILENT_PERIODS: f64 = 10.0;

/// The rate check of LAAS's start and servo: 80 % of the requested rate.
pub const RATE_FRACTION: f64 = 0.8;

impl StreamRate {
    pub fn new(requested: f64) -> Self {
        Self {
            requested,
            measured: 0.0,
        }
    }

    /// Zeroes the measured rate when the newest sample `last` [s] is older than
    /// [`SILENT_PERIODS`] requested periods at `now` (or never came).
    pub fn check_silence(&mut self, last: Option<f64>, now: f64) {
        if self.requested <= MIN_SYNC_RATE {
            self.measured = 0.0;
            return;
        }
        match last {
            Some(l) if now - l <= SILENT_PERIODS / self.requested => {}
            _ => self.measured = 0.0,
        }
    }

    /// At least [`RATE_FRACTION`] of the requested rate (a stream that is off always passes).
    pub fn ok(&self) -> bool {
        self.requested <= 0.0 || self.measured >= RATE_FRACTION * self.requested
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_stream_is_stamped_at_its_rate_and_measured_at_it() {
        let mut s = PassiveSync::new();
        let mut r = StreamRate::new(1000.0);
        let mut prev: Option<f64> = None;
        for k in 0..3000u32 {
            // Every fifth arrival is 0.4 ms late (a busy host).
            let jitter = if k % 5 == 2 { 0.0004 } else { 0.0 };
            let t = 10.0 + k as f64 * 1e-3 + jitter;
            let st = s.stamp(k as u8, t, 1000.0, &mut r.measured).unwrap();
            assert_eq!(st.lost, 0);
            if let Some(p) = prev {
                if k > 10 {
                    // Olson: the stamps follow the board's clock, not the jitter.
                    assert!(
                        ((st.stamp - p) - 1e-3).abs() < 3e-6,
                        "{k}: {}",
                        st.stamp - p
                    );
                }
            }
            assert!(st.stamp <= t + 1e-12);
            prev = Some(st.stamp);
        }
        assert!((r.measured - 1000.0).abs() < 50.0, "{}", r.measured);
        assert!(r.ok());
        r.check_silence(s.last_arrival(), 12.999 + 0.005);
        assert!(r.measured > 0.0);
        r.check_silence(s.last_arrival(), 12.999 + 0.011);
        assert_eq!(r.measured, 0.0);
        assert!(!r.ok());
    }

    #[test]
    fn duplicates_are_refused_and_losses_counted() {
        let mut s = PassiveSync::new();
        let mut lp = 0.0;
        assert!(s.stamp(0, 1.0, 100.0, &mut lp).is_some());
        assert!(s.stamp(0, 1.01, 100.0, &mut lp).is_none());
        assert_eq!(s.stamp(4, 1.04, 100.0, &mut lp).unwrap().lost, 3);
        // Across the wrap of the 8-bit sequence number.
        assert_eq!(s.stamp(254, 1.05, 100.0, &mut lp).unwrap().lost, 249);
        assert_eq!(s.stamp(1, 1.08, 100.0, &mut lp).unwrap().lost, 2);
    }

    #[test]
    fn a_board_slower_than_requested_is_re_anchored_at_the_arrival() {
        let mut s = PassiveSync::new();
        let mut lp = 0.0;
        let mut last = 0.0;
        for k in 0..100u32 {
            // Requested 1 kHz, sent at 700 Hz.
            let t = k as f64 / 700.0;
            last = s.stamp(k as u8, t, 1000.0, &mut lp).unwrap().stamp;
            assert!(t - last <= MAX_LAG + 1e-9);
        }
        let t = 99.0 / 700.0;
        assert!(t - last <= MAX_LAG);
        assert!(lp < 800.0, "{lp}");
    }
}
