//! lvadcore-rt's C ABI as a static library: the `extern "C"` functions of `lvadcore_rt::ffi` and
//! the panic handler a `no_std` library must bring. Nothing in the runtime panics on any input (errors
//! are return codes); the handler exists because the language requires one, and halts.
#![no_std]

pub use lvadcore_rt::ffi::*;

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {
        core::hint::spin_loop();
    }
}
