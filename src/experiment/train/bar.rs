//! The progress bar of `rpb train` (the one use of `indicatif`): drawn only when stderr is a
//! terminal and the run is not quiet; the log's lines are printed through it so that they do
//! not tear it. Cloning it gives another handle on the same bar. Without the `progress`
//! feature there is never a bar (and no `indicatif`).

#[cfg(feature = "progress")]
use indicatif::ProgressBar;
#[cfg(not(feature = "progress"))]
use no_bar::ProgressBar;

/// The bar, or nothing (quiet, stderr not a terminal, or built without `progress`).
#[derive(Clone)]
pub(crate) struct Bar {
    bar: Option<ProgressBar>,
}

impl Bar {
    /// A bar of `epochs` unless `quiet` or stderr is not a terminal.
    #[cfg(feature = "progress")]
    pub fn new(epochs: usize, quiet: bool) -> Self {
        use std::io::IsTerminal;
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(epochs as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} epochs  {msg}  [{elapsed_precise} < {eta}]",
                )
                .expect("valid template"),
            );
            b
        });
        Self { bar }
    }

    /// Never a bar: built without the `progress` feature.
    #[cfg(not(feature = "progress"))]
    pub fn new(_epochs: usize, _quiet: bool) -> Self {
        Self { bar: None }
    }

    /// Whether a bar is drawn.
    pub(crate) fn is_drawn(&self) -> bool {
        self.bar.is_some()
    }

    /// Moves the bar to `epoch` with a message.
    pub fn set(&self, epoch: usize, message: Option<String>) {
        if let Some(b) = &self.bar {
            b.set_position(epoch as u64);
            if let Some(m) = message {
                b.set_message(m);
            }
        }
    }

    /// Prints a line above the bar (nothing if there is no bar).
    pub fn println(&self, line: &str) {
        if let Some(b) = &self.bar {
            b.println(line);
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Without the `progress` feature: a type with no values, so that the code above is the same
/// with and without it.
#[cfg(not(feature = "progress"))]
mod no_bar {
    #[derive(Clone)]
    pub(crate) enum ProgressBar {}

    impl ProgressBar {
        pub(crate) fn set_position(&self, _: u64) {
            match *self {}
        }
        pub fn println(&self, _: &str) {
            match *self {}
        }
        pub(crate) fn set_message(&self, _: String) {
            match *self {}
        }
        pub(crate) fn finish_and_clear(&self) {
            match *self {}
        }
    }
}
