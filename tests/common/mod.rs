//! What the integration-test binaries share (each includes it with `mod common;`): a
//! temporary folder per test in which rpb runs ([`Sandbox`]), and the parts of a finished
//! command ([`code`], [`stdout`], [`stderr`]).
#![allow(dead_code)] // Each test binary uses a part of it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A temporary folder, removed when dropped, that is the working folder of the rpb it runs.
pub struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    pub fn new() -> Self {
        Self {
            dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    /// The sandbox folder itself.
    pub fn root(&self) -> &Path {
        self.dir.path()
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    /// Writes `text` to `rel` (creating its folders); returns the path.
    pub fn write(&self, rel: &str, text: &str) -> PathBuf {
        let p = self.path(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    pub fn read(&self, rel: &str) -> String {
        std::fs::read_to_string(self.path(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
    }

    /// rpb with `args`, run in the sandbox, not started yet.
    pub fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_rpb"));
        c.args(args).current_dir(self.dir.path());
        c
    }

    /// Runs rpb with `args` in the sandbox to the end.
    pub fn rpb(&self, args: &[&str]) -> Output {
        self.command(args).output().expect("run rpb")
    }

    /// Runs rpb with `args`, asserting exit code 0.
    pub fn ok(&self, args: &[&str]) -> Output {
        let o = self.rpb(args);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        o
    }

    /// A user's folder: files and a subfolder.
    pub fn user_folder(&self, rel: &str) -> PathBuf {
        self.write(&format!("{rel}/notes.txt"), "my notes\n");
        self.write(&format!("{rel}/data/raw.csv"), "a,b\n1,2\n");
        self.path(rel)
    }
}

pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}
