//! The tracker on real video: DAVIS-2016 (blackswan, dog, libby), first-frame ground truth as the
//! seed, scored with the project's DAVIS J&F. Bar: mean J&F ≥ 0.70 (OSVOS there: ≈ 0.79).
//!
//! Release only (`cargo test --release --test track_davis`): the backbone in a debug build is
//! tens of times slower.

use std::path::Path;

use showtell::eval::vos::{evaluate_sequence, load_mask_png};
use showtell::models::{ModelId, ensure};
use showtell::sodc::track::features::FeatureExtractor;
use showtell::sodc::track::run::TrackerConfig;
use showtell::sodc::track::vos::track_folder;

const DAVIS: &str = "../shared/data/davis2016";

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "release only: cargo test --release --test track_davis"
)]
fn davis_mean_jf_meets_the_bar() {
    let root = Path::new(DAVIS);
    let paths = ensure(&[ModelId::EfficientNetLite0]).expect("fetching EfficientNet-Lite0");
    let cfg = TrackerConfig::default();
    let ex = FeatureExtractor::load(&paths, cfg.features.clone()).expect("loading the backbone");
    let mut jf = Vec::new();
    for seq in ["blackswan", "dog", "libby"] {
        let ann = root.join("Annotations").join(seq);
        let r = track_folder(
            &root.join("JPEGImages").join(seq),
            &ann.join("00000.png"),
            &ex,
            &cfg,
            false,
        )
        .unwrap_or_else(|e| panic!("{seq}: {e:#}"));
        let gt: Vec<_> = r
            .names
            .iter()
            .map(|n| load_mask_png(&ann.join(format!("{n}.png"))).expect("ground truth"))
            .collect();
        let s = evaluate_sequence(&gt, &r.masks).expect("scoring").stats;
        eprintln!(
            "{seq}: J {:.3} F {:.3} J&F {:.3} ({})",
            s.j_mean,
            s.f_mean,
            s.jf_mean,
            r.timings.summary()
        );
        // The first frame is the seed itself.
        assert!(
            r.masks[0].iou(&gt[0]).unwrap_or(0.0) > 0.99,
            "{seq}: seed frame"
        );
        jf.push(s.jf_mean);
    }
    let mean = jf.iter().sum::<f64>() / jf.len() as f64;
    eprintln!("mean J&F {mean:.3}");
    assert!(mean >= 0.70, "mean J&F {mean:.3} is below 0.70: {jf:?}");
}
