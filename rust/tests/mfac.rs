//! FFDL-MFAC, CFDL-MFAC and PI against step vectors computed by hand from the equations of
//! model-reference sections 6.2-6.3 (each expected value is written as the arithmetic of the
//! derivation), including a reset and output limits.

use lvadcore::mfac::{CfdlMfac, CfdlSettings, FfdlMfac, FfdlSettings};

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-12, "{a} != {b}");
}

fn small() -> FfdlSettings {
    FfdlSettings {
        ly: 1,
        lu: 1,
        mu: 1.0,
        lambda: 1.0,
        eta: 0.5,
        eps: 1e-4,
        phi1: vec![1.0, 1.0],
        rho: vec![0.5, 0.5],
        ..FfdlSettings::default()
    }
}

#[test]
fn ffdl_hand_computed_steps() {
    let mut c = FfdlMfac::new(small()).unwrap();
    // k = 1: y = 1, y* = 2. dH(0) = 0 -> reset to phi(1) (the expected first-step reset).
    // bracket = rho2 (2 - 1) - rho1 phi1 dy = 0.5 - 0.5 = 0 -> u = 0.
    close(c.step(1.0, 2.0), 0.0);
    assert_eq!(c.resets(), 1);
    // k = 2: y = 1.5. dy = 0.5, dH(1) = [1, 0], pred = 1, gain = 0.5 (0.5 - 1) / (1 + 1) = -0.125,
    // phi = [0.875, 1]. bracket = 0.5 * 0.5 - 0.5 * 0.875 * 0.5 = 0.03125; u = 0.03125 / 2.
    let u2 = c.step(1.5, 2.0);
    close(c.phi()[0], 0.875);
    close(c.phi()[1], 1.0);
    close(u2, 0.015_625);
    // k = 3: y = 1.2. dy = -0.3, dH(2) = [0.5, 0.015625].
    let n2 = 0.25 + 0.015_625f64 * 0.015_625;
    let pred = 0.875 * 0.5 + 0.015_625;
    let g = 0.5 * (-0.3 - pred) / (1.0 + n2);
    let (p0, p1) = (0.875 + g * 0.5, 1.0 + g * 0.015_625);
    let bracket = 0.5 * (2.0 - 1.2) - 0.5 * p0 * (-0.3);
    let u3 = 0.015_625 + p1 * bracket / (1.0 + p1 * p1);
    close(c.step(1.2, 2.0), u3);
    close(c.phi()[0], p0);
    close(c.phi()[1], p1);
    assert_eq!(c.resets(), 1);
}

#[test]
fn ffdl_sign_flip_resets() {
    let mut c = FfdlMfac::new(small()).unwrap();
    // k = 1: y = 0, y* = 1: reset (dH = 0); bracket = 0.5 -> u = 0.25, du = 0.25.
    close(c.step(0.0, 1.0), 0.25);
    // k = 2: y = -10 (the output fell after u rose). dH(1) = [0, 0.25], pred = 0.25,
    // gain = 0.5 (-10 - 0.25) / 1.0625, phi_2 = 1 + 0.25 gain = -0.206 < 0: sign flip -> phi(1).
    c.step(-10.0, 1.0);
    assert_eq!(c.resets(), 2);
    assert_eq!(c.phi(), &[1.0, 1.0]);
}

#[test]
fn ffdl_limits_are_remembered() {
    let mut s = small();
    s.limits = Some((-0.01, 0.01));
    let mut c = FfdlMfac::new(s).unwrap();
    let mut u = 0.0;
    for _ in 0..20 {
        u = c.step(0.0, 10.0);
        assert!(u <= 0.01 + 1e-15);
    }
    close(u, 0.01);
    // From the limit, one step towards a lower reference moves down from 0.01, not from the raw value.
    let u_next = c.step(20.0, 0.0);
    assert!(u_next < 0.01);
}

#[test]
fn ffdl_paper_defaults_and_validation() {
    let s = FfdlSettings::default();
    assert_eq!(
        (s.ly, s.lu, s.mu, s.lambda, s.eta, s.eps),
        (3, 3, 1.0, 1.0, 0.3, 1e-4)
    );
    assert_eq!(s.phi1, vec![1.0; 6]);
    assert_eq!(s.rho, vec![0.05; 6]);
    for bad in [
        FfdlSettings {
            eta: 0.0,
            ..FfdlSettings::default()
        },
        FfdlSettings {
            eta: 2.5,
            ..FfdlSettings::default()
        },
        FfdlSettings {
            mu: -1.0,
            ..FfdlSettings::default()
        },
        FfdlSettings {
            rho: vec![0.05; 5],
            ..FfdlSettings::default()
        },
        FfdlSettings {
            rho: vec![1.5; 6],
            ..FfdlSettings::default()
        },
        FfdlSettings {
            phi1: vec![f64::NAN; 6],
            ..FfdlSettings::default()
        },
        FfdlSettings {
            ly: 0,
            ..FfdlSettings::default()
        },
        FfdlSettings {
            limits: Some((2.0, 1.0)),
            ..FfdlSettings::default()
        },
    ] {
        assert!(FfdlMfac::new(bad).is_err());
    }
}

#[test]
fn ffdl_tracks_a_toy_plant() {
    // y(k+1) = 0.6 y(k) + 0.5 u(k): converges to y* = 2 with the paper's settings (rho = 0.05 is slow).
    let mut c = FfdlMfac::new(FfdlSettings::default()).unwrap();
    let (mut y, mut u) = (0.0, 0.0);
    for _ in 0..4000 {
        u = c.step(y, 2.0);
        y = 0.6 * y + 0.5 * u;
    }
    assert!((y - 2.0).abs() < 1e-3, "y = {y}, u = {u}");
}

#[test]
fn cfdl_hand_computed_steps() {
    let s = CfdlSettings {
        eta: 0.5,
        rho: 0.5,
        ..CfdlSettings::default()
    };
    let mut c = CfdlMfac::new(s).unwrap();
    // k = 1: du(0) = 0 -> reset; u = 0 + 0.5 * 1 * (2 - 1) / (1 + 1) = 0.25.
    close(c.step(1.0, 2.0), 0.25);
    assert_eq!(c.resets(), 1);
    // k = 2: y = 1.4, dy = 0.4, phi = 1 + 0.5 * 0.25 * (0.4 - 0.25) / (1 + 0.0625).
    let phi = 1.0 + 0.5 * 0.25 * (0.4 - 0.25) / 1.0625;
    let u2 = 0.25 + 0.5 * phi * (2.0 - 1.4) / (1.0 + phi * phi);
    close(c.step(1.4, 2.0), u2);
    close(c.phi(), phi);
}

#[test]
fn pi_anti_windup() {
    let mut p = lvadcore::mfac::pi(2.0, 1.0, 0.1, 0.0, Some((-1.0, 1.0))).unwrap();
    close(p.step(0.0, 0.1), 2.0 * 0.1 + 0.1 * 0.1);
    for _ in 0..100 {
        assert!(p.step(0.0, 10.0) <= 1.0);
    }
    // The integrator did not wind up while limited: a reversed error acts at once.
    assert!(p.step(0.0, -0.5) < 0.0);
}
