//! CNN inference timing in Rust (issue 4 target: <= 50 us per window on one core).
//!
//! `cargo run --release --example cnn_bench -- [repeats] [windows] [dump.txt]` loads the shipped
//! default model, runs `repeats` passes over `windows` synthetic pump-flow windows and prints the
//! minimum and median time per window (the minimum is the figure to compare on a shared machine).
//! With a third argument it writes every estimate (one per line) for comparing builds. Under
//! `valgrind --tool=callgrind` run it with small counts, e.g. `-- 1 200`.
#![allow(clippy::print_stdout)] // a benchmark prints its figures

use std::fmt::Write;
use std::time::Instant;

use lvadcore::cnn::Cnn;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeats: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(50);
    let n: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(500);
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../python/lvadcore/data/default_cnn.safetensors"
    );
    let cnn = Cnn::load(std::path::Path::new(path)).expect("default model loads");
    let len = cnn.input_len();
    // Pump-flow-like windows: a 1.2 Hz pulse around 5 L/min at 200 Hz, varied per window.
    let windows: Vec<Vec<f64>> = (0..n)
        .map(|w| {
            let (amp, hr, ph) = (
                2.0 + 0.004 * w as f64,
                1.0 + 0.001 * w as f64,
                0.37 * w as f64,
            );
            (0..len)
                .map(|i| {
                    let t = i as f64 / 200.0;
                    let s = (std::f64::consts::TAU * hr * t + ph).sin();
                    4.0 + 0.002 * w as f64 + amp * s.max(-0.3) + 0.1 * (7.0 * t + ph).cos()
                })
                .collect()
        })
        .collect();
    let mut ws = cnn.workspace();
    let mut out = vec![0.0f64; n];
    let mut per = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t0 = Instant::now();
        for (o, w) in out.iter_mut().zip(&windows) {
            *o = cnn
                .predict(w, &mut ws)
                .expect("window has the model's length");
        }
        per.push(t0.elapsed().as_secs_f64() / n as f64 * 1e6);
    }
    per.sort_by(f64::total_cmp);
    println!(
        "CNN inference ({len} samples, default model): min {:.2} us, median {:.2} us per window \
         ({n} windows x {repeats}); mean estimate {:.4} mmHg",
        per[0],
        per[per.len() / 2],
        out.iter().sum::<f64>() / n as f64
    );
    if let Some(p) = args.get(3) {
        let text = out.iter().fold(String::new(), |mut s, v| {
            let _ = writeln!(s, "{v:.9}");
            s
        });
        std::fs::write(p, text).expect("dump file writable");
    }
}
