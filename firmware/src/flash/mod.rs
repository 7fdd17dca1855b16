//! Flashing orbit tables: the NOR device, the update protocol, and the A/B store that serves it.
//! `docs/flash.md` is the spec.
//!
//! Three rooms, bottom to top, each importing only the ones below it:
//!
//! - [`nor`]: the [`Flash`] device trait, its [`Geometry`] and [`FlashError`], the NOR rules on a
//!   byte array and [`RamFlash`]. Knows nothing of tables.
//! - [`protocol`]: what travels between host and target: [`FlashRequest`] (op codes
//!   [`FlashOp`]), [`FlashResponse`] with a [`SlotInfo`] per slot, the error codes
//!   ([`UpdateError`]) and [`update_requests`], the request sequence of a clean update.
//! - [`store`]: the A/B slot store on a [`Flash`] device: the journal of [`StateRecord`]s, the
//!   boot rule and the updater ([`SlotStore::handle`] answers one request).
//!
//! The items a board or a client needs are re-exported here.

pub mod nor;
pub mod protocol;
pub mod store;

pub use nor::{Flash, FlashError, Geometry, RamFlash, nor_erase, nor_program};
pub use protocol::{
    FLASH_CHUNK, FlashCommand, FlashOp, FlashRequest, FlashResponse, NO_SLOT, SlotInfo, SlotState,
    UpdateError, update_requests,
};
pub use store::{
    ActiveLoad, Layout, Loaded, READ_ATTEMPTS, RECORD_LEN, RECORD_MAGIC, RECORD_VERSION, SlotStore,
    StateRecord,
};
