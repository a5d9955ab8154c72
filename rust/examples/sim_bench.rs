//! Times a 120 s run of the default patient at 2600 rpm (the integrator alone, no Python):
//! `cargo run --release --example sim_bench [-- REPS [SCHEME [DT_MS]]]` (defaults: 7, the default
//! scheme and step). Prints the minimum and median wall time and the cost per integration step and
//! per right-hand-side evaluation.
#![allow(clippy::print_stdout)]

use lvadcore::integrator::Scheme;
use lvadcore::params::Preset;
use lvadcore::schedule::Schedule;
use lvadcore::sim::{simulate, SimConfig, SpeedProgram};
use std::time::Instant;

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(7);
    let p = Preset::Default.params();
    let mut cfg = SimConfig::default();
    if let Some(name) = std::env::args().nth(2) {
        cfg.scheme = Scheme::parse(&name).unwrap_or_else(|e| panic!("{e}"));
    }
    if let Some(ms) = std::env::args().nth(3).and_then(|a| a.parse::<f64>().ok()) {
        cfg.dt = ms * 1e-3;
    }
    let mut times = Vec::with_capacity(reps);
    let mut evals = 0;
    let mut steps = 0.0;
    for _ in 0..reps {
        let t0 = Instant::now();
        let out = simulate(
            &p,
            &Schedule::default(),
            &cfg,
            &mut SpeedProgram::constant(2600.0).expect("valid speed"),
        )
        .expect("simulation runs");
        times.push(t0.elapsed().as_secs_f64());
        evals = out.rhs_evals;
        steps = cfg.duration / out.h;
        std::hint::black_box(&out);
    }
    times.sort_by(f64::total_cmp);
    let (min, med) = (times[0], times[reps / 2]);
    println!(
        "120 s default @2600 rpm, {} h = {:.3} ms: min {:.1} ms, median {:.1} ms; {:.0} ns/step, {:.0} ns/rhs ({} rhs evals)",
        cfg.scheme.name(),
        cfg.duration / steps * 1e3,
        min * 1e3,
        med * 1e3,
        min / steps * 1e9,
        min / evals as f64 * 1e9,
        evals
    );
}
