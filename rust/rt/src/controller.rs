//! The real-time preload control loop (paper Fig. 1) on fixed-size state: at the sample clock the
//! pump-flow sample passes the supervisor's flow checks and spike rejection, enters the ring buffer
//! and the causal peak detector; at each detected peak the estimator reads the window ending at the
//! peak; the value (or, for the measured loop, the LVEDP handed in at each activation onset) is
//! held until the next one; the law runs per sample (default) or per beat and the supervisor
//! limits its command.
//!
//! Sign convention (model-reference 6.4): the plant gain d(preload)/d(speed) is negative while
//! phi(1) > 0, so the laws see y = -preload and y* = -target.
//!
//! Time is the sample index (`u64`): intervals are differences of indices over `fs`, so a run of
//! days in f32 keeps the resolution of its first second. Call order per sample: [`Loop::observe`]
//! (with the measured loop's onset value, if any), then, once started, [`Loop::update`].

use crate::error::{Error, Result};
use crate::laws::Law;
use crate::real::Real;
use crate::supervisor::{flow_noise_sd, Cause, Mode, Supervisor, SupervisorSettings};
use crate::PeakDetector;

/// Samples the ring buffer holds: a 600-sample window plus up to 424 samples of detection delay.
pub const RING: usize = 1024;

/// Where the loop's preload comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    /// Handed in by the caller at each activation onset ([`Loop::measured`]).
    Measured,
    /// The estimator's value at each detected pump-flow peak.
    Estimated,
}

/// Where the target preload comes from when the controller takes over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetSource {
    /// The caller's target (`start`'s `target`).
    Given,
    /// The mean of the last 5 feedback values before hand-over, clamped into the band (the
    /// caller's target if there are fewer than 5).
    Feedback,
}

/// When the law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateRate {
    PerSample,
    PerBeat,
}

/// A window of the ring buffer: `len` samples ending at a peak, oldest first.
#[derive(Clone, Copy)]
pub struct Window<'a, T: Real> {
    ring: &'a [T; RING],
    first: u64,
    len: usize,
}

impl<T: Real> Window<'_, T> {
    #[inline]
    #[must_use]
    pub fn get(&self, i: usize) -> T {
        self.ring[((self.first + i as u64) % RING as u64) as usize]
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.len
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// An estimator of preload from a window of pump flow.
pub trait Estimator<T: Real> {
    /// Samples per window (less than [`RING`]).
    fn input_len(&self) -> usize;
    /// Columns of work of one estimate, in units of `resume`'s budget.
    fn columns(&self) -> usize {
        self.input_len()
    }
    /// Start an estimate of `window` (every sample finite).
    fn begin(&mut self);
    /// Continue it by at most `budget` columns (0 = finish): `Some(Some(v))` done, `Some(None)`
    /// failed (no estimate this beat), `None` not yet.
    fn resume(&mut self, window: Window<'_, T>, budget: usize) -> Option<Option<T>>;
}

/// The estimator of the measured loop: none.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoEstimator;

impl<T: Real> Estimator<T> for NoEstimator {
    fn input_len(&self) -> usize {
        0
    }
    fn begin(&mut self) {}
    fn resume(&mut self, _window: Window<'_, T>, _budget: usize) -> Option<Option<T>> {
        Some(None)
    }
}

/// What the caller may change between the estimator and the loop (the simulator's impairments
/// and its estimate log); the firmware uses `()`.
pub trait Hooks<T: Real> {
    /// A new estimate of the beat whose peak is sample `peak`: returns the value the loop is to
    /// see (the identity by default).
    fn estimate(&mut self, _peak: u64, v: T) -> T {
        v
    }

    /// [`Law::External`]'s command (rpm) from the held preload, the target (mmHg) and the speed
    /// in force (rpm); a non-finite command holds the speed.
    fn law_step(&mut self, _preload: T, _target: T, speed: T) -> T {
        speed
    }

    /// [`Law::External`] takes over, or recovers, at `speed` rpm with `preload` mmHg.
    fn law_reset(&mut self, _speed: T, _preload: T) {}
}

impl<T: Real> Hooks<T> for () {}

/// Settings of the loop besides the law and the supervisor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSettings<T: Real> {
    /// Sample rate, Hz.
    pub fs: T,
    /// rpm per unit of the law's output (1 = the law works in rpm).
    pub u_scale: T,
    pub feedback: Feedback,
    pub rate: UpdateRate,
    pub target_source: TargetSource,
    /// Input columns of the CNN per sample (0 = the whole estimate in the sample that confirms
    /// the peak). At least 12 otherwise, so an estimate ends before the next peak can come.
    pub cnn_columns_per_sample: usize,
}

impl<T: Real> LoopSettings<T> {
    pub fn validate(&self) -> Result<()> {
        if !(self.fs.is_finite() && self.fs > T::ZERO) {
            return Err(Error::Setting("fs"));
        }
        if !(self.u_scale.is_finite() && self.u_scale >= T::of(1e-3) && self.u_scale <= T::of(1e6))
        {
            return Err(Error::Setting("u_scale"));
        }
        if self.cnn_columns_per_sample != 0 && self.cnn_columns_per_sample < 12 {
            return Err(Error::Setting("cnn_columns_per_sample"));
        }
        Ok(())
    }
}

/// An estimate in progress.
#[derive(Debug, Clone, Copy)]
struct Job {
    peak: u64,
    noisy: bool,
    suction: bool,
}

/// The loop's whole state.
#[derive(Debug, Clone)]
pub struct Loop<T: Real, E: Estimator<T>> {
    pub law: Law<T>,
    pub est: E,
    s: LoopSettings<T>,
    detector: PeakDetector<T>,
    ring: [T; RING],
    scratch: [T; RING],
    n: u64,
    q_prev: T,
    beat_max_drop: T,
    last_peak: Option<u64>,
    held: T,
    fresh: bool,
    target: T,
    speed: T,
    /// The law's last command (rpm), held between its updates while the slew limit moves the
    /// applied speed toward it; NaN before the first update and after a fallback.
    command: T,
    started: bool,
    pub supervisor: Supervisor<T>,
    recent: [T; 5],
    n_recent: usize,
    last_value: Option<u64>,
    value_interval: T,
    job: Option<Job>,
    /// Estimates made so far.
    pub estimates: u64,
    /// The latest estimate the loop saw (NaN before the first).
    pub last_estimate: T,
}

impl<T: Real, E: Estimator<T>> Loop<T, E> {
    pub fn new(
        law: Law<T>,
        est: E,
        s: LoopSettings<T>,
        supervisor: SupervisorSettings<T>,
    ) -> Result<Self> {
        s.validate()?;
        if s.feedback == Feedback::Estimated && est.input_len() >= RING {
            return Err(Error::WindowTooLong);
        }
        Ok(Loop {
            law,
            est,
            detector: PeakDetector::new(s.fs),
            ring: [T::NAN; RING],
            scratch: [T::ZERO; RING],
            n: 0,
            q_prev: T::NAN,
            beat_max_drop: T::ZERO,
            last_peak: None,
            held: T::NAN,
            fresh: false,
            target: T::NAN,
            speed: T::NAN,
            command: T::NAN,
            started: false,
            supervisor: Supervisor::new(supervisor)?,
            recent: [T::NAN; 5],
            n_recent: 0,
            last_value: None,
            value_interval: T::ONE,
            job: None,
            estimates: 0,
            last_estimate: T::NAN,
            s,
        })
    }

    #[must_use]
    pub fn settings(&self) -> &LoopSettings<T> {
        &self.s
    }

    /// Samples observed so far.
    #[must_use]
    pub fn samples(&self) -> u64 {
        self.n
    }

    #[must_use]
    pub fn started(&self) -> bool {
        self.started
    }

    /// The preload value the law currently sees (held between beats), mmHg.
    #[must_use]
    pub fn held_preload(&self) -> T {
        self.held
    }

    /// The target preload in force, mmHg (NaN before `start`).
    #[must_use]
    pub fn target(&self) -> T {
        self.target
    }

    /// The last speed command, rpm (NaN before `start`).
    #[must_use]
    pub fn speed(&self) -> T {
        self.speed
    }

    #[must_use]
    pub fn mode(&self) -> Mode {
        self.supervisor.mode
    }

    /// Index of the latest sample.
    fn now(&self) -> u64 {
        self.n.saturating_sub(1)
    }

    /// A new feedback value (one per beat), at the latest sample.
    /// Restart the law from (u0, y0), or an external one from (speed, preload).
    fn reset_law<H: Hooks<T>>(&mut self, u0: T, y0: T, hooks: &mut H) {
        if matches!(self.law, Law::External) {
            hooks.law_reset(u0 * self.s.u_scale, -y0);
        } else {
            self.law.reset(u0, y0);
        }
    }

    fn feedback_value<H: Hooks<T>>(&mut self, v: T, hooks: &mut H) {
        let now = self.now();
        if let Some(last) = self.last_value {
            let iv = T::of_u64(now.saturating_sub(last)) / self.s.fs;
            // The beat interval the "no value for more than N beats" check scales: an exponential
            // average (weight 0.2) of intervals between feedback values, ignoring those outside
            // 0.2-3 s (heart rates 20-300 /min) [ASSUMED; docs/model.md, supervisor].
            if iv > T::of(0.2) && iv < T::of(3.0) {
                self.value_interval = T::of(0.8) * self.value_interval + T::of(0.2) * iv;
            }
        }
        self.last_value = Some(now);
        if self.started {
            if let Some(cause) = self.supervisor.check_value(v) {
                self.supervisor.fail(cause);
                return;
            }
            if self.supervisor.valid() {
                // Recovery: the law restarts from the applied speed and this value.
                self.reset_law(self.speed / self.s.u_scale, -v, hooks);
            }
        }
        if v.is_finite() {
            self.held = v;
            self.fresh = true;
            if !self.started {
                self.recent[self.n_recent % 5] = v;
                self.n_recent = self.n_recent.saturating_add(1);
            }
        }
    }

    /// Robust noise SD (L/min) of the flow samples after the previous detected peak up to `peak`
    /// (0 when there are fewer than 20 or any is not finite).
    fn beat_noise(&mut self, peak: u64) -> T {
        let Some(prev) = self.last_peak else {
            return T::ZERO;
        };
        let n = peak.saturating_sub(prev);
        if n < 20 || self.n.saturating_sub(prev) > RING as u64 {
            return T::ZERO;
        }
        let ring = &self.ring;
        let at = |k: usize| ring[((prev + 1 + k as u64) % RING as u64) as usize];
        let len = n as usize;
        if !(0..len).all(|k| at(k).is_finite()) {
            return T::ZERO;
        }
        flow_noise_sd(len, at, &mut self.scratch)
    }

    /// The window ending at `peak`, if the ring still holds it (for `delay` more samples) and
    /// every sample is finite.
    fn window_at(&self, peak: u64, delay: u64) -> Option<Window<'_, T>> {
        let l = self.est.input_len() as u64;
        if l == 0 || peak + 1 < l || self.n.saturating_sub(peak) + delay > (RING as u64) - l {
            return None;
        }
        let w = Window {
            ring: &self.ring,
            first: peak + 1 - l,
            len: l as usize,
        };
        if (0..w.len).all(|k| w.get(k).is_finite()) {
            Some(w)
        } else {
            None
        }
    }

    /// Observe one pump-flow sample (L/min). `onset`: the measured loop's value (LVEDP, mmHg) of an
    /// activation onset since the last sample (ignored by the estimated loop).
    pub fn observe<H: Hooks<T>>(&mut self, q: T, onset: Option<T>, hooks: &mut H) {
        self.supervisor.clear_events();
        let estimated = self.s.feedback == Feedback::Estimated;
        if self.started && estimated {
            // A lost or frozen flow sample is seen at once (the sensorless loop's only input).
            if let Some(cause) = self.supervisor.check_flow(q, T::ONE / self.s.fs) {
                self.supervisor.fail(cause);
            }
        }
        let q = if estimated {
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
        if let (Some(v), Feedback::Measured) = (onset, self.s.feedback) {
            self.feedback_value(v, hooks);
        }
        if let Some(job) = self.job {
            if peak.is_some() {
                // A new peak before the last estimate ended (only with a tiny budget): finish it.
                self.run_job(job, 0, hooks);
            } else {
                self.run_job(job, self.s.cnn_columns_per_sample, hooks);
            }
        }
        if let Some(p) = peak {
            self.on_peak(p, hooks);
        }
    }

    fn on_peak<H: Hooks<T>>(&mut self, p: u64, hooks: &mut H) {
        let budget = self.s.cnn_columns_per_sample;
        // Samples after this one the estimate still needs the window for.
        let delay = if budget == 0 {
            0
        } else {
            self.est.columns().div_ceil(budget) as u64
        };
        let has_window =
            self.s.feedback == Feedback::Estimated && self.window_at(p, delay).is_some();
        // Flow noise over the last beat (and, in the sensorless loop, over the CNN window): above
        // max_flow_noise neither the estimate nor the slope-based suction test is trusted.
        let limit = self.supervisor.s.max_flow_noise;
        let noisy = limit > T::ZERO
            && (self.beat_noise(p) > limit || (has_window && self.window_noise(p) > limit));
        self.last_peak = Some(p);
        // After the beat's value, so that a suction beat never counts towards the recovery.
        let slope = self.supervisor.s.suction_slope;
        let suction =
            self.started && !noisy && slope > T::ZERO && self.beat_max_drop * self.s.fs > slope;
        self.beat_max_drop = T::ZERO;
        let job = Job {
            peak: p,
            noisy,
            suction,
        };
        if has_window {
            self.est.begin();
            self.run_job(job, budget, hooks);
        } else {
            self.end_beat(job, None, hooks);
        }
    }

    fn window_noise(&mut self, p: u64) -> T {
        let l = self.est.input_len() as u64;
        let first = p + 1 - l;
        let ring = &self.ring;
        let at = |k: usize| ring[((first + k as u64) % RING as u64) as usize];
        flow_noise_sd(l as usize, at, &mut self.scratch)
    }

    fn run_job<H: Hooks<T>>(&mut self, job: Job, budget: usize, hooks: &mut H) {
        let l = self.est.input_len();
        let w = Window {
            ring: &self.ring,
            first: job.peak + 1 - l as u64,
            len: l,
        };
        match self.est.resume(w, budget) {
            None => self.job = Some(job),
            Some(v) => {
                self.job = None;
                self.end_beat(job, v, hooks);
            }
        }
    }

    /// The beat's value (if an estimate), then its suction test.
    fn end_beat<H: Hooks<T>>(&mut self, job: Job, est: Option<T>, hooks: &mut H) {
        if let Some(e) = est {
            let v = hooks.estimate(job.peak, e);
            self.estimates += 1;
            self.last_estimate = v;
            if self.started && job.noisy {
                // The CNN saw noisier flow than it can read: this beat's value is not used.
                self.last_value = Some(self.now());
                self.supervisor.fail(Cause::FlowNoisy);
            } else {
                self.feedback_value(v, hooks);
            }
        }
        if job.suction {
            self.supervisor.suction(self.speed);
        }
    }

    /// The controller takes over with `speed` (rpm) in force, the target preload (mmHg) and an
    /// optional target band (mmHg) for a target of its own.
    pub fn start<H: Hooks<T>>(&mut self, speed: T, target: T, band: Option<(T, T)>, hooks: &mut H) {
        let own = self.recent.iter().fold(-T::ZERO, |a, &b| a + b) / T::of(5.0);
        self.target = match self.s.target_source {
            TargetSource::Feedback if self.n_recent >= 5 && own.is_finite() => {
                band.map_or(own, |(lo, hi)| own.clamp(lo, hi))
            }
            _ => target,
        };
        self.speed = speed;
        self.command = T::NAN;
        self.started = true;
        if !self.held.is_finite() {
            self.held = target;
        }
        self.reset_law(speed / self.s.u_scale, -self.held, hooks);
        self.supervisor.fallback_speed = speed;
        self.fresh = false;
    }

    /// The speed command (rpm) for the next sample interval; `applied` is the speed applied over
    /// the last one.
    pub fn update<H: Hooks<T>>(&mut self, applied: T, hooks: &mut H) -> T {
        let since = self
            .last_value
            .map(|v| T::of_u64(self.now().saturating_sub(v)) / self.s.fs);
        let missing = self.supervisor.s.max_missing_beats * self.value_interval;
        if self.supervisor.mode == Mode::Control && since.is_none_or(|s| s > missing) {
            self.supervisor.fail(Cause::NoPeak);
        }
        let run = match self.s.rate {
            UpdateRate::PerSample => true,
            UpdateRate::PerBeat => self.fresh,
        };
        let mut cmd = if self.command.is_finite() {
            self.command
        } else {
            self.speed
        };
        if self.supervisor.mode == Mode::Fallback {
            cmd = T::NAN;
            self.command = T::NAN;
        } else if run && self.held.is_finite() {
            let hold = self.speed / self.s.u_scale;
            let u = if matches!(self.law, Law::External) {
                let u = hooks.law_step(self.held, self.target, hold);
                if u.is_finite() {
                    u
                } else {
                    hold
                }
            } else {
                self.law.step(-self.held, -self.target, hold)
            };
            cmd = self.s.u_scale * u;
            self.command = cmd;
        }
        self.fresh = false;
        let u = self.supervisor.apply(cmd, applied, T::ONE / self.s.fs);
        if self.supervisor.mode == Mode::Control {
            self.law.override_last_output(u / self.s.u_scale);
        }
        self.speed = u;
        u
    }
}
