//! The AVX2 + FMA / portable pairs of the kernels written once for both: [`simd_pair`]
//! defines a method that runs its kernel compiled for AVX2 + FMA (with `FMA = true`)
//! when the CPU has them, else portable (`FMA = false`). The hand-written intrinsics
//! kernels (e.g. the preconditioner sweeps) check `simd` themselves.

/// Defines `$name`, which calls its twin `$avx` (compiled for AVX2 + FMA, running
/// `$kernel::<true, ..>`) if `self.$simd`, else `$kernel::<false, ..>`, with the same
/// arguments; `plain` kernels take no `FMA` parameter. The twin takes the arguments
/// as its own (not in a struct), so they keep their no-alias guarantees.
macro_rules! simd_pair {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident / $avx:ident <$($g:ident: $gt:ty),*>
        (&self $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty
        = $kernel:ident if $($simd:ident).+
    ) => {
        $(#[$attr])*
        #[inline(always)]
        $vis fn $name<$(const $g: $gt),*>(&self $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if self.$($simd).+ {
                // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
                return unsafe { self.$avx::<$($g),*>($($arg),*) };
            }
            self.$kernel::<false $(, $g)*>($($arg),*)
        }

        /// The kernel compiled for AVX2 + FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx<$(const $g: $gt),*>(&self $(, $arg: $ty)*) -> $ret {
            self.$kernel::<true $(, $g)*>($($arg),*)
        }
    };
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident / $avx:ident <$($g:ident: $gt:ty),*>
        (&mut self $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty
        = $kernel:ident if $($simd:ident).+
    ) => {
        $(#[$attr])*
        #[inline(always)]
        $vis fn $name<$(const $g: $gt),*>(&mut self $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if self.$($simd).+ {
                // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
                return unsafe { self.$avx::<$($g),*>($($arg),*) };
            }
            self.$kernel::<false $(, $g)*>($($arg),*)
        }

        /// The kernel compiled for AVX2 + FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx<$(const $g: $gt),*>(&mut self $(, $arg: $ty)*) -> $ret {
            self.$kernel::<true $(, $g)*>($($arg),*)
        }
    };
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident / $avx:ident
        (&self $(, $arg:ident: $ty:ty)* $(,)?) -> $ret:ty
        = plain $kernel:ident if $($simd:ident).+
    ) => {
        $(#[$attr])*
        $vis fn $name(&self $(, $arg: $ty)*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if self.$($simd).+ {
                // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
                return unsafe { self.$avx($($arg),*) };
            }
            self.$kernel($($arg),*)
        }

        /// The kernel compiled for AVX2 + FMA (its vector loops).
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx(&self $(, $arg: $ty)*) -> $ret {
            self.$kernel($($arg),*)
        }
    };
}
pub(crate) use simd_pair;

/// `a * b + c`, fused when `FMA` (only in code compiled with the fma feature).
#[inline(always)]
pub(crate) fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// [`madd`] in f32.
#[inline(always)]
pub(crate) fn madd32<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Whether the AVX2 + FMA kernels can run on this CPU.
pub(crate) fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
