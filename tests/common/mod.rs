//! Helpers shared by the CLI tests: the real binary, quiet, and a success check that shows
//! its stderr.

#![allow(dead_code)]

use std::process::{Command, Output};

/// The `robct` binary with `--quiet`.
pub fn robct() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_robct"));
    c.arg("--quiet");
    c
}

/// Asserts that the command succeeded, printing its stderr when it did not.
pub fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Says on the test process's own stderr that a check was skipped: libtest captures the
/// `eprintln!` output of passing tests, so a plain `cargo test` would not show it.
pub fn say_skipped(message: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "SKIPPED: {message}");
}
