//! The real-time preload control loop (paper Fig. 1): at the 200 Hz sample clock the pump-flow
//! sample enters a ring buffer and the causal peak detector; at each detected peak the CNN
//! estimates preload from the 600 samples ending at the peak; the estimate (or, for the measured
//! loop, the LVEDP at each activation onset) is held until the next one; the control law runs per
//! sample (default) or per beat and sets the speed, which the protocol limits to 1800-4000 rpm.
//!
//! Sign convention (model-reference 6.4): the plant gain d(preload)/d(speed) is negative while
//! phi(1) > 0, so the laws see y = -preload and y* = -target. The measured and the estimated loops
//! are this same code with a different `Feedback`. No allocation per sample: the ring buffer, the
//! window and the CNN workspace are allocated once (the estimate log grows once per beat).

use std::sync::Arc;

use crate::beats::PeakDetector;
use crate::cnn::{Cnn, Workspace};
use crate::control::Controller;
use crate::error::{Error, Result};
use crate::mfac::{CfdlMfac, CfdlSettings, FfdlMfac, FfdlSettings, Pi};
use crate::sim::SampleObs;
use crate::supervisor::{
    flow_noise_sd, Cause, Impairer, Impairments, Mode, ModeChange, Supervisor, SupervisorSettings,
};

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
/// non-finite command holds the speed.
pub trait CustomLaw: Send + Sync + std::fmt::Debug {
    /// The controller takes over, or recovers after a fallback, at `speed` rpm with `preload` mmHg.
    fn reset(&self, speed: f64, preload: f64);
    /// The speed command (rpm) at time `t` (s).
    fn step(&self, t: f64, preload: f64, target: f64, speed: f64) -> f64;
}

/// The control law.
#[derive(Debug, Clone)]
pub enum Law {
    Ffdl(FfdlMfac),
    Cfdl(CfdlMfac),
    Pi(Pi),
    Constant,
    /// A law from outside the crate, in rpm (`u_scale` 1).
    Custom(Arc<dyn CustomLaw>),
}

impl Law {
    pub fn ffdl(settings: FfdlSettings) -> Result<Self> {
        FfdlMfac::new(settings).map(Law::Ffdl)
    }

    pub fn cfdl(settings: CfdlSettings) -> Result<Self> {
        CfdlMfac::new(settings).map(Law::Cfdl)
    }

    fn reset(&mut self, u0: f64, y0: f64) {
        match self {
            Law::Ffdl(c) => c.reset(u0, y0),
            Law::Cfdl(c) => c.reset(u0, y0),
            Law::Pi(c) => c.reset(u0),
            Law::Constant => {}
            Law::Custom(c) => c.reset(u0, -y0),
        }
    }

    /// The law's output at `t` for `y = -preload`, `y_ref = -target` and the output `hold` in force.
    fn step(&mut self, t: f64, y: f64, y_ref: f64, hold: f64) -> f64 {
        match self {
            Law::Ffdl(c) => c.step(y, y_ref),
            Law::Cfdl(c) => c.step(y, y_ref),
            Law::Pi(c) => c.step(y, y_ref),
            Law::Constant => hold,
            Law::Custom(c) => {
                let u = c.step(t, -y, -y_ref, hold);
                if u.is_finite() {
                    u
                } else {
                    hold
                }
            }
        }
    }

    fn override_last_output(&mut self, u: f64) {
        match self {
            Law::Ffdl(c) => c.override_last_output(u),
            Law::Cfdl(c) => c.override_last_output(u),
            Law::Pi(_) | Law::Constant | Law::Custom(_) => {}
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Law::Ffdl(_) => "ffdl-mfac",
            Law::Cfdl(_) => "cfdl-mfac",
            Law::Pi(_) => "pi",
            Law::Constant => "constant",
            Law::Custom(_) => "custom",
        }
    }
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

/// When the law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateRate {
    PerSample,
    PerBeat,
}

/// One CNN estimate with the measured preload of the beat it belongs to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t_peak: f64,
    pub t_onset: f64,
    pub estimate: f64,
    pub measured: f64,
}

const RING: usize = 1024;

/// Default rpm per unit of the law's output: the paper does not state the unit of u, and with u in
/// rpm the per-sample FFDL-MFAC of the paper's settings moves the speed too slowly to keep preload
/// out of congestion in this reconstruction, while u in krpm oscillates between the limits; 10 rpm
/// per unit tracks every Table II scenario on the nominal patient (sweep in docs/model.md).
pub const DEFAULT_U_SCALE: f64 = 10.0;

/// Preload-feedback speed controller for the protocol's controller slot.
pub struct PreloadController {
    law: Law,
    feedback: Feedback,
    rate: UpdateRate,
    u_scale: f64,
    fs: f64,
    detector: PeakDetector,
    ring: Box<[f64; RING]>,
    n: u64,
    window: Vec<f64>,
    scratch: Vec<f64>,
    q_prev: f64,
    beat_max_drop: f64,
    last_peak: Option<u64>,
    beat_buf: Vec<f64>,
    ws: Option<Workspace>,
    last_onset: Option<(f64, f64)>,
    held: f64,
    fresh: bool,
    target: f64,
    speed: f64,
    /// The law's last command (rpm), held between its updates while the supervisor's slew limit
    /// moves the applied speed toward it; NaN before the first update and after a fallback.
    command: f64,
    started: bool,
    supervisor: Supervisor,
    impairer: Impairer,
    target_source: TargetSource,
    recent: [f64; 5],
    n_recent: usize,
    last_value_t: f64,
    value_interval: f64,
    /// Every CNN estimate (from t = 0), paired with the measured preload of its beat.
    pub estimates: Vec<Estimate>,
}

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

impl PreloadController {
    /// `u_scale` is the speed (rpm) of one unit of the law's output: 1 = the law works in rpm,
    /// 1000 = in krpm (model-reference 6.4, option c).
    pub fn new(
        law: Law,
        feedback: Feedback,
        rate: UpdateRate,
        u_scale: f64,
        fs: f64,
    ) -> Result<Self> {
        let off = SupervisorSettings {
            enabled: false,
            ..SupervisorSettings::default()
        };
        Self::with_safety(
            law,
            feedback,
            rate,
            u_scale,
            fs,
            off,
            Impairments::default(),
        )
    }

    /// A controller with a supervisor and signal impairments.
    pub fn with_safety(
        law: Law,
        feedback: Feedback,
        rate: UpdateRate,
        u_scale: f64,
        fs: f64,
        supervisor: SupervisorSettings,
        impairments: Impairments,
    ) -> Result<Self> {
        if !(fs.is_finite() && fs > 0.0) {
            return Err(Error::invalid("fs", fs, "finite, > 0 Hz"));
        }
        if !(u_scale.is_finite() && (1e-3..=1e6).contains(&u_scale)) {
            return Err(Error::invalid(
                "u_scale",
                u_scale,
                "finite, 0.001 <= u_scale <= 1e6 rpm per unit",
            ));
        }
        let (window, ws) = match &feedback {
            Feedback::Cnn(m) => {
                if m.input_len() >= RING {
                    return Err(Error::invalid(
                        "input_length",
                        m.input_len() as f64,
                        format!("< {RING} samples"),
                    ));
                }
                (vec![0.0; m.input_len()], Some(m.workspace()))
            }
            Feedback::Measured => (Vec::new(), None),
        };
        Ok(PreloadController {
            law,
            feedback,
            rate,
            u_scale,
            fs,
            detector: PeakDetector::new(fs),
            ring: Box::new([f64::NAN; RING]),
            n: 0,
            scratch: Vec::with_capacity(window.len()),
            q_prev: f64::NAN,
            beat_max_drop: 0.0,
            last_peak: None,
            beat_buf: Vec::with_capacity(RING),
            window,
            ws,
            last_onset: None,
            held: f64::NAN,
            fresh: false,
            target: f64::NAN,
            speed: f64::NAN,
            command: f64::NAN,
            started: false,
            supervisor: Supervisor::new(supervisor)?,
            impairer: Impairer::new(impairments)?,
            target_source: TargetSource::Measured,
            recent: [f64::NAN; 5],
            n_recent: 0,
            last_value_t: f64::NAN,
            value_interval: 1.0,
            estimates: Vec::with_capacity(256),
        })
    }

    /// Choose where the target comes from (default `Measured`).
    #[must_use]
    pub fn with_target_source(mut self, source: TargetSource) -> Self {
        self.target_source = source;
        self
    }

    /// The run's report (estimates, mode changes, supervised updates).
    #[must_use]
    pub fn into_report(self) -> LoopReport {
        LoopReport {
            estimates: self.estimates,
            modes: self.supervisor.log,
            supervised: self.supervisor.limited,
            spikes_rejected: self.supervisor.spikes_rejected,
            fault_seen_t: self.impairer.first_effect,
        }
    }

    /// A new feedback value (one per beat) at `t`, after impairment.
    fn feedback_value(&mut self, t: f64, v: f64) {
        if self.last_value_t.is_finite() {
            let iv = t - self.last_value_t;
            // The beat interval the "no value for more than N beats" check scales: an exponential
            // average (weight 0.2) of intervals between feedback values, ignoring those outside
            // 0.2-3 s (heart rates 20-300 /min) [ASSUMED; docs/model.md, supervisor].
            if iv > 0.2 && iv < 3.0 {
                self.value_interval = 0.8 * self.value_interval + 0.2 * iv;
            }
        }
        self.last_value_t = t;
        if self.started {
            if let Some(cause) = self.supervisor.check_value(v) {
                self.supervisor.fail(t, cause);
                return;
            }
            if self.supervisor.valid(t) {
                // Recovery: the law restarts from the applied speed and this value.
                self.law.reset(self.speed / self.u_scale, -v);
            }
        }
        if v.is_finite() {
            self.held = v;
            self.fresh = true;
            if !self.started {
                self.recent[self.n_recent % 5] = v;
                self.n_recent += 1;
            }
        }
    }

    /// The preload value the law currently sees (held between beats), mmHg.
    #[must_use]
    pub fn held_preload(&self) -> f64 {
        self.held
    }

    /// Robust noise SD (L/min) of the flow samples after the previous detected peak up to `peak`
    /// (0 when there are fewer than 20 or any is not finite).
    fn beat_noise(&mut self, peak: u64) -> f64 {
        let Some(prev) = self.last_peak else {
            return 0.0;
        };
        let n = peak.saturating_sub(prev);
        if n < 20 || self.n - prev > RING as u64 {
            return 0.0;
        }
        self.beat_buf.clear();
        for k in prev + 1..=peak {
            self.beat_buf.push(self.ring[(k % RING as u64) as usize]);
        }
        if !self.beat_buf.iter().all(|v| v.is_finite()) {
            return 0.0;
        }
        flow_noise_sd(&self.beat_buf, &mut self.scratch)
    }

    fn estimate_at(&mut self, peak: u64) -> Option<f64> {
        let Feedback::Cnn(model) = &self.feedback else {
            return None;
        };
        let l = self.window.len() as u64;
        if peak + 1 < l || self.n - peak > (RING as u64) - l {
            return None;
        }
        let first = peak + 1 - l;
        for (k, w) in self.window.iter_mut().enumerate() {
            *w = self.ring[((first + k as u64) % RING as u64) as usize];
        }
        if !self.window.iter().all(|v| v.is_finite()) {
            return None;
        }
        let ws = self.ws.as_mut()?;
        model.predict(&self.window, ws).ok()
    }
}

impl Controller for PreloadController {
    fn observe(&mut self, obs: &SampleObs<'_>) {
        let q = self.impairer.flow(obs.t, obs.q_p);
        if self.started && matches!(self.feedback, Feedback::Cnn(_)) {
            // A lost or frozen flow sample is seen at once (the sensorless loop's only input).
            if let Some(cause) = self.supervisor.check_flow(q, 1.0 / self.fs) {
                self.supervisor.fail(obs.t, cause);
            }
        }
        let q = if matches!(self.feedback, Feedback::Cnn(_)) {
            self.supervisor.reject_spike(q)
        } else {
            q
        };
        if q.is_finite() {
            if self.q_prev.is_finite() {
                self.beat_max_drop = self.beat_max_drop.max(self.q_prev - q);
            }
            self.q_prev = q;
        }
        self.ring[(self.n % RING as u64) as usize] = q;
        let peak = self.detector.push(q);
        self.n += 1;
        if let Some(on) = obs.new_onset {
            self.last_onset = Some(on);
            if matches!(self.feedback, Feedback::Measured) {
                let v = self.impairer.estimate(obs.t, on.1);
                self.feedback_value(obs.t, v);
            }
        }
        if let Some(p) = peak {
            let estimate = self.estimate_at(p);
            // Flow noise over the last beat (and, in the sensorless loop, over the CNN window):
            // above max_flow_noise neither the estimate nor the slope-based suction test is trusted.
            let limit = self.supervisor.s.max_flow_noise;
            let noisy = limit > 0.0
                && (self.beat_noise(p) > limit
                    || (estimate.is_some()
                        && flow_noise_sd(&self.window, &mut self.scratch) > limit));
            self.last_peak = Some(p);
            if let Some(est) = estimate {
                let t_peak = p as f64 / self.fs;
                let (t_onset, measured) = self.last_onset.unwrap_or((f64::NAN, f64::NAN));
                let v = self.impairer.estimate(obs.t, est);
                self.estimates.push(Estimate {
                    t_peak,
                    t_onset,
                    estimate: v,
                    measured,
                });
                if self.started && noisy {
                    // The CNN saw noisier flow than it can read: this beat's value is not used.
                    self.last_value_t = obs.t;
                    self.supervisor.fail(obs.t, Cause::FlowNoisy);
                } else {
                    self.feedback_value(obs.t, v);
                }
            }
            // After the beat's value, so that a suction beat never counts towards the recovery.
            let slope = self.supervisor.s.suction_slope;
            if self.started && !noisy && slope > 0.0 && self.beat_max_drop * self.fs > slope {
                self.supervisor.suction(obs.t, self.speed);
            }
            self.beat_max_drop = 0.0;
        }
    }

    fn start(&mut self, _t: f64, speed: f64, target_preload: f64) {
        let own = self.recent.iter().sum::<f64>() / 5.0;
        self.target = match self.target_source {
            TargetSource::Feedback if self.n_recent >= 5 && own.is_finite() => own,
            _ => target_preload,
        };
        self.speed = speed;
        self.command = f64::NAN;
        self.started = true;
        if !self.held.is_finite() {
            self.held = target_preload;
        }
        self.law.reset(speed / self.u_scale, -self.held);
        self.supervisor.fallback_speed = speed;
        self.fresh = false;
    }

    fn update(&mut self, obs: &SampleObs<'_>, applied: f64) -> f64 {
        let t = obs.t;
        let since = t - self.last_value_t;
        let missing = self.supervisor.s.max_missing_beats * self.value_interval;
        if self.supervisor.mode == Mode::Control && (!since.is_finite() || since > missing) {
            self.supervisor.fail(t, Cause::NoPeak);
        }
        let run = match self.rate {
            UpdateRate::PerSample => true,
            UpdateRate::PerBeat => self.fresh,
        };
        let mut cmd = if self.command.is_finite() {
            self.command
        } else {
            self.speed
        };
        if self.supervisor.mode == Mode::Fallback {
            cmd = f64::NAN;
            self.command = f64::NAN;
        } else if run && self.held.is_finite() {
            let u = self
                .law
                .step(t, -self.held, -self.target, self.speed / self.u_scale);
            cmd = self.u_scale * u;
            self.command = cmd;
        }
        self.fresh = false;
        let u = self.supervisor.apply(cmd, applied, 1.0 / self.fs);
        if self.supervisor.mode == Mode::Control {
            self.law.override_last_output(u / self.u_scale);
        }
        self.speed = u;
        u
    }

    fn name(&self) -> &'static str {
        self.law.name()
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
}

impl ControllerSpec {
    /// A fresh controller; the law's output limits are the pump's speed range, so what it
    /// remembers as u(k-1) is the applied speed.
    pub fn build(&self, fs: f64) -> Result<PreloadController> {
        let k = if matches!(self.law, LawSpec::Custom(_)) {
            1.0
        } else {
            self.u_scale
        };
        let limits = Some((
            crate::pump::SPEED_MIN_RPM / k,
            crate::pump::SPEED_MAX_RPM / k,
        ));
        let law = match &self.law {
            LawSpec::Ffdl(s) => Law::ffdl(FfdlSettings {
                limits,
                ..s.clone()
            })?,
            LawSpec::Cfdl(s) => Law::cfdl(CfdlSettings { limits, ..*s })?,
            LawSpec::Pi { kp, ki } => Law::Pi(Pi::new(*kp, *ki, 1.0 / fs, 0.0, limits)?),
            LawSpec::Constant => Law::Constant,
            LawSpec::Custom(c) => Law::Custom(Arc::clone(c)),
        };
        let mut supervisor = self.supervisor;
        if matches!(self.law, LawSpec::Constant) {
            // The constant law is the contrast that keeps its speed: no suction response.
            supervisor.suction_slope = 0.0;
        }
        Ok(PreloadController::with_safety(
            law,
            self.feedback.clone(),
            self.rate,
            k,
            fs,
            supervisor,
            self.impairments,
        )?
        .with_target_source(self.target))
    }
}
