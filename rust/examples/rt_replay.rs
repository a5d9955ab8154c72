//! The Rust side of the C example's check (tests/test_embedded.py): `trace FILE [SECONDS]` records
//! the pump flow of a simulated run (90 s) as a replay trace; `replay FILE` runs lvadcore-rt's firmware loop
//! (`Runtime`, f32, the shipped model encoded by `lvadcore::firmware`) over a trace and prints
//! what `rust/rt/c/replay.c` prints, line for line.
//!
//!     cargo run --release --example rt_replay -- trace trace.txt
//!     cargo run --release --example rt_replay -- replay trace.txt
#![allow(clippy::print_stdout, clippy::print_stderr)] // a command-line tool

use std::fmt::Write as _;
use std::path::Path;

use lvadcore::cnn::Cnn;
use lvadcore::firmware::FirmwareModel;
use lvadcore::params::Preset;
use lvadcore::schedule::Schedule;
use lvadcore::sim::{simulate, SimConfig, SpeedProgram, CHANNELS};
use lvadcore_rt::runtime::{Config, Runtime};
use lvadcore_rt::Mode;

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../python/lvadcore/data/default_cnn.safetensors"
);

fn trace(out: &Path, seconds: f64) -> Result<(), String> {
    let p = Preset::Default.params();
    let cfg = SimConfig {
        duration: seconds,
        ..SimConfig::default()
    };
    let mut speed = SpeedProgram::new(vec![(0.0, 2600.0), (50.0, 3000.0), (70.0, 2400.0)])
        .map_err(|e| e.to_string())?;
    let sim = simulate(&p, &Schedule::new(), &cfg, &mut speed).map_err(|e| e.to_string())?;
    let q = CHANNELS.iter().position(|c| c.0 == "q_p").ok_or("no q_p")?;
    let flow = &sim.channels[q];
    let mut s = format!(
        "lvadcore-trace 1 {} {} {} {}\n",
        flow.len(),
        40 * 200,
        2600.0,
        8.0
    );
    for &v in flow {
        // Shortest text that reads back as the same f32 (what the runtime gets).
        let _ = writeln!(s, "{:?}", v as f32);
    }
    std::fs::write(out, s).map_err(|e| e.to_string())
}

fn replay(path: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let mut lines = text.lines();
    let head: Vec<&str> = lines
        .next()
        .ok_or("empty trace")?
        .split_whitespace()
        .collect();
    let num = |i: usize| {
        head.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .ok_or("bad header")
    };
    let (start, speed, target) = (num(3)? as usize, num(4)? as f32, num(5)? as f32);
    let model = Cnn::load(Path::new(MODEL)).map_err(|e| e.to_string())?;
    let fw = FirmwareModel::from_cnn(&model);
    let mut rt = Runtime::with_weights(&Config::default(), &fw.blob(), fw.weights.clone())
        .map_err(|e| e.message().to_owned())?;
    let mut out = String::new();
    for (i, line) in lines.enumerate() {
        let q: f32 = line.trim().parse().map_err(|_| format!("sample {i}"))?;
        if i == start {
            rt.start(speed, target, None)
                .map_err(|e| e.message().to_owned())?;
        }
        let s = rt.step(q);
        if i >= start {
            let mode = match s.mode {
                _ if !rt.lp.started() => 0,
                Mode::Control => 1,
                Mode::Fallback => 2,
            };
            let _ = writeln!(out, "{i} {} {mode}", c_g9(s.speed_rpm));
        }
    }
    let _ = writeln!(
        out,
        "status samples {} estimates {} mode_changes {} crc32 0x{:08X} state_bytes {}",
        rt.lp.samples(),
        rt.lp.estimates,
        rt.lp.supervisor.changes,
        fw.crc32,
        std::mem::size_of::<Runtime>()
    );
    print!("{out}");
    Ok(())
}

/// C's `%.9g` of a float (9 significant digits, trailing zeros dropped).
fn c_g9(v: f32) -> String {
    let v = f64::from(v);
    if !v.is_finite() {
        return if v.is_nan() {
            "nan".into()
        } else {
            "inf".into()
        };
    }
    if v == 0.0 {
        return "0".into();
    }
    let exp = v.abs().log10().floor() as i32;
    if (-5..9).contains(&exp) {
        let decimals = (8 - exp).max(0) as usize;
        let s = format!("{v:.decimals$}");
        let s = if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            s
        };
        s
    } else {
        format!("{v:.8e}")
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let r = match (args.get(1).map(String::as_str), args.get(2)) {
        (Some("trace"), Some(f)) => {
            let seconds = args.get(3).map_or(Ok(90.0), |s| s.parse::<f64>());
            seconds
                .map_err(|e| e.to_string())
                .and_then(|s| trace(Path::new(f), s))
        }
        (Some("replay"), Some(f)) => replay(Path::new(f)),
        _ => Err("usage: rt_replay trace FILE [SECONDS] | replay FILE".into()),
    };
    if let Err(e) = r {
        eprintln!("rt_replay: {e}");
        std::process::exit(1);
    }
}
