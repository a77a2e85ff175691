//! The AVX2 + FMA dispatch of the hot loops (EM's steps, the fixed-size tick): each is built
//! twice, for the baseline and for AVX2 and FMA, and the CPU picks (checked once).

/// Defines the method `$name`: `$avx2`, the `#[inline(always)]` method `$portable` compiled for
/// AVX2 and FMA (same code, twice the SIMD width; the same bits, as Rust fuses no multiply and
/// add by itself), where the CPU has them, else `$portable`.
macro_rules! wide_simd_step {
    ($(#[$doc:meta])* pub fn $name:ident(&mut self, $($arg:ident: $ty:ty),*) $(-> $ret:ty)?
        => $avx2:ident / $portable:ident) => {
        $(#[$doc])*
        pub fn $name(&mut self, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if $crate::em::wide_simd() {
                // SAFETY: the CPU was just checked to have AVX2 and FMA.
                return unsafe { self.$avx2($($arg),*) };
            }
            self.$portable($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx2(&mut self, $($arg: $ty),*) $(-> $ret)? {
            self.$portable($($arg),*)
        }
    };
}
