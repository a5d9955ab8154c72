//! Property tests over random patients (every Table I parameter of the default preset times an
//! independent factor in [0.8, 1.2], as cohorts draw them) and random scenarios (parameter steps and
//! first-order changes, heart-rate changes, volume shifts, also out of the body): blood volume is
//! conserved, nothing is NaN, the valves pass flow one way only, and in closed-loop runs the speed
//! stays within 1800-4000 rpm from pump-on.

use lvadcore::closed_loop::{
    ControllerSpec, Feedback, LawSpec, TargetSource, UpdateRate, DEFAULT_U_SCALE,
};
use lvadcore::mfac::{CfdlSettings, FfdlSettings};
use lvadcore::params::{Params, Preset, PARAM_SPECS};
use lvadcore::protocol::{run_protocol, Protocol, Tuning};
use lvadcore::pump::{SPEED_MAX_RPM, SPEED_MIN_RPM};
use lvadcore::schedule::{Profile, Schedule, Target};
use lvadcore::sim::{simulate, SimConfig, SimOutput, SpeedProgram, CHANNELS};
use lvadcore::supervisor::{Impairments, SupervisorSettings};
use proptest::prelude::*;

/// Volume bookkeeping tolerance of the conservation tests (physiology.rs), mL.
const VOLUME_TOL: f64 = 1e-6;
/// Round-off allowed below zero in a valve flow, L/min.
const FLOW_TOL: f64 = 1e-9;

fn ch(name: &str) -> usize {
    CHANNELS.iter().position(|c| c.0 == name).unwrap()
}

fn table1_count() -> usize {
    PARAM_SPECS.iter().filter(|s| s.table1 > 0).count()
}

/// The default preset with each Table I parameter scaled by its factor (factors in Table I order).
fn patient(factors: &[f64]) -> Option<Params> {
    let mut p = Preset::Default.params();
    let mut order: Vec<usize> = (0..PARAM_SPECS.len())
        .filter(|&i| PARAM_SPECS[i].table1 > 0)
        .collect();
    order.sort_by_key(|&i| PARAM_SPECS[i].table1);
    for (&i, f) in order.iter().zip(factors) {
        *p.slot_mut(i)? *= f;
    }
    p.validate().ok().map(|()| p)
}

/// One scenario event, applied at `t0` s.
#[derive(Debug, Clone)]
enum Event {
    Resistance {
        name: &'static str,
        factor: f64,
        tau: f64,
    },
    HeartRate {
        factor: f64,
        tau: f64,
    },
    Shift {
        from: &'static str,
        to: &'static str,
        volume_ml: f64,
        tau: f64,
    },
}

fn event() -> impl Strategy<Value = Event> {
    let tau = prop_oneof![Just(0.0), 0.5..10.0f64];
    prop_oneof![
        (
            prop::sample::select(vec!["r_sa", "r_pa", "r_sv", "e_sa"]),
            0.4..2.0f64,
            tau.clone()
        )
            .prop_map(|(name, factor, tau)| Event::Resistance { name, factor, tau }),
        (0.75..1.33f64, tau).prop_map(|(factor, tau)| Event::HeartRate { factor, tau }),
        (
            prop::sample::select(vec![
                ("sv", "ra"),
                ("sa", "outside"),
                ("outside", "sv"),
                ("pu", "la")
            ]),
            1.0..500.0f64,
            0.5..10.0f64
        )
            .prop_map(|((from, to), volume_ml, tau)| Event::Shift {
                from,
                to,
                volume_ml,
                tau
            }),
    ]
}

fn schedule(events: &[Event], t0: f64) -> Schedule {
    let mut s = Schedule::new();
    let profile = |tau: f64| {
        if tau > 0.0 {
            Profile::FirstOrder { tau }
        } else {
            Profile::Step
        }
    };
    for e in events {
        match *e {
            Event::Resistance { name, factor, tau } => {
                s.add_change(name, t0, Target::Factor(factor), profile(tau))
                    .unwrap();
            }
            Event::HeartRate { factor, tau } => {
                s.add_change("t_c", t0, Target::Factor(1.0 / factor), profile(tau))
                    .unwrap();
            }
            Event::Shift {
                from,
                to,
                volume_ml,
                tau,
            } => {
                s.add_shift(from, to, volume_ml, t0, tau).unwrap();
            }
        }
    }
    s
}

fn check_physics(out: &SimOutput) -> Result<(), TestCaseError> {
    prop_assert!(
        out.volume_error_max < VOLUME_TOL,
        "volume error {} mL",
        out.volume_error_max
    );
    for (c, (name, _)) in out.channels.iter().zip(CHANNELS) {
        prop_assert!(c.iter().all(|x| x.is_finite()), "{name} not finite");
    }
    for valve in ["q_av", "q_mt"] {
        let min = out.channels[ch(valve)]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        prop_assert!(min >= -FLOW_TOL, "{valve} negative: {min}");
    }
    Ok(())
}

fn law() -> impl Strategy<Value = LawSpec> {
    prop_oneof![
        Just(LawSpec::Ffdl(FfdlSettings::default())),
        Just(LawSpec::Cfdl(CfdlSettings::default())),
        (0.1..50.0f64, 0.0..10.0f64).prop_map(|(kp, ki)| LawSpec::Pi { kp, ki }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn open_loop_conserves_volume_and_valves_are_one_way(
        factors in prop::collection::vec(0.8..1.2f64, table1_count()),
        events in prop::collection::vec(event(), 0..4),
        rpm in prop_oneof![Just(0.0), SPEED_MIN_RPM..SPEED_MAX_RPM],
    ) {
        let Some(p) = patient(&factors) else { return Err(TestCaseError::reject("invalid patient")) };
        let cfg = SimConfig { duration: 12.0, ..SimConfig::default() };
        let mut speed = SpeedProgram::new(vec![(0.0, 0.0), (2.0, rpm)]).unwrap();
        // Cohort patients simulate; an error here is a finding, as NaN output would be.
        let out = simulate(&p, &schedule(&events, 5.0), &cfg, &mut speed)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        check_physics(&out)?;
    }

    #[test]
    fn closed_loop_speed_stays_within_limits(
        factors in prop::collection::vec(0.8..1.2f64, table1_count()),
        events in prop::collection::vec(event(), 0..3),
        tuned in 2000.0..3600.0f64,
        law in law(),
        per_beat in any::<bool>(),
        u_scale in prop_oneof![Just(DEFAULT_U_SCALE), 1.0..1000.0f64],
    ) {
        let Some(p) = patient(&factors) else { return Err(TestCaseError::reject("invalid patient")) };
        let proto = Protocol { t_pump_on: 2.0, t_control: 8.0, t_end: 24.0, ..Protocol::default() };
        let spec = ControllerSpec {
            law,
            feedback: Feedback::Measured,
            rate: if per_beat { UpdateRate::PerBeat } else { UpdateRate::PerSample },
            supervisor: SupervisorSettings::default(),
            impairments: Impairments::default(),
            target: TargetSource::Feedback,
            u_scale,
            precision: lvadcore::closed_loop::Precision::F64,
            cnn_columns_per_sample: 0,
        };
        let cfg = SimConfig::default();
        let mut c = spec.build(cfg.fs).unwrap();
        let tuning = Tuning { speed: tuned, co: f64::NAN, map: f64::NAN, in_box: false, candidates: vec![] };
        let out = run_protocol(&p, &schedule(&events, 12.0), &cfg, &proto, &mut c, Some(tuning))
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        check_physics(&out.sim)?;
        let sp = &out.sim.channels[ch("speed")];
        let on = (proto.t_pump_on * cfg.fs) as usize;
        prop_assert!(sp[..on].iter().all(|&s| s == 0.0), "pump on before t_pump_on");
        let (lo, hi) = sp[on + 1..].iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &s| (a.min(s), b.max(s)));
        prop_assert!(lo >= SPEED_MIN_RPM && hi <= SPEED_MAX_RPM, "speed {lo}..{hi} rpm");
    }
}
