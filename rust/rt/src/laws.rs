//! Model-free adaptive controllers (Hou & Jin 2011/2013) and the simpler baselines, with
//! fixed-size state (orders up to [`MAX_ORDER`]).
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
//! Sums run in the order of the simulator's original f64 code, so `f64` results are bit-identical.
//!
//! f32 is safe here: y is a preload (mmHg, |y| < 100) and u a speed in units of `u_scale` rpm
//! (180-400 at the default 10 rpm per unit), so u(k-1) + delta keeps ~5e-5 resolution; each step's
//! delta is at most rho |y* - y| / 2 (|phi / (lambda + phi^2)| <= 1 / 2 for lambda = 1), far above
//! that, and the estimator's normalised update is bounded by eta.

use crate::error::{Error, Result};
use crate::real::{sum, Real};

/// Largest `ly` and `lu` of FFDL-MFAC.
pub const MAX_ORDER: usize = 16;

/// Settings of FFDL-MFAC; the defaults are the paper's. `phi1` and `rho` hold `ly + lu` values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FfdlSettings<T: Real> {
    pub ly: usize,
    pub lu: usize,
    pub mu: T,
    pub lambda: T,
    pub eta: T,
    pub eps: T,
    pub phi1: [T; 2 * MAX_ORDER],
    pub rho: [T; 2 * MAX_ORDER],
    pub u0: T,
    pub y0: T,
    pub limits: Option<(T, T)>,
}

impl<T: Real> Default for FfdlSettings<T> {
    fn default() -> Self {
        FfdlSettings {
            ly: 3,
            lu: 3,
            mu: T::ONE,
            lambda: T::ONE,
            eta: T::of(0.3),
            eps: T::of(1e-4),
            phi1: [T::ONE; 2 * MAX_ORDER],
            rho: [T::of(0.05); 2 * MAX_ORDER],
            u0: T::ZERO,
            y0: T::ZERO,
            limits: None,
        }
    }
}

fn positive<T: Real>(field: &'static str, v: T) -> Result<()> {
    if v.is_finite() && v > T::ZERO {
        Ok(())
    } else {
        Err(Error::Setting(field))
    }
}

fn check_limits<T: Real>(limits: Option<(T, T)>, u0: T) -> Result<()> {
    if let Some((lo, hi)) = limits {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(Error::Setting("limits"));
        }
    }
    if !u0.is_finite() {
        return Err(Error::Setting("u0"));
    }
    Ok(())
}

fn check_eta<T: Real>(eta: T) -> Result<()> {
    if eta.is_finite() && eta > T::ZERO && eta <= T::of(2.0) {
        Ok(())
    } else {
        Err(Error::Setting("eta"))
    }
}

impl<T: Real> FfdlSettings<T> {
    pub fn validate(&self) -> Result<()> {
        if !(1..=MAX_ORDER).contains(&self.ly) {
            return Err(Error::Setting("ly"));
        }
        if !(1..=MAX_ORDER).contains(&self.lu) {
            return Err(Error::Setting("lu"));
        }
        positive("mu", self.mu)?;
        positive("lambda", self.lambda)?;
        positive("eps", self.eps)?;
        check_eta(self.eta)?;
        let n = self.ly + self.lu;
        if self.phi1[..n].iter().any(|x| !x.is_finite()) {
            return Err(Error::Setting("phi1"));
        }
        if self.phi1[self.ly] == T::ZERO {
            return Err(Error::Setting("phi1"));
        }
        if self.rho[..n]
            .iter()
            .any(|x| !(x.is_finite() && *x > T::ZERO && *x <= T::ONE))
        {
            return Err(Error::Setting("rho"));
        }
        if !self.y0.is_finite() {
            return Err(Error::Setting("y0"));
        }
        check_limits(self.limits, self.u0)
    }
}

/// Full-form dynamic-linearisation MFAC.
#[derive(Debug, Clone)]
pub struct FfdlMfac<T: Real> {
    s: FfdlSettings<T>,
    phi: [T; 2 * MAX_ORDER],
    dy_hist: [T; MAX_ORDER],
    du_hist: [T; MAX_ORDER],
    y_prev: T,
    u_prev: T,
    /// Number of resets of the pseudo-gradient so far.
    pub resets: u64,
}

impl<T: Real> FfdlMfac<T> {
    pub fn new(settings: FfdlSettings<T>) -> Result<Self> {
        settings.validate()?;
        Ok(FfdlMfac {
            phi: settings.phi1,
            dy_hist: [T::ZERO; MAX_ORDER],
            du_hist: [T::ZERO; MAX_ORDER],
            y_prev: settings.y0,
            u_prev: settings.u0,
            resets: 0,
            s: settings,
        })
    }

    /// Restart from (u0, y0) with zero histories and phi(1).
    pub fn reset(&mut self, u0: T, y0: T) {
        self.phi = self.s.phi1;
        self.dy_hist = [T::ZERO; MAX_ORDER];
        self.du_hist = [T::ZERO; MAX_ORDER];
        self.u_prev = u0;
        self.y_prev = y0;
    }

    /// The pseudo-gradient, `ly + lu` values.
    #[must_use]
    pub fn phi(&self) -> &[T] {
        &self.phi[..self.s.ly + self.s.lu]
    }

    #[must_use]
    pub fn settings(&self) -> &FfdlSettings<T> {
        &self.s
    }

    /// Replace the remembered u(k-1) by the value actually applied (after a supervisor's
    /// limits), correcting the latest delta-u accordingly.
    pub fn override_last_output(&mut self, u: T) {
        self.du_hist[0] += u - self.u_prev;
        self.u_prev = u;
    }

    /// dH(k-1)[i]: dy(k-1-i) for i < ly, then du(k-1-(i-ly)).
    #[inline]
    fn dh(&self, i: usize) -> T {
        let ly = self.s.ly;
        if i < ly {
            self.dy_hist[i]
        } else {
            self.du_hist[i - ly]
        }
    }

    /// One control step with output `y` and reference `y_ref`; returns u(k).
    pub fn step(&mut self, y: T, y_ref: T) -> T {
        let (ly, lu) = (self.s.ly, self.s.lu);
        let n = ly + lu;
        let dy = y - self.y_prev;
        let dh_norm2 = sum(n, |i| {
            let v = self.dh(i);
            v * v
        });
        let pred = sum(n, |i| self.phi[i] * self.dh(i));
        let gain = self.s.eta * (dy - pred) / (self.s.mu + dh_norm2);
        for i in 0..n {
            let d = self.dh(i);
            self.phi[i] += gain * d;
        }
        let phi_norm = sum(n, |i| self.phi[i] * self.phi[i]).sqrt();
        let sign_flip =
            self.phi[ly].signum() != self.s.phi1[ly].signum() || self.phi[ly] == T::ZERO;
        if phi_norm <= self.s.eps || dh_norm2.sqrt() <= self.s.eps || sign_flip {
            self.phi = self.s.phi1;
            self.resets += 1;
        }
        let rho = &self.s.rho;
        let pu = self.phi[ly];
        // Delta-y terms dy(k), dy(k-1), .., dy(k-Ly+1).
        let mut bracket = rho[ly] * (y_ref - y);
        for (i, (r, p)) in rho[..ly].iter().zip(&self.phi[..ly]).enumerate() {
            let d = if i == 0 { dy } else { self.dy_hist[i - 1] };
            bracket -= *r * *p * d;
        }
        // Delta-u terms du(k-1) .. du(k-Lu+1) for i = Ly+2 .. Ly+Lu.
        for m in 1..lu {
            bracket -= rho[ly + m] * self.phi[ly + m] * self.du_hist[m - 1];
        }
        let mut u = self.u_prev + pu * bracket / (self.s.lambda + pu * pu);
        if let Some((lo, hi)) = self.s.limits {
            u = u.clamp(lo, hi);
        }
        let du = u - self.u_prev;
        self.dy_hist[..ly].rotate_right(1);
        self.dy_hist[0] = dy;
        self.du_hist[..lu].rotate_right(1);
        self.du_hist[0] = du;
        self.y_prev = y;
        self.u_prev = u;
        u
    }
}

/// Settings of CFDL-MFAC ([ASSUMED] defaults of model-reference 6.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CfdlSettings<T: Real> {
    pub mu: T,
    pub lambda: T,
    pub eta: T,
    pub eps: T,
    pub phi1: T,
    pub rho: T,
    pub u0: T,
    pub y0: T,
    pub limits: Option<(T, T)>,
}

impl<T: Real> Default for CfdlSettings<T> {
    fn default() -> Self {
        CfdlSettings {
            mu: T::ONE,
            lambda: T::ONE,
            eta: T::of(0.3),
            eps: T::of(1e-4),
            phi1: T::ONE,
            rho: T::of(0.05),
            u0: T::ZERO,
            y0: T::ZERO,
            limits: None,
        }
    }
}

impl<T: Real> CfdlSettings<T> {
    pub fn validate(&self) -> Result<()> {
        positive("mu", self.mu)?;
        positive("lambda", self.lambda)?;
        positive("eps", self.eps)?;
        check_eta(self.eta)?;
        if !(self.rho.is_finite() && self.rho > T::ZERO && self.rho <= T::ONE) {
            return Err(Error::Setting("rho"));
        }
        if !self.phi1.is_finite() || self.phi1 == T::ZERO {
            return Err(Error::Setting("phi1"));
        }
        if !self.y0.is_finite() {
            return Err(Error::Setting("y0"));
        }
        check_limits(self.limits, self.u0)
    }
}

/// Compact-form dynamic-linearisation MFAC.
#[derive(Debug, Clone, Copy)]
pub struct CfdlMfac<T: Real> {
    s: CfdlSettings<T>,
    phi: T,
    du_prev: T,
    y_prev: T,
    u_prev: T,
    pub resets: u64,
}

impl<T: Real> CfdlMfac<T> {
    pub fn new(s: CfdlSettings<T>) -> Result<Self> {
        s.validate()?;
        Ok(CfdlMfac {
            phi: s.phi1,
            du_prev: T::ZERO,
            y_prev: s.y0,
            u_prev: s.u0,
            resets: 0,
            s,
        })
    }

    pub fn reset(&mut self, u0: T, y0: T) {
        self.phi = self.s.phi1;
        self.du_prev = T::ZERO;
        self.u_prev = u0;
        self.y_prev = y0;
    }

    #[must_use]
    pub fn phi(&self) -> T {
        self.phi
    }

    /// Replace the remembered u(k-1) by the value actually applied.
    pub fn override_last_output(&mut self, u: T) {
        self.du_prev += u - self.u_prev;
        self.u_prev = u;
    }

    pub fn step(&mut self, y: T, y_ref: T) -> T {
        let dy = y - self.y_prev;
        let d = self.du_prev;
        self.phi += self.s.eta * d * (dy - self.phi * d) / (self.s.mu + d * d);
        if self.phi.abs() <= self.s.eps
            || d.abs() <= self.s.eps
            || self.phi.signum() != self.s.phi1.signum()
        {
            self.phi = self.s.phi1;
            self.resets += 1;
        }
        let mut u = self.u_prev
            + self.s.rho * self.phi * (y_ref - y) / (self.s.lambda + self.phi * self.phi);
        if let Some((lo, hi)) = self.s.limits {
            u = u.clamp(lo, hi);
        }
        self.du_prev = u - self.u_prev;
        self.u_prev = u;
        self.y_prev = y;
        u
    }
}

/// Discrete PI controller `u = u0 + kp e + ki sum(e) dt` with e = y_ref - y; the integrator stops
/// while the output is limited (conditional anti-windup).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pi<T: Real> {
    pub kp: T,
    pub ki: T,
    pub dt: T,
    pub u0: T,
    pub limits: Option<(T, T)>,
    integral: T,
}

impl<T: Real> Pi<T> {
    pub fn new(kp: T, ki: T, dt: T, u0: T, limits: Option<(T, T)>) -> Result<Self> {
        if !kp.is_finite() {
            return Err(Error::Setting("kp"));
        }
        if !ki.is_finite() {
            return Err(Error::Setting("ki"));
        }
        positive("dt", dt)?;
        check_limits(limits, u0)?;
        Ok(Pi {
            kp,
            ki,
            dt,
            u0,
            limits,
            integral: T::ZERO,
        })
    }

    pub fn reset(&mut self, u0: T) {
        self.u0 = u0;
        self.integral = T::ZERO;
    }

    pub fn step(&mut self, y: T, y_ref: T) -> T {
        let e = y_ref - y;
        let trial = self.integral + e * self.dt;
        let raw = self.u0 + self.kp * e + self.ki * trial;
        match self.limits {
            Some((lo, hi)) if raw < lo || raw > hi => raw.clamp(lo, hi),
            _ => {
                self.integral = trial;
                raw
            }
        }
    }
}

/// The control law of the loop.
#[derive(Debug, Clone)]
pub enum Law<T: Real> {
    Ffdl(FfdlMfac<T>),
    Cfdl(CfdlMfac<T>),
    Pi(Pi<T>),
    /// Keeps the speed in force (the paper's constant-speed contrast).
    Constant,
    /// A law outside the runtime (the simulator's user-written controllers), in rpm and mmHg: the
    /// loop calls [`crate::Hooks::law_step`] and [`crate::Hooks::law_reset`] instead.
    External,
}

impl<T: Real> Law<T> {
    pub fn reset(&mut self, u0: T, y0: T) {
        match self {
            Law::Ffdl(c) => c.reset(u0, y0),
            Law::Cfdl(c) => c.reset(u0, y0),
            Law::Pi(c) => c.reset(u0),
            Law::Constant | Law::External => {}
        }
    }

    /// u(k) from the output `y`, the reference `y_ref` and (for `Constant`) the held output.
    pub fn step(&mut self, y: T, y_ref: T, hold: T) -> T {
        match self {
            Law::Ffdl(c) => c.step(y, y_ref),
            Law::Cfdl(c) => c.step(y, y_ref),
            Law::Pi(c) => c.step(y, y_ref),
            Law::Constant | Law::External => hold,
        }
    }

    pub fn override_last_output(&mut self, u: T) {
        match self {
            Law::Ffdl(c) => c.override_last_output(u),
            Law::Cfdl(c) => c.override_last_output(u),
            Law::Pi(_) | Law::Constant | Law::External => {}
        }
    }

    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Law::Ffdl(_) => "ffdl-mfac",
            Law::Cfdl(_) => "cfdl-mfac",
            Law::Pi(_) => "pi",
            Law::Constant => "constant",
            Law::External => "custom",
        }
    }
}
