//! Safety supervisor between the estimator/controller and the pump (the rules are documented once,
//! in the simulator's `supervisor.rs` module docs; this is their only implementation).
//!
//! Checks: the feedback value (non-finite, outside `[valid_lo, valid_hi]`, stuck for `stuck_beats`
//! beats), the pump-flow sample (lost, frozen for `flow_stuck_s`), a spike rejection, and the
//! suction response. Mode: any failed check -> FALLBACK at once; back to CONTROL after
//! `recover_beats` (`suction_recover_beats` after suction) consecutive valid beats. Output: absolute
//! limits [`SPEED_MIN_RPM`, `SPEED_MAX_RPM`], then the slew limit.
//!
//! Mode changes are queued (at most [`MAX_EVENTS`] per sample, more than any sample can make) for
//! the caller to log with its own clock: the runtime keeps no log.

use crate::error::{Error, Result};
use crate::real::Real;

/// The pump's speed range, rpm (HeartWare HVAD).
pub const SPEED_MIN_RPM: f64 = 1800.0;
pub const SPEED_MAX_RPM: f64 = 4000.0;

/// Default `spike_lpm` [ASSUMED; docs/reliability.md]: 1.3x the largest sample-to-sample change of
/// clean simulated flow at 200 Hz (3.0 L/min, in suction), below the 5 L/min spikes of the campaign.
pub const DEFAULT_SPIKE_LPM: f64 = 4.0;
/// Default `max_flow_noise` [ASSUMED; docs/reliability.md]: 4x the largest robust noise SD of clean
/// simulated flow over a CNN window (0.007 L/min).
pub const DEFAULT_MAX_FLOW_NOISE: f64 = 0.03;
/// Default `suction_slope` [ASSUMED; docs/reliability.md]: 1 L/min per 5 ms sample. On clean
/// simulated closed-loop runs it flags 91 % of the beats with preload < 0 mmHg and 0.06 % of those
/// with preload >= 2 mmHg (the abrupt flow drop when the suction resistance engages; only drops are
/// tested, so a positive step of the signal is not read as suction;
/// `scripts/supervisor_thresholds.py`).
pub const DEFAULT_SUCTION_SLOPE: f64 = 200.0;
/// Default `suction_drop_rpm` [ASSUMED; docs/model.md]: two slew-limited seconds of speed change.
pub const DEFAULT_SUCTION_DROP_RPM: f64 = 200.0;
/// Default `suction_recover_beats` [ASSUMED; docs/model.md]: about 25 s at 72 /min, so that a loop
/// that drove into suction does not at once drive back into it.
pub const DEFAULT_SUCTION_RECOVER_BEATS: u32 = 30;

/// Most mode changes one sample can queue (a recovery, then a fallback, with room to spare).
pub const MAX_EVENTS: usize = 4;

/// Supervisor settings (units: mmHg, s, L/min, rpm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorSettings<T: Real> {
    pub enabled: bool,
    pub slew_rpm_s: T,
    pub valid_lo: T,
    pub valid_hi: T,
    pub stuck_beats: u32,
    pub max_missing_beats: T,
    pub recover_beats: u32,
    pub flow_stuck_s: T,
    pub spike_lpm: T,
    pub max_flow_noise: T,
    pub suction_slope: T,
    pub suction_recover_beats: u32,
    pub suction_drop_rpm: T,
}

impl<T: Real> Default for SupervisorSettings<T> {
    fn default() -> Self {
        SupervisorSettings {
            enabled: true,
            slew_rpm_s: T::of(100.0),
            valid_lo: T::of(-5.0),
            valid_hi: T::of(45.0),
            stuck_beats: 5,
            max_missing_beats: T::of(2.0),
            recover_beats: 5,
            flow_stuck_s: T::of(0.25),
            spike_lpm: T::of(DEFAULT_SPIKE_LPM),
            max_flow_noise: T::of(DEFAULT_MAX_FLOW_NOISE),
            suction_slope: T::of(DEFAULT_SUCTION_SLOPE),
            suction_recover_beats: DEFAULT_SUCTION_RECOVER_BEATS,
            suction_drop_rpm: T::of(DEFAULT_SUCTION_DROP_RPM),
        }
    }
}

fn within<T: Real>(field: &'static str, v: T, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= T::of(lo) && v <= T::of(hi) {
        Ok(())
    } else {
        Err(Error::Setting(field))
    }
}

impl<T: Real> SupervisorSettings<T> {
    /// The ranges of the simulator's `SupervisorSettings::validate` (which words the messages).
    pub fn validate(&self) -> Result<()> {
        if !(self.slew_rpm_s.is_finite() && self.slew_rpm_s > T::ZERO) {
            return Err(Error::Setting("slew_rpm_s"));
        }
        if !(self.valid_lo.is_finite()
            && self.valid_hi.is_finite()
            && self.valid_lo < self.valid_hi)
        {
            return Err(Error::Setting("valid_lo"));
        }
        if self.stuck_beats < 2 {
            return Err(Error::Setting("stuck_beats"));
        }
        if !(self.max_missing_beats.is_finite() && self.max_missing_beats >= T::ONE) {
            return Err(Error::Setting("max_missing_beats"));
        }
        if self.recover_beats < 1 {
            return Err(Error::Setting("recover_beats"));
        }
        within("flow_stuck_s", self.flow_stuck_s, 0.01, 10.0)?;
        within("spike_lpm", self.spike_lpm, 0.0, 50.0)?;
        within("max_flow_noise", self.max_flow_noise, 0.0, 10.0)?;
        within("suction_slope", self.suction_slope, 0.0, 1e5)?;
        within("suction_drop_rpm", self.suction_drop_rpm, 0.0, 2200.0)?;
        if self.suction_recover_beats < 1 {
            return Err(Error::Setting("suction_recover_beats"));
        }
        Ok(())
    }
}

/// Operating mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Control,
    Fallback,
}

/// Why the mode changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cause {
    NonFinite,
    OutOfRange,
    Stuck,
    NoPeak,
    FlowLost,
    FlowStuck,
    FlowNoisy,
    Suction,
    Recovered,
}

impl Cause {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Cause::NonFinite => "non-finite estimate",
            Cause::OutOfRange => "estimate outside the training range",
            Cause::Stuck => "estimate stuck",
            Cause::NoPeak => "no pump-flow peak",
            Cause::FlowLost => "pump-flow sample lost",
            Cause::FlowStuck => "pump-flow signal stuck",
            Cause::FlowNoisy => "pump-flow noise above max_flow_noise",
            Cause::Suction => "suction detected in the pump flow",
            Cause::Recovered => "recovered",
        }
    }

    /// Every cause, in code order.
    pub const ALL: [Cause; 9] = [
        Cause::Recovered,
        Cause::NonFinite,
        Cause::OutOfRange,
        Cause::Stuck,
        Cause::NoPeak,
        Cause::FlowLost,
        Cause::FlowStuck,
        Cause::FlowNoisy,
        Cause::Suction,
    ];

    /// Stable numeric code (array outputs, the C ABI's `last_cause`).
    #[must_use]
    pub fn code(self) -> u8 {
        match self {
            Cause::Recovered => 0,
            Cause::NonFinite => 1,
            Cause::OutOfRange => 2,
            Cause::Stuck => 3,
            Cause::NoPeak => 4,
            Cause::FlowLost => 5,
            Cause::FlowStuck => 6,
            Cause::FlowNoisy => 7,
            Cause::Suction => 8,
        }
    }
}

/// A mode change; the caller adds the time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModeChange {
    pub mode: Mode,
    pub cause: Cause,
}

/// The supervisor's state.
#[derive(Debug, Clone)]
pub struct Supervisor<T: Real> {
    pub s: SupervisorSettings<T>,
    pub mode: Mode,
    pub fallback_speed: T,
    /// The suction response's lowered fallback speed (NaN = none); cleared on recovery.
    suction_speed: T,
    last_value: T,
    same_count: u32,
    valid_streak: u32,
    flow_last: T,
    flow_same_s: T,
    spike_ref: T,
    spike_held: bool,
    recover_needed: u32,
    events: [ModeChange; MAX_EVENTS],
    n_events: usize,
    /// Mode changes made so far (queued or not).
    pub changes: u64,
    /// The last mode change.
    pub last_change: Option<ModeChange>,
    /// Commands changed by the absolute or slew limits.
    pub limited: u64,
    /// Pump-flow samples replaced by the spike rejection.
    pub spikes_rejected: u64,
}

impl<T: Real> Supervisor<T> {
    pub fn new(s: SupervisorSettings<T>) -> Result<Self> {
        s.validate()?;
        let none = ModeChange {
            mode: Mode::Control,
            cause: Cause::Recovered,
        };
        Ok(Supervisor {
            s,
            mode: Mode::Control,
            fallback_speed: T::NAN,
            suction_speed: T::NAN,
            last_value: T::NAN,
            same_count: 0,
            valid_streak: 0,
            flow_last: T::NAN,
            flow_same_s: T::ZERO,
            spike_ref: T::NAN,
            spike_held: false,
            recover_needed: s.recover_beats,
            events: [none; MAX_EVENTS],
            n_events: 0,
            changes: 0,
            last_change: None,
            limited: 0,
            spikes_rejected: 0,
        })
    }

    /// The mode changes queued since the last `clear_events`.
    #[must_use]
    pub fn events(&self) -> &[ModeChange] {
        &self.events[..self.n_events]
    }

    pub fn clear_events(&mut self) {
        self.n_events = 0;
    }

    fn log(&mut self, c: ModeChange) {
        if let Some(slot) = self.events.get_mut(self.n_events) {
            *slot = c;
            self.n_events += 1;
        }
        self.changes += 1;
        self.last_change = Some(c);
    }

    /// Check one new feedback value (once per beat); returns the failed check, if any.
    pub fn check_value(&mut self, v: T) -> Option<Cause> {
        let cause = if !v.is_finite() {
            Some(Cause::NonFinite)
        } else if v < self.s.valid_lo || v > self.s.valid_hi {
            Some(Cause::OutOfRange)
        } else {
            if (v - self.last_value).abs() <= T::of(1e-9) {
                self.same_count = self.same_count.saturating_add(1);
            } else {
                self.same_count = 1;
            }
            if self.same_count >= self.s.stuck_beats {
                Some(Cause::Stuck)
            } else {
                None
            }
        };
        self.last_value = v;
        cause
    }

    /// Check one pump-flow sample (every `dt` s); returns the failed check, if any.
    pub fn check_flow(&mut self, q: T, dt: T) -> Option<Cause> {
        if !q.is_finite() {
            return Some(Cause::FlowLost);
        }
        if (q - self.flow_last).abs() <= T::of(1e-9) {
            // Saturates far above any flow_stuck_s (10 s at most), so it never loses precision.
            if self.flow_same_s < T::of(1e3) {
                self.flow_same_s += dt;
            }
        } else {
            self.flow_same_s = T::ZERO;
        }
        self.flow_last = q;
        // The run of equal samples spans flow_same_s seconds after its first sample.
        if self.flow_same_s + T::of(1e-9) >= self.s.flow_stuck_s {
            Some(Cause::FlowStuck)
        } else {
            None
        }
    }

    /// The pump-flow sample the estimator and peak detector get: `q` with an isolated spike
    /// replaced by the last accepted sample. Non-finite samples pass unchanged (they are the
    /// lost-sample check's) and do not move the reference.
    pub fn reject_spike(&mut self, q: T) -> T {
        if !(self.s.enabled && self.s.spike_lpm > T::ZERO && q.is_finite()) {
            return q;
        }
        if self.spike_ref.is_finite()
            && !self.spike_held
            && (q - self.spike_ref).abs() > self.s.spike_lpm
        {
            self.spike_held = true;
            self.spikes_rejected += 1;
            return self.spike_ref;
        }
        self.spike_held = false;
        self.spike_ref = q;
        q
    }

    /// A suction beat with `applied` rpm: fallback (`fail`), and the fallback speed lowered by
    /// `suction_drop_rpm` below the lower of the one in force and `applied`.
    pub fn suction(&mut self, applied: T) {
        if !self.s.enabled {
            return;
        }
        let in_force = if self.suction_speed.is_finite() {
            self.suction_speed
        } else {
            self.fallback_speed
        };
        let from = in_force.min(applied); // minNum ignores a NaN operand
        if from.is_finite() {
            self.suction_speed = (from - self.s.suction_drop_rpm).max(T::of(SPEED_MIN_RPM));
        }
        self.fail(Cause::Suction);
    }

    /// Enter fallback (if enabled and not already there).
    pub fn fail(&mut self, cause: Cause) {
        self.valid_streak = 0;
        let need = if cause == Cause::Suction {
            self.s.suction_recover_beats
        } else {
            self.s.recover_beats
        };
        self.recover_needed = if self.mode == Mode::Control {
            need
        } else {
            self.recover_needed.max(need)
        };
        if matches!(cause, Cause::FlowLost | Cause::FlowStuck | Cause::FlowNoisy) {
            // The suction response reads the flow; with the flow found unreliable it is withdrawn
            // and the fallback is the tuned speed.
            self.suction_speed = T::NAN;
        }
        if self.s.enabled && self.mode == Mode::Control {
            self.mode = Mode::Fallback;
            self.log(ModeChange {
                mode: Mode::Fallback,
                cause,
            });
        }
    }

    /// A valid beat; returns true when this completes the recovery.
    pub fn valid(&mut self) -> bool {
        self.valid_streak = self.valid_streak.saturating_add(1);
        if self.mode == Mode::Fallback && self.valid_streak >= self.recover_needed {
            self.mode = Mode::Control;
            self.suction_speed = T::NAN;
            self.log(ModeChange {
                mode: Mode::Control,
                cause: Cause::Recovered,
            });
            return true;
        }
        false
    }

    /// The speed to apply for the next interval of `dt` s, given the law's command and the speed
    /// applied over the last interval.
    pub fn apply(&mut self, cmd: T, applied: T, dt: T) -> T {
        let want = match self.mode {
            Mode::Control if cmd.is_finite() => cmd,
            _ if self.suction_speed.is_finite() => self.suction_speed,
            _ if self.fallback_speed.is_finite() => self.fallback_speed,
            _ => applied,
        };
        let mut u = want.clamp(T::of(SPEED_MIN_RPM), T::of(SPEED_MAX_RPM));
        if self.s.enabled && applied.is_finite() {
            let step = self.s.slew_rpm_s * dt;
            u = u.clamp(applied - step, applied + step);
        }
        if (u - cmd).abs() > T::of(1e-9) {
            self.limited += 1;
        }
        u
    }
}

/// Robust white-noise SD of a sampled signal `x(0..n)`: the median absolute second difference
/// divided by its value for unit white noise, 0.6745 * sqrt(6). Smooth waveforms have nearly zero
/// second differences on most samples, so the median ignores their few sharp features (upstroke,
/// notch) and measures the noise floor. `scratch` must hold `n - 2` values (else 0 is returned).
pub fn flow_noise_sd<T: Real>(n: usize, x: impl Fn(usize) -> T, scratch: &mut [T]) -> T {
    if n < 3 || scratch.len() < n - 2 {
        return T::ZERO;
    }
    let m = n - 2;
    for (k, d) in scratch[..m].iter_mut().enumerate() {
        *d = (x(k + 2) - T::of(2.0) * x(k + 1) + x(k)).abs();
    }
    let mid = m / 2;
    let (_, v, _) = scratch[..m].select_nth_unstable_by(mid, T::total_cmp);
    *v / T::of(0.674_489_750_196_081_7 * 2.449_489_742_783_178)
}
