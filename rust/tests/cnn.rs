//! CNN inference: a model written here in the exported format must load, match a naive f64
//! reference forward pass, and every malformed file must be refused with a typed error.
#![allow(clippy::needless_range_loop)] // the reference forward pass is written index by index on purpose

use lvadcore::cnn::Cnn;
use lvadcore::Error;
use sha2::{Digest, Sha256};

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

#[derive(Clone)]
enum L {
    Conv {
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pl: usize,
        pr: usize,
    },
    Relu,
    Pool,
    Flat,
    Lin {
        nin: usize,
        nout: usize,
    },
}

fn arch() -> Vec<L> {
    // The paper-shaped network at a reduced length of 64 samples.
    vec![
        L::Conv {
            cin: 1,
            cout: 3,
            k: 8,
            stride: 1,
            pl: 3,
            pr: 4,
        },
        L::Relu,
        L::Conv {
            cin: 3,
            cout: 4,
            k: 5,
            stride: 1,
            pl: 2,
            pr: 2,
        },
        L::Relu,
        L::Conv {
            cin: 4,
            cout: 5,
            k: 7,
            stride: 2,
            pl: 3,
            pr: 3,
        },
        L::Relu,
        L::Pool,
        L::Conv {
            cin: 5,
            cout: 5,
            k: 3,
            stride: 1,
            pl: 1,
            pr: 1,
        },
        L::Relu,
        L::Flat,
        L::Lin { nin: 80, nout: 6 },
        L::Relu,
        L::Lin { nin: 6, nout: 1 },
    ]
}

struct Model {
    layers: Vec<L>,
    weights: Vec<(Vec<f32>, Vec<f32>)>,
}

fn make_model(seed: u64) -> Model {
    let mut r = Lcg(seed);
    let layers = arch();
    let mut weights = Vec::new();
    for l in &layers {
        match l {
            L::Conv { cin, cout, k, .. } => weights.push((
                (0..cout * cin * k).map(|_| 0.4 * r.next()).collect(),
                (0..*cout).map(|_| 0.1 * r.next()).collect(),
            )),
            L::Lin { nin, nout } => weights.push((
                (0..nin * nout).map(|_| 0.3 * r.next()).collect(),
                (0..*nout).map(|_| 0.1 * r.next()).collect(),
            )),
            _ => {}
        }
    }
    Model { layers, weights }
}

fn to_bytes(
    m: &Model,
    tamper: impl Fn(&mut serde_json::Map<String, serde_json::Value>, &mut Vec<u8>),
) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut data = Vec::new();
    let mut hasher = Sha256::new();
    let mut arch = Vec::new();
    let mut wi = 0;
    for l in &m.layers {
        let shape: Option<(Vec<usize>, usize)> = match l {
            L::Conv {
                cin,
                cout,
                k,
                stride,
                pl,
                pr,
            } => {
                arch.push(serde_json::json!({"type":"conv1d","in":cin,"out":cout,"kernel":k,"stride":stride,"pad_left":pl,"pad_right":pr}));
                Some((vec![*cout, *cin, *k], *cout))
            }
            L::Lin { nin, nout } => {
                arch.push(serde_json::json!({"type":"linear","in":nin,"out":nout}));
                Some((vec![*nout, *nin], *nout))
            }
            L::Relu => {
                arch.push(serde_json::json!({"type":"leaky_relu","slope":0.01}));
                None
            }
            L::Pool => {
                arch.push(serde_json::json!({"type":"maxpool1d","kernel":2,"stride":2}));
                None
            }
            L::Flat => {
                arch.push(serde_json::json!({"type":"flatten"}));
                None
            }
        };
        if let Some((shape, nb)) = shape {
            let (w, b) = &m.weights[wi];
            for (name, vals, shp) in [
                (format!("layers.{wi}.weight"), w, shape),
                (format!("layers.{wi}.bias"), b, vec![nb]),
            ] {
                let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
                hasher.update(&bytes);
                header.insert(name, serde_json::json!({"dtype":"F32","shape":shp,"data_offsets":[data.len(), data.len() + bytes.len()]}));
                data.extend(bytes);
            }
            wi += 1;
        }
    }
    let digest = hasher.finalize().iter().fold(String::new(), |mut s, b| {
        use std::fmt::Write;
        let _ = write!(s, "{b:02x}");
        s
    });
    header.insert(
        "__metadata__".into(),
        serde_json::json!({
            "format": "lvadcore-cnn-1", "architecture": serde_json::Value::Array(arch).to_string(),
            "input_length": "64", "fs": "200", "input_mean": "3.5", "input_std": "2.0",
            "output_mean": "10.0", "output_std": "5.0", "checksum": digest,
        }),
    );
    tamper(&mut header, &mut data);
    let h = serde_json::Value::Object(header).to_string().into_bytes();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

fn reference_forward(m: &Model, x: &[f64]) -> f64 {
    let mut a: Vec<Vec<f64>> = vec![x.iter().map(|v| (v - 3.5) / 2.0).collect()];
    let mut flat: Vec<f64> = Vec::new();
    let mut wi = 0;
    for l in &m.layers {
        match l {
            L::Conv {
                cin,
                cout,
                k,
                stride,
                pl,
                pr,
            } => {
                let (w, b) = &m.weights[wi];
                wi += 1;
                let len = a[0].len();
                let out_len = (len + pl + pr - k) / stride + 1;
                let mut o = vec![vec![0.0; out_len]; *cout];
                for co in 0..*cout {
                    for t in 0..out_len {
                        let mut s = f64::from(b[co]);
                        for ci in 0..*cin {
                            for j in 0..*k {
                                let idx = (t * stride + j) as i64 - *pl as i64;
                                if idx >= 0 && (idx as usize) < len {
                                    s +=
                                        f64::from(w[(co * cin + ci) * k + j]) * a[ci][idx as usize];
                                }
                            }
                        }
                        o[co][t] = s;
                    }
                }
                a = o;
            }
            L::Relu => {
                for row in &mut a {
                    for v in row.iter_mut() {
                        if *v < 0.0 {
                            *v *= 0.01;
                        }
                    }
                }
                for v in &mut flat {
                    if *v < 0.0 {
                        *v *= 0.01;
                    }
                }
            }
            L::Pool => {
                a = a
                    .iter()
                    .map(|r| r.chunks_exact(2).map(|c| c[0].max(c[1])).collect())
                    .collect();
            }
            L::Flat => flat = a.concat(),
            L::Lin { nin, nout } => {
                let (w, b) = &m.weights[wi];
                wi += 1;
                flat = (0..*nout)
                    .map(|o| {
                        f64::from(b[o])
                            + (0..*nin)
                                .map(|i| f64::from(w[o * nin + i]) * flat[i])
                                .sum::<f64>()
                    })
                    .collect();
            }
        }
    }
    flat[0] * 5.0 + 10.0
}

#[test]
fn matches_reference_forward() {
    let m = make_model(7);
    let cnn = Cnn::from_bytes(&to_bytes(&m, |_, _| {})).unwrap();
    let mut ws = cnn.workspace();
    let mut r = Lcg(99);
    let mut worst: f64 = 0.0;
    for _ in 0..200 {
        let x: Vec<f64> = (0..64).map(|_| 3.5 + 3.0 * f64::from(r.next())).collect();
        let got = cnn.predict(&x, &mut ws).unwrap();
        worst = worst.max((got - reference_forward(&m, &x)).abs());
    }
    assert!(worst < 1e-4, "max |rust - reference| = {worst}");
    assert!(cnn.predict(&[0.0; 10], &mut ws).is_err());
}

fn refused(bytes: &[u8], field_part: &str) {
    match Cnn::from_bytes(bytes) {
        Ok(_) => panic!("accepted a bad file ({field_part})"),
        Err(e) => {
            assert!(
                matches!(e, Error::Format { .. } | Error::InvalidValue { .. }),
                "{e:?}"
            );
            assert!(
                e.to_string().contains(field_part),
                "{e} should name {field_part}"
            );
        }
    }
}

#[test]
fn malformed_files_are_refused() {
    let m = make_model(3);
    let good = to_bytes(&m, |_, _| {});
    refused(&good[..5], "model");
    refused(&good[..good.len() - 4], "layers.");
    refused(
        b"\x80\x04\x95pickle-protocol-bytes-not-safetensors",
        "model",
    );
    refused(&to_bytes(&m, |_, d| d[0] ^= 1), "checksum");
    refused(
        &to_bytes(&m, |_, d| d[0..4].copy_from_slice(&f32::NAN.to_le_bytes())),
        "non-finite",
    );
    refused(
        &to_bytes(&m, |h, _| {
            h["layers.0.weight"]["shape"] = serde_json::json!([3, 1, 7]);
        }),
        "layers.0.weight",
    );
    refused(
        &to_bytes(&m, |h, _| {
            h["__metadata__"]["format"] = serde_json::json!("other");
        }),
        "format",
    );
    refused(
        &to_bytes(&m, |h, _| {
            h["__metadata__"]["input_std"] = serde_json::json!("0");
        }),
        "input_std",
    );
    refused(
        &to_bytes(&m, |h, _| {
            h["__metadata__"]
                .as_object_mut()
                .unwrap()
                .remove("checksum");
        }),
        "checksum",
    );
    refused(
        &to_bytes(&m, |h, _| {
            h["layers.1.bias"]["dtype"] = serde_json::json!("F64");
        }),
        "layers.1.bias",
    );
}

/// An ensemble file of the given one-network files: tensors and metadata of member m under
/// `members.{m}.`, the data blocks concatenated.
fn ensemble_bytes(
    singles: &[Vec<u8>],
    tamper: impl Fn(&mut serde_json::Map<String, serde_json::Value>),
) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut meta = serde_json::Map::new();
    let mut data = Vec::new();
    let mut hasher = Sha256::new();
    for (m, bytes) in singles.iter().enumerate() {
        let n = usize::try_from(u64::from_le_bytes(bytes[..8].try_into().unwrap())).unwrap();
        let serde_json::Value::Object(mut h) = serde_json::from_slice(&bytes[8..8 + n]).unwrap()
        else {
            panic!("header")
        };
        let body = &bytes[8 + n..];
        if let Some(serde_json::Value::Object(mm)) = h.remove("__metadata__") {
            for (k, v) in mm {
                if k == "checksum" {
                    hasher.update(v.as_str().unwrap().as_bytes());
                }
                meta.insert(format!("members.{m}.{k}"), v);
            }
        }
        let base = data.len();
        data.extend_from_slice(body);
        for (name, mut info) in h {
            let off = info["data_offsets"].as_array().unwrap().clone();
            let (s, e) = (
                usize::try_from(off[0].as_u64().unwrap()).unwrap(),
                usize::try_from(off[1].as_u64().unwrap()).unwrap(),
            );
            info["data_offsets"] = serde_json::json!([base + s, base + e]);
            header.insert(format!("members.{m}.{name}"), info);
        }
    }
    let digest = hasher.finalize().iter().fold(String::new(), |mut s, b| {
        use std::fmt::Write;
        let _ = write!(s, "{b:02x}");
        s
    });
    meta.insert("format".into(), "lvadcore-cnn-ensemble-1".into());
    meta.insert("members".into(), singles.len().to_string().into());
    meta.insert("input_length".into(), "64".into());
    meta.insert("checksum".into(), digest.into());
    header.insert("__metadata__".into(), serde_json::Value::Object(meta));
    tamper(&mut header);
    let h = serde_json::Value::Object(header).to_string().into_bytes();
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

#[test]
fn ensemble_is_the_mean_of_its_members() {
    let models: Vec<Model> = (0..3).map(|s| make_model(20 + s)).collect();
    let singles: Vec<Vec<u8>> = models.iter().map(|m| to_bytes(m, |_, _| {})).collect();
    let ens = Cnn::from_bytes(&ensemble_bytes(&singles, |_| {})).unwrap();
    assert_eq!(ens.members(), 3);
    assert_eq!(ens.input_len(), 64);
    let one = Cnn::from_bytes(&ensemble_bytes(&singles[..1], |_| {})).unwrap();
    let single = Cnn::from_bytes(&singles[0]).unwrap();
    assert_eq!(single.members(), 1);
    let mut ws = ens.workspace();
    let mut r = Lcg(5);
    let mut worst: f64 = 0.0;
    for _ in 0..100 {
        let x: Vec<f64> = (0..64).map(|_| 3.5 + 3.0 * f64::from(r.next())).collect();
        let want = models.iter().map(|m| reference_forward(m, &x)).sum::<f64>() / 3.0;
        worst = worst.max((ens.predict(&x, &mut ws).unwrap() - want).abs());
        // A one-member ensemble is its member, to the bit.
        let (a, b) = (
            one.predict(&x, &mut ws).unwrap(),
            single.predict(&x, &mut ws).unwrap(),
        );
        assert!(a.to_bits() == b.to_bits(), "{a} vs {b}");
    }
    assert!(
        worst < 1e-4,
        "max |ensemble - mean of references| = {worst}"
    );
    assert!(ens.predict(&[0.0; 10], &mut ws).is_err());
}

#[test]
fn malformed_ensembles_are_refused() {
    let singles: Vec<Vec<u8>> = (0..2)
        .map(|s| to_bytes(&make_model(30 + s), |_, _| {}))
        .collect();
    // (metadata key, value written there, what the error must name)
    for (key, value, needle) in [
        ("members", "0", "members"),
        ("members", "65", "members"),
        ("members", "1.5", "members"),
        ("members", "3", "members.2."),
        ("checksum", "00", "checksum"),
        ("input_length", "65", "members.0.input_length"),
        ("members.1.input_std", "-1", "members.1.input_std"),
        ("members.1.checksum", "ab", "members.1.checksum"),
    ] {
        let bytes = ensemble_bytes(&singles, |h| {
            h["__metadata__"][key] = value.into();
        });
        refused(&bytes, needle);
    }
    refused(
        &ensemble_bytes(&singles, |h| {
            h.remove("members.1.layers.2.bias");
        }),
        "members.1.layers.2.bias",
    );
    refused(
        &ensemble_bytes(&singles, |h| {
            h["__metadata__"]
                .as_object_mut()
                .unwrap()
                .remove("members.0.architecture");
        }),
        "members.0.architecture",
    );
}
