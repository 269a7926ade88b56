//! How a batch's independent units (its lockstep blocks, [`crate::core::rollout`]) run on the
//! threads of the current rayon pool: [`map_units`].
//!
//! A training step is short (about 1.5 ms at the paper's sizes) and the next one cannot start
//! before its Adam update, so a step's parallel part is a fork and a join every 1–2 ms. Left
//! to rayon's own join, a thread that runs out of work goes to sleep within some tens of
//! microseconds, and on a virtual machine waking it again takes about 100 µs (measured on the
//! 2-vCPU benchmark machine: a `rayon::join` of two 300 µs halves after 1 ms of serial work
//! overran by 150–230 µs; after 50 µs of serial work, by 42 µs). Traced on the paper-size
//! epoch on 2 threads, that cost every step twice — the second thread starting its first
//! block late, and the step's caller, done with its share before the other thread, waking
//! late to run the Adam update — and it was most of the gap to two independent workers.
//!
//! So [`map_units`] keeps the threads awake across the short gaps:
//! - the caller spins (then yields) until every unit has finished, instead of sleeping;
//! - after a batch, one job per other thread lingers, spinning for at most [`LINGER`], so
//!   that the next batch's units start on an awake thread; it ends at once when the next
//!   batch starts or when the pool has other work for it ([`rayon::yield_now`]).
//!
//! Units are pulled in order from a shared counter, so a thread that is done takes the next
//! unit; each unit's result has its own slot, and the results come back in unit order: the
//! caller sums them in that order, so the bits never depend on the number of threads or on
//! which thread ran what.

use crate::core::lanes::Kernels;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How long a thread stays awake after a batch's units, waiting for the next batch: longer
/// than a training step's serial part (compile, Adam: about 0.1 ms at the paper's sizes), short
/// enough that a thread not needed again soon gives its core back quickly.
pub const LINGER: Duration = Duration::from_millis(1);

/// Counts the batches [`map_units`] has started (in any pool): a lingering thread ends when
/// it changes.
static BATCHES: AtomicU64 = AtomicU64::new(0);

/// `f(0)`, …, `f(n − 1)` on the current pool's threads, in unit order. One thread (or one
/// unit): on the calling thread, in order. The workers run the caller's build of the kernels.
pub fn map_units<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = rayon::current_num_threads();
    if threads <= 1 || n <= 1 {
        return (0..n).map(f).collect();
    }
    let batch = BATCHES.fetch_add(1, Ordering::Relaxed) + 1;
    let kernels = Kernels::active();
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<T>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let work = || {
        kernels.scope_unchecked(|| {
            loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= n {
                    break;
                }
                // Counted also if `f` panics, so that the caller's wait ends (the scope then
                // re-raises the panic).
                let _count = Finished(&finished);
                let r = f(i);
                *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            }
        })
    };
    let helpers = threads.min(n) - 1;
    rayon::in_place_scope(|s| {
        for _ in 0..helpers {
            s.spawn(|_| work());
        }
        work();
        spin_until(|| finished.load(Ordering::Acquire) == n);
    });
    for _ in 0..helpers {
        rayon::spawn(move || linger(batch));
    }
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every unit ran")
        })
        .collect()
}

/// Counts one finished unit when dropped.
struct Finished<'a>(&'a AtomicUsize);

impl Drop for Finished<'_> {
    fn drop(&mut self) {
        self.0.fetch_add(1, Ordering::Release);
    }
}

/// Waits for `done` awake: spinning, then yielding the core to any other thread that wants it
/// (so that an over-subscribed machine still makes progress).
fn spin_until(done: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !done() {
        if spins < 1 << 12 {
            spins += 1;
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

/// A helper thread's wait for the next batch after batch number `batch`: awake for at most
/// [`LINGER`], ending early when another batch starts or when the pool has a job for it (run
/// by [`rayon::yield_now`]).
fn linger(batch: u64) {
    let start = Instant::now();
    let mut spins = 0u32;
    while BATCHES.load(Ordering::Relaxed) == batch && start.elapsed() < LINGER {
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(64) && rayon::yield_now() == Some(rayon::Yield::Executed) {
            return;
        }
        std::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every unit runs once, its result in its slot, at any number of threads (more threads
    /// than units too), and a batch right after another reuses the lingering threads.
    #[test]
    fn units_come_back_in_order_at_any_thread_count() {
        for threads in [1, 2, 3, 7] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for n in [0, 1, 2, 5, 8, 31] {
                let calls = AtomicUsize::new(0);
                let out = pool.install(|| {
                    map_units(n, |i| {
                        calls.fetch_add(1, Ordering::Relaxed);
                        // Uneven work, so that threads finish in another order than they
                        // started.
                        let mut x = i as f64;
                        for _ in 0..(i % 3) * 10_000 {
                            x = (x * 1.000_001).sin();
                        }
                        std::hint::black_box(x);
                        i * i
                    })
                });
                assert_eq!(out, (0..n).map(|i| i * i).collect::<Vec<_>>());
                assert_eq!(
                    calls.load(Ordering::Relaxed),
                    n,
                    "{threads} threads, {n} units"
                );
            }
        }
    }

    /// A panicking unit ends the batch with that panic (the wait does not hang).
    #[test]
    fn a_panicking_unit_is_re_raised() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                map_units(6, |i| {
                    assert!(i != 4, "unit 4 fails");
                    i
                })
            })
        }));
        assert!(r.is_err());
        // The pool still works afterwards.
        assert_eq!(pool.install(|| map_units(3, |i| i + 1)), vec![1, 2, 3]);
    }
}
