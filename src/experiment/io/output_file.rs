//! Where a single output file goes (a certificate, an export, bench.csv): its folders are
//! created, and a file already there must be one rpb wrote of the same kind.

use super::check_own_file;
use crate::experiment::error::{Error, Result};
use std::path::Path;

/// An output file: its folder is created (an ancestor that is a file is bad input), and an
/// existing file must be one rpb wrote (`is_ours` recognises it; `what` names it, e.g.
/// "a certificate").
pub fn prepare_file_output(path: &Path, what: &str, is_ours: impl Fn(&[u8]) -> bool) -> Result<()> {
    let parent = super::parent_of(path);
    let mut p = Some(parent);
    while let Some(dir) = p {
        if let Ok(meta) = std::fs::metadata(dir) {
            if !meta.is_dir() {
                return Err(Error::input(
                    format!("{} is not a folder", dir.display()),
                    "choose an output path whose folders exist or can be created",
                ));
            }
            break;
        }
        p = dir.parent();
    }
    super::fs_step::create_dir_all(parent).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", parent.display()),
            "choose another output path",
        )
    })?;
    check_own_file(path, what, is_ours)
}

/// Creates the `--out` folder `dir` (and its parents) if it is missing.
pub fn create_out_folder(dir: &Path) -> Result<()> {
    super::fs_step::create_dir_all(dir).map_err(|e| {
        Error::input(
            format!("cannot create {}: {e}", dir.display()),
            "choose another --out",
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ours(bytes: &[u8]) -> bool {
        bytes.starts_with(b"ours")
    }

    #[test]
    fn folders_are_created_and_only_our_own_file_may_be_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("a/b/out.txt");
        prepare_file_output(&path, "a test file", ours).unwrap();
        assert!(tmp.path().join("a/b").is_dir());
        std::fs::write(&path, "ours, from before").unwrap();
        prepare_file_output(&path, "a test file", ours).unwrap();
        std::fs::write(&path, "someone else's").unwrap();
        let e = prepare_file_output(&path, "a test file", ours).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{e}");
    }

    #[test]
    fn an_ancestor_that_is_a_file_is_bad_input() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join("file"), "x").unwrap();
        let e = prepare_file_output(&tmp.path().join("file/sub/out.txt"), "a test file", ours)
            .unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains("is not a folder"), "{e}");
        let e = create_out_folder(&tmp.path().join("file/sub")).unwrap_err();
        assert!(e.to_string().starts_with("cannot create "), "{e}");
        assert!(e.to_string().ends_with("help: choose another --out"), "{e}");
    }
}
