//! The long commands' progress bar on stderr, shown only on a terminal (their stdout goes
//! through `eigenorbit_sim::console`, as every command's).

use std::io::IsTerminal;

/// A progress bar of `len` steps on stderr with `{msg} [bar] pos/len <what> (elapsed, eta)`, or
/// `None` when `quiet` (JSON output) or stderr is not a terminal.
pub fn progress_bar(quiet: bool, len: u64, what: &str) -> Option<indicatif::ProgressBar> {
    if quiet || !std::io::stderr().is_terminal() {
        return None;
    }
    let b = indicatif::ProgressBar::new(len);
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{msg}} [{{bar:40}}] {{pos}}/{{len}} {what} ({{elapsed}}, eta {{eta}})"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    Some(b)
}
