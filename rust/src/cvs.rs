//! Lumped-parameter cardiovascular model (Lim et al. 2010 structure, reconstructed in
//! model-reference section 3): ten compliant compartments, four diode valves, two vessel
//! inertances, septum and pericardium, and the HVAD branch of `pump.rs`.
//!
//! Units: mmHg, mL, mL/s, s. State (13 physiological + the cardiac phase):
//! `[V_la, V_lv, V_ao, V_sa, V_sv, V_vc, V_ra, V_rv, V_pa, V_pu, Q_ao, Q_pa, Q_p, phi]`.
//!
//! ```text
//! chamber wall X:  P_X(V, t) = e(t) E_es,X (V - V_d,X) + (1 - e(t)) P_0,X (exp(lambda_X (V - V_0,X)) - 1)
//! septum:          V_lvf = V_lv - V_spt,  V_rvf = V_rv + V_spt,
//!                  P_spt(V_spt) = P_lvf(V_lvf) - P_rvf(V_rvf)   (solved by Newton at every call)
//! pericardium:     P_peri = P_0,pcd (exp(lambda_pcd (V_lv + V_rv - V_0,pcd)) - 1) + P_thor
//! vessels:         P_k = E_k (V_k - V_u,k) (+ P_thor for pa, pu)
//! valves:          Q = max(0, dP / R)      (mitral, aortic, tricuspid, pulmonary)
//! inertances:      L_ao dQ_ao/dt = P_ao - P_sa - R_ao Q_ao,  L_pa dQ_pa/dt = P_pa - P_pu - R_pa Q_pa
//! activation:      e_v = sin^2(pi tau / T_sys) for tau < T_sys, T_sys = T_sys0 - k_sys / T_c (Ursino 1998)
//!                  e_a = sin^2 pulse of length T_a ending at ventricular onset [ASSUMED]
//! phase:           dphi/dt = 1 / T_c(t), a beat starts when phi crosses an integer
//! ```

use crate::params::Params;
use crate::pump;

/// Number of integrated states (13 physiological + phase).
pub const N_STATE: usize = 14;
/// Number of physiological states.
pub const N_PHYS: usize = 13;

/// State indices.
pub mod ix {
    pub const V_LA: usize = 0;
    pub const V_LV: usize = 1;
    pub const V_AO: usize = 2;
    pub const V_SA: usize = 3;
    pub const V_SV: usize = 4;
    pub const V_VC: usize = 5;
    pub const V_RA: usize = 6;
    pub const V_RV: usize = 7;
    pub const V_PA: usize = 8;
    pub const V_PU: usize = 9;
    pub const Q_AO: usize = 10;
    pub const Q_PA: usize = 11;
    pub const Q_P: usize = 12;
    pub const PHASE: usize = 13;
    /// The volume states, whose sum is the circulating blood volume.
    pub const VOLUMES: [usize; 10] = [V_LA, V_LV, V_AO, V_SA, V_SV, V_VC, V_RA, V_RV, V_PA, V_PU];
}

/// External inputs held over one integration step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs {
    /// Pump speed, rpm (ignored when `pump_on` is false).
    pub speed_rpm: f64,
    /// False: clamped branch, Q_p = 0.
    pub pump_on: bool,
    /// External net inflow into each volume compartment, mL/s, indexed like the state
    /// (volume shifts of the scenarios: withdrawal from sa, transfer sv -> ra, ...).
    pub ext_inflow: [f64; 10],
}

impl Inputs {
    #[must_use]
    pub fn pump(speed_rpm: f64) -> Self {
        Inputs {
            speed_rpm,
            pump_on: speed_rpm > 0.0,
            ext_inflow: [0.0; 10],
        }
    }
}

/// Everything observable at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Derived {
    pub p_la: f64,
    pub p_lv: f64,
    pub p_ao: f64,
    pub p_sa: f64,
    pub p_sv: f64,
    pub p_vc: f64,
    pub p_ra: f64,
    pub p_rv: f64,
    pub p_pa: f64,
    pub p_pu: f64,
    pub q_mt: f64,
    pub q_av: f64,
    pub q_tc: f64,
    pub q_pv: f64,
    pub q_p: f64,
    pub v_spt: f64,
    pub e_v: f64,
    pub e_a: f64,
    pub r_suc: f64,
    pub t_c: f64,
}

/// Constants of the right-hand side that depend only on the parameters: the reciprocals of the
/// resistances, inertances and cycle length, and the activation timing. Computed once per parameter
/// set (`Coef::new`), so a right-hand-side call divides only in the septum Newton step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coef {
    inv_r_mt: f64,
    inv_r_av: f64,
    inv_r_tc: f64,
    inv_r_pv: f64,
    inv_r_la: f64,
    inv_r_sa: f64,
    inv_r_sv: f64,
    inv_r_ra: f64,
    pub(crate) inv_l_ao: f64,
    pub(crate) inv_l_pa: f64,
    pub(crate) inv_l_pump: f64,
    inv_t_c: f64,
    /// Systole length T_sys and pi / T_sys.
    t_sys: f64,
    w_sys: f64,
    /// Atrial pulse start (T_c - T_a) and pi / T_a.
    a0: f64,
    w_a: f64,
}

impl Coef {
    #[must_use]
    pub fn new(p: &Params) -> Self {
        let t_sys = p.t_sys0 - p.k_sys / p.t_c;
        Coef {
            inv_r_mt: 1.0 / p.r_mt,
            inv_r_av: 1.0 / p.r_av,
            inv_r_tc: 1.0 / p.r_tc,
            inv_r_pv: 1.0 / p.r_pv,
            inv_r_la: 1.0 / p.r_la,
            inv_r_sa: 1.0 / p.r_sa,
            inv_r_sv: 1.0 / p.r_sv,
            inv_r_ra: 1.0 / p.r_ra,
            inv_l_ao: 1.0 / p.l_ao,
            inv_l_pa: 1.0 / p.l_pa,
            inv_l_pump: 1.0 / pump::branch_inertance(p),
            inv_t_c: 1.0 / p.t_c,
            t_sys,
            w_sys: std::f64::consts::PI / t_sys,
            a0: p.t_c - p.t_a,
            w_a: std::f64::consts::PI / p.t_a,
        }
    }

    /// Ventricular and atrial activation at time-in-beat `tau`: `e_v = sin^2(pi tau / T_sys)` in
    /// systole, `T_sys = T_sys0 - k_sys / T_c` (Ursino 1998), and the atrial sin^2 pulse of length
    /// `T_a` ending at ventricular onset [ASSUMED, docs/model.md].
    #[inline]
    #[must_use]
    pub fn activation(&self, tau: f64) -> (f64, f64) {
        let e_v = if tau < self.t_sys {
            let s = (self.w_sys * tau).sin();
            s * s
        } else {
            0.0
        };
        let e_a = if tau >= self.a0 {
            let s = (self.w_a * (tau - self.a0)).sin();
            s * s
        } else {
            0.0
        };
        (e_v, e_a)
    }
}

/// Chamber wall pressure and its volume derivative, given `x = exp(lambda (v - v0))`.
#[inline]
fn wall_x(e: f64, e_es: f64, vd: f64, p0: f64, lambda: f64, v: f64, x: f64) -> (f64, f64) {
    let p = e * e_es * (v - vd) + (1.0 - e) * p0 * (x - 1.0);
    let dp = e * e_es + (1.0 - e) * p0 * lambda * x;
    (p, dp)
}

/// floor(x) for 0 <= x < 2^53, by truncation.
#[inline]
#[must_use]
#[allow(clippy::cast_possible_truncation, clippy::cast_precision_loss)]
pub fn trunc_nonneg(x: f64) -> f64 {
    debug_assert!(x >= 0.0);
    (x as i64) as f64
}

/// exp(z) for small |z|: a degree-7 Taylor polynomial when |z| < 0.05 (relative error < 1e-15),
/// the library exp otherwise.
#[inline]
fn exp_small(z: f64) -> f64 {
    if z.abs() < 0.05 {
        1.0 + z
            * (1.0
                + z * (0.5
                    + z * (1.0 / 6.0
                        + z * (1.0 / 24.0 + z * (1.0 / 120.0 + z * (1.0 / 720.0 + z / 5040.0))))))
    } else {
        z.exp()
    }
}

/// The last argument and value of one of the model's exponentials. Between consecutive right-hand
/// side calls the arguments move little (a fraction of a mL times lambda), so
/// `exp(z) = exp(z_last) * exp(z - z_last)` with the short polynomial of `exp_small` replaces the
/// library exp. The products carry rounding from call to call; `Cvs` recomputes every cached value
/// exactly every `EXP_REFRESH` calls, which bounds the accumulated relative error near 1e-13.
#[derive(Debug, Clone, Copy)]
struct ExpCache {
    z: f64,
    value: f64,
}

impl ExpCache {
    const EMPTY: ExpCache = ExpCache {
        z: f64::NAN,
        value: f64::NAN,
    };

    #[inline]
    fn exp(&mut self, z: f64) -> f64 {
        let d = z - self.z;
        // NaN (empty cache) fails the comparison and takes the library exp.
        let value = if d.abs() < 0.05 {
            self.value * exp_small(d)
        } else {
            z.exp()
        };
        *self = ExpCache { z, value };
        value
    }
}

/// Right-hand side calls between exact recomputations of the cached exponentials.
const EXP_REFRESH: u32 = 1024;

/// The model: parameters are passed per call; the only state kept is the septum warm start and the
/// cached exponentials (both only speed up the solve: the results agree with a cold start to
/// round-off and the Newton tolerance).
#[derive(Debug, Clone, Copy)]
pub struct Cvs {
    v_spt: f64,
    /// Newton iterations of the most recent septum solve (diagnostics).
    pub last_newton_iters: u32,
    /// exp(lambda (V - V0)) of the septum, LV and RV free walls, pericardium, LA and RA.
    cache: [ExpCache; 6],
    calls: u32,
    /// Sensitivities of the last septum solution, for the next warm start: V_lv, V_rv and e_v of
    /// that solve and dV_spt/dV_lv, -dV_spt/dV_rv, -dV_spt/de_v there (NaN: none yet).
    sens: [f64; 6],
}

impl Default for Cvs {
    fn default() -> Self {
        Cvs {
            v_spt: 5.0,
            last_newton_iters: 0,
            cache: [ExpCache::EMPTY; 6],
            calls: 0,
            sens: [f64::NAN; 6],
        }
    }
}

/// Newton stops when the step is below this (mL). The step is still applied, and Newton's error
/// after it is second order in it: about |lambda| step^2 < 1e-9 mL for the walls' lambda <= 0.1/mL.
const SEPTUM_TOL: f64 = 1e-4;
const SEPTUM_MAX_ITERS: u32 = 50;
const SEPTUM_MAX_STEP: f64 = 20.0;
const C_SPT: usize = 0;
const C_LVF: usize = 1;
const C_RVF: usize = 2;
const C_PCD: usize = 3;
const C_LA: usize = 4;
const C_RA: usize = 5;

impl Cvs {
    /// Solve the septum balance for V_spt by safeguarded Newton, warm-started. Returns
    /// (V_spt, P_lvf, P_rvf). The residual is strictly increasing, so the root is unique.
    /// The three exponentials come from the cache and are then updated multiplicatively by each
    /// Newton step (exp(a + d) = exp(a) exp(d)), so an iteration costs no library exp.
    #[inline]
    fn septum(&mut self, p: &Params, e_v: f64, v_lv: f64, v_rv: f64) -> (f64, f64, f64) {
        // Warm start: the last solution moved along its tangent (implicit function theorem on the
        // balance g(V_spt; V_lv, V_rv, e_v) = 0), so Newton usually needs a single correction.
        let [vl0, vr0, e0, a_l, a_r, a_e] = self.sens;
        let predicted = a_l * (v_lv - vl0) - a_r * (v_rv - vr0) - a_e * (e_v - e0);
        let mut vs = self.v_spt
            + if predicted.is_finite() {
                predicted.clamp(-SEPTUM_MAX_STEP, SEPTUM_MAX_STEP)
            } else {
                0.0
            };
        let mut xs = self.cache[C_SPT].exp(p.lambda_spt * (vs - p.v0_spt));
        let mut xl = self.cache[C_LVF].exp(p.lambda_lvf * (v_lv - vs - p.v0_lvf));
        let mut xr = self.cache[C_RVF].exp(p.lambda_rvf * (v_rv + vs - p.v0_rvf));
        let mut iters = 0;
        loop {
            let (ps, dps) = wall_x(e_v, p.e_es_spt, p.vd_spt, p.p0_spt, p.lambda_spt, vs, xs);
            let (pl, dpl) = wall_x(
                e_v,
                p.e_es_lvf,
                p.vd_lvf,
                p.p0_lvf,
                p.lambda_lvf,
                v_lv - vs,
                xl,
            );
            let (pr, dpr) = wall_x(
                e_v,
                p.e_es_rvf,
                p.vd_rvf,
                p.p0_rvf,
                p.lambda_rvf,
                v_rv + vs,
                xr,
            );
            let g = ps - pl + pr;
            let dg = dps + dpl + dpr;
            let mut step = (g / dg).clamp(-SEPTUM_MAX_STEP, SEPTUM_MAX_STEP);
            iters += 1;
            if !step.is_finite() {
                step = 0.0;
            }
            if step.abs() < SEPTUM_TOL || iters >= SEPTUM_MAX_ITERS {
                self.v_spt = vs - step;
                self.last_newton_iters = iters;
                // dg/de_v at the solution: each wall's active minus passive pressure.
                let ge = (p.e_es_spt * (vs - p.vd_spt) - p.p0_spt * (xs - 1.0))
                    - (p.e_es_lvf * (v_lv - vs - p.vd_lvf) - p.p0_lvf * (xl - 1.0))
                    + (p.e_es_rvf * (v_rv + vs - p.vd_rvf) - p.p0_rvf * (xr - 1.0));
                let inv_dg = 1.0 / dg;
                self.sens = [v_lv, v_rv, e_v, dpl * inv_dg, dpr * inv_dg, ge * inv_dg];
                // The cache keeps the exponentials at vs, where they are exact to round-off.
                self.cache[C_SPT] = ExpCache {
                    z: p.lambda_spt * (vs - p.v0_spt),
                    value: xs,
                };
                self.cache[C_LVF] = ExpCache {
                    z: p.lambda_lvf * (v_lv - vs - p.v0_lvf),
                    value: xl,
                };
                self.cache[C_RVF] = ExpCache {
                    z: p.lambda_rvf * (v_rv + vs - p.v0_rvf),
                    value: xr,
                };
                // First-order correction for the final (small) step keeps the pressures consistent.
                return (vs - step, pl + dpl * step, pr - dpr * step);
            }
            vs -= step;
            xs *= exp_small(-p.lambda_spt * step);
            xl *= exp_small(p.lambda_lvf * step);
            xr *= exp_small(-p.lambda_rvf * step);
        }
    }

    /// Right-hand side: writes dx/dt and returns the observables at (t, x).
    #[inline]
    pub fn rhs(
        &mut self,
        p: &Params,
        x: &[f64; N_STATE],
        u: &Inputs,
        dx: &mut [f64; N_STATE],
    ) -> Derived {
        self.rhs_with(p, &Coef::new(p), x, u, dx)
    }

    /// `rhs` with the parameter constants `c = Coef::new(p)` computed by the caller.
    #[inline]
    pub fn rhs_with(
        &mut self,
        p: &Params,
        c: &Coef,
        x: &[f64; N_STATE],
        u: &Inputs,
        dx: &mut [f64; N_STATE],
    ) -> Derived {
        use ix::{
            PHASE, Q_AO, Q_P, Q_PA, V_AO, V_LA, V_LV, V_PA, V_PU, V_RA, V_RV, V_SA, V_SV, V_VC,
        };
        let t_c = p.t_c;
        let phi = x[PHASE];
        // The phase is >= 0, so truncation is floor (and cheaper than `f64::floor` on baseline x86-64).
        let tau = (phi - trunc_nonneg(phi)) * t_c;
        let (e_v, e_a) = c.activation(tau);

        self.calls += 1;
        if self.calls >= EXP_REFRESH {
            self.calls = 0;
            self.cache = [ExpCache::EMPTY; 6];
        }
        let (v_lv, v_rv) = (x[V_LV], x[V_RV]);
        let (v_spt, p_lvf, p_rvf) = self.septum(p, e_v, v_lv, v_rv);
        let x_pcd = self.cache[C_PCD].exp(p.lambda_pcd * (v_lv + v_rv - p.v0_pcd));
        let p_peri = p.p0_pcd * (x_pcd - 1.0) + p.p_thor;
        let x_la = self.cache[C_LA].exp(p.lambda_la * (x[V_LA] - p.v0_la));
        let x_ra = self.cache[C_RA].exp(p.lambda_ra * (x[V_RA] - p.v0_ra));
        let p_lv = p_lvf + p_peri;
        let p_rv = p_rvf + p_peri;
        let p_la =
            wall_x(e_a, p.e_es_la, p.vd_la, p.p0_la, p.lambda_la, x[V_LA], x_la).0 + p.p_thor;
        let p_ra =
            wall_x(e_a, p.e_es_ra, p.vd_ra, p.p0_ra, p.lambda_ra, x[V_RA], x_ra).0 + p.p_thor;
        let p_ao = p.e_ao * (x[V_AO] - p.vu_ao);
        let p_sa = p.e_sa * (x[V_SA] - p.vu_sa);
        let p_sv = p.e_sv * (x[V_SV] - p.vu_sv);
        let p_vc = p.e_vc * (x[V_VC] - p.vu_vc);
        let p_pa = p.e_pa * (x[V_PA] - p.vu_pa) + p.p_thor;
        let p_pu = p.e_pu * (x[V_PU] - p.vu_pu) + p.p_thor;

        let q_mt = ((p_la - p_lv) * c.inv_r_mt).max(0.0);
        let q_av = ((p_lv - p_ao) * c.inv_r_av).max(0.0);
        let q_tc = ((p_ra - p_rv) * c.inv_r_tc).max(0.0);
        let q_pv = ((p_rv - p_pa) * c.inv_r_pv).max(0.0);
        let q_la_in = (p_pu - p_la) * c.inv_r_la;
        let q_sa = (p_sa - p_sv) * c.inv_r_sa;
        let q_sv = (p_sv - p_vc) * c.inv_r_sv;
        let q_ra_in = (p_vc - p_ra) * c.inv_r_ra;
        let q_ao = x[Q_AO];
        let q_pa = x[Q_PA];

        let (q_p, dq_p, r_suc) = if u.pump_on {
            let (dq, r) = pump::branch_derivative(p, c.inv_l_pump, p_lv, p_ao, x[Q_P], u.speed_rpm);
            (x[Q_P], dq, r)
        } else {
            (0.0, 0.0, pump::suction_resistance(p, p_lv))
        };

        let ext = &u.ext_inflow;
        dx[V_LA] = q_la_in - q_mt + ext[V_LA];
        dx[V_LV] = q_mt - q_av - q_p + ext[V_LV];
        dx[V_AO] = q_av + q_p - q_ao + ext[V_AO];
        dx[V_SA] = q_ao - q_sa + ext[V_SA];
        dx[V_SV] = q_sa - q_sv + ext[V_SV];
        dx[V_VC] = q_sv - q_ra_in + ext[V_VC];
        dx[V_RA] = q_ra_in - q_tc + ext[V_RA];
        dx[V_RV] = q_tc - q_pv + ext[V_RV];
        dx[V_PA] = q_pv - q_pa + ext[V_PA];
        dx[V_PU] = q_pa - q_la_in + ext[V_PU];
        dx[Q_AO] = (p_ao - p_sa - p.r_ao * q_ao) * c.inv_l_ao;
        dx[Q_PA] = (p_pa - p_pu - p.r_pa * q_pa) * c.inv_l_pa;
        dx[Q_P] = dq_p;
        dx[PHASE] = c.inv_t_c;

        Derived {
            p_la,
            p_lv,
            p_ao,
            p_sa,
            p_sv,
            p_vc,
            p_ra,
            p_rv,
            p_pa,
            p_pu,
            q_mt,
            q_av,
            q_tc,
            q_pv,
            q_p,
            v_spt,
            e_v,
            e_a,
            r_suc,
            t_c,
        }
    }
}

/// Initial state (model-reference 3.9): guessed pressures and chamber volumes, vessel volumes from
/// the pressures, and the systemic veins taking up the rest of the total volume. Returns `None` when
/// the remainder would be negative.
#[must_use]
pub fn initial_state(p: &Params) -> Option<[f64; N_STATE]> {
    let mut x = start_volumes(p);
    x[ix::V_SV] = p.v_total - min_v_total(p);
    if x[ix::V_SV] < 0.0 {
        return None;
    }
    Some(x)
}

/// The least `v_total` (mL) from which [`initial_state`] can start `p`: the starting volumes of
/// every compartment but the systemic veins.
#[must_use]
pub fn min_v_total(p: &Params) -> f64 {
    let x = start_volumes(p);
    ix::VOLUMES
        .iter()
        .filter(|&&i| i != ix::V_SV)
        .map(|&i| x[i])
        .sum()
}

/// The start state's volumes but the systemic veins' (left 0): each compartment at its unstressed
/// volume plus the volume of a typical pressure, the chambers at fixed volumes.
fn start_volumes(p: &Params) -> [f64; N_STATE] {
    use ix::{V_AO, V_LA, V_LV, V_PA, V_PU, V_RA, V_RV, V_SA, V_VC};
    let mut x = [0.0; N_STATE];
    x[V_LA] = 60.0;
    x[V_RA] = 60.0;
    x[V_LV] = 120.0;
    x[V_RV] = 120.0;
    x[V_AO] = p.vu_ao + 80.0 / p.e_ao;
    x[V_SA] = p.vu_sa + 80.0 / p.e_sa;
    x[V_VC] = p.vu_vc + 5.0 / p.e_vc;
    x[V_PA] = p.vu_pa + (15.0 - p.p_thor) / p.e_pa;
    x[V_PU] = p.vu_pu + (8.0 - p.p_thor) / p.e_pu;
    x
}

/// Sum of the compartment volumes, mL.
#[inline]
#[must_use]
pub fn total_volume(x: &[f64; N_STATE]) -> f64 {
    ix::VOLUMES.iter().map(|&i| x[i]).sum()
}
