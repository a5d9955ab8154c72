//! Scenario schedules as data, applied inside the integration loop (no callback per step).
//!
//! A schedule is a list of parameter changes and volume shifts:
//!
//! ```text
//! step:         p(t) = p_before                     t < t0;   p_after        t >= t0
//! first order:  p(t) = p_after + (p_before - p_after) exp(-(t - t0) / tau)   t >= t0
//! volume shift: q(t) = (V / tau) exp(-(t - t0) / tau)  mL/s from one compartment to another
//!               (or out of / into the circulation); integral over t >= t0 is V
//! ```
//!
//! Targets are absolute values or factors of the value just before the change (so "heart rate x 4/3"
//! works for a randomised patient). Table II scenarios are built from these in Python
//! (`lvadcore.scenarios`); the same data model is what users write in TOML.

use crate::cvs::ix;
use crate::error::{Error, Result};
use crate::params::{index_of, Params, PARAM_SPECS};

/// Time course of a change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    Step,
    FirstOrder { tau: f64 },
}

/// Target of a parameter change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    Absolute(f64),
    Factor(f64),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamChange {
    pub param: usize,
    pub t0: f64,
    pub target: Target,
    pub profile: Profile,
}

/// A compartment of the circulation, or outside it.
pub const COMPARTMENTS: [&str; 10] = ["la", "lv", "ao", "sa", "sv", "vc", "ra", "rv", "pa", "pu"];

/// Index into the state of a compartment name; "outside" gives None.
pub fn compartment(name: &str) -> Result<Option<usize>> {
    if name == "outside" {
        return Ok(None);
    }
    COMPARTMENTS
        .iter()
        .position(|c| *c == name)
        .map(|i| Some(ix::VOLUMES[i]))
        .ok_or_else(|| Error::UnknownName {
            kind: "compartment",
            name: name.to_owned(),
            known: format!("{}, outside", COMPARTMENTS.join(", ")),
        })
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VolumeShift {
    pub from: Option<usize>,
    pub to: Option<usize>,
    pub volume_ml: f64,
    pub t0: f64,
    pub tau: f64,
}

/// A parameter change as plain data: `(name, t0, "absolute" | "factor", value, tau or 0 for a step)`.
pub type ChangeSpec = (String, f64, String, f64, f64);
/// A volume shift as plain data: `(from, to, volume_ml, t0, tau)`.
pub type ShiftSpec = (String, String, f64, f64, f64);

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Schedule {
    changes: Vec<ParamChange>,
    shifts: Vec<VolumeShift>,
}

/// Times within this of a change's start count as at or after it, so a change placed on the sample
/// grid is seen by the whole step that starts there despite rounding of `i / fs + j h`.
pub const T_EPS: f64 = 1e-9;

fn first_order(t: f64, t0: f64, tau: f64) -> f64 {
    // Fraction of the change completed at t.
    if t < t0 - T_EPS {
        0.0
    } else {
        1.0 - (-(t - t0).max(0.0) / tau).exp()
    }
}

impl Schedule {
    #[must_use]
    pub fn new() -> Self {
        Schedule::default()
    }

    /// A schedule from plain data: changes `(name, t0, kind, value, tau)` with kind "absolute" or
    /// "factor" and `tau = 0` for a step; shifts `(from, to, volume_ml, t0, tau)`.
    pub fn from_specs(changes: &[ChangeSpec], shifts: &[ShiftSpec]) -> Result<Self> {
        let mut s = Schedule::new();
        for (name, t0, kind, value, tau) in changes {
            let target = match kind.as_str() {
                "absolute" => Target::Absolute(*value),
                "factor" => Target::Factor(*value),
                other => {
                    return Err(Error::UnknownName {
                        kind: "change kind",
                        name: other.into(),
                        known: "absolute, factor".into(),
                    })
                }
            };
            let profile = if *tau == 0.0 {
                Profile::Step
            } else {
                Profile::FirstOrder { tau: *tau }
            };
            s.add_change(name, *t0, target, profile)?;
        }
        for (from, to, vol, t0, tau) in shifts {
            s.add_shift(from, to, *vol, *t0, *tau)?;
        }
        Ok(s)
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.changes.is_empty() && self.shifts.is_empty()
    }

    /// Add a parameter change; validates the name, the time, the target and tau.
    pub fn add_change(
        &mut self,
        name: &str,
        t0: f64,
        target: Target,
        profile: Profile,
    ) -> Result<()> {
        let param = index_of(name)?;
        if !t0.is_finite() || t0 < 0.0 {
            return Err(Error::invalid("t0", t0, "finite, >= 0 s"));
        }
        match target {
            Target::Absolute(v) => {
                let s = &PARAM_SPECS[param];
                if !v.is_finite() || v < s.min || v > s.max {
                    return Err(Error::invalid(
                        format!("{name}.value"),
                        v,
                        format!("finite, {} <= value <= {} {}", s.min, s.max, s.unit),
                    ));
                }
            }
            Target::Factor(f) => {
                if !f.is_finite() || f <= 0.0 || f > 100.0 {
                    return Err(Error::invalid(
                        format!("{name}.factor"),
                        f,
                        "finite, 0 < factor <= 100",
                    ));
                }
            }
        }
        if let Profile::FirstOrder { tau } = profile {
            if !tau.is_finite() || tau <= 0.0 {
                return Err(Error::invalid("tau", tau, "finite, > 0 s"));
            }
        }
        self.changes.push(ParamChange {
            param,
            t0,
            target,
            profile,
        });
        self.changes.sort_by(|a, b| a.t0.total_cmp(&b.t0));
        Ok(())
    }

    /// Add a volume shift of `volume_ml` from `from` to `to` ("outside" for either end).
    pub fn add_shift(
        &mut self,
        from: &str,
        to: &str,
        volume_ml: f64,
        t0: f64,
        tau: f64,
    ) -> Result<()> {
        let (f, t) = (compartment(from)?, compartment(to)?);
        if f == t {
            return Err(Error::Format {
                field: "volume_shift".into(),
                message: format!("'from' and 'to' are the same ({from})"),
            });
        }
        if !volume_ml.is_finite() || volume_ml.abs() > 5000.0 {
            return Err(Error::invalid(
                "volume_ml",
                volume_ml,
                "finite, |volume| <= 5000 mL",
            ));
        }
        if !t0.is_finite() || t0 < 0.0 {
            return Err(Error::invalid("t0", t0, "finite, >= 0 s"));
        }
        if !tau.is_finite() || tau <= 0.0 {
            return Err(Error::invalid("tau", tau, "finite, > 0 s"));
        }
        self.shifts.push(VolumeShift {
            from: f,
            to: t,
            volume_ml,
            t0,
            tau,
        });
        Ok(())
    }

    /// Parameters at time `t` (base values with every change applied in time order).
    pub fn params_at(&self, base: &Params, t: f64, out: &mut Params) {
        *out = *base;
        self.apply_changes(t, out);
    }

    /// `params_at` for an `out` that already equals `base` in every parameter this schedule does
    /// not change (any earlier result of `params_at` or `refresh_params` for the same base): only the
    /// changed parameters are rewritten, instead of copying the whole set.
    pub fn refresh_params(&self, base: &Params, t: f64, out: &mut Params) {
        self.copy_changed(base, out);
        self.apply_changes(t, out);
    }

    /// Copy the changed parameters of `from` into `to` (both results of `params_at` or
    /// `refresh_params` for the same base), which then equals `from`.
    pub fn copy_changed(&self, from: &Params, to: &mut Params) {
        for c in &self.changes {
            if let (Some(slot), Some(v)) = (to.slot_mut(c.param), from.slot(c.param)) {
                *slot = v;
            }
        }
    }

    fn apply_changes(&self, t: f64, out: &mut Params) {
        for c in &self.changes {
            if t < c.t0 - T_EPS {
                break;
            }
            let Some(slot) = out.slot_mut(c.param) else {
                continue;
            };
            let before = *slot;
            let after = match c.target {
                Target::Absolute(v) => v,
                Target::Factor(f) => before * f,
            };
            *slot = match c.profile {
                Profile::Step => after,
                Profile::FirstOrder { tau } => {
                    before + (after - before) * first_order(t, c.t0, tau)
                }
            };
        }
    }

    /// Parameters with every change completed (for stability limits and validation).
    #[must_use]
    pub fn params_final(&self, base: &Params) -> Params {
        let mut p = *base;
        self.params_at(base, f64::MAX / 4.0, &mut p);
        p
    }

    /// External inflow per volume compartment at time `t`, mL/s.
    pub fn inflow_at(&self, t: f64, ext: &mut [f64; 10]) {
        *ext = [0.0; 10];
        for s in &self.shifts {
            if t < s.t0 - T_EPS {
                continue;
            }
            let q = s.volume_ml / s.tau * (-(t - s.t0).max(0.0) / s.tau).exp();
            if let Some(i) = s.from {
                ext[i] -= q;
            }
            if let Some(i) = s.to {
                ext[i] += q;
            }
        }
    }

    /// Net volume added to the circulation by time `t` (exact integral of the shifts), mL.
    #[must_use]
    pub fn net_added_volume(&self, t: f64) -> f64 {
        self.shifts
            .iter()
            .map(|s| {
                let frac = first_order(t, s.t0, s.tau);
                let sign =
                    f64::from(u8::from(s.to.is_some())) - f64::from(u8::from(s.from.is_some()));
                sign * s.volume_ml * frac
            })
            .sum()
    }

    #[must_use]
    pub fn changes(&self) -> &[ParamChange] {
        &self.changes
    }

    #[must_use]
    pub fn shifts(&self) -> &[VolumeShift] {
        &self.shifts
    }

    #[must_use]
    pub fn has_shifts(&self) -> bool {
        !self.shifts.is_empty()
    }

    /// The time from which `params_at` no longer changes: the last step change's time, or infinity
    /// when a first-order change is scheduled (it approaches its target without reaching it);
    /// minus infinity without changes.
    #[must_use]
    pub fn params_settled_at(&self) -> f64 {
        self.changes
            .iter()
            .map(|c| match c.profile {
                Profile::Step => c.t0,
                Profile::FirstOrder { .. } => f64::INFINITY,
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact values are the point of these checks
mod tests {
    use super::*;
    use crate::params::Preset;

    #[test]
    fn step_and_first_order() {
        let base = Preset::ReferenceTable1.params();
        let mut s = Schedule::new();
        s.add_change("r_sa", 70.0, Target::Absolute(0.45), Profile::Step)
            .unwrap();
        s.add_change(
            "t_c",
            70.0,
            Target::Factor(0.75),
            Profile::FirstOrder { tau: 10.0 },
        )
        .unwrap();
        let mut p = base;
        s.params_at(&base, 69.999, &mut p);
        assert_eq!(p.r_sa, base.r_sa);
        s.params_at(&base, 80.0, &mut p);
        assert_eq!(p.r_sa, 0.45);
        let expect = 0.75 + 0.25 * (-1.0_f64).exp();
        assert!((p.t_c - expect).abs() < 1e-12);
        assert!(s
            .add_change("nope", 1.0, Target::Factor(1.0), Profile::Step)
            .is_err());
        assert!(s
            .add_change("r_sa", f64::NAN, Target::Factor(1.0), Profile::Step)
            .is_err());
    }

    #[test]
    fn shift_integral() {
        let mut s = Schedule::new();
        s.add_shift("sa", "outside", 300.0, 70.0, 10.0).unwrap();
        assert!((s.net_added_volume(1e9) + 300.0).abs() < 1e-9);
        let mut ext = [0.0; 10];
        s.inflow_at(70.0, &mut ext);
        assert!((ext[ix::V_SA] + 30.0).abs() < 1e-12);
        assert!(s.add_shift("sa", "sa", 1.0, 0.0, 1.0).is_err());
        assert!(s.add_shift("xx", "sa", 1.0, 0.0, 1.0).is_err());
    }
}
