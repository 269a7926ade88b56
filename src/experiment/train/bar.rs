//! The progress bar of `rpb train` (the one use of `indicatif`): drawn only when stderr is a
//! terminal and the run is not quiet; the log's lines are printed through it so that they do
//! not tear it. Cloning it gives another handle on the same bar.

use std::io::IsTerminal;

/// The bar, or nothing (quiet, or stderr not a terminal).
#[derive(Clone)]
pub struct Bar {
    bar: Option<indicatif::ProgressBar>,
}

impl Bar {
    /// A bar of `epochs` unless `quiet` or stderr is not a terminal.
    pub fn new(epochs: usize, quiet: bool) -> Self {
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

    /// Whether a bar is drawn.
    pub fn is_drawn(&self) -> bool {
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
