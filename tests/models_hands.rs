//! Palm detection + hand landmarks on the real 04_coffee clip: one hand holds the kettle, the
//! other the mug, in nearly every frame.

use showtell::models::{HandDetector, ModelId, ensure};

const FRAMES: &str = "../shared/data/sam2_gallery/04_coffee_frames_960x540";

#[test]
fn finds_both_hands_in_coffee_frames() {
    let paths =
        ensure(&[ModelId::PalmDetection, ModelId::HandLandmarks]).expect("fetching hand models");
    let det = HandDetector::load(&paths).unwrap();
    let sample: Vec<usize> = (0..287).step_by(10).collect();
    let mut both = 0;
    let mut mug_hand = 0;
    for &i in &sample {
        let p = format!("{FRAMES}/{i:05}.jpg");
        let img = image::open(&p)
            .unwrap_or_else(|e| panic!("{p}: {e}"))
            .to_rgb8();
        let hands = det.detect(&img).unwrap();
        for h in &hands {
            assert_eq!(h.landmarks.len(), 21);
            let b = h.bbox();
            // landmarks of a found hand lie (nearly) inside the frame and span a real hand
            assert!(
                b.x0 > -50.0 && b.y0 > -50.0 && b.x1 < 1010.0 && b.y1 < 590.0,
                "frame {i}: {b:?}"
            );
            assert!(
                b.width().max(b.height()) > 30.0,
                "frame {i}: tiny hand {b:?}"
            );
        }
        // The mug hand: on the right half, below the kettle hand.
        if hands
            .iter()
            .any(|h| h.bbox().center().0 > 480.0 && h.bbox().center().1 > 150.0)
        {
            mug_hand += 1;
        }
        if hands.len() == 2 {
            both += 1;
        }
        println!(
            "frame {i:3}: {} hand(s) {:?}",
            hands.len(),
            hands
                .iter()
                .map(|h| (h.bbox().center(), h.presence, h.handedness))
                .collect::<Vec<_>>()
        );
    }
    println!(
        "both hands in {both} of {} sampled frames; mug hand in {mug_hand}",
        sample.len()
    );
    assert!(
        both * 10 >= sample.len() * 7,
        "both hands in only {both} of {} frames",
        sample.len()
    );
    assert!(
        mug_hand * 10 >= sample.len() * 9,
        "mug hand in only {mug_hand} frames"
    );
}

#[test]
fn no_hands_in_a_cat_photo() {
    let paths =
        ensure(&[ModelId::PalmDetection, ModelId::HandLandmarks]).expect("fetching hand models");
    let det = HandDetector::load(&paths).unwrap();
    let img = image::open("../shared/data/photos/chelsea.png")
        .unwrap()
        .to_rgb8();
    let hands = det.detect(&img).unwrap();
    assert!(hands.is_empty(), "{} hands in a cat photo", hands.len());
}
