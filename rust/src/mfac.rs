//! Model-free adaptive controllers (Hou & Jin 2011/2013) and the simpler baselines.
//!
//! FFDL-MFAC (model-reference 6.2, the paper's eqs. 5-8 with their typos corrected):
//!
//! ```text
//! dH(k-1) = [dy(k-1) .. dy(k-Ly), du(k-1) .. du(k-Lu)]
//! phi(k)  = phi(k-1) + eta dH(k-1) (dy(k) - phi(k-1)' dH(k-1)) / (mu + |dH(k-1)|^2)
//! phi(k)  = phi(1)   if |phi(k)| <= eps or |dH(k-1)| <= eps or sign(phi_{Ly+1}(k)) != sign(phi_{Ly+1}(1))
//! u(k)    = u(k-1) + phi_{Ly+1} [rho_{Ly+1} (y*(k+1) - y(k)) - sum_{i<=Ly} rho_i phi_i dy(k-i+1)
//!                                - sum_{i=Ly+2}^{Ly+Lu} rho_i phi_i du(k+Ly-i+1)] / (lambda + phi_{Ly+1}^2)
//! ```
//!
//! CFDL-MFAC (model-reference 6.3) is the Ly = 0, Lu = 1 special case with its own estimator:
//! `phi(k) = phi(k-1) + eta du(k-1) (dy(k) - phi(k-1) du(k-1)) / (mu + du(k-1)^2)`, reset likewise,
//! `u(k) = u(k-1) + rho phi (y* - y(k)) / (lambda + phi^2)`.
//!
//! Conventions: histories start at zero, phi at phi(1); the first step's dy is y - y0 (u0, y0
//! default 0); with output limits the limited value is what the controller remembers as u(k-1).
//!
//! The laws themselves are the runtime's (`lvadcore_rt::laws`, fixed-size state, orders up to
//! `MAX_ORDER`); here are their settings as the simulator and Python take them, with the
//! validation that words the errors, and f64 handles on the runtime's code.

use lvadcore_rt::MAX_ORDER;

use crate::error::{Error, Result};

/// Settings of FFDL-MFAC; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct FfdlSettings {
    pub ly: usize,
    pub lu: usize,
    pub mu: f64,
    pub lambda: f64,
    pub eta: f64,
    pub eps: f64,
    pub phi1: Vec<f64>,
    pub rho: Vec<f64>,
    pub u0: f64,
    pub y0: f64,
    pub limits: Option<(f64, f64)>,
}

impl Default for FfdlSettings {
    fn default() -> Self {
        FfdlSettings {
            ly: 3,
            lu: 3,
            mu: 1.0,
            lambda: 1.0,
            eta: 0.3,
            eps: 1e-4,
            phi1: vec![1.0; 6],
            rho: vec![0.05; 6],
            u0: 0.0,
            y0: 0.0,
            limits: None,
        }
    }
}

fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(field, v, "finite, > 0"))
    }
}

fn check_limits(limits: Option<(f64, f64)>, u0: f64) -> Result<()> {
    if let Some((lo, hi)) = limits {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(Error::invalid("limits", lo, "finite lower < upper"));
        }
    }
    if !u0.is_finite() {
        return Err(Error::invalid("u0", u0, "finite"));
    }
    Ok(())
}

impl FfdlSettings {
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_ORDER).contains(&self.ly) {
            return Err(Error::invalid(
                "ly",
                self.ly as f64,
                format!("integer, 1 <= ly <= {MAX_ORDER}"),
            ));
        }
        if !(1..=MAX_ORDER).contains(&self.lu) {
            return Err(Error::invalid(
                "lu",
                self.lu as f64,
                format!("integer, 1 <= lu <= {MAX_ORDER}"),
            ));
        }
        positive("mu", self.mu)?;
        positive("lambda", self.lambda)?;
        positive("eps", self.eps)?;
        if !(self.eta.is_finite() && self.eta > 0.0 && self.eta <= 2.0) {
            return Err(Error::invalid("eta", self.eta, "0 < eta <= 2"));
        }
        let n = self.ly + self.lu;
        for (name, v) in [("phi1", &self.phi1), ("rho", &self.rho)] {
            if v.len() != n {
                return Err(Error::Shape {
                    field: name.into(),
                    expected: format!("ly + lu = {n} values"),
                    got: v.len(),
                });
            }
        }
        if let Some(x) = self.phi1.iter().find(|x| !x.is_finite()) {
            return Err(Error::invalid("phi1", *x, "finite values"));
        }
        if self.phi1[self.ly] == 0.0 {
            return Err(Error::invalid(
                format!("phi1[{}]", self.ly),
                0.0,
                "non-zero (its sign is the assumed sign of the plant gain)",
            ));
        }
        if let Some(x) = self
            .rho
            .iter()
            .find(|x| !(x.is_finite() && **x > 0.0 && **x <= 1.0))
        {
            return Err(Error::invalid("rho", *x, "0 < rho_i <= 1"));
        }
        if !self.y0.is_finite() {
            return Err(Error::invalid("y0", self.y0, "finite"));
        }
        check_limits(self.limits, self.u0)
    }
}

impl FfdlSettings {
    /// The runtime's settings in float type `T` (validated here first, with messages).
    pub fn to_rt<T: lvadcore_rt::Real>(&self) -> Result<lvadcore_rt::FfdlSettings<T>> {
        self.validate()?;
        let mut r = lvadcore_rt::FfdlSettings::<T> {
            ly: self.ly,
            lu: self.lu,
            mu: T::of(self.mu),
            lambda: T::of(self.lambda),
            eta: T::of(self.eta),
            eps: T::of(self.eps),
            u0: T::of(self.u0),
            y0: T::of(self.y0),
            limits: self.limits.map(|(lo, hi)| (T::of(lo), T::of(hi))),
            ..lvadcore_rt::FfdlSettings::default()
        };
        for i in 0..self.ly + self.lu {
            r.phi1[i] = T::of(self.phi1[i]);
            r.rho[i] = T::of(self.rho[i]);
        }
        r.validate().map_err(rt_error)?;
        Ok(r)
    }
}

/// A setting the runtime refused that the checks above let through (kept in step with them).
pub(crate) fn rt_error(e: lvadcore_rt::Error) -> Error {
    Error::InvalidValue {
        field: e.message().into(),
        value: "(runtime)".into(),
        allowed: "what lvadcore_rt accepts".into(),
    }
}

/// Full-form dynamic-linearisation MFAC (the runtime's, in f64).
#[derive(Debug, Clone)]
pub struct FfdlMfac {
    s: FfdlSettings,
    inner: lvadcore_rt::FfdlMfac<f64>,
}

impl FfdlMfac {
    pub fn new(settings: FfdlSettings) -> Result<Self> {
        let inner = lvadcore_rt::FfdlMfac::new(settings.to_rt()?).map_err(rt_error)?;
        Ok(FfdlMfac { s: settings, inner })
    }

    /// Restart from (u0, y0) with zero histories and phi(1).
    pub fn reset(&mut self, u0: f64, y0: f64) {
        self.inner.reset(u0, y0);
    }

    #[must_use]
    pub fn phi(&self) -> &[f64] {
        self.inner.phi()
    }

    /// Number of resets of the pseudo-gradient so far.
    #[must_use]
    pub fn resets(&self) -> u64 {
        self.inner.resets
    }

    #[must_use]
    pub fn settings(&self) -> &FfdlSettings {
        &self.s
    }

    /// Replace the remembered u(k-1) by the value actually applied (after a supervisor's
    /// limits), correcting the latest delta-u accordingly.
    pub fn override_last_output(&mut self, u: f64) {
        self.inner.override_last_output(u);
    }

    /// One control step with output `y` and reference `y_ref`; returns u(k).
    pub fn step(&mut self, y: f64, y_ref: f64) -> f64 {
        self.inner.step(y, y_ref)
    }
}

/// Settings of CFDL-MFAC ([ASSUMED] defaults of model-reference 6.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CfdlSettings {
    pub mu: f64,
    pub lambda: f64,
    pub eta: f64,
    pub eps: f64,
    pub phi1: f64,
    pub rho: f64,
    pub u0: f64,
    pub y0: f64,
    pub limits: Option<(f64, f64)>,
}

impl Default for CfdlSettings {
    fn default() -> Self {
        CfdlSettings {
            mu: 1.0,
            lambda: 1.0,
            eta: 0.3,
            eps: 1e-4,
            phi1: 1.0,
            rho: 0.05,
            u0: 0.0,
            y0: 0.0,
            limits: None,
        }
    }
}

impl CfdlSettings {
    /// The runtime's settings in float type `T`.
    #[must_use]
    pub fn to_rt<T: lvadcore_rt::Real>(&self) -> lvadcore_rt::CfdlSettings<T> {
        lvadcore_rt::CfdlSettings {
            mu: T::of(self.mu),
            lambda: T::of(self.lambda),
            eta: T::of(self.eta),
            eps: T::of(self.eps),
            phi1: T::of(self.phi1),
            rho: T::of(self.rho),
            u0: T::of(self.u0),
            y0: T::of(self.y0),
            limits: self.limits.map(|(lo, hi)| (T::of(lo), T::of(hi))),
        }
    }

    pub fn validate(&self) -> Result<()> {
        let s = self;
        positive("mu", s.mu)?;
        positive("lambda", s.lambda)?;
        positive("eps", s.eps)?;
        if !(s.eta.is_finite() && s.eta > 0.0 && s.eta <= 2.0) {
            return Err(Error::invalid("eta", s.eta, "0 < eta <= 2"));
        }
        if !(s.rho.is_finite() && s.rho > 0.0 && s.rho <= 1.0) {
            return Err(Error::invalid("rho", s.rho, "0 < rho <= 1"));
        }
        if !s.phi1.is_finite() || s.phi1 == 0.0 {
            return Err(Error::invalid("phi1", s.phi1, "finite, non-zero"));
        }
        if !s.y0.is_finite() {
            return Err(Error::invalid("y0", s.y0, "finite"));
        }
        check_limits(s.limits, s.u0)
    }
}

/// Compact-form dynamic-linearisation MFAC (the runtime's, in f64).
#[derive(Debug, Clone)]
pub struct CfdlMfac {
    inner: lvadcore_rt::CfdlMfac<f64>,
}

impl CfdlMfac {
    pub fn new(s: CfdlSettings) -> Result<Self> {
        s.validate()?;
        let inner = lvadcore_rt::CfdlMfac::new(s.to_rt()).map_err(rt_error)?;
        Ok(CfdlMfac { inner })
    }

    pub fn reset(&mut self, u0: f64, y0: f64) {
        self.inner.reset(u0, y0);
    }

    #[must_use]
    pub fn phi(&self) -> f64 {
        self.inner.phi()
    }

    #[must_use]
    pub fn resets(&self) -> u64 {
        self.inner.resets
    }

    /// Replace the remembered u(k-1) by the value actually applied.
    pub fn override_last_output(&mut self, u: f64) {
        self.inner.override_last_output(u);
    }

    pub fn step(&mut self, y: f64, y_ref: f64) -> f64 {
        self.inner.step(y, y_ref)
    }
}

/// Discrete PI controller `u = u0 + kp e + ki sum(e) dt` with e = y_ref - y; the integrator stops
/// while the output is limited (conditional anti-windup). The runtime's, in f64.
pub type Pi = lvadcore_rt::Pi<f64>;

/// Check PI settings with messages (`Pi::new` itself answers a runtime error code).
pub fn pi(kp: f64, ki: f64, dt: f64, u0: f64, limits: Option<(f64, f64)>) -> Result<Pi> {
    for (n, v) in [("kp", kp), ("ki", ki)] {
        if !v.is_finite() {
            return Err(Error::invalid(n, v, "finite"));
        }
    }
    positive("dt", dt)?;
    check_limits(limits, u0)?;
    Pi::new(kp, ki, dt, u0, limits).map_err(rt_error)
}
