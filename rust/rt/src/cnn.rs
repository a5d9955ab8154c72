//! CNN preload estimator for the runtime: weights borrowed from a [`Blob`] (`&'static` const arrays
//! in firmware, written by `lvadcore export-firmware`), fixed-size state, streaming inference.
//!
//! Blob format (version [`VERSION`]): `arch` is `u32` words `[MAGIC, VERSION, members,
//! input_len]`, then per member `n_layers` and one record per layer: conv1d `[1, cin, cout, kernel,
//! stride, pad_left, pad_right]`, leaky ReLU `[2, slope as f32 bits]`, max pool `[3, kernel,
//! stride]`, flatten `[4]`, linear `[5, in, out]`. `norm` holds per member `[input_mean, input_std,
//! output_mean, output_std]` (f64). `weights` holds per member, per conv/linear layer in order, the
//! weight (`out x in x kernel`, resp. `out x in`, row-major) then the bias (f32). `crc32` is the
//! CRC-32 (IEEE 802.3, as zlib's) of the little-endian bytes of `arch`, then `norm`, then `weights`.
//! [`Layout::new`] checks the magic, version, every shape against the architecture, the exact
//! weight count, the checksum, and that the state fits the fixed buffers ([`MAX_MEMBERS`],
//! [`MAX_LAYERS`], [`MAX_CHANNELS`], [`MAX_FEATURES`], [`ARENA`]).
//!
//! Inference streams the window one sample (column) at a time through the layers: each
//! convolution and pooling layer keeps only its last `kernel` input columns (stored twice, so a
//! window of taps is one contiguous slice), emits an output column whenever its stride allows, and
//! the first linear layer after `flatten` accumulates each arriving column into its outputs. So the
//! activations never exist whole (the state is a few thousand floats, not channels x 600), and the
//! work can be split across samples: [`Engine::resume`] takes a budget of input columns.
//!
//! f32 is what the network was trained and exported in; the window is normalised (mean 5.1, SD
//! 2.3 L/min) before it enters, so activations stay O(1-100) and sums of at most a few thousand
//! products keep a relative rounding error near 1e-6: estimates agree with the simulator's CNN to
//! ~1e-4 mmHg (tested), against a CNN error of ~1 mmHg.

use crate::error::{Error, Result};
use crate::real::Real;

/// `"LVRT"`.
pub const MAGIC: u32 = 0x4C56_5254;
pub const VERSION: u32 = 1;
/// Most networks in an ensemble blob.
pub const MAX_MEMBERS: usize = 4;
/// Most layers per network.
pub const MAX_LAYERS: usize = 24;
/// Most channels of any convolution or pooling layer.
pub const MAX_CHANNELS: usize = 32;
/// Most outputs of any linear layer.
pub const MAX_FEATURES: usize = 128;
/// Floats of streaming state (the layers' column histories) of one network: the default model
/// uses 750 (`2 x kernel x channels` per convolution and pooling layer).
pub const ARENA: usize = 1024;
/// Largest number any architecture field may hold.
const FIELD_MAX: u32 = 1 << 20;

const CONV: u32 = 1;
const LEAKY: u32 = 2;
const POOL: u32 = 3;
const FLATTEN: u32 = 4;
const LINEAR: u32 = 5;

/// A model as const arrays (see the module docs for the format).
///
/// cbindgen:ignore
#[derive(Debug, Clone, Copy)]
pub struct Blob<'a> {
    pub arch: &'a [u32],
    pub norm: &'a [f64],
    pub weights: &'a [f32],
    pub crc32: u32,
}

/// One executed layer: sizes, offsets of its weights, offset of its state in the arena.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Op {
    Conv {
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad_l: usize,
        pad_r: usize,
        w: usize,
        b: usize,
        hist: usize,
    },
    Leaky(f32),
    Pool {
        ch: usize,
        k: usize,
        stride: usize,
        hist: usize,
    },
    Flatten,
    /// `streamed`: the first linear layer after flatten, fed column by column; `cols` x `ch` is
    /// the flattened input (`nin`), feature `c cols + t` = channel c at column t.
    Linear {
        nin: usize,
        nout: usize,
        w: usize,
        b: usize,
        streamed: bool,
        cols: usize,
        ch: usize,
    },
    None,
}

/// One checked network.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Net {
    ops: [Op; MAX_LAYERS],
    n_ops: usize,
    in_mean: f64,
    in_std: f64,
    out_mean: f64,
    out_std: f64,
    arena: usize,
}

/// A checked model: the architecture with weight offsets; the weights stay in the blob.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    nets: [Net; MAX_MEMBERS],
    n_nets: usize,
    input_len: usize,
    n_weights: usize,
    crc32: u32,
    multiply_adds: u64,
}

const CRC_TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// CRC-32 state over a byte stream (start with `!0`, finish with `!state`).
fn crc_update(mut c: u32, bytes: &[u8]) -> u32 {
    for &b in bytes {
        c = CRC_TABLE[((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8);
    }
    c
}

/// The checksum a blob must carry for these arrays.
#[must_use]
pub fn crc32(arch: &[u32], norm: &[f64], weights: &[f32]) -> u32 {
    let mut c = !0u32;
    for a in arch {
        c = crc_update(c, &a.to_le_bytes());
    }
    for v in norm {
        c = crc_update(c, &v.to_le_bytes());
    }
    for w in weights {
        c = crc_update(c, &w.to_le_bytes());
    }
    !c
}

/// Reads the architecture words.
struct Words<'a> {
    w: &'a [u32],
    i: usize,
}

impl Words<'_> {
    fn next(&mut self) -> Result<usize> {
        let v = *self.w.get(self.i).ok_or(Error::ModelShape)?;
        self.i += 1;
        if v > FIELD_MAX {
            return Err(Error::ModelShape);
        }
        Ok(v as usize)
    }

    fn raw(&mut self) -> Result<u32> {
        let v = *self.w.get(self.i).ok_or(Error::ModelShape)?;
        self.i += 1;
        Ok(v)
    }
}

/// Claim `n` values at `*cursor` (of at most `cap`); returns their offset.
fn claim(cursor: &mut usize, n: usize, cap: usize, err: Error) -> Result<usize> {
    let at = *cursor;
    let end = at.checked_add(n).ok_or(err)?;
    if end > cap {
        return Err(err);
    }
    *cursor = end;
    Ok(at)
}

impl Layout {
    /// Check a blob (see the module docs); nothing is copied.
    pub fn new(blob: &Blob<'_>) -> Result<Self> {
        let mut words = Words { w: blob.arch, i: 0 };
        if words.raw()? != MAGIC {
            return Err(Error::ModelFormat);
        }
        if words.raw()? != VERSION {
            return Err(Error::ModelFormat);
        }
        let members = words.next()?;
        let input_len = words.next()?;
        if members == 0 || input_len < 16 {
            return Err(Error::ModelShape);
        }
        if members > MAX_MEMBERS {
            return Err(Error::ModelTooLarge);
        }
        if blob.norm.len() != 4 * members {
            return Err(Error::ModelShape);
        }
        let empty = Net {
            ops: [Op::None; MAX_LAYERS],
            n_ops: 0,
            in_mean: 0.0,
            in_std: 1.0,
            out_mean: 0.0,
            out_std: 1.0,
            arena: 0,
        };
        let mut nets = [empty; MAX_MEMBERS];
        let mut cursor = 0usize;
        let mut macs = 0u64;
        for (m, net) in nets.iter_mut().enumerate().take(members) {
            let norm = &blob.norm[4 * m..4 * m + 4];
            if norm.iter().any(|v| !v.is_finite()) || norm[1] <= 0.0 || norm[3] <= 0.0 {
                return Err(Error::ModelShape);
            }
            (net.in_mean, net.in_std, net.out_mean, net.out_std) =
                (norm[0], norm[1], norm[2], norm[3]);
            let n_layers = words.next()?;
            if n_layers > MAX_LAYERS {
                return Err(Error::ModelTooLarge);
            }
            net.n_ops = n_layers;
            let (mut ch, mut len) = (1usize, input_len);
            let mut flat: Option<(usize, usize)> = None;
            let mut feats = 0usize;
            let mut streamed_done = false;
            let mut arena = 0usize;
            let nw = blob.weights.len();
            for op in net.ops.iter_mut().take(n_layers) {
                *op = match words.raw()? {
                    CONV => {
                        let (cin, cout, k) = (words.next()?, words.next()?, words.next()?);
                        let (stride, pad_l, pad_r) = (words.next()?, words.next()?, words.next()?);
                        if flat.is_some() || cin != ch || k == 0 || stride == 0 || cout == 0 {
                            return Err(Error::ModelShape);
                        }
                        if cout > MAX_CHANNELS {
                            return Err(Error::ModelTooLarge);
                        }
                        let padded = len + pad_l + pad_r;
                        if padded < k {
                            return Err(Error::ModelShape);
                        }
                        let out_len = (padded - k) / stride + 1;
                        macs += (cin * cout * k * out_len) as u64;
                        len = out_len;
                        ch = cout;
                        let w = claim(&mut cursor, cout * cin * k, nw, Error::ModelShape)?;
                        let b = claim(&mut cursor, cout, nw, Error::ModelShape)?;
                        let hist = claim(&mut arena, 2 * k * cin, ARENA, Error::ModelTooLarge)?;
                        Op::Conv {
                            cin,
                            cout,
                            k,
                            stride,
                            pad_l,
                            pad_r,
                            w,
                            b,
                            hist,
                        }
                    }
                    LEAKY => {
                        let slope = f32::from_bits(words.raw()?);
                        if !(0.0..1.0).contains(&slope) {
                            return Err(Error::ModelShape);
                        }
                        Op::Leaky(slope)
                    }
                    POOL => {
                        let (k, stride) = (words.next()?, words.next()?);
                        if flat.is_some() || k == 0 || stride == 0 || len < k {
                            return Err(Error::ModelShape);
                        }
                        len = (len - k) / stride + 1;
                        let hist = claim(&mut arena, 2 * k * ch, ARENA, Error::ModelTooLarge)?;
                        Op::Pool {
                            ch,
                            k,
                            stride,
                            hist,
                        }
                    }
                    FLATTEN => {
                        if flat.is_some() {
                            return Err(Error::ModelShape);
                        }
                        flat = Some((len, ch));
                        feats = len * ch;
                        Op::Flatten
                    }
                    LINEAR => {
                        let (nin, nout) = (words.next()?, words.next()?);
                        let Some((cols, fch)) = flat else {
                            return Err(Error::ModelShape);
                        };
                        if nin != feats || nout == 0 {
                            return Err(Error::ModelShape);
                        }
                        if nout > MAX_FEATURES {
                            return Err(Error::ModelTooLarge);
                        }
                        macs += (nin * nout) as u64;
                        feats = nout;
                        let w = claim(&mut cursor, nout * nin, nw, Error::ModelShape)?;
                        let b = claim(&mut cursor, nout, nw, Error::ModelShape)?;
                        let streamed = !streamed_done;
                        streamed_done = true;
                        Op::Linear {
                            nin,
                            nout,
                            w,
                            b,
                            streamed,
                            cols,
                            ch: fch,
                        }
                    }
                    _ => return Err(Error::ModelShape),
                };
            }
            if !(flat.is_some() && streamed_done && feats == 1) {
                return Err(Error::ModelShape);
            }
            net.arena = arena;
        }
        if words.i != blob.arch.len() || cursor != blob.weights.len() {
            return Err(Error::ModelShape);
        }
        if blob.weights.iter().any(|w| !w.is_finite()) {
            return Err(Error::ModelShape);
        }
        if crc32(blob.arch, blob.norm, blob.weights) != blob.crc32 {
            return Err(Error::ModelChecksum);
        }
        Ok(Layout {
            nets,
            n_nets: members,
            input_len,
            n_weights: cursor,
            crc32: blob.crc32,
            multiply_adds: macs,
        })
    }

    /// Samples in the input window.
    #[must_use]
    pub fn input_len(&self) -> usize {
        self.input_len
    }

    /// Networks whose estimates are averaged.
    #[must_use]
    pub fn members(&self) -> usize {
        self.n_nets
    }

    /// Weights (f32) the blob holds.
    #[must_use]
    pub fn n_weights(&self) -> usize {
        self.n_weights
    }

    #[must_use]
    pub fn crc32(&self) -> u32 {
        self.crc32
    }

    /// Multiply-adds of one estimate (every member's convolutions and linear layers).
    #[must_use]
    pub fn multiply_adds(&self) -> u64 {
        self.multiply_adds
    }

    /// Floats of the arena the largest member uses (of [`ARENA`]).
    #[must_use]
    pub fn arena_used(&self) -> usize {
        self.nets[..self.n_nets]
            .iter()
            .map(|n| n.arena)
            .max()
            .unwrap_or(0)
    }
}

/// Where an estimate stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress<T> {
    /// Columns remain: call `resume` again at the next sample.
    Pending,
    /// The estimate, mmHg.
    Done(T),
}

/// The streaming state of one estimate at a time.
#[derive(Debug, Clone)]
pub struct Engine<T: Real> {
    arena: [f32; ARENA],
    pos: [usize; MAX_LAYERS],
    acc: [f32; MAX_FEATURES],
    vec: [[f32; MAX_FEATURES]; 2],
    /// The streamed linear layer's next column.
    lin_col: usize,
    member: usize,
    /// Next input column of the member, or None before the member's set-up.
    col: Option<usize>,
    sum: T,
}

impl<T: Real> Default for Engine<T> {
    fn default() -> Self {
        Self::new()
    }
}

/// Apply `op` (a conv or pool layer's push of one column) and return the output column, if one.
#[inline]
fn push_hist(arena: &mut [f32], hist: usize, k: usize, ch: usize, pos: usize, col: &[f32]) {
    let slot = pos % k;
    for (c, &v) in col.iter().enumerate().take(ch) {
        let row = hist + c * 2 * k;
        if let Some(x) = arena.get_mut(row + slot) {
            *x = v;
        }
        if let Some(x) = arena.get_mut(row + slot + k) {
            *x = v;
        }
    }
}

impl<T: Real> Engine<T> {
    #[must_use]
    pub const fn new() -> Self {
        Engine {
            arena: [0.0; ARENA],
            pos: [0; MAX_LAYERS],
            acc: [0.0; MAX_FEATURES],
            vec: [[0.0; MAX_FEATURES]; 2],
            lin_col: 0,
            member: 0,
            col: None,
            sum: T::ZERO,
        }
    }

    /// Start a new estimate (any estimate in progress is dropped).
    pub fn begin(&mut self) {
        self.member = 0;
        self.col = None;
        self.sum = -T::ZERO;
    }

    /// Push one column (`n` values) into op `start` and on down the stack.
    fn propagate(
        &mut self,
        net: &Net,
        w: &[f32],
        start: usize,
        col: &[f32; MAX_CHANNELS],
        n: usize,
    ) {
        let mut cur = *col;
        let mut n = n;
        for i in start..net.n_ops {
            match net.ops[i] {
                Op::Conv {
                    cin,
                    cout,
                    k,
                    stride,
                    w: wo,
                    b: bo,
                    hist,
                    ..
                } => {
                    if n != cin {
                        return;
                    }
                    let p = self.pos[i];
                    push_hist(&mut self.arena, hist, k, cin, p, &cur[..cin]);
                    let p = p + 1;
                    self.pos[i] = p;
                    if p < k || !(p - k).is_multiple_of(stride) {
                        return;
                    }
                    let start = p % k;
                    let mut out = [0.0f32; MAX_CHANNELS];
                    for (co, o) in out.iter_mut().enumerate().take(cout) {
                        let mut acc = 0.0f32;
                        for ci in 0..cin {
                            let wr = wo + (co * cin + ci) * k;
                            let hr = hist + ci * 2 * k + start;
                            if let (Some(wrow), Some(hrow)) =
                                (w.get(wr..wr + k), self.arena.get(hr..hr + k))
                            {
                                for (a, b) in wrow.iter().zip(hrow) {
                                    acc += a * b;
                                }
                            }
                        }
                        *o = acc + w.get(bo + co).copied().unwrap_or(0.0);
                    }
                    cur = out;
                    n = cout;
                }
                Op::Leaky(slope) => {
                    for x in &mut cur[..n.min(MAX_CHANNELS)] {
                        if *x < 0.0 {
                            *x *= slope;
                        }
                    }
                }
                Op::Pool {
                    ch,
                    k,
                    stride,
                    hist,
                } => {
                    if n != ch {
                        return;
                    }
                    let p = self.pos[i];
                    push_hist(&mut self.arena, hist, k, ch, p, &cur[..ch]);
                    let p = p + 1;
                    self.pos[i] = p;
                    if p < k || !(p - k).is_multiple_of(stride) {
                        return;
                    }
                    let start = p % k;
                    for (c, o) in cur.iter_mut().enumerate().take(ch) {
                        let hr = hist + c * 2 * k + start;
                        if let Some(row) = self.arena.get(hr..hr + k) {
                            *o = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                        }
                    }
                }
                Op::Flatten | Op::None => {}
                Op::Linear {
                    nin,
                    nout,
                    w: wo,
                    streamed: true,
                    cols,
                    ch,
                    ..
                } => {
                    let t = self.lin_col;
                    self.lin_col += 1;
                    if n != ch || t >= cols {
                        return;
                    }
                    for (c, &x) in cur.iter().enumerate().take(ch) {
                        let f = c * cols + t;
                        for (o, a) in self.acc.iter_mut().enumerate().take(nout) {
                            *a += w.get(wo + o * nin + f).copied().unwrap_or(0.0) * x;
                        }
                    }
                    return;
                }
                Op::Linear { .. } => return,
            }
        }
    }

    /// Set up member `m`: zero state, biases into the accumulators, left padding pushed (last
    /// layer first, so every layer has its padding before the first column reaches it).
    fn setup(&mut self, net: &Net, w: &[f32]) {
        self.pos = [0; MAX_LAYERS];
        self.lin_col = 0;
        self.acc = [0.0; MAX_FEATURES];
        for op in &net.ops[..net.n_ops] {
            if let Op::Linear {
                nout,
                b,
                streamed: true,
                ..
            } = *op
            {
                for (o, a) in self.acc.iter_mut().enumerate().take(nout) {
                    *a = w.get(b + o).copied().unwrap_or(0.0);
                }
            }
        }
        let zero = [0.0f32; MAX_CHANNELS];
        for i in (0..net.n_ops).rev() {
            if let Op::Conv { cin, pad_l, .. } = net.ops[i] {
                for _ in 0..pad_l {
                    self.propagate(net, w, i, &zero, cin);
                }
            }
        }
    }

    /// Right padding (first layer first), then the linear layers after the streamed one.
    fn finish(&mut self, net: &Net, w: &[f32]) -> f32 {
        let zero = [0.0f32; MAX_CHANNELS];
        for i in 0..net.n_ops {
            if let Op::Conv { cin, pad_r, .. } = net.ops[i] {
                for _ in 0..pad_r {
                    self.propagate(net, w, i, &zero, cin);
                }
            }
        }
        let mut n = 0usize;
        let mut cur = 0usize;
        let mut after = false;
        for op in &net.ops[..net.n_ops] {
            match *op {
                Op::Linear {
                    streamed: true,
                    nout,
                    ..
                } => {
                    self.vec[0] = self.acc;
                    n = nout;
                    cur = 0;
                    after = true;
                }
                Op::Leaky(slope) if after => {
                    for x in &mut self.vec[cur][..n.min(MAX_FEATURES)] {
                        if *x < 0.0 {
                            *x *= slope;
                        }
                    }
                }
                Op::Linear {
                    nin,
                    nout,
                    w: wo,
                    b: bo,
                    streamed: false,
                    ..
                } if after && nin == n => {
                    let [a, b] = &mut self.vec;
                    let (src, dst) = if cur == 0 { (&*a, b) } else { (&*b, a) };
                    for (o, d) in dst.iter_mut().enumerate().take(nout) {
                        let r = wo + o * nin;
                        let mut s = 0.0f32;
                        if let Some(row) = w.get(r..r + nin) {
                            for (x, y) in row.iter().zip(&src[..nin]) {
                                s += x * y;
                            }
                        }
                        *d = s + w.get(bo + o).copied().unwrap_or(0.0);
                    }
                    cur = 1 - cur;
                    n = nout;
                }
                _ => {}
            }
        }
        self.vec[cur][0]
    }

    /// Continue the estimate of `window` (`layout.input_len()` samples, `x(0)` the oldest) by at
    /// most `budget` input columns (0 = to the end). Members run one after the other; a
    /// member's right padding and fully connected tail run with its last column.
    pub fn resume(
        &mut self,
        layout: &Layout,
        weights: &[f32],
        x: impl Fn(usize) -> T,
        budget: usize,
    ) -> Progress<T> {
        let len = layout.input_len;
        let mut left = if budget == 0 { usize::MAX } else { budget };
        while self.member < layout.n_nets {
            let net = &layout.nets[self.member];
            let start = if let Some(c) = self.col {
                c
            } else {
                self.setup(net, weights);
                0
            };
            let mean = T::of(net.in_mean);
            let inv = T::ONE / T::of(net.in_std);
            let mut c = start;
            let mut col = [0.0f32; MAX_CHANNELS];
            while c < len && left > 0 {
                col[0] = ((x(c) - mean) * inv).to_f32();
                self.propagate(net, weights, 0, &col, 1);
                c += 1;
                left -= 1;
            }
            if c < len {
                self.col = Some(c);
                return Progress::Pending;
            }
            let y = self.finish(net, weights);
            self.sum += T::from_f32(y) * T::of(net.out_std) + T::of(net.out_mean);
            self.member += 1;
            self.col = None;
            if left == 0 && self.member < layout.n_nets {
                return Progress::Pending;
            }
        }
        Progress::Done(self.sum / T::of_u64(layout.n_nets as u64))
    }
}
