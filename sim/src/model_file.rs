//! Loading robot models: the TOML model file, the built-in presets, and [`AnyModel`], which
//! carries a model of any supported link count N to the generic solvers.
//!
//! The file format is in docs/architecture.md §3: `gravity`, then one `[[link]]` table per link from
//! the base outward. Unknown keys, missing required keys, non-finite or out-of-range values are
//! errors that name the field.

use std::path::Path;

use eigenorbit_firmware::model::{Link, Model, ModelError, point_mass_preset, rods_preset};
use serde::Deserialize;

/// Link counts the host tool supports (each is a monomorphised instance of the solvers).
pub const SUPPORTED_LINKS: &[usize] = &[2, 3];

/// Why a model could not be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelFileError {
    /// The file could not be read.
    #[error("cannot read model file {path}: {source}")]
    Io {
        /// Path given.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// TOML syntax error, unknown key, missing key or wrong type (the message names it).
    #[error("invalid model file {path}: {message}")]
    Parse {
        /// Path given.
        path: String,
        /// What the TOML parser said, with the offending key and position.
        message: String,
    },
    /// A parameter value is out of range.
    #[error("invalid model {path}: {source}")]
    Invalid {
        /// Path given.
        path: String,
        /// The offending parameter.
        source: ModelError,
    },
    /// A link count this tool is not built for.
    #[error("model {path} has {n} links; supported: {SUPPORTED_LINKS:?}")]
    UnsupportedLinks {
        /// Path given.
        path: String,
        /// Links in the file.
        n: usize,
    },
    /// A name that is neither a preset nor an existing file.
    #[error("no model file or preset named `{0}` (presets: point-mass, rods)")]
    NotFound(String),
}

/// A model file as written by users; every field is checked when converted into a [`Model`].
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelToml {
    gravity: f64,
    #[serde(rename = "link")]
    links: Vec<LinkToml>,
    /// Optional: speed scale of the smooth Coulomb friction, rad/s.
    coulomb_smoothing: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LinkToml {
    mass: f64,
    length: f64,
    com: f64,
    inertia: f64,
    #[serde(default)]
    viscous: f64,
    #[serde(default)]
    coulomb: f64,
    #[serde(default)]
    stribeck: f64,
    stribeck_velocity: Option<f64>,
    torque_limit: Option<f64>,
}

/// A validated model with its link count chosen at run time.
#[derive(Clone, Debug, PartialEq)]
pub enum AnyModel {
    /// A double pendulum.
    N2(Model<f64, 2>),
    /// A triple pendulum.
    N3(Model<f64, 3>),
}

/// Runs `$body` with `$m` bound to the concrete `Model<f64, N>` inside an [`AnyModel`].
#[macro_export]
macro_rules! with_model {
    ($any:expr, $m:ident => $body:expr) => {
        match $any {
            $crate::model_file::AnyModel::N2($m) => $body,
            $crate::model_file::AnyModel::N3($m) => $body,
        }
    };
}

impl AnyModel {
    /// Number of links.
    pub fn n_links(&self) -> usize {
        match self {
            AnyModel::N2(_) => 2,
            AnyModel::N3(_) => 3,
        }
    }
}

/// Loads a preset by name (`point-mass`, `rods`) or else a model file by path.
pub fn load(name_or_path: &str) -> Result<AnyModel, ModelFileError> {
    match name_or_path {
        "point-mass" => return Ok(AnyModel::N2(point_mass_preset())),
        "rods" => return Ok(AnyModel::N2(rods_preset())),
        _ => {}
    }
    let path = Path::new(name_or_path);
    if !path.exists() {
        return Err(ModelFileError::NotFound(name_or_path.to_string()));
    }
    let text = std::fs::read_to_string(path).map_err(|source| ModelFileError::Io {
        path: name_or_path.to_string(),
        source,
    })?;
    parse(&text, name_or_path)
}

/// Parses model-file text; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<AnyModel, ModelFileError> {
    let raw: ModelToml = toml::from_str(text).map_err(|e| ModelFileError::Parse {
        path: origin.to_string(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let invalid = |source| ModelFileError::Invalid {
        path: origin.to_string(),
        source,
    };
    let mut links = Vec::with_capacity(raw.links.len());
    for l in &raw.links {
        let mut link = Link::new(l.mass, l.length, l.com, l.inertia);
        link.viscous = l.viscous;
        link.coulomb = l.coulomb;
        link.stribeck = l.stribeck;
        if let Some(v) = l.stribeck_velocity {
            link.stribeck_velocity = v;
        }
        if let Some(t) = l.torque_limit {
            link.torque_limit = t;
        }
        links.push(link);
    }
    fn build<const N: usize>(
        g: f64,
        links: &[Link<f64>],
        smoothing: Option<f64>,
    ) -> Result<Model<f64, N>, ModelError> {
        let arr: [Link<f64>; N] = core::array::from_fn(|i| links[i]);
        let mut m = Model::new(g, arr)?;
        if let Some(v) = smoothing {
            if !(v.is_finite() && v > 0.0) {
                return Err(ModelError::NotPositive {
                    link: None,
                    field: "coulomb_smoothing",
                });
            }
            m.set_coulomb_smoothing(v);
        }
        Ok(m)
    }
    let s = raw.coulomb_smoothing;
    match links.len() {
        0 => Err(invalid(ModelError::Empty)),
        2 => Ok(AnyModel::N2(
            build(raw.gravity, &links, s).map_err(invalid)?,
        )),
        3 => Ok(AnyModel::N3(
            build(raw.gravity, &links, s).map_err(invalid)?,
        )),
        n => Err(ModelFileError::UnsupportedLinks {
            path: origin.to_string(),
            n,
        }),
    }
}

/// Writes a model back as model-file TOML (for `model show --toml` and round-trip tests).
pub fn to_toml<const N: usize>(m: &Model<f64, N>) -> String {
    let mut s = format!("gravity = {}\n", m.gravity());
    if m.coulomb_smoothing() != eigenorbit_firmware::model::DEFAULT_COULOMB_SMOOTHING {
        s += &format!("coulomb_smoothing = {}\n", m.coulomb_smoothing());
    }
    for l in m.links() {
        s += &format!(
            "\n[[link]]\nmass = {}\nlength = {}\ncom = {}\ninertia = {}\nviscous = {}\ncoulomb = {}\n",
            l.mass, l.length, l.com, l.inertia, l.viscous, l.coulomb
        );
        if l.stribeck != 0.0 {
            s += &format!(
                "stribeck = {}\nstribeck_velocity = {}\n",
                l.stribeck, l.stribeck_velocity
            );
        }
        if l.torque_limit.is_finite() {
            s += &format!("torque_limit = {}\n", l.torque_limit);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "gravity = 9.81\n[[link]]\nmass = 1.0\nlength = 1.0\ncom = 1.0\ninertia = 0.0\n\
                        [[link]]\nmass = 1.0\nlength = 1.0\ncom = 1.0\ninertia = 0.0\ntorque_limit = 5.0\n";

    fn err(text: &str) -> String {
        parse(text, "test.toml").unwrap_err().to_string()
    }

    #[test]
    fn good_file_equals_preset() {
        let m = parse(GOOD, "x").unwrap();
        let AnyModel::N2(m) = m else { panic!("N=2") };
        assert_eq!(m.fingerprint(), point_mass_preset::<f64>().fingerprint());
        assert_eq!(m.links()[1].torque_limit, 5.0);
        assert!(m.links()[0].torque_limit.is_infinite());
    }

    #[test]
    fn round_trip_through_toml() {
        for name in ["point-mass", "rods"] {
            let AnyModel::N2(m) = load(name).unwrap() else {
                panic!()
            };
            let back = parse(&to_toml(&m), "rt").unwrap();
            assert_eq!(back, AnyModel::N2(m));
        }
    }

    #[test]
    fn each_invalid_input_has_its_own_error() {
        let unknown = GOOD.replace("inertia = 0.0\ntorque", "inertai = 0.0\ntorque");
        assert!(err(&unknown).contains("inertai"), "{}", err(&unknown));
        let unknown_top = format!("colour = 1\n{GOOD}");
        assert!(err(&unknown_top).contains("colour"));
        let missing = GOOD.replacen("com = 1.0\n", "", 1);
        assert!(err(&missing).contains("com"), "{}", err(&missing));
        let zero_mass = GOOD.replacen("mass = 1.0", "mass = 0.0", 1);
        assert!(
            err(&zero_mass).contains("link 1: `mass` must be > 0"),
            "{}",
            err(&zero_mass)
        );
        let neg_len = GOOD.replacen(
            "length = 1.0\ncom = 1.0\ninertia = 0.0\ntorque",
            "length = -2.0\ncom = 1.0\ninertia = 0.0\ntorque",
            1,
        );
        assert!(
            err(&neg_len).contains("link 2: `length` must be > 0"),
            "{}",
            err(&neg_len)
        );
        let nan = GOOD.replacen("inertia = 0.0", "inertia = nan", 1);
        assert!(
            err(&nan).contains("`inertia` must be a finite number"),
            "{}",
            err(&nan)
        );
        let inf_g = GOOD.replace("gravity = 9.81", "gravity = inf");
        assert!(err(&inf_g).contains("model: `gravity` must be a finite number"));
        let neg_fric = GOOD.replacen("inertia = 0.0", "inertia = 0.0\nviscous = -0.1", 1);
        assert!(err(&neg_fric).contains("`viscous` must be >= 0"));
        let wrong_type = GOOD.replacen("mass = 1.0", "mass = \"heavy\"", 1);
        assert!(err(&wrong_type).contains("mass"), "{}", err(&wrong_type));
        let syntax = "gravity = = 3";
        assert!(err(syntax).contains("invalid model file"));
        let none = "gravity = 9.81\nlink = []\n";
        assert!(err(none).contains("no links"), "{}", err(none));
        let one = "gravity = 9.81\n[[link]]\nmass = 1.0\nlength = 1.0\ncom = 1.0\ninertia = 0.0\n";
        assert!(err(one).contains("has 1 links"), "{}", err(one));
        assert!(matches!(
            load("/definitely/not/here.toml"),
            Err(ModelFileError::NotFound(_))
        ));
    }
}
