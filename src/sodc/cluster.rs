//! SODC step 3: spatial clustering of boxes per frame, temporal clustering of tracks.
//!
//! 3a. Per frame, DBSCAN over the boxes of all tracks with distance 1 − IoU.
//! 3b. Each track (or each seed's forward+backward pair, see [`ClusterParams::join_directions`])
//!     becomes a *cluster track*: its set of (frame, cluster label) elements.
//! 3c. DBSCAN over cluster tracks with distance 1 − Jaccard; each cluster is one object.
//! 3d. A hand's run of seeds that no object claimed is an object of its own, voted on only near
//!     its seeds (see [`ClusterParams::unclaimed_gap`]).
//!
//! Reading of the paper's min-samples rule ("boxes / (2 × seed frames)"): see [`MinSamples`].

use anyhow::{Result, ensure};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::dbscan::{self, NOISE, Neighborhoods};
use super::track::TrackSet;
use crate::primitives::{BBox, Side};

/// How step 3a chooses DBSCAN's `min_samples` for a frame.
///
/// The paper sets it to "the number of boxes divided by twice the number of seed frames" without
/// saying whether "boxes" counts the frame's boxes or the whole video's. With tracks that span
/// the video, the per-video count is ≈ seeds × frames, so `min_samples` exceeds the number of
/// boxes any frame has and every box becomes noise; per frame, each seed contributes about one
/// box, giving `min_samples` ≈ seeds-per-seed-frame / 2. Only the per-frame reading reproduces
/// the paper's Figure 3 (tested in `tests/sodc_cluster.rs`), so it is the default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule", content = "value")]
pub enum MinSamples {
    /// `max(1, ⌊boxes in this frame / (2 × seed frames)⌋)`.
    PaperPerFrame,
    /// `max(1, ⌊boxes in the whole video / (2 × seed frames)⌋)`.
    PaperPerVideo,
    Fixed(usize),
}

/// How a DBSCAN-noise box of step 3a enters a cluster track.
///
/// Noise boxes must not make unrelated tracks look alike: two tracks that are both "noise" at
/// frame t did not see the same object. `Distinct` gives every noise box a label of its own, so
/// it counts in the union of a Jaccard but never in an intersection (it makes a track *less*
/// similar to the others, which is what an unexplained box should do). `Ignore` drops it, as if
/// the track had been lost there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoisePolicy {
    Distinct,
    Ignore,
}

/// How step 3c compares two cluster tracks' element sets.
///
/// `Jaccard` is the paper's. With a weak tracker, tracks of one object are short pieces of
/// different lengths: a 12-frame track that agrees with a 100-frame one wherever both exist has
/// Jaccard ≤ 0.12 and stays noise. `Overlap` (|A ∩ B| / min(|A|, |B|), with at least
/// `min_shared` common elements) groups such pieces; two objects still never share an element,
/// since step 3a gives their boxes different labels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackSimilarity {
    #[default]
    Jaccard,
    Overlap {
        min_shared: usize,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClusterParams {
    /// Step 3a eps on 1 − IoU (paper: 0.4).
    pub frame_eps: f64,
    pub min_samples: MinSamples,
    /// Step 3c eps on 1 − similarity (paper: 0.4, on Jaccard).
    pub track_eps: f64,
    /// Step 3c min samples (paper: 2).
    pub track_min_samples: usize,
    /// Step 3c's similarity (paper: Jaccard).
    pub track_similarity: TrackSimilarity,
    /// Treat a seed's forward and backward tracks as one cluster track.
    ///
    /// The two halves of one seed overlap only at the seed frame, so their Jaccard is ≈ 1/T:
    /// clustered separately, every object splits into a "before" and an "after" group unless
    /// grasps span most of the video. Joined, each seed is one whole-video track, which is what
    /// the paper's "track it forwards and backwards through the whole video" describes.
    pub join_directions: bool,
    pub noise: NoisePolicy,
    /// Groups with fewer cluster tracks than this are dropped.
    pub min_group_tracks: usize,
    /// Groups smaller than this fraction of the largest group are dropped: a few false seeds (on
    /// the hand, on a neighbour) that happen to agree form a small group of their own.
    pub min_group_fraction: f64,
    /// A group whose box matches a seen hand (IoU ≥ 0.5) in at least this share of its frames
    /// follows the hand, not an object: false seeds on the hand agree with each other as well
    /// as real ones do. Held objects match the hand box only while held, and rarely at IoU 0.5.
    pub max_hand_follow: f64,
    /// The share of [`ClusterParams::max_hand_follow`] is also taken over the frames from the
    /// group's first seed to its last alone, and the larger counts. False seeds on the fingers
    /// agree while the hand holds something and their trackers stay behind once it lets go,
    /// so over the whole video they follow the hand in a fraction of their frames only
    /// (synthetic distractors/1: five seeds on the fingers from frame 15 to 33, on the hand in
    /// 0.84 of those frames and 0.2 of all, merged into object 0 as a part whose boxes held the
    /// hand in frames 11–25). Every object's part in the 14 synthetic scenes of
    /// docs/sodc/tracking.md matches a hand in none of its seed frames. Off: all frames only.
    pub hand_follow_seeds: bool,
    /// Two kept groups whose most common step-3a cluster is the same one in at least this share
    /// of the frames where both have boxes are one object, split because some of its trackers
    /// were lost for part of the video (their Jaccard to the rest fell below eps); they are
    /// merged. Above 1 never merges.
    pub duplicate_share: f64,
    /// Two kept groups whose consensus boxes nest (the smaller at least [`NESTED_COVER`] inside
    /// the larger) in at least this share of the frames where both have boxes, and that share
    /// a step-3a cluster in at least `nested_min_same` of them, are also merged (at least
    /// 20 shared frames). One object tracked at two extents (a wheel assembly with and without
    /// its wheels, a part with the fingers that hold it) falls into two step-3a clusters in
    /// most frames, so the shared-cluster test above does not join it. A tracker spread from its
    /// object over a neighbour nests the neighbour's box as well, but never matches it, which
    /// is what the second condition tells apart. Half, not 0.6: sort/1's wheel assembly at two
    /// extents nested in 55 % of its frames (and shared a cluster in 21 %), distractors/1's
    /// part with and without the fingers in 50 % (17 %). Above 1 never merges.
    pub nested_share: f64,
    /// See [`ClusterParams::nested_share`]. An object at two extents sometimes has both at one
    /// (IoU > 0.6), while a tracker spread over its neighbour nests that neighbour's box but
    /// never matches it: on the 14 synth scenes sort/2's spread pair shares a cluster in none of
    /// its frames, the pairs known to be one object in 10–97 % (distractors/0: 10 %,
    /// distractors/1: 17 %), so the bar sits at 5 %, not at the 20 % it had, which left those
    /// two split.
    pub nested_min_same: f64,
    /// Step 3d: a hand's seeds that joined no object (noise or small groups), at most this many
    /// frames apart, with no kept seed of that hand within [`ClusterParams::unclaimed_margin`]
    /// frames, and spanning as many seed frames as a group needs, are one object. A tracker is
    /// right near its seed and may go wrong far from it: an object moved fast past a look-alike
    /// leaves half of each tracker on the look-alike and half on the table, so no two
    /// whole-video tracks agree and step 3c keeps nothing of it, although its seeds are the
    /// in-hand detector's answer in every frame of the grasp (partial/0). In step 4 such an
    /// object's trackers vote only within this many frames of their seed
    /// ([`ObjectGroup::vote_radius`]); step 4c finds where it lay before and after. Seeds
    /// without a side never form a run: they may be two hands' interleaved. 0 turns it off.
    pub unclaimed_gap: u32,
    /// See [`ClusterParams::unclaimed_gap`]: seeds next to a kept object's seeds of the same
    /// hand are that object's, missed by its group.
    pub unclaimed_margin: u32,
}

impl Default for ClusterParams {
    fn default() -> Self {
        Self {
            frame_eps: 0.4,
            min_samples: MinSamples::PaperPerFrame,
            track_eps: 0.4,
            track_min_samples: 2,
            track_similarity: TrackSimilarity::Jaccard,
            join_directions: true,
            noise: NoisePolicy::Distinct,
            min_group_tracks: 2,
            min_group_fraction: 0.2,
            max_hand_follow: 0.5,
            hand_follow_seeds: true,
            duplicate_share: 0.5,
            nested_share: 0.5,
            nested_min_same: 0.05,
            unclaimed_gap: 3,
            unclaimed_margin: 5,
        }
    }
}

impl ClusterParams {
    /// Every parameter within its range (NaN is out of every range), the field named.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            (0.0..=1.0).contains(&self.frame_eps) && (0.0..=1.0).contains(&self.track_eps),
            "eps must be within [0, 1] (got frame_eps {}, track_eps {})",
            self.frame_eps,
            self.track_eps
        );
        ensure!(
            self.track_min_samples >= 1,
            "track_min_samples must be at least 1"
        );
        crate::util::ensure_fractions(
            "cluster",
            &[
                ("min_group_fraction", self.min_group_fraction),
                ("max_hand_follow", self.max_hand_follow),
                ("nested_min_same", self.nested_min_same),
            ],
        )?;
        ensure!(
            self.duplicate_share >= 0.0,
            "cluster parameter duplicate_share must be at least 0 (above 1 never merges; got {})",
            self.duplicate_share
        );
        ensure!(
            self.nested_share >= 0.0,
            "cluster parameter nested_share must be at least 0 (above 1 never merges; got {})",
            self.nested_share
        );
        Ok(())
    }
}

/// Why a cluster track did not become part of an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum Discard {
    /// DBSCAN noise in step 3c: no other cluster track within eps.
    Noise { nearest_distance: f64 },
    /// Part of a group too small to be an object.
    SmallGroup { group_size: usize, needed: usize },
    /// No box in any frame.
    Empty,
    /// Part of a group that moves with a seen hand.
    FollowsHand { share: f64 },
}

/// One cluster track: a seed's joined tracks (or a single track).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Unit {
    /// Indices into `TrackSet::tracks`.
    pub tracks: Vec<u32>,
    pub seed_frame: u32,
    /// Number of elements (frames with a box) of the cluster track.
    pub size: usize,
    /// Step 3c label (`-1` noise).
    pub label: i32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub discard: Option<Discard>,
}

/// A consolidated object: a group of cluster tracks, numbered by first grasp.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectGroup {
    /// 0 = first grasped.
    pub id: u32,
    /// Indices into [`Clustering::units`].
    pub units: Vec<u32>,
    /// Earliest seed frame of the group: when the object was first grasped.
    pub first_seed_frame: u32,
    pub num_seed_frames: usize,
    /// The step-3c groups merged into this object (see [`ClusterParams::duplicate_share`]),
    /// each sorted; empty when it was one group. Step 4 counts support per part, so that a
    /// part seen only late in the video does not starve the frames before it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parts: Vec<Vec<u32>>,
    /// Set for an object of step 3d (a run of unclaimed seeds): in step 4 its trackers vote only
    /// in frames within this many of their seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vote_radius: Option<u32>,
}

/// The outcome of steps 3a–3c, kept whole so a report can show why each track went where.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Clustering {
    pub params: ClusterParams,
    pub num_frames: u32,
    pub num_seed_frames: usize,
    /// Per frame: `min_samples` used in step 3a.
    pub frame_min_samples: Vec<usize>,
    /// Per frame: `(track index, step 3a label)` for every box in that frame.
    pub frame_labels: Vec<Vec<(u32, i32)>>,
    pub units: Vec<Unit>,
    pub objects: Vec<ObjectGroup>,
    /// Wall time per step, for benchmarks and reports; not serialised (runs must be comparable).
    #[serde(skip)]
    pub timings: StageTimings,
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub validate_s: f64,
    /// Step 3a.
    pub frames_s: f64,
    /// Step 3b.
    pub cluster_tracks_s: f64,
    /// Step 3c.
    pub tracks_s: f64,
}

/// Per unit (of `num_units`): the object whose `units` hold it, if any.
fn object_of_units(objects: &[ObjectGroup], num_units: usize) -> Vec<Option<u32>> {
    let mut of = vec![None; num_units];
    for o in objects {
        for &u in &o.units {
            if let Some(x) = of.get_mut(u as usize) {
                *x = Some(o.id);
            }
        }
    }
    of
}

/// Per track (of `num_tracks`): the unit whose `tracks` hold it, if any.
fn unit_of_tracks(units: &[Unit], num_tracks: usize) -> Vec<Option<u32>> {
    let mut of = vec![None; num_tracks];
    for (u, unit) in units.iter().enumerate() {
        for &t in &unit.tracks {
            if let Some(x) = of.get_mut(t as usize) {
                *x = Some(u as u32);
            }
        }
    }
    of
}

impl Clustering {
    /// Per unit: the object it joined, if any.
    pub fn object_of_unit(&self) -> Vec<Option<u32>> {
        object_of_units(&self.objects, self.units.len())
    }

    /// Per track of a set of `num_tracks`: the unit it belongs to, if any.
    pub fn unit_of_track(&self, num_tracks: usize) -> Vec<Option<u32>> {
        unit_of_tracks(&self.units, num_tracks)
    }

    /// Step 3a label of `track` in `frame`, if it has a box there.
    pub fn label_of(&self, frame: u32, track: u32) -> Option<i32> {
        self.frame_labels
            .get(frame as usize)?
            .iter()
            .find(|(t, _)| *t == track)
            .map(|(_, l)| *l)
    }
}

/// Run steps 3a–3c.
pub fn cluster(set: &TrackSet, params: &ClusterParams) -> Result<Clustering> {
    params.validate()?;
    let t_start = std::time::Instant::now();
    set.validate()?;
    let mut timings = StageTimings {
        validate_s: t_start.elapsed().as_secs_f64(),
        ..Default::default()
    };
    let num_frames = set.video.num_frames;
    let seed_frames = set.seed_frames().len().max(1);

    // Boxes per frame: (track index, box).
    let mut per_frame: Vec<Vec<(u32, BBox)>> = vec![Vec::new(); num_frames as usize];
    for (ti, t) in set.tracks.iter().enumerate() {
        for p in &t.points {
            per_frame[p.frame as usize].push((ti as u32, p.bbox));
        }
    }
    let total_boxes: usize = per_frame.iter().map(Vec::len).sum();
    let frame_min_samples: Vec<usize> = per_frame
        .iter()
        .map(|boxes| match params.min_samples {
            MinSamples::PaperPerFrame => (boxes.len() / (2 * seed_frames)).max(1),
            MinSamples::PaperPerVideo => (total_boxes / (2 * seed_frames)).max(1),
            MinSamples::Fixed(k) => k.max(1),
        })
        .collect();

    // 3a: per-frame DBSCAN, frames in parallel.
    let iou_min = 1.0 - params.frame_eps;
    let frame_labels: Vec<Vec<(u32, i32)>> = per_frame
        .par_iter()
        .zip(frame_min_samples.par_iter())
        .map(|(boxes, &ms)| {
            let nb = box_neighbors(boxes, iou_min);
            let labels = dbscan::dbscan(&nb, ms);
            boxes.iter().map(|(t, _)| *t).zip(labels).collect()
        })
        .collect();

    timings.frames_s = t_start.elapsed().as_secs_f64() - timings.validate_s;
    // 3b: cluster tracks as element bitsets.
    let mut units = make_units(set, params.join_directions);
    let (bits, noise_counts, words) = cluster_track_bits(&frame_labels, &units, set.tracks.len());
    for (u, unit) in units.iter_mut().enumerate() {
        let ones: usize = bits[u * words..(u + 1) * words]
            .iter()
            .map(|w| w.count_ones() as usize)
            .sum();
        unit.size = ones
            + match params.noise {
                NoisePolicy::Distinct => noise_counts[u],
                NoisePolicy::Ignore => 0,
            };
    }

    timings.cluster_tracks_s =
        t_start.elapsed().as_secs_f64() - timings.validate_s - timings.frames_s;
    // 3c: DBSCAN over 1 − Jaccard.
    let n = units.len();
    let j_min = 1.0 - params.track_eps;
    let sizes: Vec<usize> = units.iter().map(|u| u.size).collect();
    let rows: Vec<(Vec<u32>, f64)> = (0..n)
        .into_par_iter()
        .map(|a| {
            let ra = &bits[a * words..(a + 1) * words];
            let mut nb = Vec::new();
            let mut nearest = f64::INFINITY;
            for b in 0..n {
                let rb = &bits[b * words..(b + 1) * words];
                let inter: usize = ra
                    .iter()
                    .zip(rb)
                    .map(|(x, y)| (x & y).count_ones() as usize)
                    .sum();
                let j = match params.track_similarity {
                    TrackSimilarity::Jaccard => {
                        let union = sizes[a] + sizes[b] - inter;
                        if union == 0 {
                            0.0
                        } else {
                            inter as f64 / union as f64
                        }
                    }
                    TrackSimilarity::Overlap { min_shared } => {
                        let m = sizes[a].min(sizes[b]);
                        if m == 0 || inter < min_shared.max(1) {
                            0.0
                        } else {
                            inter as f64 / m as f64
                        }
                    }
                };
                if j >= j_min - 1e-12 && sizes[a] > 0 && sizes[b] > 0 {
                    nb.push(b as u32);
                }
                if b != a {
                    nearest = nearest.min(1.0 - j);
                }
            }
            (nb, nearest)
        })
        .collect();
    let lists: Vec<Vec<u32>> = rows.iter().map(|(nb, _)| nb.clone()).collect();
    let labels = dbscan::dbscan(&Neighborhoods::from_lists(&lists), params.track_min_samples);

    timings.tracks_s = t_start.elapsed().as_secs_f64()
        - timings.validate_s
        - timings.frames_s
        - timings.cluster_tracks_s;
    // Groups, size filter, numbering by first grasp.
    let num_groups = dbscan::num_clusters(&labels);
    let mut groups: Vec<Vec<u32>> = vec![Vec::new(); num_groups];
    for (u, &l) in labels.iter().enumerate() {
        units[u].label = l;
        if sizes[u] == 0 {
            units[u].discard = Some(Discard::Empty);
        } else if l == NOISE {
            units[u].discard = Some(Discard::Noise {
                nearest_distance: rows[u].1,
            });
        } else {
            groups[l as usize].push(u as u32);
        }
    }
    let largest = groups.iter().map(Vec::len).max().unwrap_or(0);
    let needed = params
        .min_group_tracks
        .max((params.min_group_fraction * largest as f64).ceil() as usize);
    let mut kept: Vec<Vec<u32>> = Vec::new();
    for g in groups {
        let seeds = g.iter().map(|&u| units[u as usize].seed_frame);
        let span = seeds.clone().min().zip(seeds.max());
        let (all, within) = hand_follow_share(set, &units, &g, &frame_labels, span);
        let follow = if params.hand_follow_seeds {
            all.max(within)
        } else {
            all
        };
        if follow >= params.max_hand_follow {
            for &u in &g {
                units[u as usize].discard = Some(Discard::FollowsHand { share: follow });
            }
        } else if g.len() < needed {
            for &u in &g {
                units[u as usize].discard = Some(Discard::SmallGroup {
                    group_size: g.len(),
                    needed,
                });
            }
        } else {
            kept.push(g);
        }
    }
    let kept = merge_duplicates(kept, set, &units, &frame_labels, params);
    let mut objects: Vec<ObjectGroup> = kept
        .into_iter()
        .map(|(g, parts)| {
            let mut seeds: Vec<u32> = g.iter().map(|&u| units[u as usize].seed_frame).collect();
            seeds.sort_unstable();
            seeds.dedup();
            ObjectGroup {
                id: 0,
                first_seed_frame: seeds[0],
                num_seed_frames: seeds.len(),
                units: g,
                parts,
                vote_radius: None,
            }
        })
        .collect();
    objects.extend(unclaimed_runs(set, &mut units, &objects, needed, params));
    objects.sort_by_key(|o| (o.first_seed_frame, o.units[0]));
    for (i, o) in objects.iter_mut().enumerate() {
        o.id = i as u32;
    }

    Ok(Clustering {
        params: params.clone(),
        num_frames,
        num_seed_frames: seed_frames,
        frame_min_samples,
        frame_labels,
        units,
        objects,
        timings,
    })
}

/// Step 3d ([`ClusterParams::unclaimed_gap`]): objects made of runs of one hand's discarded
/// seeds. Their units are taken out of the discarded (`discard` cleared, the 3c label kept).
fn unclaimed_runs(
    set: &TrackSet,
    units: &mut [Unit],
    objects: &[ObjectGroup],
    needed: usize,
    params: &ClusterParams,
) -> Vec<ObjectGroup> {
    let (gap, margin) = (params.unclaimed_gap, params.unclaimed_margin);
    if gap == 0 {
        return Vec::new();
    }
    let kept: Vec<bool> = object_of_units(objects, units.len())
        .iter()
        .map(Option::is_some)
        .collect();
    let hand_of = |u: &Unit| set.tracks[u.tracks[0] as usize].seed.hand;
    let mut out = Vec::new();
    // Seeds without a side may be two hands' (or clicks on two objects) interleaved in time.
    for hand in [Some(Side::Left), Some(Side::Right)] {
        // (seed frame, unit) of the hand's noise and small-group seeds, in frame order; seeds
        // on the hand itself ([`Discard::FollowsHand`]) never make an object.
        let mut seeds: Vec<(u32, u32)> = units
            .iter()
            .enumerate()
            .filter(|(u, unit)| {
                !kept[*u]
                    && hand_of(unit) == hand
                    && matches!(
                        unit.discard,
                        Some(Discard::Noise { .. } | Discard::SmallGroup { .. })
                    )
            })
            .map(|(u, unit)| (unit.seed_frame, u as u32))
            .collect();
        seeds.sort_unstable();
        let kept_frames: Vec<u32> = units
            .iter()
            .enumerate()
            .filter(|(u, unit)| kept[*u] && hand_of(unit) == hand)
            .map(|(_, unit)| unit.seed_frame)
            .collect();
        for run in seeds.chunk_by(|a, b| b.0 <= a.0 + gap) {
            let (first, last) = (run[0].0, run[run.len() - 1].0);
            let mut frames: Vec<u32> = run.iter().map(|s| s.0).collect();
            frames.dedup();
            let near_kept = kept_frames
                .iter()
                .any(|&f| f + margin >= first && f <= last + margin);
            tracing::debug!(
                "unclaimed run of {hand:?} seeds, frames {first}-{last}: {} seed frames \
                 ({needed} needed), kept seed within {margin} frames: {near_kept}",
                frames.len()
            );
            if frames.len() < needed || near_kept {
                continue;
            }
            let g: Vec<u32> = run.iter().map(|s| s.1).collect();
            for &u in &g {
                units[u as usize].discard = None;
            }
            out.push(ObjectGroup {
                id: 0,
                first_seed_frame: first,
                num_seed_frames: frames.len(),
                units: g,
                parts: Vec::new(),
                vote_radius: Some(gap),
            });
        }
    }
    out
}

/// Frames two groups must share before their labels are compared.
const MIN_SHARED_FRAMES: usize = 5;
/// Frames two groups must share before their boxes' nesting is trusted: a short stretch in
/// which one object rests on another nests them too.
const MIN_NESTED_FRAMES: usize = 20;

/// Share of the smaller box that must lie inside the larger for two boxes to nest.
pub const NESTED_COVER: f32 = 0.8;

/// Joins groups that claim the same step-3a cluster in at least `duplicate_share` of their
/// shared frames, or whose consensus boxes nest in at least `nested_share` of them (see
/// [`ClusterParams::duplicate_share`], [`ClusterParams::nested_share`]). Returns each object's
/// units (sorted) and, when several groups made it, those groups.
fn merge_duplicates(
    groups: Vec<Vec<u32>>,
    set: &TrackSet,
    units: &[Unit],
    frame_labels: &[Vec<(u32, i32)>],
    params: &ClusterParams,
) -> Vec<(Vec<u32>, Vec<Vec<u32>>)> {
    let (share, nested_share) = (params.duplicate_share, params.nested_share);
    if groups.len() < 2 || (share > 1.0 && nested_share > 1.0) {
        return groups.into_iter().map(|g| (g, Vec::new())).collect();
    }
    let consensus: Vec<Vec<Option<(i32, BBox)>>> = groups
        .iter()
        .map(|g| group_consensus(set, units, g, frame_labels))
        .collect();
    let mut root: Vec<usize> = (0..groups.len()).collect();
    fn find(root: &mut [usize], mut i: usize) -> usize {
        while root[i] != i {
            root[i] = root[root[i]];
            i = root[i];
        }
        i
    }
    for a in 0..groups.len() {
        for b in a + 1..groups.len() {
            let (mut both, mut same, mut nested) = (0usize, 0usize, 0usize);
            for (x, y) in consensus[a].iter().zip(&consensus[b]) {
                if let (Some((lx, bx)), Some((ly, by))) = (x, y) {
                    both += 1;
                    same += usize::from(lx == ly);
                    let smaller = bx.area().min(by.area());
                    nested += usize::from(bx.intersection(by) >= NESTED_COVER * smaller);
                }
            }
            tracing::debug!(
                "groups {a} and {b}: {both} shared frames, same step-3a cluster in {same}, \
                 nested boxes in {nested}"
            );
            let join = both >= MIN_SHARED_FRAMES
                && (same as f64 >= share * both as f64
                    || (both >= MIN_NESTED_FRAMES
                        && nested as f64 >= nested_share * both as f64
                        && same as f64 >= params.nested_min_same * both as f64));
            if join {
                let (ra, rb) = (find(&mut root, a), find(&mut root, b));
                root[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut merged: Vec<Vec<Vec<u32>>> = vec![Vec::new(); groups.len()];
    for (i, mut g) in groups.into_iter().enumerate() {
        g.sort_unstable();
        let r = find(&mut root, i);
        merged[r].push(g);
    }
    merged
        .into_iter()
        .filter(|parts| !parts.is_empty())
        .map(|parts| {
            let mut all: Vec<u32> = parts.concat();
            all.sort_unstable();
            (all, if parts.len() > 1 { parts } else { Vec::new() })
        })
        .collect()
}

/// Per track of `set`: whether it belongs to group `g` (a list of units).
fn group_tracks(set: &TrackSet, units: &[Unit], g: &[u32]) -> Vec<bool> {
    let mut in_group = vec![false; set.tracks.len()];
    for &u in g {
        for &t in &units[u as usize].tracks {
            in_group[t as usize] = true;
        }
    }
    in_group
}

/// Per frame, the most common non-noise step-3a label among group `g`'s boxes (ties: the
/// smaller label) and the mean of the group's boxes with that label, or `None` where it has no
/// such box.
fn group_consensus(
    set: &TrackSet,
    units: &[Unit],
    g: &[u32],
    frame_labels: &[Vec<(u32, i32)>],
) -> Vec<Option<(i32, BBox)>> {
    let in_group = group_tracks(set, units, g);
    frame_labels
        .iter()
        .enumerate()
        .map(|(f, fl)| {
            let mine = || fl.iter().filter(|(t, _)| in_group[*t as usize]);
            let (label, _) = dbscan::mode(mine().map(|(_, l)| *l))?;
            let boxes: Vec<BBox> = mine()
                .filter(|(_, l)| *l == label)
                .filter_map(|(t, _)| set.tracks[*t as usize].point_at(f as u32).map(|p| p.bbox))
                .collect();
            Some((label, mean_box(&boxes)?))
        })
        .collect()
}

/// Corner-wise mean of `boxes`; `None` for none.
fn mean_box(boxes: &[BBox]) -> Option<BBox> {
    if boxes.is_empty() {
        return None;
    }
    let k = boxes.len() as f32;
    Some(boxes.iter().fold(BBox::default(), |a, b| {
        BBox::new(
            a.x0 + b.x0 / k,
            a.y0 + b.y0 / k,
            a.x1 + b.x1 / k,
            a.y1 + b.y1 / k,
        )
    }))
}

/// Share of the frames where group `g` has boxes in which its consensus box (the mean of its
/// boxes in the most common step-3a cluster) has IoU ≥ 0.5 with a seen hand: over all of them,
/// and over those within `span` (first and last frame; none: no frame).
fn hand_follow_share(
    set: &TrackSet,
    units: &[Unit],
    g: &[u32],
    frame_labels: &[Vec<(u32, i32)>],
    span: Option<(u32, u32)>,
) -> (f64, f64) {
    if set.hands.is_empty() {
        return (0.0, 0.0);
    }
    let mut hands: Vec<Vec<BBox>> = vec![Vec::new(); frame_labels.len()];
    for h in &set.hands {
        hands[h.frame as usize].push(h.bbox);
    }
    let in_group = group_tracks(set, units, g);
    // (frames, following) over all frames and within the span.
    let (mut all, mut within) = ((0usize, 0usize), (0usize, 0usize));
    for (f, fl) in frame_labels.iter().enumerate() {
        let inside = span.is_some_and(|(a, b)| (a..=b).contains(&(f as u32)));
        let mine: Vec<(u32, i32)> = fl
            .iter()
            .copied()
            .filter(|(t, _)| in_group[*t as usize])
            .collect();
        if mine.is_empty() {
            continue;
        }
        let mut labels: Vec<i32> = mine.iter().map(|m| m.1).collect();
        labels.sort_unstable();
        let (mut best, mut best_n, mut i) = (labels[0], 0, 0);
        while i < labels.len() {
            let n = labels[i..].iter().take_while(|l| **l == labels[i]).count();
            if n > best_n {
                (best, best_n) = (labels[i], n);
            }
            i += n;
        }
        let boxes: Vec<BBox> = mine
            .iter()
            .filter(|m| m.1 == best)
            .filter_map(|m| set.tracks[m.0 as usize].point_at(f as u32).map(|p| p.bbox))
            .collect();
        let mean = mean_box(&boxes).unwrap_or_default();
        let on_hand = usize::from(hands[f].iter().any(|h| h.iou(&mean) >= 0.5));
        all = (all.0 + 1, all.1 + on_hand);
        if inside {
            within = (within.0 + 1, within.1 + on_hand);
        }
    }
    let share = |(frames, following): (usize, usize)| {
        if frames == 0 {
            0.0
        } else {
            following as f64 / frames as f64
        }
    };
    (share(all), share(within))
}

/// Neighbourhoods under IoU ≥ `iou_min`.
///
/// Prunes with a sweep over boxes sorted by `x0`: a 2-D IoU never exceeds the 1-D IoU of the
/// x-intervals (nor of the y-intervals), so `b` can only be a neighbour of `a` if their x-overlap
/// is at least `iou_min × width(a)`, and likewise in y.
fn box_neighbors(boxes: &[(u32, BBox)], iou_min: f64) -> Neighborhoods {
    let n = boxes.len();
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_by(|&a, &b| boxes[a as usize].1.x0.total_cmp(&boxes[b as usize].1.x0));
    let sorted: Vec<[f32; 5]> = order
        .iter()
        .map(|&i| {
            let b = &boxes[i as usize].1;
            [b.x0, b.y0, b.x1, b.y1, b.area()]
        })
        .collect();
    let tau = iou_min as f32;
    let mut pairs: Vec<(u32, u32)> = Vec::new();
    for (k, a) in sorted.iter().enumerate() {
        let reach = a[2] - tau * (a[2] - a[0]);
        let min_dy = tau * (a[3] - a[1]);
        for (m, b) in sorted[k + 1..].iter().enumerate() {
            if b[0] > reach {
                break;
            }
            let iy = a[3].min(b[3]) - a[1].max(b[1]);
            if iy < min_dy {
                continue;
            }
            let ix = a[2].min(b[2]) - b[0];
            if ix <= 0.0 {
                continue;
            }
            let inter = ix * iy;
            let union = a[4] + b[4] - inter;
            if union > 0.0 && (inter / union) as f64 >= iou_min - 1e-9 {
                pairs.push((order[k], order[k + 1 + m]));
            }
        }
    }
    Neighborhoods::from_pairs(n, &pairs)
}

fn make_units(set: &TrackSet, join: bool) -> Vec<Unit> {
    let unit = |tracks: Vec<u32>, seed_frame: u32| Unit {
        tracks,
        seed_frame,
        size: 0,
        label: NOISE,
        discard: None,
    };
    if !join {
        return set
            .tracks
            .iter()
            .enumerate()
            .map(|(i, t)| unit(vec![i as u32], t.seed.frame))
            .collect();
    }
    let mut by_seed: std::collections::BTreeMap<u32, Vec<u32>> = Default::default();
    for (i, t) in set.tracks.iter().enumerate() {
        by_seed.entry(t.seed.index).or_default().push(i as u32);
    }
    by_seed
        .into_values()
        .map(|tracks| {
            let seed_frame = set.tracks[tracks[0] as usize].seed.frame;
            unit(tracks, seed_frame)
        })
        .collect()
}

/// Bitset per unit over the global (frame, label) element ids, and the number of noise boxes per
/// unit (each a distinct element, see [`NoisePolicy`]). Returns `(bits, noise_counts, words)`.
fn cluster_track_bits(
    frame_labels: &[Vec<(u32, i32)>],
    units: &[Unit],
    num_tracks: usize,
) -> (Vec<u64>, Vec<usize>, usize) {
    // Every track is in a unit ([`make_units`]).
    let unit_of_track = unit_of_tracks(units, num_tracks);
    // Global element id = offset of the frame + label.
    let mut offsets = Vec::with_capacity(frame_labels.len());
    let mut total = 0usize;
    for fl in frame_labels {
        offsets.push(total);
        total += fl
            .iter()
            .map(|(_, l)| (*l + 1).max(0) as usize)
            .max()
            .unwrap_or(0);
    }
    let words = total.div_ceil(64).max(1);
    let mut bits = vec![0u64; units.len() * words];
    let mut noise_counts = vec![0usize; units.len()];
    for (f, fl) in frame_labels.iter().enumerate() {
        // A joined unit may have two boxes in its seed frame; count its noise there once.
        let mut noisy_units: Vec<u32> = Vec::new();
        for &(t, l) in fl {
            let Some(u) = unit_of_track.get(t as usize).copied().flatten() else {
                continue;
            };
            let u = u as usize;
            if l == NOISE {
                noisy_units.push(u as u32);
            } else {
                let e = offsets[f] + l as usize;
                bits[u * words + e / 64] |= 1 << (e % 64);
            }
        }
        noisy_units.sort_unstable();
        noisy_units.dedup();
        for u in noisy_units {
            noise_counts[u as usize] += 1;
        }
    }
    (bits, noise_counts, words)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_map_to_their_object_and_ids_past_the_end_are_ignored() {
        let group = |id: u32, units: Vec<u32>| ObjectGroup {
            id,
            units,
            first_seed_frame: 0,
            num_seed_frames: 1,
            parts: Vec::new(),
            vote_radius: None,
        };
        let objects = [group(1, vec![0, 3]), group(0, vec![2, 9])];
        assert_eq!(
            object_of_units(&objects, 5),
            [Some(1), None, Some(0), Some(1), None]
        );
    }

    #[test]
    fn sweep_neighbors_equal_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let boxes: Vec<(u32, BBox)> = (0..120)
                .map(|i| {
                    let x = rng.random_range(0.0..100.0f32);
                    let y = rng.random_range(0.0..100.0f32);
                    let w = rng.random_range(2.0..30.0f32);
                    let h = rng.random_range(2.0..30.0f32);
                    (i, BBox::new(x, y, x + w, y + h))
                })
                .collect();
            let fast = box_neighbors(&boxes, 0.6);
            for a in 0..boxes.len() {
                let mut row = fast.of(a).to_vec();
                row.sort_unstable();
                let brute: Vec<u32> = (0..boxes.len())
                    .filter(|&b| a == b || boxes[a].1.iou(&boxes[b].1) as f64 >= 0.6 - 1e-9)
                    .map(|b| b as u32)
                    .collect();
                assert_eq!(row, brute);
            }
        }
    }
}
