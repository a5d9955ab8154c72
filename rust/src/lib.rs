//! lvadcore: a fixed-step simulator of the cardiovascular system with an implanted HeartWare HVAD,
//! for research on physiological LVAD control (Fetanat et al. 2021 and the Lim et al. 2010 model).
//!
//! Data flow: [`params`] (named patient parameters) -> [`cvs`] + [`pump`] (right-hand side) ->
//! [`integrator`] (fixed-step RK4) driven by [`sim`] (200 Hz sampling, [`schedule`] scenarios,
//! speed from a [`sim::SpeedSource`]) -> [`beats`] (per-beat preload = LVEDP and haemodynamics).
//!
//! Units throughout the core: pressure mmHg, volume mL, flow mL/s (reported in L/min), time s,
//! speed rpm. Nothing here depends on Python; the bindings live in `py.rs` behind the `python`
//! feature.

pub mod batch;
pub mod beats;
pub mod closed_loop;
pub mod cnn;
pub mod control;
pub mod cvs;
pub mod error;
pub mod firmware;
pub mod integrator;
pub mod mfac;
pub mod params;
pub mod protocol;
pub mod pump;
pub mod schedule;
pub mod sim;
pub mod supervisor;

#[cfg(feature = "python")]
mod py;

pub use error::{Error, Result};
pub use params::{Params, Preset};
