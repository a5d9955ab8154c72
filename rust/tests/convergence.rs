//! Convergence order of the fixed-step schemes on smooth analytic problems: the log-log slope of
//! the global error against the step must match the order within +/-0.15. The exponential scheme
//! (ETDRK4) is also checked on stiff problems whose linear decay it takes exactly.

use lvadcore::integrator::{EtdWeights, Scheme, System};

/// Least-squares slope of log(err) against log(h).
fn slope(hs: &[f64], errs: &[f64]) -> f64 {
    let xs: Vec<f64> = hs.iter().map(|h| h.ln()).collect();
    let ys: Vec<f64> = errs.iter().map(|e| e.ln()).collect();
    let n = xs.len() as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let num: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let den: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    num / den
}

fn study<const N: usize>(
    scheme: Scheme,
    f: impl Fn(f64, &[f64; N], &mut [f64; N]) + Copy,
    x0: [f64; N],
    t1: f64,
    exact: [f64; N],
    steps: &[usize],
) -> f64 {
    let mut hs = Vec::new();
    let mut errs = Vec::new();
    for &n in steps {
        let mut x = x0;
        let mut sys = f;
        scheme.integrate(&mut sys, 0.0, t1, &mut x, n);
        let err = x
            .iter()
            .zip(&exact)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        hs.push(t1 / n as f64);
        errs.push(err);
    }
    slope(&hs, &errs)
}

fn check_all<const N: usize>(
    f: impl Fn(f64, &[f64; N], &mut [f64; N]) + Copy,
    x0: [f64; N],
    t1: f64,
    exact: [f64; N],
) {
    for (scheme, steps) in [
        (Scheme::Euler, [200usize, 400, 800, 1600, 3200]),
        (Scheme::Heun, [100, 200, 400, 800, 1600]),
        (Scheme::Rk4, [20, 40, 80, 160, 320]),
        (Scheme::Etd4, [20, 40, 80, 160, 320]),
    ] {
        let s = study(scheme, f, x0, t1, exact, &steps);
        let order = f64::from(scheme.order());
        assert!(
            (s - order).abs() <= 0.15,
            "{scheme:?}: slope {s:.3}, order {order}"
        );
    }
}

#[test]
fn harmonic_oscillator() {
    // x'' = -x, x(0) = 1, x'(0) = 0  ->  x = cos t, x' = -sin t.
    let t1 = 2.0;
    check_all(
        |_, x: &[f64; 2], dx: &mut [f64; 2]| {
            dx[0] = x[1];
            dx[1] = -x[0];
        },
        [1.0, 0.0],
        t1,
        [t1.cos(), -t1.sin()],
    );
}

#[test]
fn nonautonomous_scalar() {
    // y' = y cos t, y(0) = 1  ->  y = exp(sin t).
    let t1 = 3.0;
    check_all(
        |t, y: &[f64; 1], dy: &mut [f64; 1]| dy[0] = y[0] * t.cos(),
        [1.0],
        t1,
        [t1.sin().exp()],
    );
}

#[test]
fn nonlinear_logistic() {
    // y' = y (1 - y), y(0) = 0.1  ->  y = 1 / (1 + 9 exp(-t)).
    let t1 = 4.0;
    check_all(
        |_, y: &[f64; 1], dy: &mut [f64; 1]| dy[0] = y[0] * (1.0 - y[0]),
        [0.1],
        t1,
        [1.0 / (1.0 + 9.0 * (-t1).exp())],
    );
}

/// `y' = c (y - cos t) - sin t`, exact `y = cos t + (y0 - 1) exp(c t)`, with its linear part `c`
/// declared to the exponential scheme.
#[derive(Clone, Copy)]
struct StiffRelax {
    c: f64,
}

impl System<1> for StiffRelax {
    fn rhs(&mut self, t: f64, y: &[f64; 1], dy: &mut [f64; 1]) {
        dy[0] = self.c * (y[0] - t.cos()) - t.sin();
    }
    fn linear_part(&mut self, _t: f64, _y: &[f64; 1], c: &mut [f64; 1]) {
        c[0] = self.c;
    }
}

fn relax_error(scheme: Scheme, c: f64, n: usize) -> f64 {
    let (t1, y0) = (2.0, 3.0);
    let mut y = [y0];
    scheme.integrate(&mut StiffRelax { c }, 0.0, t1, &mut y, n);
    (y[0] - (t1.cos() + (y0 - 1.0) * (c * t1).exp())).abs()
}

#[test]
fn etd4_fourth_order_with_a_linear_part() {
    // Moderate stiffness (c h from -2 to -0.125): the slope is the classical order.
    let steps = [20usize, 40, 80, 160, 320];
    let hs: Vec<f64> = steps.iter().map(|&n| 2.0 / n as f64).collect();
    let errs: Vec<f64> = steps
        .iter()
        .map(|&n| relax_error(Scheme::Etd4, -20.0, n))
        .collect();
    let s = slope(&hs, &errs);
    assert!((s - 4.0).abs() <= 0.15, "ETDRK4 slope {s:.3}");
}

#[test]
fn etd4_stable_far_beyond_rk4_bound() {
    // c h = -100: RK4 is unstable (bound 2.785) and ETDRK4 tracks the slow solution.
    let c = -2000.0;
    let n = 40; // h = 0.05 s
    let rk4 = relax_error(Scheme::Rk4, c, n);
    let etd = relax_error(Scheme::Etd4, c, n);
    assert!(
        rk4.is_nan() || rk4 >= 1.0,
        "RK4 should diverge here: error {rk4}"
    );
    assert!(etd < 1e-5, "ETDRK4 error {etd}");
}

#[test]
fn etd4_without_linear_part_is_rk4() {
    // The closure systems declare no linear part: ETDRK4 then takes RK4's steps (up to rounding).
    let f = |t: f64, y: &[f64; 2], dy: &mut [f64; 2]| {
        dy[0] = y[1];
        dy[1] = -y[0] * (1.0 + 0.1 * t.sin());
    };
    let (mut a, mut b) = ([1.0, 0.0], [1.0, 0.0]);
    Scheme::Rk4.integrate(&mut { f }, 0.0, 5.0, &mut a, 100);
    Scheme::Etd4.integrate(&mut { f }, 0.0, 5.0, &mut b, 100);
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() <= 1e-14, "{x} vs {y}");
    }
}

#[test]
fn etd_weights_series_and_closed_form_agree() {
    // The weights switch from the Taylor series to the closed forms at |z| = 0.5; both sides must
    // agree there (the closed forms lose about 1e-15 to cancellation at the switch), and at z -> 0 they are RK4's (h/2 and h/6), at z -> -inf w1, w2 vanish like
    // 1/z^2 and w3 like -1/z (the final stage carries the quasi-steady state).
    let h = 1.0;
    let above = EtdWeights::new(-0.5, h);
    let below = EtdWeights::new(-0.5 + f64::EPSILON / 4.0, h);
    for (x, y) in [
        (below.w1, above.w1),
        (below.w2, above.w2),
        (below.w3, above.w3),
        (below.g, above.g),
    ] {
        assert!((x - y).abs() <= 3e-15, "{x} vs {y}");
    }
    let zero = EtdWeights::new(0.0, h);
    assert_eq!((zero.e2, zero.e, zero.g), (1.0, 1.0, 0.5));
    for w in [zero.w1, zero.w2, zero.w3] {
        assert!((w - 1.0 / 6.0).abs() <= 1e-16);
    }
    // At z = -1 the closed forms reduce to w1 = 3 - 8/e, w2 = 3/e - 1, w3 = 2 - 5/e.
    let e1 = (-1.0_f64).exp();
    let w = EtdWeights::new(-1.0, h);
    assert!((w.w1 - (3.0 - 8.0 * e1)).abs() <= 1e-14, "{}", w.w1);
    assert!((w.w2 - (3.0 * e1 - 1.0)).abs() <= 1e-14, "{}", w.w2);
    assert!((w.w3 - (2.0 - 5.0 * e1)).abs() <= 1e-14, "{}", w.w3);
    let far = EtdWeights::new(-1e4, h);
    assert!(far.e < 1e-300);
    assert!(far.w1.abs() <= 2e-8 && far.w2.abs() <= 2e-8, "{far:?}");
    assert!((far.w3 - 1e-4).abs() <= 1e-7, "{far:?}");
}
