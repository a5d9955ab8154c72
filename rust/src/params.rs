//! The named patient and device parameters: symbol, unit, nominal value, allowed range and source,
//! each defined exactly once. Python reads names, units and order from here through `_core`.
//!
//! Nominal values are those of the reconstruction reference (`shared/model-reference.md`):
//! the 43 parameters of Table I of Fetanat et al. 2021 ([SEED]) verbatim, plus the values the
//! table lacks (septum and pericardium from Smith et al. 2004, activation timing from Ursino 1998,
//! pump and cannulae as assumed in reference section 4). The calibrated default preset
//! (`Preset::Default`) changes a documented subset; see `docs/model.md`.

use crate::error::{Error, Result};

/// Static description of one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSpec {
    /// snake_case name following the paper's symbol (`e_es_lvf`).
    pub name: &'static str,
    /// Unit in the internal unit system (mmHg, mL, s, rpm).
    pub unit: &'static str,
    /// Reference value (Table I for the 43, model-reference otherwise).
    pub nominal: f64,
    /// Smallest allowed value (inclusive).
    pub min: f64,
    /// Largest allowed value (inclusive).
    pub max: f64,
    /// Row number in Table I of the paper (1..=43), or 0 for parameters the table lacks.
    pub table1: u8,
    /// Provenance tag and source.
    pub source: &'static str,
    /// One-line description.
    pub description: &'static str,
}

macro_rules! define_params {
    ($( $field:ident [$unit:literal] = $nominal:expr, range($lo:expr, $hi:expr), t1 = $t1:expr,
        $source:literal, $desc:literal; )*) => {
        /// All model parameters of one patient + device, in internal units.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub struct Params { $( #[doc = $desc] pub $field: f64, )* }

        /// Every parameter's static description, in canonical order.
        pub const PARAM_SPECS: &[ParamSpec] = &[ $( ParamSpec {
            name: stringify!($field), unit: $unit, nominal: $nominal, min: $lo, max: $hi,
            table1: $t1, source: $source, description: $desc,
        }, )* ];

        impl Params {
            /// The reference values (model-reference Preset A: Table I verbatim).
            #[must_use]
            pub const fn reference() -> Self { Params { $( $field: $nominal, )* } }

            /// Values in canonical order.
            #[must_use]
            pub fn to_vec(&self) -> Vec<f64> { vec![ $( self.$field, )* ] }

            /// Build from values in canonical order, validating each.
            pub fn from_slice(values: &[f64]) -> Result<Self> {
                if values.len() != PARAM_SPECS.len() {
                    return Err(Error::Shape {
                        field: "params".into(),
                        expected: format!("{} values in canonical order", PARAM_SPECS.len()),
                        got: values.len(),
                    });
                }
                let mut it = values.iter().copied();
                let p = Params { $( $field: it.next().unwrap_or(f64::NAN), )* };
                p.validate()?;
                Ok(p)
            }

            /// Mutable access by canonical index.
            pub fn slot_mut(&mut self, index: usize) -> Option<&mut f64> {
                let mut i = 0usize;
                $( if i == index { return Some(&mut self.$field); } i += 1; )*
                let _ = i;
                None
            }

            /// Read by canonical index.
            #[must_use]
            pub fn slot(&self, index: usize) -> Option<f64> {
                let mut i = 0usize;
                $( if i == index { return Some(self.$field); } i += 1; )*
                let _ = i;
                None
            }
        }
    };
}

define_params! {
    // ---- Table I of the paper (43), verbatim [SEED] ----
    e_es_lvf ["mmHg/mL"] = 3.54, range(0.01, 20.0), t1 = 1, "[SEED] Table I", "LV free-wall end-systolic elastance";
    e_es_rvf ["mmHg/mL"] = 1.75, range(0.01, 20.0), t1 = 2, "[SEED] Table I", "RV free-wall end-systolic elastance";
    e_ao ["mmHg/mL"] = 1.04, range(0.01, 20.0), t1 = 3, "[SEED] Table I", "Aortic elastance";
    e_es_la ["mmHg/mL"] = 0.2, range(0.001, 10.0), t1 = 4, "[SEED] Table I", "LA end-systolic elastance";
    e_es_ra ["mmHg/mL"] = 0.2, range(0.001, 10.0), t1 = 5, "[SEED] Table I", "RA end-systolic elastance";
    e_pa ["mmHg/mL"] = 0.15, range(0.001, 10.0), t1 = 6, "[SEED] Table I", "Pulmonary arterial elastance";
    e_pu ["mmHg/mL"] = 0.04, range(0.001, 10.0), t1 = 7, "[SEED] Table I", "Pulmonary venous elastance";
    e_sa ["mmHg/mL"] = 0.37, range(0.001, 10.0), t1 = 8, "[SEED] Table I", "Systemic arterial elastance";
    e_sv ["mmHg/mL"] = 0.013, range(0.0001, 10.0), t1 = 9, "[SEED] Table I", "Systemic venous elastance";
    e_vc ["mmHg/mL"] = 0.03, range(0.0001, 10.0), t1 = 10, "[SEED] Table I", "Vena cava elastance";
    r_ao ["mmHg*s/mL"] = 0.2, range(0.001, 10.0), t1 = 11, "[SEED] Table I", "Aortic resistance (ao -> sa, in series with l_ao)";
    r_ra ["mmHg*s/mL"] = 0.012, range(0.0005, 10.0), t1 = 12, "[SEED] Table I; read as vc -> ra [ASSUMED]", "Right atrium inflow resistance";
    r_pv ["mmHg*s/mL"] = 0.02, range(0.0005, 10.0), t1 = 13, "[SEED] Table I", "Pulmonary valve resistance";
    r_sv ["mmHg*s/mL"] = 0.12, range(0.001, 10.0), t1 = 14, "[SEED] Table I", "Systemic venous resistance (sv -> vc)";
    t_c ["s"] = 1.0, range(0.25, 3.0), t1 = 15, "[SEED] Table I; HR = 60/t_c", "Cardiac period (heart rate coefficient)";
    t_sys0 ["s"] = 0.5, range(0.1, 1.5), t1 = 16, "[SEED] Table I; Ursino 1998 form [KNOW]", "Maximum systolic duration";
    v0_la ["mL"] = 20.0, range(0.0, 500.0), t1 = 17, "[SEED] Table I", "LA end-diastolic volume at zero pressure";
    v0_lvf ["mL"] = 40.0, range(0.0, 500.0), t1 = 18, "[SEED] Table I", "LV end-diastolic volume at zero pressure";
    v0_ra ["mL"] = 20.0, range(0.0, 500.0), t1 = 19, "[SEED] Table I", "RA end-diastolic volume at zero pressure";
    v0_rvf ["mL"] = 50.0, range(0.0, 500.0), t1 = 20, "[SEED] Table I", "RV end-diastolic volume at zero pressure";
    vd_la ["mL"] = 10.0, range(0.0, 500.0), t1 = 21, "[SEED] Table I", "LA end-systolic volume at zero pressure";
    vd_lvf ["mL"] = 16.77, range(0.0, 500.0), t1 = 22, "[SEED] Table I", "LV end-systolic volume at zero pressure";
    vd_ra ["mL"] = 10.0, range(0.0, 500.0), t1 = 23, "[SEED] Table I", "RA end-systolic volume at zero pressure";
    vd_rvf ["mL"] = 40.0, range(0.0, 500.0), t1 = 24, "[SEED] Table I", "RV end-systolic volume at zero pressure";
    r_mt ["mmHg*s/mL"] = 0.01, range(0.0005, 10.0), t1 = 25, "[SEED] Table I", "Mitral valve forward resistance";
    r_av ["mmHg*s/mL"] = 0.02, range(0.0005, 10.0), t1 = 26, "[SEED] Table I", "Aortic valve forward resistance";
    vu_ao ["mL"] = 230.88, range(0.0, 5000.0), t1 = 27, "[SEED] Table I", "Aortic unstressed volume";
    vu_pa ["mL"] = 91.67, range(0.0, 5000.0), t1 = 28, "[SEED] Table I", "Pulmonary arterial unstressed volume";
    vu_pu ["mL"] = 132.39, range(0.0, 5000.0), t1 = 29, "[SEED] Table I", "Pulmonary venous unstressed volume";
    vu_sa ["mL"] = 231.04, range(0.0, 5000.0), t1 = 30, "[SEED] Table I", "Systemic arterial unstressed volume";
    vu_sv ["mL"] = 1976.1, range(0.0, 10000.0), t1 = 31, "[SEED] Table I", "Systemic venous unstressed volume";
    vu_vc ["mL"] = 136.17, range(0.0, 5000.0), t1 = 32, "[SEED] Table I", "Vena cava unstressed volume";
    p0_la ["mmHg"] = 0.5, range(0.001, 50.0), t1 = 33, "[SEED] Table I", "LA end-diastolic stiffness scaling term";
    p0_lvf ["mmHg"] = 0.98, range(0.001, 50.0), t1 = 34, "[SEED] Table I", "LV end-diastolic stiffness scaling term";
    p0_ra ["mmHg"] = 0.5, range(0.001, 50.0), t1 = 35, "[SEED] Table I", "RA end-diastolic stiffness scaling term";
    p0_rvf ["mmHg"] = 0.91, range(0.001, 50.0), t1 = 36, "[SEED] Table I", "RV end-diastolic stiffness scaling term";
    v_total ["mL"] = 5200.0, range(1000.0, 12000.0), t1 = 37, "[SEED] Table I", "Total blood volume";
    lambda_la ["1/mL"] = 0.025, range(0.0001, 1.0), t1 = 38, "[SEED] Table I", "LA end-diastolic stiffness coefficient";
    lambda_lvf ["1/mL"] = 0.028, range(0.0001, 1.0), t1 = 39, "[SEED] Table I", "LV end-diastolic stiffness coefficient";
    lambda_ra ["1/mL"] = 0.025, range(0.0001, 1.0), t1 = 40, "[SEED] Table I", "RA end-diastolic stiffness coefficient";
    lambda_rvf ["1/mL"] = 0.028, range(0.0001, 1.0), t1 = 41, "[SEED] Table I", "RV end-diastolic stiffness coefficient";
    l_ao ["mmHg*s^2/mL"] = 1.0e-4, range(1.0e-6, 0.1), t1 = 42, "[SEED] Table I", "Aortic inertance (ao -> sa)";
    l_pa ["mmHg*s^2/mL"] = 7.7e-5, range(1.0e-6, 0.1), t1 = 43, "[SEED] Table I", "Pulmonary arterial inertance (pa -> pu)";
    // ---- Circulation values the table lacks ----
    r_sa ["mmHg*s/mL"] = 0.9751, range(0.01, 20.0), t1 = 0, "[SEED] Table II baseline 1300 dyn*s/cm^5", "Systemic arterial (peripheral) resistance";
    r_pa ["mmHg*s/mL"] = 0.0750, range(0.001, 10.0), t1 = 0, "[SEED] Table II baseline 100 dyn*s/cm^5", "Pulmonary arterial resistance";
    p_thor ["mmHg"] = -4.0, range(-20.0, 20.0), t1 = 0, "[SEED] closed chest", "Intrathoracic pressure (pa, pu, atria, pericardium)";
    r_la ["mmHg*s/mL"] = 0.012, range(0.0005, 10.0), t1 = 0, "[ASSUMED] by symmetry with r_ra", "Left atrium inflow resistance (pu -> la)";
    r_tc ["mmHg*s/mL"] = 0.01, range(0.0005, 10.0), t1 = 0, "[ASSUMED] equal to r_mt", "Tricuspid valve forward resistance";
    e_es_spt ["mmHg/mL"] = 48.754, range(0.1, 500.0), t1 = 0, "[KNOW] Smith et al. 2004", "Septum end-systolic elastance";
    vd_spt ["mL"] = 2.0, range(-50.0, 50.0), t1 = 0, "[KNOW] Smith et al. 2004", "Septum end-systolic volume at zero pressure";
    p0_spt ["mmHg"] = 1.1101, range(0.001, 50.0), t1 = 0, "[KNOW] Smith et al. 2004", "Septum end-diastolic stiffness scaling term";
    lambda_spt ["1/mL"] = 0.435, range(0.001, 5.0), t1 = 0, "[KNOW] Smith et al. 2004", "Septum end-diastolic stiffness coefficient";
    v0_spt ["mL"] = 2.0, range(-50.0, 50.0), t1 = 0, "[KNOW] Smith et al. 2004", "Septum end-diastolic volume at zero pressure";
    p0_pcd ["mmHg"] = 0.5003, range(0.001, 50.0), t1 = 0, "[KNOW] Smith et al. 2004", "Pericardium stiffness scaling term";
    v0_pcd ["mL"] = 200.0, range(0.0, 2000.0), t1 = 0, "[KNOW] Smith et al. 2004", "Pericardium volume at zero pressure";
    lambda_pcd ["1/mL"] = 0.03, range(0.0001, 1.0), t1 = 0, "[KNOW] Smith et al. 2004", "Pericardium stiffness coefficient";
    k_sys ["s^2"] = 0.075, range(0.0, 0.5), t1 = 0, "[KNOW] Ursino 1998: t_sys = t_sys0 - k_sys/t_c", "Systolic duration heart-rate coefficient";
    t_a ["s"] = 0.16, range(0.01, 0.6), t1 = 0, "[ASSUMED] atrial sin^2 pulse ending at ventricular onset", "Atrial contraction duration";
    // ---- HVAD pump, cannulae and suction (reference section 4) ----
    hq_a ["mmHg/rpm^2"] = 1.25e-5, range(1.0e-7, 1.0e-3), t1 = 0, "[ASSUMED] reference 4.2; H = a w^2 - c w Q - b Q|Q|", "Pump shut-off head coefficient";
    hq_b ["mmHg/(mL/s)^2"] = 2.16e-3, range(0.0, 1.0), t1 = 0, "[ASSUMED] reference 4.2 (0.6 mmHg/(L/min)^2)", "Pump quadratic head-loss coefficient";
    hq_c ["mmHg/(rpm*mL/s)"] = 0.0, range(0.0, 1.0e-2), t1 = 0, "[ASSUMED] affinity-law linear term, 0 in the reference", "Pump linear head-slope coefficient";
    r_in ["mmHg*s/mL"] = 0.005, range(0.0, 10.0), t1 = 0, "[ASSUMED] reference 4.2", "Inflow cannula resistance";
    l_in ["mmHg*s^2/mL"] = 0.0025, range(0.0, 1.0), t1 = 0, "[ASSUMED] reference 4.2", "Inflow cannula inertance";
    r_out ["mmHg*s/mL"] = 0.025, range(0.0, 10.0), t1 = 0, "[ASSUMED] reference 4.2", "Outflow graft resistance";
    l_out ["mmHg*s^2/mL"] = 0.020, range(0.0, 1.0), t1 = 0, "[ASSUMED] reference 4.2", "Outflow graft inertance";
    l_p ["mmHg*s^2/mL"] = 0.005, range(0.0, 1.0), t1 = 0, "[ASSUMED] reference 4.2", "Fluid inertance inside the pump";
    alpha_suc ["s/mL"] = 3.5, range(0.0, 100.0), t1 = 0, "[KNOW] Simaan et al. 2009", "Suction resistance slope below the threshold";
    p_suc ["mmHg"] = 1.0, range(-20.0, 20.0), t1 = 0, "[KNOW] Simaan et al. 2009", "LV pressure below which suction resistance appears";
    r_suc_max ["mmHg*s/mL"] = 50.0, range(0.1, 1000.0), t1 = 0, "[ASSUMED] numerical cap, see docs/model.md", "Upper bound of the suction resistance";
}

/// Number of parameters.
pub const N_PARAMS: usize = PARAM_SPECS.len();

/// Canonical index of a parameter name.
pub fn index_of(name: &str) -> Result<usize> {
    PARAM_SPECS
        .iter()
        .position(|s| s.name == name)
        .ok_or_else(|| Error::UnknownName {
            kind: "parameter",
            name: name.to_owned(),
            known: "see lvadcore.parameter_table()".into(),
        })
}

impl Params {
    /// Check every value is finite and inside its allowed range, plus cross-parameter constraints.
    pub fn validate(&self) -> Result<()> {
        for (i, spec) in PARAM_SPECS.iter().enumerate() {
            let v = self.slot(i).unwrap_or(f64::NAN);
            if !v.is_finite() || v < spec.min || v > spec.max {
                return Err(Error::invalid(
                    spec.name,
                    v,
                    format!(
                        "finite, {} <= value <= {} {}",
                        spec.min, spec.max, spec.unit
                    ),
                ));
            }
        }
        // Systole and atrial contraction must each fit in the cycle. At high heart rates the atrial
        // pulse (which ends at ventricular onset) may overlap the end of the previous systole; that
        // is allowed (exercise at t_c x 0.75 reaches it for some +/-20 % patients).
        let t_sys = self.t_sys0 - self.k_sys / self.t_c;
        if t_sys <= 0.05 || t_sys >= self.t_c || self.t_a >= self.t_c {
            return Err(Error::invalid(
                "t_c (with t_sys0, k_sys, t_a)",
                self.t_c,
                format!(
                    "a cycle longer than systole (t_sys0 - k_sys/t_c = {t_sys:.3} s, which must exceed \
                     0.05 s) and than atrial contraction (t_a = {} s)",
                    self.t_a
                ),
            ));
        }
        Ok(())
    }

    /// Set a parameter by name, validating the value against its range.
    pub fn set(&mut self, name: &str, value: f64) -> Result<()> {
        let i = index_of(name)?;
        let spec = &PARAM_SPECS[i];
        if !value.is_finite() || value < spec.min || value > spec.max {
            return Err(Error::invalid(
                spec.name,
                value,
                format!(
                    "finite, {} <= value <= {} {}",
                    spec.min, spec.max, spec.unit
                ),
            ));
        }
        if let Some(slot) = self.slot_mut(i) {
            *slot = value;
        }
        Ok(())
    }

    /// Read a parameter by name.
    pub fn get(&self, name: &str) -> Result<f64> {
        let i = index_of(name)?;
        Ok(self.slot(i).unwrap_or(f64::NAN))
    }
}

/// Named parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// Model-reference Preset A: every value exactly as in the reference (Table I verbatim).
    ReferenceTable1,
    /// Model-reference Preset B: Preset A with `e_es_lvf` = 0.71 mmHg/mL (Lim-style failing LV).
    ReferenceLvhf,
    /// The calibrated default (docs/model.md, "Fidelity calibration").
    Default,
    /// The default with less stressed blood volume ([`PAPER_LEVEL_V_TOTAL`]), so that a training
    /// cohort's preloads average what the paper's Table III implies (docs/model.md, "Preload level").
    PaperLevel,
}

/// `v_total` of [`Preset::PaperLevel`], mL. The paper's RPC and CV put the mean preload of every
/// one of its ten validation folds at 5.76-5.85 mmHg; with the default's 4500 mL a training-protocol
/// cohort of 2400 patients averages 9.62 mmHg, with 4100 mL 6.04 mmHg (docs/model.md).
pub const PAPER_LEVEL_V_TOTAL: f64 = 4100.0;

/// Preset names accepted by [`Preset::from_name`], in display order.
pub const PRESET_NAMES: &[&str] = &[
    "default",
    "reference-table1",
    "reference-lvhf",
    "paper-level",
];

impl Preset {
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "reference-table1" => Ok(Preset::ReferenceTable1),
            "reference-lvhf" => Ok(Preset::ReferenceLvhf),
            "default" => Ok(Preset::Default),
            "paper-level" => Ok(Preset::PaperLevel),
            _ => Err(Error::UnknownName {
                kind: "preset",
                name: name.to_owned(),
                known: PRESET_NAMES.join(", "),
            }),
        }
    }

    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Preset::ReferenceTable1 => "reference-table1",
            Preset::ReferenceLvhf => "reference-lvhf",
            Preset::Default => "default",
            Preset::PaperLevel => "paper-level",
        }
    }

    /// The parameter values of this preset.
    #[must_use]
    pub fn params(self) -> Params {
        let mut p = Params::reference();
        match self {
            Preset::ReferenceTable1 => {}
            Preset::ReferenceLvhf => p.e_es_lvf = 0.71,
            Preset::Default => apply_calibration(&mut p),
            Preset::PaperLevel => {
                apply_calibration(&mut p);
                p.v_total = PAPER_LEVEL_V_TOTAL;
            }
        }
        p
    }
}

/// The fidelity calibration of `docs/model.md`: each change, with its reason. Every other value is
/// the reference value.
fn apply_calibration(p: &mut Params) {
    // Failing LV: Lim-style HF contractility, 0.20 x Table I (reference 3.10, Preset B).
    p.e_es_lvf = 0.71;
    // Series resistances outside R_sa: with Table I's 0.2 + 0.12 mmHg*s/mL the total SVR is
    // 1.31 mmHg*s/mL and CO >= 4 L/min with MAP <= 90 mmHg is infeasible (reference 3.10). Aortic
    // characteristic impedance (Westerhof) and a small-vein resistance of the size used by Ursino
    // 1998 make R_sa (1300 dyn*s/cm^5, Table II) the dominant part of SVR, as the paper states.
    p.r_ao = 0.045;
    p.r_sv = 0.04;
    // HVAD HQ: shut-off head ~101 mmHg at 2600 rpm and ~127 mmHg at 3000 rpm (H0 ~ w^2), full
    // support (5 L/min) at 2600 rpm (Boes et al. 2019 as quoted in public simulator code), slope
    // ~ -0.1 to -0.2 L/min per mmHg near 80 mmHg: a = 1.45e-5 mmHg/rpm^2, b = 1.1 mmHg/(L/min)^2.
    p.hq_a = 1.45e-5;
    p.hq_b = 1.1 / (1000.0 / 60.0) / (1000.0 / 60.0);
    // Stressed volume: with Table I's 5200 mL the nominal patient tuned to the CO/MAP box sits at
    // LVEDP ~ 20.7 mmHg, on the congestion limit before any scenario; an LVAD patient at an
    // optimised speed typically has a filling pressure of 10-15 mmHg (Fetanat 2020 kept preload in
    // 3-15 mmHg). 4500 mL gives 13.3 mmHg at the tuned 2475 rpm (docs/model.md).
    p.v_total = 4500.0;
    // Suction threshold as transmural LV pressure (Simaan's 1 mmHg has no intrathoracic pressure):
    // P_lv < P_thor + 1 = -3 mmHg.
    p.p_suc = -3.0;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_has_43_rows_in_order() {
        let rows: Vec<u8> = PARAM_SPECS
            .iter()
            .filter(|s| s.table1 > 0)
            .map(|s| s.table1)
            .collect();
        assert_eq!(rows, (1..=43).collect::<Vec<u8>>());
    }

    #[test]
    fn names_unique_and_nominal_valid() {
        let mut names: Vec<&str> = PARAM_SPECS.iter().map(|s| s.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), N_PARAMS);
        for preset in [
            Preset::ReferenceTable1,
            Preset::ReferenceLvhf,
            Preset::Default,
            Preset::PaperLevel,
        ] {
            preset.params().validate().unwrap();
            assert_eq!(Preset::from_name(preset.name()).unwrap(), preset);
            assert!(PRESET_NAMES.contains(&preset.name()));
        }
    }

    #[test]
    fn paper_level_is_the_default_with_less_blood() {
        let (d, p) = (
            Preset::Default.params().to_vec(),
            Preset::PaperLevel.params().to_vec(),
        );
        let i = index_of("v_total").unwrap();
        for (k, (a, b)) in d.iter().zip(&p).enumerate() {
            if k == i {
                assert_eq!((*a, *b), (4500.0, PAPER_LEVEL_V_TOTAL));
            } else {
                assert_eq!(a.to_bits(), b.to_bits(), "{}", PARAM_SPECS[k].name);
            }
        }
    }

    #[test]
    fn round_trip_slice() {
        let p = Preset::Default.params();
        assert_eq!(Params::from_slice(&p.to_vec()).unwrap(), p);
    }

    #[test]
    fn rejects_bad_values() {
        let mut p = Params::reference();
        assert!(p.set("e_es_lvf", f64::NAN).is_err());
        assert!(p.set("e_es_lvf", -1.0).is_err());
        assert!(p.set("nope", 1.0).is_err());
        let mut v = p.to_vec();
        v[0] = f64::INFINITY;
        assert!(Params::from_slice(&v).is_err());
        assert!(Params::from_slice(&v[1..]).is_err());
    }
}
