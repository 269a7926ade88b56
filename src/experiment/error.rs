//! The errors callers branch on, and the exit-code contract of the CLI:
//! 0 success, 1 the run failed (training diverged, an I/O failure while running),
//! 2 bad usage, config, checkpoint or other input (nothing was run).

use crate::experiment::config::ConfigError;
use std::fmt;

#[derive(Debug)]
pub enum Error {
    /// A config file with problems (all of them, with file:line:column).
    Config(ConfigError),
    /// Bad input other than a config: a missing file, a bad argument combination, an existing
    /// run folder. `help` says how to fix it.
    Input { what: String, help: Option<String> },
    /// A checkpoint that cannot be read or does not fit the config.
    Checkpoint {
        path: String,
        what: String,
        help: Option<String>,
    },
    /// Training produced a non-finite loss, gradient or update. `kept` says what is left: the
    /// last good checkpoint (its path and epoch), or nothing.
    Diverged {
        epoch: usize,
        what: String,
        kept: Option<(String, usize)>,
    },
    /// Anything else that went wrong while running (I/O, …).
    Run(anyhow::Error),
}

impl Error {
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Config(_) | Error::Input { .. } | Error::Checkpoint { .. } => 2,
            Error::Diverged { .. } | Error::Run(_) => 1,
        }
    }

    pub fn input(what: impl Into<String>, help: impl Into<String>) -> Self {
        Error::Input {
            what: what.into(),
            help: Some(help.into()),
        }
    }

    pub fn checkpoint(
        path: &std::path::Path,
        what: impl Into<String>,
        help: impl Into<String>,
    ) -> Self {
        Error::Checkpoint {
            path: path.display().to_string(),
            what: what.into(),
            help: Some(help.into()),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let help = |f: &mut fmt::Formatter<'_>, h: &Option<String>| match h {
            Some(h) => write!(f, "\n  help: {h}"),
            None => Ok(()),
        };
        match self {
            Error::Config(e) => write!(f, "{}", e.to_string().trim_end()),
            Error::Input { what, help: h } => {
                write!(f, "{what}")?;
                help(f, h)
            }
            Error::Checkpoint {
                path,
                what,
                help: h,
            } => {
                write!(f, "checkpoint {path}: {what}")?;
                help(f, h)
            }
            Error::Diverged { epoch, what, kept } => {
                write!(f, "training diverged in epoch {epoch}: {what}; ")?;
                match kept {
                    Some((path, e)) => write!(f, "the last good checkpoint (epoch {e}) is {path}")?,
                    None => write!(f, "no checkpoint of this run was kept")?,
                }
                write!(
                    f,
                    "\n  help: lower training.learning_rate, check the loss weights, the plant's constants and the ranges of training.plant_family"
                )
            }
            Error::Run(e) => write!(f, "{e:#}"),
        }
    }
}

impl std::error::Error for Error {}

impl From<ConfigError> for Error {
    fn from(e: ConfigError) -> Self {
        Error::Config(e)
    }
}

impl From<anyhow::Error> for Error {
    /// A failure while running (exit 1), unless it is bad input met on the way: an output
    /// path that is not a regular file, or a file that cannot be read as what it should be.
    fn from(e: anyhow::Error) -> Self {
        if e.downcast_ref::<NotAFile>().is_some() || e.downcast_ref::<BadInput>().is_some() {
            return Error::Input {
                what: format!("{e:#}"),
                help: Some("check the path and the file's content".into()),
            };
        }
        Error::Run(e)
    }
}

/// Bad input found while running (a damaged CSV to plot or to resume, …): wrapped in an
/// `anyhow::Error` it still becomes exit code 2.
#[derive(Debug)]
pub(crate) struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Self {
        Error::Run(e.into())
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// An output path that exists but is not a regular file: rpb does not replace it.
#[derive(Debug)]
pub struct NotAFile(pub std::path::PathBuf);

impl std::fmt::Display for NotAFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} exists and is not a regular file (a folder, device or link): rpb writes only regular files",
            self.0.display()
        )
    }
}

impl std::error::Error for NotAFile {}
