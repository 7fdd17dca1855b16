//! What the commands print besides their results' content: stdout lines that survive a closed
//! pipe (`eigenorbit atlas … | head -1` ends quietly instead of panicking in `println!`), and
//! the progress bar on stderr, shown only on a terminal.

use std::io::{IsTerminal, Write};

use anyhow::Result;

/// Prints a line to stdout; a closed pipe is not an error (the reader has what it wanted).
pub fn say(line: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{line}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

/// Prints each line with [`say`].
pub fn say_all(lines: impl IntoIterator<Item = String>) -> Result<()> {
    for l in lines {
        say(&l)?;
    }
    Ok(())
}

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
