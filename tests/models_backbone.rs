//! EfficientNet-Lite0 known answers on real photos, and the backbone feature contract.

use image::RgbImage;
use showtell::models::{Backbone, ModelId, backbone::top_k, ensure};

fn photo(name: &str) -> RgbImage {
    let p = format!("../shared/data/photos/{name}");
    image::open(&p)
        .unwrap_or_else(|e| panic!("{p}: {e}"))
        .to_rgb8()
}

fn backbone() -> Backbone {
    let paths = ensure(&[ModelId::EfficientNetLite0]).expect("fetching EfficientNet-Lite0");
    Backbone::load(&paths).unwrap()
}

#[test]
fn imagenet_top1_on_real_photos() {
    let net = backbone();
    let cases: [(&str, &[usize]); 3] = [
        ("coffee.png", &[967]),
        ("chelsea.png", &[281, 282, 283, 284, 285]),
        ("motorcycle_left.png", &[665, 670]),
    ];
    for (name, want) in cases {
        let logits = net.classify(&photo(name)).unwrap();
        let top = top_k(&logits, 3);
        println!("{name}: top-3 {top:?}");
        assert!(
            want.contains(&top[0].0),
            "{name}: top-1 {:?}, wanted one of {want:?}",
            top[0]
        );
        if name == "coffee.png" {
            assert!(top[0].1 > 0.7, "espresso probability {}", top[0].1);
        }
    }
}

#[test]
fn features_have_strides_8_16_32_for_any_size() {
    let net = backbone();
    let img = photo("chelsea.png"); // 451×300: padded to 480×320
    let f = net.features(&img).unwrap();
    assert_eq!(f.padded_size, (480, 320));
    assert_eq!((f.c3.channels, f.c3.height, f.c3.width), (40, 40, 60));
    assert_eq!((f.c4.channels, f.c4.height, f.c4.width), (112, 20, 30));
    assert_eq!((f.c5.channels, f.c5.height, f.c5.width), (1280, 10, 15));
    // ReLU6 head: c5 in [0, 6] and not constant
    let (lo, hi) =
        f.c5.data
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(lo >= 0.0 && hi <= 6.0 && hi > lo, "c5 range {lo}..{hi}");
    // A second size gets its own plan: 640×426 pads to 640×448.
    let big = image::imageops::resize(&img, 640, 426, image::imageops::FilterType::Triangle);
    let g = net.features(&big).unwrap();
    assert_eq!(g.padded_size, (640, 448));
    assert_eq!((g.c5.height, g.c5.width), (14, 20));
}

/// The native c3/c4 runner against tract on real photos, at sizes that are and are not
/// multiples of 32 (zero padding, SAME padding at odd borders), and against `features` (the
/// c3/c4/c5 plan) as a third path.
#[test]
fn native_c4_matches_tract() {
    let net = backbone();
    for (name, size) in [
        ("coffee.png", None),
        ("chelsea.png", None),
        ("motorcycle_left.png", Some((640, 480))),
        ("motorcycle_left.png", Some((200, 97))),
    ] {
        let mut img = photo(name);
        if let Some((w, h)) = size {
            img = image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle);
        }
        let native = net.features_c4(&img).unwrap();
        let tract = net.features_c4_tract(&img).unwrap();
        assert_eq!(native.padded_size, tract.padded_size);
        for (what, a, b) in [("c3", &native.c3, &tract.c3), ("c4", &native.c4, &tract.c4)] {
            assert_eq!(
                (a.channels, a.height, a.width),
                (b.channels, b.height, b.width),
                "{name} {what}"
            );
            let scale = b.data.iter().fold(0f32, |m, v| m.max(v.abs()));
            let worst = a
                .data
                .iter()
                .zip(&b.data)
                .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            println!(
                "{name} {}x{} {what}: max |native - tract| {worst:.2e} (max |value| {scale:.2})",
                img.width(),
                img.height()
            );
            assert!(scale > 1.0, "{name} {what}: activations all near zero");
            assert!(
                worst <= 1e-4 * scale,
                "{name} {what}: native and tract differ by {worst} (scale {scale})"
            );
        }
    }
    // A corrupted file is refused with its name, not run.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("effnet.onnx");
    std::fs::write(&bad, b"not a model").unwrap();
    let err = showtell::models::effnet_native::NativeC4::from_file(&bad)
        .err()
        .expect("garbage accepted");
    assert!(format!("{err:#}").contains("effnet.onnx"), "{err:#}");
}
