//! The `eigenorbit` command-line tool. All logic lives in the library; this only runs it.

fn main() -> std::process::ExitCode {
    eigenorbit_host::cli::main()
}
