//! `file:` targets that are not flash images: random bytes, other sizes. They are named as such
//! (never shown as two empty slots) and never overwritten without `--force`, while every image
//! an interrupted flash can leave (power cut after any operation, torn or not) is still taken
//! for an image.

use std::path::Path;

use eigenorbit_firmware::flash::{FlashError, SlotStore, UpdateError, update_requests};
use eigenorbit_firmware::model::point_mass_preset;
use eigenorbit_host::eval::brake_orbit_table;
use eigenorbit_host::flash_client::{ImageContent, image_content};
use eigenorbit_sim::flash_image::{Faults, FileFlash};
use eigenorbit_sim::flash_service::target_geometry;

const EXE: &str = env!("CARGO_BIN_EXE_eigenorbit");

fn eigenorbit(args: &[&str]) -> (Option<i32>, String) {
    let o = std::process::Command::new(EXE).args(args).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Deterministic noise (xorshift64*), so the test does not depend on /dev/urandom.
fn noise(n: usize, mut x: u64) -> Vec<u8> {
    (0..n)
        .map(|_| {
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            (x.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 56) as u8
        })
        .collect()
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("eo-foreign-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn table_file(dir: &Path) -> std::path::PathBuf {
    let t = brake_orbit_table(&point_mass_preset(), 1, 2.0, 64).unwrap();
    let p = dir.join("t.eorb");
    eigenorbit_host::table_file::write_table(&p, &t).unwrap();
    p
}

#[test]
fn random_bytes_are_no_image_and_are_not_overwritten_without_force() {
    let dir = scratch("random");
    let t = table_file(&dir);
    let img = dir.join("random.img");
    let bytes = noise(target_geometry::<2>().capacity() as usize, 7);
    std::fs::write(&img, &bytes).unwrap();
    assert!(matches!(image_content(&img), Ok(ImageContent::Foreign(_))));
    let target = format!("file:{}", img.display());
    let (code, err) = eigenorbit(&["flash", "--status", "--target", &target]);
    assert_eq!(code, Some(1));
    assert!(err.contains("not a flash image of this tool"), "{err}");
    let (code, err) = eigenorbit(&["flash", t.to_str().unwrap(), "--target", &target]);
    assert_eq!(code, Some(1));
    assert!(err.contains("--force replaces it"), "{err}");
    assert_eq!(std::fs::read(&img).unwrap(), bytes, "the file was changed");
    let (code, err) = eigenorbit(&["flash", t.to_str().unwrap(), "--target", &target, "--force"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(image_content(&img).unwrap(), ImageContent::Image(2));
    let (code, err) = eigenorbit(&["flash", "--status", "--target", &target]);
    assert_eq!(code, Some(0), "{err}");
    // Another size is no image either; a missing file is created by a flash only.
    let odd = dir.join("odd.img");
    std::fs::write(&odd, noise(1000, 3)).unwrap();
    assert!(
        matches!(image_content(&odd), Ok(ImageContent::Foreign(w)) if w.contains("1000 bytes"))
    );
    let missing = dir.join("missing.img");
    assert_eq!(image_content(&missing).unwrap(), ImageContent::Missing);
    let (code, _) = eigenorbit(&[
        "flash",
        "--status",
        "--target",
        &format!("file:{}", missing.display()),
    ]);
    assert_eq!(code, Some(1));
    assert!(!missing.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every image a cut first or second flash leaves (power lost after operation k, torn or not)
/// is an image to `image_content`, so `flash --status` and a retry work on it.
#[test]
fn every_interrupted_flash_leaves_an_image() {
    let dir = scratch("cut");
    let t = std::fs::read(table_file(&dir)).unwrap();
    let fp = point_mass_preset::<f64>().fingerprint();
    let model = point_mass_preset::<f32>();
    let g = target_geometry::<2>();
    let update = |s: &mut SlotStore<FileFlash, Vec<u8>, 2>| -> Result<(), UpdateError> {
        for req in update_requests(&t, fp, 1) {
            s.handle(&req).result()?;
        }
        Ok(())
    };
    let mut tried = 0;
    for prior in [0usize, 1] {
        let base = dir.join(format!("base{prior}.img"));
        {
            let f = FileFlash::open_or_create(&base, g).unwrap();
            let mut s = SlotStore::<_, _, 2>::open(f, vec![0; 32 * 1024], &model).unwrap();
            for _ in 0..prior {
                update(&mut s).unwrap();
            }
        }
        let img = dir.join("run.img");
        std::fs::copy(&base, &img).unwrap();
        let ops = {
            let mut s = SlotStore::<_, _, 2>::open(
                FileFlash::open(&img, g).unwrap(),
                vec![0; 32 * 1024],
                &model,
            )
            .unwrap();
            s.flash_mut().set_faults(Faults::default());
            update(&mut s).unwrap();
            s.flash().ops()
        };
        for k in 0..ops {
            for torn in [false, true] {
                std::fs::copy(&base, &img).unwrap();
                let mut s = SlotStore::<_, _, 2>::open(
                    FileFlash::open(&img, g).unwrap(),
                    vec![0; 32 * 1024],
                    &model,
                )
                .unwrap();
                s.flash_mut().set_faults(Faults {
                    power_loss_after: Some(k),
                    torn,
                    seed: k,
                    ..Faults::default()
                });
                assert_eq!(
                    update(&mut s),
                    Err(UpdateError::Flash(FlashError::PowerLost))
                );
                drop(s);
                assert_eq!(
                    image_content(&img).unwrap(),
                    ImageContent::Image(2),
                    "prior {prior}, cut after op {k} of {ops}, torn {torn}"
                );
                tried += 1;
            }
        }
    }
    assert!(tried >= 20, "{tried}");
    std::fs::remove_dir_all(&dir).unwrap();
}
