//! The flash client: sends an orbit table to a target over `sil:`, `file:`, `serial:` or
//! `qemu:` (the emulated board, booted for the flash) with the flash protocol (docs/flash.md),
//! checks the result, and describes a target's slots.
//! `eigenorbit flash` ([`crate::cli::flash`]) and the demo use it.
//!
//! Every transport runs the same protocol against the same updater (`firmware::flash`): for
//! `file:` the updater runs here, on the image, so the image ends up byte for byte as a real
//! target's flash would.

use std::path::{Path, PathBuf};
use std::time::Duration;

use eigenorbit_firmware::flash::{
    FlashOp, FlashRequest, FlashResponse, Layout, SlotInfo, SlotState, SlotStore, UpdateError,
    update_requests,
};
use eigenorbit_firmware::model::{Fingerprint, Model, ModelError};
use eigenorbit_firmware::table::{self, Header, OrbitKind, OrbitTable, TableError};
use eigenorbit_sim::flash_image::FileFlash;
use eigenorbit_sim::flash_service::{
    FlashLink, IoxFlashClient, LinkError, LocalLink, target_geometry,
};
use eigenorbit_sim::line_link::SerialFlashClient;
use eigenorbit_sim::model_file::AnyModel;
use eigenorbit_sim::transport::Instance;

/// Where to flash.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Target {
    /// A running virtual target, by instance name.
    Sil(String),
    /// A flash image file (created erased if missing).
    File(PathBuf),
    /// A serial device.
    Serial(String),
    /// The emulated board booted on this flash file (`firmware/target-mps2` under QEMU), flashed
    /// over its UART and powered off again.
    Qemu(PathBuf),
}

impl std::str::FromStr for Target {
    type Err = FlashClientError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || FlashClientError::BadTarget(s.to_owned());
        let (scheme, rest) = s.split_once(':').ok_or_else(bad)?;
        if rest.is_empty() {
            return Err(bad());
        }
        match scheme {
            "sil" => Ok(Target::Sil(rest.to_owned())),
            "file" => Ok(Target::File(PathBuf::from(rest))),
            "serial" => Ok(Target::Serial(rest.to_owned())),
            "qemu" => Ok(Target::Qemu(PathBuf::from(rest))),
            _ => Err(bad()),
        }
    }
}

/// Why flashing failed. Each failure names its step.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FlashClientError {
    /// The `--target` argument is not `sil:NAME`, `file:PATH`, `serial:DEV` or `qemu:IMG`.
    #[error(
        "bad target `{0}`: expected sil:<instance>, file:<image>, serial:<device> or qemu:<flash image>"
    )]
    BadTarget(String),
    /// The emulated board could not be started.
    #[error(transparent)]
    Qemu(#[from] eigenorbit_sim::qemu::QemuError),
    /// The table file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// The table file is not a valid table (checked before anything is sent).
    #[error("{path} is not a valid orbit table: {error}")]
    NotATable {
        /// The file.
        path: PathBuf,
        /// Why.
        error: TableError,
    },
    /// Tables of this many links are not supported by the targets.
    #[error("tables with {0} links are not supported (2 or 3)")]
    UnsupportedLinks(u8),
    /// The transport failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The target refused a step.
    #[error("target refused {step}: {error}")]
    Rejected {
        /// begin / chunk at offset … / commit / abort.
        step: String,
        /// The target's reason.
        error: UpdateError,
    },
    /// After commit the target does not report the table as active.
    #[error("verification failed: {0}")]
    Verify(String),
    /// The target model does not convert to the target's `f32`.
    #[error("target model: {0}")]
    Model(ModelError),
}

/// Per-request answer timeout.
pub const TIMEOUT: Duration = Duration::from_secs(5);

/// A table read from disk and checked locally.
#[derive(Clone, Debug)]
pub struct Image {
    /// The file's bytes.
    pub bytes: Vec<u8>,
    /// Links N.
    pub n_links: u8,
    /// Model fingerprint of the table.
    pub fingerprint: Fingerprint,
    /// Period, s.
    pub period: f64,
    /// CRC-32 of the bytes.
    pub crc: u32,
}

impl Image {
    /// Reads and checks a table file.
    pub fn read(path: &Path) -> Result<Image, FlashClientError> {
        let bytes = std::fs::read(path).map_err(|source| FlashClientError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(bytes, path)
    }

    /// Checks table bytes (`path` only names them in errors).
    pub fn from_bytes(bytes: Vec<u8>, path: &Path) -> Result<Image, FlashClientError> {
        let err = |error| FlashClientError::NotATable {
            path: path.to_owned(),
            error,
        };
        let h = Header::parse(&bytes).map_err(err)?;
        let (fingerprint, period) = match h.n_links {
            2 => OrbitTable::<2>::from_bytes(&bytes).map(|t| (t.fingerprint(), t.period())),
            3 => OrbitTable::<3>::from_bytes(&bytes).map(|t| (t.fingerprint(), t.period())),
            n => return Err(FlashClientError::UnsupportedLinks(n)),
        }
        .map_err(err)?;
        let crc = table::CRC.checksum(&bytes);
        Ok(Image {
            n_links: h.n_links,
            bytes,
            fingerprint,
            period,
            crc,
        })
    }
}

fn check(step: impl Into<String>, r: FlashResponse) -> Result<FlashResponse, FlashClientError> {
    r.result().map_err(|error| FlashClientError::Rejected {
        step: step.into(),
        error,
    })?;
    Ok(r)
}

/// Flashes `image` over `link`: status, begin, chunks (reporting `progress(sent, total)`),
/// commit, then checks that the target reports exactly this image as the active slot.
/// With `force`, an update left in progress on the target is aborted first.
pub fn flash_over(
    link: &mut dyn FlashLink,
    image: &Image,
    force: bool,
    mut progress: impl FnMut(usize, usize),
) -> Result<FlashResponse, FlashClientError> {
    let st = check("status", link.request(&FlashRequest::status(0))?)?;
    if st.updating != 0 {
        if !force {
            return Err(FlashClientError::Rejected {
                step: "begin".into(),
                error: UpdateError::Busy {
                    received: st.received,
                    size: st.size,
                },
            });
        }
        check("abort", link.request(&FlashRequest::abort(0))?)?;
    }
    let total = image.bytes.len();
    let mut last = st;
    for req in update_requests(&image.bytes, image.fingerprint, 1) {
        let op = FlashOp::from_code(req.op);
        let chunk = op == Some(FlashOp::Chunk);
        let step = match op {
            Some(FlashOp::Begin) => "begin".to_string(),
            Some(FlashOp::Chunk) => format!("chunk at offset {}", req.offset),
            _ => "commit".to_string(),
        };
        let r = link.request(&req);
        let r = match r
            .map_err(FlashClientError::from)
            .and_then(|r| check(step, r))
        {
            Ok(r) => r,
            Err(e) => {
                // Leave the target clean for the next try; its active table is untouched anyway.
                if chunk {
                    let _ = link.request(&FlashRequest::abort(0));
                }
                return Err(e);
            }
        };
        if chunk {
            progress(req.offset as usize + req.len as usize, total);
        }
        last = r;
    }
    verify(&last, image)?;
    Ok(last)
}

/// The commit answer must show the image as the valid, active slot.
fn verify(r: &FlashResponse, image: &Image) -> Result<(), FlashClientError> {
    let Some(a) = r.active_slot() else {
        return Err(FlashClientError::Verify(
            "target reports no active slot".into(),
        ));
    };
    let s = &r.slots[a];
    if s.slot_state() != SlotState::Valid
        || s.crc != image.crc
        || s.len as usize != image.bytes.len()
        || s.fingerprint != image.fingerprint.0
    {
        return Err(FlashClientError::Verify(format!(
            "active slot {} holds {} bytes with CRC {:08x}, sent {} bytes with CRC {:08x}",
            slot_name(a),
            s.len,
            s.crc,
            image.bytes.len(),
            image.crc
        )));
    }
    Ok(())
}

/// "A" or "B".
pub fn slot_name(i: usize) -> &'static str {
    if i == 0 { "A" } else { "B" }
}

/// Opens a link to a `sil:` or `serial:` target.
pub fn connect(target: &Target) -> Result<Box<dyn FlashLink>, FlashClientError> {
    match target {
        Target::Sil(inst) => {
            // The SIL instance's own iceoryx2 config (its prefix), as the target uses.
            let instance = Instance::new(inst).map_err(|e| LinkError::Iox(e.to_string()))?;
            let cfg = instance
                .config()
                .map_err(|e| LinkError::Iox(e.to_string()))?;
            match IoxFlashClient::connect(inst, &cfg, TIMEOUT) {
                Ok(c) => Ok(Box::new(c)),
                Err(e) => {
                    // Our node is gone again; if nobody else of the instance runs (the usual
                    // case: a mistyped or finished instance), remove the per-prefix management
                    // segment iceoryx2 left in /dev/shm. Live nodes keep it (cleanup checks).
                    let _ = eigenorbit_sim::transport::cleanup(&instance);
                    Err(e.into())
                }
            }
        }
        Target::Serial(dev) => Ok(Box::new(SerialFlashClient::open(dev, TIMEOUT)?)),
        Target::Qemu(flash) => Ok(Box::new(eigenorbit_sim::qemu::QemuLink::start(
            flash, TIMEOUT,
        )?)),
        Target::File(_) => Err(FlashClientError::BadTarget(
            "file: targets are served in-process".into(),
        )),
    }
}

/// Runs `f` with a link to a `file:` image of a target running `model` (tables of its N links;
/// the image's store checks every table against it).
pub fn with_file_link<R>(
    path: &Path,
    model: &AnyModel,
    f: impl FnOnce(&mut dyn FlashLink) -> Result<R, FlashClientError>,
) -> Result<R, FlashClientError> {
    fn run<const N: usize, R>(
        path: &Path,
        model: &Model<f64, N>,
        f: impl FnOnce(&mut dyn FlashLink) -> Result<R, FlashClientError>,
    ) -> Result<R, FlashClientError> {
        let model: Model<f32, N> = model.cast().map_err(FlashClientError::Model)?;
        let g = target_geometry::<N>();
        let flash = FileFlash::open_or_create(path, g).map_err(LinkError::from)?;
        let layout = Layout::new::<N>(g).map_err(LinkError::Store)?;
        let mut store: SlotStore<FileFlash, Vec<u8>, N> =
            SlotStore::open(flash, vec![0; layout.slot_capacity() as usize], &model)
                .map_err(LinkError::Store)?;
        f(&mut LocalLink(&mut store))
    }
    match model {
        AnyModel::N2(m) => run::<2, R>(path, m, f),
        AnyModel::N3(m) => run::<3, R>(path, m, f),
    }
}

/// Asks for the status.
pub fn status_over(link: &mut dyn FlashLink) -> Result<FlashResponse, FlashClientError> {
    check("status", link.request(&FlashRequest::status(0))?)
}

/// Aborts an update in progress.
pub fn abort_over(link: &mut dyn FlashLink) -> Result<FlashResponse, FlashClientError> {
    check("abort", link.request(&FlashRequest::abort(0))?)
}

fn kind_name(k: u32) -> &'static str {
    u8::try_from(k)
        .ok()
        .and_then(OrbitKind::from_code)
        .map_or("unknown kind", OrbitKind::name)
}

/// One slot as text.
pub fn describe_slot(s: &SlotInfo) -> String {
    match s.slot_state() {
        SlotState::Empty => "empty".into(),
        SlotState::Writing => format!("being written ({} bytes announced)", s.len),
        SlotState::Invalid => {
            let why = UpdateError::from_code(s.reason, [0; 2])
                .map(|e| reason_name(&e))
                .unwrap_or_default();
            format!("invalid (seq {}, {why})", s.seq)
        }
        SlotState::Valid => format!(
            "valid   seq {}  {} bytes  crc {:08x}  {} orbit  T = {:.6} s  E = {:.6} J  S = {}  model {}",
            s.seq,
            s.len,
            s.crc,
            kind_name(s.kind),
            s.period,
            s.energy,
            s.samples,
            Fingerprint(s.fingerprint)
        ),
    }
}

/// The variant name of an error (details are not kept in a slot's reason code).
fn reason_name(e: &UpdateError) -> String {
    let d = format!("{e:?}");
    match e {
        UpdateError::Table(t) => {
            let t = format!("{t:?}");
            format!("table: {}", t.split([' ', '(', '{']).next().unwrap_or(""))
        }
        _ => d.split([' ', '(', '{']).next().unwrap_or("").to_string(),
    }
}

/// The status as text: both slots, which one boots, any update in progress.
pub fn format_status(r: &FlashResponse) -> String {
    let mut out = String::new();
    for (i, s) in r.slots.iter().enumerate() {
        let mark = if r.active_slot() == Some(i) { "*" } else { " " };
        out += &format!("{mark} slot {}  {}\n", slot_name(i), describe_slot(s));
    }
    match r.active_slot() {
        Some(a) => out += &format!("boots slot {}\n", slot_name(a)),
        None => out += "no valid table: the target stays idle\n",
    }
    if r.updating != 0 {
        out += &format!(
            "update in progress into slot {}: {} of {} bytes\n",
            slot_name(r.update_slot as usize),
            r.received,
            r.size
        );
    }
    out
}

/// The status as JSON.
pub fn status_json(r: &FlashResponse) -> serde_json::Value {
    let slot = |s: &SlotInfo| {
        serde_json::json!({
            "state": format!("{:?}", s.slot_state()).to_lowercase(),
            "seq": s.seq, "len": s.len, "crc": format!("{:08x}", s.crc),
            "kind": kind_name(s.kind), "period": s.period, "energy": s.energy,
            "samples": s.samples, "fingerprint": Fingerprint(s.fingerprint).to_string(),
            "reason": UpdateError::from_code(s.reason, [0; 2]).map(|e| reason_name(&e)),
        })
    };
    serde_json::json!({
        "active": r.active_slot().map(slot_name),
        "slots": { "A": slot(&r.slots[0]), "B": slot(&r.slots[1]) },
        "updating": r.updating != 0,
        "received": r.received,
        "size": r.size,
    })
}

pub use eigenorbit_sim::flash_service::{ImageContent, image_links};

/// What `path` holds ([`eigenorbit_sim::flash_image::image_content`]).
pub fn image_content(path: &Path) -> Result<ImageContent, FlashClientError> {
    eigenorbit_sim::flash_service::image_content(path).map_err(|source| FlashClientError::Read {
        path: path.to_owned(),
        source,
    })
}
