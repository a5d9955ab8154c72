//! Safety supervisor between the estimator/controller and the pump, and the signal impairments
//! used to test it.
//!
//! Supervisor (applied at every control update, in this order):
//! 1. validity of the feedback: non-finite value; outside `[valid_lo, valid_hi]` (the training
//!    range); the same value (within 1e-9 mmHg) for `stuck_beats` consecutive beats; no detected
//!    pump-flow peak for more than `max_missing_beats` beat intervals; and of the pump-flow signal
//!    itself, at every sample: a lost (non-finite) sample, or the same sample value (within 1e-9
//!    L/min) for `flow_stuck_s` seconds (a frozen sensor; real flow is never flat that long);
//!    In the sensorless loop the flow also passes a spike rejection (`spike_lpm`) before the peak
//!    detector and the CNN, and the robust noise SD of each beat and CNN window must not exceed
//!    `max_flow_noise`. In both loops a beat whose steepest flow drop exceeds `suction_slope`
//!    is a suction beat;
//! 2. mode: any failed check switches to FALLBACK at once (this update); the command becomes the
//!    constant speed tuned before the controller started (after a suction beat: `suction_drop_rpm`
//!    below the lower of that and the applied speed, lowered again at each further suction beat;
//!    withdrawn when the flow is found lost, stuck or noisy). Recovery rule: back to CONTROL after
//!    `recover_beats` consecutive valid beats (`suction_recover_beats` after a suction beat), the
//!    law restarting from the applied speed;
//! 3. absolute limits [1800, 4000] rpm, then the slew limit `slew_rpm_s` (default 100 rpm/s).
//!
//! Every mode change is logged with its time and cause. The law is always told the applied speed.
//!
//! Impairments act on the pump-flow signal the loop sees (not on the plant): white noise, bias,
//! scale error, dropouts (NaN), spikes, a stuck sensor; and on the preload feedback: offset, stuck
//! value, NaN. Noise uses a seeded xorshift64* generator with Box-Muller, so runs are reproducible.

use crate::error::{Error, Result};

/// The supervisor's default thresholds, defined (and justified) once, in the runtime.
pub use lvadcore_rt::supervisor::{
    DEFAULT_MAX_FLOW_NOISE, DEFAULT_SPIKE_LPM, DEFAULT_SUCTION_DROP_RPM,
    DEFAULT_SUCTION_RECOVER_BEATS, DEFAULT_SUCTION_SLOPE,
};

/// Supervisor settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorSettings {
    pub enabled: bool,
    pub slew_rpm_s: f64,
    pub valid_lo: f64,
    pub valid_hi: f64,
    pub stuck_beats: u32,
    pub max_missing_beats: f64,
    pub recover_beats: u32,
    /// A pump-flow signal unchanged for this long (s) counts as a stuck sensor.
    pub flow_stuck_s: f64,
    /// Spike rejection of the sensorless loop's pump flow: a sample that jumps by more than this
    /// (L/min) from the last accepted sample is replaced by that sample, unless the sample before
    /// it was replaced too (so a real step costs one held sample). 0 = off.
    pub spike_lpm: f64,
    /// Largest white-noise SD (L/min) of the pump flow, estimated robustly (`flow_noise_sd`) over
    /// each beat's samples and, in the sensorless loop, each CNN window, at which the estimate and
    /// the suction test are still trusted. 0 = off.
    pub max_flow_noise: f64,
    /// Suction detection: a beat (between detected pump-flow peaks) whose steepest sample-to-sample
    /// flow drop exceeds this slope (L/min per s) is a suction beat (not tested on a beat noisier
    /// than `max_flow_noise`); the loop falls back and returns to control only after
    /// `suction_recover_beats` valid beats without suction. 0 = off.
    pub suction_slope: f64,
    pub suction_recover_beats: u32,
    /// Suction response: each suction beat sets the fallback speed this far (rpm) below the lower
    /// of the fallback speed in force and the applied speed (not below 1800 rpm), until recovery.
    pub suction_drop_rpm: f64,
}

impl Default for SupervisorSettings {
    fn default() -> Self {
        SupervisorSettings {
            enabled: true,
            slew_rpm_s: 100.0,
            valid_lo: -5.0,
            valid_hi: 45.0,
            stuck_beats: 5,
            max_missing_beats: 2.0,
            recover_beats: 5,
            flow_stuck_s: 0.25,
            spike_lpm: DEFAULT_SPIKE_LPM,
            max_flow_noise: DEFAULT_MAX_FLOW_NOISE,
            suction_slope: DEFAULT_SUCTION_SLOPE,
            suction_recover_beats: DEFAULT_SUCTION_RECOVER_BEATS,
            suction_drop_rpm: DEFAULT_SUCTION_DROP_RPM,
        }
    }
}

impl SupervisorSettings {
    pub fn validate(&self) -> Result<()> {
        if !(self.slew_rpm_s.is_finite() && self.slew_rpm_s > 0.0) {
            return Err(Error::invalid(
                "slew_rpm_s",
                self.slew_rpm_s,
                "finite, > 0 rpm/s",
            ));
        }
        if !(self.valid_lo.is_finite()
            && self.valid_hi.is_finite()
            && self.valid_lo < self.valid_hi)
        {
            return Err(Error::invalid(
                "valid_lo",
                self.valid_lo,
                "finite, < valid_hi",
            ));
        }
        if self.stuck_beats < 2 {
            return Err(Error::invalid(
                "stuck_beats",
                f64::from(self.stuck_beats),
                ">= 2",
            ));
        }
        if !(self.max_missing_beats.is_finite() && self.max_missing_beats >= 1.0) {
            return Err(Error::invalid(
                "max_missing_beats",
                self.max_missing_beats,
                "finite, >= 1 beat",
            ));
        }
        if self.recover_beats < 1 {
            return Err(Error::invalid(
                "recover_beats",
                f64::from(self.recover_beats),
                ">= 1",
            ));
        }
        if !(self.flow_stuck_s.is_finite() && (0.01..=10.0).contains(&self.flow_stuck_s)) {
            return Err(Error::invalid(
                "flow_stuck_s",
                self.flow_stuck_s,
                "finite, 0.01 <= value <= 10 s",
            ));
        }
        if !(self.spike_lpm.is_finite() && (0.0..=50.0).contains(&self.spike_lpm)) {
            return Err(Error::invalid(
                "spike_lpm",
                self.spike_lpm,
                "finite, 0 <= value <= 50 L/min (0 = off)",
            ));
        }
        if !(self.max_flow_noise.is_finite() && (0.0..=10.0).contains(&self.max_flow_noise)) {
            return Err(Error::invalid(
                "max_flow_noise",
                self.max_flow_noise,
                "finite, 0 <= value <= 10 L/min (0 = off)",
            ));
        }
        if !(self.suction_slope.is_finite() && (0.0..=1e5).contains(&self.suction_slope)) {
            return Err(Error::invalid(
                "suction_slope",
                self.suction_slope,
                "finite, 0 <= value <= 1e5 L/min per s (0 = off)",
            ));
        }
        if !(self.suction_drop_rpm.is_finite() && (0.0..=2200.0).contains(&self.suction_drop_rpm)) {
            return Err(Error::invalid(
                "suction_drop_rpm",
                self.suction_drop_rpm,
                "finite, 0 <= value <= 2200 rpm",
            ));
        }
        if self.suction_recover_beats < 1 {
            return Err(Error::invalid(
                "suction_recover_beats",
                f64::from(self.suction_recover_beats),
                ">= 1",
            ));
        }
        Ok(())
    }
}

/// Robust white-noise SD of a sampled signal: the median absolute second difference divided by
/// its value for unit white noise, 0.6745 * sqrt(6) (`lvadcore_rt::supervisor::flow_noise_sd`, the
/// loop's own). `scratch` is reused (no allocation once it has grown).
pub fn flow_noise_sd(x: &[f64], scratch: &mut Vec<f64>) -> f64 {
    if scratch.len() < x.len() {
        scratch.resize(x.len(), 0.0);
    }
    lvadcore_rt::supervisor::flow_noise_sd(x.len(), |i| x[i], scratch)
}

/// The mode, the causes of its changes and the supervisor itself are the runtime's: the
/// simulator's closed loop runs `lvadcore_rt`'s real-time path.
pub use lvadcore_rt::supervisor::{Cause, Mode, Supervisor};

/// A logged mode change, at the simulation time `t` (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeChange {
    pub t: f64,
    pub mode: Mode,
    pub cause: Cause,
}

impl SupervisorSettings {
    /// The runtime's settings in float type `T` (validated here first, with messages).
    pub fn to_rt<T: lvadcore_rt::Real>(&self) -> Result<lvadcore_rt::SupervisorSettings<T>> {
        self.validate()?;
        let f = T::of;
        Ok(lvadcore_rt::SupervisorSettings {
            enabled: self.enabled,
            slew_rpm_s: f(self.slew_rpm_s),
            valid_lo: f(self.valid_lo),
            valid_hi: f(self.valid_hi),
            stuck_beats: self.stuck_beats,
            max_missing_beats: f(self.max_missing_beats),
            recover_beats: self.recover_beats,
            flow_stuck_s: f(self.flow_stuck_s),
            spike_lpm: f(self.spike_lpm),
            max_flow_noise: f(self.max_flow_noise),
            suction_slope: f(self.suction_slope),
            suction_recover_beats: self.suction_recover_beats,
            suction_drop_rpm: f(self.suction_drop_rpm),
        })
    }
}

/// Seeded pseudo-random numbers (xorshift64*), uniform and standard normal.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Rng {
            state: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1,
            spare: None,
        }
    }

    pub fn uniform(&mut self) -> f64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        ((x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64) / ((1u64 << 53) as f64)
    }

    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = self.uniform().max(f64::MIN_POSITIVE);
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let th = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * th.sin());
        r * th.cos()
    }
}

/// Impairments of the signals the loop sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impairments {
    /// White-noise SD on pump flow, L/min.
    pub noise_sd: f64,
    /// Flow-proportional noise: the SD is `max(noise_sd, noise_rel * |flow|)` (0 = off).
    pub noise_rel: f64,
    /// Additive bias on pump flow, L/min.
    pub bias: f64,
    /// Multiplicative scale on pump flow (1 = none).
    pub scale: f64,
    /// Probability per sample that the flow sample is lost (NaN).
    pub dropout_p: f64,
    /// Probability per sample of a spike, and its amplitude (L/min, random sign).
    pub spike_p: f64,
    pub spike_amp: f64,
    /// From this time the flow sensor repeats its last value (infinite = never).
    pub stuck_from: f64,
    /// Noise, bias, scale, dropouts and spikes act from this time (s; 0 = the whole run).
    pub flow_fault_from: f64,
    /// Additive offset on the preload feedback from `estimate_fault_from`, mmHg.
    pub estimate_offset: f64,
    /// From this time the preload feedback is frozen at its current value.
    pub estimate_stuck_from: f64,
    /// From this time the preload feedback is NaN.
    pub estimate_nan_from: f64,
    pub estimate_fault_from: f64,
    pub seed: u64,
}

impl Default for Impairments {
    fn default() -> Self {
        Impairments {
            noise_sd: 0.0,
            noise_rel: 0.0,
            bias: 0.0,
            scale: 1.0,
            dropout_p: 0.0,
            spike_p: 0.0,
            spike_amp: 0.0,
            stuck_from: f64::INFINITY,
            flow_fault_from: 0.0,
            estimate_offset: 0.0,
            estimate_stuck_from: f64::INFINITY,
            estimate_nan_from: f64::INFINITY,
            estimate_fault_from: f64::INFINITY,
            seed: 0,
        }
    }
}

impl Impairments {
    pub fn validate(&self) -> Result<()> {
        let nonneg = [("noise_sd", self.noise_sd), ("spike_amp", self.spike_amp)];
        for (n, v) in nonneg {
            if !(v.is_finite() && (0.0..=50.0).contains(&v)) {
                return Err(Error::invalid(n, v, "finite, 0 <= value <= 50 L/min"));
            }
        }
        if !(self.noise_rel.is_finite() && (0.0..=1.0).contains(&self.noise_rel)) {
            return Err(Error::invalid(
                "noise_rel",
                self.noise_rel,
                "finite, 0 <= value <= 1 (fraction of the flow)",
            ));
        }
        for (n, v) in [("dropout_p", self.dropout_p), ("spike_p", self.spike_p)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(Error::invalid(n, v, "probability, 0 <= p <= 1"));
            }
        }
        if !(self.bias.is_finite() && self.bias.abs() <= 50.0) {
            return Err(Error::invalid(
                "bias",
                self.bias,
                "finite, |bias| <= 50 L/min",
            ));
        }
        if !(self.scale.is_finite() && self.scale > 0.0 && self.scale <= 10.0) {
            return Err(Error::invalid(
                "scale",
                self.scale,
                "finite, 0 < scale <= 10",
            ));
        }
        if !(self.estimate_offset.is_finite() && self.estimate_offset.abs() <= 100.0) {
            return Err(Error::invalid(
                "estimate_offset",
                self.estimate_offset,
                "finite, |offset| <= 100 mmHg",
            ));
        }
        for (n, v) in [
            ("stuck_from", self.stuck_from),
            ("flow_fault_from", self.flow_fault_from),
            ("estimate_stuck_from", self.estimate_stuck_from),
            ("estimate_nan_from", self.estimate_nan_from),
            ("estimate_fault_from", self.estimate_fault_from),
        ] {
            if v.is_nan() || v < 0.0 {
                return Err(Error::invalid(n, v, ">= 0 s (inf = never)"));
            }
        }
        Ok(())
    }
}

/// The impairment process of one run.
#[derive(Debug, Clone)]
pub struct Impairer {
    pub m: Impairments,
    /// The first time a signal the loop sees differed from the true one (NaN = never).
    pub first_effect: f64,
    rng: Rng,
    last_q: f64,
    frozen_estimate: Option<f64>,
}

impl Impairer {
    pub fn new(m: Impairments) -> Result<Self> {
        m.validate()?;
        Ok(Impairer {
            rng: Rng::new(m.seed),
            first_effect: f64::NAN,
            m,
            last_q: 0.0,
            frozen_estimate: None,
        })
    }

    /// The pump-flow sample the loop sees at `t`.
    pub fn flow(&mut self, t: f64, q: f64) -> f64 {
        let v = self.flow_inner(t, q);
        self.note(t, q, v);
        v
    }

    /// The preload feedback value the loop sees at `t`.
    pub fn estimate(&mut self, t: f64, v: f64) -> f64 {
        let out = self.estimate_inner(t, v);
        self.note(t, v, out);
        out
    }

    fn note(&mut self, t: f64, truth: f64, seen: f64) {
        if self.first_effect.is_nan() && truth.to_bits() != seen.to_bits() {
            self.first_effect = t;
        }
    }

    fn flow_inner(&mut self, t: f64, q: f64) -> f64 {
        let m = &self.m;
        if t >= m.stuck_from {
            return self.last_q;
        }
        if t < m.flow_fault_from {
            self.last_q = q;
            return q;
        }
        let mut v = q * m.scale + m.bias;
        let sd = m.noise_sd.max(m.noise_rel * q.abs());
        if sd > 0.0 {
            v += sd * self.rng.normal();
        }
        if m.spike_p > 0.0 && self.rng.uniform() < m.spike_p {
            v += if self.rng.uniform() < 0.5 {
                -m.spike_amp
            } else {
                m.spike_amp
            };
        }
        if m.dropout_p > 0.0 && self.rng.uniform() < m.dropout_p {
            return f64::NAN;
        }
        self.last_q = v;
        v
    }

    fn estimate_inner(&mut self, t: f64, v: f64) -> f64 {
        if t >= self.m.estimate_nan_from {
            return f64::NAN;
        }
        if t >= self.m.estimate_stuck_from {
            return *self.frozen_estimate.get_or_insert(v);
        }
        if t >= self.m.estimate_fault_from {
            return v + self.m.estimate_offset;
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sup(s: SupervisorSettings) -> Supervisor<f64> {
        Supervisor::new(s.to_rt().unwrap()).unwrap()
    }

    #[test]
    fn slew_and_limits() {
        let mut s = sup(SupervisorSettings::default());
        let u = s.apply(5000.0, 2500.0, 0.005);
        assert!((u - 2500.5).abs() < 1e-12);
        let u = s.apply(1000.0, 1800.2, 0.005);
        assert!((u - 1800.0).abs() < 1e-12);
    }

    #[test]
    fn checks_and_recovery() {
        let mut s = sup(SupervisorSettings::default());
        assert_eq!(s.check_value(f64::NAN), Some(Cause::NonFinite));
        assert_eq!(s.check_value(99.0), Some(Cause::OutOfRange));
        for k in 0..4 {
            assert_eq!(s.check_value(10.0), None, "beat {k}");
        }
        assert_eq!(s.check_value(10.0), Some(Cause::Stuck));
        s.fallback_speed = 2400.0;
        s.fail(Cause::Stuck);
        assert_eq!(s.mode, Mode::Fallback);
        assert!((s.apply(3000.0, 2400.0, 0.005) - 2400.0).abs() < 1e-12);
        for _ in 0..4 {
            assert!(!s.valid());
        }
        assert!(s.valid());
        assert_eq!(s.mode, Mode::Control);
        assert_eq!(s.changes, 2);
    }

    #[test]
    fn flow_checks() {
        let mut s = sup(SupervisorSettings::default());
        let dt = 0.005;
        for k in 0..200 {
            assert_eq!(s.check_flow((f64::from(k) * 0.1).sin(), dt), None);
        }
        assert_eq!(s.check_flow(f64::NAN, dt), Some(Cause::FlowLost));
        // 0.25 s of one value: the 51st equal sample (50 intervals) is the first failure.
        let mut first = None;
        for k in 0..60 {
            if s.check_flow(3.0, dt).is_some() && first.is_none() {
                first = Some(k);
            }
        }
        assert_eq!(first, Some(50));
        assert_eq!(s.check_flow(3.1, dt), None);
    }

    #[test]
    fn noise_estimate_reads_white_noise_and_ignores_a_smooth_waveform() {
        let mut scratch = Vec::new();
        // A flow-like waveform (mean 5, 3 L/min pulse at 80 /min, 200 Hz) with a steep notch.
        let clean: Vec<f64> = (0..600)
            .map(|k| {
                let t = f64::from(k) / 200.0;
                let notch = if k % 150 == 40 { -2.0 } else { 0.0 };
                5.0 + 3.0 * (2.0 * std::f64::consts::PI * t * 80.0 / 60.0).sin() + notch
            })
            .collect();
        // The pulse alone reads as 0.002 L/min: well below the default limit.
        assert!(flow_noise_sd(&clean, &mut scratch) < DEFAULT_MAX_FLOW_NOISE / 5.0);
        for sd in [0.05, 0.38, 1.0] {
            let mut rng = Rng::new(11);
            let noisy: Vec<f64> = clean.iter().map(|q| q + sd * rng.normal()).collect();
            let est = flow_noise_sd(&noisy, &mut scratch);
            // The median of 598 values: within 10 % of the true SD.
            assert!((est / sd - 1.0).abs() < 0.1, "{sd}: {est}");
        }
        assert!(flow_noise_sd(&[1.0, 2.0], &mut scratch).abs() < f64::MIN_POSITIVE);
    }

    #[test]
    #[allow(clippy::float_cmp)] // accepted and held samples pass through bit for bit
    fn spike_rejection_holds_isolated_spikes_and_passes_steps() {
        let mut s = sup(SupervisorSettings::default());
        let lim = s.s.spike_lpm;
        assert_eq!(s.reject_spike(5.0), 5.0);
        assert_eq!(s.reject_spike(5.0 + 0.9 * lim), 5.0 + 0.9 * lim); // a fast real change
        let base = 5.0 + 0.9 * lim;
        assert_eq!(s.reject_spike(base + 5.0), base); // spike: held
        assert_eq!(s.reject_spike(base + 0.1), base + 0.1);
        // A real step: one held sample, then followed.
        assert_eq!(s.reject_spike(base + 10.0), base + 0.1);
        assert_eq!(s.reject_spike(base + 10.0), base + 10.0);
        assert_eq!(s.reject_spike(base + 10.1), base + 10.1);
        // A lost sample passes (the lost-sample check's) and keeps the reference.
        assert!(s.reject_spike(f64::NAN).is_nan());
        assert_eq!(s.reject_spike(base + 20.0), base + 10.1);
        assert_eq!(s.spikes_rejected, 3);
        let mut off = sup(SupervisorSettings {
            spike_lpm: 0.0,
            ..SupervisorSettings::default()
        });
        assert_eq!(off.reject_spike(1.0), 1.0);
        assert_eq!(off.reject_spike(100.0), 100.0);
        for (bad, field) in [
            (
                SupervisorSettings {
                    spike_lpm: -1.0,
                    ..SupervisorSettings::default()
                },
                "spike_lpm",
            ),
            (
                SupervisorSettings {
                    max_flow_noise: f64::NAN,
                    ..SupervisorSettings::default()
                },
                "max_flow_noise",
            ),
        ] {
            let e = bad.to_rt::<f64>().unwrap_err();
            assert!(e.to_string().contains(field), "{e}");
        }
    }

    #[test]
    fn suction_response_lowers_the_fallback_speed_and_recovers_late() {
        let mut s = sup(SupervisorSettings::default());
        s.fallback_speed = 2600.0;
        s.suction(2800.0); // applied above the tuned speed: drop from the tuned speed
        assert_eq!(s.mode, Mode::Fallback);
        assert_eq!(s.last_change.unwrap().cause, Cause::Suction);
        assert!((s.apply(f64::NAN, 2600.0, 1.0) - 2500.0).abs() < 1e-9); // slew 100 rpm/s
        s.suction(2450.0); // a further suction beat: 200 rpm below the 2400 in force
        let mut applied = 2450.0;
        for _ in 0..10 {
            applied = s.apply(f64::NAN, applied, 1.0);
        }
        assert!((applied - 2200.0).abs() < 1e-9);
        // Recovery needs suction_recover_beats valid beats, not recover_beats.
        for _ in 0..s.s.suction_recover_beats - 1 {
            assert!(!s.valid());
        }
        assert!(s.valid());
        assert_eq!(s.mode, Mode::Control);
        assert!((s.apply(3000.0, 2200.0, 1.0) - 2300.0).abs() < 1e-9);
        // Never below the absolute minimum; withdrawn when the flow turns unreliable.
        s.suction(1850.0);
        assert!((s.apply(f64::NAN, 1850.0, 10.0) - 1800.0).abs() < 1e-9);
        s.fail(Cause::FlowNoisy);
        assert!((s.apply(f64::NAN, 1800.0, 100.0) - 2600.0).abs() < 1e-9);
    }

    #[test]
    fn flow_impairments_start_at_their_onset() {
        let m = Impairments {
            noise_rel: 0.2,
            bias: 1.0,
            flow_fault_from: 10.0,
            seed: 7,
            ..Impairments::default()
        };
        let mut imp = Impairer::new(m).unwrap();
        assert!((imp.flow(9.99, 5.0) - 5.0).abs() < 1e-15);
        assert!(imp.first_effect.is_nan());
        let xs: Vec<f64> = (0..20000).map(|_| imp.flow(10.0, 5.0) - 6.0).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(mean.abs() < 0.03 && (sd - 1.0).abs() < 0.03, "{mean} {sd}");
        assert!((imp.first_effect - 10.0).abs() < 1e-15);
        let bad = Impairments {
            noise_rel: 1.5,
            ..Impairments::default()
        };
        assert!(Impairer::new(bad).is_err());
    }

    #[test]
    fn rng_is_reproducible_and_normal() {
        let (mut a, mut b) = (Rng::new(3), Rng::new(3));
        let xs: Vec<f64> = (0..20000).map(|_| a.normal()).collect();
        assert!(xs
            .iter()
            .zip((0..20000).map(|_| b.normal()))
            .all(|(x, y)| x.to_bits() == y.to_bits()));
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
