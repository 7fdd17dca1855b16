//! The model-file loader (`sim::model_file::parse`) on arbitrary text: it parses or yields a
//! typed error; a parsed model has finite parameters, and its energy, dynamics and fingerprint
//! can be evaluated without a panic.
#![no_main]

use eigenorbit_sim::model_file::{AnyModel, parse};
use eigenorbit_sim::with_model;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(any) = parse(text, "fuzz") else {
        return;
    };
    let _: &AnyModel = &any;
    with_model!(&any, m => {
        assert!(m.gravity().is_finite() && m.gravity() > 0.0);
        for l in m.links() {
            assert!(l.mass.is_finite() && l.length.is_finite());
        }
        let _ = m.fingerprint();
        let q = nalgebra::SVector::from_element(0.3);
        let qd = nalgebra::SVector::from_element(-0.2);
        let _ = m.energy(&q, &qd);
        let _ = m.forward_dynamics(&q, &qd, &nalgebra::SVector::zeros());
        let _ = m.cast::<f32>();
    });
});
