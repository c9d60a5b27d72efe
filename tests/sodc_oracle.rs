//! Consolidation (steps 3–4) on oracle tracks of every synth preset: dataset box precision,
//! recall and identity against the exact ground truth.

use showtell::sodc::assemble::{AssembleParams, assemble};
use showtell::sodc::cluster::{ClusterParams, cluster};
use showtell::sodc::metrics::{MetricParams, evaluate};
use showtell::sodc::oracle::{OracleConfig, gt_boxes, oracle_seeds, oracle_tracks};
use showtell::synth::{DemoConfig, FrameFormat, Preset};

fn run(preset: Preset, seed: u64) -> showtell::sodc::metrics::DatasetMetrics {
    let cfg = DemoConfig {
        seed,
        preset,
        format: FrameFormat::Png,
        ..DemoConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let gt = showtell::synth::write_demo(&cfg, &dir.path().join("d"), None).unwrap();
    let ocfg = OracleConfig {
        seed,
        ..OracleConfig::default()
    };
    let (seeds, truth) = oracle_seeds(&gt, &ocfg).unwrap();
    let tracks = oracle_tracks(&gt, &seeds, &truth, &ocfg).unwrap();
    let c = cluster(&tracks, &ClusterParams::default()).unwrap();
    let asm = assemble(&tracks, &c, &AssembleParams::default()).unwrap();
    let m = evaluate(&asm.items, &gt_boxes(&gt), &MetricParams::default());
    println!(
        "| {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {}/{} | {:?} | {:?} | {:?} |",
        preset.name(),
        seeds.seeds.len(),
        tracks.tracks.len(),
        m.items,
        m.precision,
        m.recall,
        m.purity,
        m.found_once,
        m.manipulated_objects,
        m.split,
        m.distractor_labels,
        m.unmatched_labels
    );
    m
}

#[test]
fn every_preset_meets_the_bar() {
    println!(
        "| preset | seeds | tracks | items | precision | recall | purity | found once | split | distractor labels | unmatched |"
    );
    let mut failed = Vec::new();
    for p in [
        Preset::Sort,
        Preset::Freeform,
        Preset::Partial,
        Preset::Bimanual,
        Preset::Sequential,
        Preset::Distractors,
    ] {
        let m = run(
            p,
            std::env::var("SODC_SEED")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(1),
        );
        if !m.meets_bar() {
            failed.push(p.name());
        }
    }
    assert!(failed.is_empty(), "below the bar: {failed:?}");
}
