//! Where the orbit controller's RMS torque beyond the friction of its path comes from, on one
//! scenario: the tracking law's terms (friction compensation, energy, transverse pull split into
//! stiffness and damping) recomputed each tracking tick from the controller's own estimate and
//! phase, and the same pull from the plant's true state at the same orbit point (the part of the
//! pull that is the estimate's noise is the difference). Printed as RMS figures over the judged
//! window, each as `RMS‖partial sum‖ − RMS‖τ_f‖` (the eval's "beyond the friction of the path").
//!
//! `target/release/examples/law_terms SCENARIO [WINDOW_FROM_S WINDOW_TO_S]`; `CFG` as in `trace`.

use eigenorbit_firmware::control::{Controller, LawInput};
use eigenorbit_firmware::model::{Matrix, Vector};
use eigenorbit_firmware::wire::Mode;
use eigenorbit_host::cli::eval::overlay_controller_config;
use eigenorbit_host::eval::{Tables, orbit_controller_config, scenario, scenario_plant};

type V = Vector<f32, 2>;

/// `τ − M t (tᵀτ)/(tᵀ M t)` (the firmware's `remove_path_component` with t = q̇*).
fn path_free(tau: V, m: &Matrix<f32, 2>, t: &V) -> V {
    let mt = m * t;
    let tmt = t.dot(&mt);
    if tmt <= 0.0 {
        return tau;
    }
    tau - mt * (t.dot(&tau) / tmt)
}

/// `(e_q⊥, e_q̇⊥)` of the deviation `(eq, ev)` from the flow `(fq, fv)` in the metric c².
fn perp(eq: V, ev: V, fq: V, fv: V, c2: f32) -> (V, V) {
    let ff = fq.dot(&fq) + c2 * fv.dot(&fv);
    let l = if ff > 0.0 {
        (eq.dot(&fq) + c2 * ev.dot(&fv)) / ff
    } else {
        0.0
    };
    (eq - fq * l, ev - fv * l)
}

#[derive(Default)]
struct Acc {
    n: f64,
    sums: Vec<f64>,
}

impl Acc {
    fn add(&mut self, norms2: &[f64]) {
        if self.sums.is_empty() {
            self.sums = vec![0.0; norms2.len()];
        }
        for (s, v) in self.sums.iter_mut().zip(norms2) {
            *s += v;
        }
        self.n += 1.0;
    }
    fn rms(&self, i: usize) -> f64 {
        (self.sums[i] / self.n).sqrt()
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut s = scenario(args.first().map_or("rods-torus01-nominal", String::as_str))?;
    // `COUNTS` overrides the encoder resolution (to see what quantisation costs).
    if let Some(c) = std::env::var("COUNTS").ok().and_then(|v| v.parse().ok()) {
        s.counts_per_rev = c;
    }
    let from: f64 = args.get(1).map_or(Ok(6.5), |v| v.parse())?;
    let to: f64 = args.get(2).map_or(Ok(26.5), |v| v.parse())?;
    let tables = Tables::of(&s)?;
    let table = &tables.first;
    let mut cfg = orbit_controller_config(&s);
    if let Ok(over) = std::env::var("CFG") {
        cfg = overlay_controller_config(cfg, &over).map_err(|e| format!("CFG: {e:#}"))?;
    }
    let model = s.estimate_model()?;
    let mut c = Controller::new(model, cfg);
    c.load_table(table.clone());
    let (kp, kd) = c.transverse_gains();
    let ke = c.energy_gain_on_table();
    let c2 = {
        let v = c.params().tracker().velocity_scale(table);
        v * v
    };
    println!(
        "{}: T {:.4} s, K_p {kp:.1} /s², K_d {kd:.2} /s, k_E {ke:.3e}, window {from}-{to} s",
        s.name,
        table.period()
    );
    let mut plant = scenario_plant(&s, table)?;
    c.start();
    let ticks = (s.duration_s * 1e3).round() as usize;
    let half = cfg.period_ns as f32 * 0.5e-9;
    let mut acc = Acc::default();
    let mut mismatch = 0.0f64;
    let mut eq_noise = [0.0f64; 2];
    let mut ev_noise = [0.0f64; 2];
    for _ in 0..ticks {
        let (cmd, _tel) = c.step(&plant.sense(0));
        let qd0 = plant.qd();
        let (q_true, qd_true) = (plant.q(), plant.qd());
        let ap = plant.step(&[f64::from(cmd.torque[0]), f64::from(cmd.torque[1])])?;
        let t = plant.time_ns() as f64 * 1e-9;
        if t < from || t >= to || c.mode() != Mode::Track || c.blend() > 0.0 {
            continue;
        }
        let Some(p) = c.phase().copied() else {
            continue;
        };
        let qd1 = plant.qd();
        let vmid = [0.5 * (qd0[0] + qd1[0]), 0.5 * (qd0[1] + qd1[1])];
        let f_true = plant
            .model()
            .friction_torque(&Vector::<f64, 2>::from_fn(|i, _| vmid[i]));
        let ft = V::from_fn(|i, _| f_true[i] as f32);
        let (qh, qdh) = c.estimate();
        let m = model.mass_matrix(&qh);
        let fric_nom = model.friction_torque(&(p.qd_ref + p.qdd_ref * half));
        let input = LawInput {
            qd: qdh,
            mass: m,
            bias: model.coriolis(&qh, &qdh) + model.gravity_torque(&qh),
            energy: model.energy(&qh, &qdh),
            friction_nominal: fric_nom,
        };
        let law = c.law(&input, Some(&p), 1.0, 0.0);
        let applied = V::new(ap.torque[0] as f32, ap.torque[1] as f32);
        mismatch = mismatch.max(f64::from((law.total() - applied).norm()));
        // The pull's two parts from the estimate, and the same at the true state.
        let (eq, ev) = perp(p.e_q, p.e_qd, p.qd_ref, p.qdd_ref, c2);
        let tp = path_free(-(m * (eq * kp)), &m, &p.qd_ref);
        let td = path_free(-(m * (ev * kd)), &m, &p.qd_ref);
        let dq = V::from_fn(|i, _| q_true[i] as f32 - qh[i]);
        let dv = V::from_fn(|i, _| qd_true[i] as f32 - qdh[i]);
        // Wrap the angle difference (the estimate is unwrapped like the encoder).
        let dq = dq.map(|x| x - core::f32::consts::TAU * (x / core::f32::consts::TAU).round());
        for i in 0..2 {
            eq_noise[i] += f64::from(dq[i] * dq[i]);
            ev_noise[i] += f64::from(dv[i] * dv[i]);
        }
        let (eq_t, ev_t) = perp(p.e_q + dq, p.e_qd + dv, p.qd_ref, p.qdd_ref, c2);
        let mt = model.mass_matrix(&(qh + dq));
        let tp_t = path_free(-(mt * (eq_t * kp)), &mt, &p.qd_ref);
        let td_t = path_free(-(mt * (ev_t * kd)), &mt, &p.qd_ref);
        let n2 = |v: V| f64::from(v.norm_squared());
        let f = law.friction;
        let e = law.energy;
        acc.add(&[
            n2(ft),
            n2(applied),
            n2(f),
            n2(f + e),
            n2(f + e + tp),
            n2(f + e + tp + td),
            n2(ft + e),
            n2(ft + tp),
            n2(ft + td),
            n2(ft + tp + td),
            n2(ft + tp_t + td_t),
            n2(ft + (tp - tp_t) + (td - td_t)),
            n2(f - ft),
            n2(e),
            n2(tp),
            n2(td),
            n2(tp_t),
            n2(td_t),
            n2(tp - tp_t),
            n2(td - td_t),
        ]);
    }
    let base = acc.rms(0);
    let n = acc.n;
    println!(
        "ticks {n}, law − applied at most {mismatch:.2e} N·m; estimate error RMS q̂ ({:.2e}, {:.2e}) rad, q̇̂ ({:.3}, {:.3}) rad/s",
        (eq_noise[0] / n).sqrt(),
        (eq_noise[1] / n).sqrt(),
        (ev_noise[0] / n).sqrt(),
        (ev_noise[1] / n).sqrt()
    );
    println!("RMS‖τ_f‖ (true, mid-tick) {base:.5} N·m");
    let rows = [
        (1, "applied τ"),
        (2, "friction compensation ŝτ̂_f(v*)"),
        (3, " + energy term"),
        (4, " + pull K_p"),
        (5, " + pull K_d (the law)"),
        (6, "τ_f + energy alone"),
        (7, "τ_f + K_p alone"),
        (8, "τ_f + K_d alone"),
        (9, "τ_f + pull"),
        (10, "τ_f + pull from the true state"),
        (11, "τ_f + pull's noise (estimate − true)"),
    ];
    for (i, name) in rows {
        println!("  {name:<40} beyond τ_f {:+.3e} N·m", acc.rms(i) - base);
    }
    println!(
        "RMS of the parts: ŝτ̂_f − τ_f {:.4}, energy {:.4}, K_p {:.4}, K_d {:.4}, K_p true {:.4}, K_d true {:.4}, K_p noise {:.4}, K_d noise {:.4} N·m",
        acc.rms(12),
        acc.rms(13),
        acc.rms(14),
        acc.rms(15),
        acc.rms(16),
        acc.rms(17),
        acc.rms(18),
        acc.rms(19)
    );
    Ok(())
}
