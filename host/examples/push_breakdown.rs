//! Where the orbit controller's effort goes on a scenario with pushes: the mode trace, ρ and RMS
//! torque over the steady window, and the absolute work of each term of the law.
//!
//! `CARGO_PROFILE_DEV_OPT_LEVEL=2 cargo run -p eigenorbit-host --example push_breakdown`
//! (scenario from `SC`, default `pm-mode1-5J-impulses`; window `[A, B)` s, default [12, 29); the
//! dimensionless gains k_p, k_d, κ_E from `KP`, `KD`, `KE`; `PFT` = 0 turns the path projection
//! off in Track, `CO` = 0 coasting, `CB` the coast band, `AR` the adaptation rate).
//! The per-term figures use the plant's true velocity and the law re-evaluated at the
//! controller's estimate, so they are a breakdown, not the plant's books (ρ and RMS torque are).

use eigenorbit_firmware::control::{Controller, ControllerConfig, LawInput};
use eigenorbit_firmware::model::Vector;
use eigenorbit_host::eval::{Tables, scenario, scenario_plant};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let env = |k: &str, d: f32| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let s = scenario(&std::env::var("SC").unwrap_or_else(|_| "pm-mode1-5J-impulses".into()))?;
    let table = Tables::of(&s)?.first;
    let est = s.estimate_model()?;
    let d = ControllerConfig::default();
    let cfg = ControllerConfig {
        transverse_stiffness: env("KP", d.transverse_stiffness),
        transverse_damping: env("KD", d.transverse_damping),
        energy_gain: env("KE", d.energy_gain),
        path_free_transverse: env("PFT", f32::from(u8::from(d.path_free_transverse))) != 0.0,
        coast_above_energy: env("CO", f32::from(u8::from(d.coast_above_energy))) != 0.0,
        coast_band: env("CB", d.coast_band),
        adapt_rate: env("AR", d.adapt_rate),
        ..d
    };
    let mut c = Controller::new(est, cfg);
    c.load_table(table.clone());
    let mut plant = scenario_plant(&s, &table)?;
    c.start();
    let (a, b) = (f64::from(env("A", 12.0)), f64::from(env("B", 29.0)));
    let (ka, kb) = ((a * 1e3).round() as usize, (b * 1e3).round() as usize);
    let mut work = [0.0f64; 3];
    let mut sq = [0.0f64; 3]; // Σ ‖τ_term‖² // |τ_term · q̇| dt: friction, energy, transverse
    let (mut w0, mut d0, mut tau2) = (0.0, 0.0, 0.0);
    let mut last_mode = u32::MAX;
    for k in 0..=kb {
        let t = k as f64 * 1e-3;
        if k == ka {
            (w0, d0) = (
                plant.books().motor_work_abs,
                plant.books().friction_dissipation,
            );
        }
        if k == kb {
            let bk = plant.books();
            println!(
                "{}: steady [{a}, {b}) s: rho {:.4}  tau_rms {:.4} N·m",
                s.name,
                (bk.motor_work_abs - w0) / (bk.friction_dissipation - d0),
                (tau2 / (kb - ka) as f64).sqrt()
            );
            break;
        }
        let (cmd, tel) = c.step(&plant.sense(0));
        if tel.mode != last_mode {
            println!("t = {t:7.3} s  mode {}  reason {}", tel.mode, tel.reason);
            last_mode = tel.mode;
        }
        let tau = [f64::from(cmd.torque[0]), f64::from(cmd.torque[1])];
        let (qh, qdh) = c.estimate();
        let st = est.state_terms(&qh, &qdh);
        let input = LawInput {
            qd: qdh,
            mass: st.mass,
            bias: st.bias,
            energy: st.energy(&qdh),
            friction_nominal: est.friction_torque(&qdh),
        };
        let terms = c.law(&input, c.phase(), 1.0, c.blend());
        plant.step(&tau)?;
        if k >= ka {
            let qd = plant.qd();
            let p = |v: &Vector<f32, 2>| {
                (f64::from(v[0]) * qd[0] + f64::from(v[1]) * qd[1]).abs() * 1e-3
            };
            work[0] += p(&terms.friction);
            work[1] += p(&terms.energy);
            work[2] += p(&terms.transverse);
            tau2 += tau[0] * tau[0] + tau[1] * tau[1];
            for (acc, t) in sq
                .iter_mut()
                .zip([&terms.friction, &terms.energy, &terms.transverse])
            {
                *acc += f64::from(t.norm_squared());
            }
        }
    }
    println!(
        "|work| by term over the window: friction {:.3} J, energy {:.3} J, transverse {:.3} J",
        work[0], work[1], work[2]
    );
    let n = (kb - ka) as f64;
    println!(
        "RMS torque by term: friction {:.4} N·m, energy {:.4} N·m, transverse {:.4} N·m",
        (sq[0] / n).sqrt(),
        (sq[1] / n).sqrt(),
        (sq[2] / n).sqrt()
    );
    Ok(())
}
