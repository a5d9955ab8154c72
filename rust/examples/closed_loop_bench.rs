//! Times the 120 s closed loop of `benchmarks/closed_loop.py` without Python: the paper's protocol
//! for the default patient with falling SVR at 70 s, FFDL-MFAC fed by the shipped CNN (per sample),
//! by the measured preload, and constant speed, the tuned speed computed once beforehand.
//! `cargo run --release --example closed_loop_bench [-- REPS]` (from the repository root).
#![allow(clippy::print_stdout)]

use lvadcore::closed_loop::{ControllerSpec, Feedback, LawSpec, TargetSource, UpdateRate};
use lvadcore::cnn::Cnn;
use lvadcore::mfac::FfdlSettings;
use lvadcore::params::Preset;
use lvadcore::protocol::{run_protocol, tune_speed, Protocol};
use lvadcore::schedule::{Profile, Schedule, Target};
use lvadcore::sim::SimConfig;
use lvadcore::supervisor::{Impairments, SupervisorSettings};
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(7);
    let p = Preset::Default.params();
    let cfg = SimConfig::default();
    let proto = Protocol::default();
    let mut sched = Schedule::new();
    // Falling SVR (Table II): r_sa to 70 % at 70 s.
    sched
        .add_change("r_sa", 70.0, Target::Factor(0.7), Profile::Step)
        .expect("valid change");
    let tuning = tune_speed(&p, &sched, &cfg, &proto).expect("tuning runs");
    let model = Arc::new(
        Cnn::load(std::path::Path::new(
            "python/lvadcore/data/default_cnn.safetensors",
        ))
        .expect("the shipped model (run from the repository root)"),
    );
    let cases = [
        (
            "FFDL-MFAC, CNN feedback",
            Feedback::Cnn(model),
            LawSpec::Ffdl(FfdlSettings::default()),
        ),
        (
            "FFDL-MFAC, measured feedback",
            Feedback::Measured,
            LawSpec::Ffdl(FfdlSettings::default()),
        ),
        ("constant speed", Feedback::Measured, LawSpec::Constant),
    ];
    for (name, feedback, law) in cases {
        let spec = ControllerSpec {
            law,
            feedback,
            rate: UpdateRate::PerSample,
            supervisor: SupervisorSettings::default(),
            impairments: Impairments::default(),
            target: TargetSource::Feedback,
            u_scale: lvadcore::closed_loop::DEFAULT_U_SCALE,
            precision: lvadcore::closed_loop::Precision::F64,
            cnn_columns_per_sample: 0,
        };
        let mut times = Vec::with_capacity(reps);
        for _ in 0..reps {
            let mut c = spec.build(cfg.fs).expect("valid controller");
            let t0 = Instant::now();
            let out =
                run_protocol(&p, &sched, &cfg, &proto, &mut c, Some(tuning.clone())).expect("run");
            times.push(t0.elapsed().as_secs_f64());
            std::hint::black_box(&out);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{name:30} min {:6.1} ms  median {:6.1} ms",
            times[0] * 1e3,
            times[reps / 2] * 1e3
        );
    }
}
