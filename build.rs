//! Stamps the binary with SHA-256s of its sources (`src/**` and `Cargo.lock`; the part that makes
//! tracker descriptors), so caches of stage outputs (SODC seeds, tracks, descriptors) are keyed
//! by the code that made them. The crate version alone misses every change made between
//! releases: a rebuilt tracker would read tracks its previous build cached.
//!
//! The hex encoding repeats `util::hex`: a build script cannot call the crate it builds.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

fn files(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for e in std::fs::read_dir(dir)? {
        let p = e?.path();
        if p.is_dir() {
            files(&p, out)?;
        } else {
            out.push(p);
        }
    }
    Ok(())
}

/// SHA-256 over `rels` (files or folders under the package root, walked in sorted order).
fn hash(root: &Path, rels: &[&str]) -> String {
    let mut paths = Vec::new();
    for r in rels {
        let p = root.join(r);
        if p.is_dir() {
            files(&p, &mut paths).unwrap_or_else(|e| panic!("reading {}: {e}", p.display()));
        } else {
            paths.push(p);
        }
    }
    paths.sort();
    let mut h = Sha256::new();
    for p in &paths {
        // A published crate may come without its lock file; the sources still count.
        let Ok(bytes) = std::fs::read(p) else {
            continue;
        };
        let rel = p.strip_prefix(root).unwrap_or(p);
        h.update(rel.to_string_lossy().as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let all = hash(&root, &["src", "Cargo.lock"]);
    // The tracker's per-frame descriptors depend on far less than the whole crate (decoding,
    // the backbone runners, the descriptor code); their cache costs a backbone pass per frame to
    // refill, so it follows only those.
    let descriptors = hash(
        &root,
        &[
            "src/video",
            "src/models",
            "src/sodc/track/features.rs",
            "Cargo.lock",
        ],
    );
    println!("cargo:rustc-env=SHOWTELL_SOURCE_SHA256={all}");
    println!("cargo:rustc-env=SHOWTELL_DESCRIPTOR_SOURCE_SHA256={descriptors}");
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rerun-if-changed=Cargo.lock");
}
