//! The real-time preload control loop (paper Fig. 1), run by the runtime crate `lvadcore_rt` (its
//! `controller` module docs give the rules): at the 200 Hz sample clock the pump-flow sample enters
//! a ring buffer and the causal peak detector; at each detected peak the CNN estimates preload from
//! the 600 samples ending at the peak; the estimate (or, for the measured loop, the LVEDP at each
//! activation onset) is held until the next one; the control law runs per sample (default) or per
//! beat and sets the speed, which the supervisor and the protocol limit to 1800-4000 rpm.
//!
//! Sign convention (model-reference 6.4): the plant gain d(preload)/d(speed) is negative while
//! phi(1) > 0, so the laws see y = -preload and y* = -target. The measured and the estimated loops
//! are this same code with a different `Feedback`. What is the simulator's own here: the signal
//! impairments (between the plant and the loop, and between the CNN and the loop), the estimate and
//! mode-change logs (which grow once per beat), and the choice of float type ([`Precision`]): f64
//! (default), or f32 with the runtime's streaming CNN, exactly what firmware runs.

use std::sync::Arc;

use lvadcore_rt::runtime::CnnEstimator;
use lvadcore_rt::{
    Estimator, Hooks, Law as RtLaw, Loop, LoopSettings, Real, TargetSource as RtTarget, Window,
};

use crate::cnn::{Cnn, Workspace};
use crate::control::Controller;
use crate::error::{Error, Result};
use crate::firmware::FirmwareModel;
use crate::mfac::{rt_error, CfdlSettings, FfdlSettings};
use crate::sim::SampleObs;
use crate::supervisor::{Impairer, Impairments, ModeChange, SupervisorSettings};

/// Where the loop's preload comes from.
#[derive(Debug, Clone)]
pub enum Feedback {
    /// LVEDP at each activation onset (an ideal pressure sensor).
    Measured,
    /// The CNN estimate at each detected pump-flow peak.
    Cnn(Arc<Cnn>),
}

/// A control law defined outside the crate, such as a user-written Python controller (the bindings'
/// `law = "custom"`). It works in rpm and mmHg, not in the laws' `u` and `y = -preload`: the loop
/// calls `step` once per update with the held preload, the target and the speed applied over the
/// previous interval, and applies the returned command (rpm) through the supervisor's limits. A
/// non-finite command holds the speed. (In the runtime it is `Law::External`, reached through the
/// loop's hooks.)
pub trait CustomLaw: Send + Sync + std::fmt::Debug {
    /// The controller takes over, or recovers after a fallback, at `speed` rpm with `preload` mmHg.
    fn reset(&self, speed: f64, preload: f64);
    /// The speed command (rpm) at time `t` (s).
    fn step(&self, t: f64, preload: f64, target: f64, speed: f64) -> f64;
}

/// Where the target preload comes from when the controller takes over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetSource {
    /// The mean measured preload (LVEDP) of the last 5 beats before hand-over.
    Measured,
    /// The mean of the last 5 feedback values before hand-over (the CNN's own estimates in the
    /// sensorless loop, which is all a sensorless system can see; the same as `Measured` for the
    /// measured loop).
    Feedback,
}

pub use lvadcore_rt::UpdateRate;

/// The float type of the real-time path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f64 throughout, the CNN on the simulator's SIMD kernels (the default: the paper's tables).
    #[default]
    F64,
    /// f32 throughout and the runtime's streaming CNN: bit for bit what `liblvadcore_rt.a` computes.
    F32,
}

impl Precision {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
}

/// One CNN estimate with the measured preload of the beat it belongs to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t_peak: f64,
    pub t_onset: f64,
    pub estimate: f64,
    pub measured: f64,
}

/// Default rpm per unit of the law's output: the paper does not state the unit of u, and with u in
/// rpm the per-sample FFDL-MFAC of the paper's settings moves the speed too slowly to keep preload
/// out of congestion in this reconstruction, while u in krpm oscillates between the limits; 10 rpm
/// per unit tracks every Table II scenario on the nominal patient (sweep in docs/model.md).
pub const DEFAULT_U_SCALE: f64 = 10.0;

/// What a closed-loop run reports besides the simulation.
#[derive(Debug, Clone, Default)]
pub struct LoopReport {
    pub estimates: Vec<Estimate>,
    pub modes: Vec<ModeChange>,
    /// Control updates whose command the supervisor changed (limits or slew).
    pub supervised: u64,
    /// Pump-flow samples the spike rejection replaced.
    pub spikes_rejected: u64,
    /// The first time an impairment changed a signal the loop sees (NaN = never).
    pub fault_seen_t: f64,
}

/// The simulator's SIMD CNN as the runtime's estimator (f64 windows).
#[derive(Debug, Clone)]
pub struct HostCnn {
    model: Arc<Cnn>,
    ws: Workspace,
    window: Vec<f64>,
}

impl HostCnn {
    #[must_use]
    pub fn new(model: Arc<Cnn>) -> Self {
        HostCnn {
            ws: model.workspace(),
            window: vec![0.0; model.input_len()],
            model,
        }
    }
}

impl Estimator<f64> for HostCnn {
    fn input_len(&self) -> usize {
        self.model.input_len()
    }

    fn begin(&mut self) {}

    fn resume(&mut self, window: Window<'_, f64>, _budget: usize) -> Option<Option<f64>> {
        for (k, w) in self.window.iter_mut().enumerate() {
            *w = window.get(k);
        }
        Some(self.model.predict(&self.window, &mut self.ws).ok())
    }
}

/// The runtime's CNN on weights the simulator owns.
pub type FirmwareCnn = CnnEstimator<f32, Arc<[f32]>>;

/// What the simulator keeps around the runtime's loop: the impairments between the CNN and the
/// loop, the estimate log, the last onset, and a custom law.
struct Host {
    fs: f64,
    impairer: Impairer,
    last_onset: Option<(f64, f64)>,
    custom: Option<Arc<dyn CustomLaw>>,
    /// Every CNN estimate (from t = 0), paired with the measured preload of its beat.
    estimates: Vec<Estimate>,
}

/// The loop's hooks into the host at time `t`.
struct Tap<'a> {
    host: &'a mut Host,
    t: f64,
}

impl<T: Real> Hooks<T> for Tap<'_> {
    fn estimate(&mut self, peak: u64, v: T) -> T {
        let h = &mut *self.host;
        let (t_onset, measured) = h.last_onset.unwrap_or((f64::NAN, f64::NAN));
        let seen = h.impairer.estimate(self.t, v.to_f64());
        h.estimates.push(Estimate {
            t_peak: peak as f64 / h.fs,
            t_onset,
            estimate: seen,
            measured,
        });
        T::of(seen)
    }

    fn law_step(&mut self, preload: T, target: T, speed: T) -> T {
        self.host.custom.as_ref().map_or(speed, |c| {
            T::of(c.step(self.t, preload.to_f64(), target.to_f64(), speed.to_f64()))
        })
    }

    fn law_reset(&mut self, speed: T, preload: T) {
        if let Some(c) = &self.host.custom {
            c.reset(speed.to_f64(), preload.to_f64());
        }
    }
}

/// The runtime's loop settings in float type `T`.
fn settings<T: Real>(
    fs: f64,
    u_scale: f64,
    feedback: lvadcore_rt::Feedback,
    rate: UpdateRate,
    target: TargetSource,
    cnn_columns_per_sample: usize,
) -> LoopSettings<T> {
    LoopSettings {
        fs: T::of(fs),
        u_scale: T::of(u_scale),
        feedback,
        rate,
        target_source: match target {
            TargetSource::Measured => RtTarget::Given,
            TargetSource::Feedback => RtTarget::Feedback,
        },
        cnn_columns_per_sample,
    }
}

/// The runtime's loop in one of its instantiations (boxed: each holds a ring buffer).
enum Inner {
    Measured64(Box<Loop<f64, lvadcore_rt::controller::NoEstimator>>),
    Cnn64(Box<Loop<f64, HostCnn>>),
    Measured32(Box<Loop<f32, lvadcore_rt::controller::NoEstimator>>),
    Cnn32(Box<Loop<f32, FirmwareCnn>>),
}

/// Run `$body` with `$l` bound to the loop, whatever its type.
macro_rules! with_loop {
    ($inner:expr, $l:ident => $body:expr) => {
        match $inner {
            Inner::Measured64($l) => $body,
            Inner::Cnn64($l) => $body,
            Inner::Measured32($l) => $body,
            Inner::Cnn32($l) => $body,
        }
    };
}

/// Preload-feedback speed controller for the protocol's controller slot.
pub struct PreloadController {
    inner: Inner,
    name: &'static str,
    host: Host,
    modes: Vec<ModeChange>,
}

fn observe_in<T: Real, E: Estimator<T>>(
    l: &mut Loop<T, E>,
    obs: &SampleObs<'_>,
    q: f64,
    onset: Option<f64>,
    tap: &mut Tap<'_>,
    modes: &mut Vec<ModeChange>,
) {
    l.observe(T::of(q), onset.map(T::of), tap);
    log_events(l, obs.t, modes);
}

fn log_events<T: Real, E: Estimator<T>>(l: &mut Loop<T, E>, t: f64, modes: &mut Vec<ModeChange>) {
    for e in l.supervisor.events() {
        modes.push(ModeChange {
            t,
            mode: e.mode,
            cause: e.cause,
        });
    }
    l.supervisor.clear_events();
}

impl PreloadController {
    /// The run's report (estimates, mode changes, supervised updates).
    #[must_use]
    pub fn into_report(self) -> LoopReport {
        let (supervised, spikes_rejected) =
            with_loop!(&self.inner, l => (l.supervisor.limited, l.supervisor.spikes_rejected));
        LoopReport {
            estimates: self.host.estimates,
            modes: self.modes,
            supervised,
            spikes_rejected,
            fault_seen_t: self.host.impairer.first_effect,
        }
    }

    /// The preload value the law currently sees (held between beats), mmHg.
    #[must_use]
    pub fn held_preload(&self) -> f64 {
        with_loop!(&self.inner, l => l.held_preload().to_f64())
    }
}

impl Controller for PreloadController {
    fn observe(&mut self, obs: &SampleObs<'_>) {
        let q = self.host.impairer.flow(obs.t, obs.q_p);
        if let Some(on) = obs.new_onset {
            self.host.last_onset = Some(on);
        }
        let measured = matches!(self.inner, Inner::Measured64(_) | Inner::Measured32(_));
        let onset = match obs.new_onset {
            Some(on) if measured => Some(self.host.impairer.estimate(obs.t, on.1)),
            _ => None,
        };
        let mut tap = Tap {
            host: &mut self.host,
            t: obs.t,
        };
        with_loop!(&mut self.inner, l => observe_in(l, obs, q, onset, &mut tap, &mut self.modes));
    }

    fn start(&mut self, t: f64, speed: f64, target_preload: f64) {
        let mut tap = Tap {
            host: &mut self.host,
            t,
        };
        with_loop!(&mut self.inner, l => l.start(
            Real::of(speed),
            Real::of(target_preload),
            None,
            &mut tap,
        ));
    }

    fn update(&mut self, obs: &SampleObs<'_>, applied: f64) -> f64 {
        let mut tap = Tap {
            host: &mut self.host,
            t: obs.t,
        };
        with_loop!(&mut self.inner, l => {
            let u = l.update(Real::of(applied), &mut tap).to_f64();
            log_events(l, obs.t, &mut self.modes);
            u
        })
    }

    fn name(&self) -> &'static str {
        self.name
    }
}

/// A controller to build for each run (laws carry state, so each run gets a fresh one).
#[derive(Debug, Clone)]
pub enum LawSpec {
    Ffdl(FfdlSettings),
    Cfdl(CfdlSettings),
    Pi {
        kp: f64,
        ki: f64,
    },
    Constant,
    /// A law from outside the crate; it works in rpm, so the spec's `u_scale` is not used.
    Custom(Arc<dyn CustomLaw>),
}

/// Everything that defines the controller of a closed-loop run.
#[derive(Debug, Clone)]
pub struct ControllerSpec {
    pub law: LawSpec,
    pub feedback: Feedback,
    pub rate: UpdateRate,
    pub supervisor: SupervisorSettings,
    pub impairments: Impairments,
    pub target: TargetSource,
    /// rpm per unit of the law's output (1 = rpm).
    pub u_scale: f64,
    /// The float type of the real-time path (f64 unless asked).
    pub precision: Precision,
    /// The firmware CNN's work per sample, in columns (0 = each estimate whole in the sample that
    /// confirms its peak; N >= 12 spreads it over the next samples, so it arrives that much later:
    /// the runtime's `cnn_columns_per_sample`). Only with `Precision::F32` and the CNN.
    pub cnn_columns_per_sample: usize,
}

impl ControllerSpec {
    /// The law in float type `T`; its output limits are the pump's speed range, so what it
    /// remembers as u(k-1) is the applied speed.
    fn law<T: Real>(&self, fs: f64) -> Result<RtLaw<T>> {
        let k = self.scale();
        let limits = Some((
            crate::pump::SPEED_MIN_RPM / k,
            crate::pump::SPEED_MAX_RPM / k,
        ));
        Ok(match &self.law {
            LawSpec::Ffdl(s) => RtLaw::Ffdl(
                lvadcore_rt::FfdlMfac::new(
                    FfdlSettings {
                        limits,
                        ..s.clone()
                    }
                    .to_rt()?,
                )
                .map_err(rt_error)?,
            ),
            LawSpec::Cfdl(s) => {
                let s = CfdlSettings { limits, ..*s };
                s.validate()?;
                RtLaw::Cfdl(lvadcore_rt::CfdlMfac::new(s.to_rt()).map_err(rt_error)?)
            }
            LawSpec::Pi { kp, ki } => {
                let p = crate::mfac::pi(*kp, *ki, 1.0 / fs, 0.0, limits)?;
                RtLaw::Pi(
                    lvadcore_rt::Pi::new(
                        T::of(p.kp),
                        T::of(p.ki),
                        T::of(p.dt),
                        T::of(p.u0),
                        p.limits.map(|(a, b)| (T::of(a), T::of(b))),
                    )
                    .map_err(rt_error)?,
                )
            }
            LawSpec::Constant => RtLaw::Constant,
            LawSpec::Custom(_) => RtLaw::External,
        })
    }

    /// rpm per unit of the law's output: a custom law works in rpm.
    fn scale(&self) -> f64 {
        if matches!(self.law, LawSpec::Custom(_)) {
            1.0
        } else {
            self.u_scale
        }
    }

    /// The runtime's loop with this spec's law, settings and `supervisor`, over estimator `est`.
    fn new_loop<T: Real, E: Estimator<T>>(
        &self,
        fs: f64,
        est: E,
        feedback: lvadcore_rt::Feedback,
        supervisor: &SupervisorSettings,
    ) -> Result<Box<Loop<T, E>>> {
        let cols = self.cnn_columns_per_sample;
        let settings = settings(fs, self.scale(), feedback, self.rate, self.target, cols);
        let l = Loop::new(self.law(fs)?, est, settings, supervisor.to_rt()?).map_err(rt_error)?;
        Ok(Box::new(l))
    }

    /// A fresh controller.
    pub fn build(&self, fs: f64) -> Result<PreloadController> {
        if !(fs.is_finite() && fs > 0.0) {
            return Err(Error::invalid("fs", fs, "finite, > 0 Hz"));
        }
        if !(self.u_scale.is_finite() && (1e-3..=1e6).contains(&self.u_scale)) {
            return Err(Error::invalid(
                "u_scale",
                self.u_scale,
                "finite, 0.001 <= u_scale <= 1e6 rpm per unit",
            ));
        }
        if self.cnn_columns_per_sample != 0
            && !(self.precision == Precision::F32 && matches!(self.feedback, Feedback::Cnn(_)))
        {
            return Err(Error::invalid(
                "cnn_columns_per_sample",
                self.cnn_columns_per_sample as f64,
                "0 unless the CNN feedback runs in precision f32 (the firmware's CNN)",
            ));
        }
        let mut supervisor = self.supervisor;
        if matches!(self.law, LawSpec::Constant) {
            // The constant law is the contrast that keeps its speed: no suction response.
            supervisor.suction_slope = 0.0;
        }
        let impairer = Impairer::new(self.impairments)?;
        let (feedback, estimated) = match &self.feedback {
            Feedback::Measured => (lvadcore_rt::Feedback::Measured, None),
            Feedback::Cnn(m) => {
                if m.input_len() >= lvadcore_rt::RING {
                    return Err(Error::invalid(
                        "input_length",
                        m.input_len() as f64,
                        format!("< {} samples", lvadcore_rt::RING),
                    ));
                }
                (lvadcore_rt::Feedback::Estimated, Some(m))
            }
        };
        let inner = match (self.precision, estimated) {
            (Precision::F64, None) => Inner::Measured64(self.new_loop(
                fs,
                lvadcore_rt::controller::NoEstimator,
                feedback,
                &supervisor,
            )?),
            (Precision::F64, Some(m)) => {
                Inner::Cnn64(self.new_loop(fs, HostCnn::new(m.clone()), feedback, &supervisor)?)
            }
            (Precision::F32, None) => Inner::Measured32(self.new_loop(
                fs,
                lvadcore_rt::controller::NoEstimator,
                feedback,
                &supervisor,
            )?),
            (Precision::F32, Some(m)) => {
                let fw = FirmwareModel::from_cnn(m);
                let layout = fw.layout()?;
                let cnn = CnnEstimator::new(layout, fw.weights);
                Inner::Cnn32(self.new_loop(fs, cnn, feedback, &supervisor)?)
            }
        };
        let name = with_loop!(&inner, l => l.law.name());
        Ok(PreloadController {
            inner,
            name,
            host: Host {
                fs,
                impairer,
                last_onset: None,
                custom: match &self.law {
                    LawSpec::Custom(c) => Some(Arc::clone(c)),
                    _ => None,
                },
                estimates: Vec::with_capacity(256),
            },
            modes: Vec::with_capacity(16),
        })
    }
}
