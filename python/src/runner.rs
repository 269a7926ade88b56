//! Running rpb off the Python thread: the work runs on a thread of its own in a rayon pool
//! of `threads` workers (default: all cores) with the GIL released, while this thread waits
//! for it — calling the progress callback of each epoch it reports (here, holding the GIL,
//! so that a callback is ordinary Python on the calling thread) and checking every 50 ms
//! for a signal (Ctrl-C). A signal or an exception of the callback asks the work to stop
//! (training stops after the epoch it is in, resumable); the work is always waited for, and
//! its panic is a `RunError`, never an abort.

use crate::errors::{Interrupted, RunError, to_py};
use pyo3::prelude::*;
use rpb::experiment::error::{Error, Result};
use rpb::experiment::train::EpochProgress;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, SyncSender};
use std::time::Duration;

/// More worker threads than this is refused, as on the command line.
const MAX_THREADS: usize = 256;

/// How often the waiting thread checks for signals.
const SIGNAL_POLL: Duration = Duration::from_millis(50);

/// What the work tells the waiting thread.
enum Event {
    /// An epoch's progress; the reply says whether to go on.
    Epoch(EpochProgress, SyncSender<bool>),
    /// The work has returned.
    Done,
}

/// The work's side of the link: the stop request and the channel of its events.
pub struct Link {
    stop: AtomicBool,
    /// Progress is reported only when there is a callback.
    report: bool,
    events: Mutex<Sender<Event>>,
}

impl Link {
    /// The training watcher: stops on request, else reports the epoch (and waits for the
    /// callback) when there is a callback.
    pub fn watch(&self, p: &EpochProgress) -> Result<()> {
        if self.stop.load(Ordering::SeqCst) {
            return Err(interrupted());
        }
        if !self.report {
            return Ok(());
        }
        let (reply, answer) = mpsc::sync_channel(1);
        let sent = self
            .events
            .lock()
            .map_err(|_| interrupted())?
            .send(Event::Epoch(p.clone(), reply));
        match (sent, answer.recv()) {
            (Ok(()), Ok(true)) => Ok(()),
            _ => Err(interrupted()),
        }
    }

    fn done(&self) {
        if let Ok(tx) = self.events.lock() {
            let _ = tx.send(Event::Done);
        }
    }
}

fn interrupted() -> Error {
    Error::Run(anyhow::Error::new(Interrupted))
}

/// No progress callback.
pub const NO_PROGRESS: Option<fn(Python<'_>, &EpochProgress) -> PyResult<()>> = None;

/// Runs `work` as the module doc says; returns its value, or raises its error, or what
/// stopped it (KeyboardInterrupt, the callback's exception).
pub fn run<T, W, C>(
    py: Python<'_>,
    threads: Option<usize>,
    on_epoch: Option<C>,
    work: W,
) -> PyResult<T>
where
    T: Send,
    W: FnOnce(&Link) -> Result<T> + Send,
    C: Fn(Python<'_>, &EpochProgress) -> PyResult<()>,
{
    let pool = pool(threads).map_err(to_py)?;
    let (tx, rx) = mpsc::channel();
    let link = Link {
        stop: AtomicBool::new(false),
        report: on_epoch.is_some(),
        events: Mutex::new(tx),
    };
    let mut stopped_by: Option<PyErr> = None;
    let joined = std::thread::scope(|s| {
        let link = &link;
        let handle = s.spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.install(|| work(link))
            }));
            link.done();
            r
        });
        let mut rx: Receiver<Event> = rx;
        loop {
            let (event, back) = py.detach(move || (rx.recv_timeout(SIGNAL_POLL), rx));
            rx = back;
            match event {
                Ok(Event::Epoch(p, reply)) => {
                    let go = stopped_by.is_none()
                        && match on_epoch.as_ref().map_or(Ok(()), |f| f(py, &p)) {
                            Ok(()) => true,
                            Err(e) => {
                                stopped_by = Some(e);
                                false
                            }
                        };
                    if !go {
                        link.stop.store(true, Ordering::SeqCst);
                    }
                    let _ = reply.send(go);
                }
                Ok(Event::Done) | Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {
                    if stopped_by.is_none()
                        && let Err(e) = py.check_signals()
                    {
                        stopped_by = Some(e);
                        link.stop.store(true, Ordering::SeqCst);
                    }
                }
            }
        }
        py.detach(move || handle.join())
    });
    let result = match joined {
        Ok(Ok(r)) => r,
        Ok(Err(panic)) | Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            return Err(RunError::new_err(format!(
                "internal error (a bug in rpb, please report it): {what}"
            )));
        }
    };
    match (result, stopped_by) {
        (Ok(v), None) => Ok(v),
        // Stopped: what stopped it (the work's error is then the stop itself).
        (Err(_), Some(e)) => Err(e),
        // A request that came after the last epoch: the work is complete, the request is
        // still honoured (Ctrl-C raises).
        (Ok(_), Some(e)) => Err(e),
        (Err(e), None) => Err(to_py(e)),
    }
}

/// A pool of `threads` workers (default: all cores).
fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 || n > MAX_THREADS {
            return Err(Error::input(
                format!("threads={n}: expected 1 to {MAX_THREADS}"),
                format!(
                    "this machine has {} cores; pass threads=None to use them all",
                    std::thread::available_parallelism().map_or(1, |n| n.get())
                ),
            ));
        }
        builder = builder.num_threads(n);
    }
    builder
        .build()
        .map_err(|e| Error::Run(anyhow::anyhow!("cannot start the thread pool: {e}")))
}
