//! The one AVX2 + FMA / portable dispatch: a kernel generic in `FMA` runs with
//! `FMA = true` inside a function compiled for AVX2 + FMA when the CPU has them, and
//! with `FMA = false` otherwise.

/// A kernel with its arguments, generic in whether its multiply-adds are fused.
pub(crate) trait Kernel {
    type Output;
    /// The kernel; implementations are `#[inline(always)]` so that they are compiled
    /// with the target features of [`dispatch`]'s AVX2 function.
    fn run<const FMA: bool>(self) -> Self::Output;
}

/// Runs `kernel` compiled for AVX2 + FMA (fused) if `simd`, else portable (unfused).
/// `simd` must come from [`simd_available`].
#[inline(always)]
pub(crate) fn dispatch<K: Kernel>(simd: bool, kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is true only if the CPU reported avx2 and fma.
        return unsafe { run_avx2(kernel) };
    }
    let _ = simd;
    kernel.run::<false>()
}

/// [`Kernel::run`] compiled for AVX2 + FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run::<true>()
}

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
