//! Causal, real-time detector of the systolic pump-flow peak: one peak per cardiac cycle.
//!
//! The flow is smoothed by a 3-sample moving average (15 ms at 200 Hz, suppressing single-sample
//! spikes). A beat is armed by the systolic upstroke: the sample-to-sample rise of the smoothed flow
//! exceeds `slope_level` times a slow envelope of the largest rises (it follows a larger rise at once
//! and decays with time constant `envelope_tau / 3` s). Diastolic bumps rise far more slowly, so they
//! do not arm. The slope envelope learns only outside the refractory period: with suction the flow
//! drops into a notch at end-systole and refills steeply within that period, and a refill learned
//! as an upstroke would lift the arming level above the next, gentler systolic upstroke (every other
//! beat missed). Once armed, the running maximum is the candidate peak; it is confirmed when the flow
//! has fallen `drop` of the flow envelope range below it (or after `confirm_s` s without a higher
//! sample, if finite: off by default, since a flat diastolic plateau after a suction notch would be
//! confirmed as a peak), and kept only if it stands above `env_min + level * (env_max - env_min)`
//! (an atrial-kick bump or a suction notch is lower). A refractory period of `refractory` times the
//! median of the last five peak-to-peak intervals (clamped to [`min_interval_s`,
//! `max_refractory_s`]) follows each peak; heart-rate changes adapt through the median, the upper
//! clamp keeps a wrong median from hiding the next beat, and an interval longer than 1.6 times the
//! median (a missed beat) is not recorded, so one miss cannot lengthen the refractory period and
//! cause more. `scripts/peak_detector_check.py` counts misses and extras against the true beats.
//!
//! Sample indices are `u64` and only their differences become floats, so the detector behaves the
//! same after days of samples in f32 as in the first minute.

use crate::real::Real;

/// The detector's state: 3 smoothing samples, three envelopes, a candidate, five intervals.
#[derive(Debug, Clone)]
pub struct PeakDetector<T: Real> {
    fs: T,
    pub slope_level: T,
    pub level: T,
    pub drop: T,
    pub confirm_s: T,
    pub refractory: T,
    pub min_interval_s: T,
    pub max_refractory_s: T,
    pub envelope_tau: T,
    hist: [T; 3],
    prev_s: T,
    n: u64,
    env_max: T,
    env_min: T,
    env_slope: T,
    cand: Option<(u64, T)>,
    last_peak: Option<u64>,
    intervals: [T; 5],
    /// Recorded intervals (at most 5) and the slot of the next one.
    n_intervals: usize,
    next_interval: usize,
}

impl<T: Real> PeakDetector<T> {
    /// A detector for samples at `fs` Hz (finite, > 0: the caller's check).
    #[must_use]
    pub fn new(fs: T) -> Self {
        PeakDetector {
            fs,
            slope_level: T::of(0.4),
            level: T::of(0.5),
            drop: T::of(0.15),
            confirm_s: T::INFINITY,
            refractory: T::of(0.6),
            min_interval_s: T::of(0.25),
            max_refractory_s: T::of(0.6),
            envelope_tau: T::of(3.0),
            hist: [T::ZERO; 3],
            prev_s: T::NAN,
            n: 0,
            env_max: T::NEG_INFINITY,
            env_min: T::INFINITY,
            env_slope: T::ZERO,
            cand: None,
            last_peak: None,
            intervals: [T::ZERO; 5],
            n_intervals: 0,
            next_interval: 0,
        }
    }

    /// Median of the recorded peak-to-peak intervals, s (None before the first).
    fn median_interval(&self) -> Option<T> {
        let k = self.n_intervals;
        if k == 0 {
            return None;
        }
        let mut v = self.intervals;
        let v = &mut v[..k];
        v.sort_unstable_by(T::total_cmp);
        Some(if k % 2 == 1 {
            v[k / 2]
        } else {
            T::of(0.5) * (v[k / 2 - 1] + v[k / 2])
        })
    }

    /// Feed one sample; returns the sample index of a peak confirmed by this sample, if any.
    /// Non-finite samples (dropouts) are skipped: they neither move the envelopes nor make peaks.
    pub fn push(&mut self, q: T) -> Option<u64> {
        let i = self.n;
        self.n += 1;
        if !q.is_finite() {
            return None;
        }
        if self.prev_s.is_nan() {
            self.hist = [q, q, q];
        } else {
            self.hist = [self.hist[1], self.hist[2], q];
        }
        let s = (self.hist[0] + self.hist[1] + self.hist[2]) / T::of(3.0);
        let rise = if self.prev_s.is_nan() {
            T::ZERO
        } else {
            s - self.prev_s
        };
        self.prev_s = s;
        let idx = i.saturating_sub(1); // the smoothed value is centred one sample back
        let a = T::ONE / (self.envelope_tau * self.fs);
        self.env_max = if s > self.env_max {
            s
        } else {
            self.env_max + a * (s - self.env_max)
        };
        self.env_min = if s < self.env_min {
            s
        } else {
            self.env_min + a * (s - self.env_min)
        };
        let refr = self.median_interval().map_or(self.min_interval_s, |m| {
            (self.refractory * m).clamp(self.min_interval_s, self.max_refractory_s)
        }) * self.fs;
        let in_refractory = self
            .last_peak
            .is_some_and(|p| T::of_u64(idx.saturating_sub(p)) < refr);
        // The slope envelope relaxes 3x faster than the level envelopes, so the step of a pump
        // start (or a reconnected sensor) stops masking upstrokes within a few beats; it learns only
        // outside the refractory period (see the module docs).
        self.env_slope = if rise > self.env_slope && !in_refractory {
            rise
        } else {
            self.env_slope * (T::ONE - T::of(3.0) * a)
        };
        let range = self.env_max - self.env_min;
        if let Some((ci, cv)) = self.cand {
            if s > cv {
                self.cand = Some((idx, s));
            } else if cv - s >= self.drop * range
                || T::of_u64(idx.saturating_sub(ci)) >= self.confirm_s * self.fs
            {
                self.cand = None;
                if cv < self.env_min + self.level * range {
                    // A low bump (atrial kick, suction notch), not a systolic peak.
                    return None;
                }
                if let Some(p) = self.last_peak {
                    let iv = T::of_u64(ci.saturating_sub(p)) / self.fs;
                    if self.median_interval().is_none_or(|m| iv <= T::of(1.6) * m) {
                        self.intervals[self.next_interval] = iv;
                        self.next_interval = (self.next_interval + 1) % 5;
                        self.n_intervals = (self.n_intervals + 1).min(5);
                    }
                }
                self.last_peak = Some(ci);
                return Some(ci);
            }
            return None;
        }
        if !in_refractory
            && range > T::of(1e-9)
            && rise > self.slope_level * self.env_slope
            && rise > T::ZERO
        {
            self.cand = Some((idx, s));
        }
        None
    }
}
