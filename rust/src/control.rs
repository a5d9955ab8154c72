//! The controller slot of the protocol: anything that sets pump speed from what the loop observes.
//! Concrete controllers (FFDL-MFAC, CFDL-MFAC, PI) implement [`Controller`]; [`ConstantSpeed`] holds
//! the speed that was in force when it took over.

use crate::sim::SampleObs;

/// A speed controller, called at the 200 Hz sample clock once the protocol hands over.
pub trait Controller: Send {
    /// Called at every sample from t = 0, before `update` (estimators warm up here).
    fn observe(&mut self, _obs: &SampleObs<'_>) {}
    /// The controller takes over at `t` with `speed` (rpm) in force and the protocol's target
    /// preload (mmHg).
    fn start(&mut self, t: f64, speed: f64, target_preload: f64);
    /// Commanded speed (rpm) for the next sample interval, before the loop's limits are applied.
    /// `applied` is the speed actually applied over the previous interval (after limiting).
    fn update(&mut self, obs: &SampleObs<'_>, applied: f64) -> f64;
    /// Short name for results and logs.
    fn name(&self) -> &'static str;
}

/// Keeps the speed in force at hand-over (the paper's constant-speed comparison).
#[derive(Debug, Clone, Copy, Default)]
pub struct ConstantSpeed {
    speed: f64,
}

impl Controller for ConstantSpeed {
    fn start(&mut self, _t: f64, speed: f64, _target_preload: f64) {
        self.speed = speed;
    }

    fn update(&mut self, _obs: &SampleObs<'_>, _applied: f64) -> f64 {
        self.speed
    }

    fn name(&self) -> &'static str {
        "constant"
    }
}
