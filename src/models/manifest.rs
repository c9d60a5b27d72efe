//! The pinned asset list (`models/manifest.toml`), compiled into the binary so that a robot with
//! only the binary and a bundle can verify what it runs.

use std::collections::BTreeMap;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// The committed manifest text.
pub const MANIFEST_TOML: &str = include_str!("../../models/manifest.toml");

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Manifest {
    pub schema: u32,
    pub converter: Converter,
    pub packages: BTreeMap<String, Package>,
    pub model: Vec<ModelEntry>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Converter {
    pub python_packages: Vec<String>,
    pub opset: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Manager {
    Pip,
    Npm,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Package {
    pub manager: Manager,
    pub name: String,
    pub version: String,
    /// File name the client saves; part of the pin (a different wheel has a different hash).
    pub file: String,
    pub sha256: String,
    pub licence: String,
    pub pip_platform: Option<String>,
    pub pip_python: Option<String>,
    pub pip_abi: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Conversion {
    Copy,
    Tf2onnx,
    Effnet,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct ModelEntry {
    pub id: String,
    pub package: String,
    pub path: String,
    pub range: Option<[u64; 2]>,
    pub sha256: String,
    pub convert: Conversion,
    pub licence: String,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    #[serde(default)]
    pub extra: Vec<ExtraFile>,
}

/// A second file cut from the same source (e.g. the SSD label map).
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct ExtraFile {
    pub name: String,
    pub range: Option<[u64; 2]>,
    pub sha256: String,
}

impl Manifest {
    pub fn parse(text: &str) -> Result<Self> {
        let m: Manifest = toml::from_str(text).context("parsing models/manifest.toml")?;
        m.validate()?;
        Ok(m)
    }

    /// The manifest compiled into this binary.
    pub fn builtin() -> Result<Self> {
        Self::parse(MANIFEST_TOML)
    }

    pub fn model(&self, id: &str) -> Result<&ModelEntry> {
        self.model.iter().find(|m| m.id == id).with_context(|| {
            let known: Vec<&str> = self.model.iter().map(|m| m.id.as_str()).collect();
            format!(
                "no model `{id}` in the manifest (known: {})",
                known.join(", ")
            )
        })
    }

    pub fn package(&self, key: &str) -> Result<&Package> {
        self.packages
            .get(key)
            .with_context(|| format!("manifest: no package `{key}`"))
    }

    fn validate(&self) -> Result<()> {
        if self.schema != 1 {
            bail!(
                "manifest schema {} (this build reads schema 1)",
                self.schema
            );
        }
        let hex64 = |s: &str| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit());
        for (key, p) in &self.packages {
            if !hex64(&p.sha256) {
                bail!("manifest: package `{key}`: sha256 must be 64 hex digits");
            }
        }
        for m in &self.model {
            if !self.packages.contains_key(&m.package) {
                bail!(
                    "manifest: model `{}` names unknown package `{}`",
                    m.id,
                    m.package
                );
            }
            let ranges = std::iter::once(&m.range).chain(m.extra.iter().map(|e| &e.range));
            for r in ranges.flatten() {
                if r[0] >= r[1] {
                    bail!("manifest: model `{}`: empty byte range {:?}", m.id, r);
                }
            }
            let hashes = std::iter::once(&m.sha256).chain(m.extra.iter().map(|e| &e.sha256));
            for h in hashes {
                if !hex64(h) {
                    bail!("manifest: model `{}`: sha256 must be 64 hex digits", m.id);
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_manifest_lists_every_model() {
        let m = Manifest::builtin().unwrap();
        for id in [
            "efficientnet_lite0",
            "palm_detection",
            "hand_landmarks",
            "sam_encoder",
            "sam_decoder",
            "ssd_oidv4",
        ] {
            let e = m.model(id).unwrap();
            m.package(&e.package).unwrap();
        }
        assert_eq!(m.model("ssd_oidv4").unwrap().range, Some([184, 9987912]));
        assert!(format!("{:#}", m.model("nope").unwrap_err()).contains("palm_detection"));
    }

    #[test]
    fn bad_manifest_is_named() {
        let bad = MANIFEST_TOML.replace("schema = 1", "schema = 7");
        assert!(format!("{:#}", Manifest::parse(&bad).unwrap_err()).contains("schema 7"));
        let bad = MANIFEST_TOML.replacen("package = \"mediapipe\"", "package = \"nosuch\"", 1);
        assert!(format!("{:#}", Manifest::parse(&bad).unwrap_err()).contains("nosuch"));
    }
}
