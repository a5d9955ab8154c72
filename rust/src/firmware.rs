//! A loaded CNN as the runtime's model blob (`lvadcore_rt::cnn`'s format): the arrays
//! `lvadcore export-firmware` writes as C and Rust source, here in memory for the simulator's
//! firmware-precision loop and the parity tests.

use std::sync::Arc;

use lvadcore_rt::cnn::{self, Blob, Layout};

use crate::cnn::{Cnn, Layer};
use crate::error::{Error, Result};

/// The blob's three arrays and checksum, owned.
#[derive(Debug, Clone, PartialEq)]
pub struct FirmwareModel {
    pub arch: Vec<u32>,
    pub norm: Vec<f64>,
    pub weights: Arc<[f32]>,
    pub crc32: u32,
}

impl FirmwareModel {
    /// Encode `model` (every member).
    #[must_use]
    pub fn from_cnn(model: &Cnn) -> Self {
        let parts = model.member_parts();
        let mut arch = vec![
            cnn::MAGIC,
            cnn::VERSION,
            parts.len() as u32,
            model.input_len() as u32,
        ];
        let mut norm = Vec::with_capacity(4 * parts.len());
        let mut weights = Vec::new();
        for (layers, nm) in parts {
            arch.push(layers.len() as u32);
            norm.extend_from_slice(&nm);
            for l in layers {
                match l {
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
                        arch.extend(
                            [1, *cin, *cout, *k, *stride, *pad_l, *pad_r].map(|v| v as u32),
                        );
                        weights.extend_from_slice(w);
                        weights.extend_from_slice(b);
                    }
                    Layer::LeakyRelu { slope } => arch.extend([2, slope.to_bits()]),
                    Layer::MaxPool1d { k, stride } => arch.extend([3, *k as u32, *stride as u32]),
                    Layer::Flatten => arch.push(4),
                    Layer::Linear { w, b, nin, nout } => {
                        arch.extend([5, *nin as u32, *nout as u32]);
                        weights.extend_from_slice(w);
                        weights.extend_from_slice(b);
                    }
                }
            }
        }
        let crc32 = cnn::crc32(&arch, &norm, &weights);
        FirmwareModel {
            arch,
            norm,
            weights: weights.into(),
            crc32,
        }
    }

    #[must_use]
    pub fn blob(&self) -> Blob<'_> {
        Blob {
            arch: &self.arch,
            norm: &self.norm,
            weights: &self.weights,
            crc32: self.crc32,
        }
    }

    /// The checked layout (an error names what the runtime refused).
    pub fn layout(&self) -> Result<Layout> {
        Layout::new(&self.blob()).map_err(|e| Error::Format {
            field: "model".into(),
            message: format!("the firmware runtime refuses it: {}", e.message()),
        })
    }
}
