//! SSD-MobileNetV2 (Open Images v4) known answer: the cup in coffee.png.

use showtell::models::{ModelId, Ssd, ensure};

#[test]
fn finds_the_coffee_cup() {
    let paths = ensure(&[ModelId::SsdOidv4]).expect("fetching the SSD");
    let ssd = Ssd::load(&paths).unwrap();
    assert_eq!(ssd.labels[12], "Mug");
    assert_eq!(ssd.labels[13], "Coffee cup");
    let img = image::open("../shared/data/photos/coffee.png")
        .unwrap()
        .to_rgb8();
    let dets = ssd.detect(&img).unwrap();
    for d in dets.iter().take(5) {
        println!("{} {:.3} {:?}", d.label, d.score, d.bbox);
    }
    let best = dets
        .iter()
        .find(|d| d.label == "Coffee cup" || d.label == "Mug")
        .expect("no Coffee cup / Mug detection");
    assert!(best.score > 0.5, "cup score {}", best.score);
    // The cup and saucer fill most of the photo's centre (600×400).
    let (cx, cy) = best.bbox.center();
    assert!(
        (150.0..450.0).contains(&cx) && (100.0..300.0).contains(&cy),
        "{:?}",
        best.bbox
    );
    assert!(best.bbox.area() > 0.15 * 600.0 * 400.0, "{:?}", best.bbox);
    assert_eq!(
        dets[0].label, best.label,
        "top detection is {}",
        dets[0].label
    );
}
