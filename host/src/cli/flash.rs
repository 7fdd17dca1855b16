//! `eigenorbit flash`: the arguments, a progress bar, and the result as text or JSON, over the
//! flash client ([`crate::flash_client`]).

use eigenorbit_sim::{out, outln};
use std::path::PathBuf;

use clap::Args;
use eigenorbit_firmware::flash::FlashResponse;
use eigenorbit_sim::flash_service::{FlashLink, target_geometry};

use crate::flash_client::{
    FlashClientError, Image, ImageContent, Target, abort_over, connect, flash_over, format_status,
    image_content, image_links, slot_name, status_json, status_over, with_file_link,
};
use crate::model_file;

/// Arguments of `eigenorbit flash`.
#[derive(Debug, Args)]
pub struct FlashArgs {
    /// The table to flash (`.eorb`); not needed with --status or --abort.
    #[arg(required_unless_present_any = ["status", "abort"])]
    pub file: Option<PathBuf>,
    /// sil:<instance> | file:<image> | serial:<device> | qemu:<flash image>
    #[arg(long, short)]
    pub target: Target,
    /// Show both slots instead of flashing.
    #[arg(long, conflicts_with = "abort")]
    pub status: bool,
    /// Abort an update left in progress on the target.
    #[arg(long)]
    pub abort: bool,
    /// Abort an update left in progress before flashing; for a `file:` target that holds
    /// something else than a flash image, replace it with a fresh (erased) image.
    #[arg(long)]
    pub force: bool,
    /// For file: targets, the model the target runs (file or preset), whose fingerprint tables
    /// must match. sil:, serial: and qemu: targets know their own model.
    #[arg(long, short, default_value = "point-mass")]
    pub model: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `eigenorbit flash`.
pub fn run(a: &FlashArgs) -> anyhow::Result<()> {
    let image = match &a.file {
        Some(p) if !a.status && !a.abort => Some(Image::read(p)?),
        _ => None,
    };
    let r = match &a.target {
        Target::File(path) => {
            let model = model_file::load(&a.model)?;
            // A file that is not an image is never read as one (it would show two empty slots)
            // nor overwritten without --force.
            match (image_content(path)?, &image) {
                (ImageContent::Foreign(_), Some(i)) if a.force => {
                    let capacity = match i.n_links {
                        2 => target_geometry::<2>().capacity(),
                        _ => target_geometry::<3>().capacity(),
                    };
                    eigenorbit_sim::files::write_atomically(path, &vec![0xFF; capacity as usize])
                        .map_err(|e| anyhow::anyhow!("--force: {e}"))?;
                }
                (ImageContent::Foreign(why), Some(_)) => anyhow::bail!(
                    "{} is not a flash image of this tool: {why}; --force replaces it with a fresh image",
                    path.display()
                ),
                (ImageContent::Foreign(why), None) => anyhow::bail!(
                    "{} is not a flash image of this tool: {why}",
                    path.display()
                ),
                (ImageContent::Missing, None) => anyhow::bail!(
                    "{} does not exist (flashing a table creates it)",
                    path.display()
                ),
                _ => {}
            }
            let n = match &image {
                Some(i) => i.n_links,
                None => image_links(path).ok_or_else(|| {
                    anyhow::anyhow!(
                        "{} is not a flash image of this tool (missing, or of unknown size)",
                        path.display()
                    )
                })?,
            };
            if usize::from(n) != model.n_links() {
                anyhow::bail!(
                    "the table has {n} links but model `{}` has {}",
                    a.model,
                    model.n_links()
                );
            }
            with_file_link(path, &model, |l| act(a, l, image.as_ref()))?
        }
        t => act(a, connect(t)?.as_mut(), image.as_ref())?,
    };
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&status_json(&r))?)?;
    } else {
        if let Some(i) = &image {
            let s = r.active_slot().map_or("?", slot_name);
            outln!(
                "flashed {} bytes (crc {:08x}, T = {:.6} s) into slot {s}; verified, active",
                i.bytes.len(),
                i.crc,
                i.period
            )?;
        }
        out!("{}", format_status(&r))?;
    }
    Ok(())
}

fn act(
    a: &FlashArgs,
    link: &mut dyn FlashLink,
    image: Option<&Image>,
) -> Result<FlashResponse, FlashClientError> {
    if a.status {
        return status_over(link);
    }
    if a.abort {
        return abort_over(link);
    }
    let Some(image) = image else {
        return status_over(link);
    };
    let bar = indicatif::ProgressBar::new(image.bytes.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {bytes}/{total_bytes} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let r = flash_over(link, image, a.force, |sent, _| {
        bar.set_position(sent as u64)
    });
    bar.finish_and_clear();
    r
}
