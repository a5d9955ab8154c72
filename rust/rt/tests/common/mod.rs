//! A small model blob built by hand and a synthetic pump-flow trace, for the runtime's tests.
#![allow(dead_code)]

use lvadcore_rt::cnn::{crc32, MAGIC, VERSION};

/// Deterministic pseudo-random numbers in [-1, 1).
pub struct Lcg(pub u64);
impl Lcg {
    pub fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

#[derive(Clone, Copy, Debug)]
pub enum L {
    Conv(usize, usize, usize, usize, usize, usize), // cin cout k stride pad_l pad_r
    Relu,
    Pool(usize, usize),
    Flat,
    Lin(usize, usize),
}

pub struct Owned {
    pub arch: Vec<u32>,
    pub norm: Vec<f64>,
    pub weights: Vec<f32>,
    pub crc: u32,
    pub layers: Vec<L>,
}

impl Owned {
    pub fn blob(&self) -> lvadcore_rt::cnn::Blob<'_> {
        lvadcore_rt::cnn::Blob {
            arch: &self.arch,
            norm: &self.norm,
            weights: &self.weights,
            crc32: self.crc,
        }
    }

    pub fn reseal(&mut self) {
        self.crc = crc32(&self.arch, &self.norm, &self.weights);
    }
}

/// A one-member blob of `layers` on `input_len` samples with random weights.
pub fn build(layers: &[L], input_len: usize, seed: u64) -> Owned {
    let mut r = Lcg(seed);
    let mut arch = vec![MAGIC, VERSION, 1, input_len as u32, layers.len() as u32];
    let mut weights = Vec::new();
    for l in layers {
        match *l {
            L::Conv(cin, cout, k, s, pl, pr) => {
                arch.extend([1, cin, cout, k, s, pl, pr].map(|v| v as u32));
                weights.extend((0..cout * cin * k).map(|_| 0.5 * r.next()));
                weights.extend((0..cout).map(|_| 0.1 * r.next()));
            }
            L::Relu => arch.extend([2, 0.01f32.to_bits()]),
            L::Pool(k, s) => arch.extend([3, k as u32, s as u32]),
            L::Flat => arch.push(4),
            L::Lin(nin, nout) => {
                arch.extend([5, nin as u32, nout as u32]);
                weights.extend((0..nin * nout).map(|_| 0.3 * r.next()));
                weights.extend((0..nout).map(|_| 0.1 * r.next()));
            }
        }
    }
    let norm = vec![5.0, 2.0, 10.0, 4.0];
    let crc = crc32(&arch, &norm, &weights);
    Owned {
        arch,
        norm,
        weights,
        crc,
        layers: layers.to_vec(),
    }
}

/// Naive f64 forward pass of `o` on the raw window `x` (normalised as the runtime does).
pub fn reference(o: &Owned, x: &[f64]) -> f64 {
    let mut a: Vec<Vec<f64>> = vec![x.iter().map(|v| (v - o.norm[0]) / o.norm[1]).collect()];
    let mut wi = 0usize;
    let mut take = |n: usize| {
        let s = &o.weights[wi..wi + n];
        wi += n;
        s.iter().map(|&v| f64::from(v)).collect::<Vec<f64>>()
    };
    for l in &o.layers {
        a = match *l {
            L::Conv(cin, cout, k, s, pl, pr) => {
                let w = take(cout * cin * k);
                let b = take(cout);
                let len = a[0].len();
                let out_len = (len + pl + pr - k) / s + 1;
                (0..cout)
                    .map(|co| {
                        (0..out_len)
                            .map(|t| {
                                let mut acc = b[co];
                                for ci in 0..cin {
                                    for j in 0..k {
                                        let i = t * s + j;
                                        if i >= pl && i - pl < len {
                                            acc += w[(co * cin + ci) * k + j] * a[ci][i - pl];
                                        }
                                    }
                                }
                                acc
                            })
                            .collect()
                    })
                    .collect()
            }
            L::Relu => a
                .iter()
                .map(|r| {
                    r.iter()
                        .map(|&v| if v < 0.0 { 0.01 * v } else { v })
                        .collect()
                })
                .collect(),
            L::Pool(k, s) => a
                .iter()
                .map(|r| {
                    (0..=(r.len() - k) / s)
                        .map(|t| {
                            r[t * s..t * s + k]
                                .iter()
                                .copied()
                                .fold(f64::NEG_INFINITY, f64::max)
                        })
                        .collect()
                })
                .collect(),
            L::Flat => vec![a.concat()],
            L::Lin(nin, nout) => {
                let w = take(nin * nout);
                let b = take(nout);
                vec![(0..nout)
                    .map(|oi| b[oi] + (0..nin).map(|i| w[oi * nin + i] * a[0][i]).sum::<f64>())
                    .collect()]
            }
        };
    }
    a[0][0] * o.norm[3] + o.norm[2]
}

/// A paper-shaped network on 64 samples: every kind of layer, strides, uneven padding, pooling.
pub fn small_layers() -> Vec<L> {
    vec![
        L::Conv(1, 3, 8, 1, 3, 4),
        L::Relu,
        L::Conv(3, 4, 5, 1, 2, 2),
        L::Relu,
        L::Conv(4, 5, 5, 2, 2, 2),
        L::Relu,
        L::Pool(2, 2),
        L::Conv(5, 4, 3, 1, 1, 1),
        L::Pool(3, 2),
        L::Relu,
        L::Flat,
        L::Lin(4 * 7, 6),
        L::Relu,
        L::Lin(6, 1),
    ]
}

/// Pulsatile pump flow (L/min) at 200 Hz: 75 /min, 2.5-7 L/min, with a dicrotic dip.
pub fn flow(n: usize) -> Vec<f32> {
    let mut r = Lcg(77);
    (0..n)
        .map(|i| {
            let t = i as f64 / 200.0;
            let ph = (t * 75.0 / 60.0).fract();
            let sys = if ph < 0.35 {
                (std::f64::consts::PI * ph / 0.35).sin()
            } else {
                0.0
            };
            let dia = 0.15 * (-((ph - 0.5) / 0.05).powi(2)).exp();
            (2.5 + 4.5 * sys * sys + dia + 0.003 * f64::from(r.next())) as f32
        })
        .collect()
}
