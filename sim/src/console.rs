//! The command line's stdout as a fallible writer: [`outln!`](crate::outln) and
//! [`out!`](crate::out) return the write's error (a closed pipe, a full disk) where `println!`
//! panics, and [`finish`] says how the process should leave: quietly with SIGPIPE's status on a
//! closed pipe (as `yes | head -1` does), with an error and status 1 on any other failed write.
//!
//! Why the same writer for every command: Rust ignores SIGPIPE, so a closed pipe is an `EPIPE`
//! on the next write, and `println!` turns that (and `ENOSPC` on `> /dev/full`) into a panic;
//! standard output is line-buffered, and what is still buffered at exit is dropped without a
//! word. Every printing command writes through here and `main` flushes through [`finish`], so
//! no command can differ.

use std::fmt;
use std::io::Write;

/// A write to stdout failed.
#[derive(Debug, thiserror::Error)]
#[error("writing to stdout: {0}")]
pub struct StdoutError(#[source] pub std::io::Error);

impl StdoutError {
    /// Whether the reader went away (a closed pipe).
    pub fn is_closed_pipe(&self) -> bool {
        self.0.kind() == std::io::ErrorKind::BrokenPipe
    }
}

/// Writes formatted text to stdout (what [`out!`](crate::out) expands to).
pub fn write(args: fmt::Arguments<'_>) -> Result<(), StdoutError> {
    std::io::stdout()
        .lock()
        .write_fmt(args)
        .map_err(StdoutError)
}

/// Writes formatted text and a newline to stdout (what [`outln!`](crate::outln) expands to).
pub fn write_line(args: fmt::Arguments<'_>) -> Result<(), StdoutError> {
    let mut o = std::io::stdout().lock();
    o.write_fmt(args)
        .and_then(|()| o.write_all(b"\n"))
        .map_err(StdoutError)
}

/// Writes each of `lines` and a newline to stdout.
pub fn write_lines(lines: impl IntoIterator<Item = String>) -> Result<(), StdoutError> {
    let mut o = std::io::stdout().lock();
    for l in lines {
        o.write_all(l.as_bytes())
            .and_then(|()| o.write_all(b"\n"))
            .map_err(StdoutError)?;
    }
    Ok(())
}

/// Flushes stdout.
pub fn flush() -> Result<(), StdoutError> {
    std::io::stdout().flush().map_err(StdoutError)
}

/// How a command's outcome ends the process.
#[derive(Debug, PartialEq, Eq)]
pub enum Leave {
    /// Exit 0.
    Success,
    /// The reader of stdout went away: leave quietly with SIGPIPE's status.
    ClosedPipe,
    /// Print the error and exit 1.
    Failure,
}

/// Flushes stdout after a command and says how to leave: `result` is the command's, a failed
/// flush counts as a failed write, and a closed pipe anywhere in the error's chain is
/// [`Leave::ClosedPipe`].
pub fn finish(result: anyhow::Result<()>) -> (Leave, Option<anyhow::Error>) {
    let result = result.and_then(|()| flush().map_err(anyhow::Error::from));
    match result {
        Ok(()) => (Leave::Success, None),
        Err(e) => {
            let closed = e.chain().any(|c| {
                c.downcast_ref::<StdoutError>()
                    .is_some_and(StdoutError::is_closed_pipe)
            });
            (
                if closed {
                    Leave::ClosedPipe
                } else {
                    Leave::Failure
                },
                Some(e),
            )
        }
    }
}

/// `print!` that returns [`StdoutError`] instead of panicking.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::console::write(format_args!($($arg)*))
    };
}

/// `println!` that returns [`StdoutError`] instead of panicking.
#[macro_export]
macro_rules! outln {
    () => {
        $crate::console::write_line(format_args!(""))
    };
    ($($arg:tt)*) => {
        $crate::console::write_line(format_args!($($arg)*))
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_closed_pipe_anywhere_in_the_chain_leaves_quietly() {
        let pipe = StdoutError(std::io::ErrorKind::BrokenPipe.into());
        let e = anyhow::Error::from(pipe).context("printing the table");
        assert_eq!(finish(Err(e)).0, Leave::ClosedPipe);
        let full = StdoutError(std::io::Error::from_raw_os_error(libc::ENOSPC));
        let (leave, e) = finish(Err(full.into()));
        assert_eq!(leave, Leave::Failure);
        assert!(e.unwrap().to_string().starts_with("writing to stdout: "));
        // A broken pipe that is not stdout's (a child's, a socket's) is an ordinary failure.
        let other = anyhow::Error::from(std::io::Error::from(std::io::ErrorKind::BrokenPipe));
        assert_eq!(finish(Err(other)).0, Leave::Failure);
    }
}
