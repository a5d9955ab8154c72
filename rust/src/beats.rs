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

/// A beat counts as an inlet-suction beat (`lvadcore.result.inlet_suction`, which applies it to the
/// beat column `inlet_suction_s`) when the inlet suction is active (LV pressure below
/// `p_suc`) for at least this long, s: one period of the 200 Hz sample clock, two steps of the
/// default 2.5 ms scheme. Shorter engagements are grazes of the threshold that no flow monitor
/// sampling at the pump's rate could see; a suction event of the model lasts tens of ms.
pub const INLET_SUCTION_MIN_S: f64 = 0.005;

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

/// Causal, real-time detector of the systolic pump-flow peak, one per cardiac cycle: the runtime's
/// (`lvadcore_rt::detector`, whose module docs give the rule) in f64. The closed loop and the offline
/// analyses run this one implementation.
pub type PeakDetector = lvadcore_rt::PeakDetector<f64>;

/// Offline use of the real-time detector over a whole record: the peak sample indices.
#[must_use]
pub fn detect_peaks(q: &[f64], fs: f64) -> Vec<usize> {
    let mut d = PeakDetector::new(fs);
    q.iter()
        .filter_map(|&v| d.push(v))
        .map(|i| i as usize)
        .collect()
}
