//! The one exit-code table (`ipc_types::exit`) is what the README and both
//! binaries' `--help` show.

use e2e_tests::*;
use ipc_types::exit::{help, markdown, Binary};
use std::process::Command;
use std::time::Duration;

/// The lines of the README's table under `### Exit codes`.
fn readme_table() -> Vec<String> {
    let path = root().join("README.md");
    let text = std::fs::read_to_string(&path).expect("README.md");
    text.lines()
        .skip_while(|l| l.trim() != "### Exit codes")
        .skip(1)
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .map(str::to_owned)
        .collect()
}

#[test]
fn readme_table_is_the_generated_one() {
    let readme = readme_table();
    let generated = markdown();
    let fix = format!(
        "README.md's \"### Exit codes\" table differs from ipc_types::exit::TABLE: replace it \
         with the output of ipc_types::exit::markdown():\n{generated}"
    );
    assert!(
        !readme.is_empty(),
        "no table under \"### Exit codes\"; {fix}"
    );
    for (i, (r, g)) in readme.iter().zip(generated.lines()).enumerate() {
        assert_eq!(r, g, "line {} of the table; {fix}", i + 1);
    }
    assert_eq!(readme.len(), generated.lines().count(), "{fix}");
}

#[test]
fn both_binaries_help_lists_their_codes() {
    for (name, binary) in [
        ("coordinator", Binary::Coordinator),
        ("robot-agent", Binary::Robot),
    ] {
        let r = run(
            Command::new(bin(name)).arg("--help"),
            Duration::from_secs(30),
        );
        r.expect_code(0);
        assert!(
            r.stdout.contains(&help(binary)),
            "{name} --help lacks ipc_types::exit::help({binary:?}):\n{}",
            r.stdout
        );
    }
}
