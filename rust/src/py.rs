//! The only pyo3 file: validates and borrows at the boundary, releases the GIL, runs the pure Rust
//! core, and moves the results into numpy. Errors map onto `lvadcore.errors`.

// pyo3 extracts Python sequences into owned Vecs; taking them by value is the binding's contract.
#![allow(clippy::needless_pass_by_value)]

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;

use crate::batch::{run_batch, BatchState, Job, JobKind, JobOutput};
use crate::beats::Beat;
use crate::closed_loop::{
    ControllerSpec, CustomLaw, Feedback, LawSpec, Precision, TargetSource, UpdateRate,
    DEFAULT_U_SCALE,
};
use crate::error::Error;
use crate::integrator::Scheme;
use crate::mfac::{CfdlSettings, FfdlSettings};
use crate::params::{Params, Preset, PARAM_SPECS, PRESET_NAMES};
use crate::protocol::{Protocol, ProtocolOutput, Tuning};
use crate::pump;
use crate::schedule::{ChangeSpec, Schedule, ShiftSpec};
use crate::sim::{self, SimConfig, SimOutput, SpeedProgram, CHANNELS};
use crate::supervisor::{Cause, Impairments, Mode, SupervisorSettings};

/// Raise the matching `lvadcore.errors` exception (falling back to the builtins).
fn to_py(py: Python<'_>, e: &Error) -> PyErr {
    let msg = e.to_string();
    let (class, field, value, allowed) = match e {
        Error::InvalidValue {
            field,
            value,
            allowed,
        } => (
            "InvalidValueError",
            field.clone(),
            value.clone(),
            allowed.clone(),
        ),
        Error::UnknownName { kind, name, known } => (
            "UnknownNameError",
            (*kind).to_string(),
            name.clone(),
            known.clone(),
        ),
        Error::Shape {
            field,
            expected,
            got,
        } => (
            "ShapeError",
            field.clone(),
            got.to_string(),
            expected.clone(),
        ),
        Error::Format { field, message } => {
            ("FormatError", field.clone(), String::new(), message.clone())
        }
        Error::Simulation { time_s, message } => (
            "SimulationError",
            "t".to_string(),
            time_s.to_string(),
            message.clone(),
        ),
    };
    let made = py
        .import("lvadcore.errors")
        .and_then(|m| m.getattr(class))
        .and_then(|cls| cls.call1((msg.clone(), field, value, allowed)));
    match made {
        Ok(obj) => PyErr::from_value(obj),
        Err(_) if matches!(e, Error::Simulation { .. }) => PyRuntimeError::new_err(msg),
        Err(_) => PyValueError::new_err(msg),
    }
}

fn guard<T>(py: Python<'_>, f: impl FnOnce() -> crate::Result<T> + Send) -> PyResult<T>
where
    T: Send,
{
    let r = py.allow_threads(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    match r {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(to_py(py, &e)),
        Err(_) => Err(to_py(
            py,
            &Error::Simulation {
                time_s: f64::NAN,
                message: "internal error (Rust panic)".into(),
            },
        )),
    }
}

fn err(py: Python<'_>, e: &Error) -> PyErr {
    to_py(py, e)
}

#[pyfunction]
fn parameter_table(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let rows = PyList::empty(py);
    for s in PARAM_SPECS {
        let d = PyDict::new(py);
        d.set_item("name", s.name)?;
        d.set_item("unit", s.unit)?;
        d.set_item("nominal", s.nominal)?;
        d.set_item("min", s.min)?;
        d.set_item("max", s.max)?;
        d.set_item("table1", s.table1)?;
        d.set_item("source", s.source)?;
        d.set_item("description", s.description)?;
        rows.append(d)?;
    }
    Ok(rows)
}

#[pyfunction]
fn preset_names() -> Vec<&'static str> {
    PRESET_NAMES.to_vec()
}

#[pyfunction]
fn preset_values(py: Python<'_>, name: &str) -> PyResult<Vec<f64>> {
    Preset::from_name(name)
        .map(|p| p.params().to_vec())
        .map_err(|e| err(py, &e))
}

#[pyfunction]
fn channels() -> Vec<(&'static str, &'static str)> {
    CHANNELS.to_vec()
}

#[pyfunction]
fn beat_columns() -> Vec<(&'static str, &'static str)> {
    Beat::COLUMNS.to_vec()
}

#[pyfunction]
fn validate_params(py: Python<'_>, values: Vec<f64>) -> PyResult<()> {
    Params::from_slice(&values)
        .map(|_| ())
        .map_err(|e| err(py, &e))
}

fn output_to_dict<'py>(py: Python<'py>, out: SimOutput) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let n = out.n_samples;
    let flat: Vec<f64> = out.channels.into_iter().flatten().collect();
    let arr = PyArray1::from_vec(py, flat).reshape([CHANNELS.len(), n])?;
    d.set_item("channels", arr)?;
    let nb = out.beats.len();
    let rows: Vec<f64> = out.beats.iter().flat_map(Beat::to_row).collect();
    let beats: Bound<'py, PyArray2<f64>> =
        PyArray1::from_vec(py, rows).reshape([nb, Beat::COLUMNS.len()])?;
    d.set_item("beats", beats)?;
    d.set_item("fs", out.fs)?;
    d.set_item("h", out.h)?;
    d.set_item("volume_error_max", out.volume_error_max)?;
    d.set_item("newton_iters_max", out.newton_iters_max)?;
    d.set_item("rhs_evals", out.rhs_evals)?;
    d.set_item("final_state", out.final_state.to_vec())?;
    Ok(d)
}

#[pyfunction]
#[pyo3(signature = (params, speed_segments, duration, dt=sim::DEFAULT_DT, fs=sim::DEFAULT_FS, scheme=sim::DEFAULT_SCHEME.name(), changes=vec![], shifts=vec![]))]
fn simulate<'py>(
    py: Python<'py>,
    params: Vec<f64>,
    speed_segments: Vec<(f64, f64)>,
    duration: f64,
    dt: f64,
    fs: f64,
    scheme: &str,
    changes: Vec<ChangeSpec>,
    shifts: Vec<ShiftSpec>,
) -> PyResult<Bound<'py, PyDict>> {
    let scheme = Scheme::parse(scheme).map_err(|e| err(py, &e))?;
    let out = guard(py, move || {
        let p = Params::from_slice(&params)?;
        let schedule = Schedule::from_specs(&changes, &shifts)?;
        let mut program = SpeedProgram::new(speed_segments)?;
        let cfg = SimConfig {
            duration,
            dt,
            fs,
            scheme,
        };
        sim::simulate(&p, &schedule, &cfg, &mut program)
    })?;
    output_to_dict(py, out)
}

fn tuning_to_dict<'py>(py: Python<'py>, t: &Tuning) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("speed", t.speed)?;
    d.set_item("co", t.co)?;
    d.set_item("map", t.map)?;
    d.set_item("in_box", t.in_box)?;
    d.set_item(
        "preload",
        t.candidates
            .iter()
            .find(|c| (c.speed - t.speed).abs() < 1e-9)
            .map_or(f64::NAN, |c| c.preload),
    )?;
    let rows: Vec<f64> = t
        .candidates
        .iter()
        .flat_map(|c| [c.speed, c.co, c.map, c.preload])
        .collect();
    let arr = PyArray1::from_vec(py, rows).reshape([t.candidates.len(), 4])?;
    d.set_item("candidates", arr)?;
    Ok(d)
}

fn protocol_to_dict(py: Python<'_>, out: ProtocolOutput) -> PyResult<Bound<'_, PyDict>> {
    let tuning = tuning_to_dict(py, &out.tuning)?;
    let d = output_to_dict(py, out.sim)?;
    d.set_item("tuning", tuning)?;
    d.set_item("target_preload", out.target_preload)?;
    d.set_item("limited", out.limited)?;
    d.set_item("controller", out.controller)?;
    Ok(d)
}

fn job_output_to_dict(py: Python<'_>, out: JobOutput) -> PyResult<Bound<'_, PyDict>> {
    match out {
        JobOutput::Sim(s) => output_to_dict(py, s),
        JobOutput::Tune(t) => tuning_to_dict(py, &t),
        JobOutput::Protocol(p) => protocol_to_dict(py, p),
        JobOutput::ClosedLoop(p, report) => {
            let d = protocol_to_dict(py, p)?;
            let est = &report.estimates;
            let modes: Vec<f64> = report
                .modes
                .iter()
                .flat_map(|m| {
                    [
                        m.t,
                        f64::from(u8::from(m.mode == Mode::Fallback)),
                        f64::from(m.cause.code()),
                    ]
                })
                .collect();
            d.set_item(
                "modes",
                PyArray1::from_vec(py, modes).reshape([report.modes.len(), 3])?,
            )?;
            d.set_item("supervised", report.supervised)?;
            d.set_item("spikes_rejected", report.spikes_rejected)?;
            d.set_item("fault_seen_t", report.fault_seen_t)?;
            let rows: Vec<f64> = est
                .iter()
                .flat_map(|e| [e.t_peak, e.t_onset, e.estimate, e.measured])
                .collect();
            d.set_item(
                "estimates",
                PyArray1::from_vec(py, rows).reshape([est.len(), 4])?,
            )?;
            Ok(d)
        }
    }
}

/// CNN files loaded once per batch and shared by its jobs, by path and kernel set.
type ModelCache =
    std::collections::HashMap<(std::path::PathBuf, crate::cnn::Kernels), Arc<crate::cnn::Cnn>>;

fn ffdl_from_dict(d: Option<&Bound<'_, PyDict>>) -> PyResult<FfdlSettings> {
    let def = FfdlSettings::default();
    let Some(d) = d else { return Ok(def) };
    Ok(FfdlSettings {
        ly: get(d, "ly", Some(def.ly))?,
        lu: get(d, "lu", Some(def.lu))?,
        mu: get(d, "mu", Some(def.mu))?,
        lambda: get(d, "lambda", Some(def.lambda))?,
        eta: get(d, "eta", Some(def.eta))?,
        eps: get(d, "eps", Some(def.eps))?,
        phi1: get(d, "phi1", Some(def.phi1.clone()))?,
        rho: get(d, "rho", Some(def.rho.clone()))?,
        ..def
    })
}

fn cfdl_from_dict(d: Option<&Bound<'_, PyDict>>) -> PyResult<CfdlSettings> {
    let def = CfdlSettings::default();
    let Some(d) = d else { return Ok(def) };
    Ok(CfdlSettings {
        mu: get(d, "mu", Some(def.mu))?,
        lambda: get(d, "lambda", Some(def.lambda))?,
        eta: get(d, "eta", Some(def.eta))?,
        eps: get(d, "eps", Some(def.eps))?,
        phi1: get(d, "phi1", Some(def.phi1))?,
        rho: get(d, "rho", Some(def.rho))?,
        ..def
    })
}

/// A Python object as the closed loop's law (`law = "custom"`): its `step(t, preload, target,
/// speed) -> rpm` is called with the GIL taken for each update, `reset(speed, preload)` when the
/// controller takes over or recovers. An exception or a value that is not a float holds the speed;
/// the Python side (`lvadcore.loop`) records the exception and raises it after the run.
#[derive(Debug)]
struct PyLaw(Py<PyAny>);

impl CustomLaw for PyLaw {
    fn reset(&self, speed: f64, preload: f64) {
        // An exception is the Python side's to record (see above); the law goes on.
        Python::with_gil(|py| self.0.call_method1(py, "reset", (speed, preload)).map(drop))
            .unwrap_or(());
    }

    fn step(&self, t: f64, preload: f64, target: f64, speed: f64) -> f64 {
        Python::with_gil(|py| {
            self.0
                .call_method1(py, "step", (t, preload, target, speed))
                .and_then(|v| v.extract::<f64>(py))
                .unwrap_or(f64::NAN)
        })
    }
}

/// `{"law": "ffdl"|"cfdl"|"pi"|"constant"|"custom", "settings": {...}, "callback": object with
/// step/reset (custom), "feedback": "measured"|"cnn",
/// "model_path": str, "kernels": "auto"|"avx512"|"avx2"|"portable", "update": "sample"|"beat",
/// "u_scale": rpm per unit of the law's output}`.
fn controller_from_dict(d: &Bound<'_, PyDict>, cache: &mut ModelCache) -> PyResult<ControllerSpec> {
    let py = d.py();
    let settings = match d.get_item("settings")? {
        Some(v) if !v.is_none() => Some(v.downcast_into::<PyDict>()?),
        _ => None,
    };
    let law: String = get(d, "law", Some("ffdl".to_string()))?;
    let law = match law.as_str() {
        "ffdl" => LawSpec::Ffdl(ffdl_from_dict(settings.as_ref())?),
        "cfdl" => LawSpec::Cfdl(cfdl_from_dict(settings.as_ref())?),
        "pi" => {
            let s = settings.as_ref();
            LawSpec::Pi {
                kp: s.map_or(Ok(20.0), |s| get(s, "kp", Some(20.0)))?,
                ki: s.map_or(Ok(2.0), |s| get(s, "ki", Some(2.0)))?,
            }
        }
        "constant" => LawSpec::Constant,
        "custom" => {
            let cb = d.get_item("callback")?.ok_or_else(|| {
                PyValueError::new_err("a custom law needs a 'callback' with step() and reset()")
            })?;
            LawSpec::Custom(Arc::new(PyLaw(cb.unbind())))
        }
        other => {
            let ex = Error::UnknownName {
                kind: "control law",
                name: other.into(),
                known: "ffdl, cfdl, pi, constant, custom".into(),
            };
            return Err(err(py, &ex));
        }
    };
    let feedback: String = get(d, "feedback", Some("measured".to_string()))?;
    let feedback = match feedback.as_str() {
        "measured" => Feedback::Measured,
        "cnn" => {
            let path: std::path::PathBuf = get(d, "model_path", None)?;
            let kernels: String = get(d, "kernels", Some("auto".to_string()))?;
            let kernels = parse_kernels(py, &kernels)?;
            let key = (path, kernels);
            let model = if let Some(m) = cache.get(&key) {
                Arc::clone(m)
            } else {
                let p2 = key.0.clone();
                let m = Arc::new(load_cnn(py, kernels, move || crate::cnn::Cnn::load(&p2))?);
                cache.insert(key, Arc::clone(&m));
                m
            };
            Feedback::Cnn(model)
        }
        other => {
            let ex = Error::UnknownName {
                kind: "feedback",
                name: other.into(),
                known: "measured, cnn".into(),
            };
            return Err(err(py, &ex));
        }
    };
    let update: String = get(d, "update", Some("sample".to_string()))?;
    let rate = match update.as_str() {
        "sample" => UpdateRate::PerSample,
        "beat" => UpdateRate::PerBeat,
        other => {
            let ex = Error::UnknownName {
                kind: "update rate",
                name: other.into(),
                known: "sample, beat".into(),
            };
            return Err(err(py, &ex));
        }
    };
    let u_scale: f64 = get(d, "u_scale", Some(DEFAULT_U_SCALE))?;
    let sup = match d.get_item("supervisor")? {
        Some(v) if !v.is_none() => Some(v.downcast_into::<PyDict>()?),
        _ => None,
    };
    let supervisor = supervisor_from_dict(sup.as_ref())?;
    let imp = match d.get_item("impairments")? {
        Some(v) if !v.is_none() => Some(v.downcast_into::<PyDict>()?),
        _ => None,
    };
    let impairments = impairments_from_dict(imp.as_ref())?;
    let target: String = get(d, "target", Some("feedback".to_string()))?;
    let target = match target.as_str() {
        "measured" => TargetSource::Measured,
        "feedback" => TargetSource::Feedback,
        other => {
            let ex = Error::UnknownName {
                kind: "target source",
                name: other.into(),
                known: "measured, feedback".into(),
            };
            return Err(err(py, &ex));
        }
    };
    let precision: String = get(d, "precision", Some("f64".to_string()))?;
    let precision = match precision.as_str() {
        "f64" => Precision::F64,
        "f32" => Precision::F32,
        other => {
            let ex = Error::UnknownName {
                kind: "precision",
                name: other.into(),
                known: "f64, f32".into(),
            };
            return Err(err(py, &ex));
        }
    };
    Ok(ControllerSpec {
        law,
        feedback,
        rate,
        supervisor,
        impairments,
        target,
        u_scale,
        precision,
        cnn_columns_per_sample: get(d, "cnn_columns_per_sample", Some(0usize))?,
    })
}

const SUPERVISOR_KEYS: [&str; 13] = [
    "enabled",
    "slew_rpm_s",
    "valid_lo",
    "valid_hi",
    "stuck_beats",
    "max_missing_beats",
    "recover_beats",
    "flow_stuck_s",
    "spike_lpm",
    "max_flow_noise",
    "suction_slope",
    "suction_recover_beats",
    "suction_drop_rpm",
];

const IMPAIRMENT_KEYS: [&str; 14] = [
    "noise_sd",
    "noise_rel",
    "bias",
    "scale",
    "dropout_p",
    "spike_p",
    "spike_amp",
    "stuck_from",
    "flow_fault_from",
    "estimate_offset",
    "estimate_stuck_from",
    "estimate_nan_from",
    "estimate_fault_from",
    "seed",
];

/// Refuse keys a settings dict does not know (a misspelt fault would silently do nothing).
fn known_keys(d: &Bound<'_, PyDict>, kind: &'static str, known: &[&str]) -> PyResult<()> {
    for k in d.keys() {
        let name = k.str()?.to_string();
        if !known.contains(&name.as_str()) {
            let ex = Error::UnknownName {
                kind,
                name,
                known: known.join(", "),
            };
            return Err(err(d.py(), &ex));
        }
    }
    Ok(())
}

/// The `supervisor` dict of a closed-loop controller (missing keys take the defaults), checked.
fn supervisor_from_dict(s: Option<&Bound<'_, PyDict>>) -> PyResult<SupervisorSettings> {
    let def = SupervisorSettings::default();
    let Some(s) = s else { return Ok(def) };
    known_keys(s, "supervisor setting", &SUPERVISOR_KEYS)?;
    let out = SupervisorSettings {
        enabled: get(s, "enabled", Some(def.enabled))?,
        slew_rpm_s: get(s, "slew_rpm_s", Some(def.slew_rpm_s))?,
        valid_lo: get(s, "valid_lo", Some(def.valid_lo))?,
        valid_hi: get(s, "valid_hi", Some(def.valid_hi))?,
        stuck_beats: get(s, "stuck_beats", Some(def.stuck_beats))?,
        max_missing_beats: get(s, "max_missing_beats", Some(def.max_missing_beats))?,
        recover_beats: get(s, "recover_beats", Some(def.recover_beats))?,
        flow_stuck_s: get(s, "flow_stuck_s", Some(def.flow_stuck_s))?,
        spike_lpm: get(s, "spike_lpm", Some(def.spike_lpm))?,
        max_flow_noise: get(s, "max_flow_noise", Some(def.max_flow_noise))?,
        suction_slope: get(s, "suction_slope", Some(def.suction_slope))?,
        suction_recover_beats: get(s, "suction_recover_beats", Some(def.suction_recover_beats))?,
        suction_drop_rpm: get(s, "suction_drop_rpm", Some(def.suction_drop_rpm))?,
    };
    out.validate().map_err(|e| err(s.py(), &e))?;
    Ok(out)
}

/// The `impairments` dict of a closed-loop controller (missing keys take the defaults), checked.
fn impairments_from_dict(m: Option<&Bound<'_, PyDict>>) -> PyResult<Impairments> {
    let di = Impairments::default();
    let Some(m) = m else { return Ok(di) };
    known_keys(m, "impairment", &IMPAIRMENT_KEYS)?;
    let out = Impairments {
        noise_sd: get(m, "noise_sd", Some(di.noise_sd))?,
        noise_rel: get(m, "noise_rel", Some(di.noise_rel))?,
        bias: get(m, "bias", Some(di.bias))?,
        scale: get(m, "scale", Some(di.scale))?,
        dropout_p: get(m, "dropout_p", Some(di.dropout_p))?,
        spike_p: get(m, "spike_p", Some(di.spike_p))?,
        spike_amp: get(m, "spike_amp", Some(di.spike_amp))?,
        stuck_from: get(m, "stuck_from", Some(di.stuck_from))?,
        flow_fault_from: get(m, "flow_fault_from", Some(di.flow_fault_from))?,
        estimate_offset: get(m, "estimate_offset", Some(di.estimate_offset))?,
        estimate_stuck_from: get(m, "estimate_stuck_from", Some(di.estimate_stuck_from))?,
        estimate_nan_from: get(m, "estimate_nan_from", Some(di.estimate_nan_from))?,
        estimate_fault_from: get(m, "estimate_fault_from", Some(di.estimate_fault_from))?,
        seed: get(m, "seed", Some(di.seed))?,
    };
    out.validate().map_err(|e| err(m.py(), &e))?;
    Ok(out)
}

/// Check a closed-loop `supervisor` and `impairments` dict as a job would (None = the defaults).
#[pyfunction]
#[pyo3(signature = (supervisor=None, impairments=None))]
fn check_safety(
    supervisor: Option<&Bound<'_, PyDict>>,
    impairments: Option<&Bound<'_, PyDict>>,
) -> PyResult<()> {
    supervisor_from_dict(supervisor)?;
    impairments_from_dict(impairments)?;
    Ok(())
}

/// The default supervisor settings and impairments (none), as the job dicts spell them.
#[pyfunction]
fn safety_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let s = SupervisorSettings::default();
    let sup = PyDict::new(py);
    sup.set_item("enabled", s.enabled)?;
    sup.set_item("slew_rpm_s", s.slew_rpm_s)?;
    sup.set_item("valid_lo", s.valid_lo)?;
    sup.set_item("valid_hi", s.valid_hi)?;
    sup.set_item("stuck_beats", s.stuck_beats)?;
    sup.set_item("max_missing_beats", s.max_missing_beats)?;
    sup.set_item("recover_beats", s.recover_beats)?;
    sup.set_item("flow_stuck_s", s.flow_stuck_s)?;
    sup.set_item("spike_lpm", s.spike_lpm)?;
    sup.set_item("max_flow_noise", s.max_flow_noise)?;
    sup.set_item("suction_slope", s.suction_slope)?;
    sup.set_item("suction_recover_beats", s.suction_recover_beats)?;
    sup.set_item("suction_drop_rpm", s.suction_drop_rpm)?;
    let m = Impairments::default();
    let imp = PyDict::new(py);
    imp.set_item("noise_sd", m.noise_sd)?;
    imp.set_item("noise_rel", m.noise_rel)?;
    imp.set_item("bias", m.bias)?;
    imp.set_item("scale", m.scale)?;
    imp.set_item("dropout_p", m.dropout_p)?;
    imp.set_item("spike_p", m.spike_p)?;
    imp.set_item("spike_amp", m.spike_amp)?;
    imp.set_item("stuck_from", m.stuck_from)?;
    imp.set_item("flow_fault_from", m.flow_fault_from)?;
    imp.set_item("estimate_offset", m.estimate_offset)?;
    imp.set_item("estimate_stuck_from", m.estimate_stuck_from)?;
    imp.set_item("estimate_nan_from", m.estimate_nan_from)?;
    imp.set_item("estimate_fault_from", m.estimate_fault_from)?;
    imp.set_item("seed", m.seed)?;
    let d = PyDict::new(py);
    d.set_item("supervisor", sup)?;
    d.set_item("impairments", imp)?;
    Ok(d)
}

/// `(code, name)` of each cause in a closed-loop result's `modes` rows (column 2).
#[pyfunction]
fn mode_causes() -> Vec<(u8, &'static str)> {
    Cause::ALL.iter().map(|c| (c.code(), c.name())).collect()
}

fn get<'py, T: FromPyObject<'py>>(
    d: &Bound<'py, PyDict>,
    key: &str,
    default: Option<T>,
) -> PyResult<T> {
    let py = d.py();
    match d.get_item(key)? {
        Some(v) if !v.is_none() => v.extract().map_err(|e| {
            let value = v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string());
            let ex = Error::InvalidValue {
                field: format!("job.{key}"),
                value,
                allowed: e.to_string(),
            };
            err(py, &ex)
        }),
        _ => default.ok_or_else(|| {
            let ex = Error::Format {
                field: format!("job.{key}"),
                message: "missing required field".into(),
            };
            err(py, &ex)
        }),
    }
}

fn protocol_from_dict(d: &Bound<'_, PyDict>) -> PyResult<Protocol> {
    let def = Protocol::default();
    Ok(Protocol {
        t_pump_on: get(d, "t_pump_on", Some(def.t_pump_on))?,
        t_control: get(d, "t_control", Some(def.t_control))?,
        t_end: get(d, "t_end", Some(def.t_end))?,
        co_range: get(d, "co_range", Some(def.co_range))?,
        map_range: get(d, "map_range", Some(def.map_range))?,
        target: get(d, "target", Some(def.target))?,
        grid_step: get(d, "grid_step", Some(def.grid_step))?,
        preload_band: get(d, "preload_band", Some(def.preload_band))?,
    })
}

/// A job from a dict: params, changes, shifts, dt, fs, and kind "program" (segments, duration),
/// "tune" (protocol) or "protocol" (protocol, tuned).
fn job_from_dict(d: &Bound<'_, PyDict>, cache: &mut ModelCache) -> PyResult<Job> {
    let kind: String = get(d, "kind", Some("program".to_string()))?;
    let protocol = match d.get_item("protocol")? {
        Some(p) if !p.is_none() => protocol_from_dict(p.downcast::<PyDict>()?)?,
        _ => Protocol::default(),
    };
    let scheme: String = get(d, "scheme", Some(sim::DEFAULT_SCHEME.name().to_string()))?;
    let scheme = Scheme::parse(&scheme).map_err(|e| err(d.py(), &e))?;
    let duration = match kind.as_str() {
        "program" => get(d, "duration", None)?,
        _ => protocol.t_end,
    };
    let cfg = SimConfig {
        duration,
        dt: get(d, "dt", Some(sim::DEFAULT_DT))?,
        fs: get(d, "fs", Some(sim::DEFAULT_FS))?,
        scheme,
    };
    let kind = match kind.as_str() {
        "program" => JobKind::Program(get(d, "segments", None)?),
        "tune" => JobKind::Tune(protocol),
        "protocol" => JobKind::Protocol {
            protocol,
            tuned: get(d, "tuned", Some(None))?,
        },
        "closed_loop" => {
            let c = match d.get_item("controller")? {
                Some(v) if !v.is_none() => controller_from_dict(v.downcast::<PyDict>()?, cache)?,
                _ => controller_from_dict(&PyDict::new(d.py()), cache)?,
            };
            JobKind::ClosedLoop {
                protocol,
                tuned: get(d, "tuned", Some(None))?,
                controller: Box::new(c),
            }
        }
        other => {
            let ex = Error::UnknownName {
                kind: "job kind",
                name: other.into(),
                known: "program, tune, protocol, closed_loop".into(),
            };
            return Err(err(d.py(), &ex));
        }
    };
    Ok(Job {
        params: get(d, "params", None)?,
        changes: get(d, "changes", Some(vec![]))?,
        shifts: get(d, "shifts", Some(vec![]))?,
        cfg,
        kind,
    })
}

/// Run one job dict (the same code path as a batch member).
#[pyfunction]
fn run_job<'py>(py: Python<'py>, job: &Bound<'py, PyDict>) -> PyResult<Bound<'py, PyDict>> {
    let job = job_from_dict(job, &mut ModelCache::new())?;
    let out = guard(py, move || crate::batch::run_job(&job))?;
    job_output_to_dict(py, out)
}

/// A batch of jobs running on a background thread pool; `poll()` hands over finished results.
#[pyclass(module = "lvadcore._core")]
struct BatchRunner {
    state: Arc<BatchState>,
    handle: Option<JoinHandle<crate::Result<()>>>,
    total: usize,
}

#[pymethods]
impl BatchRunner {
    /// `backlog` > 0: workers pause while that many results wait for `poll` (bounded memory
    /// when the consumer is slower than the runs); 0: no limit.
    #[new]
    #[pyo3(signature = (jobs, threads=0, backlog=0))]
    fn new(jobs: &Bound<'_, PyList>, threads: usize, backlog: usize) -> PyResult<Self> {
        let mut cache = ModelCache::new();
        let parsed: Vec<Job> = jobs
            .iter()
            .map(|j| job_from_dict(j.downcast::<PyDict>()?, &mut cache))
            .collect::<PyResult<_>>()?;
        let total = parsed.len();
        let state = Arc::new(BatchState::with_backlog(backlog));
        let st = Arc::clone(&state);
        let handle = std::thread::Builder::new()
            .name("lvadcore-batch".into())
            .spawn(move || run_batch(&parsed, threads, &st))
            .map_err(|e| PyRuntimeError::new_err(format!("cannot start batch thread: {e}")))?;
        Ok(BatchRunner {
            state,
            handle: Some(handle),
            total,
        })
    }

    /// Number of jobs.
    #[getter]
    fn total(&self) -> usize {
        self.total
    }

    /// Number of finished jobs (collected or not).
    #[getter]
    fn done(&self) -> usize {
        self.state.done.load(Ordering::Relaxed)
    }

    /// Stop starting new jobs (running ones finish).
    fn cancel(&self) {
        self.state.cancel();
    }

    /// Finished results since the last call: a list of `(index, result_dict | None, error | None)`.
    fn poll<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let items: Vec<(usize, crate::Result<JobOutput>)> = self.state.take();
        let out = PyList::empty(py);
        for (i, r) in items {
            let t = match r {
                Ok(o) => PyTuple::new(
                    py,
                    [
                        i.into_pyobject(py)?.into_any(),
                        job_output_to_dict(py, o)?.into_any(),
                        py.None().into_bound(py),
                    ],
                )?,
                Err(e) => PyTuple::new(
                    py,
                    [
                        i.into_pyobject(py)?.into_any(),
                        py.None().into_bound(py),
                        to_py(py, &e).into_value(py).into_bound(py).into_any(),
                    ],
                )?,
            };
            out.append(t)?;
        }
        Ok(out)
    }

    /// Wait (GIL released) for the worker thread to finish.
    fn join(&mut self, py: Python<'_>) -> PyResult<()> {
        if let Some(h) = self.handle.take() {
            let r = py.allow_threads(move || h.join());
            match r {
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(to_py(py, &e)),
                Err(_) => return Err(PyRuntimeError::new_err("batch thread panicked")),
            }
        }
        Ok(())
    }

    /// True when every job has finished.
    fn finished(&self) -> bool {
        self.state.done.load(Ordering::Relaxed) >= self.total
    }
}

/// Sample indices of the pump-flow peaks found by the causal real-time detector.
#[pyfunction]
#[pyo3(signature = (q_p, fs=sim::DEFAULT_FS))]
fn detect_peaks(py: Python<'_>, q_p: Vec<f64>, fs: f64) -> PyResult<Vec<usize>> {
    if !(fs.is_finite() && fs > 0.0) {
        return Err(err(py, &Error::invalid("fs", fs, "finite, > 0 Hz")));
    }
    Ok(py.allow_threads(|| crate::beats::detect_peaks(&q_p, fs)))
}

/// A loaded CNN preload estimator (the Rust inference used inside the closed loop).
#[pyclass(module = "lvadcore._core", frozen)]
struct CnnModel {
    inner: crate::cnn::Cnn,
}

impl CnnModel {
    /// The model `load` reads (without the GIL), running the kernels named `kernels`.
    fn loaded(
        py: Python<'_>,
        kernels: &str,
        load: impl FnOnce() -> crate::Result<crate::cnn::Cnn> + Send,
    ) -> PyResult<Self> {
        let inner = load_cnn(py, parse_kernels(py, kernels)?, load)?;
        Ok(CnnModel { inner })
    }
}

/// The kernel set named `name` (`Kernels::parse`), its error raised as Python's.
fn parse_kernels(py: Python<'_>, name: &str) -> PyResult<crate::cnn::Kernels> {
    crate::cnn::Kernels::parse(name).map_err(|e| err(py, &e))
}

/// The model `load` reads (without the GIL), set to run `kernels`: what `CnnModel` and the
/// closed-loop jobs load.
fn load_cnn(
    py: Python<'_>,
    kernels: crate::cnn::Kernels,
    load: impl FnOnce() -> crate::Result<crate::cnn::Cnn> + Send,
) -> PyResult<crate::cnn::Cnn> {
    guard(py, move || {
        let mut m = load()?;
        m.set_kernels(kernels)?;
        Ok(m)
    })
}

#[pymethods]
impl CnnModel {
    /// Load and check a `lvadcore-cnn-1` (one network) or `lvadcore-cnn-ensemble-1` safetensors file.
    /// `kernels`: `auto` (the fastest this CPU has), `avx512`, `avx2` or `portable`.
    #[new]
    #[pyo3(signature = (path, kernels = "auto"))]
    fn new(py: Python<'_>, path: std::path::PathBuf, kernels: &str) -> PyResult<Self> {
        Self::loaded(py, kernels, move || crate::cnn::Cnn::load(&path))
    }

    /// Load from the bytes of a model file (`kernels` as for the constructor).
    #[staticmethod]
    #[pyo3(signature = (data, kernels = "auto"))]
    fn from_bytes(py: Python<'_>, data: Vec<u8>, kernels: &str) -> PyResult<Self> {
        Self::loaded(py, kernels, move || crate::cnn::Cnn::from_bytes(&data))
    }

    /// The inference kernels in use: `avx512`, `avx2` or `portable`.
    #[getter]
    fn kernels(&self) -> &'static str {
        self.inner.kernels().name()
    }

    /// Samples per input window.
    #[getter]
    fn input_length(&self) -> usize {
        self.inner.input_len()
    }

    /// Networks whose estimates are averaged (1 unless the file is an ensemble).
    #[getter]
    fn members(&self) -> usize {
        self.inner.members()
    }

    /// Multiply-adds of one estimate (every member's convolutions and fully connected layers).
    #[getter]
    fn multiply_adds(&self) -> u64 {
        self.inner.multiply_adds()
    }

    /// The file's metadata (strings).
    #[getter]
    fn metadata(&self) -> std::collections::HashMap<String, String> {
        self.inner.metadata().clone()
    }

    /// Preload estimates (mmHg) for windows of shape (n, input_length), pump flow in L/min
    /// (float64 or float32).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        windows: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (shape, data): (Vec<usize>, Vec<f64>) =
            if let Ok(a) = windows.extract::<numpy::PyReadonlyArray2<'py, f64>>() {
                (a.shape().to_vec(), a.as_array().iter().copied().collect())
            } else {
                let a: numpy::PyReadonlyArray2<'py, f32> = windows.extract().map_err(|_| {
                    err(
                        py,
                        &Error::Format {
                            field: "windows".into(),
                            message: "a 2-D float64 or float32 array".into(),
                        },
                    )
                })?;
                (
                    a.shape().to_vec(),
                    a.as_array().iter().map(|&v| f64::from(v)).collect(),
                )
            };
        let (n, l) = (shape[0], shape[1]);
        if l != self.inner.input_len() {
            return Err(err(
                py,
                &Error::Shape {
                    field: "windows".into(),
                    expected: format!("(n, {})", self.inner.input_len()),
                    got: l,
                },
            ));
        }

        let model = &self.inner;
        let out = guard(py, move || {
            let mut ws = model.workspace();
            data.chunks_exact(l)
                .map(|w| model.predict(w, &mut ws))
                .collect::<crate::Result<Vec<f64>>>()
        })?;
        debug_assert_eq!(out.len(), n);
        Ok(PyArray1::from_vec(py, out))
    }
}

fn limits_of(py: Python<'_>, lo: Option<f64>, hi: Option<f64>) -> PyResult<Option<(f64, f64)>> {
    match (lo, hi) {
        (None, None) => Ok(None),
        (Some(a), Some(b)) => Ok(Some((a, b))),
        _ => Err(err(
            py,
            &Error::invalid("u_min/u_max", f64::NAN, "both or neither"),
        )),
    }
}

/// FFDL-MFAC as a standalone controller: `step(y, y_ref) -> u`.
#[pyclass(module = "lvadcore._core", name = "FfdlMfac")]
struct PyFfdl {
    inner: crate::mfac::FfdlMfac,
}

#[pymethods]
impl PyFfdl {
    #[new]
    #[pyo3(signature = (ly=3, lu=3, mu=1.0, lam=1.0, eta=0.3, eps=1e-4, phi1=None, rho=None, u0=0.0, y0=0.0, u_min=None, u_max=None))]
    fn new(
        py: Python<'_>,
        ly: usize,
        lu: usize,
        mu: f64,
        lam: f64,
        eta: f64,
        eps: f64,
        phi1: Option<Vec<f64>>,
        rho: Option<Vec<f64>>,
        u0: f64,
        y0: f64,
        u_min: Option<f64>,
        u_max: Option<f64>,
    ) -> PyResult<Self> {
        let n = ly + lu;
        let s = FfdlSettings {
            ly,
            lu,
            mu,
            lambda: lam,
            eta,
            eps,
            phi1: phi1.unwrap_or_else(|| vec![1.0; n]),
            rho: rho.unwrap_or_else(|| vec![0.05; n]),
            u0,
            y0,
            limits: limits_of(py, u_min, u_max)?,
        };
        crate::mfac::FfdlMfac::new(s)
            .map(|inner| PyFfdl { inner })
            .map_err(|e| err(py, &e))
    }

    /// One step: output `y`, reference `y_ref`; returns u(k).
    fn step(&mut self, y: f64, y_ref: f64) -> f64 {
        self.inner.step(y, y_ref)
    }

    /// Restart from (u0, y0) with zero histories and phi(1).
    fn reset(&mut self, u0: f64, y0: f64) {
        self.inner.reset(u0, y0);
    }

    /// The current pseudo-gradient estimate.
    #[getter]
    fn phi(&self) -> Vec<f64> {
        self.inner.phi().to_vec()
    }

    /// Number of pseudo-gradient resets so far.
    #[getter]
    fn resets(&self) -> u64 {
        self.inner.resets()
    }
}

/// CFDL-MFAC as a standalone controller: `step(y, y_ref) -> u`.
#[pyclass(module = "lvadcore._core", name = "CfdlMfac")]
struct PyCfdl {
    inner: crate::mfac::CfdlMfac,
}

#[pymethods]
impl PyCfdl {
    #[new]
    #[pyo3(signature = (mu=1.0, lam=1.0, eta=0.3, eps=1e-4, phi1=1.0, rho=0.05, u0=0.0, y0=0.0, u_min=None, u_max=None))]
    fn new(
        py: Python<'_>,
        mu: f64,
        lam: f64,
        eta: f64,
        eps: f64,
        phi1: f64,
        rho: f64,
        u0: f64,
        y0: f64,
        u_min: Option<f64>,
        u_max: Option<f64>,
    ) -> PyResult<Self> {
        let s = CfdlSettings {
            mu,
            lambda: lam,
            eta,
            eps,
            phi1,
            rho,
            u0,
            y0,
            limits: limits_of(py, u_min, u_max)?,
        };
        crate::mfac::CfdlMfac::new(s)
            .map(|inner| PyCfdl { inner })
            .map_err(|e| err(py, &e))
    }

    fn step(&mut self, y: f64, y_ref: f64) -> f64 {
        self.inner.step(y, y_ref)
    }

    fn reset(&mut self, u0: f64, y0: f64) {
        self.inner.reset(u0, y0);
    }

    #[getter]
    fn phi(&self) -> f64 {
        self.inner.phi()
    }

    #[getter]
    fn resets(&self) -> u64 {
        self.inner.resets()
    }
}

/// Discrete PI controller with conditional anti-windup: `step(y, y_ref) -> u`.
#[pyclass(module = "lvadcore._core", name = "PiController")]
struct PyPi {
    inner: crate::mfac::Pi,
}

#[pymethods]
impl PyPi {
    #[new]
    #[pyo3(signature = (kp, ki, dt, u0=0.0, u_min=None, u_max=None))]
    fn new(
        py: Python<'_>,
        kp: f64,
        ki: f64,
        dt: f64,
        u0: f64,
        u_min: Option<f64>,
        u_max: Option<f64>,
    ) -> PyResult<Self> {
        let limits = limits_of(py, u_min, u_max)?;
        crate::mfac::pi(kp, ki, dt, u0, limits)
            .map(|inner| PyPi { inner })
            .map_err(|e| err(py, &e))
    }

    fn step(&mut self, y: f64, y_ref: f64) -> f64 {
        self.inner.step(y, y_ref)
    }

    fn reset(&mut self, u0: f64) {
        self.inner.reset(u0);
    }
}

#[pyfunction]
fn pump_head(
    py: Python<'_>,
    params: Vec<f64>,
    q_l_min: Vec<f64>,
    rpm: f64,
) -> PyResult<Bound<'_, PyArray1<f64>>> {
    let p = Params::from_slice(&params).map_err(|e| err(py, &e))?;
    let h: Vec<f64> = q_l_min
        .iter()
        .map(|q| pump::head(&p, q / 0.06, rpm))
        .collect();
    Ok(PyArray1::from_vec(py, h))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("SPEED_MIN_RPM", pump::SPEED_MIN_RPM)?;
    m.add("SPEED_MAX_RPM", pump::SPEED_MAX_RPM)?;
    m.add("DEFAULT_DT", sim::DEFAULT_DT)?;
    m.add("DEFAULT_SCHEME", sim::DEFAULT_SCHEME.name())?;
    m.add("DEFAULT_FS", sim::DEFAULT_FS)?;
    m.add("INLET_SUCTION_MIN_S", crate::beats::INLET_SUCTION_MIN_S)?;
    m.add("DEFAULT_U_SCALE", DEFAULT_U_SCALE)?;
    m.add(
        "KERNELS",
        PyTuple::new(
            m.py(),
            crate::cnn::Kernels::ALL.map(crate::cnn::Kernels::name),
        )?,
    )?;
    m.add_function(wrap_pyfunction!(parameter_table, m)?)?;
    m.add_function(wrap_pyfunction!(preset_names, m)?)?;
    m.add_function(wrap_pyfunction!(preset_values, m)?)?;
    m.add_function(wrap_pyfunction!(channels, m)?)?;
    m.add_function(wrap_pyfunction!(beat_columns, m)?)?;
    m.add_function(wrap_pyfunction!(validate_params, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(pump_head, m)?)?;
    m.add_function(wrap_pyfunction!(run_job, m)?)?;
    m.add_function(wrap_pyfunction!(detect_peaks, m)?)?;
    m.add_function(wrap_pyfunction!(check_safety, m)?)?;
    m.add_function(wrap_pyfunction!(safety_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(mode_causes, m)?)?;
    m.add_class::<BatchRunner>()?;
    m.add_class::<CnnModel>()?;
    m.add_class::<PyFfdl>()?;
    m.add_class::<PyCfdl>()?;
    m.add_class::<PyPi>()?;
    Ok(())
}
