//! One test alone in a child process of this test binary, for a test that needs the process to itself: an
//! environment variable the library reads, or the process-wide allocation limit of the fuzz replay. Every other
//! test of the binary runs beside it in the parent process, so it may not set such things there.

use std::ffi::OsStr;
use std::process::Command;

/// Set in the child: the name of the test it runs.
const CHILD: &str = "SURGEMARK_TEST_OWN_PROCESS";

/// libtest's name of test `test` in module `module` (`module_path!()`): the module path without the crate's name.
pub fn test_name(module: &str, test: &str) -> String {
    match module.split_once("::") {
        Some((_, path)) => format!("{path}::{test}"),
        None => test.to_string(),
    }
}

/// Whether this process is the child started by [`run`] for test `test` of `module`.
pub fn is_child(module: &str, test: &str) -> bool {
    std::env::var_os(CHILD).is_some_and(|v| v == OsStr::new(&test_name(module, test)))
}

/// Run test `test` of `module` (`module_path!()`) alone in a child process of this binary, with `env` set in the
/// child only; fails, with the child's output, unless the child ran that one test and it passed.
pub fn run(module: &str, test: &str, env: &[(&str, &OsStr)]) {
    let name = test_name(module, test);
    let out = Command::new(std::env::current_exe().expect("the test binary"))
        .args(["--exact", &name, "--test-threads=1"])
        .env(CHILD, &name)
        .envs(env.iter().copied())
        .output()
        .expect("the test binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("test result: ok. 1 passed"),
        "{name} in a process of its own: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}
