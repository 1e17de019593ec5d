//! The independent checkers' Python: a venv with `requirements.txt` installed from PyPI (no pip
//! cache), made once per test binary in the target directory and reused while the requirements
//! are the same (`COGSWARM_TEST_VENV` names another folder for the venvs). If pip cannot install
//! them the test fails, saying so: these checks never pass by being skipped.
//!
//! One helper for every crate with independent checks: `tests/tests/export.rs` includes this
//! file too (`#[path]`), and each crate gets its own venv (`independent-venv/<crate>`) from its
//! own `tests/pyenv/requirements.txt` (robot-bridge) or `tests/tests/pyenv/requirements.txt`
//! (tests), beside its own scripts.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// This folder: the requirements and the scripts.
pub fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pyenv")
}

/// The venv's python, the venv made first if needed.
pub fn python() -> PathBuf {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(make).clone()
}

fn make() -> PathBuf {
    let requirements = dir().join("requirements.txt");
    let wanted = std::fs::read_to_string(&requirements).expect("requirements.txt");
    let venv = std::env::var_os("COGSWARM_TEST_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_TARGET_TMPDIR")).join("independent-venv"))
        .join(env!("CARGO_PKG_NAME"));
    let python = venv.join("bin/python");
    let stamp = venv.join("requirements.installed");
    if python.exists() && std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted) {
        return python;
    }
    let run = |what: &str, command: &mut Command| {
        let out = command
            .output()
            .unwrap_or_else(|e| panic!("{what}: cannot start: {e} (python3 with venv is needed)"));
        assert!(
            out.status.success(),
            "{what} failed ({}): the independent checks need the packages of {} from PyPI in a \
             venv; is PyPI reachable?\n{}",
            out.status,
            requirements.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    };
    run(
        "python3 -m venv",
        Command::new("python3")
            .args(["-m", "venv", "--clear"])
            .arg(&venv),
    );
    run(
        "pip install",
        Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "--no-cache-dir"])
            .args(["--disable-pip-version-check", "--only-binary=:all:", "-r"])
            .arg(&requirements),
    );
    std::fs::write(&stamp, &wanted).expect("the venv's stamp");
    python
}
