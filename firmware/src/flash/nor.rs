//! The NOR flash device as the store sees it: the [`Flash`] trait, its [`Geometry`] and
//! [`FlashError`], the NOR rules on a byte array ([`nor_program`], [`nor_erase`]) and
//! [`RamFlash`], a device in a borrowed RAM buffer.
//!
//! NOR flash erases a page to `0xFF` and programming only clears bits, at write-size aligned
//! addresses and lengths within one page. Every simulated device applies these rules through
//! the two helpers here, so a store bug shows up as an error instead of silently ANDed data.
//! This module knows nothing of tables, slots or the protocol.

use core::fmt;

/// Why a flash device operation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FlashError {
    /// The range is outside the device.
    OutOfBounds {
        /// Start address, bytes.
        addr: u32,
        /// Length, bytes.
        len: u32,
    },
    /// A program whose address or length is not a multiple of the write size, or that crosses a
    /// page boundary; or an erase of a page that does not exist.
    Misaligned {
        /// Start address, bytes.
        addr: u32,
        /// Length, bytes.
        len: u32,
    },
    /// A program would have to set a bit that is 0 (the cell was not erased).
    NotErased {
        /// First offending address.
        addr: u32,
    },
    /// The device lost power (simulated); nothing after this completes.
    PowerLost,
    /// The storage behind the device failed (for example, the image file).
    Io,
}

impl fmt::Display for FlashError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FlashError::OutOfBounds { addr, len } => {
                write!(f, "flash range {addr:#x}+{len} is outside the device")
            }
            FlashError::Misaligned { addr, len } => write!(
                f,
                "flash access {addr:#x}+{len} is not aligned to the write size or crosses a page"
            ),
            FlashError::NotErased { addr } => {
                write!(
                    f,
                    "program at {addr:#x} would set bits of a cell that is not erased"
                )
            }
            FlashError::PowerLost => write!(f, "flash lost power"),
            FlashError::Io => write!(f, "flash storage I/O failed"),
        }
    }
}

impl core::error::Error for FlashError {}

/// Size parameters of a NOR device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    /// Erase unit, bytes.
    pub page_size: u32,
    /// Program unit, bytes: programs start at and span multiples of it (the store needs a power
    /// of two no larger than a protocol chunk, 512 bytes).
    pub write_size: u32,
    /// Number of pages.
    pub pages: u32,
}

impl Geometry {
    /// Device size, bytes.
    pub fn capacity(&self) -> u32 {
        self.page_size.saturating_mul(self.pages)
    }

    /// Checks that a program of `len` bytes at `addr` is legal under NOR rules on this device
    /// (in bounds, write-size aligned, within one page).
    pub fn check_program(&self, addr: u32, len: usize) -> Result<(), FlashError> {
        let len32 = len as u32;
        let end = addr as u64 + len as u64;
        if end > self.capacity() as u64 {
            return Err(FlashError::OutOfBounds { addr, len: len32 });
        }
        let w = self.write_size.max(1);
        let page = self.page_size.max(1);
        if !addr.is_multiple_of(w)
            || !len32.is_multiple_of(w)
            || (len > 0 && addr / page != (end as u32 - 1) / page)
        {
            return Err(FlashError::Misaligned { addr, len: len32 });
        }
        Ok(())
    }

    /// Checks that a read of `len` bytes at `addr` is in bounds.
    pub fn check_read(&self, addr: u32, len: usize) -> Result<(), FlashError> {
        if addr as u64 + len as u64 > self.capacity() as u64 {
            return Err(FlashError::OutOfBounds {
                addr,
                len: len as u32,
            });
        }
        Ok(())
    }
}

/// A NOR flash device: erase a page to `0xFF`, program clears bits, read anything.
///
/// Implementations must refuse (with [`FlashError::NotErased`], changing nothing) a program that
/// would need to set a bit, so a store bug shows up as an error instead of silently ANDed data.
pub trait Flash {
    /// The device's page and write sizes.
    fn geometry(&self) -> Geometry;
    /// Reads `buf.len()` bytes at `addr`. `&mut` because a real driver (and the fault
    /// injector) has state.
    fn read(&mut self, addr: u32, buf: &mut [u8]) -> Result<(), FlashError>;
    /// Erases page `page` (all bytes to `0xFF`).
    fn erase(&mut self, page: u32) -> Result<(), FlashError>;
    /// Programs `data` at `addr` (see [`Geometry::check_program`]).
    fn program(&mut self, addr: u32, data: &[u8]) -> Result<(), FlashError>;
}

/// NOR program semantics on a byte array, shared by every simulated device: checks the
/// geometry, refuses to set bits, then writes.
pub fn nor_program(mem: &mut [u8], g: &Geometry, addr: u32, data: &[u8]) -> Result<(), FlashError> {
    g.check_program(addr, data.len())?;
    let a = addr as usize;
    let dst = mem
        .get_mut(a..a + data.len())
        .ok_or(FlashError::OutOfBounds {
            addr,
            len: data.len() as u32,
        })?;
    if let Some(i) = dst
        .iter()
        .zip(data)
        .position(|(&old, &new)| old & new != new)
    {
        return Err(FlashError::NotErased {
            addr: addr + i as u32,
        });
    }
    dst.copy_from_slice(data);
    Ok(())
}

/// NOR erase on a byte array.
pub fn nor_erase(mem: &mut [u8], g: &Geometry, page: u32) -> Result<(), FlashError> {
    if page >= g.pages {
        return Err(FlashError::Misaligned {
            addr: page.saturating_mul(g.page_size),
            len: g.page_size,
        });
    }
    let a = (page * g.page_size) as usize;
    mem.get_mut(a..a + g.page_size as usize)
        .ok_or(FlashError::OutOfBounds {
            addr: a as u32,
            len: g.page_size,
        })?
        .fill(0xFF);
    Ok(())
}

/// A flash device in a borrowed RAM buffer (tests, the no_std check, boards without a driver yet).
#[derive(Debug)]
pub struct RamFlash<'a> {
    mem: &'a mut [u8],
    geometry: Geometry,
}

impl<'a> RamFlash<'a> {
    /// A device over `mem`, which must be exactly `geometry.capacity()` bytes (else `None`).
    pub fn new(mem: &'a mut [u8], geometry: Geometry) -> Option<Self> {
        (mem.len() == geometry.capacity() as usize).then_some(RamFlash { mem, geometry })
    }
    /// The raw contents.
    pub fn bytes(&self) -> &[u8] {
        self.mem
    }
}

impl Flash for RamFlash<'_> {
    fn geometry(&self) -> Geometry {
        self.geometry
    }
    fn read(&mut self, addr: u32, buf: &mut [u8]) -> Result<(), FlashError> {
        self.geometry.check_read(addr, buf.len())?;
        let a = addr as usize;
        buf.copy_from_slice(&self.mem[a..a + buf.len()]);
        Ok(())
    }
    fn erase(&mut self, page: u32) -> Result<(), FlashError> {
        nor_erase(self.mem, &self.geometry, page)
    }
    fn program(&mut self, addr: u32, data: &[u8]) -> Result<(), FlashError> {
        nor_program(self.mem, &self.geometry, addr, data)
    }
}
