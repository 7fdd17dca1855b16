//! The host end of the serial line (`firmware::line`, `docs/serial.md`): tagged frames over any
//! byte stream — a serial device or pseudo-terminal, or the emulated board's UART socket
//! ([`crate::qemu`]). Sends messages, waits for frames of a tag (with a hard deadline), and is
//! a [`FlashLink`], so `eigenorbit flash` drives a board over it with the same protocol as
//! every other transport ([`SerialFlashClient`] on a serial device, `serial:`).

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use eigenorbit_firmware::flash::{FlashRequest, FlashResponse};
use eigenorbit_firmware::line::{
    self, Control, Deframer, Frame, FrameError, MAX_FRAME, Status, Tag, TimingChunk,
};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::flash_service::{FlashLink, LinkError};

/// A byte stream with a settable read timeout.
pub trait Stream: Read + Write + Send {
    /// Sets the read timeout (`None`: block).
    fn set_read_timeout(&mut self, t: Option<Duration>) -> std::io::Result<()>;
    /// The descriptor to wait on for reading (`None`: not waitable).
    fn fd(&self) -> Option<std::os::fd::BorrowedFd<'_>> {
        None
    }
}

impl Stream for std::os::unix::net::UnixStream {
    fn set_read_timeout(&mut self, t: Option<Duration>) -> std::io::Result<()> {
        std::os::unix::net::UnixStream::set_read_timeout(self, t)
    }
    fn fd(&self) -> Option<std::os::fd::BorrowedFd<'_>> {
        Some(std::os::fd::AsFd::as_fd(self))
    }
}

impl Stream for Box<dyn serialport::SerialPort> {
    fn set_read_timeout(&mut self, t: Option<Duration>) -> std::io::Result<()> {
        // serialport has no "block forever": a day is forever enough for a read.
        self.set_timeout(t.unwrap_or(Duration::from_secs(86_400)))
            .map_err(std::io::Error::other)
    }
}

/// A decoded frame, owned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OwnedFrame {
    /// Its tag.
    pub tag: Tag,
    /// Its postcard payload.
    pub payload: Vec<u8>,
}

impl OwnedFrame {
    /// The payload as the message of `tag`.
    pub fn message<T: DeserializeOwned>(&self, tag: Tag) -> Result<T, FrameError> {
        Frame {
            tag: self.tag,
            payload: &self.payload,
        }
        .message(tag)
    }
}

/// The host end of a line.
pub struct LineLink {
    stream: Box<dyn Stream>,
    name: String,
    deframer: Deframer<MAX_FRAME>,
    /// Frames received complete but not yet asked for.
    queue: std::collections::VecDeque<OwnedFrame>,
    timeout: Duration,
    /// Frames that did not decode.
    pub bad_frames: u64,
}

impl std::fmt::Debug for LineLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LineLink")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

fn io_err(name: &str) -> impl Fn(std::io::Error) -> LinkError + '_ {
    move |e| LinkError::Serial(name.to_owned(), e.to_string())
}

impl LineLink {
    /// A link over `stream` (named in errors); `timeout` bounds every request.
    pub fn new(stream: Box<dyn Stream>, name: &str, timeout: Duration) -> Self {
        LineLink {
            stream,
            name: name.to_owned(),
            deframer: Deframer::new(),
            queue: Default::default(),
            timeout,
            bad_frames: 0,
        }
    }

    /// Opens a serial device or pseudo-terminal (115200 8N1, raw).
    pub fn open_serial(dev: &str, timeout: Duration) -> Result<Self, LinkError> {
        let port = crate::flash_service::open_serial(dev, 115_200)?;
        Ok(Self::new(Box::new(port), dev, timeout))
    }

    /// The per-request timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Sends one message.
    pub fn send<T: Serialize + ?Sized>(&mut self, tag: Tag, msg: &T) -> Result<(), LinkError> {
        let mut buf = [0u8; MAX_FRAME];
        let n = line::encode(tag, msg, &mut buf).map_err(|_| LinkError::Frame)?;
        self.stream
            .write_all(&buf[..n])
            .map_err(io_err(&self.name))?;
        Ok(())
    }

    /// The next frame, waiting until `deadline`. `Ok(None)`: nothing by then.
    pub fn next_frame(&mut self, deadline: Instant) -> Result<Option<OwnedFrame>, LinkError> {
        loop {
            if let Some(f) = self.queue.pop_front() {
                return Ok(Some(f));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            if !self.read_some(left)? {
                return Ok(None);
            }
        }
    }

    /// The descriptor to wait on for what the board sends (`None`: the stream has none).
    pub fn fd(&self) -> Option<std::os::fd::BorrowedFd<'_>> {
        self.stream.fd()
    }

    /// Reads what has arrived (at most one read, waiting at most 1 µs: call it when
    /// [`LineLink::fd`] is readable) and queues the frames it completes; then the oldest
    /// queued frame, if any.
    pub fn poll_frame(&mut self) -> Result<Option<OwnedFrame>, LinkError> {
        if self.queue.is_empty() {
            self.read_some(Duration::from_micros(1))?;
        }
        Ok(self.queue.pop_front())
    }

    /// One read of at most `wait`, its bytes fed to the deframer and complete frames queued;
    /// `false`: nothing arrived.
    fn read_some(&mut self, wait: Duration) -> Result<bool, LinkError> {
        self.stream
            .set_read_timeout(Some(wait.max(Duration::from_micros(1))))
            .map_err(io_err(&self.name))?;
        let mut buf = [0u8; 1024];
        let n = loop {
            match self.stream.read(&mut buf) {
                Ok(0) => {
                    return Err(LinkError::Serial(
                        self.name.clone(),
                        "the board closed the line".into(),
                    ));
                }
                Ok(n) => break n,
                // A termination signal (caught by `process::catch_termination`) interrupts
                // the read or is seen at the next timeout: the wait ends with a typed error,
                // so the caller's guards stop the emulator and remove their files.
                Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                    if let Some(sig) = crate::process::termination_requested() {
                        return Err(LinkError::Terminated(sig));
                    }
                    return Ok(false);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {
                    if let Some(sig) = crate::process::termination_requested() {
                        return Err(LinkError::Terminated(sig));
                    }
                    continue;
                }
                Err(e) => return Err(io_err(&self.name)(e)),
            }
        };
        for &b in &buf[..n] {
            match self.deframer.feed(b) {
                None => {}
                Some(Err(_)) => self.bad_frames += 1,
                Some(Ok(raw)) => match Frame::decode(raw) {
                    Ok(f) => self.queue.push_back(OwnedFrame {
                        tag: f.tag,
                        payload: f.payload.to_vec(),
                    }),
                    Err(_) => self.bad_frames += 1,
                },
            }
        }
        Ok(true)
    }

    /// Waits (until `deadline`) for a frame of `tag`; frames of other tags are passed to
    /// `other` (or dropped).
    pub fn wait_for(
        &mut self,
        tag: Tag,
        deadline: Instant,
        other: &mut dyn FnMut(OwnedFrame),
    ) -> Result<OwnedFrame, LinkError> {
        loop {
            match self.next_frame(deadline)? {
                Some(f) if f.tag == tag => return Ok(f),
                Some(f) => other(f),
                None => return Err(LinkError::Timeout(self.timeout)),
            }
        }
    }

    /// Waits for a message of `tag`, dropping other frames.
    pub fn expect<T: DeserializeOwned>(&mut self, tag: Tag) -> Result<T, LinkError> {
        let deadline = Instant::now() + self.timeout;
        let f = self.wait_for(tag, deadline, &mut |_| {})?;
        f.message(tag).map_err(|_| LinkError::Frame)
    }

    /// Asks the board for its status.
    pub fn status(&mut self) -> Result<Status, LinkError> {
        self.send(Tag::Control, &Control::Status)?;
        self.expect(Tag::Status)
    }

    /// Sends a control message and waits for the status that answers it.
    pub fn control(&mut self, c: &Control) -> Result<Status, LinkError> {
        self.send(Tag::Control, c)?;
        self.expect(Tag::Status)
    }

    /// Sends a control message that answers with a timing report (`Timing`, `Report`); the
    /// report's chunks up to its end mark, then the status. `timeout` bounds the whole run.
    pub fn report(
        &mut self,
        c: &Control,
        timeout: Duration,
    ) -> Result<(Vec<TimingChunk>, Status), LinkError> {
        self.send(Tag::Control, c)?;
        let deadline = Instant::now() + timeout;
        let mut chunks = Vec::new();
        loop {
            let f = self.wait_for(Tag::Timing, deadline, &mut |_| {})?;
            let c: TimingChunk = f.message(Tag::Timing).map_err(|_| LinkError::Frame)?;
            let end = c == TimingChunk::End;
            chunks.push(c);
            if end {
                break;
            }
        }
        let f = self.wait_for(Tag::Status, deadline, &mut |_| {})?;
        let st = f.message(Tag::Status).map_err(|_| LinkError::Frame)?;
        Ok((chunks, st))
    }
}

impl FlashLink for LineLink {
    fn request(&mut self, req: &FlashRequest) -> Result<FlashResponse, LinkError> {
        self.send(Tag::FlashRequest, req)?;
        let r: FlashResponse = self.expect(Tag::FlashResponse)?;
        if r.seq != req.seq {
            return Err(LinkError::SeqMismatch {
                expected: req.seq,
                got: r.seq,
            });
        }
        Ok(r)
    }
}

/// The host's serial flash port: the line's host end ([`LineLink`]) on a serial device.
#[derive(Debug)]
pub struct SerialFlashClient(LineLink);

impl SerialFlashClient {
    /// Opens `dev` (115200 8N1, raw).
    pub fn open(dev: &str, timeout: Duration) -> Result<Self, LinkError> {
        Ok(SerialFlashClient(LineLink::open_serial(dev, timeout)?))
    }
    /// Uses an open port.
    pub fn new(port: Box<dyn serialport::SerialPort>, name: &str, timeout: Duration) -> Self {
        SerialFlashClient(LineLink::new(Box::new(port), name, timeout))
    }
}

impl FlashLink for SerialFlashClient {
    fn request(&mut self, req: &FlashRequest) -> Result<FlashResponse, LinkError> {
        self.0.request(req)
    }
}
