//! CNN preload estimator inference from an exported safetensors file (format `lvadcore-cnn-1`,
//! written by `lvadcore.export`): batch norm already folded into the convolutions, dropout omitted.
//!
//! Layers: `conv1d` (weights out x in x kernel, explicit left/right zero padding, stride),
//! `leaky_relu`, `maxpool1d`, `flatten`, `linear` (out x in). The input window (600 pump-flow
//! samples, L/min) is normalised by the stored input mean and SD, and the output de-normalised by
//! the stored output mean and SD, so the file is the whole estimator. Loading checks the format tag,
//! every tensor's dtype and shape against the architecture, the chained shapes, finiteness and the
//! SHA-256 checksum; inference reuses a [`Workspace`] and allocates nothing per call. An ensemble
//! file (`lvadcore-cnn-ensemble-1`) holds several such networks, each checked the same way, and
//! estimates their mean ([`Cnn::from_bytes`]).
//!
//! Inference runs in f32 with register-blocked convolution kernels (a block of output channels
//! times a few 8-float vectors of positions accumulate over every tap before one store), with the
//! following LeakyReLU and non-overlapping max pooling fused into the store. The kernels are
//! written once over a small vector trait and instantiated for AVX2 + FMA (picked at run time on
//! x86_64 CPUs that have them) and for plain Rust, which agree up to rounding.
#![allow(
    clippy::inline_always,
    reason = "the kernels must inline into the AVX2 entry point to be compiled with its features"
)]

use std::collections::HashMap;

use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// One inference layer.
#[derive(Debug, Clone, PartialEq)]
pub enum Layer {
    Conv1d {
        w: Vec<f32>,
        b: Vec<f32>,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad_l: usize,
        pad_r: usize,
        /// Length of each of the `stride` phase rows of the padded input (`x_padded[m stride + r]`
        /// at row r, column m). Descriptive: inference uses its own packed layout, which also
        /// fuses the pooling and leaves room for whole-vector reads.
        plen: usize,
        /// Offset into the phase rows of tap (ci, j): `(ci s + j mod s) plen + j div s`.
        taps: Vec<usize>,
    },
    LeakyRelu {
        slope: f32,
    },
    MaxPool1d {
        k: usize,
        stride: usize,
    },
    Flatten,
    Linear {
        w: Vec<f32>,
        b: Vec<f32>,
        nin: usize,
        nout: usize,
    },
}

/// Format tag of a file holding one network.
pub const FORMAT: &str = "lvadcore-cnn-1";
/// Format tag of a file holding an ensemble: several networks whose estimates are averaged.
pub const ENSEMBLE_FORMAT: &str = "lvadcore-cnn-ensemble-1";
/// Most members an ensemble file may hold.
pub const MAX_MEMBERS: usize = 64;

/// A loaded estimator: one network (`lvadcore-cnn-1`) or the mean of an ensemble's members
/// (`lvadcore-cnn-ensemble-1`, see [`Cnn::from_bytes`]).
#[derive(Debug, Clone)]
pub struct Cnn {
    nets: Vec<Net>,
    input_len: usize,
    metadata: HashMap<String, String>,
}

/// One network of an estimator.
#[derive(Debug, Clone)]
struct Net {
    layers: Vec<Layer>,
    input_len: usize,
    in_mean: f64,
    in_std: f64,
    out_mean: f64,
    out_std: f64,
    max_buf: usize,
    max_scratch: usize,
    /// The layers as executed: packed weights, fused activations.
    plan: Vec<Op>,
    /// The instruction set the kernels use, picked once at load.
    simd: Simd,
}

/// Scratch buffers for one inference at a time.
#[derive(Debug, Clone)]
pub struct Workspace {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
}

fn fmt_err(field: &str, message: impl Into<String>) -> Error {
    Error::Format {
        field: field.to_owned(),
        message: message.into(),
    }
}

fn meta_f64(meta: &HashMap<String, String>, key: &str) -> Result<f64> {
    let s = meta
        .get(key)
        .ok_or_else(|| fmt_err(key, "missing from the metadata"))?;
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| fmt_err(key, format!("not a number: {s:?}")))?;
    if !v.is_finite() {
        return Err(fmt_err(key, format!("not finite: {v}")));
    }
    Ok(v)
}

/// Largest layer field (channels, kernel, stride, padding, features) a file may declare, and the
/// largest buffer (activations, taps, scratch) a layer may need, in values. Checked before anything is
/// allocated, so a crafted header cannot make the loader reserve memory it does not have.
const LAYER_FIELD_MAX: u64 = 1_000_000;
const LAYER_VALUES_MAX: usize = 1 << 24;

fn as_usize(layer: &Value, key: &str, i: usize) -> Result<usize> {
    let name = format!("architecture[{i}].{key}");
    let v = layer
        .get(key)
        .and_then(Value::as_u64)
        .ok_or_else(|| fmt_err(&name, "missing or not a non-negative integer"))?;
    if v > LAYER_FIELD_MAX {
        #[allow(clippy::cast_precision_loss)]
        return Err(Error::invalid(
            name,
            v as f64,
            format!("an integer 0 <= value <= {LAYER_FIELD_MAX}"),
        ));
    }
    usize::try_from(v).map_err(|_| fmt_err(&name, "does not fit this platform"))
}

/// Refuse a layer whose buffer of `n` values would exceed `LAYER_VALUES_MAX`.
fn check_values(i: usize, what: &str, n: usize) -> Result<()> {
    if n > LAYER_VALUES_MAX {
        return Err(fmt_err(
            &format!("architecture[{i}]"),
            format!("{what} of {n} values (allowed: at most {LAYER_VALUES_MAX})"),
        ));
    }
    Ok(())
}

struct Tensors<'a> {
    header: serde_json::Map<String, Value>,
    data: &'a [u8],
}

impl Tensors<'_> {
    /// Raw little-endian bytes of a float32 tensor of the given shape.
    fn get(&self, name: &str, shape: &[usize]) -> Result<&[u8]> {
        let t = self
            .header
            .get(name)
            .ok_or_else(|| fmt_err(name, "tensor missing"))?;
        let dtype = t.get("dtype").and_then(Value::as_str).unwrap_or("");
        if dtype != "F32" {
            return Err(fmt_err(name, format!("dtype {dtype:?}, expected F32")));
        }
        let got: Vec<usize> = t
            .get("shape")
            .and_then(Value::as_array)
            .map(|a| {
                a.iter()
                    .filter_map(Value::as_u64)
                    .map(|v| v as usize)
                    .collect()
            })
            .unwrap_or_default();
        if got != shape {
            return Err(fmt_err(name, format!("shape {got:?}, expected {shape:?}")));
        }
        let off = t
            .get("data_offsets")
            .and_then(Value::as_array)
            .ok_or_else(|| fmt_err(name, "no data_offsets"))?;
        let (s, e) = match (
            off.first().and_then(Value::as_u64),
            off.get(1).and_then(Value::as_u64),
        ) {
            (Some(s), Some(e)) => (s as usize, e as usize),
            _ => return Err(fmt_err(name, "bad data_offsets")),
        };
        let n: usize = shape.iter().product();
        if e < s || e > self.data.len() || e - s != 4 * n {
            return Err(fmt_err(
                name,
                format!(
                    "data_offsets [{s}, {e}) do not hold {n} float32 in a {}-byte buffer",
                    self.data.len()
                ),
            ));
        }
        Ok(&self.data[s..e])
    }
}

fn floats(name: &str, bytes: &[u8]) -> Result<Vec<f32>> {
    let v: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(fmt_err(name, format!("non-finite weight at index {i}")));
    }
    Ok(v)
}

/// Sub-metadata of ensemble member `m`: the keys `members.{m}.KEY`, as `KEY`.
fn member_meta(meta: &HashMap<String, String>, m: usize) -> HashMap<String, String> {
    let prefix = format!("members.{m}.");
    meta.iter()
        .filter_map(|(k, v)| k.strip_prefix(&prefix).map(|k| (k.to_owned(), v.clone())))
        .collect()
}

/// An error of ensemble member `m`, its field named in the file's terms (`members.{m}.FIELD`).
fn in_member(m: usize, e: Error) -> Error {
    let name = |field: String| {
        if field.starts_with("members.") {
            field
        } else {
            format!("members.{m}.{field}")
        }
    };
    match e {
        Error::Format { field, message } => Error::Format {
            field: name(field),
            message,
        },
        Error::InvalidValue {
            field,
            value,
            allowed,
        } => Error::InvalidValue {
            field: name(field),
            value,
            allowed,
        },
        other => other,
    }
}

/// Multiply-adds of one pass of `layers` over an input of `input_len` samples (see
/// [`Cnn::multiply_adds`]).
fn multiply_adds(layers: &[Layer], input_len: usize) -> u64 {
    let mut len = input_len;
    let mut total = 0u64;
    for l in layers {
        let out = l.output_len(len);
        total += match l {
            Layer::Conv1d { cin, cout, k, .. } => (cin * cout * k * out) as u64,
            Layer::Linear { nin, nout, .. } => (nin * nout) as u64,
            _ => 0,
        };
        len = out;
    }
    total
}

impl Layer {
    /// Samples per channel out of this layer for `len` samples in: convolution and pooling change
    /// it, the other layers pass it on (a linear layer's output count is its `nout`).
    fn output_len(&self, len: usize) -> usize {
        match self {
            Layer::Conv1d {
                k,
                stride,
                pad_l,
                pad_r,
                ..
            } => (len + pad_l + pad_r - k) / stride + 1,
            Layer::MaxPool1d { k, stride } => (len - k) / stride + 1,
            _ => len,
        }
    }
}

fn hex(digest: &[u8]) -> String {
    digest.iter().fold(String::new(), |mut s, b| {
        use std::fmt::Write;
        let _ = write!(s, "{b:02x}");
        s
    })
}

impl Cnn {
    /// Load and check a model file.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let bytes = std::fs::read(path)
            .map_err(|e| fmt_err("model", format!("{}: {e}", path.display())))?;
        Self::from_bytes(&bytes)
    }

    /// Parse and check a safetensors buffer.
    ///
    /// An ensemble file (`format` = `lvadcore-cnn-ensemble-1`) holds `members` networks, 1 to
    /// [`MAX_MEMBERS`]: member m's tensors are `members.{m}.layers.{i}.weight|bias` and its metadata
    /// the keys of a one-network file under `members.{m}.` (architecture, normalisation, checksum),
    /// each checked as that file's would be. The file's own `input_length` must be every member's, and
    /// its `checksum` is the SHA-256 hex of the members' checksums (their hex strings, in member
    /// order, concatenated). The estimate is the mean of the members' estimates.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        if bytes.len() < 8 {
            return Err(fmt_err(
                "model",
                format!("{} bytes: too short for a safetensors file", bytes.len()),
            ));
        }
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap_or([0; 8]));
        if n == 0 || n > 100_000_000 || 8 + n as usize > bytes.len() {
            return Err(fmt_err(
                "model",
                format!(
                    "header length {n} does not fit a {}-byte file (not a safetensors file?)",
                    bytes.len()
                ),
            ));
        }
        let header_bytes = &bytes[8..8 + n as usize];
        let header: Value = serde_json::from_slice(header_bytes)
            .map_err(|e| fmt_err("model header", e.to_string()))?;
        let Value::Object(mut header) = header else {
            return Err(fmt_err("model header", "not a JSON object"));
        };
        let meta: HashMap<String, String> = match header.remove("__metadata__") {
            Some(Value::Object(m)) => m
                .into_iter()
                .filter_map(|(k, v)| v.as_str().map(|s| (k, s.to_owned())))
                .collect(),
            _ => return Err(fmt_err("__metadata__", "missing: not an lvadcore model")),
        };
        let tensors = Tensors {
            header,
            data: &bytes[8 + n as usize..],
        };
        let nets = match meta.get("format").map(String::as_str) {
            Some(FORMAT) => vec![Net::build(&meta, &tensors, "")?],
            Some(ENSEMBLE_FORMAT) => Self::load_members(&meta, &tensors)?,
            other => {
                return Err(fmt_err(
                    "format",
                    format!("{other:?}, expected \"{FORMAT}\" or \"{ENSEMBLE_FORMAT}\""),
                ))
            }
        };
        Ok(Cnn {
            input_len: nets[0].input_len,
            nets,
            metadata: meta,
        })
    }

    /// The checked members of an ensemble file.
    fn load_members(meta: &HashMap<String, String>, tensors: &Tensors) -> Result<Vec<Net>> {
        let k = meta_f64(meta, "members")?;
        #[allow(clippy::cast_precision_loss)]
        if !(k.fract() == 0.0 && (1.0..=MAX_MEMBERS as f64).contains(&k)) {
            return Err(Error::invalid(
                "members",
                k,
                format!("an integer 1 <= members <= {MAX_MEMBERS}"),
            ));
        }
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let input_len = meta_f64(meta, "input_length")?.max(0.0) as usize;
        let mut hasher = Sha256::new();
        let mut nets = Vec::new();
        for m in 0..k as usize {
            let sub = member_meta(meta, m);
            let net =
                Net::build(&sub, tensors, &format!("members.{m}.")).map_err(|e| in_member(m, e))?;
            if net.input_len != input_len {
                return Err(fmt_err(
                    &format!("members.{m}.input_length"),
                    format!(
                        "{} samples, but the ensemble's input_length is {input_len}",
                        net.input_len
                    ),
                ));
            }
            hasher.update(sub.get("checksum").map_or("", String::as_str).as_bytes());
            nets.push(net);
        }
        let digest = hex(&hasher.finalize());
        match meta.get("checksum") {
            Some(c) if c.eq_ignore_ascii_case(&digest) => Ok(nets),
            Some(c) => Err(fmt_err(
                "checksum",
                format!("file says {c}, the members' checksums hash to {digest}"),
            )),
            None => Err(fmt_err("checksum", "missing")),
        }
    }

    /// Members whose estimates are averaged (1 for a one-network file).
    #[must_use]
    pub fn members(&self) -> usize {
        self.nets.len()
    }

    #[must_use]
    pub fn input_len(&self) -> usize {
        self.input_len
    }

    #[must_use]
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// Multiply-adds of one estimate: every member's convolutions (each output sample of each
    /// filter: `cin x k`) and fully connected layers (`nin x nout`). Activations, pooling, the
    /// normalisation and the biases are not counted. With a CPU's peak multiply-add rate this
    /// bounds how fast any kernel can run the file.
    #[must_use]
    pub fn multiply_adds(&self) -> u64 {
        self.nets
            .iter()
            .map(|n| multiply_adds(&n.layers, n.input_len))
            .sum()
    }

    /// Each member's layers and normalisation `[input_mean, input_std, output_mean, output_std]`
    /// (what `crate::firmware` encodes).
    #[must_use]
    pub fn member_parts(&self) -> Vec<(&[Layer], [f64; 4])> {
        self.nets
            .iter()
            .map(|n| {
                (
                    n.layers.as_slice(),
                    [n.in_mean, n.in_std, n.out_mean, n.out_std],
                )
            })
            .collect()
    }

    /// The layers of the first (for a one-network file, the only) member.
    #[must_use]
    pub fn layers(&self) -> &[Layer] {
        &self.nets[0].layers
    }

    /// The kernels every member runs (never [`Kernels::Auto`]: the choice it resolved to).
    #[must_use]
    pub fn kernels(&self) -> Kernels {
        self.nets[0].simd.kernels()
    }

    /// Run every member with `kernels` from now on (`Auto`: the fastest this CPU has, which is
    /// what loading picks). Asking for kernels this CPU lacks is an error, and changes nothing.
    pub fn set_kernels(&mut self, kernels: Kernels) -> Result<()> {
        let simd = kernels.simd();
        if !simd.available() {
            let runs: Vec<&str> = Kernels::ALL
                .into_iter()
                .filter(|k| k.supported())
                .map(Kernels::name)
                .collect();
            return Err(Error::InvalidValue {
                field: "kernels".into(),
                value: kernels.name().into(),
                allowed: format!("what this CPU runs: {}", runs.join(", ")),
            });
        }
        for net in &mut self.nets {
            if net.simd.registers() != simd.registers() {
                let (plan, scratch) = build_plan(&net.layers, net.input_len, simd.registers());
                net.plan = plan;
                // A workspace made before this grows once in `Net::predict`.
                net.max_scratch = net.max_scratch.max(scratch);
            }
            net.simd = simd;
        }
        Ok(())
    }

    /// Scratch buffers sized for every member.
    #[must_use]
    pub fn workspace(&self) -> Workspace {
        let buf = self.nets.iter().map(|n| n.max_buf).max().unwrap_or(0);
        let scratch = self.nets.iter().map(|n| n.max_scratch).max().unwrap_or(0);
        Workspace {
            a: vec![0.0; buf],
            b: vec![0.0; buf],
            c: vec![0.0; scratch],
        }
    }

    /// Estimate preload (mmHg) from one window of pump flow (L/min): the mean of the members'.
    pub fn predict(&self, window: &[f64], ws: &mut Workspace) -> Result<f64> {
        if window.len() != self.input_len {
            return Err(Error::Shape {
                field: "window".into(),
                expected: format!("{} samples", self.input_len),
                got: window.len(),
            });
        }
        let sum: f64 = self.nets.iter().map(|n| n.predict(window, ws)).sum();
        #[allow(clippy::cast_precision_loss)]
        Ok(sum / self.nets.len() as f64)
    }
}

impl Net {
    /// Build and check one network from its metadata and the tensors named `{prefix}layers.*`.
    fn build(meta: &HashMap<String, String>, tensors: &Tensors, prefix: &str) -> Result<Net> {
        let input_len = meta_f64(meta, "input_length")? as usize;
        if !(16..=100_000).contains(&input_len) {
            return Err(Error::invalid(
                "input_length",
                input_len as f64,
                "16 <= length <= 100000",
            ));
        }
        let (in_mean, in_std) = (meta_f64(meta, "input_mean")?, meta_f64(meta, "input_std")?);
        let (out_mean, out_std) = (
            meta_f64(meta, "output_mean")?,
            meta_f64(meta, "output_std")?,
        );
        if in_std <= 0.0 || out_std <= 0.0 {
            return Err(fmt_err("input_std/output_std", "must be > 0"));
        }
        let arch: Value = serde_json::from_str(
            meta.get("architecture")
                .ok_or_else(|| fmt_err("architecture", "missing"))?,
        )
        .map_err(|e| fmt_err("architecture", e.to_string()))?;
        let arch = arch
            .as_array()
            .ok_or_else(|| fmt_err("architecture", "not a JSON list"))?;

        let mut layers = Vec::with_capacity(arch.len());
        let mut hasher = Sha256::new();
        let (mut ch, mut len) = (1usize, input_len);
        let mut flat = false;
        let mut max_buf = input_len;
        let mut max_scratch = 0usize;
        let mut wi = 0usize;
        for (i, l) in arch.iter().enumerate() {
            let ty = l
                .get("type")
                .and_then(Value::as_str)
                .ok_or_else(|| fmt_err(&format!("architecture[{i}].type"), "missing"))?;
            let layer = match ty {
                "conv1d" => {
                    let (cin, cout, k) = (
                        as_usize(l, "in", i)?,
                        as_usize(l, "out", i)?,
                        as_usize(l, "kernel", i)?,
                    );
                    let (stride, pad_l, pad_r) = (
                        as_usize(l, "stride", i)?,
                        as_usize(l, "pad_left", i)?,
                        as_usize(l, "pad_right", i)?,
                    );
                    if flat || cin != ch || k == 0 || stride == 0 || cout == 0 {
                        return Err(fmt_err(&format!("architecture[{i}]"), format!("conv1d in={cin} k={k} stride={stride} does not follow {ch} channels")));
                    }
                    let padded = len + pad_l + pad_r;
                    if padded < k {
                        return Err(fmt_err(
                            &format!("architecture[{i}]"),
                            "kernel longer than the padded input",
                        ));
                    }
                    let out_len = (padded - k) / stride + 1;
                    check_values(i, "kernel taps", cin * k)?;
                    check_values(i, "output", cout * out_len)?;
                    let plen = padded_phase_len(len, pad_l, k, stride, out_len);
                    check_values(
                        i,
                        "padded input",
                        cin.saturating_mul(stride).saturating_mul(plen),
                    )?;
                    max_scratch = max_scratch.max(cin * stride * plen);
                    let taps: Vec<usize> = (0..cin * k)
                        .map(|c| ((c / k) * stride + (c % k) % stride) * plen + (c % k) / stride)
                        .collect();
                    len = out_len;
                    ch = cout;
                    let (wn, bn) = (
                        format!("{prefix}layers.{wi}.weight"),
                        format!("{prefix}layers.{wi}.bias"),
                    );
                    let (wb, bb) = (
                        tensors.get(&wn, &[cout, cin, k])?,
                        tensors.get(&bn, &[cout])?,
                    );
                    hasher.update(wb);
                    hasher.update(bb);
                    wi += 1;
                    Layer::Conv1d {
                        w: floats(&wn, wb)?,
                        b: floats(&bn, bb)?,
                        cin,
                        cout,
                        k,
                        stride,
                        pad_l,
                        pad_r,
                        plen,
                        taps,
                    }
                }
                "leaky_relu" => {
                    let slope = l
                        .get("slope")
                        .and_then(Value::as_f64)
                        .ok_or_else(|| fmt_err(&format!("architecture[{i}].slope"), "missing"))?;
                    if !(0.0..1.0).contains(&slope) {
                        return Err(Error::invalid(
                            format!("architecture[{i}].slope"),
                            slope,
                            "0 <= slope < 1",
                        ));
                    }
                    Layer::LeakyRelu {
                        slope: slope as f32,
                    }
                }
                "maxpool1d" => {
                    let (k, stride) = (as_usize(l, "kernel", i)?, as_usize(l, "stride", i)?);
                    if flat || k == 0 || stride == 0 || len < k {
                        return Err(fmt_err(
                            &format!("architecture[{i}]"),
                            "maxpool1d does not fit its input",
                        ));
                    }
                    len = (len - k) / stride + 1;
                    Layer::MaxPool1d { k, stride }
                }
                "flatten" => {
                    flat = true;
                    len *= ch;
                    ch = 1;
                    Layer::Flatten
                }
                "linear" => {
                    let (nin, nout) = (as_usize(l, "in", i)?, as_usize(l, "out", i)?);
                    if !flat || nin != len || nout == 0 {
                        return Err(fmt_err(
                            &format!("architecture[{i}]"),
                            format!(
                                "linear in={nin} does not follow {len} features (flatten first)"
                            ),
                        ));
                    }
                    len = nout;
                    let (wn, bn) = (
                        format!("{prefix}layers.{wi}.weight"),
                        format!("{prefix}layers.{wi}.bias"),
                    );
                    let (wb, bb) = (tensors.get(&wn, &[nout, nin])?, tensors.get(&bn, &[nout])?);
                    hasher.update(wb);
                    hasher.update(bb);
                    wi += 1;
                    Layer::Linear {
                        w: floats(&wn, wb)?,
                        b: floats(&bn, bb)?,
                        nin,
                        nout,
                    }
                }
                other => {
                    return Err(fmt_err(
                        &format!("architecture[{i}].type"),
                        format!("unknown layer {other:?}"),
                    ))
                }
            };
            max_buf = max_buf.max(ch * len);
            layers.push(layer);
        }
        if !(flat && len == 1) {
            return Err(fmt_err(
                "architecture",
                format!("must end in one output, ends in {ch} x {len}"),
            ));
        }
        let digest = hex(&hasher.finalize());
        match meta.get("checksum") {
            Some(c) if c.eq_ignore_ascii_case(&digest) => {}
            Some(c) => {
                return Err(fmt_err(
                    "checksum",
                    format!("file says {c}, weights hash to {digest}"),
                ))
            }
            None => return Err(fmt_err("checksum", "missing")),
        }
        let simd = Simd::detect();
        let (plan, plan_scratch) = build_plan(&layers, input_len, simd.registers());
        Ok(Net {
            plan,
            simd,
            max_scratch: max_scratch.max(plan_scratch),
            layers,
            input_len,
            in_mean,
            in_std,
            out_mean,
            out_std,
            max_buf,
        })
    }

    /// This network's estimate (mmHg) of a window of `input_len` samples; grows `ws` if it is
    /// too small for this network (once: a workspace from `Cnn::workspace` fits every member).
    fn predict(&self, window: &[f64], ws: &mut Workspace) -> f64 {
        if ws.a.len() < self.max_buf || ws.b.len() < self.max_buf || ws.c.len() < self.max_scratch {
            ws.a.resize(ws.a.len().max(self.max_buf), 0.0);
            ws.b.resize(ws.b.len().max(self.max_buf), 0.0);
            ws.c.resize(ws.c.len().max(self.max_scratch), 0.0);
        }
        let inv = 1.0 / self.in_std;
        for (d, &x) in ws.a.iter_mut().zip(window) {
            *d = ((x - self.in_mean) * inv) as f32;
        }
        let y = self.simd.run(&self.plan, ws);
        f64::from(y) * self.out_std + self.out_mean
    }
}

/// Instruction set of the inference kernels: the fastest the CPU has, detected at load
/// ([`Kernels::Auto`]), or one named by [`Cnn::set_kernels`]. All give the same results up to
/// rounding: every output sums its taps in the same order; the AVX2 and AVX-512 kernels fuse each
/// multiply-add (FMA) where the portable ones round the product and the sum separately, and the
/// fully connected layers add their partial sums across 8 or 16 lanes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernels {
    /// The fastest kernels this CPU runs: AVX-512, then AVX2 + FMA, then portable.
    Auto,
    /// 16-lane AVX-512F kernels (x86_64 CPUs with AVX-512F, checked at run time).
    Avx512,
    /// 8-lane AVX2 + FMA kernels (x86_64 CPUs with both, checked at run time).
    Avx2,
    /// Plain Rust on 8-float arrays, which the compiler vectorises for the baseline target: runs
    /// everywhere.
    Portable,
}

impl Kernels {
    /// Every choice, in order of preference.
    pub const ALL: [Kernels; 4] = [
        Kernels::Auto,
        Kernels::Avx512,
        Kernels::Avx2,
        Kernels::Portable,
    ];

    /// The choice of [`Kernels::name`] `name`: `auto`, `avx512`, `avx2` or `portable`.
    pub fn parse(name: &str) -> Result<Self> {
        Kernels::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::UnknownName {
                kind: "kernels",
                name: name.to_owned(),
                known: Kernels::ALL.map(Kernels::name).join(", "),
            })
    }

    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Auto => "auto",
            Kernels::Avx512 => "avx512",
            Kernels::Avx2 => "avx2",
            Kernels::Portable => "portable",
        }
    }

    /// Whether this CPU runs these kernels (`auto` and `portable` run everywhere).
    #[must_use]
    pub fn supported(self) -> bool {
        self.simd().available()
    }

    /// The kernels this choice stands for on this CPU (`Auto`: the fastest it has).
    fn simd(self) -> Simd {
        match self {
            Kernels::Auto => Simd::detect(),
            Kernels::Avx512 => Simd::Avx512,
            Kernels::Avx2 => Simd::Avx2Fma,
            Kernels::Portable => Simd::Portable,
        }
    }
}

/// The kernels one network runs: a [`Kernels`] choice resolved on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Simd {
    /// 16-lane AVX-512F (FMA is part of AVX-512F).
    Avx512,
    /// 8-lane AVX2 with FMA.
    Avx2Fma,
    /// Plain Rust on 8-float arrays.
    Portable,
}

impl Simd {
    /// The fastest kernels this CPU has.
    fn detect() -> Self {
        [Simd::Avx512, Simd::Avx2Fma]
            .into_iter()
            .find(|s| s.available())
            .unwrap_or(Simd::Portable)
    }

    fn available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2Fma => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            Simd::Avx512 | Simd::Avx2Fma => false,
            Simd::Portable => true,
        }
    }

    fn registers(self) -> Registers {
        match self {
            Simd::Avx512 => Registers::ThirtyTwo,
            Simd::Avx2Fma | Simd::Portable => Registers::Sixteen,
        }
    }

    fn kernels(self) -> Kernels {
        match self {
            Simd::Avx512 => Kernels::Avx512,
            Simd::Avx2Fma => Kernels::Avx2,
            Simd::Portable => Kernels::Portable,
        }
    }

    /// Run `plan` on the normalised input in `ws.a` with these kernels.
    fn run(self, plan: &[Op], ws: &mut Workspace) -> f32 {
        // A `Simd` other than `Portable` is only made where `available()` said so: `Simd::detect`
        // and `Cnn::set_kernels` check it; this re-check costs a cached flag read per network.
        match self {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: this CPU has AVX-512F (checked just now).
            Simd::Avx512 if self.available() => unsafe { run_avx512(plan, ws) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: this CPU has AVX2 and FMA (checked just now).
            Simd::Avx2Fma if self.available() => unsafe { run_avx2(plan, ws) },
            // SAFETY: the portable vector type needs no instruction-set extension.
            _ => unsafe { run_plan::<Portable>(plan, ws) },
        }
    }
}

/// One step of the executed stack.
#[derive(Debug, Clone)]
enum Op {
    Conv(ConvPlan),
    LeakyRelu(f32),
    MaxPool { k: usize, stride: usize },
    Flatten,
    Linear(LinearPlan),
}

/// Register blocking of a group of output channels: `co` channels times `nv` vectors of
/// positions stay in registers over every input channel and tap.
#[derive(Debug, Clone, Copy)]
struct Block {
    co0: usize,
    co: usize,
    nv: usize,
}

/// Vector registers of an instruction set: how many accumulators a register block may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Registers {
    /// 16 (AVX2; the portable type compiles to SSE or AVX2): at most 12 accumulators, 6 channels.
    Sixteen,
    /// 32 (AVX-512): at most 24 accumulators, 10 channels.
    ThirtyTwo,
}

impl Registers {
    /// Most output channels per register block.
    fn max_co(self) -> usize {
        match self {
            Registers::Sixteen => 6,
            Registers::ThirtyTwo => MAX_BLOCK_CO,
        }
    }

    /// Vectors of positions per tile for a block of `co` output channels.
    fn vectors_for(self, co: usize) -> usize {
        // AVX-512's 32 registers take one step more per row: 1-4 channels at 4 vectors, 5-7 at
        // 3. Wider tiles did not help on the default model (Skylake-SP, 2026-12-21: 3-4 channels
        // at 6 vectors measured no faster than at 4).
        let wide = usize::from(self == Registers::ThirtyTwo);
        match co {
            1 | 2 => 4,
            3 | 4 => 3 + wide,
            5..=7 => 2 + wide,
            _ => 2,
        }
    }
}

/// A convolution prepared for the kernels.
#[derive(Debug, Clone)]
struct ConvPlan {
    cin: usize,
    cout: usize,
    len: usize,
    out_len: usize,
    /// Phases of the scratch layout: the stride times the fused pooling.
    phases: usize,
    pad_l: usize,
    /// Length of each phase row in the scratch buffer, with room for the last tile's overrun.
    plen: usize,
    /// Non-overlapping max pooling fused into the store (1: none): output `t` is the max of the
    /// convolution outputs `pool t + q`, `q < pool`.
    pool: usize,
    /// Offset into the phase rows of tap (ci, j) of pooling offset q, at `(q cin + ci) k + j`:
    /// padded index `P = phases t + q stride + j` sits at row `ci phases + P mod phases`, column
    /// `t + (q stride + j) div phases`.
    taps: Vec<usize>,
    blocks: Vec<Block>,
    /// Weights of each block, tap-major: `w[block start + (ci k + j) co + c]`.
    wp: Vec<f32>,
    b: Vec<f32>,
    /// Slope of a LeakyReLU fused into the store.
    slope: Option<f32>,
}

/// A fully connected layer with an optional fused LeakyReLU.
#[derive(Debug, Clone)]
struct LinearPlan {
    w: Vec<f32>,
    b: Vec<f32>,
    nin: usize,
    nout: usize,
    slope: Option<f32>,
}

/// Most output channels per register block (of any [`Registers`]).
const MAX_BLOCK_CO: usize = 10;
/// Lanes of the portable vector type (and of AVX2).
const LANES: usize = 8;
/// Most lanes of any vector type below (AVX-512): plans leave room for tiles this wide.
const MAX_LANES: usize = 16;
/// Most vectors per tile ([`Registers::vectors_for`]).
const MAX_NV: usize = 4;

/// The executed stack of `layers` (activations fused into the layer before them) and the scratch
/// length the convolutions need.
fn build_plan(layers: &[Layer], input_len: usize, regs: Registers) -> (Vec<Op>, usize) {
    let mut plan: Vec<Op> = Vec::with_capacity(layers.len());
    let mut scratch = 0usize;
    let mut len = input_len;
    // Set when a convolution took in the max pooling that follows it.
    let mut skip_pool = false;
    for (li, layer) in layers.iter().enumerate() {
        match layer {
            Layer::Conv1d {
                w,
                b,
                cin,
                cout,
                k,
                stride,
                pad_l,
                ..
            } => {
                let (cin, cout, k, stride) = (*cin, *cout, *k, *stride);
                let conv_len = layer.output_len(len);
                // A following LeakyReLU (monotonic) and non-overlapping max pooling fuse in.
                let mut next = layers[li + 1..].iter();
                let mut after = next.next();
                if let Some(Layer::LeakyRelu { .. }) = after {
                    after = next.next();
                }
                let pool = match after {
                    Some(Layer::MaxPool1d { k: pk, stride: ps }) if pk == ps && *pk > 1 => *pk,
                    _ => 1,
                };
                if pool > 1 {
                    skip_pool = true;
                }
                let out_len = conv_len / pool;
                let phases = stride * pool;
                let nblocks = cout.div_ceil(regs.max_co());
                let per = cout.div_ceil(nblocks);
                let blocks: Vec<Block> = (0..nblocks)
                    .map(|i| {
                        let co0 = i * per;
                        let co = per.min(cout - co0);
                        Block {
                            co0,
                            co,
                            nv: regs.vectors_for(co),
                        }
                    })
                    .filter(|bl| bl.co > 0)
                    .collect();
                // Every tile reads whole vectors: the last one may run past `out_len`.
                let span = blocks
                    .iter()
                    .map(|bl| out_len.div_ceil(bl.nv * MAX_LANES) * bl.nv * MAX_LANES)
                    .max()
                    .unwrap_or(out_len);
                let reach = ((pool - 1) * stride + k - 1) / phases;
                let plen = (reach + span).max((len + pad_l).div_ceil(phases));
                scratch = scratch.max(cin * phases * plen);
                let mut taps = Vec::with_capacity(pool * cin * k);
                for q in 0..pool {
                    for ci in 0..cin {
                        for j in 0..k {
                            let p = q * stride + j;
                            taps.push((ci * phases + p % phases) * plen + p / phases);
                        }
                    }
                }
                let nk = cin * k;
                let mut wp = Vec::with_capacity(cout * nk);
                for bl in &blocks {
                    for c in 0..nk {
                        for co in bl.co0..bl.co0 + bl.co {
                            wp.push(w[co * nk + c]);
                        }
                    }
                }
                plan.push(Op::Conv(ConvPlan {
                    cin,
                    cout,
                    len,
                    out_len,
                    phases,
                    pad_l: *pad_l,
                    plen,
                    pool,
                    taps,
                    blocks,
                    wp,
                    b: b.clone(),
                    slope: None,
                }));
                len = out_len;
            }
            Layer::LeakyRelu { slope } => match plan.last_mut() {
                Some(Op::Conv(c)) if c.slope.is_none() => c.slope = Some(*slope),
                Some(Op::Linear(l)) if l.slope.is_none() => l.slope = Some(*slope),
                _ => plan.push(Op::LeakyRelu(*slope)),
            },
            Layer::MaxPool1d { .. } if skip_pool => skip_pool = false,
            Layer::MaxPool1d { k, stride } => {
                len = layer.output_len(len);
                plan.push(Op::MaxPool {
                    k: *k,
                    stride: *stride,
                });
            }
            Layer::Flatten => plan.push(Op::Flatten),
            Layer::Linear { w, b, nin, nout } => {
                len = *nout;
                plan.push(Op::Linear(LinearPlan {
                    w: w.clone(),
                    b: b.clone(),
                    nin: *nin,
                    nout: *nout,
                    slope: None,
                }));
            }
        }
    }
    (plan, scratch)
}

/// A float vector of `LANES` lanes.
///
/// # Safety
///
/// Every method may use instructions of the implementing type's instruction set: callers must
/// know the CPU has it (the portable type needs nothing). Pointers must be valid for `LANES`
/// floats.
trait Vector: Copy {
    /// Lanes (at most [`MAX_LANES`]).
    const LANES: usize;
    unsafe fn splat(x: f32) -> Self;
    unsafe fn load(p: *const f32) -> Self;
    unsafe fn store(self, p: *mut f32);
    /// `self * a + b` (fused on FMA hardware).
    unsafe fn mul_add(self, a: Self, b: Self) -> Self;
    /// LeakyReLU with `0 <= slope < 1`: `max(x, slope x)`.
    unsafe fn leaky(self, slope: Self) -> Self;
    unsafe fn max(self, o: Self) -> Self;
}

#[derive(Clone, Copy)]
struct Portable([f32; LANES]);

impl Vector for Portable {
    const LANES: usize = LANES;
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self {
        Portable([x; LANES])
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        // SAFETY: the caller guarantees `p` is valid for LANES floats.
        Portable(unsafe { p.cast::<[f32; LANES]>().read_unaligned() })
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        // SAFETY: the caller guarantees `p` is valid for LANES floats.
        unsafe { p.cast::<[f32; LANES]>().write_unaligned(self.0) }
    }
    #[inline(always)]
    unsafe fn mul_add(self, a: Self, b: Self) -> Self {
        let mut r = b.0;
        for ((r, x), y) in r.iter_mut().zip(self.0).zip(a.0) {
            *r += x * y;
        }
        Portable(r)
    }
    #[inline(always)]
    unsafe fn leaky(self, slope: Self) -> Self {
        let mut r = self.0;
        for (r, s) in r.iter_mut().zip(slope.0) {
            *r = r.max(*r * s);
        }
        Portable(r)
    }
    #[inline(always)]
    unsafe fn max(self, o: Self) -> Self {
        let mut r = self.0;
        for (r, o) in r.iter_mut().zip(o.0) {
            *r = r.max(o);
        }
        Portable(r)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_max_ps, _mm256_mul_ps, _mm256_set1_ps,
        _mm256_storeu_ps,
    };

    #[derive(Clone, Copy)]
    pub(super) struct Avx2(__m256);

    // SAFETY (for every method): the caller guarantees AVX2 and FMA (the trait's contract) and,
    // for loads and stores, that the pointer is valid for 8 floats.
    impl super::Vector for Avx2 {
        const LANES: usize = 8;
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            // SAFETY: AVX is present (trait contract).
            Avx2(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            // SAFETY: AVX is present and `p` is valid for 8 floats (trait contract).
            Avx2(unsafe { _mm256_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            // SAFETY: AVX is present and `p` is valid for 8 floats (trait contract).
            unsafe { _mm256_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        unsafe fn mul_add(self, a: Self, b: Self) -> Self {
            // SAFETY: FMA is present (trait contract).
            Avx2(unsafe { _mm256_fmadd_ps(self.0, a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn leaky(self, slope: Self) -> Self {
            // SAFETY: AVX is present (trait contract).
            Avx2(unsafe { _mm256_max_ps(self.0, _mm256_mul_ps(self.0, slope.0)) })
        }
        #[inline(always)]
        unsafe fn max(self, o: Self) -> Self {
            // SAFETY: AVX is present (trait contract).
            Avx2(unsafe { _mm256_max_ps(self.0, o.0) })
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::{
        __m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_max_ps, _mm512_mul_ps, _mm512_set1_ps,
        _mm512_storeu_ps,
    };

    #[derive(Clone, Copy)]
    pub(super) struct Avx512(__m512);

    // SAFETY (for every method): the caller guarantees AVX-512F (the trait's contract) and, for
    // loads and stores, that the pointer is valid for 16 floats.
    impl super::Vector for Avx512 {
        const LANES: usize = 16;
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            // SAFETY: AVX-512F is present (trait contract).
            Avx512(unsafe { _mm512_set1_ps(x) })
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            // SAFETY: AVX-512F is present and `p` is valid for 16 floats (trait contract).
            Avx512(unsafe { _mm512_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            // SAFETY: AVX-512F is present and `p` is valid for 16 floats (trait contract).
            unsafe { _mm512_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        unsafe fn mul_add(self, a: Self, b: Self) -> Self {
            // SAFETY: AVX-512F is present (trait contract).
            Avx512(unsafe { _mm512_fmadd_ps(self.0, a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn leaky(self, slope: Self) -> Self {
            // SAFETY: AVX-512F is present (trait contract).
            Avx512(unsafe { _mm512_max_ps(self.0, _mm512_mul_ps(self.0, slope.0)) })
        }
        #[inline(always)]
        unsafe fn max(self, o: Self) -> Self {
            // SAFETY: AVX-512F is present (trait contract).
            Avx512(unsafe { _mm512_max_ps(self.0, o.0) })
        }
    }
}

/// The whole forward pass with AVX-512F kernels.
///
/// # Safety
///
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn run_avx512(plan: &[Op], ws: &mut Workspace) -> f32 {
    // SAFETY: the caller guarantees AVX-512F, the instruction set of `Avx512`.
    unsafe { run_plan::<avx512::Avx512>(plan, ws) }
}

/// The whole forward pass with AVX2 + FMA kernels.
///
/// # Safety
///
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2(plan: &[Op], ws: &mut Workspace) -> f32 {
    // SAFETY: the caller guarantees AVX2 and FMA, the instruction set of `Avx2`.
    unsafe { run_plan::<avx2::Avx2>(plan, ws) }
}

/// Run the plan on the normalised input in `ws.a`; returns the (normalised) output.
///
/// Every kernel checks the lengths it relies on.
///
/// # Safety
///
/// The CPU must have the instruction set of `V` (none for `Portable`; see [`Vector`]).
#[inline(always)]
unsafe fn run_plan<V: Vector>(plan: &[Op], ws: &mut Workspace) -> f32 {
    let (mut src, mut dst) = (&mut ws.a, &mut ws.b);
    let scratch = &mut ws.c;
    let mut n = 0usize; // values in `src` (channels x length)
    let mut len = 0usize; // length of each channel row in `src`
    for op in plan {
        match op {
            Op::Conv(c) => {
                // SAFETY: the instruction set of `V` is available (this function's contract).
                unsafe {
                    conv::<V>(
                        c,
                        &src[..c.cin * c.len],
                        scratch,
                        &mut dst[..c.cout * c.out_len],
                    );
                }
                len = c.out_len;
                n = c.cout * len;
                std::mem::swap(&mut src, &mut dst);
            }
            Op::LeakyRelu(slope) => {
                for v in &mut src[..n] {
                    *v = v.max(*v * slope);
                }
            }
            Op::MaxPool { k, stride } => {
                let ch = n / len;
                let out_len = (len - k) / stride + 1;
                for (c, drow) in dst[..ch * out_len].chunks_exact_mut(out_len).enumerate() {
                    let row = &src[c * len..(c + 1) * len];
                    for (t, d) in drow.iter_mut().enumerate() {
                        let s = t * stride;
                        *d = row[s..s + k]
                            .iter()
                            .copied()
                            .fold(f32::NEG_INFINITY, f32::max);
                    }
                }
                len = out_len;
                n = ch * len;
                std::mem::swap(&mut src, &mut dst);
            }
            Op::Flatten => len = n,
            Op::Linear(l) => {
                // SAFETY: the instruction set of `V` is available (this function's contract).
                unsafe { linear::<V>(l, &src[..l.nin], &mut dst[..l.nout]) };
                len = l.nout;
                n = len;
                std::mem::swap(&mut src, &mut dst);
            }
        }
    }
    src[0]
}

/// Convolution: copy the input zero-padded into `scratch` as `phases` rows per channel
/// (`phase[ci][r][m] = x_padded[ci][m phases + r]`, so every tap reads a contiguous run), then
/// run the register-blocked kernel on each block of output channels.
///
/// # Safety
///
/// The CPU must have the instruction set of `V`.
#[inline(always)]
unsafe fn conv<V: Vector>(c: &ConvPlan, x: &[f32], scratch: &mut [f32], out: &mut [f32]) {
    let (s, plen) = (c.phases, c.plen);
    for (xrow, rows) in x
        .chunks_exact(c.len)
        .zip(scratch.chunks_exact_mut(s * plen))
    {
        match s {
            1 => split_phases::<1>(xrow, rows, c.pad_l, plen),
            2 => split_phases::<2>(xrow, rows, c.pad_l, plen),
            3 => split_phases::<3>(xrow, rows, c.pad_l, plen),
            4 => split_phases::<4>(xrow, rows, c.pad_l, plen),
            _ => {
                rows.fill(0.0);
                for (i, &v) in xrow.iter().enumerate() {
                    let p = i + c.pad_l;
                    rows[(p % s) * plen + p / s] = v;
                }
            }
        }
    }
    let scratch = &scratch[..c.cin * s * plen];
    let nk = c.taps.len() / c.pool;
    let mut woff = 0;
    for bl in &c.blocks {
        let w = &c.wp[woff..woff + nk * bl.co];
        woff += nk * bl.co;
        let args = (
            scratch,
            c.taps.as_slice(),
            w,
            &c.b[..],
            c.slope,
            &mut *out,
            c.out_len,
            bl.co0,
            c.pool,
        );
        // SAFETY (every arm): the instruction set of `V` is available (this function's contract).
        match (bl.co, bl.nv) {
            (1, 4) => unsafe { conv_block::<V, 1, 4>(args) },
            (2, 4) => unsafe { conv_block::<V, 2, 4>(args) },
            (3, 3) => unsafe { conv_block::<V, 3, 3>(args) },
            (3, 4) => unsafe { conv_block::<V, 3, 4>(args) },
            (4, 3) => unsafe { conv_block::<V, 4, 3>(args) },
            (4, 4) => unsafe { conv_block::<V, 4, 4>(args) },
            (5, 2) => unsafe { conv_block::<V, 5, 2>(args) },
            (5, 3) => unsafe { conv_block::<V, 5, 3>(args) },
            (6, 2) => unsafe { conv_block::<V, 6, 2>(args) },
            (6, 3) => unsafe { conv_block::<V, 6, 3>(args) },
            (7, 2) => unsafe { conv_block::<V, 7, 2>(args) },
            (7, 3) => unsafe { conv_block::<V, 7, 3>(args) },
            (8, 2) => unsafe { conv_block::<V, 8, 2>(args) },
            (9, 2) => unsafe { conv_block::<V, 9, 2>(args) },
            (10, 2) => unsafe { conv_block::<V, 10, 2>(args) },
            _ => unreachable!(
                "no kernel for blocks of {} channels x {} vectors",
                bl.co, bl.nv
            ),
        }
    }
}

/// Zero-pad one input row by `pad_l` on the left and split it into `S` phase rows of `plen`
/// (`rows[r plen + m] = x_padded[m S + r]`, zero beyond the input).
#[inline(always)]
fn split_phases<const S: usize>(x: &[f32], rows: &mut [f32], pad_l: usize, plen: usize) {
    rows.fill(0.0);
    let len = x.len();
    // Padded chunks m_lo .. m_hi lie wholly inside the input: a straight S-way deinterleave.
    let m_lo = pad_l.div_ceil(S);
    let m_hi = ((len + pad_l) / S).max(m_lo);
    let i_lo = (m_lo * S - pad_l).min(len);
    let i_hi = (m_hi * S - pad_l).clamp(i_lo, len);
    if S == 1 {
        rows[pad_l..pad_l + len].copy_from_slice(x);
        return;
    }
    for (i, &v) in x.iter().enumerate().take(i_lo) {
        let p = i + pad_l;
        rows[(p % S) * plen + p / S] = v;
    }
    for (i, &v) in x.iter().enumerate().skip(i_hi) {
        let p = i + pad_l;
        rows[(p % S) * plen + p / S] = v;
    }
    let mut split: [&mut [f32]; S] = std::array::from_fn(|_| <&mut [f32]>::default());
    let mut rest = rows;
    for row in &mut split {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(plen);
        *row = &mut head[m_lo..m_lo + (i_hi - i_lo) / S];
        rest = tail;
    }
    for (m, chunk) in x[i_lo..i_hi].chunks_exact(S).enumerate() {
        for r in 0..S {
            split[r][m] = chunk[r];
        }
    }
}

type BlockArgs<'a> = (
    &'a [f32],
    &'a [usize],
    &'a [f32],
    &'a [f32],
    Option<f32>,
    &'a mut [f32],
    usize,
    usize,
    usize,
);

/// Output channels `co0 .. co0 + CO` over all positions, in tiles of `NV` vectors: each tile's
/// `CO x NV` accumulators start at the bias and take every tap (input channel and kernel index)
/// in order; with pooling this is done for each pooling offset and the maximum kept; then the
/// fused LeakyReLU and one store.
///
/// # Safety
///
/// The CPU must have the instruction set of `V`; all memory accesses are checked here.
#[inline(always)]
unsafe fn conv_block<V: Vector, const CO: usize, const NV: usize>(
    (xs, taps, w, bias, slope, out, out_len, co0, pool): BlockArgs<'_>,
) {
    let lanes = V::LANES;
    let tw = NV * lanes;
    let tiles = out_len.div_ceil(tw);
    let max_tap = taps.iter().copied().max().unwrap_or(0);
    let nk = taps.len() / pool.max(1);
    // These bounds make every raw access below in range.
    assert!(max_tap + tiles * tw <= xs.len(), "scratch too short");
    assert!(pool >= 1 && w.len() == nk * CO, "packed weights");
    assert!(
        NV <= MAX_NV && lanes <= MAX_LANES,
        "tile wider than the tail buffer"
    );
    assert!(bias.len() >= co0 + CO && out.len() >= (co0 + CO) * out_len);
    let xp = xs.as_ptr();
    let wp = w.as_ptr();
    for tile in 0..tiles {
        let t0 = tile * tw;
        // SAFETY: the vector instructions are available (caller's contract, see `run_plan`);
        // reads are at `off + t0 + v lanes + 0..lanes <= max_tap + tiles tw <= xs.len()` and
        // `c CO + co < nk CO == w.len()`, both asserted above.
        let acc = unsafe {
            let mut best = [[V::splat(0.0); NV]; CO];
            for (q, qtaps) in taps.chunks_exact(nk).enumerate() {
                let mut acc = [[V::splat(0.0); NV]; CO];
                for (co, a) in acc.iter_mut().enumerate() {
                    *a = [V::splat(bias[co0 + co]); NV];
                }
                for (c, &off) in qtaps.iter().enumerate() {
                    let p = xp.add(off + t0);
                    let mut xv = [V::splat(0.0); NV];
                    for (v, x) in xv.iter_mut().enumerate() {
                        *x = V::load(p.add(v * lanes));
                    }
                    let wc = wp.add(c * CO);
                    for (co, a) in acc.iter_mut().enumerate() {
                        let wv = V::splat(*wc.add(co));
                        for v in 0..NV {
                            a[v] = wv.mul_add(xv[v], a[v]);
                        }
                    }
                }
                if q == 0 {
                    best = acc;
                } else {
                    for (b, a) in best.iter_mut().zip(&acc) {
                        for v in 0..NV {
                            b[v] = b[v].max(a[v]);
                        }
                    }
                }
            }
            if let Some(s) = slope {
                let sv = V::splat(s);
                for a in &mut best {
                    for v in a.iter_mut() {
                        *v = v.leaky(sv);
                    }
                }
            }
            best
        };
        let valid = tw.min(out_len - t0);
        for (co, a) in acc.iter().enumerate() {
            let orow = &mut out[(co0 + co) * out_len + t0..(co0 + co) * out_len + t0 + valid];
            if valid == tw {
                for (v, av) in a.iter().enumerate() {
                    // SAFETY: `orow` holds `tw = NV lanes` floats; the vector ISA is available.
                    unsafe { av.store(orow.as_mut_ptr().add(v * lanes)) };
                }
            } else {
                let mut tmp = [0.0f32; MAX_NV * MAX_LANES];
                for (v, av) in a.iter().enumerate() {
                    // SAFETY: `tmp` holds MAX_NV MAX_LANES >= NV lanes floats (asserted above); the
                    // vector ISA is available.
                    unsafe { av.store(tmp.as_mut_ptr().add(v * lanes)) };
                }
                orow.copy_from_slice(&tmp[..valid]);
            }
        }
    }
}

/// Fully connected layer: eight (then four, then one) rows at a time share each input vector load.
///
/// # Safety
///
/// The CPU must have the instruction set of `V`.
#[inline(always)]
unsafe fn linear<V: Vector>(l: &LinearPlan, x: &[f32], out: &mut [f32]) {
    assert!(x.len() == l.nin && l.w.len() == l.nin * l.nout && out.len() == l.nout);
    let mut o = 0;
    while o + 8 <= l.nout {
        // SAFETY: the instruction set of `V` is available (this function's contract).
        unsafe { linear_rows::<V, 8>(l, x, out, o) };
        o += 8;
    }
    if o + 4 <= l.nout {
        // SAFETY: the instruction set of `V` is available (this function's contract).
        unsafe { linear_rows::<V, 4>(l, x, out, o) };
        o += 4;
    }
    while o < l.nout {
        // SAFETY: the instruction set of `V` is available (this function's contract).
        unsafe { linear_rows::<V, 1>(l, x, out, o) };
        o += 1;
    }
}

/// Rows `o .. o + R` of a fully connected layer.
///
/// # Safety
///
/// The CPU must have the instruction set of `V`; all memory accesses are checked here.
#[inline(always)]
unsafe fn linear_rows<V: Vector, const R: usize>(
    l: &LinearPlan,
    x: &[f32],
    out: &mut [f32],
    o: usize,
) {
    let nin = l.nin;
    let lanes = V::LANES;
    let nv = nin / lanes;
    let body = nv * lanes;
    assert!(x.len() == nin && (o + R) * nin <= l.w.len());
    let wp = l.w.as_ptr();
    let xp = x.as_ptr();
    let mut sums = [0.0f32; R];
    // SAFETY: the vector ISA is available (caller's contract); rows `o + r < o + R` and
    // `i lanes + lanes <= body <= nin`, so reads stay in `w` and `x` (lengths asserted above).
    unsafe {
        let mut acc = [V::splat(0.0); R];
        for i in 0..nv {
            let xv = V::load(xp.add(i * lanes));
            for (r, a) in acc.iter_mut().enumerate() {
                *a = V::load(wp.add((o + r) * nin + i * lanes)).mul_add(xv, *a);
            }
        }
        for (a, s) in acc.iter().zip(sums.iter_mut()) {
            let mut part = [0.0f32; MAX_LANES];
            a.store(part.as_mut_ptr());
            *s = part[..lanes].iter().sum();
        }
    }
    for (r, s) in sums.iter().enumerate() {
        let row = &l.w[(o + r) * nin..(o + r + 1) * nin];
        let tail: f32 = row[body..].iter().zip(&x[body..]).map(|(a, b)| a * b).sum();
        let mut y = l.b[o + r] + s + tail;
        if let Some(sl) = l.slope {
            y = y.max(y * sl);
        }
        out[o + r] = y;
    }
}

/// Length of each phase row of the padded input: enough for every tap of every output
/// (`Layer::Conv1d::plen`).
fn padded_phase_len(len: usize, pad_l: usize, k: usize, stride: usize, out_len: usize) -> usize {
    let need = (out_len - 1) * stride + k; // last padded index read, plus one
    need.max(len + pad_l).div_ceil(stride)
}

#[cfg(test)]
mod tests {
    use super::{multiply_adds, Cnn, Kernels, Layer, Simd, Workspace};

    /// Deterministic pseudo-random numbers in [-1, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f32 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        }
    }

    fn conv(
        r: &mut Lcg,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: (usize, usize),
    ) -> Layer {
        Layer::Conv1d {
            w: (0..cout * cin * k).map(|_| 0.5 * r.next()).collect(),
            b: (0..cout).map(|_| 0.1 * r.next()).collect(),
            cin,
            cout,
            k,
            stride,
            pad_l: pad.0,
            pad_r: pad.1,
            plen: 0,
            taps: Vec::new(),
        }
    }

    fn linear(r: &mut Lcg, nin: usize, nout: usize) -> Layer {
        Layer::Linear {
            w: (0..nin * nout).map(|_| 0.4 * r.next()).collect(),
            b: (0..nout).map(|_| 0.1 * r.next()).collect(),
            nin,
            nout,
        }
    }

    /// Every register-block shape, phase count 1 to 6, fused and unfused pooling and activations.
    fn layers(r: &mut Lcg) -> Vec<Layer> {
        let relu = || Layer::LeakyRelu { slope: 0.01 };
        vec![
            conv(r, 1, 1, 5, 1, (2, 2)),
            relu(),
            conv(r, 1, 2, 4, 1, (1, 2)),
            relu(),
            conv(r, 2, 6, 3, 2, (1, 1)),
            relu(),
            Layer::MaxPool1d { k: 2, stride: 2 },
            conv(r, 6, 7, 3, 1, (1, 1)),
            Layer::MaxPool1d { k: 3, stride: 3 },
            relu(),
            conv(r, 7, 13, 2, 3, (0, 1)),
            Layer::MaxPool1d { k: 2, stride: 2 },
            relu(),
            Layer::MaxPool1d { k: 3, stride: 2 },
            relu(),
            conv(r, 13, 4, 1, 1, (0, 0)),
            Layer::Flatten,
            linear(r, 4, 13),
            relu(),
            linear(r, 13, 1),
        ]
    }

    /// Straightforward f64 forward pass of `layers`.
    fn reference(layers: &[Layer], x: &[f32]) -> f64 {
        let mut a: Vec<Vec<f64>> = vec![x.iter().map(|&v| f64::from(v)).collect()];
        for l in layers {
            a = match l {
                Layer::Conv1d {
                    w,
                    b,
                    cin,
                    cout,
                    k,
                    stride,
                    pad_l,
                    pad_r,
                    ..
                } => {
                    let len = a[0].len();
                    let out_len = (len + pad_l + pad_r - k) / stride + 1;
                    (0..*cout)
                        .map(|co| {
                            (0..out_len)
                                .map(|t| {
                                    let mut s = f64::from(b[co]);
                                    for (ci, row) in a.iter().enumerate() {
                                        for j in 0..*k {
                                            let i = t * stride + j;
                                            if i >= *pad_l && i - pad_l < len {
                                                s += f64::from(w[(co * cin + ci) * k + j])
                                                    * row[i - pad_l];
                                            }
                                        }
                                    }
                                    s
                                })
                                .collect()
                        })
                        .collect()
                }
                Layer::LeakyRelu { slope } => a
                    .iter()
                    .map(|row| {
                        row.iter()
                            .map(|&v| if v < 0.0 { v * f64::from(*slope) } else { v })
                            .collect()
                    })
                    .collect(),
                Layer::MaxPool1d { k, stride } => a
                    .iter()
                    .map(|row| {
                        (0..=(row.len() - k) / stride)
                            .map(|t| {
                                row[t * stride..t * stride + k]
                                    .iter()
                                    .copied()
                                    .fold(f64::NEG_INFINITY, f64::max)
                            })
                            .collect()
                    })
                    .collect(),
                Layer::Flatten => vec![a.concat()],
                Layer::Linear { w, b, nin, nout } => vec![(0..*nout)
                    .map(|o| {
                        f64::from(b[o])
                            + (0..*nin)
                                .map(|i| f64::from(w[o * nin + i]) * a[0][i])
                                .sum::<f64>()
                    })
                    .collect()],
            };
        }
        a[0][0]
    }

    #[test]
    fn kernels_match_reference_on_every_block_shape() {
        let mut r = Lcg(3);
        let layers = layers(&mut r);
        let (plan, _) = super::build_plan(&layers, 203, super::Registers::Sixteen);
        let phases: Vec<(usize, usize, bool)> = plan
            .iter()
            .filter_map(|op| match op {
                super::Op::Conv(c) => Some((c.phases, c.pool, c.slope.is_some())),
                _ => None,
            })
            .collect();
        let fused = [
            (1, 1, true),
            (1, 1, true),
            (4, 2, true),
            (3, 3, true),
            (6, 2, true),
        ];
        assert_eq!(phases, [&fused[..], &[(1, 1, false)]].concat());
        assert_eq!(plan.len(), 6 + 4 + 1); // 6 conv, pool, relu, flatten, 2 linear
        check(&layers, 203, &mut r);
    }

    #[test]
    fn kernels_handle_padding_wider_than_input() {
        let mut r = Lcg(5);
        let layers = vec![
            conv(&mut r, 1, 2, 8, 4, (5, 3)),
            conv(&mut r, 2, 3, 4, 1, (3, 3)),
            Layer::Flatten,
            linear(&mut r, 3 * 4, 1),
        ];
        check(&layers, 2, &mut r);
    }

    #[test]
    fn kernels_match_reference_for_every_channel_count() {
        // Every block shape of both register blockings: 1 to 2 x MAX_BLOCK_CO + 1 output channels.
        let mut r = Lcg(11);
        for cout in 1..=2 * super::MAX_BLOCK_CO + 1 {
            let layers = vec![
                conv(&mut r, 2, cout, 5, 1, (2, 2)),
                Layer::LeakyRelu { slope: 0.1 },
                Layer::Flatten,
                linear(&mut r, cout * 97, 1),
            ];
            check(&layers, 97, &mut r);
        }
    }

    /// Every kernel set this CPU has, on the plans of both register blockings, against the
    /// reference on random inputs of length `len`.
    fn check(layers: &[Layer], len: usize, r: &mut Lcg) {
        // A CPU without AVX-512 (or AVX2) tests the others.
        let simds: Vec<Simd> = [Simd::Portable, Simd::Avx2Fma, Simd::Avx512]
            .into_iter()
            .filter(|s| s.available())
            .collect();
        for regs in [super::Registers::Sixteen, super::Registers::ThirtyTwo] {
            let (plan, scratch) = super::build_plan(layers, len, regs);
            let mut ws = Workspace {
                a: vec![0.0; 4096],
                b: vec![0.0; 4096],
                c: vec![0.0; scratch],
            };
            for _ in 0..20 {
                let x: Vec<f32> = (0..len).map(|_| r.next()).collect();
                let want = reference(layers, &x);
                for &simd in &simds {
                    ws.a[..len].copy_from_slice(&x);
                    let got = simd.run(&plan, &mut ws);
                    let err = (f64::from(got) - want).abs();
                    assert!(
                        err < 1e-5 * (1.0 + want.abs()),
                        "{simd:?} on {regs:?}: {got} vs {want}"
                    );
                }
            }
        }
    }

    /// The model that ships with the package.
    fn default_model() -> Cnn {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../python/lvadcore/data/default_cnn.safetensors"
        );
        Cnn::load(std::path::Path::new(path)).unwrap()
    }

    #[test]
    fn portable_matches_detected_on_default_model() {
        let fast = default_model();
        assert_eq!(
            fast.kernels(),
            Simd::detect().kernels(),
            "load picks the fastest"
        );
        let mut portable = fast.clone();
        portable.set_kernels(Kernels::Portable).unwrap();
        assert!(portable.nets.iter().all(|n| n.simd == Simd::Portable));
        let mut others = Vec::new();
        for k in [Kernels::Avx2, Kernels::Avx512] {
            let mut m = fast.clone();
            if k.supported() {
                m.set_kernels(k).unwrap();
                assert_eq!(m.kernels(), k);
                others.push(m);
            } else {
                // Refused, and nothing changed.
                let e = m.set_kernels(k).unwrap_err().to_string();
                assert!(e.contains("kernels") && e.contains(k.name()), "{e}");
                assert_eq!(m.kernels(), fast.kernels());
            }
        }
        let mut wp = portable.workspace();
        let mut worst: f64 = 0.0;
        for w in 0..30 {
            let x: Vec<f64> = (0..fast.input_len())
                .map(|i| 5.0 + 3.0 * ((i as f64) * 0.03 + f64::from(w)).sin())
                .collect();
            let b = portable.predict(&x, &mut wp).unwrap();
            for m in &others {
                let a = m.predict(&x, &mut m.workspace()).unwrap();
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst <= 1e-4, "max |SIMD - portable| = {worst} mmHg");
    }

    #[test]
    fn multiply_adds_of_the_default_model_by_hand() {
        let cnn = default_model();
        // Fig. 3 on 600 samples, cin x cout x kernel x output length: four 'same' convolutions at
        // 600; stride 2 (padding 3) to 300, pooled to 150; stride 2 (padding 2) to 75, pooled to
        // 37; two 'same' convolutions at 37; then 370 -> 100 -> 20 -> 1.
        let convs = 3 * 30 * 600
            + 3 * 3 * 20 * 600
            + 3 * 5 * 10 * 600
            + 5 * 10 * 7 * 600
            + 10 * 10 * 7 * 300
            + 10 * 10 * 5 * 75
            + 2 * (10 * 10 * 3 * 37);
        let fc = 370 * 100 + 100 * 20 + 20;
        let per_net: u64 = convs + fc;
        assert_eq!(per_net, 770_720);
        assert_eq!(cnn.multiply_adds(), per_net * cnn.members() as u64);
        // A strided, padded convolution with pooling, by hand.
        let conv = Layer::Conv1d {
            w: vec![0.0; 2 * 3 * 4],
            b: vec![0.0; 3],
            cin: 2,
            cout: 3,
            k: 4,
            stride: 2,
            pad_l: 1,
            pad_r: 2,
            plen: 0,
            taps: Vec::new(),
        };
        // (10 + 1 + 2 - 4) / 2 + 1 = 5 outputs, pooled (5 - 2) / 1 + 1 = 4, flattened 12 -> 1.
        let layers = [
            conv,
            Layer::MaxPool1d { k: 2, stride: 1 },
            Layer::Flatten,
            Layer::Linear {
                w: vec![0.0; 12],
                b: vec![0.0],
                nin: 12,
                nout: 1,
            },
        ];
        assert_eq!(multiply_adds(&layers, 10), 2 * 3 * 4 * 5 + 12);
    }

    #[test]
    fn kernel_names_round_trip_and_bad_names_are_refused() {
        for k in Kernels::ALL {
            assert_eq!(Kernels::parse(k.name()).unwrap(), k);
        }
        let e = Kernels::parse("sse9").unwrap_err().to_string();
        assert!(
            e.contains("kernels") && e.contains("sse9") && e.contains("avx512"),
            "{e}"
        );
        assert!(Kernels::Auto.supported() && Kernels::Portable.supported());
    }
}
