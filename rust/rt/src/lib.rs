//! lvadcore-rt: the real-time path of lvadcore's preload controller, for a pump's embedded
//! controller and for the simulator, which runs this same code.
//!
//! `#![no_std]`, no `alloc`, fixed-size state, no panics on any input path (errors are
//! [`Error`] codes), generic over the float type ([`Real`]: `f32` on a microcontroller, `f64` in
//! the simulator). One sample at the 200 Hz clock: pump flow (L/min) -> supervisor flow checks and
//! spike rejection -> ring buffer ([`RING`] samples) and causal [`PeakDetector`] -> at a peak, the
//! CNN ([`cnn`]) on the 600 samples ending there -> supervisor value checks -> law ([`Law`]:
//! FFDL-MFAC, CFDL-MFAC, PI or constant) -> supervisor limits (1800-4000 rpm, slew) -> speed
//! command (rpm). [`Runtime`] is that loop for firmware (f32, `&'static` weights); `ffi` (in
//! the `lvadcore-rt-ffi` static library) is its C ABI. docs/embedded.md is the firmware guide.
#![no_std]

pub mod cnn;
pub mod controller;
pub mod detector;
pub mod error;
pub mod ffi;
pub mod laws;
pub mod real;
pub mod runtime;
pub mod supervisor;

pub use controller::{
    Estimator, Feedback, Hooks, Loop, LoopSettings, TargetSource, UpdateRate, Window, RING,
};
pub use detector::PeakDetector;
pub use error::{Error, Result};
pub use laws::{CfdlMfac, CfdlSettings, FfdlMfac, FfdlSettings, Law, Pi, MAX_ORDER};
pub use real::Real;
pub use runtime::{CnnEstimator, Runtime};
pub use supervisor::{Cause, Mode, ModeChange, Supervisor, SupervisorSettings};
