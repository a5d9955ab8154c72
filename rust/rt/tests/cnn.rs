//! The streaming CNN against a naive f64 forward pass, its chunked (budgeted) form against the
//! whole one, and every malformed blob refused with its error.

mod common;

use common::{build, reference, small_layers, Lcg, L};
use lvadcore_rt::cnn::{Engine, Layout, Progress};
use lvadcore_rt::Error;

fn run(o: &common::Owned, x: &[f64], budget: usize) -> (f64, usize) {
    let layout = Layout::new(&o.blob()).unwrap();
    let mut e = Engine::<f64>::new();
    e.begin();
    let mut calls = 0;
    loop {
        calls += 1;
        if let Progress::Done(v) = e.resume(&layout, &o.weights, |i| x[i], budget) {
            return (v, calls);
        }
    }
}

#[test]
fn streaming_matches_a_naive_forward_pass() {
    let cases: Vec<(Vec<L>, usize)> = vec![
        (small_layers(), 64),
        // Padding wider than the kernel's reach, stride 3, an overlapping pool.
        (
            vec![
                L::Conv(1, 2, 4, 3, 5, 3),
                L::Relu,
                L::Conv(2, 3, 3, 1, 3, 3),
                L::Pool(3, 1),
                L::Flat,
                L::Lin(3 * 25, 1),
            ],
            64,
        ),
    ];
    let mut r = Lcg(5);
    for (layers, len) in cases {
        for seed in 0..5 {
            let o = build(&layers, len, seed);
            let x: Vec<f64> = (0..len).map(|_| 5.0 + 2.0 * f64::from(r.next())).collect();
            let want = reference(&o, &x);
            let (got, _) = run(&o, &x, 0);
            assert!(
                (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                "{got} vs {want}"
            );
            // Split over samples: the same value, bit for bit.
            let (chunked, calls) = run(&o, &x, 12);
            assert_eq!(chunked.to_bits(), got.to_bits());
            assert_eq!(calls, len.div_ceil(12));
        }
    }
}

#[test]
fn malformed_blobs_are_refused_with_their_error() {
    let good = build(&small_layers(), 64, 1);
    assert!(Layout::new(&good.blob()).is_ok());
    let mut cases: Vec<(common::Owned, Error)> = Vec::new();
    let mut o = build(&small_layers(), 64, 1);
    o.arch[0] ^= 1;
    o.reseal();
    cases.push((o, Error::ModelFormat));
    let mut o = build(&small_layers(), 64, 1);
    o.arch[1] = 99;
    o.reseal();
    cases.push((o, Error::ModelFormat));
    let mut o = build(&small_layers(), 64, 1);
    o.weights.pop();
    o.reseal();
    cases.push((o, Error::ModelShape));
    let mut o = build(&small_layers(), 64, 1);
    o.weights.push(0.0);
    o.reseal();
    cases.push((o, Error::ModelShape));
    let mut o = build(&small_layers(), 64, 1);
    o.arch.pop();
    o.reseal();
    cases.push((o, Error::ModelShape));
    let mut o = build(&small_layers(), 64, 1);
    o.weights[10] += 1e-3;
    cases.push((o, Error::ModelChecksum));
    let mut o = build(&small_layers(), 64, 1);
    o.norm[1] = 0.0;
    o.reseal();
    cases.push((o, Error::ModelShape));
    let mut o = build(&small_layers(), 64, 1);
    o.weights[3] = f32::NAN;
    o.reseal();
    cases.push((o, Error::ModelShape));
    // A linear layer whose input does not match the flattened features.
    cases.push((
        build(&[L::Conv(1, 2, 3, 1, 1, 1), L::Flat, L::Lin(100, 1)], 64, 2),
        Error::ModelShape,
    ));
    // No flatten, or a network that does not end in one output.
    cases.push((
        build(&[L::Conv(1, 1, 64, 1, 0, 0)], 64, 2),
        Error::ModelShape,
    ));
    cases.push((
        build(&[L::Conv(1, 1, 3, 1, 1, 1), L::Flat, L::Lin(64, 2)], 64, 2),
        Error::ModelShape,
    ));
    // Too wide for the fixed buffers.
    cases.push((
        build(
            &[L::Conv(1, 40, 3, 1, 1, 1), L::Flat, L::Lin(40 * 64, 1)],
            64,
            2,
        ),
        Error::ModelTooLarge,
    ));
    cases.push((
        build(
            &[L::Conv(1, 8, 600, 1, 300, 299), L::Flat, L::Lin(8 * 64, 1)],
            64,
            2,
        ),
        Error::ModelTooLarge,
    ));
    for (i, (o, want)) in cases.iter().enumerate() {
        assert_eq!(Layout::new(&o.blob()).unwrap_err(), *want, "case {i}");
    }
    // An empty architecture.
    let empty = lvadcore_rt::cnn::Blob {
        arch: &[],
        norm: &[],
        weights: &[],
        crc32: 0,
    };
    assert_eq!(Layout::new(&empty).unwrap_err(), Error::ModelShape);
}
