//! HeartWare HVAD pump, cannulae and left suction resistance.
//!
//! Branch equation (model-reference section 4.2, Boes et al. 2019-style structure):
//!
//! ```text
//! (L_in + L_out + L_p) dQ_p/dt = P_lv - P_ao + H(Q_p, w) - (R_in + R_out + R_suc(P_lv)) Q_p
//! H(Q, w) = a w^2 - c w Q - b Q|Q|          [mmHg; w in rpm, Q in mL/s]
//! R_suc   = min(alpha (P_suc - P_lv), R_suc,max)  if P_lv < P_suc, else 0
//! ```
//!
//! The head obeys the affinity law H(k w, k Q) = k^2 H(w, Q) for every a, b, c, and with a, b, c >= 0
//! it falls monotonically with flow at every speed. The suction form is Simaan et al. 2009
//! (alpha = 3.5 s/mL, threshold 1 mmHg); the cap `r_suc_max` bounds the branch decay rate R/L,
//! which classical RK4 must resolve (ETDRK4 takes it exactly; an assumption, see docs/model.md).
//! "Pump off" is a clamped branch: Q_p = 0 and dQ_p/dt = 0 (model-reference 4.4).

use crate::params::Params;

/// Clinical speed range of the HVAD, rpm [SEED].
pub const SPEED_MIN_RPM: f64 = 1800.0;
/// Clinical speed range of the HVAD, rpm [SEED].
pub const SPEED_MAX_RPM: f64 = 4000.0;

/// Static pump head at flow `q` (mL/s) and speed `w` (rpm), mmHg.
#[inline]
#[must_use]
pub fn head(p: &Params, q: f64, w: f64) -> f64 {
    p.hq_a * w * w - p.hq_c * w * q - p.hq_b * q * q.abs()
}

/// Left suction resistance at LV pressure `p_lv`, mmHg*s/mL.
#[inline]
#[must_use]
pub fn suction_resistance(p: &Params, p_lv: f64) -> f64 {
    if p_lv < p.p_suc {
        (p.alpha_suc * (p.p_suc - p_lv)).min(p.r_suc_max)
    } else {
        0.0
    }
}

/// Total branch inertance, mmHg*s^2/mL.
#[inline]
#[must_use]
pub fn branch_inertance(p: &Params) -> f64 {
    p.l_in + p.l_out + p.l_p
}

/// dQ_p/dt of the pump branch (mL/s^2) and the suction resistance in force, given
/// `inv_l = 1 / branch_inertance(p)` (precomputed per parameter set, `cvs::Coef`).
#[inline]
#[must_use]
pub fn branch_derivative(
    p: &Params,
    inv_l: f64,
    p_lv: f64,
    p_ao: f64,
    q: f64,
    w: f64,
) -> (f64, f64) {
    let r_suc = suction_resistance(p, p_lv);
    let dq = (p_lv - p_ao + head(p, q, w) - (p.r_in + p.r_out + r_suc) * q) * inv_l;
    (dq, r_suc)
}

/// Static flow (mL/s) delivered against a pressure difference `dp` = P_out - P_in (mmHg) at speed
/// `w`, through pump + cannulae without suction: solves H(Q, w) - (R_in + R_out) Q = dp, which is
/// monotone in Q, by bisection. Used for HQ curves and calibration checks.
#[must_use]
pub fn static_flow(p: &Params, dp: f64, w: f64, include_cannulae: bool) -> f64 {
    let r = if include_cannulae {
        p.r_in + p.r_out
    } else {
        0.0
    };
    let g = |q: f64| head(p, q, w) - r * q - dp;
    let (mut lo, mut hi) = (-2000.0_f64, 2000.0_f64);
    if g(lo) < 0.0 {
        return lo;
    }
    if g(hi) > 0.0 {
        return hi;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact values are the point of these checks
mod tests {
    use super::*;
    use crate::params::Preset;

    #[test]
    fn affinity_law_and_monotone() {
        for preset in [Preset::ReferenceTable1, Preset::Default] {
            let p = preset.params();
            for &w in &[1800.0, 2400.0, 3000.0, 4000.0] {
                let mut last = f64::INFINITY;
                for i in -50..200 {
                    let q = f64::from(i);
                    let h = head(&p, q, w);
                    assert!(h < last, "head must fall with flow");
                    last = h;
                    let k = 1.3;
                    let hk = head(&p, k * q, k * w);
                    assert!((hk - k * k * h).abs() < 1e-9 * (1.0 + h.abs()));
                }
            }
        }
    }

    #[test]
    fn reference_hq_table_point() {
        // model-reference 4.2 table: 3000 rpm, 4 L/min -> 102.9 mmHg (pump alone).
        let p = Preset::ReferenceTable1.params();
        let h = head(&p, 4.0 * 1000.0 / 60.0, 3000.0);
        assert!((h - 102.9).abs() < 0.05, "{h}");
        let q = static_flow(&p, h, 3000.0, false);
        assert!((q - 4000.0 / 60.0).abs() < 1e-6);
    }

    #[test]
    fn suction_resistance_form() {
        let p = Preset::ReferenceTable1.params();
        assert_eq!(suction_resistance(&p, 5.0), 0.0);
        assert!((suction_resistance(&p, 0.0) - 3.5).abs() < 1e-12);
        assert_eq!(suction_resistance(&p, -1e6), p.r_suc_max);
    }
}
