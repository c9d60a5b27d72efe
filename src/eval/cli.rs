//! `showtell eval` and `showtell eval-vos`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use super::cocoeval::{CocoEvalResult, Params, evaluate, format_table};
use super::vos;
use crate::coco::{CocoGt, load_results};
use crate::util;

/// COCO bbox metrics identical to pycocotools, plus P/R/F1 averaged over IoU .5:.95.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// COCO ground-truth JSON (`images`, `annotations`, `categories`).
    #[arg(long)]
    pub gt: PathBuf,
    /// COCO results JSON: a list of `{image_id, category_id, bbox: [x, y, w, h], score}`.
    #[arg(long)]
    pub results: PathBuf,
    /// Detections scoring at least this count for precision / recall / F1 (AP uses all).
    #[arg(long, default_value_t = 0.5)]
    pub score_threshold: f64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// DAVIS J (region IoU) and F (boundary) for `<root>/<sequence>/NNNNN.png` mask folders.
#[derive(clap::Args, Debug)]
pub struct EvalVosArgs {
    /// Ground-truth root: one folder of PNG masks per sequence.
    #[arg(long)]
    pub gt: PathBuf,
    /// Prediction root with the same layout and file names.
    #[arg(long)]
    pub pred: PathBuf,
    /// Comma-separated sequences to evaluate (default: every folder under --gt).
    #[arg(long, value_delimiter = ',')]
    pub sequences: Option<Vec<String>>,
    /// Print `{"<sequence>": {"J_mean": …, "F_mean": …, "JF_mean": …, …}, …}` instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write per-frame scores as CSV (`sequence,frame,J,F`).
    #[arg(long)]
    pub per_frame: Option<PathBuf>,
}

#[derive(Serialize)]
struct InputFile {
    path: String,
    sha256: String,
}

impl InputFile {
    fn new(path: &Path) -> Result<Self> {
        Ok(Self {
            path: path.display().to_string(),
            sha256: util::sha256_file(path)?,
        })
    }
}

#[derive(Serialize)]
struct Inputs {
    gt: InputFile,
    results: InputFile,
}

#[derive(Serialize)]
struct EvalJson<'a> {
    #[serde(flatten)]
    result: &'a CocoEvalResult,
    inputs: Inputs,
    showtell_version: &'static str,
}

pub fn run_eval(a: EvalArgs) -> Result<()> {
    let gt = CocoGt::load(&a.gt)?;
    let dets = load_results(&a.results, &gt)?;
    let params = Params {
        score_threshold: a.score_threshold,
        ..Params::default()
    };
    let result = evaluate(&gt, &dets, &params)?;
    if a.json {
        let out = EvalJson {
            result: &result,
            inputs: Inputs {
                gt: InputFile::new(&a.gt)?,
                results: InputFile::new(&a.results)?,
            },
            showtell_version: env!("CARGO_PKG_VERSION"),
        };
        println!(
            "{}",
            serde_json::to_string_pretty(&out).context("serialising the result")?
        );
    } else {
        println!(
            "{} images, {} categories, {} GT ({} crowd), {} detections",
            result.counts.images,
            result.counts.categories,
            result.counts.gt,
            result.counts.gt_crowd,
            result.counts.detections
        );
        print!("{}", format_table(&result));
    }
    Ok(())
}

pub fn run_eval_vos(a: EvalVosArgs) -> Result<()> {
    let sequences = match &a.sequences {
        Some(s) => s.iter().map(|x| x.trim().to_string()).collect(),
        None => vos::list_sequences(&a.gt)?,
    };
    let mut total = 0u64;
    for s in &sequences {
        total += vos::list_frames(&a.gt.join(s))?.len() as u64;
    }
    let pb = util::progress(total, "eval-vos");
    let reports = vos::evaluate_dirs(&a.gt, &a.pred, &sequences, || pb.inc(1))?;
    pb.finish_and_clear();
    if let Some(path) = &a.per_frame {
        util::atomic_write(path, vos::per_frame_csv(&reports).as_bytes())?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&vos::stats_map(&reports))
                .context("serialising the result")?
        );
        return Ok(());
    }
    println!(
        "{:<16} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "sequence",
        "frames",
        "J_mean",
        "J_recall",
        "J_decay",
        "F_mean",
        "F_recall",
        "F_decay",
        "J&F"
    );
    let row = |name: &str, n: String, v: [f64; 7]| {
        println!(
            "{name:<16} {n:>6} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
            v[0], v[1], v[2], v[3], v[4], v[5], v[6]
        );
    };
    let mut mean = [0.0f64; 7];
    for r in &reports {
        let s = &r.eval.stats;
        let v = [
            s.j_mean, s.j_recall, s.j_decay, s.f_mean, s.f_recall, s.f_decay, s.jf_mean,
        ];
        row(&r.sequence, s.n_frames.to_string(), v);
        mean.iter_mut()
            .zip(v)
            .for_each(|(m, x)| *m += x / reports.len() as f64);
    }
    if reports.len() > 1 {
        row("mean", String::new(), mean);
    }
    println!("(means over each sequence's frames except the first and last, as DAVIS does)");
    Ok(())
}
