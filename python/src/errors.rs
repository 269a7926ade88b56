//! rpb's errors as the package's exceptions, with the command line's messages (a config's
//! file:line:column and help lines): `ConfigError` (a bad config), `InputError` (other bad
//! input: a missing run, a bad argument), `CheckpointError`, `DivergedError` (a subclass of
//! `RunError`) and `RunError` (anything else while running), all subclasses of `RpbError`.
//! A stop on request (Ctrl-C, an exception of a progress callback) is [`Interrupted`],
//! raised by the caller as what stopped it.

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use rpb::experiment::error::Error;

create_exception!(rpb, RpbError, PyException, "An error of rpb.");
create_exception!(
    rpb,
    ConfigError,
    RpbError,
    "A config with problems: every one with its file:line:column and help."
);
create_exception!(
    rpb,
    InputError,
    RpbError,
    "Bad input other than a config: a missing file or run, a bad argument, an existing output folder."
);
create_exception!(
    rpb,
    CheckpointError,
    RpbError,
    "A checkpoint that cannot be read or does not fit the config."
);
create_exception!(
    rpb,
    RunError,
    RpbError,
    "Something that went wrong while running (I/O, a rollout that diverged, ...)."
);
create_exception!(
    rpb,
    DivergedError,
    RunError,
    "Training produced a non-finite loss, gradient or update."
);

/// The stop of a run on request (its message in train.log: "stopped: interrupted").
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted")
    }
}

impl std::error::Error for Interrupted {}

/// The exception of an rpb error; its message is the command line's `error: …` text.
pub fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Config(_) => ConfigError::new_err(msg),
        Error::Input { .. } => InputError::new_err(msg),
        Error::Checkpoint { .. } => CheckpointError::new_err(msg),
        Error::Diverged { .. } => DivergedError::new_err(msg),
        Error::Run(_) => RunError::new_err(msg),
    }
}

/// Registers the exceptions in the module.
pub fn add(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("RpbError", py.get_type::<RpbError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("CheckpointError", py.get_type::<CheckpointError>())?;
    m.add("RunError", py.get_type::<RunError>())?;
    m.add("DivergedError", py.get_type::<DivergedError>())?;
    Ok(())
}
