//! A file-backed NOR flash image for the virtual target and `eigenorbit flash --target file:`,
//! with fault injection: power loss after the k-th program/erase, torn writes, bit flips on read.
//!
//! The file holds exactly the bytes the device would hold (no header): `0xFF` where erased. Every
//! program and erase is written through to the file before it returns, so the file after a
//! (simulated) power loss is the device state a real target would reboot from.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use eigenorbit_firmware::flash::{Flash, FlashError, Geometry, nor_erase, nor_program};

/// Why an image could not be opened.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    /// The file could not be created, opened or read.
    #[error("flash image {path}: {source}")]
    Io {
        /// The image file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file's size is not the device size.
    #[error("flash image {path} is {actual} bytes, the device is {expected} bytes")]
    WrongSize {
        /// The image file.
        path: PathBuf,
        /// File size, bytes.
        actual: u64,
        /// Device capacity, bytes.
        expected: u64,
    },
}

/// Faults to inject. Operations (program and erase calls) are counted from 1.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// Power is lost after this many operations completed: every later operation fails with
    /// [`FlashError::PowerLost`] (reads too) and changes nothing — except a torn one, below.
    pub power_loss_after: Option<u64>,
    /// The operation that the power loss interrupts is half done: a program writes a prefix of
    /// its bytes (the last of them only partly), an erase resets a prefix of the page to `0xFF`.
    pub torn: bool,
    /// Each read flips one bit of the returned data with this probability (the stored bytes stay
    /// intact: a transient bus/sense error).
    pub read_flip_probability: f64,
    /// Seed of the fault generator (torn lengths, flipped bits).
    pub seed: u64,
}

/// A NOR device whose contents live in a file.
#[derive(Debug)]
pub struct FileFlash {
    path: PathBuf,
    file: File,
    mem: Vec<u8>,
    geometry: Geometry,
    faults: Faults,
    ops: u64,
    reads: u64,
    flips: u64,
    rng: u64,
    powered: bool,
}

impl FileFlash {
    /// Opens an image, creating an erased one (all `0xFF`) if the file does not exist.
    pub fn open_or_create(path: &Path, geometry: Geometry) -> Result<Self, ImageError> {
        if !path.exists() {
            // Whole or not at all: a full disk must not leave a short image under the name.
            crate::files::write_atomically(path, &vec![0xFF; geometry.capacity() as usize])
                .map_err(|e| ImageError::Io {
                    path: path.to_owned(),
                    source: e.source,
                })?;
        }
        Self::open(path, geometry)
    }

    /// Opens an existing image, which must be exactly the device size.
    pub fn open(path: &Path, geometry: Geometry) -> Result<Self, ImageError> {
        let io = |source| ImageError::Io {
            path: path.to_owned(),
            source,
        };
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(io)?;
        let mut mem = Vec::new();
        file.read_to_end(&mut mem).map_err(io)?;
        if mem.len() as u64 != u64::from(geometry.capacity()) {
            return Err(ImageError::WrongSize {
                path: path.to_owned(),
                actual: mem.len() as u64,
                expected: geometry.capacity().into(),
            });
        }
        Ok(FileFlash {
            path: path.to_owned(),
            file,
            mem,
            geometry,
            faults: Faults::default(),
            ops: 0,
            reads: 0,
            flips: 0,
            rng: 0x9E37_79B9_7F4A_7C15,
            powered: true,
        })
    }

    /// Arms faults (and restarts the operation count).
    pub fn set_faults(&mut self, faults: Faults) {
        self.faults = faults;
        self.ops = 0;
        self.rng = faults.seed ^ 0x9E37_79B9_7F4A_7C15;
        self.powered = true;
    }

    /// Program and erase operations since open (or since [`FileFlash::set_faults`]).
    pub fn ops(&self) -> u64 {
        self.ops
    }
    /// Read calls so far.
    pub fn reads(&self) -> u64 {
        self.reads
    }
    /// Bits flipped on read so far.
    pub fn flips(&self) -> u64 {
        self.flips
    }
    /// False once a simulated power loss happened.
    pub fn powered(&self) -> bool {
        self.powered
    }
    /// The image contents.
    pub fn bytes(&self) -> &[u8] {
        &self.mem
    }
    /// The image file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flips one stored bit (a retention failure), written through to the file.
    pub fn corrupt_bit(&mut self, addr: u32, bit: u8) -> Result<(), FlashError> {
        self.geometry.check_read(addr, 1)?;
        self.mem[addr as usize] ^= 1 << (bit & 7);
        self.persist(addr as usize, 1)
    }

    fn next_rand(&mut self) -> u64 {
        // xorshift64*: deterministic, good enough to pick lengths and bits.
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn persist(&mut self, at: usize, len: usize) -> Result<(), FlashError> {
        self.file
            .seek(SeekFrom::Start(at as u64))
            .and_then(|_| self.file.write_all(&self.mem[at..at + len]))
            .map_err(|_| FlashError::Io)
    }

    /// Counts one operation; `Ok(true)` if it runs whole, `Ok(false)` if it is the torn one.
    fn begin_op(&mut self) -> Result<bool, FlashError> {
        if !self.powered {
            return Err(FlashError::PowerLost);
        }
        if let Some(k) = self.faults.power_loss_after
            && self.ops >= k
        {
            self.powered = false;
            return if self.faults.torn {
                Ok(false)
            } else {
                Err(FlashError::PowerLost)
            };
        }
        self.ops += 1;
        Ok(true)
    }
}

impl Flash for FileFlash {
    fn geometry(&self) -> Geometry {
        self.geometry
    }

    fn read(&mut self, addr: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        if !self.powered {
            return Err(FlashError::PowerLost);
        }
        self.geometry.check_read(addr, buf.len())?;
        self.reads += 1;
        let a = addr as usize;
        buf.copy_from_slice(&self.mem[a..a + buf.len()]);
        let p = self.faults.read_flip_probability;
        if p > 0.0 && !buf.is_empty() {
            let u = (self.next_rand() >> 11) as f64 / (1u64 << 53) as f64;
            if u < p {
                let bit = self.next_rand() % (buf.len() as u64 * 8);
                buf[(bit / 8) as usize] ^= 1 << (bit % 8);
                self.flips += 1;
            }
        }
        Ok(())
    }

    fn erase(&mut self, page: u32) -> Result<(), FlashError> {
        let whole = self.begin_op()?;
        let g = self.geometry;
        if whole {
            nor_erase(&mut self.mem, &g, page)?;
        } else {
            if page >= g.pages {
                return Err(FlashError::PowerLost);
            }
            let start = (page * g.page_size) as usize;
            let n = (self.next_rand() % u64::from(g.page_size)) as usize;
            self.mem[start..start + n].fill(0xFF);
            self.persist(start, n)?;
            return Err(FlashError::PowerLost);
        }
        self.persist((page * g.page_size) as usize, g.page_size as usize)
    }

    fn program(&mut self, addr: u32, data: &[u8]) -> Result<(), FlashError> {
        let whole = self.begin_op()?;
        let g = self.geometry;
        if whole {
            nor_program(&mut self.mem, &g, addr, data)?;
            return self.persist(addr as usize, data.len());
        }
        g.check_program(addr, data.len())
            .map_err(|_| FlashError::PowerLost)?;
        // Strictly partial: at least the last byte is not (fully) programmed.
        let n = (self.next_rand() % (data.len().max(1) as u64)) as usize;
        let a = addr as usize;
        for i in 0..n {
            self.mem[a + i] &= data[i];
        }
        if n < data.len() {
            // The cell being programmed when power went: some of its bits cleared.
            let partial = data[n] | (self.next_rand() as u8);
            self.mem[a + n] &= partial;
        }
        self.persist(a, (n + 1).min(data.len()))?;
        Err(FlashError::PowerLost)
    }
}
