//! `eigenorbit target qemu`: boots the target image on the emulated Cortex-M4F board
//! ([`eigenorbit_sim::qemu`]) and keeps it running, its UART on a new pseudo-terminal (printed:
//! open it as `serial:PATH`, e.g. `eigenorbit flash T.eorb --target serial:PATH`) and its NOR
//! flash in a file that survives restarts. Ends when the emulator exits (the board halted) or
//! after `--seconds`; the emulator is killed on every way out.

use eigenorbit_sim::outln;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use eigenorbit_sim::cli::{MAX_SECONDS, secs_arg};
use eigenorbit_sim::qemu::{Ended, Qemu, QemuOptions, Serial, check_board_flash, default_image};

/// `eigenorbit target …`
#[derive(Debug, Subcommand)]
pub enum TargetCommand {
    /// Boot the target image under QEMU (mps2-an386) and print its serial endpoint.
    Qemu(QemuArgs),
}

/// `eigenorbit target qemu`
#[derive(Debug, Args)]
pub struct QemuArgs {
    /// The target image (default: the release build of `firmware/target-mps2`; build it with
    /// `cd firmware/target-mps2 && cargo build --release`).
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// The board's NOR flash image (created erased if missing; `file:` format).
    #[arg(long, default_value = "eigenorbit-flash.img")]
    pub flash: PathBuf,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Do not start the controller at boot.
    #[arg(long)]
    pub no_start: bool,
    /// Stop the board after this long (wall time, s, at most a week; default: run until it
    /// halts or Ctrl-C).
    #[arg(long, allow_negative_numbers = true)]
    pub seconds: Option<f64>,
}

/// Runs `eigenorbit target …`.
pub fn run(cmd: &TargetCommand) -> Result<()> {
    let TargetCommand::Qemu(a) = cmd;
    if a.rate == 0 {
        bail!("--rate must be ≥ 1");
    }
    let limit = match a.seconds {
        Some(s) => {
            let d = secs_arg("--seconds", s)?;
            if s > MAX_SECONDS {
                bail!("--seconds must be at most {MAX_SECONDS} (a week), got {s}");
            }
            Some(d)
        }
        None => None,
    };
    check_board_flash(&a.flash)?;
    let image = a.image.clone().unwrap_or_else(default_image);
    let mut opts = QemuOptions::new(&image, &a.flash);
    opts.serial = Serial::Pty;
    opts.rate_hz = a.rate;
    opts.start = !a.no_start;
    let mut q = Qemu::spawn(&opts)?;
    let pty = q.pty.clone().unwrap_or_default();
    outln!(
        "board     qemu mps2-an386 (Cortex-M4F), image {}",
        image.display()
    )?;
    outln!("flash     {}", a.flash.display())?;
    outln!("serial    {pty}")?;
    outln!("          eigenorbit flash TABLE.eorb --target serial:{pty}")?;
    let until = limit.map(|d| Instant::now() + d);
    match q.run_until(until) {
        Ended::Halted(st) => outln!("board halted ({st})")?,
        Ended::Stopped => outln!("board stopped after {:.1} s", a.seconds.unwrap_or(0.0))?,
    }
    Ok(())
}
