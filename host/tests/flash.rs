//! `eigenorbit flash` end to end: `file:` images, `serial:` over a pseudo-terminal pair (same
//! bytes as `file:`), `sil:` to a running target loop (the controller switches tables and the
//! telemetry shows it), and the CLI's output and errors.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use eigenorbit_firmware::control::{Controller, ControllerConfig, Reason};
use eigenorbit_firmware::flash::{SlotState, SlotStore, UpdateError};
use eigenorbit_firmware::model::{Fingerprint, point_mass_preset};
use eigenorbit_firmware::wire::{Mode, SensorFrame, Telemetry};
use eigenorbit_host::flash_client::{
    FlashClientError, Image, flash_over, status_over, with_file_link,
};
use eigenorbit_sim::flash_image::FileFlash;
use eigenorbit_sim::flash_service::{
    FlashService, IoxFlashClient, SerialFlashServer, target_geometry,
};
use eigenorbit_sim::line_link::SerialFlashClient;
use eigenorbit_sim::model_file::AnyModel;
use eigenorbit_sim::transport::{Instance, cleanup};

fn fp() -> Fingerprint {
    point_mass_preset::<f64>().fingerprint()
}

/// A valid table told apart by its label: the energy in mJ of a physical orbit
/// (`firmware/tests/common/labelled.rs`; all valid tables of the model have one period).
fn table_bytes(label: f64, s: usize, fingerprint: Fingerprint) -> Vec<u8> {
    labelled::labelled_table(label, s, fingerprint)
}

#[path = "../../firmware/tests/common/labelled.rs"]
#[allow(dead_code)]
mod labelled;
/// The physical test orbits of the firmware's tests (one copy, shared by path).
#[path = "../../firmware/tests/common/physical.rs"]
#[allow(dead_code)]
mod physical;
use labelled::label_of;

fn pm() -> AnyModel {
    AnyModel::N2(point_mass_preset())
}

fn image(label: f64, s: usize) -> Image {
    Image::from_bytes(table_bytes(label, s, fp()), Path::new("test.eorb")).unwrap()
}

struct Dir(PathBuf);
impl Dir {
    fn new(name: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("eo-hostflash-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
    fn file(&self, n: &str) -> PathBuf {
        self.0.join(n)
    }
}
impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn file_target_writes_the_inactive_slot_and_reports_both() {
    let dir = Dir::new("file");
    let img = dir.file("t.img");
    let (a, b) = (image(2.0, 64), image(1.5, 300));
    let r = with_file_link(&img, &pm(), |l| flash_over(l, &a, false, |_, _| {})).unwrap();
    assert_eq!(r.active_slot(), Some(0));
    let mut seen = Vec::new();
    let r = with_file_link(&img, &pm(), |l| {
        flash_over(l, &b, false, |s, t| seen.push((s, t)))
    })
    .unwrap();
    assert_eq!(r.active_slot(), Some(1));
    assert_eq!(
        seen.last(),
        Some(&(b.bytes.len(), b.bytes.len())),
        "progress reaches the end"
    );
    assert!(
        seen.windows(2).all(|w| w[0].0 < w[1].0),
        "progress increases"
    );
    // The image holds exactly the tables, where docs/flash.md says.
    let bytes = std::fs::read(&img).unwrap();
    assert_eq!(bytes.len(), target_geometry::<2>().capacity() as usize);
    let layout = eigenorbit_firmware::flash::Layout::new::<2>(target_geometry::<2>()).unwrap();
    let (sa, sb) = (layout.slot_addr(0) as usize, layout.slot_addr(1) as usize);
    assert_eq!(&bytes[sa..sa + a.bytes.len()], &a.bytes[..]);
    assert_eq!(&bytes[sb..sb + b.bytes.len()], &b.bytes[..]);
    let st = with_file_link(&img, &pm(), status_over).unwrap();
    assert_eq!(st.slots[0].slot_state(), SlotState::Valid);
    assert_eq!(label_of(st.slots[1].energy), 1.5);
    // A table for another model is refused at begin and nothing changes.
    let other = Image::from_bytes(table_bytes(1.0, 64, Fingerprint(7)), Path::new("x")).unwrap();
    let e = with_file_link(&img, &pm(), |l| flash_over(l, &other, false, |_, _| {})).unwrap_err();
    assert!(
        matches!(&e, FlashClientError::Rejected { step, error: UpdateError::WrongModel { .. } } if step == "begin"),
        "{e}"
    );
    assert_eq!(std::fs::read(&img).unwrap(), bytes);
}

#[test]
fn serial_over_a_pty_flashes_the_same_bytes_as_file() {
    let dir = Dir::new("serial");
    let (a, b) = (image(2.0, 64), image(1.5, 300));
    let file_img = dir.file("file.img");
    for t in [&a, &b] {
        with_file_link(&file_img, &pm(), |l| flash_over(l, t, false, |_, _| {})).unwrap();
    }

    let serial_img = dir.file("serial.img");
    let (mut server, slave_path, _slave) = SerialFlashServer::pty().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let path2 = serial_img.clone();
    let target = std::thread::spawn(move || {
        let flash = FileFlash::open_or_create(&path2, target_geometry::<2>()).unwrap();
        let mut store: SlotStore<FileFlash, Vec<u8>, 2> =
            SlotStore::open(flash, vec![0; 32 * 1024], &point_mass_preset()).unwrap();
        let mut served = 0;
        while !stop2.load(Ordering::Relaxed) {
            served += server.serve(|r| store.handle(r), Default::default).unwrap();
            std::thread::sleep(Duration::from_micros(200));
        }
        served
    });
    let mut client = SerialFlashClient::open(&slave_path, Duration::from_secs(5)).unwrap();
    for t in [&a, &b] {
        let r = flash_over(&mut client, t, false, |_, _| {}).unwrap();
        assert_eq!(r.slots[r.active_slot().unwrap()].crc, t.crc);
    }
    stop.store(true, Ordering::Relaxed);
    let served = target.join().unwrap();
    let requests = 2 * 3 + a.bytes.len().div_ceil(512) + b.bytes.len().div_ceil(512);
    assert_eq!(served, requests, "every request answered once");
    assert_eq!(
        std::fs::read(&serial_img).unwrap(),
        std::fs::read(&file_img).unwrap()
    );
}

/// The instance's iceoryx2 configuration (its own prefix), as the sim's processes use: a node
/// made with the default configuration leaves iceoryx2's global `iox2_…global_mgmt` segment in
/// /dev/shm for good (it did, one per suite run, until these tests used this).
fn instance_config(instance: &str) -> iceoryx2::prelude::Config {
    Instance::new(instance).unwrap().config().unwrap()
}

/// A minimal stand-in for the virtual target's loop: flash service polled between control steps
/// of a controller fed synthetic sensor frames; the last telemetry is shared.
fn run_target(
    instance: String,
    img: PathBuf,
    stop: Arc<AtomicBool>,
    tel: Arc<Mutex<Option<Telemetry>>>,
) -> std::thread::JoinHandle<u32> {
    std::thread::spawn(move || {
        let mut svc = FlashService::<2>::open(&img, &point_mass_preset()).unwrap();
        svc.serve_iox(&instance, &instance_config(&instance))
            .unwrap();
        let mut ctl = Controller::new(point_mass_preset::<f32>(), ControllerConfig::default());
        if let Some(t) = svc.boot_table().unwrap() {
            ctl.load_table(t);
            ctl.start();
        }
        let mut tick = 0u64;
        while !stop.load(Ordering::Relaxed) {
            svc.poll(&mut ctl).unwrap();
            let frame = SensorFrame {
                tick,
                time_ns: tick * 1_000_000,
                counts_per_rev: 4096,
                n_links: 2,
                ..SensorFrame::default()
            };
            let (_, t) = ctl.step(&frame);
            *tel.lock().unwrap() = Some(t);
            tick += 1;
            std::thread::sleep(Duration::from_millis(1));
        }
        svc.switches()
    })
}

fn wait_for(
    tel: &Mutex<Option<Telemetry>>,
    what: &str,
    f: impl Fn(&Telemetry) -> bool,
) -> Telemetry {
    let t0 = Instant::now();
    loop {
        if let Some(t) = *tel.lock().unwrap()
            && f(&t)
        {
            return t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "target never showed {what}"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn sil_round_trip_switches_the_running_controller_to_the_new_table() {
    let dir = Dir::new("sil");
    let img = dir.file("target.img");
    let (a, b) = (image(2.0, 64), image(1.25, 400));
    // The target boots with table A.
    with_file_link(&img, &pm(), |l| flash_over(l, &a, false, |_, _| {})).unwrap();
    let instance = format!("flashtest{}", std::process::id());
    let stop = Arc::new(AtomicBool::new(false));
    let tel = Arc::new(Mutex::new(None));
    let h = run_target(instance.clone(), img.clone(), stop.clone(), tel.clone());
    let t = wait_for(&tel, "table A", |t| {
        label_of(f64::from(t.energy_target)) == 2.0
    });
    assert_eq!(t.table_fingerprint, fp().0);
    assert_eq!(Mode::from_u32(t.mode), Some(Mode::Acquire));

    let mut link = IoxFlashClient::connect(
        &instance,
        &instance_config(&instance),
        Duration::from_secs(10),
    )
    .unwrap();
    let st = status_over(&mut link).unwrap();
    assert_eq!(st.active_slot(), Some(0));
    let r = flash_over(&mut link, &b, false, |_, _| {}).unwrap();
    assert_eq!(r.active_slot(), Some(1));
    let t = wait_for(&tel, "table B", |t| {
        label_of(f64::from(t.energy_target)) == 1.25
    });
    assert_eq!(t.table_fingerprint, fp().0);
    assert_eq!(
        t.reason,
        Reason::TableSwitched as u32,
        "telemetry reports the switch"
    );
    assert_eq!(
        Mode::from_u32(t.mode),
        Some(Mode::Acquire),
        "re-acquiring on the new orbit"
    );
    // A bad table over sil: is refused with its reason and the controller keeps B.
    let mut bad = table_bytes(3.0, 64, fp());
    bad[30] ^= 1; // payload byte: the table's own CRC no longer matches
    let bad = Image {
        crc: eigenorbit_firmware::table::CRC.checksum(&bad),
        bytes: bad,
        ..b.clone()
    };
    let e = flash_over(&mut link, &bad, false, |_, _| {}).unwrap_err();
    assert!(
        matches!(&e, FlashClientError::Rejected { step, error: UpdateError::Table(eigenorbit_firmware::table::TableError::CrcMismatch { .. }) } if step == "commit"),
        "{e}"
    );
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(
        label_of(f64::from(tel.lock().unwrap().unwrap().energy_target)),
        1.25
    );
    stop.store(true, Ordering::Relaxed);
    assert_eq!(h.join().unwrap(), 1, "exactly one switch");
    drop(link);
    cleanup(&Instance::new(&instance).unwrap()).unwrap();
    // The switch survives a reboot.
    let mut svc = FlashService::<2>::open(&img, &point_mass_preset()).unwrap();
    assert_eq!(label_of(svc.boot_table().unwrap().unwrap().energy()), 1.25);
}

fn eigenorbit(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_eigenorbit"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn cli_flashes_a_file_image_and_shows_status() {
    let dir = Dir::new("cli");
    let eorb = dir.file("a.eorb");
    std::fs::write(&eorb, table_bytes(2.0, 64, fp())).unwrap();
    let target = format!("file:{}", dir.file("t.img").display());
    let (ok, out, err) = eigenorbit(&["flash", eorb.to_str().unwrap(), "--target", &target]);
    assert!(ok, "{err}");
    assert!(out.contains("into slot A; verified, active"), "{out}");
    let (ok, out, err) = eigenorbit(&["flash", "--status", "--target", &target]);
    assert!(ok, "{err}");
    assert!(out.contains("* slot A  valid   seq 1"), "{out}");
    assert!(out.contains("  slot B  empty"), "{out}");
    let (ok, out, _) = eigenorbit(&["flash", "--status", "--json", "--target", &target]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["active"], "A");
    assert_eq!(label_of(v["slots"]["A"]["energy"].as_f64().unwrap()), 2.0);

    // Clear errors.
    let (ok, _, err) = eigenorbit(&["flash", eorb.to_str().unwrap(), "--target", "usb:x"]);
    assert!(
        !ok && err.contains(
            "expected sil:<instance>, file:<image>, serial:<device> or qemu:<flash image>"
        ),
        "{err}"
    );
    let junk = dir.file("junk.eorb");
    std::fs::write(&junk, b"not a table at all").unwrap();
    let (ok, _, err) = eigenorbit(&["flash", junk.to_str().unwrap(), "--target", &target]);
    assert!(
        !ok && err.contains("is not a valid orbit table") && err.contains("magic"),
        "{err}"
    );
    let (ok, _, err) = eigenorbit(&[
        "flash",
        eorb.to_str().unwrap(),
        "--target",
        &target,
        "--model",
        "rods",
    ]);
    assert!(
        !ok && err.contains("target refused begin") && err.contains("the target runs model"),
        "{err}"
    );
    let nobody = format!("nobody-here-{}", std::process::id());
    let (ok, _, err) = eigenorbit(&[
        "flash",
        eorb.to_str().unwrap(),
        "--target",
        &format!("sil:{nobody}"),
    ]);
    assert!(
        !ok && err.contains(&format!("no target answers on eigenorbit/{nobody}/flash")),
        "{err}"
    );
    // Connecting to a missing instance leaves nothing of it in shared memory.
    let inst = eigenorbit_sim::transport::Instance::new(&nobody).unwrap();
    assert!(
        eigenorbit_sim::transport::shm_files(&inst).is_empty()
            && eigenorbit_sim::transport::root_files(&inst).is_empty(),
        "{:?} {:?}",
        eigenorbit_sim::transport::shm_files(&inst),
        eigenorbit_sim::transport::root_files(&inst)
    );
}

/// Timing of a largest (S = 1024) table over each transport; opt-in, prints, asserts nothing
/// about time: `EO_FLASH_BENCH=1 cargo test -p eigenorbit-host --test flash bench -- --nocapture`.
#[test]
fn bench_flash_transports() {
    if std::env::var_os("EO_FLASH_BENCH").is_none() {
        return;
    }
    let dir = Dir::new("bench");
    let big = image(1.25, 1024);
    let reps = 5;
    let t0 = Instant::now();
    for i in 0..reps {
        with_file_link(&dir.file(&format!("f{i}.img")), &pm(), |l| {
            flash_over(l, &big, false, |_, _| {})
        })
        .unwrap();
    }
    let file_ms = t0.elapsed().as_secs_f64() * 1e3 / reps as f64;

    let (mut server, slave_path, _slave) = SerialFlashServer::pty().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let path2 = dir.file("s.img");
    let target = std::thread::spawn(move || {
        let flash = FileFlash::open_or_create(&path2, target_geometry::<2>()).unwrap();
        let mut store: SlotStore<FileFlash, Vec<u8>, 2> =
            SlotStore::open(flash, vec![0; 32 * 1024], &point_mass_preset()).unwrap();
        while !stop2.load(Ordering::Relaxed) {
            server.serve(|r| store.handle(r), Default::default).unwrap();
            std::thread::sleep(Duration::from_micros(200));
        }
    });
    let mut client = SerialFlashClient::open(&slave_path, Duration::from_secs(5)).unwrap();
    let t0 = Instant::now();
    for _ in 0..reps {
        flash_over(&mut client, &big, false, |_, _| {}).unwrap();
    }
    let serial_ms = t0.elapsed().as_secs_f64() * 1e3 / reps as f64;
    stop.store(true, Ordering::Relaxed);
    target.join().unwrap();

    let img = dir.file("sil.img");
    let instance = format!("flashbench{}", std::process::id());
    let stop = Arc::new(AtomicBool::new(false));
    let tel = Arc::new(Mutex::new(None));
    let h = run_target(instance.clone(), img, stop.clone(), tel.clone());
    let mut link = IoxFlashClient::connect(
        &instance,
        &instance_config(&instance),
        Duration::from_secs(10),
    )
    .unwrap();
    let t0 = Instant::now();
    for _ in 0..reps {
        flash_over(&mut link, &big, false, |_, _| {}).unwrap();
    }
    let sil_ms = t0.elapsed().as_secs_f64() * 1e3 / reps as f64;
    stop.store(true, Ordering::Relaxed);
    h.join().unwrap();
    drop(link);
    cleanup(&Instance::new(&instance).unwrap()).unwrap();
    println!(
        "table {} bytes ({} chunks): file {file_ms:.1} ms, serial/pty {serial_ms:.1} ms, sil (1 kHz target loop) {sil_ms:.1} ms per flash",
        big.bytes.len(),
        big.bytes.len().div_ceil(512)
    );
}

/// The real virtual target process (`eigenorbit sim target --flash IMG`) serves `sil:` flashing
/// while it waits for a plant: the CLI flashes it and `--status` over `sil:` shows the new slot.
#[test]
fn cli_flashes_a_running_target_process_over_sil() {
    let dir = Dir::new("proc");
    let img = dir.file("target.img");
    let a = dir.file("a.eorb");
    let b = dir.file("b.eorb");
    std::fs::write(&a, table_bytes(2.0, 64, fp())).unwrap();
    std::fs::write(&b, table_bytes(1.25, 400, fp())).unwrap();
    let file_target = format!("file:{}", img.display());
    let (ok, _, err) = eigenorbit(&["flash", a.to_str().unwrap(), "--target", &file_target]);
    assert!(ok, "{err}");
    let inst = format!("flashproc{}", std::process::id());
    let mut target = Command::new(env!("CARGO_BIN_EXE_eigenorbit"))
        .args([
            "sim",
            "target",
            "--instance",
            &inst,
            "--max-idle-s",
            "60",
            "--flash",
        ])
        .arg(&img)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let sil = format!("sil:{inst}");
    // Wait until the target serves (the client waits for a server up to its timeout).
    let (ok, out, err) = eigenorbit(&["flash", b.to_str().unwrap(), "--target", &sil]);
    let (ok2, status, err2) = eigenorbit(&["flash", "--status", "--json", "--target", &sil]);
    let _ = target.kill();
    let _ = target.wait();
    let _ = cleanup(&Instance::new(&inst).unwrap());
    assert!(ok, "{err}");
    assert!(out.contains("into slot B; verified, active"), "{out}");
    assert!(ok2, "{err2}");
    let v: serde_json::Value = serde_json::from_str(&status).unwrap();
    assert_eq!(v["active"], "B");
    assert_eq!(label_of(v["slots"]["B"]["energy"].as_f64().unwrap()), 1.25);
    assert_eq!(label_of(v["slots"]["A"]["energy"].as_f64().unwrap()), 2.0);
    // The target wrote its image: after the process is gone, the image boots B.
    let mut svc = FlashService::<2>::open(&img, &point_mass_preset()).unwrap();
    assert_eq!(label_of(svc.boot_table().unwrap().unwrap().energy()), 1.25);
}
