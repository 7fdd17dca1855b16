//! With the `freestanding` feature the check binary is linked without the C runtime or libc, so only
//! `core` and the firmware remain (`src/main.rs` is then `#![no_std]`/`#![no_main]`). Without it
//! (e.g. under `cargo clippy --workspace`, where cargo unifies features with std crates) it builds
//! as an ordinary program running the same checks.
fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    let freestanding = std::env::var_os("CARGO_FEATURE_FREESTANDING").is_some();
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if freestanding && os == "linux" {
        println!("cargo::rustc-link-arg-bins=-nostartfiles");
        println!("cargo::rustc-link-arg-bins=-nostdlib");
        println!("cargo::rustc-link-arg-bins=-static");
    }
}
