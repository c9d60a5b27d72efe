//! Palm detection + hand landmarks on the real 04_coffee clip. The person faces the camera: the
//! right hand (image left) holds the kettle, the left hand (image right, with the watch) the mug.
//! Both hands are fully in view up to frame ~75; after that the kettle hand is lifted out of the
//! frame's top edge (checked by eye on frames 70–280), leaving only fingertips.

use showtell::models::{HandDetector, ModelId, ensure};
use showtell::primitives::{BBox, draw};

const FRAMES: &str = "../shared/data/sam2_gallery/04_coffee_frames_960x540";

#[test]
fn finds_both_hands_in_coffee_frames() {
    let paths =
        ensure(&[ModelId::PalmDetection, ModelId::HandLandmarks]).expect("fetching hand models");
    let det = HandDetector::load(&paths).unwrap();
    let sample: Vec<usize> = (0..287).step_by(10).collect();
    let both_in_view = |i: usize| i <= 70;
    let (mut both, mut both_where_in_view, mut mug_hand) = (0, 0, 0);
    for &i in &sample {
        let p = format!("{FRAMES}/{i:05}.jpg");
        let img = image::open(&p)
            .unwrap_or_else(|e| panic!("{p}: {e}"))
            .to_rgb8();
        let hands = det.detect(&img).unwrap();
        for h in &hands {
            assert_eq!(h.landmarks.len(), 21);
            let b = h.bbox();
            // a found hand's landmarks lie (nearly) inside the frame and span a real hand
            let inside = b.x0 > -50.0 && b.y0 > -50.0 && b.x1 < 1010.0 && b.y1 < 590.0;
            assert!(inside, "frame {i}: {b:?}");
            assert!(
                b.width().max(b.height()) > 30.0,
                "frame {i}: tiny hand {b:?}"
            );
        }
        // The mug hand: right half, around the mug; the person's left hand.
        let mug = hands.iter().find(|h| {
            let (x, y) = h.bbox().center();
            x > 480.0 && y > 150.0
        });
        if let Some(h) = mug {
            mug_hand += 1;
            assert!(
                !h.is_right_hand(),
                "frame {i}: mug hand scored right ({})",
                h.handedness
            );
        }
        if hands.len() == 2 {
            both += 1;
            if both_in_view(i) {
                both_where_in_view += 1;
            }
            let kettle = hands.iter().find(|h| h.bbox().center().0 < 480.0);
            let kettle = kettle.unwrap_or_else(|| panic!("frame {i}: no hand on the left"));
            assert!(kettle.is_right_hand(), "frame {i}: kettle hand scored left");
        }
        let summary: Vec<_> = hands
            .iter()
            .map(|h| (h.bbox().center(), h.presence, h.handedness))
            .collect();
        println!("frame {i:3}: {} hand(s) {summary:?}", hands.len());
        if let (Some(dir), 0 | 120) = (std::env::var_os("SHOWTELL_TEST_OUT"), i) {
            // for a look by eye: landmarks, palm ROI centre
            let mut vis = img.clone();
            for (k, h) in hands.iter().enumerate() {
                for l in &h.landmarks {
                    let b = BBox::new(l[0] - 2.0, l[1] - 2.0, l[0] + 2.0, l[1] + 2.0);
                    draw::draw_box(&mut vis, &b, draw::palette(k), 2);
                }
                draw::draw_box(&mut vis, &h.bbox(), draw::palette(k), 1);
            }
            let p = std::path::Path::new(&dir).join(format!("models_hands_{i:05}.png"));
            showtell::util::save_image(&p, &vis).unwrap();
        }
    }
    let in_view = sample.iter().filter(|&&i| both_in_view(i)).count();
    println!(
        "both hands in {both} of {} sampled frames ({both_where_in_view} of the {in_view} with \
         both in view); mug hand in {mug_hand}",
        sample.len()
    );
    assert_eq!(
        both_where_in_view, in_view,
        "both hands found in too few frames"
    );
    assert_eq!(mug_hand, sample.len(), "mug hand missed");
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
