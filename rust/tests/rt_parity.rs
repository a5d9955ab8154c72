//! Parity of the runtime crate (lvadcore-rt) with the simulator's original f64 implementations:
//! the peak detector and FFDL-MFAC as they were before the simulator moved onto the runtime (kept
//! verbatim in `reference` below), and the simulator's SIMD CNN on the shipped model.
//!
//! Tolerances: in f64 the runtime is bit-identical (same operations in the same order). In f32 the
//! detector finds the same peaks within one sample, FFDL-MFAC's output stays within 1e-3 of the
//! f64 one (relative to its 180-400 range: 5e-6), and the streaming CNN is within 2e-3 mmHg of the
//! SIMD kernels (f32 throughout; the simulator's CNN error is ~1 mmHg).
#![allow(clippy::float_cmp)] // bit-identical results are the point of several checks here

use lvadcore::cnn::Cnn;
use lvadcore::firmware::FirmwareModel;
use lvadcore::mfac::FfdlSettings;
use lvadcore::params::Preset;
use lvadcore::schedule::Schedule;
use lvadcore::sim::{simulate, SimConfig, SpeedProgram, CHANNELS};
use lvadcore::supervisor::Rng;
use lvadcore_rt::{CnnEstimator, Real};

#[allow(dead_code, clippy::pedantic)]
mod reference {
    //! The simulator's f64 code before it ran on lvadcore-rt, verbatim.
    use lvadcore::mfac::FfdlSettings;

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
                } else if cv - s >= self.drop * range
                    || (idx - ci) as f64 >= self.confirm_s * self.fs
                {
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
            if !in_refractory
                && range > 1e-9
                && rise > self.slope_level * self.env_slope
                && rise > 0.0
            {
                self.cand = Some((idx, s));
            }
            None
        }
    }

    /// Full-form dynamic-linearisation MFAC.
    #[derive(Debug, Clone)]
    pub struct FfdlMfac {
        s: FfdlSettings,
        phi: Vec<f64>,
        dy_hist: Vec<f64>,
        du_hist: Vec<f64>,
        y_prev: f64,
        u_prev: f64,
        /// Number of resets of the pseudo-gradient so far.
        pub resets: u64,
    }

    impl FfdlMfac {
        pub fn new(settings: FfdlSettings) -> Self {
            let (ly, lu) = (settings.ly, settings.lu);
            FfdlMfac {
                phi: settings.phi1.clone(),
                dy_hist: vec![0.0; ly],
                du_hist: vec![0.0; lu],
                y_prev: settings.y0,
                u_prev: settings.u0,
                resets: 0,
                s: settings,
            }
        }

        /// Restart from (u0, y0) with zero histories and phi(1).
        pub fn reset(&mut self, u0: f64, y0: f64) {
            self.phi.clone_from(&self.s.phi1);
            self.dy_hist.iter_mut().for_each(|v| *v = 0.0);
            self.du_hist.iter_mut().for_each(|v| *v = 0.0);
            self.u_prev = u0;
            self.y_prev = y0;
        }

        #[must_use]
        pub fn phi(&self) -> &[f64] {
            &self.phi
        }

        #[must_use]
        pub fn settings(&self) -> &FfdlSettings {
            &self.s
        }

        /// Replace the remembered u(k-1) by the value actually applied (after a supervisor's
        /// limits), correcting the latest delta-u accordingly.
        pub fn override_last_output(&mut self, u: f64) {
            if let Some(d) = self.du_hist.first_mut() {
                *d += u - self.u_prev;
            }
            self.u_prev = u;
        }

        /// One control step with output `y` and reference `y_ref`; returns u(k).
        pub fn step(&mut self, y: f64, y_ref: f64) -> f64 {
            let (ly, lu) = (self.s.ly, self.s.lu);
            let dy = y - self.y_prev;
            // dH(k-1) = [dy(k-1)..dy(k-Ly), du(k-1)..du(k-Lu)]
            let dh_norm2: f64 = self
                .dy_hist
                .iter()
                .chain(&self.du_hist)
                .map(|v| v * v)
                .sum();
            let pred: f64 = self
                .phi
                .iter()
                .zip(self.dy_hist.iter().chain(&self.du_hist))
                .map(|(p, d)| p * d)
                .sum();
            let gain = self.s.eta * (dy - pred) / (self.s.mu + dh_norm2);
            for (p, d) in self
                .phi
                .iter_mut()
                .zip(self.dy_hist.iter().chain(&self.du_hist))
            {
                *p += gain * d;
            }
            let phi_norm = self.phi.iter().map(|v| v * v).sum::<f64>().sqrt();
            let sign_flip =
                self.phi[ly].signum() != self.s.phi1[ly].signum() || self.phi[ly] == 0.0;
            if phi_norm <= self.s.eps || dh_norm2.sqrt() <= self.s.eps || sign_flip {
                self.phi.clone_from(&self.s.phi1);
                self.resets += 1;
            }
            let rho = &self.s.rho;
            let pu = self.phi[ly];
            // Delta-y terms dy(k), dy(k-1), .., dy(k-Ly+1).
            let mut bracket = rho[ly] * (y_ref - y);
            let dys = std::iter::once(dy).chain(self.dy_hist.iter().copied());
            for ((r, p), d) in rho[..ly].iter().zip(&self.phi[..ly]).zip(dys) {
                bracket -= r * p * d;
            }
            // Delta-u terms du(k-1) .. du(k-Lu+1) for i = Ly+2 .. Ly+Lu.
            for m in 1..lu {
                bracket -= rho[ly + m] * self.phi[ly + m] * self.du_hist[m - 1];
            }
            let mut u = self.u_prev + pu * bracket / (self.s.lambda + pu * pu);
            if let Some((lo, hi)) = self.s.limits {
                u = u.clamp(lo, hi);
            }
            let du = u - self.u_prev;
            self.dy_hist.rotate_right(1);
            self.dy_hist[0] = dy;
            self.du_hist.rotate_right(1);
            self.du_hist[0] = du;
            self.y_prev = y;
            self.u_prev = u;
            u
        }
    }
}

/// Pump flow (L/min) of the default patient over 120 s at 2400, 3000, 3400 and 2000 rpm.
fn flow() -> Vec<f64> {
    let p = Preset::Default.params();
    let cfg = SimConfig::default();
    let mut speed = SpeedProgram::new(vec![
        (0.0, 2400.0),
        (30.0, 3000.0),
        (60.0, 3400.0),
        (90.0, 2000.0),
    ])
    .unwrap();
    let out = simulate(&p, &Schedule::new(), &cfg, &mut speed).unwrap();
    let q = CHANNELS.iter().position(|c| c.0 == "q_p").unwrap();
    out.channels[q].clone()
}

fn noisy(q: &[f64], sd: f64, seed: u64) -> Vec<f64> {
    let mut r = Rng::new(seed);
    q.iter().map(|v| v + sd * r.normal()).collect()
}

fn peaks<T: Real>(q: &[f64]) -> Vec<u64> {
    let mut d = lvadcore_rt::PeakDetector::new(T::of(200.0));
    q.iter().filter_map(|&v| d.push(T::of(v))).collect()
}

#[test]
fn peak_detector_matches_the_original_in_f64_and_within_a_sample_in_f32() {
    let clean = flow();
    for q in [clean.clone(), noisy(&clean, 0.05, 3), noisy(&clean, 0.3, 4)] {
        let mut d = reference::PeakDetector::new(200.0);
        let want: Vec<u64> = q.iter().filter_map(|&v| d.push(v)).collect();
        assert!(want.len() > 100, "{} peaks", want.len());
        assert_eq!(peaks::<f64>(&q), want);
        let got = peaks::<f32>(&q);
        assert_eq!(got.len(), want.len());
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap();
        assert!(worst <= 1, "f32 peaks off by {worst} samples");
    }
}

fn rt_ffdl<T: Real>(s: &FfdlSettings) -> lvadcore_rt::FfdlMfac<T> {
    let mut r = lvadcore_rt::FfdlSettings::<T> {
        ly: s.ly,
        lu: s.lu,
        mu: T::of(s.mu),
        lambda: T::of(s.lambda),
        eta: T::of(s.eta),
        eps: T::of(s.eps),
        u0: T::of(s.u0),
        y0: T::of(s.y0),
        limits: s.limits.map(|(a, b)| (T::of(a), T::of(b))),
        ..Default::default()
    };
    for i in 0..s.ly + s.lu {
        r.phi1[i] = T::of(s.phi1[i]);
        r.rho[i] = T::of(s.rho[i]);
    }
    lvadcore_rt::FfdlMfac::new(r).unwrap()
}

#[test]
fn ffdl_matches_the_original_bit_for_bit_in_f64_and_closely_in_f32() {
    let s = FfdlSettings {
        limits: Some((180.0, 400.0)),
        ..FfdlSettings::default()
    };
    let mut want = reference::FfdlMfac::new(s.clone());
    let mut a = rt_ffdl::<f64>(&s);
    let mut b = rt_ffdl::<f32>(&s);
    want.reset(250.0, -8.0);
    a.reset(250.0, -8.0);
    b.reset(250.0, -8.0);
    let mut r = Rng::new(9);
    let mut worst = 0.0f64;
    // A preload that follows the speed (negative gain) with noise, and a moving target.
    let mut y = -8.0;
    for k in 0..20_000 {
        let y_ref = if (k / 2000) % 2 == 0 { -6.0 } else { -10.0 };
        let u = want.step(y, y_ref);
        assert_eq!(a.step(y, y_ref).to_bits(), u.to_bits(), "step {k}");
        let uf = f64::from(b.step(y as f32, y_ref as f32));
        worst = worst.max((uf - u).abs());
        if k % 7 == 0 {
            // The supervisor's override (slew limit) path.
            let applied = u - 0.01;
            want.override_last_output(applied);
            a.override_last_output(applied);
            b.override_last_output(applied as f32);
        }
        y = -8.0 - 0.05 * (u - 250.0) + 0.2 * r.normal();
    }
    assert_eq!(a.resets, want.resets);
    assert!(worst < 1e-3, "f32 FFDL-MFAC off by {worst}");
}

#[test]
fn noise_sd_matches_the_simulator() {
    let q = noisy(&flow()[..2000], 0.1, 5);
    let mut scratch = Vec::new();
    let want = lvadcore::supervisor::flow_noise_sd(&q, &mut scratch);
    let mut s = [0.0f64; 2000];
    let got = lvadcore_rt::supervisor::flow_noise_sd(q.len(), |i| q[i], &mut s);
    assert_eq!(got.to_bits(), want.to_bits());
    assert_eq!(
        (0.674_489_750_196_081_7f64 * 2.449_489_742_783_178).to_bits(),
        (0.674_489_750_196_081_7 * 6f64.sqrt()).to_bits()
    );
}

fn default_model() -> Cnn {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../python/lvadcore/data/default_cnn.safetensors"
    );
    Cnn::load(std::path::Path::new(path)).unwrap()
}

#[test]
fn streaming_cnn_matches_the_simulators_cnn_on_the_shipped_model() {
    let model = default_model();
    let fw = FirmwareModel::from_cnn(&model);
    let layout = fw.layout().unwrap();
    assert_eq!(layout.members(), model.members());
    assert_eq!(layout.multiply_adds(), model.multiply_adds());
    let mut ws = model.workspace();
    let mut e32 = CnnEstimator::<f32, _>::new(layout, fw.weights.clone());
    let mut e64 = CnnEstimator::<f64, _>::new(layout, fw.weights.clone());
    let q = noisy(&flow(), 0.02, 6);
    let (mut worst32, mut worst64) = (0.0f64, 0.0f64);
    for start in (0..q.len() - 600).step_by(397) {
        let w = &q[start..start + 600];
        let want = model.predict(w, &mut ws).unwrap();
        let a = f64::from(e32.estimate(|i| w[i] as f32));
        let b = e64.estimate(|i| w[i]);
        worst32 = worst32.max((a - want).abs());
        worst64 = worst64.max((b - want).abs());
    }
    assert!(
        worst32 < 2e-3 && worst64 < 2e-3,
        "|rt - simulator| f32 {worst32}, f64 input {worst64} mmHg"
    );
}
