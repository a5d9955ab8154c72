//! The firmware loop end to end: no allocation in any step (a counting global allocator), speed
//! limits and slew hold, chunked CNN estimates equal whole ones, and the C ABI answers bad input
//! with its documented codes and leaves the state usable.

#![allow(clippy::borrow_as_ptr)] // the C ABI is called as C would: with references as pointers

mod common;

use std::alloc::{GlobalAlloc, Layout as AllocLayout, System};
use std::cell::Cell;

use common::{build, flow, small_layers};
use lvadcore_rt::ffi::*;
use lvadcore_rt::runtime::{Config, Runtime};
use lvadcore_rt::{Error, Mode};

/// Counts the allocations of each thread (the tests of this binary run in parallel threads, so a
/// global count would see the other tests' allocations).
struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

/// This thread's allocations so far.
fn allocs() -> u64 {
    ALLOCS.with(Cell::get)
}

// SAFETY: forwards to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: AllocLayout) -> *mut u8 {
        // (try_with: during a thread's teardown its counter may be gone)
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: the caller's layout, passed on.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: AllocLayout) {
        // SAFETY: as above.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn leak(o: common::Owned) -> lvadcore_rt::cnn::Blob<'static> {
    let o = Box::leak(Box::new(o));
    o.blob()
}

fn config() -> Config {
    Config {
        // The small model's estimates are arbitrary: keep them inside the valid range.
        valid_lo: -1e3,
        valid_hi: 1e3,
        ..Config::default()
    }
}

/// Run `n` samples, starting the controller after 20 s; returns (speeds, estimates seen).
fn drive(rt: &mut Runtime, q: &[f32]) -> (Vec<f32>, u64) {
    let mut speeds = Vec::with_capacity(q.len());
    for (i, &v) in q.iter().enumerate() {
        if i == 4000 {
            rt.start(2600.0, 8.0, None).unwrap();
        }
        speeds.push(rt.step(v).speed_rpm);
    }
    (speeds, rt.lp.estimates)
}

#[test]
fn steps_never_allocate_and_limits_hold() {
    let blob = leak(build(&small_layers(), 64, 3));
    let q = flow(200 * 60);
    for cols in [0u32, 12] {
        let cfg = Config {
            cnn_columns_per_sample: cols,
            ..config()
        };
        let mut rt = Box::new(Runtime::new(&cfg, &blob).unwrap());
        let mut speeds = Vec::with_capacity(q.len());
        let before = allocs();
        for (i, &v) in q.iter().enumerate() {
            if i == 4000 {
                rt.start(2600.0, 8.0, None).unwrap();
            }
            let s = rt.step(v);
            // (the Vec has capacity for every sample: pushing does not allocate)
            speeds.push(s.speed_rpm);
        }
        assert_eq!(allocs(), before, "a step allocated");
        assert!(rt.lp.estimates > 60, "{} estimates", rt.lp.estimates);
        assert!(speeds[..4000].iter().all(|s| s.is_nan()));
        for w in speeds[4000..].windows(2) {
            assert!((1800.0..=4000.0).contains(&w[1]));
            assert!((w[1] - w[0]).abs() <= 100.0 / 200.0 + 1e-3);
        }
    }
}

#[test]
fn chunked_estimates_equal_whole_ones_a_few_samples_later() {
    let blob = leak(build(&small_layers(), 64, 4));
    let q = flow(200 * 30);
    let mut whole = Runtime::new(&config(), &blob).unwrap();
    let chunked_cfg = Config {
        cnn_columns_per_sample: 16,
        ..config()
    };
    let mut chunked = Runtime::new(&chunked_cfg, &blob).unwrap();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for &v in &q {
        if whole.step(v).new_estimate {
            a.push(whole.lp.last_estimate);
        }
        if chunked.step(v).new_estimate {
            b.push(chunked.lp.last_estimate);
        }
    }
    assert!(a.len() > 30);
    assert_eq!(a, b);
}

#[test]
fn bad_settings_and_arguments_are_refused() {
    let blob = leak(build(&small_layers(), 64, 3));
    for (cfg, field) in [
        (
            Config {
                fs_hz: f32::NAN,
                ..config()
            },
            "fs",
        ),
        (
            Config {
                u_scale: 0.0,
                ..config()
            },
            "u_scale",
        ),
        (Config { law: 9, ..config() }, "law"),
        (
            Config {
                ffdl_ly: 0,
                ..config()
            },
            "ly",
        ),
        (
            Config {
                ffdl_lu: 17,
                ..config()
            },
            "lu",
        ),
        (
            Config {
                eta: 3.0,
                ..config()
            },
            "eta",
        ),
        (
            Config {
                slew_rpm_s: -1.0,
                ..config()
            },
            "slew_rpm_s",
        ),
        (
            Config {
                per_beat: 2,
                ..config()
            },
            "per_beat",
        ),
        (
            Config {
                cnn_columns_per_sample: 5,
                ..config()
            },
            "cnn_columns_per_sample",
        ),
    ] {
        assert_eq!(
            Runtime::new(&cfg, &blob).unwrap_err(),
            Error::Setting(field)
        );
    }
    let mut rt = Runtime::new(&config(), &blob).unwrap();
    assert_eq!(
        rt.start(f32::NAN, 8.0, None),
        Err(Error::Argument("speed_rpm"))
    );
    assert_eq!(
        rt.start(5000.0, 8.0, None),
        Err(Error::Argument("speed_rpm"))
    );
    assert_eq!(
        rt.start(2600.0, f32::INFINITY, None),
        Err(Error::Argument("target_mmhg"))
    );
    assert_eq!(
        rt.start(2600.0, 8.0, Some((10.0, 5.0))),
        Err(Error::Argument("band"))
    );
    let (speeds, _) = drive(&mut rt, &flow(6000));
    assert!(speeds[5999].is_finite());
}

fn model_of(blob: &lvadcore_rt::cnn::Blob<'static>) -> LvadRtModel {
    LvadRtModel {
        arch: blob.arch.as_ptr(),
        arch_len: blob.arch.len() as u32,
        norm: blob.norm.as_ptr(),
        norm_len: blob.norm.len() as u32,
        weights: blob.weights.as_ptr(),
        weights_len: blob.weights.len() as u32,
        crc32: blob.crc32,
    }
}

#[test]
fn c_abi_refuses_bad_input_with_documented_codes() {
    let blob = leak(build(&small_layers(), 64, 3));
    let model = model_of(&blob);
    let mut cfg = Config::default();
    let mut out = LvadRtOutput {
        speed_rpm: 0.0,
        mode: 9,
        new_estimate: 0,
        estimate_mmhg: 0.0,
    };
    // SAFETY: every pointer below is null or valid.
    unsafe {
        assert_eq!(lvad_rt_config_default(&mut cfg), LVAD_RT_OK);
        assert_eq!(lvad_rt_config_default(std::ptr::null_mut()), LVAD_RT_E_NULL);
        cfg.valid_lo = -1e3;
        cfg.valid_hi = 1e3;
        // Garbage state memory: every call but init refuses it.
        let mut st: Box<LvadRtState> = Box::new(std::mem::zeroed());
        st.magic = 0x1234_5678;
        assert_eq!(
            lvad_rt_step(&mut *st, 5.0, &mut out),
            LVAD_RT_E_NOT_INITIALISED
        );
        assert_eq!(
            lvad_rt_start(&mut *st, 2600.0, 8.0, f32::NAN, f32::NAN),
            LVAD_RT_E_NOT_INITIALISED
        );
        assert_eq!(
            lvad_rt_step(std::ptr::null_mut(), 5.0, &mut out),
            LVAD_RT_E_NULL
        );
        assert_eq!(
            lvad_rt_init(std::ptr::null_mut(), &cfg, &model),
            LVAD_RT_E_NULL
        );
        assert_eq!(
            lvad_rt_init(&mut *st, std::ptr::null(), &model),
            LVAD_RT_E_NULL
        );
        assert_eq!(
            lvad_rt_init(&mut *st, &cfg, std::ptr::null()),
            LVAD_RT_E_NULL
        );
        // Bad models: null arrays, wrong shape, wrong checksum, wrong format.
        let null_w = LvadRtModel {
            weights: std::ptr::null(),
            ..model_of(&blob)
        };
        assert_eq!(lvad_rt_init(&mut *st, &cfg, &null_w), LVAD_RT_E_NULL);
        let short = LvadRtModel {
            weights_len: model.weights_len - 1,
            ..model_of(&blob)
        };
        assert_eq!(lvad_rt_init(&mut *st, &cfg, &short), LVAD_RT_E_MODEL_SHAPE);
        let crc = LvadRtModel {
            crc32: model.crc32 ^ 1,
            ..model_of(&blob)
        };
        assert_eq!(lvad_rt_init(&mut *st, &cfg, &crc), LVAD_RT_E_MODEL_CHECKSUM);
        let fmt = LvadRtModel {
            arch: blob.arch[1..].as_ptr(),
            arch_len: model.arch_len - 1,
            ..model_of(&blob)
        };
        assert_eq!(lvad_rt_init(&mut *st, &cfg, &fmt), LVAD_RT_E_MODEL_FORMAT);
        let bad_cfg = Config {
            slew_rpm_s: f32::NAN,
            ..cfg
        };
        assert_eq!(lvad_rt_init(&mut *st, &bad_cfg, &model), LVAD_RT_E_SETTING);
        // A failed init leaves the state not initialised.
        assert_eq!(
            lvad_rt_step(&mut *st, 5.0, &mut out),
            LVAD_RT_E_NOT_INITIALISED
        );
        assert_eq!(lvad_rt_init(&mut *st, &cfg, &model), LVAD_RT_OK);
        assert_eq!(
            lvad_rt_step(&mut *st, 5.0, std::ptr::null_mut()),
            LVAD_RT_E_NULL
        );
        assert_eq!(
            lvad_rt_start(&mut *st, f32::NAN, 8.0, f32::NAN, f32::NAN),
            LVAD_RT_E_ARGUMENT
        );
        assert_eq!(
            lvad_rt_start(&mut *st, 2600.0, 8.0, 9.0, 3.0),
            LVAD_RT_E_ARGUMENT
        );
        let q = flow(200 * 40);
        for (i, &v) in q.iter().enumerate() {
            if i == 4000 {
                assert_eq!(
                    lvad_rt_start(&mut *st, 2600.0, 8.0, f32::NAN, f32::NAN),
                    LVAD_RT_OK
                );
            }
            // A NaN and an infinite sample: a warning, handled as lost samples (fallback).
            let v = match i {
                5000 => f32::NAN,
                5001 => f32::INFINITY,
                _ => v,
            };
            let rc = lvad_rt_step(&mut *st, v, &mut out);
            assert_eq!(
                rc,
                if v.is_finite() {
                    LVAD_RT_OK
                } else {
                    LVAD_RT_W_FLOW_LOST
                }
            );
            if i == 5000 {
                assert_eq!(out.mode, LVAD_RT_MODE_FALLBACK);
            }
            assert!(i < 4000 || (1800.0..=4000.0).contains(&out.speed_rpm));
        }
        // Still usable: back in control after the recovery beats.
        assert_eq!(out.mode, LVAD_RT_MODE_CONTROL);
        let mut status: LvadRtStatus = std::mem::zeroed();
        assert_eq!(lvad_rt_status(&mut *st, &mut status), LVAD_RT_OK);
        assert_eq!(status.samples, q.len() as u64);
        assert_eq!(status.last_cause, 0); // recovered
        assert!(status.mode_changes >= 2);
        assert_eq!(status.model_crc32, model.crc32);
        assert_eq!(
            lvad_rt_status(&mut *st, std::ptr::null_mut()),
            LVAD_RT_E_NULL
        );
        let msg = std::ffi::CStr::from_ptr(lvad_rt_strerror(LVAD_RT_E_MODEL_CHECKSUM));
        assert!(msg.to_str().unwrap().contains("CRC"));
    }
    let _ = Mode::Control;
}
