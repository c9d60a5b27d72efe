//! Exact DBSCAN over precomputed neighbourhoods.
//!
//! Written here because SODC clusters under non-metric distances (1 − IoU of boxes, 1 − Jaccard
//! of cluster tracks) given as neighbour lists or a matrix, which no well-kept crate accepts
//! directly (linfa needs a point type and an index, petal assumes a metric). The expansion order
//! is scikit-learn's (`dbscan_inner`), so border points land in the same cluster as there and
//! labels agree exactly with the reference used by the paper's code.

/// Label of a point DBSCAN calls noise.
pub const NOISE: i32 = -1;

/// Neighbour lists in one flat buffer (CSR): per-frame clustering builds tens of thousands of
/// them, and one allocation per list dominated its run time.
#[derive(Clone, Debug, Default)]
pub struct Neighborhoods {
    offsets: Vec<u32>,
    items: Vec<u32>,
}

impl Neighborhoods {
    /// From unordered pairs `(a, b)`, `a != b`, each listed once; every point is its own neighbour.
    pub fn from_pairs(n: usize, pairs: &[(u32, u32)]) -> Self {
        let mut deg = vec![1u32; n];
        for &(a, b) in pairs {
            deg[a as usize] += 1;
            deg[b as usize] += 1;
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0u32);
        for d in &deg {
            offsets.push(offsets.last().copied().unwrap_or(0) + d);
        }
        let mut fill: Vec<u32> = offsets[..n].to_vec();
        let mut items = vec![0u32; offsets[n] as usize];
        for i in 0..n {
            items[fill[i] as usize] = i as u32;
            fill[i] += 1;
        }
        for &(a, b) in pairs {
            items[fill[a as usize] as usize] = b;
            fill[a as usize] += 1;
            items[fill[b as usize] as usize] = a;
            fill[b as usize] += 1;
        }
        Self { offsets, items }
    }

    pub fn from_lists(lists: &[Vec<u32>]) -> Self {
        let mut offsets = Vec::with_capacity(lists.len() + 1);
        offsets.push(0u32);
        let mut items = Vec::new();
        for l in lists {
            items.extend_from_slice(l);
            offsets.push(items.len() as u32);
        }
        Self { offsets, items }
    }

    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn of(&self, i: usize) -> &[u32] {
        &self.items[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }
}

/// Cluster the points of `nb`. Each neighbourhood lists every point within eps, including the
/// point itself (as scikit-learn's radius query does); a point is core when it has at least
/// `min_samples` such neighbours. Returns a label per point: clusters numbered from 0 in order
/// of their lowest core point, [`NOISE`] for noise.
///
/// Same result as scikit-learn's `dbscan_inner`: clusters are expanded one at a time in index
/// order, so a border point joins the first cluster that reaches it. Points are labelled when
/// pushed rather than when popped, which visits each once without changing any label.
pub fn dbscan(nb: &Neighborhoods, min_samples: usize) -> Vec<i32> {
    let n = nb.len();
    let is_core: Vec<bool> = (0..n).map(|i| nb.of(i).len() >= min_samples).collect();
    let mut labels = vec![NOISE; n];
    let mut label = 0i32;
    let mut stack: Vec<u32> = Vec::new();
    for start in 0..n {
        if labels[start] != NOISE || !is_core[start] {
            continue;
        }
        labels[start] = label;
        stack.push(start as u32);
        while let Some(i) = stack.pop() {
            if !is_core[i as usize] {
                continue;
            }
            for &v in nb.of(i as usize) {
                if labels[v as usize] == NOISE {
                    labels[v as usize] = label;
                    stack.push(v);
                }
            }
        }
        label += 1;
    }
    labels
}

/// DBSCAN over a dense row-major `n × n` distance matrix; neighbours are points at distance ≤ eps.
pub fn dbscan_matrix(dist: &[f64], n: usize, eps: f64, min_samples: usize) -> Vec<i32> {
    assert_eq!(dist.len(), n * n, "distance matrix must be n × n");
    let neighbors: Vec<Vec<u32>> = (0..n)
        .map(|i| {
            (0..n)
                .filter(|&j| dist[i * n + j] <= eps)
                .map(|j| j as u32)
                .collect()
        })
        .collect();
    dbscan(&Neighborhoods::from_lists(&neighbors), min_samples)
}

/// Number of clusters in a label vector.
pub fn num_clusters(labels: &[i32]) -> usize {
    labels
        .iter()
        .copied()
        .max()
        .map_or(0, |m| (m + 1).max(0) as usize)
}

/// Most common non-noise label and its count; ties go to the smaller label.
pub fn mode(labels: impl Iterator<Item = i32>) -> Option<(i32, usize)> {
    let mut v: Vec<i32> = labels.filter(|l| *l != NOISE).collect();
    v.sort_unstable();
    let mut best: Option<(i32, usize)> = None;
    let mut i = 0;
    while i < v.len() {
        let j = v[i..].iter().take_while(|x| **x == v[i]).count();
        if best.is_none_or(|(_, n)| j > n) {
            best = Some((v[i], j));
        }
        i += j;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_prefers_count_then_smaller_label() {
        assert_eq!(mode([3, 1, 3, -1, -1, -1, 1].into_iter()), Some((1, 2)));
        assert_eq!(mode([2, 2, 5].into_iter()), Some((2, 2)));
        assert_eq!(mode([-1, -1].into_iter()), None);
    }

    #[derive(serde::Deserialize)]
    struct Case {
        eps: f64,
        min_samples: usize,
        n: usize,
        dist: Vec<f64>,
        labels: Vec<i32>,
    }

    #[derive(serde::Deserialize)]
    struct Fixture {
        cases: Vec<Case>,
    }

    /// Labels identical to scikit-learn's DBSCAN(metric="precomputed") on random data
    /// (fixture from scripts/dbscan_reference.py), including border-point assignment.
    #[test]
    fn matches_scikit_learn_on_random_data() {
        let text = include_str!("../../tests/fixtures/dbscan/cases.json");
        let fx: Fixture = serde_json::from_str(text).unwrap();
        assert!(fx.cases.len() >= 20);
        let mut noise_seen = false;
        for (k, c) in fx.cases.iter().enumerate() {
            let got = dbscan_matrix(&c.dist, c.n, c.eps, c.min_samples);
            assert_eq!(got, c.labels, "case {k}");
            noise_seen |= got.contains(&NOISE);
        }
        assert!(noise_seen, "fixtures should exercise noise points");
    }

    #[test]
    fn chain_and_noise() {
        // 0-1-2 chained within eps, 3 isolated.
        let nb = Neighborhoods::from_pairs(4, &[(0, 1), (1, 2)]);
        assert_eq!(dbscan(&nb, 2), vec![0, 0, 0, NOISE]);
        // With min_samples 3 only point 1 is core; 0 and 2 are its border points.
        assert_eq!(dbscan(&nb, 3), vec![0, 0, 0, NOISE]);
        assert_eq!(dbscan(&nb, 4), vec![NOISE; 4]);
        assert_eq!(num_clusters(&dbscan(&nb, 1)), 2);
    }
}
