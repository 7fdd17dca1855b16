//! The target side of flashing: the A/B store on a file-backed image, served over iceoryx2
//! request–response (`eigenorbit/<instance>/flash`) and over a serial line (the tagged frames
//! of `firmware::line`), polled once per tick by the virtual target; plus the iceoryx2 and
//! in-process client ends that `eigenorbit flash` drives (the serial one is
//! `crate::line_link::SerialFlashClient`).
//!
//! **Switch rule.** A committed table is handed to the controller only between two control
//! steps (in [`FlashService::poll`], which the target loop calls between ticks), never inside
//! one. With [`SwitchPolicy::Reacquire`] (the default) it is handed over at the first tick
//! boundary after the commit: a controller that was acquiring or tracking goes back to `Acquire`
//! on the new table (`Controller::load_table`, reason `TableSwitched`), so its energy regulation moves the robot to the new level set within the torque limits
//! and the phase tracker re-acquires globally; an idle controller just has the table. With
//! [`SwitchPolicy::WhenIdle`] the table waits until the controller is `Idle` or `Safe`.

use std::fmt::Debug;
use std::io::{ErrorKind, Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use eigenorbit_firmware::control::Controller;
use eigenorbit_firmware::flash::{
    Flash, FlashRequest, FlashResponse, Geometry, Layout, SlotStore, UpdateError,
};
use eigenorbit_firmware::line::{self, Deframer, Frame, MAX_FRAME, Tag};
use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::{OrbitTable, TableError};
use eigenorbit_firmware::wire::Mode;
use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;

use crate::flash_image::{FileFlash, ImageError};

/// Page size of the simulated target's flash, bytes (4 KiB erase sectors, as on many MCUs).
pub const PAGE_SIZE: u32 = 4096;
/// Program unit of the simulated target's flash, bytes (a double word).
pub const WRITE_SIZE: u32 = 8;

/// The simulated target's flash geometry for tables of `N` links.
pub fn target_geometry<const N: usize>() -> Geometry {
    Geometry::for_table::<N>(PAGE_SIZE, WRITE_SIZE)
}

/// The iceoryx2 service name of an instance's flash port.
pub fn service_name(instance: &str) -> String {
    format!("eigenorbit/{instance}/flash")
}

/// A [`FlashRequest`] as an iceoryx2 payload.
#[repr(transparent)]
#[derive(Clone, Copy, Debug)]
pub struct IoxFlashRequest(pub FlashRequest);

/// A [`FlashResponse`] as an iceoryx2 payload.
#[repr(transparent)]
#[derive(Clone, Copy, Debug)]
pub struct IoxFlashResponse(pub FlashResponse);

// SAFETY: both wrap `#[repr(C)]` structs of integers, floats and byte arrays only (no pointers,
// references or handles), identical in every process because `firmware::flash::protocol` is
// their one definition; the explicit type names keep the identity independent of the crate path
// (they still say `wire`, where the structs were first defined: the name is the identity).
#[allow(unsafe_code)]
unsafe impl ZeroCopySend for IoxFlashRequest {
    unsafe fn type_name() -> &'static str {
        "eigenorbit::wire::FlashRequest"
    }
}
#[allow(unsafe_code)]
unsafe impl ZeroCopySend for IoxFlashResponse {
    unsafe fn type_name() -> &'static str {
        "eigenorbit::wire::FlashResponse"
    }
}

/// Why a flash link or the service failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LinkError {
    /// The flash image could not be opened.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The store could not be opened on the image.
    #[error("flash store: {0}")]
    Store(UpdateError),
    /// iceoryx2 failed (node, service or port).
    #[error("iceoryx2: {0}")]
    Iox(String),
    /// No target serves the flash port.
    #[error("no target answers on {0} (is the virtual target running?)")]
    NoTarget(String),
    /// A request got no answer in time.
    #[error("no answer from the target within {0:?}")]
    Timeout(Duration),
    /// The answer does not belong to the request.
    #[error("answer {got} does not match request {expected}")]
    SeqMismatch {
        /// Request sequence number.
        expected: u32,
        /// Answer sequence number.
        got: u32,
    },
    /// Serial device error.
    #[error("serial {0}: {1}")]
    Serial(String, String),
    /// A frame did not decode.
    #[error("serial frame does not decode")]
    Frame,
    /// A termination signal (SIGTERM, SIGINT, SIGHUP) came while waiting on the line.
    #[error("terminated by {} while waiting for the board", crate::process::signal_name(*.0))]
    Terminated(i32),
}

fn iox<E: Debug>(what: &str) -> impl Fn(E) -> LinkError + '_ {
    move |e| LinkError::Iox(format!("{what}: {e:?}"))
}

/// One request–response round trip.
pub trait FlashLink {
    /// Sends `req`, returns the target's answer.
    fn request(&mut self, req: &FlashRequest) -> Result<FlashResponse, LinkError>;
}

type FlashServer = Server<ipc::Service, IoxFlashRequest, (), IoxFlashResponse, ()>;
type FlashClient = Client<ipc::Service, IoxFlashRequest, (), IoxFlashResponse, ()>;

fn flash_port(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<
    iceoryx2::service::port_factory::request_response::PortFactory<
        ipc::Service,
        IoxFlashRequest,
        (),
        IoxFlashResponse,
        (),
    >,
    LinkError,
> {
    let name = ServiceName::new(&service_name(instance)).map_err(iox("service name"))?;
    node.service_builder(&name)
        .request_response::<IoxFlashRequest, IoxFlashResponse>()
        .open_or_create()
        .map_err(iox("flash service"))
}

/// The target's iceoryx2 flash port.
#[derive(Debug)]
pub struct IoxFlashServer {
    server: FlashServer,
    _node: Node<ipc::Service>,
}

impl IoxFlashServer {
    /// Creates the server on `eigenorbit/<instance>/flash` under `config`.
    pub fn new(instance: &str, config: &Config) -> Result<Self, LinkError> {
        let node = NodeBuilder::new()
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("node"))?;
        let server = flash_port(&node, instance)?
            .server_builder()
            .create()
            .map_err(iox("server"))?;
        Ok(IoxFlashServer {
            server,
            _node: node,
        })
    }

    /// Answers up to `max` waiting requests with `handle`; returns how many were served.
    pub fn serve(
        &mut self,
        max: usize,
        mut handle: impl FnMut(&FlashRequest) -> FlashResponse,
    ) -> Result<usize, LinkError> {
        let mut n = 0;
        while n < max {
            let Some(active) = self.server.receive().map_err(iox("receive"))? else {
                break;
            };
            let resp = handle(&active.payload().0);
            active
                .send_copy(IoxFlashResponse(resp))
                .map_err(iox("respond"))?;
            n += 1;
        }
        Ok(n)
    }
}

/// The host's iceoryx2 flash port.
#[derive(Debug)]
pub struct IoxFlashClient {
    client: FlashClient,
    instance: String,
    timeout: Duration,
    _node: Node<ipc::Service>,
}

impl IoxFlashClient {
    /// Connects to `eigenorbit/<instance>/flash`, waiting up to `timeout` for a server.
    pub fn connect(instance: &str, config: &Config, timeout: Duration) -> Result<Self, LinkError> {
        let node = NodeBuilder::new()
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(iox("node"))?;
        let port = flash_port(&node, instance)?;
        let t0 = Instant::now();
        while port.dynamic_config().number_of_servers() == 0 {
            if t0.elapsed() > timeout {
                return Err(LinkError::NoTarget(service_name(instance)));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let client = port.client_builder().create().map_err(iox("client"))?;
        Ok(IoxFlashClient {
            client,
            instance: instance.to_owned(),
            timeout,
            _node: node,
        })
    }
}

impl FlashLink for IoxFlashClient {
    fn request(&mut self, req: &FlashRequest) -> Result<FlashResponse, LinkError> {
        let pending = self
            .client
            .send_copy(IoxFlashRequest(*req))
            .map_err(iox("request"))?;
        let t0 = Instant::now();
        let mut idle = Duration::from_micros(20);
        loop {
            // Read the connection state before polling: the server may answer and drop its side
            // of the request between a poll that found nothing and a later connection check,
            // which must not be mistaken for a vanished target.
            let connected = pending.is_connected();
            if let Some(r) = pending.receive().map_err(iox("response"))? {
                let r = r.payload().0;
                if r.seq != req.seq {
                    return Err(LinkError::SeqMismatch {
                        expected: req.seq,
                        got: r.seq,
                    });
                }
                return Ok(r);
            }
            if !connected {
                return Err(LinkError::NoTarget(service_name(&self.instance)));
            }
            if t0.elapsed() > self.timeout {
                return Err(LinkError::Timeout(self.timeout));
            }
            // Back off to at most 1 ms: the target answers once per tick.
            std::thread::sleep(idle);
            idle = (idle * 2).min(Duration::from_millis(1));
        }
    }
}

fn serial_err(dev: &str) -> impl Fn(std::io::Error) -> LinkError + '_ {
    move |e| LinkError::Serial(dev.to_owned(), e.to_string())
}

/// Opens a serial device in raw mode (8N1; the baud rate matters only on real UARTs).
pub fn open_serial(dev: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>, LinkError> {
    serialport::new(dev, baud)
        .timeout(Duration::ZERO)
        .open()
        .map_err(|e| LinkError::Serial(dev.to_owned(), e.to_string()))
}

/// The target's serial flash port: reads the line's frames (`firmware::line`, `docs/serial.md`)
/// and answers each flash request frame with a flash response frame; frames of other tags are
/// not for it and are ignored.
pub struct SerialFlashServer {
    port: Box<dyn serialport::SerialPort>,
    deframer: Deframer<MAX_FRAME>,
    name: String,
}

impl Debug for SerialFlashServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialFlashServer")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl SerialFlashServer {
    /// Serves on an open port (its timeout is set to zero: polling never blocks).
    pub fn new(mut port: Box<dyn serialport::SerialPort>) -> Result<Self, LinkError> {
        let name = port.name().unwrap_or_else(|| "serial".into());
        port.set_timeout(Duration::ZERO)
            .map_err(|e| LinkError::Serial(name.clone(), e.to_string()))?;
        Ok(SerialFlashServer {
            port,
            deframer: Deframer::new(),
            name,
        })
    }

    /// Serves on a new pseudo-terminal: returns the server (on the master side) and the path
    /// of the slave device that a host opens as `serial:<path>`, plus the slave port, which the
    /// caller keeps open (Linux reports a hang-up on the master while no slave is open).
    pub fn pty() -> Result<(Self, String, serialport::TTYPort), LinkError> {
        let (master, slave) = serialport::TTYPort::pair()
            .map_err(|e| LinkError::Serial("pty".into(), e.to_string()))?;
        let path = serialport::SerialPort::name(&slave)
            .ok_or_else(|| LinkError::Serial("pty".into(), "slave has no name".into()))?;
        Ok((Self::new(Box::new(master))?, path, slave))
    }

    /// Reads what has arrived and answers every complete flash request frame with `handle`. A
    /// frame that does not decode (COBS, or a flash request payload) is answered with
    /// [`UpdateError::BadFrame`] (sequence 0). Returns frames served.
    pub fn serve(
        &mut self,
        mut handle: impl FnMut(&FlashRequest) -> FlashResponse,
        bad_frame: impl Fn() -> FlashResponse,
    ) -> Result<usize, LinkError> {
        let mut buf = [0u8; 1024];
        let mut out = Vec::new();
        let mut served = 0;
        for _ in 0..64 {
            let n = match self.port.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::BrokenPipe
                    ) =>
                {
                    break;
                }
                Err(e) => return Err(serial_err(&self.name)(e)),
            };
            for &b in &buf[..n] {
                let Some(raw) = self.deframer.feed(b) else {
                    continue;
                };
                let resp = match raw
                    .map_err(|_| ())
                    .and_then(|r| Frame::decode(r).map_err(|_| ()))
                {
                    Ok(f) if f.tag == Tag::FlashRequest => {
                        match f.message::<FlashRequest>(Tag::FlashRequest) {
                            Ok(req) => handle(&req),
                            Err(_) => bad_frame(),
                        }
                    }
                    Ok(_) => continue,
                    Err(()) => bad_frame(),
                };
                let mut frame = [0u8; MAX_FRAME];
                if let Ok(k) = line::encode(Tag::FlashResponse, &resp, &mut frame) {
                    out.extend_from_slice(&frame[..k]);
                }
                served += 1;
            }
        }
        if !out.is_empty() {
            self.port.set_timeout(Duration::from_secs(1)).ok();
            let r = self.port.write_all(&out);
            self.port.set_timeout(Duration::ZERO).ok();
            r.map_err(serial_err(&self.name))?;
        }
        Ok(served)
    }
}

/// When a committed table reaches the controller (see the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SwitchPolicy {
    /// At the first tick boundary after the commit; a tracking controller re-acquires.
    #[default]
    Reacquire,
    /// Only while the controller is `Idle` or `Safe`.
    WhenIdle,
}

impl SwitchPolicy {
    fn allows(self, mode: Mode) -> bool {
        match self {
            SwitchPolicy::Reacquire => true,
            SwitchPolicy::WhenIdle => matches!(mode, Mode::Idle | Mode::Safe),
        }
    }
}

/// What one [`FlashService::poll`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PollReport {
    /// Requests answered.
    pub served: usize,
    /// A new table was handed to the controller.
    pub switched: bool,
    /// The controller refused the committed table (it keeps its old one; telemetry reports
    /// `faults::TABLE_REFUSED`).
    pub refused: Option<TableError>,
}

/// The target's flash subsystem: store, transports, switch rule. Self-contained; the target
/// loop calls [`FlashService::poll`] once per tick.
#[derive(Debug)]
pub struct FlashService<const N: usize> {
    store: SlotStore<FileFlash, Vec<u8>, N>,
    iox: Option<IoxFlashServer>,
    serial: Option<SerialFlashServer>,
    pending: bool,
    policy: SwitchPolicy,
    switches: u32,
}

impl<const N: usize> FlashService<N> {
    /// Opens (or creates, erased) the image at `path` with the target geometry and boots the
    /// store for a target running `model` (every table is checked against it).
    pub fn open(path: &Path, model: &Model<f32, N>) -> Result<Self, LinkError> {
        Self::open_with(
            FileFlash::open_or_create(path, target_geometry::<N>())?,
            model,
        )
    }

    /// Boots the store on a device.
    pub fn open_with(flash: FileFlash, model: &Model<f32, N>) -> Result<Self, LinkError> {
        let layout = Layout::new::<N>(flash.geometry()).map_err(LinkError::Store)?;
        let scratch = vec![0u8; layout.slot_capacity() as usize];
        let store = SlotStore::open(flash, scratch, model).map_err(LinkError::Store)?;
        Ok(FlashService {
            store,
            iox: None,
            serial: None,
            pending: false,
            policy: SwitchPolicy::default(),
            switches: 0,
        })
    }

    /// Serves the iceoryx2 port `eigenorbit/<instance>/flash` too.
    pub fn serve_iox(&mut self, instance: &str, config: &Config) -> Result<(), LinkError> {
        self.iox = Some(IoxFlashServer::new(instance, config)?);
        Ok(())
    }

    /// Serves a serial port too.
    pub fn serve_serial(&mut self, server: SerialFlashServer) {
        self.serial = Some(server);
    }

    /// Sets the switch rule.
    pub fn set_policy(&mut self, policy: SwitchPolicy) {
        self.policy = policy;
    }

    /// The table that boots (for the target's start-up), if any.
    pub fn boot_table(&mut self) -> Result<Option<OrbitTable<N>>, LinkError> {
        self.store.active_table().map_err(LinkError::Store)
    }

    /// The store (status, tests).
    pub fn store(&mut self) -> &mut SlotStore<FileFlash, Vec<u8>, N> {
        &mut self.store
    }

    /// Tables handed to the controller so far.
    pub fn switches(&self) -> u32 {
        self.switches
    }

    /// Serves one request in-process.
    pub fn handle(&mut self, req: &FlashRequest) -> FlashResponse {
        self.store.handle(req)
    }

    /// One tick's worth of flash work, between two control steps: answer waiting requests
    /// (at most 8 over iceoryx2, what arrived on the serial line), then apply the switch rule.
    pub fn poll(&mut self, ctl: &mut Controller<N>) -> Result<PollReport, LinkError> {
        let mut report = PollReport::default();
        let store = &mut self.store;
        if let Some(s) = &mut self.iox {
            report.served += s.serve(8, |r| store.handle(r))?;
        }
        if let Some(s) = &mut self.serial {
            let bad = || FlashResponse {
                code: UpdateError::BadFrame.code().0,
                ..FlashResponse::default()
            };
            report.served += s.serve(|r| store.handle(r), bad)?;
        }
        if self.store.take_committed() {
            self.pending = true;
        }
        if self.pending && self.policy.allows(ctl.mode()) {
            self.pending = false;
            if let Some(t) = self.store.active_table().map_err(LinkError::Store)? {
                // A running controller re-acquires on the new table (Reason::TableSwitched);
                // one it cannot fly is refused and the old table kept.
                match ctl.try_load_table(t) {
                    Ok(()) => {
                        self.switches += 1;
                        report.switched = true;
                    }
                    Err(e) => report.refused = Some(e),
                }
            }
        }
        Ok(report)
    }
}

/// Serves the protocol against a store in this process (the `file:` transport).
#[derive(Debug)]
pub struct LocalLink<'a, const N: usize>(pub &'a mut SlotStore<FileFlash, Vec<u8>, N>);

impl<const N: usize> FlashLink for LocalLink<'_, N> {
    fn request(&mut self, req: &FlashRequest) -> Result<FlashResponse, LinkError> {
        Ok(self.0.handle(req))
    }
}

/// What a `file:` target holds, judged from its bytes before the store opens it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ImageContent {
    /// No file yet: flashing creates an erased image.
    Missing,
    /// An image of this tool for tables of this many links (erased, or with a journal).
    Image(u8),
    /// Something else: its size is no image size, or its journal is neither erased nor holds a
    /// state record. The text says which.
    Foreign(String),
}

/// Reads what `path` holds ([`ImageContent`]). An image's journal (pages 0 and 1) is written
/// in order, record after record, so each page is some written record slots and then erased
/// ones; a power cut can leave its last record torn. A file whose journal has no valid record
/// and more than one written slot in a page is not an image (64 KiB of random bytes are: every
/// slot written, none valid), and neither is one of another size.
pub fn image_content(path: &Path) -> std::io::Result<ImageContent> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(ImageContent::Missing),
        Err(e) => return Err(e),
    };
    let Some(n) = links_of_size(bytes.len() as u64) else {
        return Ok(ImageContent::Foreign(format!(
            "its size, {} bytes, is that of no flash image of this tool ({} bytes for 2 links, {} for 3)",
            bytes.len(),
            target_geometry::<2>().capacity(),
            target_geometry::<3>().capacity()
        )));
    };
    let layout = match n {
        2 => eigenorbit_firmware::flash::Layout::new::<2>(target_geometry::<2>()),
        _ => eigenorbit_firmware::flash::Layout::new::<3>(target_geometry::<3>()),
    }
    .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
    let stride = layout.record_stride as usize;
    let mut valid = 0usize;
    let mut crowded = false;
    for p in 0..2u32 {
        let mut written = 0usize;
        for i in 0..layout.records_per_page() {
            let at = layout.record_addr(p, i) as usize;
            let slot = &bytes[at..at + stride];
            if slot.iter().all(|&b| b == 0xFF) {
                continue;
            }
            written += 1;
            valid +=
                usize::from(eigenorbit_firmware::flash::StateRecord::from_bytes(slot).is_some());
        }
        crowded |= written > 1;
    }
    if valid == 0 && crowded {
        return Ok(ImageContent::Foreign(
            "its journal is neither erased nor holds a state record (unknown content)".into(),
        ));
    }
    Ok(ImageContent::Image(n))
}

fn links_of_size(len: u64) -> Option<u8> {
    [2u8, 3].into_iter().find(|&n| {
        let g = if n == 2 {
            target_geometry::<2>()
        } else {
            target_geometry::<3>()
        };
        u64::from(g.capacity()) == len
    })
}

/// Links of the store a `file:` image was made for, from its size (`None`: missing, or not
/// an image of this tool).
pub fn image_links(path: &Path) -> Option<u8> {
    links_of_size(std::fs::metadata(path).ok()?.len())
}
