//! No two modules of a crate import each other, directly or around a circle: the layering each
//! crate's top doc describes is the one the sources have.

use std::path::Path;

use eigenorbit_tests::layering::{circles, graph, graph_of_dir};

/// The crates held to it, by source folder from the workspace root.
const CRATES: &[&str] = &[
    "firmware/src",
    "firmware/nostd-check/src",
    "host/orbits/src",
    "host/src",
    "sim/src",
    "tests/src",
];

#[test]
fn no_crate_has_an_import_circle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for krate in CRATES {
        let g = graph_of_dir(&root.join(krate)).unwrap_or_else(|e| panic!("{krate}: {e}"));
        assert!(
            g.len() > 1 || *krate != "firmware/src",
            "{krate}: modules not found"
        );
        let c = circles(&g);
        assert!(c.is_empty(), "{krate}: import circles {c:?}\ngraph: {g:#?}");
    }
}

#[test]
fn the_firmware_layers_are_the_documented_ones() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let g = graph_of_dir(&root.join("firmware/src")).unwrap();
    let refs = |m: &str| -> Vec<&str> { g[m].iter().map(String::as_str).collect() };
    assert_eq!(refs("wire"), Vec::<&str>::new(), "wire imports nothing");
    assert_eq!(refs("flash::nor"), Vec::<&str>::new());
    assert_eq!(refs("flash::protocol"), ["flash::nor", "model", "table"]);
    assert_eq!(
        refs("flash::store"),
        ["flash::nor", "flash::protocol", "model", "table"]
    );
    assert_eq!(
        refs("flash"),
        ["flash::nor", "flash::protocol", "flash::store"]
    );
    // The model sits on its scalar's sine and cosine only (the f32 kernel, `trig`), which
    // imports nothing.
    assert_eq!(refs("model"), ["trig"]);
    assert_eq!(refs("trig"), Vec::<&str>::new());
    // The serial line frames the loop's and the flash protocol's messages and the timing
    // histograms' chunks.
    assert_eq!(refs("line"), ["flash::protocol", "timing", "wire"]);
    assert_eq!(refs("timing"), Vec::<&str>::new());
}

/// The reader finds the circles it is meant to find (so the test above can fail).
#[test]
fn circles_are_found() {
    let g = graph([
        (
            "crate",
            "pub mod a;\npub mod b;\npub mod c;\npub use a::Thing;",
        ),
        ("a", "use crate::b::Item;\n// use crate::c::Commented;\n"),
        ("b", "use crate::{c, a::deep::Path};\n"),
        ("c", "fn f() { crate::model::x(); }\n"),
        ("d", "use super::a;\n    use super::*;\n"),
        ("e", "pub mod f;\npub use f::G;"),
        ("e::f", "use crate::e::H;\n"),
    ]);
    assert_eq!(
        g["a"].iter().collect::<Vec<_>>(),
        ["b"],
        "comments are skipped"
    );
    assert_eq!(g["b"].iter().collect::<Vec<_>>(), ["a", "c"]);
    assert_eq!(
        g["c"].iter().collect::<Vec<_>>(),
        ["crate"],
        "unknown module → root"
    );
    assert_eq!(g["d"].iter().collect::<Vec<_>>(), ["a"]);
    assert_eq!(g["crate"].iter().collect::<Vec<_>>(), ["a"]);
    assert_eq!(
        circles(&g),
        vec![
            vec!["a".to_string(), "b".into(), "c".into(), "crate".into()],
            vec!["e".to_string(), "e::f".into()],
        ]
    );
}
