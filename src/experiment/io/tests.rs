//! Unit tests of the atomic writers: the content lands whole, replaces a regular file, leaves
//! no temporary file behind, and never writes through or over a folder or a link.

use super::*;

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    v
}

#[test]
fn write_atomic_writes_and_replaces_a_regular_file_and_leaves_no_temporary() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("a.json");
    write_atomic(&p, b"first").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"first");
    write_atomic(&p, b"second, longer").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second, longer");
    write_atomic_with(&p, |w| Ok(w.write_all(b"streamed")?)).unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"streamed");
    assert_eq!(names(tmp.path()), ["a.json"]);
    // A writer that fails leaves the old file and no temporary.
    let failed = write_atomic_with(&p, |w| {
        w.write_all(b"half")?;
        anyhow::bail!("stopped")
    });
    assert!(failed.is_err());
    assert_eq!(std::fs::read(&p).unwrap(), b"streamed");
    assert_eq!(names(tmp.path()), ["a.json"]);
    // A folder that does not exist is an error, not a panic.
    assert!(write_atomic(&tmp.path().join("no/such/b.json"), b"x").is_err());
}

#[test]
fn write_atomic_refuses_folders_and_links() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("folder");
    std::fs::create_dir(&dir).unwrap();
    let target = tmp.path().join("target.txt");
    std::fs::write(&target, b"mine").unwrap();
    let link = tmp.path().join("link.json");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    for p in [&dir, &link] {
        let e = write_atomic(p, b"x").unwrap_err();
        assert!(e.downcast_ref::<NotAFile>().is_some(), "{e}");
        let e = write_atomic_with(p, |w| Ok(w.write_all(b"x")?)).unwrap_err();
        assert!(e.downcast_ref::<NotAFile>().is_some(), "{e}");
    }
    assert!(dir.is_dir());
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(std::fs::read(&target).unwrap(), b"mine");
}
