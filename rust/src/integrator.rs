//! Fixed-step explicit Runge-Kutta schemes over stack arrays: no allocation per step.
//!
//! The stepping rule is kept apart from the model and from output sampling (the simulator in
//! `sim.rs` decides when to record). Orders: Euler 1, Heun 2, classical RK4 4, and the exponential
//! RK4 of Cox and Matthews (2002, "ETDRK4") 4; the convergence-order tests in
//! `rust/tests/convergence.rs` fit the log-log slope on smooth analytic problems.
//!
//! ETDRK4 integrates `dx_i/dt = c_i x_i + N_i(t, x)` with the diagonal linear part `c` (held over a
//! step, supplied by [`System::linear_part`]) treated exactly through the functions
//! `phi_k(z) = sum_j z^j / (j + k)!`, and the remainder `N = f - c x` explicitly. A component with
//! `c_i = 0` is advanced by exactly the classical RK4 formulas; a stiff linear decay (an inertance
//! branch, `c = -R / L`) no longer bounds the step. Reference: S. M. Cox and P. C. Matthews,
//! "Exponential time differencing for stiff systems", J. Comput. Phys. 176 (2002) 430-455.

/// A right-hand side dx/dt = f(t, x).
pub trait System<const N: usize> {
    fn rhs(&mut self, t: f64, x: &[f64; N], dx: &mut [f64; N]);

    /// Diagonal linear part for [`Scheme::Etd4`]: `c[i]` (1/s, usually <= 0) such that
    /// `f_i(t, x) - c[i] x_i` varies slowly with `x_i`. Called once per step at its start with `c`
    /// zeroed; the default leaves it zero (ETDRK4 is then classical RK4).
    #[inline]
    fn linear_part(&mut self, _t: f64, _x: &[f64; N], _c: &mut [f64; N]) {}
}

impl<const N: usize, F: FnMut(f64, &[f64; N], &mut [f64; N])> System<N> for F {
    fn rhs(&mut self, t: f64, x: &[f64; N], dx: &mut [f64; N]) {
        self(t, x, dx);
    }
}

use crate::error::{Error, Result};

/// The names `Scheme::from_name` accepts, for error messages.
pub const SCHEME_NAMES: &str = "euler, heun, rk4, etd4";

/// Explicit fixed-step schemes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    Euler,
    Heun,
    Rk4,
    /// Exponential RK4 (ETDRK4) with the system's diagonal linear part.
    Etd4,
}

impl Scheme {
    /// Order of accuracy.
    #[must_use]
    pub fn order(self) -> u32 {
        match self {
            Scheme::Euler => 1,
            Scheme::Heun => 2,
            Scheme::Rk4 | Scheme::Etd4 => 4,
        }
    }

    /// Parse "euler" | "heun" | "rk4" | "etd4".
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "euler" => Some(Scheme::Euler),
            "heun" => Some(Scheme::Heun),
            "rk4" => Some(Scheme::Rk4),
            "etd4" => Some(Scheme::Etd4),
            _ => None,
        }
    }

    /// `from_name`, or a typed error listing the known names.
    pub fn parse(name: &str) -> Result<Self> {
        Self::from_name(name).ok_or_else(|| Error::UnknownName {
            kind: "scheme",
            name: name.into(),
            known: SCHEME_NAMES.into(),
        })
    }

    /// The name `from_name` accepts.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Scheme::Euler => "euler",
            Scheme::Heun => "heun",
            Scheme::Rk4 => "rk4",
            Scheme::Etd4 => "etd4",
        }
    }

    /// Weights of the step's quadrature at its start, middle and end (what the scheme integrates a
    /// function of time alone with).
    #[must_use]
    pub fn quadrature(self) -> [f64; 3] {
        match self {
            Scheme::Euler => [1.0, 0.0, 0.0],
            Scheme::Heun => [0.5, 0.0, 0.5],
            Scheme::Rk4 | Scheme::Etd4 => [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0],
        }
    }

    /// Advance `x` from `t` by `h`, given the first stage `k1 = f(t, x)` (so a caller that needs the
    /// observables at `(t, x)` evaluates the model once, not twice).
    #[inline]
    pub fn step_with_k1<const N: usize, S: System<N>>(
        self,
        sys: &mut S,
        t: f64,
        x: &mut [f64; N],
        h: f64,
        k1: &[f64; N],
    ) {
        match self {
            Scheme::Euler => {
                for i in 0..N {
                    x[i] += h * k1[i];
                }
            }
            Scheme::Heun => {
                let mut xs = [0.0; N];
                let mut k2 = [0.0; N];
                for i in 0..N {
                    xs[i] = x[i] + h * k1[i];
                }
                sys.rhs(t + h, &xs, &mut k2);
                for i in 0..N {
                    x[i] += 0.5 * h * (k1[i] + k2[i]);
                }
            }
            Scheme::Rk4 => {
                let mut xs = [0.0; N];
                let mut k2 = [0.0; N];
                let mut k3 = [0.0; N];
                let mut k4 = [0.0; N];
                let h2 = 0.5 * h;
                for i in 0..N {
                    xs[i] = x[i] + h2 * k1[i];
                }
                sys.rhs(t + h2, &xs, &mut k2);
                for i in 0..N {
                    xs[i] = x[i] + h2 * k2[i];
                }
                sys.rhs(t + h2, &xs, &mut k3);
                for i in 0..N {
                    xs[i] = x[i] + h * k3[i];
                }
                sys.rhs(t + h, &xs, &mut k4);
                let h6 = h / 6.0;
                for i in 0..N {
                    x[i] += h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
                }
            }
            // Without a cache its weights are recomputed every step; `Stepper` keeps them.
            Scheme::Etd4 => Etd4::default().step_with_k1(sys, t, x, h, k1),
        }
    }

    /// Advance `x` from `t` by `h`.
    #[inline]
    pub fn step<const N: usize, S: System<N>>(self, sys: &mut S, t: f64, x: &mut [f64; N], h: f64) {
        let mut k1 = [0.0; N];
        sys.rhs(t, x, &mut k1);
        self.step_with_k1(sys, t, x, h, &k1);
    }

    /// Integrate from `t0` to `t1` in `n` equal steps.
    pub fn integrate<const N: usize, S: System<N>>(
        self,
        sys: &mut S,
        t0: f64,
        t1: f64,
        x: &mut [f64; N],
        n: usize,
    ) {
        let h = (t1 - t0) / n as f64;
        let mut stepper = Stepper::new(self);
        let mut k1 = [0.0; N];
        for k in 0..n {
            let t = t0 + k as f64 * h;
            sys.rhs(t, x, &mut k1);
            stepper.step_with_k1(sys, t, x, h, &k1);
        }
    }
}

/// A scheme with the state it keeps from step to step (ETDRK4's cached weights).
#[derive(Debug, Clone, Copy)]
pub struct Stepper<const N: usize> {
    scheme: Scheme,
    etd: Etd4<N>,
}

impl<const N: usize> Stepper<N> {
    #[must_use]
    pub fn new(scheme: Scheme) -> Self {
        Stepper {
            scheme,
            etd: Etd4::default(),
        }
    }

    /// `Scheme::step_with_k1`, with ETDRK4's weights reused across steps.
    #[inline]
    pub fn step_with_k1<S: System<N>>(
        &mut self,
        sys: &mut S,
        t: f64,
        x: &mut [f64; N],
        h: f64,
        k1: &[f64; N],
    ) {
        match self.scheme {
            Scheme::Etd4 => self.etd.step_with_k1(sys, t, x, h, k1),
            s => s.step_with_k1(sys, t, x, h, k1),
        }
    }
}

/// ETDRK4 weights of one component with linear rate `c` over a step `h` (z = c h):
/// `e2 = exp(z/2)`, `e = exp(z)`, `g = h/2 phi_1(z/2)` (the stage weight) and the final weights
/// `w1 = h (phi_1 - 3 phi_2 + 4 phi_3)`, `w2 = h (phi_2 - 2 phi_3)`, `w3 = h (4 phi_3 - phi_2)` at z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EtdWeights {
    pub e2: f64,
    pub e: f64,
    pub g: f64,
    pub w1: f64,
    pub w2: f64,
    pub w3: f64,
}

/// |z| below which the weights come from their Taylor series (the closed forms lose about
/// 1e-16 / |z|^3 there); 20 terms leave a truncation below 1e-19 at the switch.
const ETD_SERIES_BELOW: f64 = 0.5;

impl EtdWeights {
    #[must_use]
    pub fn new(c: f64, h: f64) -> Self {
        let z = c * h;
        let w = 0.5 * z;
        let em1 = w.exp_m1();
        let e2 = 1.0 + em1;
        let e = e2 * e2;
        let g = if w == 0.0 { 0.5 * h } else { 0.5 * h * em1 / w };
        let (w1, w2, w3) = if z.abs() < ETD_SERIES_BELOW {
            // phi_k(z) = sum_j z^j / (j + k)!, summed by Horner from the smallest term.
            let mut fact = [1.0_f64; 24];
            for j in 1..24 {
                fact[j] = fact[j - 1] * j as f64;
            }
            let (mut a, mut b, mut d) = (0.0, 0.0, 0.0);
            for j in (0..20).rev() {
                a = a * z + 1.0 / fact[j + 1] - 3.0 / fact[j + 2] + 4.0 / fact[j + 3];
                b = b * z + 1.0 / fact[j + 2] - 2.0 / fact[j + 3];
                d = d * z + 4.0 / fact[j + 3] - 1.0 / fact[j + 2];
            }
            (h * a, h * b, h * d)
        } else {
            let z3 = z * z * z;
            (
                h * (-4.0 - z + e * (4.0 - 3.0 * z + z * z)) / z3,
                h * (2.0 + z + e * (z - 2.0)) / z3,
                h * (-4.0 - 3.0 * z - z * z + e * (4.0 - z)) / z3,
            )
        };
        EtdWeights {
            e2,
            e,
            g,
            w1,
            w2,
            w3,
        }
    }
}

/// The ETDRK4 stepper with its weights cached per component: they are recomputed only when that
/// component's linear rate or the step changes (an inertance branch with fixed R / L costs nothing
/// per step). The weights are kept as one array per weight, so every stage is a straight loop over
/// all components; a component without a linear part has the classical weights
/// (`e2 = e = 1, g = h/2, w1 = w2 = w3 = h/6`) and follows RK4 up to rounding.
#[derive(Debug, Clone, Copy)]
pub struct Etd4<const N: usize> {
    h: f64,
    c: [f64; N],
    e2: [f64; N],
    e: [f64; N],
    g: [f64; N],
    w1: [f64; N],
    w2: [f64; N],
    w3: [f64; N],
}

impl<const N: usize> Default for Etd4<N> {
    fn default() -> Self {
        Etd4 {
            h: f64::NAN,
            c: [f64::NAN; N],
            e2: [0.0; N],
            e: [0.0; N],
            g: [0.0; N],
            w1: [0.0; N],
            w2: [0.0; N],
            w3: [0.0; N],
        }
    }
}

impl<const N: usize> Etd4<N> {
    fn refresh(&mut self, c: &[f64; N], h: f64) {
        if h.to_bits() != self.h.to_bits() {
            self.h = h;
            self.c = [f64::NAN; N];
        }
        for (i, &ci) in c.iter().enumerate() {
            if ci.to_bits() != self.c[i].to_bits() {
                let w = EtdWeights::new(ci, h);
                self.c[i] = ci;
                (self.e2[i], self.e[i], self.g[i]) = (w.e2, w.e, w.g);
                (self.w1[i], self.w2[i], self.w3[i]) = (w.w1, w.w2, w.w3);
            }
        }
    }

    /// Advance `x` from `t` by `h`, given `k1 = f(t, x)`.
    #[inline]
    pub fn step_with_k1<S: System<N>>(
        &mut self,
        sys: &mut S,
        t: f64,
        x: &mut [f64; N],
        h: f64,
        k1: &[f64; N],
    ) {
        let mut c = [0.0; N];
        sys.linear_part(t, x, &mut c);
        self.refresh(&c, h);
        let (e2, g) = (&self.e2, &self.g);
        let mut n1 = [0.0; N];
        let mut na = [0.0; N];
        let mut nb = [0.0; N];
        let mut a = [0.0; N];
        let mut b = [0.0; N];
        let mut s = [0.0; N];
        let mut k = [0.0; N];
        // a = e2 x + g N(x), with N = f - c x.
        for i in 0..N {
            n1[i] = k1[i] - c[i] * x[i];
            a[i] = e2[i] * x[i] + g[i] * n1[i];
        }
        sys.rhs(t + 0.5 * h, &a, &mut k);
        // b = e2 x + g N(a).
        for i in 0..N {
            na[i] = k[i] - c[i] * a[i];
            b[i] = e2[i] * x[i] + g[i] * na[i];
        }
        sys.rhs(t + 0.5 * h, &b, &mut k);
        // c = e2 a + g (2 N(b) - N(x)).
        for i in 0..N {
            nb[i] = k[i] - c[i] * b[i];
            s[i] = e2[i] * a[i] + g[i] * (2.0 * nb[i] - n1[i]);
        }
        sys.rhs(t + h, &s, &mut k);
        let (e, w1, w2, w3) = (&self.e, &self.w1, &self.w2, &self.w3);
        for i in 0..N {
            let nc = k[i] - c[i] * s[i];
            x[i] = e[i] * x[i] + w1[i] * n1[i] + w2[i] * (2.0 * (na[i] + nb[i])) + w3[i] * nc;
        }
    }
}

/// Largest step for which an explicit scheme stays stable on a linear decay with rate `rate`
/// (1/s), with a safety factor. RK4's real-axis stability bound is h*rate <= 2.785.
#[must_use]
pub fn stable_step(scheme: Scheme, rate: f64) -> f64 {
    let bound = match scheme {
        Scheme::Euler | Scheme::Heun => 2.0,
        Scheme::Rk4 | Scheme::Etd4 => 2.785,
    };
    0.8 * bound / rate
}
