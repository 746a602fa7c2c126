//! What one rig is made from: [`GenerateSpec`], a plain serde struct. The CLI's
//! `generate` parses its flags into one, Python's `facerig.generate` builds one from its
//! keyword arguments, and `batch` reads one per manifest line, so the three fronts share
//! every default, every check and every error message.
//!
//! Field names are the CLI's option names with `_` for `-` (`dynamic_textures` is
//! `--dynamic-textures`); values are the CLI's spellings (`"learned-compact"`, `"+y"`,
//! `"usda"`). Unknown fields are an error (a misspelt option must not be ignored).

use anyhow::{bail, Result};
use facerig_assembly::Iris;
use facerig_register::{Axis, Units};
use facerig_usd_writer::{Format, ShapeNames};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Seed of the sampled identity when there is no scan (`generate` without `--scan`).
pub const DEFAULT_SEED: u64 = 7;
/// Spread of the sampled identity (1 = the model's own).
pub const DEFAULT_SIGMA: f32 = 1.0;

/// Everything one rig is made from (inputs and options), as the CLI's `generate` takes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GenerateSpec {
    /// Neutral scan (.obj/.ply/.stl). In the template's topology it is rigged as it is; any
    /// other mesh is registered first (`register: auto`). None: a sampled identity.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scan: Option<PathBuf>,
    /// Skin albedo (PNG, sRGB) of the face tile, or a `<UDIM>` pattern (1001, 1002).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub albedo: Option<PathBuf>,
    /// Landmarks on a raw scan (iBUG 68 JSON or menpo .ljson), for its registration.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub landmarks: Option<PathBuf>,
    /// A scan not in the template's topology: register it (auto) or refuse it (off).
    pub register: RegisterMode,
    /// Seed of the sampled identity (no scan) [default 7].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Spread of the sampled identity (no scan) [default 1].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sigma: Option<f32>,
    /// How the blendshapes are made (see [`METHODS`]).
    pub blendshapes: Method,
    /// Folder of the networks [default: $FACERIG_MODELS, then the repository's models/].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub models: Option<PathBuf>,
    /// Iris colour.
    #[serde(with = "iris_name")]
    pub iris: Iris,
    /// USD format of the rig file.
    #[serde(with = "format_name")]
    pub format: Format,
    /// A baked dynamic texture set (`textures bake`) for the rig's dynamic skin.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dynamic_textures: Option<PathBuf>,
    /// The dynamic texture set made by the texture networks from the albedo alone.
    pub texture_networks: bool,
    /// Texels per side of the texture networks' maps [default: the albedo's].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub texture_res: Option<usize>,
    /// Registration of a raw scan: its units [default: found].
    #[serde(with = "units_name", skip_serializing_if = "Option::is_none")]
    pub units: Option<Units>,
    /// Registration: centimetres per scan unit (overrides `units`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
    /// Registration: the scan's up axis [default: found by the pose search].
    #[serde(with = "axis_name", skip_serializing_if = "Option::is_none")]
    pub up: Option<Axis>,
    /// Registration: the axis the face looks along [default: found].
    #[serde(with = "axis_name", skip_serializing_if = "Option::is_none")]
    pub front: Option<Axis>,
    /// Registration: run the face-landmark detector when no landmarks are given.
    pub detect_landmarks: DetectMode,
    /// Registration: rig an implausible registration anyway (flagged in the report).
    pub accept_implausible: bool,
    /// The blendshapes' names in the file: the template's (`ict`) or Apple ARKit's 52
    /// (`arkit`, docs/arkit.md). Left out of the serialized spec at its default, so the
    /// input digests of specs written before it existed do not change.
    #[serde(with = "shape_names_name", skip_serializing_if = "is_ict")]
    pub shape_names: ShapeNames,
}

fn is_ict(names: &ShapeNames) -> bool {
    *names == ShapeNames::Ict
}

impl Default for GenerateSpec {
    /// `facerig-usd generate` with no options: the sampled identity (seed 7), the compact
    /// network, brown irises, usdc, no dynamic textures.
    fn default() -> Self {
        GenerateSpec {
            scan: None,
            albedo: None,
            landmarks: None,
            register: RegisterMode::Auto,
            seed: None,
            sigma: None,
            blendshapes: Method::LearnedCompact,
            models: None,
            iris: Iris::Brown,
            format: Format::Usdc,
            dynamic_textures: None,
            texture_networks: false,
            texture_res: None,
            units: None,
            scale: None,
            up: None,
            front: None,
            detect_landmarks: DetectMode::Auto,
            accept_implausible: false,
            shape_names: ShapeNames::Ict,
        }
    }
}

/// The skin textures a rig gets.
#[derive(Clone, Debug, PartialEq)]
pub enum Textures {
    /// The albedo tiles only (or neutral grey).
    Static,
    /// A baked dynamic texture set.
    Dynamic(PathBuf),
    /// A set made by the texture networks, `res` texels per side (None: the albedo's).
    Networks { res: Option<usize> },
}

impl GenerateSpec {
    /// Every key a spec (a manifest line, besides `id`) may have, in field order.
    pub const KEYS: [&'static str; 20] = [
        "scan",
        "albedo",
        "landmarks",
        "register",
        "seed",
        "sigma",
        "blendshapes",
        "models",
        "iris",
        "format",
        "dynamic_textures",
        "texture_networks",
        "texture_res",
        "units",
        "scale",
        "up",
        "front",
        "detect_landmarks",
        "accept_implausible",
        "shape_names",
    ];

    /// The spec's input paths (resolved against a manifest's folder by `batch`).
    pub fn paths_mut(&mut self) -> impl Iterator<Item = &mut PathBuf> {
        [&mut self.scan, &mut self.albedo, &mut self.landmarks, &mut self.models, &mut self.dynamic_textures].into_iter().flatten()
    }

    /// The sampled identity's seed and sigma (their defaults when not given).
    pub fn seed_sigma(&self) -> (u64, f32) {
        (self.seed.unwrap_or(DEFAULT_SEED), self.sigma.unwrap_or(DEFAULT_SIGMA))
    }

    pub fn textures(&self) -> Textures {
        match (&self.dynamic_textures, self.texture_networks) {
            (Some(dir), _) => Textures::Dynamic(dir.clone()),
            (None, true) => Textures::Networks { res: self.texture_res },
            (None, false) => Textures::Static,
        }
    }

    /// The checks no file is needed for: options that go together, numbers in range.
    /// Messages name the CLI's options (`--seed`), which are the manifest's keys too.
    pub fn check(&self) -> Result<()> {
        if self.scan.is_some() && (self.seed.is_some() || self.sigma.is_some()) {
            bail!("--seed and --sigma sample an identity: they cannot go with --scan");
        }
        if let Some(s) = self.sigma {
            if !(s.is_finite() && s >= 0.0) {
                bail!("--sigma must be a finite number ≥ 0");
            }
        }
        if self.dynamic_textures.is_some() && self.texture_networks {
            bail!("--dynamic-textures and --texture-networks cannot go together (each makes the dynamic texture set)");
        }
        if self.texture_res.is_some() && !self.texture_networks {
            bail!("--texture-res sets the --texture-networks maps' size: it needs --texture-networks");
        }
        if let Some(r) = self.texture_res {
            if !(64..=4096).contains(&r) {
                bail!("--texture-res {r}: must be 64–4096");
            }
        }
        if let Some(v) = self.scale {
            check_scale(v)?;
        }
        if self.scan.is_none() {
            let registration = [
                ("--landmarks", self.landmarks.is_some()),
                ("--units", self.units.is_some()),
                ("--scale", self.scale.is_some()),
                ("--up", self.up.is_some()),
                ("--front", self.front.is_some()),
                ("--accept-implausible", self.accept_implausible),
            ];
            if let Some((name, _)) = registration.iter().find(|(_, given)| *given) {
                bail!("{name} is an option of a raw scan's registration: it needs --scan");
            }
        }
        Ok(())
    }

    /// The registration settings of a raw scan.
    pub fn registration(&self) -> RegistrationOptions {
        RegistrationOptions {
            units: self.units,
            scale: self.scale,
            up: self.up,
            front: self.front,
            detect_landmarks: self.detect_landmarks,
            accept_implausible: self.accept_implausible,
        }
    }
}

/// `--scale`'s range: centimetres per scan unit.
pub fn check_scale(v: f64) -> Result<()> {
    if !(v.is_finite() && (1e-4..=1e4).contains(&v)) {
        bail!("--scale {v}: expected centimetres per scan unit between 1e-4 and 1e4");
    }
    Ok(())
}

/// How a raw scan is registered (`register`, and `generate` on a raw scan).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RegistrationOptions {
    pub units: Option<Units>,
    pub scale: Option<f64>,
    pub up: Option<Axis>,
    pub front: Option<Axis>,
    pub detect_landmarks: DetectMode,
    pub accept_implausible: bool,
}

/// `--register`: what to do with a scan not in the template's topology.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RegisterMode {
    #[default]
    Auto,
    Off,
}

/// `--detect-landmarks`: the face-landmark detector on renders of a raw scan (auto, when
/// it is installed and no landmarks are given) or geometry only (off).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DetectMode {
    #[default]
    Auto,
    Off,
}

// ---------------------------------------------------------------- the method registry

/// How the personalized blendshapes are made. [`METHODS`] is the one list of them: the
/// CLI's `--blendshapes` values and help, Python's `BLENDSHAPE_METHODS`, the manifest's
/// `blendshapes` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    Template,
    Dt,
    Learned,
    LearnedEstimation,
    LearnedCompact,
}

/// One blendshape method: its name and what it does.
pub struct MethodInfo {
    pub method: Method,
    pub name: &'static str,
    pub help: &'static str,
}

/// Every blendshape method, in the order the CLI lists them.
pub const METHODS: [MethodInfo; 5] = [
    MethodInfo { method: Method::Template, name: "template", help: "The template's deltas on the subject's neutral (delta transfer)." },
    MethodInfo {
        method: Method::Dt,
        name: "dt",
        help: "Deformation transfer (Sumner & Popović 2004) of the template's shapes to the subject's face and head; the other parts take the template's deltas.",
    },
    MethodInfo {
        method: Method::Learned,
        name: "learned",
        help: "The blendshape networks (Estimation + Tuning Stage, models/) from the neutral alone; the face region gets the predicted offsets, the other parts the template's deltas.",
    },
    MethodInfo { method: Method::LearnedEstimation, name: "learned-estimation", help: "The Estimation Stage network only." },
    MethodInfo {
        method: Method::LearnedCompact,
        name: "learned-compact",
        help: "The compact variant (identity coefficients → linear offsets): the default, as it measures better than the paper's networks on the test split (docs/blendshape-nets.md).",
    },
];

impl Method {
    pub fn info(self) -> &'static MethodInfo {
        METHODS.iter().find(|m| m.method == self).expect("every method is in METHODS")
    }

    pub fn name(self) -> &'static str {
        self.info().name
    }

    pub fn parse(s: &str) -> Result<Method, String> {
        METHODS.iter().find(|m| m.name == s).map(|m| m.method).ok_or_else(|| format!("unknown blendshapes method '{s}' (one of: {})", Method::names().join(", ")))
    }

    pub fn names() -> Vec<&'static str> {
        METHODS.iter().map(|m| m.name).collect()
    }

    /// The network stage of a learned method.
    pub fn stage(self) -> Option<facerig_nets::Stage> {
        match self {
            Method::Learned => Some(facerig_nets::Stage::Full),
            Method::LearnedEstimation => Some(facerig_nets::Stage::Estimation),
            Method::LearnedCompact => Some(facerig_nets::Stage::Compact),
            Method::Template | Method::Dt => None,
        }
    }
}

impl Serialize for Method {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Method {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Method, D::Error> {
        let s = String::deserialize(d)?;
        Method::parse(&s).map_err(serde::de::Error::custom)
    }
}

// ---------------------------------------------------------------- names of other crates' enums

/// Parsers with the CLI's messages, shared by clap (`value_parser`) and serde.
pub fn parse_iris(s: &str) -> Result<Iris, String> {
    Iris::parse(s).ok_or_else(|| {
        let all: Vec<&str> = Iris::ALL.iter().map(|i| i.name()).collect();
        format!("unknown iris colour '{s}' (one of: {})", all.join(", "))
    })
}

pub fn parse_format(s: &str) -> Result<Format, String> {
    s.parse()
}

pub fn parse_units(s: &str) -> Result<Units, String> {
    Units::parse(s).ok_or_else(|| format!("unknown units {s:?}: mm, cm, m or in"))
}

pub fn parse_axis(s: &str) -> Result<Axis, String> {
    Axis::parse(s).ok_or_else(|| format!("unknown axis {s:?}: +x, -x, +y, -y, +z or -z"))
}

/// serde as the name string, for a type of another crate (`$name`: to the string,
/// `$parse`: from it), plain and optional.
macro_rules! named {
    ($module:ident, $ty:ty, $name:expr, $parse:expr, plain) => {
        mod $module {
            use super::*;
            pub fn serialize<S: serde::Serializer>(v: &$ty, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(&($name)(*v))
            }
            pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<$ty, D::Error> {
                let s = String::deserialize(d)?;
                ($parse)(&s).map_err(serde::de::Error::custom)
            }
        }
    };
    ($module:ident, $ty:ty, $name:expr, $parse:expr, optional) => {
        mod $module {
            use super::*;
            pub fn serialize<S: serde::Serializer>(v: &Option<$ty>, s: S) -> Result<S::Ok, S::Error> {
                match v {
                    Some(v) => s.serialize_str(&($name)(*v)),
                    None => s.serialize_none(),
                }
            }
            pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<$ty>, D::Error> {
                match Option::<String>::deserialize(d)? {
                    None => Ok(None),
                    Some(s) => ($parse)(&s).map(Some).map_err(serde::de::Error::custom),
                }
            }
        }
    };
}

named!(iris_name, Iris, |v: Iris| v.name().to_owned(), parse_iris, plain);
named!(format_name, Format, |v: Format| v.extension().to_owned(), parse_format, plain);
named!(units_name, Units, |v: Units| v.name().to_owned(), parse_units, optional);
named!(axis_name, Axis, |v: Axis| v.name(), parse_axis, optional);
named!(shape_names_name, ShapeNames, |v: ShapeNames| v.name().to_owned(), parse_shape_names, plain);

/// `--shape-names`' spellings.
pub fn parse_shape_names(s: &str) -> Result<ShapeNames, String> {
    s.parse()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// KEYS is the struct's fields: a spec with every field set serializes to exactly them.
    #[test]
    fn keys_are_the_fields() {
        let full = GenerateSpec {
            scan: Some("s.obj".into()),
            albedo: Some("a.png".into()),
            landmarks: Some("l.json".into()),
            seed: Some(1),
            sigma: Some(0.5),
            models: Some("m".into()),
            dynamic_textures: Some("d".into()),
            texture_networks: true,
            texture_res: Some(128),
            units: Some(Units::Mm),
            scale: Some(0.1),
            up: Axis::parse("+y"),
            front: Axis::parse("-z"),
            accept_implausible: true,
            shape_names: ShapeNames::Arkit,
            ..GenerateSpec::default()
        };
        let v = serde_json::to_value(&full).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        let mut want = GenerateSpec::KEYS.to_vec();
        want.sort();
        let mut got = keys.clone();
        got.sort();
        assert_eq!(got, want);
        let back: GenerateSpec = serde_json::from_value(v).unwrap();
        assert_eq!(back, full);
    }

    #[test]
    fn values_use_the_cli_spellings() {
        let s: GenerateSpec = serde_json::from_str(r#"{"blendshapes": "dt", "iris": "blue", "format": "usda", "up": "-z", "units": "mm", "register": "off"}"#).unwrap();
        assert_eq!((s.blendshapes, s.iris, s.format, s.register), (Method::Dt, Iris::Blue, Format::Usda, RegisterMode::Off));
        assert_eq!(s.up.unwrap().name(), "-z");
        let e = serde_json::from_str::<GenerateSpec>(r#"{"blendshapes": "nope"}"#).unwrap_err().to_string();
        assert!(e.contains("unknown blendshapes method 'nope' (one of: template, dt, learned, learned-estimation, learned-compact)"), "{e}");
        let e = serde_json::from_str::<GenerateSpec>(r#"{"colour": "x"}"#).unwrap_err().to_string();
        assert!(e.contains("unknown field `colour`"), "{e}");
    }

    #[test]
    fn conflicting_options_are_refused() {
        let e = |s: GenerateSpec| s.check().unwrap_err().to_string();
        assert!(e(GenerateSpec { scan: Some("a.obj".into()), seed: Some(3), ..Default::default() }).contains("--seed and --sigma"));
        assert!(e(GenerateSpec { sigma: Some(-1.0), ..Default::default() }).contains("--sigma must be"));
        assert!(e(GenerateSpec { texture_res: Some(128), ..Default::default() }).contains("needs --texture-networks"));
        assert!(e(GenerateSpec { units: Some(Units::Mm), ..Default::default() }).contains("--units is an option of a raw scan's registration"));
        assert!(GenerateSpec::default().check().is_ok());
    }
}
