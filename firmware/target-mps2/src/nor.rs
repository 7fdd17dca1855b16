//! The board's NOR flash: a host file reached by semihosting, with NOR rules (erase a page to
//! `0xFF`, program only clears bits, refused otherwise). Every erase and program is written
//! through to the file before it returns, so killing the emulator is a power cut and the next
//! boot sees exactly what a real chip would hold. The file is the same image format as the
//! host's `file:` target (`docs/flash.md`: no header, the device's bytes).
//!
//! On a real MCU this region would be internal flash read through the bus; semihosting stands in
//! for it (`docs/architecture.md` §10: a host file survives emulator restarts).

use eigenorbit_firmware::flash::{Flash, FlashError, Geometry};

use crate::hw::{HostFile, MODE_CREATE, MODE_READ_WRITE};

/// Bytes compared per piece of a program (a stack buffer).
const PIECE: usize = 256;

/// One erased page, written by `erase`.
static ERASED: [u8; 4096] = [0xFF; 4096];

/// Why the image could not be opened.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NorError {
    /// The path is too long or the host refused the file.
    Open,
    /// The file exists with another size than the device.
    WrongSize(usize),
    /// Creating the erased image failed.
    Create,
    /// The geometry's page is larger than this driver's erase buffer.
    Geometry,
}

/// The NOR device in a host file.
#[derive(Debug)]
pub struct HostNor {
    file: HostFile,
    geometry: Geometry,
}

impl HostNor {
    /// Opens the image at `path` (created erased if missing).
    pub fn open(path: &str, geometry: Geometry) -> Result<HostNor, NorError> {
        if geometry.page_size as usize > ERASED.len() {
            return Err(NorError::Geometry);
        }
        let mut name = [0u8; 256];
        let p = path.as_bytes();
        if p.len() >= name.len() {
            return Err(NorError::Open);
        }
        name[..p.len()].copy_from_slice(p);
        let name = &name[..=p.len()];
        let cap = geometry.capacity() as usize;
        let file = match HostFile::open(name, MODE_READ_WRITE) {
            Some(f) => f,
            None => {
                let mut f = HostFile::open(name, MODE_CREATE).ok_or(NorError::Open)?;
                for page in 0..geometry.pages as usize {
                    let n = geometry.page_size as usize;
                    if !f.write_at(page * n, &ERASED[..n]) {
                        return Err(NorError::Create);
                    }
                }
                f
            }
        };
        match file.len() {
            Some(n) if n == cap => Ok(HostNor { file, geometry }),
            Some(n) => Err(NorError::WrongSize(n)),
            None => Err(NorError::Open),
        }
    }
}

impl Flash for HostNor {
    fn geometry(&self) -> Geometry {
        self.geometry
    }

    fn read(&mut self, addr: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        self.geometry.check_read(addr, buf.len())?;
        if buf.is_empty() || self.file.read_at(addr as usize, buf) {
            Ok(())
        } else {
            Err(FlashError::Io)
        }
    }

    fn erase(&mut self, page: u32) -> Result<(), FlashError> {
        let g = self.geometry;
        if page >= g.pages {
            return Err(FlashError::Misaligned {
                addr: page.saturating_mul(g.page_size),
                len: g.page_size,
            });
        }
        let n = g.page_size as usize;
        if self
            .file
            .write_at((page * g.page_size) as usize, &ERASED[..n])
        {
            Ok(())
        } else {
            Err(FlashError::Io)
        }
    }

    fn program(&mut self, addr: u32, data: &[u8]) -> Result<(), FlashError> {
        self.geometry.check_program(addr, data.len())?;
        // NOR rule first, over the whole range: nothing is written if any bit would be set.
        let mut old = [0u8; PIECE];
        for (i, piece) in data.chunks(PIECE).enumerate() {
            let at = addr + (i * PIECE) as u32;
            let cur = &mut old[..piece.len()];
            self.read(at, cur)?;
            if let Some(k) = cur.iter().zip(piece).position(|(&o, &n)| o & n != n) {
                return Err(FlashError::NotErased {
                    addr: at + k as u32,
                });
            }
        }
        if self.file.write_at(addr as usize, data) {
            Ok(())
        } else {
            Err(FlashError::Io)
        }
    }
}
