//! The fixed-step simulation driver: integration at step `h`, output sampled at `fs` (200 Hz), the
//! speed input held between samples (zero-order hold), scenario schedules applied per stage, and
//! per-beat analysis. No allocation per step: output buffers are sized once from the duration.
//!
//! Step policy: the requested step `dt` is refined to `h = (1/fs) / n_sub` with the smallest integer
//! `n_sub` such that `h <= dt` and `h` is inside RK4's stability bound for the fastest linear decay
//! of the run (the vessel inertance branches L_ao/R_ao and L_pa/R_pa, the pump branch with the
//! suction cap), evaluated before and after every scheduled change.

use crate::beats::{Beat, BeatTracker, ML_S_TO_L_MIN};
use crate::cvs::{self, ix, Coef, Cvs, Derived, Inputs, N_STATE};
use crate::error::{Error, Result};
use crate::integrator::{stable_step, Scheme, Stepper, System};
use crate::params::Params;
use crate::pump::{self, SPEED_MAX_RPM, SPEED_MIN_RPM};
use crate::schedule::Schedule;

/// Default integration step, s (chosen by the convergence study in docs/model.md).
pub const DEFAULT_DT: f64 = 2.5e-3;
/// Default integration scheme (docs/model.md, "Integration and the step").
pub const DEFAULT_SCHEME: Scheme = Scheme::Etd4;
/// Output and control sample rate, Hz [SEED].
pub const DEFAULT_FS: f64 = 200.0;

/// Recorded 200 Hz channels: name and unit. Flows in L/min, pressures in mmHg, volumes in mL.
pub const CHANNELS: [(&str, &str); 18] = [
    ("p_lv", "mmHg"),
    ("p_ao", "mmHg"),
    ("p_la", "mmHg"),
    ("p_ra", "mmHg"),
    ("p_rv", "mmHg"),
    ("p_pa", "mmHg"),
    ("p_pu", "mmHg"),
    ("p_sa", "mmHg"),
    ("p_sv", "mmHg"),
    ("v_lv", "mL"),
    ("v_rv", "mL"),
    ("v_la", "mL"),
    ("v_ra", "mL"),
    ("q_p", "L/min"),
    ("q_av", "L/min"),
    ("q_mt", "L/min"),
    ("speed", "rpm"),
    ("e_v", "-"),
];
pub const N_CHANNELS: usize = CHANNELS.len();

/// Integration settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    pub duration: f64,
    pub dt: f64,
    pub fs: f64,
    pub scheme: Scheme,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            duration: 120.0,
            dt: DEFAULT_DT,
            fs: DEFAULT_FS,
            scheme: DEFAULT_SCHEME,
        }
    }
}

impl SimConfig {
    pub fn validate(&self) -> Result<()> {
        if !self.duration.is_finite() || self.duration <= 0.0 || self.duration > 86_400.0 {
            return Err(Error::invalid(
                "duration",
                self.duration,
                "finite, 0 < duration <= 86400 s",
            ));
        }
        if !self.fs.is_finite() || !(1.0..=10_000.0).contains(&self.fs) {
            return Err(Error::invalid("fs", self.fs, "finite, 1 <= fs <= 10000 Hz"));
        }
        if !self.dt.is_finite() || self.dt < 1e-6 || self.dt > 1.0 / self.fs {
            return Err(Error::invalid(
                "dt",
                self.dt,
                format!("finite, 1e-6 <= dt <= 1/fs = {} s", 1.0 / self.fs),
            ));
        }
        Ok(())
    }
}

/// What a speed source sees at each output sample.
#[derive(Debug, Clone, Copy)]
pub struct SampleObs<'a> {
    pub t: f64,
    /// Pump flow, L/min.
    pub q_p: f64,
    /// LV pressure, mmHg.
    pub p_lv: f64,
    /// The beat completed since the previous sample, if any.
    pub new_beat: Option<&'a Beat>,
    /// A ventricular activation onset since the previous sample: `(t_onset, preload)`, the
    /// measured LVEDP of the beat that starts there (available at its onset).
    pub new_onset: Option<(f64, f64)>,
}

/// Anything that sets the pump speed at the sample clock: a fixed program or a controller.
/// Returns rpm; 0 clamps the branch (pump off). Other values must lie in [1800, 4000] rpm.
pub trait SpeedSource {
    fn speed(&mut self, obs: &SampleObs<'_>) -> f64;
}

/// Piecewise-constant speed: `(t_start, rpm)` segments in increasing time; 0 rpm = pump off.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedProgram {
    segments: Vec<(f64, f64)>,
    cursor: usize,
}

/// Check a commanded speed: 0 (off) or inside the clinical range.
pub fn check_speed(field: &str, rpm: f64) -> Result<()> {
    if rpm == 0.0 || (rpm.is_finite() && (SPEED_MIN_RPM..=SPEED_MAX_RPM).contains(&rpm)) {
        Ok(())
    } else {
        Err(Error::invalid(
            field,
            rpm,
            format!("0 (pump off) or {SPEED_MIN_RPM} <= speed <= {SPEED_MAX_RPM} rpm"),
        ))
    }
}

impl SpeedProgram {
    pub fn constant(rpm: f64) -> Result<Self> {
        Self::new(vec![(0.0, rpm)])
    }

    pub fn new(segments: Vec<(f64, f64)>) -> Result<Self> {
        if segments.is_empty() {
            return Err(Error::Shape {
                field: "speed segments".into(),
                expected: ">= 1 segment".into(),
                got: 0,
            });
        }
        let mut last = f64::NEG_INFINITY;
        for (i, &(t, rpm)) in segments.iter().enumerate() {
            if !t.is_finite() || t < 0.0 || t <= last {
                return Err(Error::invalid(
                    format!("speed segment {i} start"),
                    t,
                    "finite, >= 0 s, increasing",
                ));
            }
            check_speed(&format!("speed segment {i} rpm"), rpm)?;
            last = t;
        }
        Ok(SpeedProgram {
            segments,
            cursor: 0,
        })
    }
}

impl SpeedSource for SpeedProgram {
    fn speed(&mut self, obs: &SampleObs<'_>) -> f64 {
        while self.cursor + 1 < self.segments.len()
            && obs.t >= self.segments[self.cursor + 1].0 - 1e-12
        {
            self.cursor += 1;
        }
        if obs.t + 1e-12 < self.segments[self.cursor].0 {
            0.0
        } else {
            self.segments[self.cursor].1
        }
    }
}

/// Everything a run produces.
#[derive(Debug, Clone)]
pub struct SimOutput {
    pub fs: f64,
    /// Integration step actually used, s.
    pub h: f64,
    pub n_samples: usize,
    /// Channel-major samples: `channels[c][i]` is channel `c` at `t = i / fs`.
    pub channels: Vec<Vec<f64>>,
    pub beats: Vec<Beat>,
    pub final_state: [f64; N_STATE],
    /// Largest |sum of volumes - expected| seen at the samples, mL.
    pub volume_error_max: f64,
    /// Largest number of septum Newton iterations in one solve.
    pub newton_iters_max: u32,
    pub rhs_evals: u64,
}

/// The plant over one step: chooses the parameter set and inputs of each RK stage.
struct Plant<'a> {
    cvs: &'a mut Cvs,
    t0: f64,
    p: [Params; 3],
    /// `Coef::new` of each stage's parameter set.
    c: [Coef; 3],
    u: [Inputs; 3],
    inv_h: f64,
    evals: u64,
    /// LV pressure at the step start (set by the step loop from its first stage).
    p_lv_start: f64,
}

impl Plant<'_> {
    #[inline]
    fn stage(&self, t: f64) -> usize {
        let s = (t - self.t0) * self.inv_h;
        if s < 0.25 {
            0
        } else if s < 0.75 {
            1
        } else {
            2
        }
    }

    #[inline]
    fn eval(&mut self, t: f64, x: &[f64; N_STATE], dx: &mut [f64; N_STATE]) -> Derived {
        let k = self.stage(t);
        self.evals += 1;
        self.cvs.rhs_with(&self.p[k], &self.c[k], x, &self.u[k], dx)
    }
}

impl System<N_STATE> for Plant<'_> {
    #[inline]
    fn rhs(&mut self, t: f64, x: &[f64; N_STATE], dx: &mut [f64; N_STATE]) {
        self.eval(t, x, dx);
    }

    /// The three inertance branches' own decay, from the step's first parameter set: `-R_ao/L_ao`,
    /// `-R_pa/L_pa`, and for the running pump `-(R_in + R_out + R_suc(P_lv) + c w)/L` with the
    /// suction resistance at the step start (the head's `2 b |Q|` slope, about 13 1/s, stays in the
    /// explicit part so that the weights are recomputed only when suction or the speed changes).
    #[inline]
    fn linear_part(&mut self, _t: f64, _x: &[f64; N_STATE], c: &mut [f64; N_STATE]) {
        let (p, k) = (&self.p[0], &self.c[0]);
        c[ix::Q_AO] = -p.r_ao * k.inv_l_ao;
        c[ix::Q_PA] = -p.r_pa * k.inv_l_pa;
        if self.u[0].pump_on {
            let r_suc = pump::suction_resistance(p, self.p_lv_start);
            let slope = p.r_in + p.r_out + r_suc + p.hq_c * self.u[0].speed_rpm;
            c[ix::Q_P] = -slope * k.inv_l_pump;
        }
    }
}

/// The fastest linear decay an explicit step must resolve (1/s): for RK4 the three inertance
/// branches (`R_ao/L_ao`, `R_pa/L_pa`, the pump branch at the suction cap); for ETDRK4, which
/// takes those decays exactly, the fastest valve-compliance pair, `(E_up + E_down) / R_valve` with
/// the end-systolic elastances (an upper bound of the chamber stiffness near its working volume),
/// and the undamped inertance oscillations `sqrt((E_a + E_b) / L)` scaled to RK4's imaginary-axis
/// bound (2 sqrt 2, rounded to 2.83, instead of the real-axis 2.785: classical RK4's stability region).
fn fastest_rate(p: &Params, scheme: Scheme) -> f64 {
    if scheme == Scheme::Etd4 {
        let lv = p.e_es_lvf;
        let rv = p.e_es_rvf;
        let valves = [
            (p.e_es_la + lv) / p.r_mt,
            (lv + p.e_ao) / p.r_av,
            (p.e_es_ra + rv) / p.r_tc,
            (rv + p.e_pa) / p.r_pv,
            (p.e_pu + p.e_es_la) / p.r_la,
            (p.e_vc + p.e_es_ra) / p.r_ra,
        ];
        let osc = [
            ((p.e_ao + p.e_sa) / p.l_ao).sqrt(),
            ((p.e_pa + p.e_pu) / p.l_pa).sqrt(),
            ((lv + p.e_ao) / pump::branch_inertance(p).max(1e-12)).sqrt(),
        ];
        let scale = 2.785 / 2.83;
        valves
            .into_iter()
            .chain(osc.into_iter().map(|w| w * scale))
            .fold(0.0, f64::max)
    } else {
        let r_pump = (p.r_in + p.r_out + p.r_suc_max) / pump::branch_inertance(p).max(1e-12);
        (p.r_ao / p.l_ao).max(p.r_pa / p.l_pa).max(r_pump)
    }
}

/// Integration step for a run: `(h, n_sub)` per output sample.
#[must_use]
pub fn choose_step(params: &Params, schedule: &Schedule, cfg: &SimConfig) -> (f64, usize) {
    let rate = fastest_rate(params, cfg.scheme)
        .max(fastest_rate(&schedule.params_final(params), cfg.scheme));
    let h_max = cfg.dt.min(stable_step(cfg.scheme, rate));
    let ts = 1.0 / cfg.fs;
    let n_sub = ((ts / h_max) - 1e-9).ceil().max(1.0) as usize;
    (ts / n_sub as f64, n_sub)
}

/// Run one simulation.
pub fn simulate(
    params: &Params,
    schedule: &Schedule,
    cfg: &SimConfig,
    speed: &mut dyn SpeedSource,
) -> Result<SimOutput> {
    simulate_from(params, schedule, cfg, speed, None)
}

/// A state to continue from: time and the full state vector (e.g. `SimOutput::final_state`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    pub t: f64,
    pub x: [f64; N_STATE],
}

/// Run one simulation from `start` (or from the initial state at t = 0) for `cfg.duration` s. Sample
/// `i` is at `start.t + i / fs`; the first beat recorded is the first complete one.
pub fn simulate_from(
    params: &Params,
    schedule: &Schedule,
    cfg: &SimConfig,
    speed: &mut dyn SpeedSource,
    start: Option<Start>,
) -> Result<SimOutput> {
    cfg.validate()?;
    params.validate()?;
    schedule.params_final(params).validate()?;
    if let Some(s) = &start {
        if !s.t.is_finite() || s.t < 0.0 || !s.x.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid(
                "start",
                s.t,
                "finite time >= 0 s and a finite state",
            ));
        }
    }
    let t_start = start.map_or(0.0, |s| s.t);
    let mut x = start
        .map(|s| s.x)
        .or_else(|| cvs::initial_state(params))
        .ok_or_else(|| {
            // Rounded up to 0.1 mL, so that the bound shown is enough.
            let need = (cvs::min_v_total(params) * 10.0).ceil() / 10.0;
            Error::invalid(
                "v_total",
                params.v_total,
                format!(
                    ">= {need:.1} mL for this patient, the starting volumes of every compartment \
                     but the systemic veins; raise v_total or lower the unstressed volumes vu_*"
                ),
            )
        })?;
    let (h, n_sub) = choose_step(params, schedule, cfg);
    let n_samples = (cfg.duration * cfg.fs).round() as usize;
    let mut channels: Vec<Vec<f64>> = (0..N_CHANNELS)
        .map(|_| Vec::with_capacity(n_samples))
        .collect();
    let mut beats = Vec::with_capacity((cfg.duration / params.t_c * 2.0) as usize + 8);
    let mut tracker = BeatTracker::default();
    let mut cvs_model = Cvs::default();
    let mut k1 = [0.0; N_STATE];
    let timed = !schedule.is_empty();
    // From one step past the last step change on, the stage parameter sets no longer change.
    let settled = schedule.params_settled_at() + 2.0 * cfg.dt.max(1e-3);
    let mut p_cur = *params;
    let mut u_cur = Inputs::pump(0.0);
    if timed {
        schedule.params_at(params, t_start, &mut p_cur);
        schedule.inflow_at(t_start, &mut u_cur.ext_inflow);
    }
    let mut plant = Plant {
        cvs: &mut cvs_model,
        t0: t_start,
        p: [p_cur; 3],
        c: [Coef::new(&p_cur); 3],
        u: [u_cur; 3],
        inv_h: 1.0 / h,
        evals: 0,
        p_lv_start: 0.0,
    };
    let mut prev: Option<(f64, f64, f64, f64)> = None; // (t, phase, p_lv, v_lv) at the previous step
    let mut new_beat: Option<Beat> = None;
    let mut new_onset: Option<(f64, f64)> = None;
    let mut volume_error_max: f64 = 0.0;
    let mut newton_iters_max = 0;
    let mut rpm: f64 = 0.0;
    // Volume added by the scheduled shifts, integrated with the scheme's own quadrature weights, so
    // the conservation check isolates the model's internal balance.
    let mut added = 0.0;
    let mut stepper = Stepper::<N_STATE>::new(cfg.scheme);

    for i in 0..n_samples {
        let t_sample = t_start + i as f64 / cfg.fs;
        for j in 0..n_sub {
            let t = t_sample + j as f64 * h;
            plant.t0 = t;
            if timed {
                // Stage parameter sets at t, t + h/2 and t + h (the last becomes the next step's first).
                // All three equal `params` outside the scheduled parameters (they start as copies of
                // one `params_at`), so only those are rewritten; once settled, none change.
                if t <= settled {
                    let [p0, _, p2] = &mut plant.p;
                    schedule.copy_changed(p2, p0);
                    schedule.refresh_params(params, t + 0.5 * h, &mut plant.p[1]);
                    schedule.refresh_params(params, t + h, &mut plant.p[2]);
                    plant.c[0] = plant.c[2];
                    plant.c[1] = Coef::new(&plant.p[1]);
                    plant.c[2] = Coef::new(&plant.p[2]);
                }
                plant.u[0].ext_inflow = plant.u[2].ext_inflow;
                schedule.inflow_at(t + 0.5 * h, &mut plant.u[1].ext_inflow);
                schedule.inflow_at(t + h, &mut plant.u[2].ext_inflow);
            }
            // Stage 1 at (t, x): observables for beats and recording.
            let d = plant.eval(t, &x, &mut k1);
            plant.p_lv_start = d.p_lv;
            newton_iters_max = newton_iters_max.max(plant.cvs.last_newton_iters);
            match prev {
                None => {
                    // A fresh start is at a beat onset; a continued run waits for the next one.
                    if start.is_none() {
                        tracker.onset(t, d.p_lv, x[ix::V_LV]);
                    }
                }
                Some((tp, php, plvp, vlvp))
                    if cvs::trunc_nonneg(x[ix::PHASE]) > cvs::trunc_nonneg(php) =>
                {
                    let n = cvs::trunc_nonneg(x[ix::PHASE]);
                    let th = ((n - php) / (x[ix::PHASE] - php)).clamp(0.0, 1.0);
                    let t_on = tp + th * (t - tp);
                    let p_on = plvp + th * (d.p_lv - plvp);
                    new_onset = Some((t_on, p_on));
                    if let Some(b) = tracker.onset(t_on, p_on, vlvp + th * (x[ix::V_LV] - vlvp)) {
                        beats.push(b);
                        new_beat = Some(b);
                    }
                }
                Some(_) => {}
            }
            prev = Some((t, x[ix::PHASE], d.p_lv, x[ix::V_LV]));

            if j == 0 {
                let obs = SampleObs {
                    t,
                    q_p: d.q_p * ML_S_TO_L_MIN,
                    p_lv: d.p_lv,
                    new_beat: new_beat.as_ref(),
                    new_onset,
                };
                let next = speed.speed(&obs);
                new_beat = None;
                new_onset = None;
                check_speed("speed", next).map_err(|e| Error::Simulation {
                    time_s: t,
                    message: e.to_string(),
                })?;
                if next.to_bits() != rpm.to_bits() {
                    rpm = next;
                    for u in &mut plant.u {
                        u.speed_rpm = rpm;
                        u.pump_on = rpm > 0.0;
                    }
                    if !plant.u[0].pump_on {
                        x[ix::Q_P] = 0.0;
                    }
                    // The first stage must see the new speed (observables above do not depend on it).
                    plant.eval(t, &x, &mut k1);
                }
                record(&mut channels, &d, &x, rpm);
                let expected = params.v_total + added;
                volume_error_max = volume_error_max.max((cvs::total_volume(&x) - expected).abs());
                if !x.iter().all(|v| v.is_finite()) {
                    return Err(Error::Simulation {
                        time_s: t,
                        message: "non-finite state".into(),
                    });
                }
            }
            tracker.accumulate(h, &d, x[ix::V_LV], rpm);

            if timed && schedule.has_shifts() {
                let q: [f64; 3] = std::array::from_fn(|k| plant.u[k].ext_inflow.iter().sum());
                let wq = cfg.scheme.quadrature();
                added += h * (wq[0] * q[0] + wq[1] * q[1] + wq[2] * q[2]);
            }
            stepper.step_with_k1(&mut plant, t, &mut x, h, &k1);
            if !plant.u[0].pump_on {
                x[ix::Q_P] = 0.0;
            }
        }
    }
    let rhs_evals = plant.evals;
    Ok(SimOutput {
        fs: cfg.fs,
        h,
        n_samples,
        channels,
        beats,
        final_state: x,
        volume_error_max,
        newton_iters_max,
        rhs_evals,
    })
}

#[inline]
fn record(ch: &mut [Vec<f64>], d: &Derived, x: &[f64; N_STATE], rpm: f64) {
    let vals = [
        d.p_lv,
        d.p_ao,
        d.p_la,
        d.p_ra,
        d.p_rv,
        d.p_pa,
        d.p_pu,
        d.p_sa,
        d.p_sv,
        x[ix::V_LV],
        x[ix::V_RV],
        x[ix::V_LA],
        x[ix::V_RA],
        d.q_p * ML_S_TO_L_MIN,
        d.q_av * ML_S_TO_L_MIN,
        d.q_mt * ML_S_TO_L_MIN,
        rpm,
        d.e_v,
    ];
    for (c, v) in ch.iter_mut().zip(vals) {
        c.push(v);
    }
}
