//! Where a control step's time goes (`Control::Profile`): each part of `Controller::step`
//! called many times on one state of the active table's orbit and timed on the SysTick clock,
//! the empty loop's cost subtracted. The parts are the firmware's public pieces, called the way
//! the step calls them; against the whole step of a timing run the remainder is the mode
//! machine, the books and the telemetry.

use core::hint::black_box;

use eigenorbit_firmware::control::Controller;
use eigenorbit_firmware::line::Profile;
use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::observer::ObserverState;
use eigenorbit_firmware::tracker::TrackerState;

use crate::hw::Clock;

/// Calls per part.
const CALLS: u32 = 1000;

/// Mean milli-counts per call of `f` over [`CALLS`] calls, less `overhead`.
fn time(clock: &Clock, overhead: u64, mut f: impl FnMut()) -> u32 {
    let t0 = clock.now();
    for _ in 0..CALLS {
        f();
    }
    let t = (clock.now() - t0) * 1000 / u64::from(CALLS);
    t.saturating_sub(overhead) as u32
}

/// Profiles the parts on sample 100 of the controller's table; `None` without a table.
pub fn profile<const N: usize>(clock: &Clock, ctrl: &Controller<N>, ipk: u32) -> Option<Profile> {
    let table = ctrl.table()?;
    let x = table.sample(100);
    let q = Vector::<f32, N>::from_fn(|i, _| x.q[i]);
    let qd = Vector::<f32, N>::from_fn(|i, _| x.qd[i]);
    let model = ctrl.model();
    let free: Model<f32, N> = model.frictionless();
    let dt = ctrl.config().period_ns as f32 * 1e-9;
    let overhead = u64::from(time(clock, 0, || {
        black_box(&q);
    }));
    let mut p = Profile {
        calls: CALLS,
        instructions_per_kilocount: ipk,
        ..Profile::default()
    };
    let obs = ctrl.params().observer();
    let mut os = ObserverState::<N>::new();
    let _ = obs.update_with_acceleration(&mut os, &free, &q, &Vector::zeros(), dt);
    p.observer = time(clock, overhead, || {
        let _ = black_box(obs.update_with_acceleration(
            &mut os,
            &free,
            black_box(&q),
            black_box(&Vector::zeros()),
            dt,
        ));
    });
    p.state_terms = time(clock, overhead, || {
        black_box(free.state_terms(black_box(&q), black_box(&qd)));
    });
    p.friction = time(clock, overhead, || {
        black_box(model.friction_torque(black_box(&qd)));
    });
    let tr = ctrl.params().tracker();
    let mut ts = TrackerState::default();
    tr.update(&mut ts, table, &q, &qd, 0.0);
    p.tracker_window = time(clock, overhead, || {
        black_box(tr.update(&mut ts, table, black_box(&q), black_box(&qd), 0.0));
    });
    p.tracker_global = time(clock, overhead, || {
        ts.reset();
        black_box(tr.update(&mut ts, table, black_box(&q), black_box(&qd), 0.0));
    });
    let terms = free.state_terms(&q, &qd);
    let fric = model.friction_torque(&qd);
    let energy = terms.energy(&qd);
    let phase = tr.update(&mut ts, table, &q, &qd, 0.0);
    p.law = time(clock, overhead, || {
        black_box(ctrl.law(
            black_box(&qd),
            &terms.mass,
            energy,
            &fric,
            Some(&phase),
            1.0,
            false,
        ));
    });
    p.acceleration = time(clock, overhead, || {
        black_box(terms.acceleration(black_box(&fric)));
    });
    Some(p)
}
