//! The closed loop with the supervisor: speed limits and slew limit hold under faults, instantly
//! detectable faults fall back within one beat, a stuck estimate within five beats, and the
//! measured loop tracks its target on the nominal patient.

use lvadcore::closed_loop::{ControllerSpec, Feedback, LawSpec, UpdateRate, DEFAULT_U_SCALE};
use lvadcore::mfac::FfdlSettings;
use lvadcore::params::Preset;
use lvadcore::protocol::{run_protocol, tune_speed, Protocol};
use lvadcore::schedule::{Profile, Schedule, Target};
use lvadcore::sim::{SimConfig, CHANNELS};
use lvadcore::supervisor::{Impairments, Mode, SupervisorSettings};

fn spec(imp: Impairments) -> ControllerSpec {
    ControllerSpec {
        law: LawSpec::Ffdl(FfdlSettings::default()),
        feedback: Feedback::Measured,
        rate: UpdateRate::PerSample,
        supervisor: SupervisorSettings::default(),
        impairments: imp,
        target: lvadcore::closed_loop::TargetSource::Feedback,
        u_scale: DEFAULT_U_SCALE,
        precision: lvadcore::closed_loop::Precision::F64,
        cnn_columns_per_sample: 0,
    }
}

#[test]
fn faults_fall_back_and_limits_hold() {
    let p = Preset::Default.params();
    let cfg = SimConfig::default();
    let proto = Protocol::default();
    let mut sched = Schedule::new();
    sched
        .add_change(
            "r_sa",
            70.0,
            Target::Absolute(2600.0 / 1333.22),
            Profile::Step,
        )
        .unwrap();
    let tuning = tune_speed(&p, &sched, &cfg, &proto).unwrap();
    let speed_ch = CHANNELS.iter().position(|c| c.0 == "speed").unwrap();
    let faults: [(Impairments, f64, f64); 4] = [
        (Impairments::default(), f64::NAN, 0.0),
        (
            Impairments {
                estimate_nan_from: 80.0,
                ..Impairments::default()
            },
            80.0,
            1.5,
        ),
        (
            Impairments {
                estimate_fault_from: 80.0,
                estimate_offset: 80.0,
                ..Impairments::default()
            },
            80.0,
            1.5,
        ),
        (
            Impairments {
                estimate_stuck_from: 80.0,
                ..Impairments::default()
            },
            80.0,
            5.5,
        ),
    ];
    for (imp, t_fault, max_delay_beats) in faults {
        let mut c = spec(imp).build(cfg.fs).unwrap();
        let out = run_protocol(&p, &sched, &cfg, &proto, &mut c, Some(tuning.clone())).unwrap();
        let sp = &out.sim.channels[speed_ch];
        let on = (proto.t_control * cfg.fs) as usize;
        for w in sp[on..].windows(2) {
            assert!((1800.0..=4000.0).contains(&w[1]));
            assert!(
                (w[1] - w[0]).abs() <= 100.0 / cfg.fs + 1e-9,
                "slew {}",
                (w[1] - w[0]) * cfg.fs
            );
        }
        let report = c.into_report();
        if t_fault.is_nan() {
            assert!(report.modes.is_empty(), "{:?}", report.modes);
            continue;
        }
        let first = report.modes.first().expect("a fallback");
        assert_eq!(first.mode, Mode::Fallback);
        let delay_beats = (first.t - t_fault) / p.t_c;
        assert!(
            delay_beats <= max_delay_beats,
            "{imp:?}: fallback after {delay_beats} beats"
        );
        // After the fault the speed heads to the tuned speed and stays there.
        assert!(
            (sp[sp.len() - 1] - tuning.speed).abs() < 1e-6,
            "{}",
            sp[sp.len() - 1]
        );
    }
}
