//! The loop as firmware runs it: f32, the CNN on `&'static` weights, one call per sample.
//!
//! [`Config`] is also the C ABI's `LvadRtConfig`; [`Runtime::step`] is `lvad_rt_step`. The pump is
//! assumed to follow each command within the sample period (the speed applied over a sample is the
//! previous command), as the simulator's protocol does.

use crate::cnn::{Blob, Engine, Layout, Progress};
use crate::controller::{
    Estimator, Feedback, Loop, LoopSettings, TargetSource, UpdateRate, Window,
};
use crate::error::{Error, Result};
use crate::laws::{CfdlMfac, CfdlSettings, FfdlMfac, FfdlSettings, Law, Pi, MAX_ORDER};
use crate::real::Real;
use crate::supervisor::{Mode, SupervisorSettings, SPEED_MAX_RPM, SPEED_MIN_RPM};

/// The CNN as an [`Estimator`]: a checked layout, its weights and the streaming engine.
///
/// cbindgen:ignore
#[derive(Debug, Clone)]
pub struct CnnEstimator<T: Real, W: AsRef<[f32]>> {
    pub layout: Layout,
    pub weights: W,
    engine: Engine<T>,
}

impl<T: Real, W: AsRef<[f32]>> CnnEstimator<T, W> {
    /// Check `blob` and keep its weights (`weights` must be `blob.weights`' storage).
    pub fn new(layout: Layout, weights: W) -> Self {
        CnnEstimator {
            layout,
            weights,
            engine: Engine::new(),
        }
    }

    /// One whole estimate of `x(0..input_len)` (tests and benchmarks).
    pub fn estimate(&mut self, x: impl Fn(usize) -> T) -> T {
        self.engine.begin();
        match self
            .engine
            .resume(&self.layout, self.weights.as_ref(), x, 0)
        {
            Progress::Done(v) => v,
            Progress::Pending => T::NAN,
        }
    }
}

impl<T: Real, W: AsRef<[f32]>> Estimator<T> for CnnEstimator<T, W> {
    fn input_len(&self) -> usize {
        self.layout.input_len()
    }

    fn columns(&self) -> usize {
        self.layout.input_len() * self.layout.members()
    }

    fn begin(&mut self) {
        self.engine.begin();
    }

    fn resume(&mut self, window: Window<'_, T>, budget: usize) -> Option<Option<T>> {
        match self.engine.resume(
            &self.layout,
            self.weights.as_ref(),
            |i| window.get(i),
            budget,
        ) {
            Progress::Done(v) if v.is_finite() => Some(Some(v)),
            Progress::Done(_) => Some(None),
            Progress::Pending => None,
        }
    }
}

/// Values of `ffdl_phi1` and `ffdl_rho`: `2 x MAX_ORDER` (cbindgen needs a plain number).
pub const LVAD_RT_FFDL_TERMS: usize = 32;
const _: () = assert!(LVAD_RT_FFDL_TERMS == 2 * MAX_ORDER);

/// Which law the runtime runs (`LvadRtConfig.law`).
pub const LVAD_RT_LAW_FFDL: u32 = 0;
pub const LVAD_RT_LAW_CFDL: u32 = 1;
pub const LVAD_RT_LAW_PI: u32 = 2;
pub const LVAD_RT_LAW_CONSTANT: u32 = 3;

/// Everything that configures the runtime (C: `LvadRtConfig`; fill it with
/// `lvad_rt_config_default`, then change fields). Units: Hz, rpm, mmHg, L/min, s.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Sample rate of `step`, Hz (the CNN was trained at 200).
    pub fs_hz: f32,
    /// rpm per unit of the law's output (default 10).
    pub u_scale: f32,
    /// `LVAD_RT_LAW_FFDL` (0), `LVAD_RT_LAW_CFDL` (1), `LVAD_RT_LAW_PI` (2) or `LVAD_RT_LAW_CONSTANT` (3).
    pub law: u32,
    /// 0: the law runs every sample; 1: once per beat.
    pub per_beat: u32,
    /// 0: `start`'s target; 1: the mean of the last 5 estimates before `start`, clamped into
    /// the band (the given target if fewer than 5).
    pub target_from_estimates: u32,
    /// CNN input columns per `step` (0: the whole estimate in the sample that confirms a peak;
    /// else at least 12: the estimate is spread over the following samples).
    pub cnn_columns_per_sample: u32,
    /// FFDL-MFAC orders (1..=16) and settings; `ffdl_phi1` and `ffdl_rho` hold `ly + lu` used values.
    pub ffdl_ly: u32,
    pub ffdl_lu: u32,
    pub mu: f32,
    pub lambda: f32,
    pub eta: f32,
    pub eps: f32,
    pub ffdl_phi1: [f32; LVAD_RT_FFDL_TERMS],
    pub ffdl_rho: [f32; LVAD_RT_FFDL_TERMS],
    /// CFDL-MFAC (uses `mu`, `lambda`, `eta`, `eps` too).
    pub cfdl_phi1: f32,
    pub cfdl_rho: f32,
    /// PI gains (rpm per mmHg in units of `u_scale`).
    pub pi_kp: f32,
    pub pi_ki: f32,
    /// Supervisor (see docs/embedded.md and docs/reliability.md).
    pub supervisor_enabled: u32,
    pub slew_rpm_s: f32,
    pub valid_lo: f32,
    pub valid_hi: f32,
    pub stuck_beats: u32,
    pub max_missing_beats: f32,
    pub recover_beats: u32,
    pub flow_stuck_s: f32,
    pub spike_lpm: f32,
    pub max_flow_noise: f32,
    pub suction_slope: f32,
    pub suction_recover_beats: u32,
    pub suction_drop_rpm: f32,
}

impl Default for Config {
    /// The simulator's defaults: FFDL-MFAC (the paper's settings), 10 rpm per unit, per sample,
    /// the supervisor on.
    fn default() -> Self {
        let f = FfdlSettings::<f32>::default();
        let c = CfdlSettings::<f32>::default();
        let s = SupervisorSettings::<f32>::default();
        Config {
            fs_hz: 200.0,
            u_scale: 10.0,
            law: LVAD_RT_LAW_FFDL,
            per_beat: 0,
            target_from_estimates: 0,
            cnn_columns_per_sample: 0,
            ffdl_ly: f.ly as u32,
            ffdl_lu: f.lu as u32,
            mu: f.mu,
            lambda: f.lambda,
            eta: f.eta,
            eps: f.eps,
            ffdl_phi1: f.phi1,
            ffdl_rho: f.rho,
            cfdl_phi1: c.phi1,
            cfdl_rho: c.rho,
            pi_kp: 0.0,
            pi_ki: 0.0,
            supervisor_enabled: 1,
            slew_rpm_s: s.slew_rpm_s,
            valid_lo: s.valid_lo,
            valid_hi: s.valid_hi,
            stuck_beats: s.stuck_beats,
            max_missing_beats: s.max_missing_beats,
            recover_beats: s.recover_beats,
            flow_stuck_s: s.flow_stuck_s,
            spike_lpm: s.spike_lpm,
            max_flow_noise: s.max_flow_noise,
            suction_slope: s.suction_slope,
            suction_recover_beats: s.suction_recover_beats,
            suction_drop_rpm: s.suction_drop_rpm,
        }
    }
}

fn flag(field: &'static str, v: u32) -> Result<bool> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(Error::Setting(field)),
    }
}

impl Config {
    /// The law, with output limits at the pump's speed range (so what the law remembers as
    /// u(k-1) is the applied speed).
    pub fn law<T: Real>(&self) -> Result<Law<T>> {
        let k = T::from_f32(self.u_scale);
        let limits = Some((T::of(SPEED_MIN_RPM) / k, T::of(SPEED_MAX_RPM) / k));
        let f = |v: f32| T::from_f32(v);
        Ok(match self.law {
            LVAD_RT_LAW_FFDL => {
                let mut s = FfdlSettings::<T> {
                    ly: self.ffdl_ly as usize,
                    lu: self.ffdl_lu as usize,
                    mu: f(self.mu),
                    lambda: f(self.lambda),
                    eta: f(self.eta),
                    eps: f(self.eps),
                    limits,
                    ..FfdlSettings::default()
                };
                for i in 0..2 * MAX_ORDER {
                    s.phi1[i] = f(self.ffdl_phi1[i]);
                    s.rho[i] = f(self.ffdl_rho[i]);
                }
                Law::Ffdl(FfdlMfac::new(s)?)
            }
            LVAD_RT_LAW_CFDL => Law::Cfdl(CfdlMfac::new(CfdlSettings {
                mu: f(self.mu),
                lambda: f(self.lambda),
                eta: f(self.eta),
                eps: f(self.eps),
                phi1: f(self.cfdl_phi1),
                rho: f(self.cfdl_rho),
                limits,
                ..CfdlSettings::default()
            })?),
            LVAD_RT_LAW_PI => Law::Pi(Pi::new(
                f(self.pi_kp),
                f(self.pi_ki),
                T::ONE / f(self.fs_hz),
                T::ZERO,
                limits,
            )?),
            LVAD_RT_LAW_CONSTANT => Law::Constant,
            _ => return Err(Error::Setting("law")),
        })
    }

    /// The supervisor's settings (the constant law, the contrast that keeps its speed, gets no
    /// suction response, as in the simulator).
    pub fn supervisor(&self) -> Result<SupervisorSettings<f32>> {
        let s = SupervisorSettings {
            enabled: flag("supervisor_enabled", self.supervisor_enabled)?,
            slew_rpm_s: self.slew_rpm_s,
            valid_lo: self.valid_lo,
            valid_hi: self.valid_hi,
            stuck_beats: self.stuck_beats,
            max_missing_beats: self.max_missing_beats,
            recover_beats: self.recover_beats,
            flow_stuck_s: self.flow_stuck_s,
            spike_lpm: self.spike_lpm,
            max_flow_noise: self.max_flow_noise,
            suction_slope: if self.law == LVAD_RT_LAW_CONSTANT {
                0.0
            } else {
                self.suction_slope
            },
            suction_recover_beats: self.suction_recover_beats,
            suction_drop_rpm: self.suction_drop_rpm,
        };
        s.validate()?;
        Ok(s)
    }

    pub fn loop_settings(&self) -> Result<LoopSettings<f32>> {
        let s = LoopSettings {
            fs: self.fs_hz,
            u_scale: self.u_scale,
            feedback: Feedback::Estimated,
            rate: if flag("per_beat", self.per_beat)? {
                UpdateRate::PerBeat
            } else {
                UpdateRate::PerSample
            },
            target_source: if flag("target_from_estimates", self.target_from_estimates)? {
                TargetSource::Feedback
            } else {
                TargetSource::Given
            },
            cnn_columns_per_sample: self.cnn_columns_per_sample as usize,
        };
        s.validate()?;
        Ok(s)
    }
}

/// A requested hand-over, applied in the next `step` after its sample is observed.
#[derive(Debug, Clone, Copy)]
struct Start {
    speed: f32,
    target: f32,
    band: Option<(f32, f32)>,
}

/// What one `step` reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOut {
    /// Speed command for the next sample period, rpm (NaN before the controller starts).
    pub speed_rpm: f32,
    pub mode: Mode,
    /// An estimate ended in this step (its value: `Runtime::last_estimate`).
    pub new_estimate: bool,
}

/// The firmware's loop.
///
/// cbindgen:ignore
#[derive(Debug, Clone)]
pub struct Runtime<W: AsRef<[f32]> = &'static [f32]> {
    pub lp: Loop<f32, CnnEstimator<f32, W>>,
    pending: Option<Start>,
}

impl<W: AsRef<[f32]>> Runtime<W> {
    /// Check `cfg` and `blob` (whose weights are `weights`' storage) and build the loop.
    pub fn with_weights(cfg: &Config, blob: &Blob<'_>, weights: W) -> Result<Self> {
        let settings = cfg.loop_settings()?;
        let law = cfg.law()?;
        let supervisor = cfg.supervisor()?;
        let layout = Layout::new(blob)?;
        let lp = Loop::new(
            law,
            CnnEstimator::new(layout, weights),
            settings,
            supervisor,
        )?;
        Ok(Runtime { lp, pending: None })
    }

    /// Hand over to the controller at the next sample: `speed` (rpm, 1800-4000) in force,
    /// `target` preload (mmHg, finite), and an optional band for a target of its own.
    pub fn start(&mut self, speed: f32, target: f32, band: Option<(f32, f32)>) -> Result<()> {
        if self.lp.started() {
            return Err(Error::Argument("already started"));
        }
        if !(speed.is_finite() && (SPEED_MIN_RPM as f32..=SPEED_MAX_RPM as f32).contains(&speed)) {
            return Err(Error::Argument("speed_rpm"));
        }
        if !target.is_finite() {
            return Err(Error::Argument("target_mmhg"));
        }
        if let Some((lo, hi)) = band {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(Error::Argument("band"));
            }
        }
        self.pending = Some(Start {
            speed,
            target,
            band,
        });
        Ok(())
    }

    /// One sample of pump flow (L/min; a non-finite value is a lost sample, which the
    /// supervisor handles): the speed command for the next period.
    pub fn step(&mut self, flow_lpm: f32) -> StepOut {
        let before = self.lp.estimates;
        self.lp.observe(flow_lpm, None, &mut ());
        let speed_rpm = if self.lp.started() {
            let applied = self.lp.speed();
            self.lp.update(applied, &mut ())
        } else if let Some(s) = self.pending.take() {
            self.lp.start(s.speed, s.target, s.band, &mut ());
            self.lp.update(s.speed, &mut ())
        } else {
            f32::NAN
        };
        StepOut {
            speed_rpm,
            mode: self.lp.mode(),
            new_estimate: self.lp.estimates != before,
        }
    }
}

impl Runtime<&'static [f32]> {
    /// The runtime on a blob of `'static` arrays (what `export-firmware` writes).
    pub fn new(cfg: &Config, blob: &Blob<'static>) -> Result<Self> {
        Self::with_weights(cfg, blob, blob.weights)
    }
}
