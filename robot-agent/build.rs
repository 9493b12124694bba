//! Links the `robot-agent` binary as a position-dependent executable.
//!
//! A start-up execs this binary once per robot. As a PIE it carries about
//! 36 000 relative relocations, which the dynamic loader applies in every
//! one of the N processes, writing (and so copying) each page of
//! `.data.rel.ro` they point into: 17 % of a robot's start-up CPU at
//! N = 1024 (`_dl_relocate_object`). Without PIE the linker resolves them
//! once, and the pages stay shared with the page cache. What this gives
//! up is the executable's own address randomisation (the libraries, stack,
//! heap and shared memory are still randomised).

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let linux = std::env::var("CARGO_CFG_TARGET_OS").is_ok_and(|os| os == "linux");
    if linux {
        println!("cargo:rustc-link-arg-bins=-no-pie");
    }
}
