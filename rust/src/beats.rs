//! Per-beat analysis from the model's own timing: a beat starts at ventricular activation onset
//! (the cardiac phase crossing an integer), and preload is LVEDP = P_lv at that instant
//! (model-reference section 5), linearly interpolated inside the integration step.
//!
//! Each beat k covers [onset_k, onset_{k+1}); its statistics are step-weighted means (rectangle rule
//! at the integration step, finer than the 200 Hz output). Flows are reported in L/min.

use crate::cvs::Derived;

/// mL/s -> L/min.
pub const ML_S_TO_L_MIN: f64 = 0.06;

/// One completed cardiac cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Beat {
    pub index: u32,
    /// Ventricular activation onset, s.
    pub t_onset: f64,
    /// Beat duration, s.
    pub duration: f64,
    /// Preload: LV end-diastolic pressure at activation onset, mmHg.
    pub preload: f64,
    /// LV end-diastolic volume (at onset), mL.
    pub edv: f64,
    /// LV end-systolic volume (minimum over the beat), mL.
    pub esv: f64,
    /// Peak LV pressure, mmHg.
    pub lvp_max: f64,
    /// Mean aortic pressure, mmHg.
    pub map: f64,
    /// Mean, min and max pump flow, L/min.
    pub q_p_mean: f64,
    pub q_p_min: f64,
    pub q_p_max: f64,
    /// Mean aortic-valve flow, L/min.
    pub q_av_mean: f64,
    /// Cardiac output (aortic valve + pump), L/min.
    pub co: f64,
    /// Mean left and right atrial and mean pulmonary arterial pressures, mmHg.
    pub lap: f64,
    pub rap: f64,
    pub mpap: f64,
    /// Mean pump speed, rpm.
    pub speed_mean: f64,
    /// Time in the beat with the pump's inlet suction active (LV pressure below `p_suc`, so the
    /// suction resistance of `pump::suction_resistance` is engaged), s.
    pub inlet_suction_s: f64,
}

impl Beat {
    /// Column names of [`Beat::to_row`], with units.
    pub const COLUMNS: [(&'static str, &'static str); 19] = [
        ("index", "-"),
        ("t_onset", "s"),
        ("duration", "s"),
        ("hr", "bpm"),
        ("preload", "mmHg"),
        ("edv", "mL"),
        ("esv", "mL"),
        ("lvp_max", "mmHg"),
        ("map", "mmHg"),
        ("q_p_mean", "L/min"),
        ("q_p_min", "L/min"),
        ("q_p_max", "L/min"),
        ("q_av_mean", "L/min"),
        ("co", "L/min"),
        ("lap", "mmHg"),
        ("rap", "mmHg"),
        ("mpap", "mmHg"),
        ("speed_mean", "rpm"),
        ("inlet_suction_s", "s"),
    ];

    #[must_use]
    pub fn to_row(&self) -> [f64; 19] {
        [
            f64::from(self.index),
            self.t_onset,
            self.duration,
            60.0 / self.duration,
            self.preload,
            self.edv,
            self.esv,
            self.lvp_max,
            self.map,
            self.q_p_mean,
            self.q_p_min,
            self.q_p_max,
            self.q_av_mean,
            self.co,
            self.lap,
            self.rap,
            self.mpap,
            self.speed_mean,
            self.inlet_suction_s,
        ]
    }
}

/// A beat counts as an inlet-suction beat when the inlet suction is active (LV pressure below
/// `p_suc`) for at least this long, s: one period of the 200 Hz sample clock, two steps of the
/// default 2.5 ms scheme. Shorter engagements are grazes of the threshold that no flow monitor
/// sampling at the pump's rate could see; a suction event of the model lasts tens of ms.
pub const INLET_SUCTION_MIN_S: f64 = 0.005;

impl Beat {
    /// Whether the pump's inlet suction was active in this beat (see [`INLET_SUCTION_MIN_S`]).
    #[must_use]
    pub fn inlet_suction(&self) -> bool {
        self.inlet_suction_s >= INLET_SUCTION_MIN_S - 1e-12
    }
}

/// Accumulates the current beat and emits completed ones.
#[derive(Debug, Clone, Default)]
pub struct BeatTracker {
    open: bool,
    cur: Beat,
    w: f64,
    s_map: f64,
    s_qp: f64,
    s_qav: f64,
    s_lap: f64,
    s_rap: f64,
    s_mpap: f64,
    s_speed: f64,
    s_suc: f64,
    count: u32,
}

impl BeatTracker {
    /// A new beat starts at `t` with LV pressure `p_lv` and volume `v_lv`. Returns the beat that
    /// this onset completes, if any.
    pub fn onset(&mut self, t: f64, p_lv: f64, v_lv: f64) -> Option<Beat> {
        let done = if self.open && self.w > 0.0 {
            let w = self.w;
            let mut b = self.cur;
            b.duration = t - b.t_onset;
            b.map = self.s_map / w;
            b.q_p_mean = self.s_qp / w * ML_S_TO_L_MIN;
            b.q_av_mean = self.s_qav / w * ML_S_TO_L_MIN;
            b.co = b.q_p_mean + b.q_av_mean;
            b.q_p_min *= ML_S_TO_L_MIN;
            b.q_p_max *= ML_S_TO_L_MIN;
            b.lap = self.s_lap / w;
            b.rap = self.s_rap / w;
            b.mpap = self.s_mpap / w;
            b.speed_mean = self.s_speed / w;
            b.inlet_suction_s = self.s_suc;
            Some(b)
        } else {
            None
        };
        *self = BeatTracker {
            open: true,
            count: self.count + 1,
            ..BeatTracker::default()
        };
        self.cur = Beat {
            index: self.count - 1,
            t_onset: t,
            preload: p_lv,
            edv: v_lv,
            esv: f64::INFINITY,
            lvp_max: f64::NEG_INFINITY,
            q_p_min: f64::INFINITY,
            q_p_max: f64::NEG_INFINITY,
            ..Beat::default()
        };
        done
    }

    /// Add one integration step of length `h` that starts with observables `d`.
    #[inline]
    pub fn accumulate(&mut self, h: f64, d: &Derived, v_lv: f64, speed: f64) {
        self.w += h;
        self.s_map += h * d.p_ao;
        self.s_qp += h * d.q_p;
        self.s_qav += h * d.q_av;
        self.s_lap += h * d.p_la;
        self.s_rap += h * d.p_ra;
        self.s_mpap += h * d.p_pa;
        self.s_speed += h * speed;
        if d.r_suc > 0.0 {
            self.s_suc += h;
        }
        let c = &mut self.cur;
        c.esv = c.esv.min(v_lv);
        c.lvp_max = c.lvp_max.max(d.p_lv);
        c.q_p_min = c.q_p_min.min(d.q_p);
        c.q_p_max = c.q_p_max.max(d.q_p);
    }
}

/// Causal, real-time detector of the systolic pump-flow peak: one peak per cardiac cycle.
///
/// The flow is smoothed by a 3-sample moving average (15 ms at 200 Hz, suppressing single-sample
/// spikes). A beat is armed by the systolic upstroke: the sample-to-sample rise of the smoothed flow
/// exceeds `slope_level` times a slow envelope of the largest rises (it follows a larger rise at once
/// and decays with time constant `envelope_tau / 3` s). Diastolic bumps rise far more slowly, so they
/// do not arm. The slope envelope learns only outside the refractory period: with suction the flow
/// drops into a notch at end-systole and refills steeply within that period, and a refill learned
/// as an upstroke would lift the arming level above the next, gentler systolic upstroke (every other
/// beat missed). Once armed, the running maximum is the candidate peak; it is confirmed when the flow
/// has fallen `drop` of the flow envelope range below it (or after `confirm_s` s without a higher
/// sample, if finite: off by default, since a flat diastolic plateau after a suction notch would be
/// confirmed as a peak), and kept only if it stands above `env_min + level * (env_max - env_min)`
/// (an atrial-kick bump or a suction notch is lower). A refractory period of `refractory` times the
/// median of the last five peak-to-peak intervals (clamped to [`min_interval_s`,
/// `max_refractory_s`]) follows each peak; heart-rate changes adapt through the median, the upper
/// clamp keeps a wrong median from hiding the next beat, and an interval longer than 1.6 times the
/// median (a missed beat) is not recorded, so one miss cannot lengthen the refractory period and
/// cause more. `scripts/peak_detector_check.py` counts misses and extras against the true beats.
#[derive(Debug, Clone)]
pub struct PeakDetector {
    fs: f64,
    pub slope_level: f64,
    pub level: f64,
    pub drop: f64,
    pub confirm_s: f64,
    pub refractory: f64,
    pub min_interval_s: f64,
    pub max_refractory_s: f64,
    pub envelope_tau: f64,
    hist: [f64; 3],
    prev_s: f64,
    n: u64,
    env_max: f64,
    env_min: f64,
    env_slope: f64,
    cand: Option<(u64, f64)>,
    last_peak: Option<u64>,
    intervals: [f64; 5],
    n_intervals: usize,
}

impl PeakDetector {
    #[must_use]
    pub fn new(fs: f64) -> Self {
        PeakDetector {
            fs,
            slope_level: 0.4,
            level: 0.5,
            drop: 0.15,
            confirm_s: f64::INFINITY,
            refractory: 0.6,
            min_interval_s: 0.25,
            max_refractory_s: 0.6,
            envelope_tau: 3.0,
            hist: [0.0; 3],
            prev_s: f64::NAN,
            n: 0,
            env_max: f64::NEG_INFINITY,
            env_min: f64::INFINITY,
            env_slope: 0.0,
            cand: None,
            last_peak: None,
            intervals: [0.0; 5],
            n_intervals: 0,
        }
    }

    /// Median of the recorded peak-to-peak intervals, s (None before the first).
    fn median_interval(&self) -> Option<f64> {
        let k = self.n_intervals.min(5);
        if k == 0 {
            return None;
        }
        let mut v = self.intervals;
        let v = &mut v[..k];
        v.sort_by(f64::total_cmp);
        Some(if k % 2 == 1 {
            v[k / 2]
        } else {
            0.5 * (v[k / 2 - 1] + v[k / 2])
        })
    }

    /// Feed one sample; returns the sample index of a peak confirmed by this sample, if any.
    /// Non-finite samples (dropouts) are skipped: they neither move the envelopes nor make peaks.
    pub fn push(&mut self, q: f64) -> Option<u64> {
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
        let s = (self.hist[0] + self.hist[1] + self.hist[2]) / 3.0;
        let rise = if self.prev_s.is_nan() {
            0.0
        } else {
            s - self.prev_s
        };
        self.prev_s = s;
        let idx = i.saturating_sub(1); // the smoothed value is centred one sample back
        let a = 1.0 / (self.envelope_tau * self.fs);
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
            .is_some_and(|p| (idx as f64) - (p as f64) < refr);
        // The slope envelope relaxes 3x faster than the level envelopes, so the step of a pump
        // start (or a reconnected sensor) stops masking upstrokes within a few beats. It learns
        // only outside the refractory period: the steep refill after a suction notch (LV pressure
        // below the suction threshold at end-systole) comes within it and would otherwise raise the
        // arming level above the next, gentler systolic upstroke (every other beat missed).
        self.env_slope = if rise > self.env_slope && !in_refractory {
            rise
        } else {
            self.env_slope * (1.0 - 3.0 * a)
        };
        let range = self.env_max - self.env_min;
        if let Some((ci, cv)) = self.cand {
            if s > cv {
                self.cand = Some((idx, s));
            } else if cv - s >= self.drop * range || (idx - ci) as f64 >= self.confirm_s * self.fs {
                self.cand = None;
                if cv < self.env_min + self.level * range {
                    // A low bump (atrial kick, suction notch), not a systolic peak.
                    return None;
                }
                if let Some(p) = self.last_peak {
                    let iv = (ci - p) as f64 / self.fs;
                    if self.median_interval().is_none_or(|m| iv <= 1.6 * m) {
                        self.intervals[self.n_intervals % 5] = iv;
                        self.n_intervals += 1;
                    }
                }
                self.last_peak = Some(ci);
                return Some(ci);
            }
            return None;
        }
        if !in_refractory && range > 1e-9 && rise > self.slope_level * self.env_slope && rise > 0.0
        {
            self.cand = Some((idx, s));
        }
        None
    }
}

/// Offline use of the real-time detector over a whole record: the peak sample indices.
#[must_use]
pub fn detect_peaks(q: &[f64], fs: f64) -> Vec<usize> {
    let mut d = PeakDetector::new(fs);
    q.iter()
        .filter_map(|&v| d.push(v))
        .map(|i| i as usize)
        .collect()
}
