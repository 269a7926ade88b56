//! Which build of the hot-path kernels runs: [`Kernels`], chosen once per process from the CPU
//! (or forced by the `RPB_KERNELS` environment variable) and read by every dispatching kernel.
//!
//! rpb is compiled for the target's baseline (x86-64: SSE2, where `f64::mul_add` is a library
//! call), so that one binary runs on any x86-64. The hot path — the lane kernels of
//! [`crate::core::lanes`], the block kernels of [`crate::core::fastmath`] and a lockstep
//! block's forward steps and backward sweep ([`crate::core::rollout`]) — is compiled three
//! times: for the baseline ([`Kernels::Generic`]), for x86-64-v3 ([`Kernels::Avx2`]: AVX2,
//! FMA) and for x86-64-v4 ([`Kernels::Avx512`]: AVX-512 F/BW/CD/DQ/VL, with the hand-written
//! 512-bit kernels for blocks of 8), each with `#[target_feature]`, and the entry points choose
//! one by [`Kernels::active`]. Every build computes the same bits: the source is the same,
//! fused multiply-adds are written out (`mul_add`, one rounding in every build), and LLVM
//! neither contracts `a * b + c` into an FMA nor reorders floating-point operations without
//! fast-math flags; the vector width changes how many lanes one instruction holds, not what
//! each lane computes (tested bit for bit, build against build).
//!
//! The choice: `RPB_KERNELS=generic|avx2|avx512` forces a build (an error if the CPU lacks
//! its instructions or the name is unknown; unset, empty or `auto` detect); otherwise the
//! widest build the CPU supports ([`Kernels::detected`]). It is made once per process
//! ([`Kernels::process_default`]); [`Kernels::scope`] runs a closure with another build on the
//! current thread (the batch entry points carry the caller's choice into their worker
//! threads).

use std::cell::Cell;
use std::sync::OnceLock;

/// A build of the hot-path kernels (see the module notes).
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // The build chosen at start (the widest this CPU runs, or RPB_KERNELS), and the generic one,
/// // which every x86-64 runs; both give the same bits.
/// println!("running the {} kernels", Kernels::active());
/// let sum = Kernels::Generic.scope(|| 1.0 + 2.0)?;
/// assert_eq!(sum, 3.0);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernels {
    /// The target's baseline instruction set (x86-64: SSE2).
    Generic,
    /// x86-64-v3: AVX2, FMA (and BMI1/2, F16C, LZCNT, MOVBE).
    Avx2,
    /// x86-64-v4: x86-64-v3 and AVX-512 F, BW, CD, DQ, VL; blocks of 8 lanes in 512-bit
    /// registers.
    Avx512,
}

/// The environment variable that forces a build.
pub(crate) const ENV: &str = "RPB_KERNELS";

/// Why a build cannot be used.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum KernelsError {
    /// `RPB_KERNELS` holds a name that is not a build.
    Unknown(String),
    /// The CPU (or the target architecture) lacks instructions the build needs.
    Unavailable { kernels: Kernels, missing: String },
}

impl std::fmt::Display for KernelsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let choices = "generic, avx2 or avx512 (or leave it unset to choose from the CPU)";
        match self {
            KernelsError::Unknown(v) => {
                write!(f, "{ENV}={v:?} is not a kernel build: use {choices}")
            }
            KernelsError::Unavailable { kernels, missing } => write!(
                f,
                "{ENV}={}: this CPU lacks {missing}; the builds it runs: {} (or leave {ENV} \
                 unset to choose from the CPU)",
                kernels.name(),
                Kernels::ALL
                    .iter()
                    .filter(|k| k.available())
                    .map(|k| k.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    }
}

impl std::error::Error for KernelsError {}

/// x86-64-v3's features as `is_x86_feature_detected!` names them (keep in step with
/// [`avx2_build`]).
#[cfg(target_arch = "x86_64")]
const V3: [&str; 8] = [
    "avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "lzcnt", "movbe",
];
/// What x86-64-v4 adds (keep in step with [`avx512_build`]).
#[cfg(target_arch = "x86_64")]
const V4: [&str; 5] = ["avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"];

#[cfg(target_arch = "x86_64")]
fn detected_feature(name: &str) -> bool {
    match name {
        "avx" => std::arch::is_x86_feature_detected!("avx"),
        "avx2" => std::arch::is_x86_feature_detected!("avx2"),
        "bmi1" => std::arch::is_x86_feature_detected!("bmi1"),
        "bmi2" => std::arch::is_x86_feature_detected!("bmi2"),
        "f16c" => std::arch::is_x86_feature_detected!("f16c"),
        "fma" => std::arch::is_x86_feature_detected!("fma"),
        "lzcnt" => std::arch::is_x86_feature_detected!("lzcnt"),
        "movbe" => std::arch::is_x86_feature_detected!("movbe"),
        "avx512f" => std::arch::is_x86_feature_detected!("avx512f"),
        "avx512bw" => std::arch::is_x86_feature_detected!("avx512bw"),
        "avx512cd" => std::arch::is_x86_feature_detected!("avx512cd"),
        "avx512dq" => std::arch::is_x86_feature_detected!("avx512dq"),
        "avx512vl" => std::arch::is_x86_feature_detected!("avx512vl"),
        other => unreachable!("no detection for {other}"),
    }
}

thread_local! {
    /// This thread's build while a [`Kernels::scope`] runs.
    static SCOPED: Cell<Option<Kernels>> = const { Cell::new(None) };
}

static PROCESS_DEFAULT: OnceLock<Kernels> = OnceLock::new();

impl Kernels {
    /// Every build, narrowest first.
    pub const ALL: [Kernels; 3] = [Kernels::Generic, Kernels::Avx2, Kernels::Avx512];

    /// Its name in `RPB_KERNELS` and in `rpb bench`'s report.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Generic => "generic",
            Kernels::Avx2 => "avx2",
            Kernels::Avx512 => "avx512",
        }
    }

    /// The build called `name` ([`Self::name`]).
    pub fn parse(name: &str) -> Result<Kernels, KernelsError> {
        Kernels::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| KernelsError::Unknown(name.to_string()))
    }

    /// The instructions this build needs that the CPU lacks (empty: it runs here).
    pub fn missing(self) -> Vec<&'static str> {
        #[cfg(target_arch = "x86_64")]
        {
            let needs: &[&[&'static str]] = match self {
                Kernels::Generic => &[],
                Kernels::Avx2 => &[&V3],
                Kernels::Avx512 => &[&V3, &V4],
            };
            needs
                .iter()
                .flat_map(|fs| fs.iter().copied())
                .filter(|f| !detected_feature(f))
                .collect()
        }
        #[cfg(not(target_arch = "x86_64"))]
        match self {
            Kernels::Generic => Vec::new(),
            _ => vec!["x86-64"],
        }
    }

    /// Whether this build runs on this CPU.
    pub fn available(self) -> bool {
        match self {
            Kernels::Generic => true,
            _ => self.missing().is_empty(),
        }
    }

    /// The widest build this CPU runs.
    pub(crate) fn detected() -> Kernels {
        *Kernels::ALL
            .iter()
            .rev()
            .find(|k| k.available())
            .unwrap_or(&Kernels::Generic)
    }

    /// The build `RPB_KERNELS` asks for, checked against the CPU; [`Self::detected`] when it
    /// is unset, empty or `auto`.
    pub fn from_env() -> Result<Kernels, KernelsError> {
        let value = std::env::var(ENV).unwrap_or_default();
        let value = value.trim();
        if value.is_empty() || value == "auto" {
            return Ok(Kernels::detected());
        }
        let k = Kernels::parse(value)?;
        if k.available() {
            Ok(k)
        } else {
            Err(KernelsError::Unavailable {
                kernels: k,
                missing: k.missing().join(", "),
            })
        }
    }

    /// The build of this process, decided once: [`Self::from_env`], or, if `RPB_KERNELS` is
    /// invalid, [`Self::detected`] with a warning on stderr (the `rpb` binary refuses an
    /// invalid value before it gets here).
    ///
    /// Read at every dispatch ([`Self::active`]), so the read once decided is inlined and the
    /// first decision is a call of its own.
    #[inline]
    pub fn process_default() -> Kernels {
        match PROCESS_DEFAULT.get() {
            Some(&k) => k,
            None => Self::decide_process_default(),
        }
    }

    #[cold]
    #[inline(never)]
    fn decide_process_default() -> Kernels {
        *PROCESS_DEFAULT.get_or_init(|| {
            Kernels::from_env().unwrap_or_else(|e| {
                let k = Kernels::detected();
                eprintln!("warning: {e}; using {}", k.name());
                k
            })
        })
    }

    /// The build that runs on this thread: the innermost [`Self::scope`]'s, else the
    /// process's.
    #[inline]
    pub fn active() -> Kernels {
        SCOPED
            .with(Cell::get)
            .unwrap_or_else(Kernels::process_default)
    }

    /// Runs `f` with this build on the current thread (the batch entry points carry it into
    /// their worker threads); an error, and `f` not run, if the CPU lacks its instructions.
    pub fn scope<R>(self, f: impl FnOnce() -> R) -> Result<R, KernelsError> {
        if !self.available() {
            return Err(KernelsError::Unavailable {
                kernels: self,
                missing: self.missing().join(", "),
            });
        }
        Ok(self.scope_unchecked(f))
    }

    /// [`Self::scope`] for a build known to be available (one that [`Self::active`] returned).
    pub(crate) fn scope_unchecked<R>(self, f: impl FnOnce() -> R) -> R {
        /// Restores the outer scope's build, also when `f` unwinds.
        struct Restore(Option<Kernels>);
        impl Drop for Restore {
            fn drop(&mut self) {
                SCOPED.with(|s| s.set(self.0));
            }
        }
        let _restore = Restore(SCOPED.with(|s| s.replace(Some(self))));
        f()
    }
}

impl std::fmt::Display for Kernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Prefixes the items (or associated items) it is given with the `#[target_feature]` of the
/// [`Kernels::Avx2`] build (x86-64-v3; keep in step with `V3`).
#[cfg(target_arch = "x86_64")]
macro_rules! avx2_build {
    ($($item:tt)*) => {
        #[target_feature(enable = "avx,avx2,bmi1,bmi2,f16c,fma,lzcnt,movbe")]
        $($item)*
    };
}

/// Prefixes the items (or associated items) it is given with the `#[target_feature]` of the
/// [`Kernels::Avx512`] build (x86-64-v4; keep in step with `V3` and `V4`).
#[cfg(target_arch = "x86_64")]
macro_rules! avx512_build {
    ($($item:tt)*) => {
        #[target_feature(
            enable = "avx,avx2,bmi1,bmi2,f16c,fma,lzcnt,movbe,avx512f,avx512bw,avx512cd,avx512dq,avx512vl"
        )]
        $($item)*
    };
}

#[cfg(target_arch = "x86_64")]
pub(crate) use {avx2_build, avx512_build};

/// The items it is given, compiled once per build of [`Kernels`], one module each
/// (`build_generic`, and on x86-64 `build_avx2` and `build_avx512`, every function with the
/// build's `#[target_feature]`): the same source, so the same bits. Each module sees the
/// caller's names and a constant `AVX512` (whether blocks of 8 may take hand-written
/// 512-bit kernels).
macro_rules! builds {
    ($($item:item)*) => {
        /// For the target's baseline.
        mod build_generic {
            #[allow(unused_imports)]
            use super::*;
            #[allow(dead_code)]
            const AVX512: bool = false;
            $($item)*
        }
        /// For x86-64-v3 (AVX2, FMA).
        #[cfg(target_arch = "x86_64")]
        mod build_avx2 {
            #[allow(unused_imports)]
            use super::*;
            #[allow(dead_code)]
            const AVX512: bool = false;
            $($crate::core::lanes::kernels::avx2_build! { $item })*
        }
        /// For x86-64-v4 (AVX-512).
        #[cfg(target_arch = "x86_64")]
        mod build_avx512 {
            #[allow(unused_imports)]
            use super::*;
            #[allow(dead_code)]
            const AVX512: bool = true;
            $($crate::core::lanes::kernels::avx512_build! { $item })*
        }
    };
}

pub(crate) use builds;

/// Calls function `f` (with its generic arguments, if any) of the module that [`builds!`]
/// made for the build [`Kernels::active`] names: `dispatch!(f(args))`,
/// `dispatch!(f::<L>(args))`. The modules `build_generic`, `build_avx2` and `build_avx512`
/// are looked up where the macro is called, so it serves a module that invokes [`builds!`]
/// itself. The call is not inlined: for short work in a loop, call the build's function
/// from inside a function of the same [`builds!`] instead.
macro_rules! dispatch {
    ($f:ident $(:: <$($g:tt),*>)? ($($arg:expr),*)) => {
        match $crate::core::lanes::Kernels::active() {
            // SAFETY: `Kernels::active` names only builds whose instructions the CPU has.
            #[cfg(target_arch = "x86_64")]
            $crate::core::lanes::Kernels::Avx512 => unsafe {
                build_avx512::$f $(::<$($g),*>)? ($($arg),*)
            },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            $crate::core::lanes::Kernels::Avx2 => unsafe {
                build_avx2::$f $(::<$($g),*>)? ($($arg),*)
            },
            _ => build_generic::$f $(::<$($g),*>)? ($($arg),*),
        }
    };
}

pub(crate) use dispatch;

/// A method compiled once per build: `fn NAME as [GENERIC, AVX2, AVX512] => BODY<const …>(&self,
/// args) -> R;` defines method `NAME`, which calls the wrapper of the build
/// [`Kernels::active`] names, and the three wrappers, each the `#[inline(always)]` method
/// `BODY` (written by hand) inlined under its build's `#[target_feature]`, so that BODY and
/// everything it inlines are compiled with the build's instructions. An argument is a name
/// and a type (no patterns).
macro_rules! multiversion {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident as [$generic:ident, $avx2:ident, $avx512:ident] => $body:ident
        $(<$(const $g:ident : $gt:ty),+>)?
        (&$s:ident $(, $arg:ident : $argty:ty)* $(,)?) $(-> $ret:ty)?;
    ) => {
        $(#[$attr])*
        #[inline]
        $vis fn $name $(<$(const $g: $gt),+>)? (&$s $(, $arg: $argty)*) $(-> $ret)? {
            match $crate::core::lanes::Kernels::active() {
                // SAFETY: `Kernels::active` names only builds whose instructions the CPU has.
                #[cfg(target_arch = "x86_64")]
                $crate::core::lanes::Kernels::Avx512 => unsafe {
                    $s.$avx512 $(::<$($g),+>)? ($($arg),*)
                },
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                $crate::core::lanes::Kernels::Avx2 => unsafe {
                    $s.$avx2 $(::<$($g),+>)? ($($arg),*)
                },
                _ => $s.$generic $(::<$($g),+>)? ($($arg),*),
            }
        }

        #[allow(clippy::too_many_arguments)]
        fn $generic $(<$(const $g: $gt),+>)? (&$s $(, $arg: $argty)*) $(-> $ret)? {
            $s.$body $(::<$($g),+>)? ($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        $crate::core::lanes::kernels::avx2_build! {
            #[allow(clippy::too_many_arguments)]
            fn $avx2 $(<$(const $g: $gt),+>)? (&$s $(, $arg: $argty)*) $(-> $ret)? {
                $s.$body $(::<$($g),+>)? ($($arg),*)
            }
        }

        #[cfg(target_arch = "x86_64")]
        $crate::core::lanes::kernels::avx512_build! {
            #[allow(clippy::too_many_arguments)]
            fn $avx512 $(<$(const $g: $gt),+>)? (&$s $(, $arg: $argty)*) $(-> $ret)? {
                $s.$body $(::<$($g),+>)? ($($arg),*)
            }
        }
    };
}

pub(crate) use multiversion;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back_and_bad_names_say_what_to_use() {
        for k in Kernels::ALL {
            assert_eq!(Kernels::parse(k.name()), Ok(k));
        }
        let e = Kernels::parse("avx513").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("RPB_KERNELS=\"avx513\""), "{msg}");
        assert!(msg.contains("generic, avx2 or avx512"), "{msg}");
    }

    #[test]
    fn the_generic_build_runs_everywhere_and_the_detected_one_here() {
        assert!(Kernels::Generic.available());
        assert!(Kernels::detected().available());
        // The builds nest: a CPU that runs one runs every narrower one.
        let avail: Vec<bool> = Kernels::ALL.iter().map(|k| k.available()).collect();
        assert!(avail.windows(2).all(|w| w[0] || !w[1]), "{avail:?}");
    }

    #[test]
    fn a_scope_sets_this_threads_build_and_restores_the_outer_one() {
        let outer = Kernels::active();
        let got = Kernels::Generic
            .scope(|| {
                let inner = Kernels::active();
                let other_thread = std::thread::spawn(Kernels::active).join().unwrap();
                (inner, other_thread)
            })
            .unwrap();
        assert_eq!(got, (Kernels::Generic, Kernels::process_default()));
        assert_eq!(Kernels::active(), outer);
        for k in Kernels::ALL {
            match k.scope(Kernels::active) {
                Ok(inner) => assert_eq!(inner, k),
                Err(e) => {
                    assert!(!k.available());
                    assert!(e.to_string().contains("this CPU lacks"), "{e}");
                }
            }
        }
    }
}
