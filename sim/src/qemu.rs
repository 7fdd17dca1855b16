//! The emulated board: QEMU's `mps2-an386` (Cortex-M4F) running the target image
//! (`firmware/target-mps2`), its UART0 on a unix socket (or a pseudo-terminal) and its NOR
//! flash in a host file (semihosting). `-icount shift=0` ties the virtual clock to executed
//! instructions (1 ns each), so timing on the board is deterministic.
//!
//! The process is killed and reaped on drop, and its socket removed, so no path leaves an
//! emulator running. Killing it mid-flash is a power cut: the flash file holds exactly what
//! the board had written (`docs/flash.md`).
//!
//! The image is built with `cd firmware/target-mps2 && cargo build --release`
//! ([`default_image`] finds it); `EIGENORBIT_TARGET_IMAGE` names another one.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::line_link::LineLink;

/// The emulator binary.
pub const QEMU: &str = "qemu-system-arm";

/// Why the emulated board could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum QemuError {
    /// `qemu-system-arm` is not installed (or does not run).
    #[error("{QEMU} is not available ({0}); install it with `apt-get install qemu-system-arm`")]
    NoEmulator(String),
    /// The target image is missing.
    #[error(
        "target image {0} not found; build it with `cd firmware/target-mps2 && cargo build --release` (needs `rustup target add thumbv7em-none-eabihf`)"
    )]
    NoImage(PathBuf),
    /// A path the emulator's option syntax cannot carry (commas).
    #[error("path {0} contains a comma, which QEMU's option syntax cannot carry")]
    BadPath(PathBuf),
    /// Starting, connecting to or waiting for the emulator failed.
    #[error("emulator: {0}")]
    Io(String),
    /// The board did not come up.
    #[error("the board did not answer: {0}")]
    NoBoard(String),
    /// The board's flash file is not one it may use.
    #[error("{0}")]
    BadFlash(String),
    /// The image speaks another version of the board protocol than this tool (an image built
    /// from another tree).
    #[error(
        "the target image speaks board protocol {board}, this tool {host}: rebuild it with `cd firmware/target-mps2 && cargo build --release`"
    )]
    Protocol {
        /// The image's version.
        board: u32,
        /// This tool's.
        host: u32,
    },
}

/// The boot status of a board, refused if the image speaks another protocol version.
pub fn check_protocol(boot: &eigenorbit_firmware::line::Status) -> Result<(), QemuError> {
    let host = eigenorbit_firmware::line::PROTOCOL_VERSION;
    if boot.protocol == host {
        Ok(())
    } else {
        Err(QemuError::Protocol {
            board: boot.protocol,
            host,
        })
    }
}

/// The board's flash file must be one of this tool's 2-link images, or not exist yet (then an
/// erased one is made here, so a directory it cannot be written to is an error now, not a board
/// that silently runs without flash). Anything else is refused: the board would program into it.
pub fn check_board_flash(path: &Path) -> Result<(), QemuError> {
    use crate::flash_service::{ImageContent, image_content};
    let bad = |why: String| QemuError::BadFlash(format!("flash image {}: {why}", path.display()));
    match image_content(path).map_err(|e| bad(e.to_string()))? {
        ImageContent::Image(2) => Ok(()),
        ImageContent::Image(n) => Err(bad(format!("made for {n} links; the board controls 2"))),
        ImageContent::Foreign(why) => Err(bad(format!(
            "not a flash image of this tool ({why}); the board would write into it"
        ))),
        ImageContent::Missing => {
            let g = crate::flash_service::target_geometry::<2>();
            crate::files::write_atomically(path, &vec![0xFF; g.capacity() as usize])
                .map_err(|e| bad(format!("cannot create an erased one: {e}")))
        }
    }
}

/// The built image's default path: `EIGENORBIT_TARGET_IMAGE`, else the release build of
/// `firmware/target-mps2` in this source tree.
pub fn default_image() -> PathBuf {
    if let Some(p) = std::env::var_os("EIGENORBIT_TARGET_IMAGE") {
        return PathBuf::from(p);
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../firmware/target-mps2/target/thumbv7em-none-eabihf/release/eigenorbit-target-mps2")
}

/// Whether the emulator and `image` are there (the emulated tests skip, loudly, when not).
pub fn check_available(image: &Path) -> Result<(), QemuError> {
    match Command::new(QEMU)
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
    {
        Ok(s) if s.success() => {}
        Ok(s) => {
            return Err(QemuError::NoEmulator(format!(
                "`{QEMU} --version` exited {s}"
            )));
        }
        Err(e) => return Err(QemuError::NoEmulator(e.to_string())),
    }
    if !image.is_file() {
        return Err(QemuError::NoImage(image.to_owned()));
    }
    Ok(())
}

/// Where the board's UART goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Serial {
    /// A unix socket the emulator listens on; it starts the board only once a client is
    /// connected ([`Qemu::connect`]), so no boot frame is lost.
    Socket(PathBuf),
    /// A new pseudo-terminal; its path is in [`Qemu::pty`] (a host opens it as `serial:PATH`).
    Pty,
}

/// How to start the board.
#[derive(Clone, Debug)]
pub struct QemuOptions {
    /// The target image (ELF).
    pub image: PathBuf,
    /// The NOR flash image file (created erased by the board if missing).
    pub flash: PathBuf,
    /// Control rate, Hz (the image's `rate=`).
    pub rate_hz: u32,
    /// Start the controller at boot (with a table) or on the first committed table.
    pub start: bool,
    /// Plant silence tolerated before the watchdog clock runs on, ms.
    pub grace_ms: u64,
    /// `-icount shift`: 2^shift ns of virtual time per instruction. `None`: no `-icount`, the
    /// virtual clock is the host's (QEMU runs the code as fast as it can translate it), so
    /// SysTick keeps real time however long the code takes to emulate (`docs/architecture.md`
    /// §10: the real-time processor in the loop).
    pub icount: Option<u8>,
    /// Self-timed board (the image's `pace=rt`): it steps at each SysTick tick on the newest
    /// sensor frame, instead of on every frame as it arrives.
    pub self_timed: bool,
    /// Run the emulator SCHED_FIFO at this priority where permitted (`None`: normal priority);
    /// either way on every CPU, never with the pinning or class of the process that starts it
    /// (`crate::realtime::for_child`).
    pub fifo: Option<i32>,
    /// The UART's host end.
    pub serial: Serial,
    /// The emulator's stdout/stderr (semihosting console) go to this file.
    pub log: Option<PathBuf>,
    /// Let virtual time run in step with real time while the board sleeps (`-icount
    /// sleep=on`, QEMU's default). Off: virtual time jumps to the next timer event, which
    /// makes a self-timed run as fast as the emulation allows and no less deterministic, but a
    /// board that waits for the host (processor in the loop) would see its watchdog clock race.
    pub sleep: bool,
}

impl QemuOptions {
    /// Defaults for `image` and `flash`: 1 kHz, start, 250 ms grace, `shift=0`, lockstep, a
    /// socket next to the flash file.
    pub fn new(image: &Path, flash: &Path) -> Self {
        let sock = flash.with_extension(format!("{}.sock", std::process::id()));
        QemuOptions {
            image: image.to_owned(),
            flash: flash.to_owned(),
            rate_hz: 1000,
            start: true,
            grace_ms: 250,
            icount: Some(0),
            self_timed: false,
            fifo: None,
            serial: Serial::Socket(sock),
            log: None,
            sleep: true,
        }
    }

    /// The emulator's arguments.
    pub fn args(&self) -> Result<Vec<String>, QemuError> {
        let abs = |p: &Path| -> Result<String, QemuError> {
            let p = std::path::absolute(p).map_err(|e| QemuError::Io(e.to_string()))?;
            let s = p.display().to_string();
            if s.contains(',') || s.contains(' ') {
                return Err(QemuError::BadPath(p));
            }
            Ok(s)
        };
        let mut a: Vec<String> = [
            "-cpu",
            "cortex-m4",
            "-machine",
            "mps2-an386",
            "-nographic",
            "-monitor",
            "none",
        ]
        .map(String::from)
        .to_vec();
        match &self.serial {
            Serial::Socket(p) => {
                a.push("-chardev".into());
                a.push(format!("socket,id=line,path={},server=on,wait=on", abs(p)?));
                a.push("-serial".into());
                a.push("chardev:line".into());
            }
            Serial::Pty => {
                a.push("-serial".into());
                a.push("pty".into());
            }
        }
        a.push("-semihosting-config".into());
        a.push(format!(
            "enable=on,target=native,arg=eigenorbit,arg=flash={},arg=rate={},arg=start={},arg=grace_ms={},arg=pace={}",
            abs(&self.flash)?,
            self.rate_hz,
            u8::from(self.start),
            self.grace_ms,
            if self.self_timed { "rt" } else { "lockstep" }
        ));
        if let Some(shift) = self.icount {
            a.push("-icount".into());
            a.push(format!(
                "shift={shift},sleep={}",
                if self.sleep { "on" } else { "off" }
            ));
        }
        a.push("-kernel".into());
        a.push(abs(&self.image)?);
        Ok(a)
    }
}

/// A running emulated board (killed and reaped on drop).
#[derive(Debug)]
pub struct Qemu {
    child: Option<Child>,
    socket: Option<PathBuf>,
    /// The UART's pseudo-terminal ([`Serial::Pty`]).
    pub pty: Option<String>,
}

impl Qemu {
    /// Starts the emulator. With [`Serial::Pty`] it waits (hard 10 s) for the emulator to name
    /// the terminal.
    pub fn spawn(opts: &QemuOptions) -> Result<Qemu, QemuError> {
        check_available(&opts.image)?;
        let args = opts.args()?;
        if let Serial::Socket(p) = &opts.serial {
            let _ = std::fs::remove_file(p);
        }
        let io = |e: std::io::Error| QemuError::Io(e.to_string());
        let mut cmd = Command::new(QEMU);
        cmd.args(&args).stdin(Stdio::null());
        // The emulator dies with this process however it ends (SIGKILL included: no drop).
        crate::process::die_with_parent(&mut cmd);
        crate::realtime::for_child(&mut cmd, opts.fifo);
        match (&opts.log, &opts.serial) {
            (_, Serial::Pty) => {
                // QEMU names the terminal on stdout or stderr, depending on its version.
                cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
            }
            (Some(l), _) => {
                let f = std::fs::File::create(l).map_err(io)?;
                cmd.stdout(f.try_clone().map_err(io)?).stderr(f);
            }
            (None, _) => {
                cmd.stdout(Stdio::null()).stderr(Stdio::null());
            }
        }
        let mut child = cmd.spawn().map_err(io)?;
        let mut q = Qemu {
            child: None,
            socket: match &opts.serial {
                Serial::Socket(p) => Some(p.clone()),
                Serial::Pty => None,
            },
            pty: None,
        };
        if opts.serial == Serial::Pty {
            let (out, err) = (child.stdout.take(), child.stderr.take());
            q.child = Some(child);
            let (tx, rx) = std::sync::mpsc::channel();
            let forward = |r: Box<dyn std::io::Read + Send>,
                           tx: std::sync::mpsc::Sender<String>| {
                std::thread::spawn(move || {
                    use std::io::BufRead;
                    for l in std::io::BufReader::new(r).lines().map_while(Result::ok) {
                        let _ = tx.send(l);
                    }
                });
            };
            if let Some(o) = out {
                forward(Box::new(o), tx.clone());
            }
            if let Some(e) = err {
                forward(Box::new(e), tx);
            }
            let deadline = Instant::now() + Duration::from_secs(10);
            while let Ok(l) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                if let Some(i) = l.find("/dev/pts/") {
                    let path: String = l[i..].chars().take_while(|c| !c.is_whitespace()).collect();
                    q.pty = Some(path);
                    break;
                }
            }
            if q.pty.is_none() {
                return Err(QemuError::NoBoard(
                    "the emulator named no pseudo-terminal".into(),
                ));
            }
        } else {
            q.child = Some(child);
        }
        Ok(q)
    }

    /// Connects to the UART socket (hard `timeout`); the board starts then and sends its boot
    /// status first. Requests on the returned link time out after `request_timeout`.
    pub fn connect(
        &mut self,
        timeout: Duration,
        request_timeout: Duration,
    ) -> Result<LineLink, QemuError> {
        let Some(sock) = self.socket.clone() else {
            return Err(QemuError::Io("the board's UART is not on a socket".into()));
        };
        let deadline = Instant::now() + timeout;
        loop {
            match std::os::unix::net::UnixStream::connect(&sock) {
                Ok(s) => {
                    return Ok(LineLink::new(
                        Box::new(s),
                        &format!("qemu:{}", sock.display()),
                        request_timeout,
                    ));
                }
                Err(e) => {
                    if let Some(st) = self.try_wait() {
                        return Err(QemuError::NoBoard(format!("emulator exited ({st}): {e}")));
                    }
                    if Instant::now() > deadline {
                        return Err(QemuError::NoBoard(format!(
                            "no UART socket {} within {timeout:?}: {e}",
                            sock.display()
                        )));
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
    }

    /// The emulator's process id.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// The exit status, if it exited.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        let st = self.child.as_mut()?.try_wait().ok()??;
        self.child = None;
        Some(st)
    }

    /// Waits for the emulator to exit (the board halted), at most `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = self.try_wait() {
                return Some(st);
            }
            if self.child.is_none() || Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Runs until the board halts, or until `until` has passed (then kills it); the board runs
    /// on without a deadline (`None`). An emulator already reaped counts as stopped.
    pub fn run_until(&mut self, until: Option<Instant>) -> Ended {
        loop {
            if let Some(st) = self.try_wait() {
                return Ended::Halted(st);
            }
            if self.child.is_none() || until.is_some_and(|d| Instant::now() >= d) {
                self.kill();
                return Ended::Stopped;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGKILLs and reaps the emulator: a power cut.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// How a run of the board ended ([`Qemu::run_until`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ended {
    /// The emulator exited (the board halted, or the emulator failed), with this status.
    Halted(ExitStatus),
    /// The deadline passed and the emulator was killed.
    Stopped,
}

impl Drop for Qemu {
    fn drop(&mut self) {
        self.kill();
        if let Some(s) = &self.socket {
            let _ = std::fs::remove_file(s);
        }
    }
}

/// A board started for one conversation: the emulator and the line to it. On drop the board is
/// halted (it exits through semihosting; killed if it does not within a second), so its flash
/// file is closed cleanly: `eigenorbit flash --target qemu:IMG` boots a board on `IMG`, flashes
/// over its UART and powers it off.
#[derive(Debug)]
pub struct QemuLink {
    /// The line to the board (its boot status already read).
    pub link: LineLink,
    /// The board's status at boot.
    pub boot: eigenorbit_firmware::line::Status,
    qemu: Qemu,
}

impl QemuLink {
    /// Boots the default image (or `EIGENORBIT_TARGET_IMAGE`) on the flash file `flash`, with
    /// the controller not started, and reads its boot status.
    pub fn start(flash: &Path, request_timeout: Duration) -> Result<QemuLink, QemuError> {
        let mut opts = QemuOptions::new(&default_image(), flash);
        opts.start = false;
        Self::start_with(&opts, request_timeout)
    }

    /// Boots a board with `opts` (its serial must be a socket).
    pub fn start_with(
        opts: &QemuOptions,
        request_timeout: Duration,
    ) -> Result<QemuLink, QemuError> {
        let mut qemu = Qemu::spawn(opts)?;
        let mut link = qemu.connect(Duration::from_secs(10), request_timeout)?;
        let boot = link
            .expect(eigenorbit_firmware::line::Tag::Status)
            .map_err(|e| QemuError::NoBoard(e.to_string()))?;
        check_protocol(&boot)?;
        Ok(QemuLink { link, boot, qemu })
    }

    /// The emulator (to cut its power in tests).
    pub fn qemu(&mut self) -> &mut Qemu {
        &mut self.qemu
    }
}

impl crate::flash_service::FlashLink for QemuLink {
    fn request(
        &mut self,
        req: &eigenorbit_firmware::flash::FlashRequest,
    ) -> Result<eigenorbit_firmware::flash::FlashResponse, crate::flash_service::LinkError> {
        self.link.request(req)
    }
}

impl Drop for QemuLink {
    fn drop(&mut self) {
        use eigenorbit_firmware::line::{Control, Tag};
        if self.link.send(Tag::Control, &Control::Halt(0)).is_ok() {
            self.qemu.wait(Duration::from_secs(1));
        }
        self.qemu.kill();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eigenorbit_firmware::line::{PROTOCOL_VERSION, Status};

    #[test]
    fn a_board_of_another_protocol_version_is_refused_with_both_versions() {
        let ours = Status {
            protocol: PROTOCOL_VERSION,
            ..Status::default()
        };
        assert!(check_protocol(&ours).is_ok());
        let old = Status {
            protocol: PROTOCOL_VERSION - 1,
            ..ours
        };
        let e = check_protocol(&old).unwrap_err();
        assert!(matches!(e, QemuError::Protocol { board, host } if board + 1 == host));
        let msg = e.to_string();
        assert!(msg.contains("rebuild"), "{msg}");
    }
}
