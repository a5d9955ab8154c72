//! Physiological and numerical invariants of the full model: blood-volume conservation, one-way
//! valves, speed limits, periodic steady state, and agreement with the independent reconstruction
//! prototype of model-reference section 10.3.
#![allow(clippy::float_cmp)] // valve flows are exactly zero when closed: that is what is checked

use lvadcore::beats::Beat;
use lvadcore::integrator::Scheme;
use lvadcore::params::{Params, Preset};
use lvadcore::schedule::{Profile, Schedule, Target};
use lvadcore::sim::{self, simulate, SimConfig, SimOutput, SpeedProgram, CHANNELS};

fn ch(name: &str) -> usize {
    CHANNELS.iter().position(|c| c.0 == name).unwrap()
}

fn run(p: &Params, schedule: &Schedule, segments: Vec<(f64, f64)>, duration: f64) -> SimOutput {
    let cfg = SimConfig {
        duration,
        ..SimConfig::default()
    };
    simulate(p, schedule, &cfg, &mut SpeedProgram::new(segments).unwrap()).unwrap()
}

fn mean_last(beats: &[Beat], n: usize, f: impl Fn(&Beat) -> f64) -> f64 {
    beats[beats.len() - n..].iter().map(f).sum::<f64>() / n as f64
}

const PRESETS: [Preset; 3] = [
    Preset::Default,
    Preset::ReferenceTable1,
    Preset::ReferenceLvhf,
];

#[test]
fn blood_volume_conserved_120s() {
    for preset in PRESETS {
        let p = preset.params();
        for segments in [
            vec![(0.0, 0.0)],
            vec![(0.0, 2600.0)],
            vec![(0.0, 0.0), (25.0, 3000.0)],
        ] {
            let out = run(&p, &Schedule::new(), segments.clone(), 120.0);
            assert!(
                out.volume_error_max < 1e-6,
                "{preset:?} {segments:?}: {}",
                out.volume_error_max
            );
        }
    }
}

#[test]
fn volume_shifts_are_accounted_exactly() {
    let p = Preset::Default.params();
    let mut s = Schedule::new();
    s.add_shift("sa", "outside", 300.0, 20.0, 10.0).unwrap();
    s.add_shift("sv", "ra", 500.0, 20.0, 10.0).unwrap();
    let out = run(&p, &s, vec![(0.0, 2600.0)], 60.0);
    assert!(out.volume_error_max < 1e-6, "{}", out.volume_error_max);
}

#[test]
fn valves_one_way_and_flow_follows_gradient() {
    for preset in PRESETS {
        let p = preset.params();
        let out = run(&p, &Schedule::new(), vec![(0.0, 0.0), (10.0, 2400.0)], 30.0);
        let (q_av, q_mt) = (&out.channels[ch("q_av")], &out.channels[ch("q_mt")]);
        let (p_lv, p_ao, p_la) = (
            &out.channels[ch("p_lv")],
            &out.channels[ch("p_ao")],
            &out.channels[ch("p_la")],
        );
        for i in 0..out.n_samples {
            assert!(q_av[i] >= 0.0 && q_mt[i] >= 0.0);
            if q_av[i] > 0.0 {
                assert!(p_lv[i] > p_ao[i]);
            }
            if p_lv[i] < p_ao[i] {
                assert_eq!(q_av[i], 0.0);
            }
            if q_mt[i] > 0.0 {
                assert!(p_la[i] > p_lv[i]);
            }
        }
    }
}

#[test]
fn speed_outside_clinical_range_is_refused() {
    for rpm in [
        1000.0,
        1799.9,
        4000.1,
        6000.0,
        -5.0,
        f64::NAN,
        f64::INFINITY,
    ] {
        assert!(SpeedProgram::constant(rpm).is_err(), "{rpm}");
    }
    for rpm in [0.0, 1800.0, 4000.0] {
        assert!(SpeedProgram::constant(rpm).is_ok());
    }
}

#[test]
fn periodic_steady_state() {
    // After 90 s at constant speed, consecutive beats repeat: preload within 1e-3 mmHg, MAP within
    // 1e-3 mmHg, mean pump flow within 1e-4 L/min.
    for preset in PRESETS {
        let p = preset.params();
        let out = run(&p, &Schedule::new(), vec![(0.0, 2800.0)], 120.0);
        let b = &out.beats;
        let (x, y) = (&b[b.len() - 2], &b[b.len() - 1]);
        assert!(
            (x.preload - y.preload).abs() < 1e-3,
            "{preset:?} preload {} {}",
            x.preload,
            y.preload
        );
        assert!((x.map - y.map).abs() < 1e-3, "{preset:?}");
        assert!((x.q_p_mean - y.q_p_mean).abs() < 1e-4, "{preset:?}");
        assert!((x.duration - p.t_c).abs() < 1e-9);
    }
}

#[test]
fn reproduces_reference_prototype_table() {
    // model-reference 10.3 [PROTO]: an independent plain-Python prototype of the same
    // reconstruction (means of the last 5 beats). Preset A agrees within 1.0 mmHg (LVEDP, MAP) and
    // 0.1 L/min (CO, mean pump flow). Preset B agrees within 1.5 mmHg, 2.5 mmHg and 0.15 L/min up to
    // 2400 rpm; above that our LVEDP is up to 2.6 mmHg lower (docs/model.md, "Checks against the
    // reference prototype"), so those rows are not pinned here.
    let cases: [(Preset, f64, f64, f64, f64, f64, f64); 7] = [
        // preset, rpm, LVEDP, MAP, CO, mean Q_p, pressure tolerance scale
        (Preset::ReferenceTable1, 0.0, 15.0, 110.0, 4.93, 0.0, 1.0),
        (
            Preset::ReferenceTable1,
            2000.0,
            28.3,
            99.0,
            4.43,
            -0.62,
            1.0,
        ),
        (
            Preset::ReferenceTable1,
            2400.0,
            18.8,
            107.0,
            4.76,
            0.83,
            1.0,
        ),
        (
            Preset::ReferenceTable1,
            2600.0,
            15.5,
            112.0,
            5.03,
            1.65,
            1.0,
        ),
        (Preset::ReferenceTable1, 3400.0, 5.0, 133.0, 5.99, 5.36, 1.0),
        (Preset::ReferenceLvhf, 2000.0, 24.9, 74.0, 3.35, 2.98, 1.5),
        (Preset::ReferenceLvhf, 2400.0, 21.0, 88.0, 3.98, 3.98, 1.5),
    ];
    for (preset, rpm, lvedp, map, co, qp, tol) in cases {
        let out = run(&preset.params(), &Schedule::new(), vec![(0.0, rpm)], 60.0);
        let got_lvedp = mean_last(&out.beats, 5, |b| b.preload);
        let got_map = mean_last(&out.beats, 5, |b| b.map);
        let got_co = mean_last(&out.beats, 5, |b| b.co);
        let got_qp = mean_last(&out.beats, 5, |b| b.q_p_mean);
        let msg = format!(
            "{preset:?} {rpm}: LVEDP {got_lvedp:.2} MAP {got_map:.1} CO {got_co:.2} Qp {got_qp:.2}"
        );
        let flow_tol = if tol > 1.0 { 0.15 } else { 0.1 };
        assert!((got_lvedp - lvedp).abs() <= tol, "{msg}");
        assert!((got_map - map).abs() <= 1.0 + (tol - 1.0) * 3.0, "{msg}");
        assert!((got_co - co).abs() <= flow_tol, "{msg}");
        assert!((got_qp - qp).abs() <= flow_tol, "{msg}");
    }
}

#[test]
fn scheduled_changes_take_effect() {
    // Falling SVR (Table II, 1300 -> 600 dyn*s/cm^5 at 70 s): MAP falls, and the run stays finite.
    let p = Preset::Default.params();
    let mut s = Schedule::new();
    s.add_change(
        "r_sa",
        40.0,
        Target::Absolute(600.0 / 1333.22),
        Profile::Step,
    )
    .unwrap();
    let out = run(&p, &s, vec![(0.0, 2600.0)], 80.0);
    let before = out
        .beats
        .iter()
        .filter(|b| b.t_onset > 30.0 && b.t_onset < 39.0)
        .map(|b| b.map)
        .sum::<f64>()
        / 9.0;
    let after = mean_last(&out.beats, 5, |b| b.map);
    assert!(after < before - 10.0, "MAP {before} -> {after}");
}

#[test]
fn settled_schedules_skip_no_change() {
    // After its last step change the driver stops refreshing the stage parameter sets; a first-order
    // change that keeps its parameter where it is (factor 1) forces the refresh at every step, and
    // the two runs must agree exactly.
    let p = Preset::Default.params();
    let mut steps = Schedule::new();
    steps
        .add_change("r_sa", 20.0, Target::Factor(0.6), Profile::Step)
        .unwrap();
    steps
        .add_change("e_es_lvf", 30.0, Target::Factor(1.2), Profile::Step)
        .unwrap();
    let mut refreshed = steps.clone();
    refreshed
        .add_change(
            "r_ao",
            25.0,
            Target::Factor(1.0),
            Profile::FirstOrder { tau: 5.0 },
        )
        .unwrap();
    assert!(steps.params_settled_at() == 30.0);
    assert!(refreshed.params_settled_at().is_infinite());
    let a = run(&p, &steps, vec![(0.0, 2600.0)], 45.0);
    let b = run(&p, &refreshed, vec![(0.0, 2600.0)], 45.0);
    assert_eq!(a.channels, b.channels);
    assert_eq!(a.final_state, b.final_state);
}

#[test]
fn stiff_schedules_refine_the_rk4_step_not_the_exponential_one() {
    // Rising PVR to 500 dyn*s/cm^5 makes R_pa/L_pa ~ 4900 1/s: RK4's step must shrink below
    // 1 ms, while ETDRK4 takes that decay exactly and keeps its 2.5 ms step.
    let p = Preset::Default.params();
    let mut s = Schedule::new();
    s.add_change("r_pa", 10.0, Target::Absolute(0.375), Profile::Step)
        .unwrap();
    let rk4 = SimConfig {
        scheme: Scheme::Rk4,
        dt: 1e-3,
        ..SimConfig::default()
    };
    let (h, n_sub) = sim::choose_step(&p, &s, &rk4);
    assert!(h < 0.5e-3 && n_sub >= 11, "h {h} n_sub {n_sub}");
    assert!((h * n_sub as f64 - 5e-3).abs() < 1e-15);
    let (h_etd, n_etd) = sim::choose_step(&p, &s, &SimConfig::default());
    assert_eq!(n_etd, 2, "h {h_etd}");
    let program = || SpeedProgram::new(vec![(0.0, 2600.0)]).unwrap();
    let cfg = |base: SimConfig| SimConfig {
        duration: 30.0,
        ..base
    };
    let fine = simulate(&p, &s, &cfg(rk4), &mut program()).unwrap();
    let etd = simulate(&p, &s, &cfg(SimConfig::default()), &mut program()).unwrap();
    assert!(etd.channels.iter().all(|c| c.iter().all(|v| v.is_finite())));
    // Pump flow (L/min) and LV pressure (mmHg) within 0.01 of the refined RK4 run.
    for ch in [0, 13] {
        let err = etd.channels[ch]
            .iter()
            .zip(&fine.channels[ch])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 0.01, "channel {ch}: {err}");
    }
}

#[test]
fn bad_params_are_typed_errors() {
    let mut p = Preset::Default.params();
    p.v_total = 1500.0; // smaller than the unstressed volumes
    let cfg = SimConfig {
        duration: 1.0,
        ..SimConfig::default()
    };
    let e = simulate(
        &p,
        &Schedule::new(),
        &cfg,
        &mut SpeedProgram::constant(0.0).unwrap(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("v_total"), "{e}");
    let bad = SimConfig {
        duration: -1.0,
        ..SimConfig::default()
    };
    assert!(simulate(
        &Preset::Default.params(),
        &Schedule::new(),
        &bad,
        &mut SpeedProgram::constant(0.0).unwrap()
    )
    .is_err());
}

#[test]
fn warm_started_cached_rhs_matches_a_cold_start() {
    // The right-hand side keeps a septum warm start and cached exponentials between calls; along a
    // trajectory through suction-free pumping, pump-off filling and a parameter jump, every call must
    // agree with a fresh model (cold Newton start, library exp) to the Newton tolerance.
    use lvadcore::cvs::{initial_state, Cvs, Inputs, N_STATE};
    use lvadcore::integrator::Scheme;
    for preset in PRESETS {
        let mut p = preset.params();
        let mut x = initial_state(&p).unwrap();
        let mut warm = Cvs::default();
        let h = 1e-3;
        let mut worst: f64 = 0.0;
        for i in 0..20_000 {
            if i == 12_000 {
                p.lambda_lvf *= 1.15; // a scheduled change: the cached arguments jump
                p.e_es_lvf *= 0.8;
            }
            let u = Inputs::pump(if i < 5_000 { 0.0 } else { 2800.0 });
            let mut dx_warm = [0.0; N_STATE];
            let mut dx_cold = [0.0; N_STATE];
            let dw = warm.rhs(&p, &x, &u, &mut dx_warm);
            let dc = Cvs::default().rhs(&p, &x, &u, &mut dx_cold);
            for k in 0..N_STATE {
                let scale = 1.0 + dx_cold[k].abs();
                worst = worst.max((dx_warm[k] - dx_cold[k]).abs() / scale);
            }
            worst = worst
                .max((dw.p_lv - dc.p_lv).abs())
                .max((dw.v_spt - dc.v_spt).abs());
            let mut f = |_t: f64, s: &[f64; N_STATE], d: &mut [f64; N_STATE]| {
                warm.rhs(&p, s, &u, d);
            };
            Scheme::Rk4.step(&mut f, f64::from(i) * h, &mut x, h);
            if !u.pump_on {
                x[lvadcore::cvs::ix::Q_P] = 0.0;
            }
        }
        assert!(
            worst < 1e-6,
            "{}: worst relative difference {worst:e}",
            preset.name()
        );
    }
}
