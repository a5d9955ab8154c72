//! The float type of the runtime: `f32` on a microcontroller, `f64` in the simulator.
//!
//! Only what `core` and `libm` provide: no `std` float intrinsics, so the crate builds for targets
//! whose core library has no `sqrt` (thumbv7em-none-eabihf and the like). Every operation the loop
//! uses is IEEE-754 exact or correctly rounded (add, mul, div, sqrt, comparisons), so one
//! implementation gives the same bits on every target that rounds to nearest without fusing
//! multiply-adds (rustc never fuses on its own).

use core::cmp::Ordering;
use core::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A float the runtime computes in.
pub trait Real:
    Copy
    + Default
    + PartialEq
    + PartialOrd
    + core::fmt::Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + Send
    + Sync
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    const NAN: Self;
    const INFINITY: Self;
    const NEG_INFINITY: Self;
    /// Short name for reports (`"f32"`, `"f64"`).
    const NAME: &'static str;

    /// `v` rounded to this type (constants and settings are written in f64).
    fn of(v: f64) -> Self;
    /// A sample count (exact below 2^24 in f32, 2^53 in f64).
    fn of_u64(n: u64) -> Self;
    fn from_f32(v: f32) -> Self;
    fn to_f32(self) -> f32;
    fn to_f64(self) -> f64;
    #[must_use]
    fn abs(self) -> Self;
    #[must_use]
    fn sqrt(self) -> Self;
    fn is_finite(self) -> bool;
    fn is_nan(self) -> bool;
    /// IEEE maxNum: a NaN operand is ignored.
    #[must_use]
    fn max(self, o: Self) -> Self;
    /// IEEE minNum: a NaN operand is ignored.
    #[must_use]
    fn min(self, o: Self) -> Self;
    /// `max(lo).min(hi)` for `lo <= hi` (NaN stays NaN), as `f64::clamp`.
    #[must_use]
    fn clamp(self, lo: Self, hi: Self) -> Self;
    /// 1 for +0 and positive, -1 for -0 and negative, NaN for NaN (as `f64::signum`).
    #[must_use]
    fn signum(self) -> Self;
    fn total_cmp(&self, o: &Self) -> Ordering;
    /// Same bits (a NaN equals the same NaN).
    fn same_bits(self, o: Self) -> bool;
}

macro_rules! real_impl {
    ($t:ty, $name:literal, $fabs:path, $sqrt:path, $copysign:path) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NAN: Self = <$t>::NAN;
            const INFINITY: Self = <$t>::INFINITY;
            const NEG_INFINITY: Self = <$t>::NEG_INFINITY;
            const NAME: &'static str = $name;

            #[inline]
            fn of(v: f64) -> Self {
                v as $t
            }
            #[inline]
            fn of_u64(n: u64) -> Self {
                n as $t
            }
            #[inline]
            fn from_f32(v: f32) -> Self {
                <$t>::from(v)
            }
            #[inline]
            fn to_f32(self) -> f32 {
                self as f32
            }
            #[inline]
            fn to_f64(self) -> f64 {
                f64::from(self)
            }
            #[inline]
            fn abs(self) -> Self {
                $fabs(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                $sqrt(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn is_nan(self) -> bool {
                <$t>::is_nan(self)
            }
            #[inline]
            fn max(self, o: Self) -> Self {
                <$t>::max(self, o)
            }
            #[inline]
            fn min(self, o: Self) -> Self {
                <$t>::min(self, o)
            }
            #[inline]
            fn clamp(self, lo: Self, hi: Self) -> Self {
                // `f64::clamp` panics on lo > hi or a NaN bound; this never panics.
                let mut x = self;
                if x < lo {
                    x = lo;
                }
                if x > hi {
                    x = hi;
                }
                x
            }
            #[inline]
            fn signum(self) -> Self {
                if <$t>::is_nan(self) {
                    <$t>::NAN
                } else {
                    $copysign(1.0, self)
                }
            }
            #[inline]
            fn total_cmp(&self, o: &Self) -> Ordering {
                <$t>::total_cmp(self, o)
            }
            #[inline]
            fn same_bits(self, o: Self) -> bool {
                self.to_bits() == o.to_bits()
            }
        }
    };
}

real_impl!(f32, "f32", libm::fabsf, libm::sqrtf, libm::copysignf);
real_impl!(f64, "f64", libm::fabs, libm::sqrt, libm::copysign);

/// `sum` of `f(i)` for `i` in `0..n`, left to right from -0.0 (the order and start of
/// `Iterator::sum` on floats, so results match the simulator's `f64` code bit for bit).
#[inline]
pub fn sum<T: Real>(n: usize, mut f: impl FnMut(usize) -> T) -> T {
    let mut s = -T::ZERO;
    for i in 0..n {
        s += f(i);
    }
    s
}
