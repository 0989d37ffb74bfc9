//! nuScenes mAP on resampled validation samples, for the evidence report's paired intervals
//! (docs/EVIDENCE.md, "Statistics").
//!
//! The devkit's greedy matching decides each prediction's outcome from its own sample alone
//! ([`match_class`]), so the outcomes are computed once; a resample then only reweights samples.
//! A sample drawn `w` times contributes `w` copies of each of its predictions, one after the other
//! in the sorted order, and `w` times its ground-truth count: exactly what the evaluator computes on
//! the resampled set with the copies renamed (the test checks this), without matching again.
//! With every weight 1 the result is [`super::evaluate`]'s mAP, bit for bit.
use super::accumulate::{match_class, sorted_predictions, Outcome, NELEM};
use super::metrics::{calc_ap_of, prepare};
use super::{DetectionConfig, EvalBox, GroundTruth, Submission};
use crate::eval::numpy::{interp, linspace, mean};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// One class at one threshold: counted GT per sample and the TP / FP predictions in sorted order
/// (ignored predictions left out): prediction k is of sample `sample[k]`, a true positive when
/// `tp[k]` is 1. Two flat arrays, so that a stored table is small.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Curve {
    npos: Vec<u32>,
    sample: Vec<u32>,
    tp: Vec<u8>,
}

/// What `eval nuscenes --matches` writes (`sample_matches.json.gz`): the table of every counted box
/// (`all`) and, with `--by visibility`, one a GT visibility token (`visibility_1` … `visibility_4`,
/// counted as [`super::metrics::evaluate_by_visibility`] counts them).
pub type MatchSets = std::collections::BTreeMap<String, SampleMatches>;

/// The name of one visibility bucket's table in [`MatchSets`].
pub fn visibility_set(token: u8) -> String {
    format!("visibility_{token}")
}

/// Read [`MatchSets`] (gzipped JSON), each table checked whole.
pub fn read_sets(path: &std::path::Path) -> Result<MatchSets> {
    let bytes = crate::util::files::read_decompressed(path)?;
    let sets: MatchSets = serde_json::from_slice(&bytes).map_err(|e| Error::data(path, format!("not a sample-matches file: {e}")))?;
    for (name, m) in &sets {
        m.check(path, name)?;
    }
    Ok(sets)
}

/// Store [`MatchSets`] as gzipped JSON, atomically.
pub fn write_sets(path: &std::path::Path, sets: &MatchSets) -> Result<()> {
    crate::util::files::write_json_gz_atomic(path, sets)
}

/// The matching outcomes of one evaluation, by validation sample. Serializable: `eval nuscenes
/// --matches` stores them (`sample_matches.json.gz`), so that a bootstrap needs neither the
/// submission nor the ground truth again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleMatches {
    /// Sample tokens (the ground truth's, sorted); weights are indexed like this.
    pub samples: Vec<String>,
    min_recall: f64,
    min_precision: f64,
    /// Per class, per distance threshold.
    curves: Vec<Vec<Curve>>,
}

impl SampleMatches {
    /// Match `sub` against `gt` after the devkit's checks and filters, counting the boxes `counted`
    /// accepts (all: the plain mAP; one visibility token: that bucket's, as
    /// [`super::metrics::evaluate_by_visibility`]).
    pub fn new(
        gt: &GroundTruth,
        sub: &Submission,
        cfg: &DetectionConfig,
        counted: &(dyn Fn(&EvalBox) -> bool + Sync),
    ) -> Result<SampleMatches> {
        let p = prepare(gt, sub, cfg)?;
        let samples: Vec<String> = gt.samples.keys().cloned().collect();
        let index: HashMap<&str, u32> = samples.iter().enumerate().map(|(i, s)| (s.as_str(), i as u32)).collect();
        let curves = cfg
            .classes()
            .map(|c| {
                let sorted = sorted_predictions(&p.pred, &sub.sample_order, c);
                cfg.dist_ths
                    .iter()
                    .map(|&t| {
                        let m = match_class(&p.gt, &sorted, c, t, counted);
                        let mut npos = vec![0u32; samples.len()];
                        for (token, boxes) in &p.gt {
                            npos[index[token.as_str()] as usize] =
                                boxes.iter().filter(|b| b.detection_name == c && counted(b)).count() as u32;
                        }
                        let (sample, tp) = sorted
                            .iter()
                            .zip(&m.outcomes)
                            .filter_map(|(b, o)| match o {
                                Outcome::Tp(_) => Some((index[b.sample_token.as_str()], 1u8)),
                                Outcome::Fp => Some((index[b.sample_token.as_str()], 0u8)),
                                Outcome::Ignored => None,
                            })
                            .unzip();
                        Curve { npos, sample, tp }
                    })
                    .collect()
            })
            .collect();
        Ok(SampleMatches { samples, min_recall: cfg.min_recall, min_precision: cfg.min_precision, curves })
    }

    /// Whether a stored table is whole: every curve has a GT count per sample, one outcome per
    /// prediction, sample indices in range and outcomes 0 / 1 (the error names `path` and `set`).
    fn check(&self, path: &std::path::Path, set: &str) -> Result<()> {
        let n = self.samples.len();
        for (k, ths) in self.curves.iter().enumerate() {
            for (t, c) in ths.iter().enumerate() {
                let bad = if c.npos.len() != n {
                    Some(format!("{} GT counts for {n} samples", c.npos.len()))
                } else if c.sample.len() != c.tp.len() {
                    Some(format!("{} predictions but {} outcomes", c.sample.len(), c.tp.len()))
                } else if c.sample.iter().any(|&s| s as usize >= n) {
                    Some(format!("a sample index ≥ {n}"))
                } else if c.tp.iter().any(|&v| v > 1) {
                    Some("an outcome other than 0 / 1".to_string())
                } else {
                    None
                };
                if let Some(msg) = bad {
                    return Err(Error::data(path, format!("table {set:?}, class {k}, threshold {t}: {msg}")));
                }
            }
        }
        Ok(())
    }

    /// mAP with sample `i` counted `weights[i]` times (None: every sample once).
    pub fn mean_ap(&self, weights: Option<&[u32]>) -> f64 {
        let per_class: Vec<f64> =
            self.curves.iter().map(|ths| mean(&ths.iter().map(|c| self.ap(c, weights)).collect::<Vec<_>>())).collect();
        mean(&per_class)
    }

    fn ap(&self, c: &Curve, weights: Option<&[u32]>) -> f64 {
        let w = |s: u32| weights.map_or(1, |w| w[s as usize]);
        let npos: u64 = c.npos.iter().enumerate().map(|(s, &n)| n as u64 * w(s as u32) as u64).sum();
        let preds = || c.sample.iter().zip(&c.tp).map(|(&s, &tp)| (s, tp == 1));
        if npos == 0 || !preds().any(|(s, tp)| tp && w(s) > 0) {
            return 0.0; // the devkit's no_predictions(): precision 0
        }
        let (mut ctp, mut cfp) = (0u64, 0u64);
        let mut prec = Vec::with_capacity(c.sample.len());
        let mut rec = Vec::with_capacity(c.sample.len());
        for (s, tp) in preds() {
            for _ in 0..w(s) {
                if tp {
                    ctp += 1;
                } else {
                    cfp += 1;
                }
                prec.push(ctp as f64 / (cfp as f64 + ctp as f64));
                rec.push(ctp as f64 / npos as f64);
            }
        }
        let precision = interp(&linspace(0.0, 1.0, NELEM), &rec, &prec, None, Some(0.0));
        calc_ap_of(&precision, self.min_recall, self.min_precision)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::nuscenes::{evaluate, SampleInfo};

    /// A scenario with predictions near some GT boxes, others far (FP) and some GT missed.
    fn scenario() -> (GroundTruth, Submission) {
        crate::eval::nuscenes::tests::random_scenario(12, 7)
    }

    /// The scenario resampled the slow way: sample `i` copied `w[i]` times under new tokens.
    fn physically_resampled(gt: &GroundTruth, sub: &Submission, w: &[u32], samples: &[String]) -> (GroundTruth, Submission) {
        let mut g = GroundTruth { samples: Default::default(), boxes: Default::default() };
        let mut order = Vec::new();
        let mut boxes = crate::eval::nuscenes::EvalBoxes::new();
        for (i, token) in samples.iter().enumerate() {
            for k in 0..w[i] {
                let t = format!("{token}#{k}");
                let info: SampleInfo = gt.samples[token].clone();
                g.samples.insert(t.clone(), info);
                let rename = |b: &EvalBox| EvalBox { sample_token: t.clone(), ..b.clone() };
                g.boxes.insert(t.clone(), gt.boxes.get(token).map(|v| v.iter().map(rename).collect()).unwrap_or_default());
                boxes.insert(t.clone(), sub.boxes[token].iter().map(rename).collect());
                order.push(t);
            }
        }
        let mut s = Submission::new(sub.meta, boxes);
        // Copies follow their original in the submission order, as the weighted curve lists them.
        s.sample_order = order;
        (g, s)
    }

    #[test]
    fn unit_weights_give_the_evaluators_map_bit_for_bit() {
        let (gt, sub) = scenario();
        let cfg = DetectionConfig::default();
        let m = SampleMatches::new(&gt, &sub, &cfg, &|_| true).unwrap();
        let ev = evaluate(&gt, &sub, &cfg).unwrap();
        assert!(ev.metrics.mean_ap() > 0.05, "the scenario must have true positives");
        assert_eq!(m.mean_ap(None), ev.metrics.mean_ap());
        assert_eq!(m.mean_ap(Some(&vec![1; m.samples.len()])), ev.metrics.mean_ap());
    }

    #[test]
    fn a_weighted_resample_equals_evaluating_the_copied_samples() {
        let (gt, sub) = scenario();
        let cfg = DetectionConfig::default();
        let m = SampleMatches::new(&gt, &sub, &cfg, &|_| true).unwrap();
        for (r, w) in crate::eval::bootstrap::resample_weights(m.samples.len(), 4, 11).iter().enumerate() {
            let w: Vec<u32> = w.iter().map(|&x| x as u32).collect();
            let (g2, s2) = physically_resampled(&gt, &sub, &w, &m.samples);
            let slow = evaluate(&g2, &s2, &cfg).unwrap().metrics.mean_ap();
            let fast = m.mean_ap(Some(&w));
            assert!((fast - slow).abs() < 1e-12, "resample {r}: weighted {fast} vs evaluated {slow}");
            assert_ne!(fast, m.mean_ap(None), "resample {r} should move the mAP");
        }
    }

    #[test]
    fn a_bucket_counts_only_its_boxes_as_the_visibility_evaluator() {
        let (gt, sub) = scenario();
        let cfg = DetectionConfig::default();
        let buckets = crate::eval::nuscenes::metrics::evaluate_by_visibility(&gt, &sub, &cfg).unwrap();
        for b in &buckets {
            let token: u8 = b.visibility.parse().unwrap();
            let m = SampleMatches::new(&gt, &sub, &cfg, &move |x: &EvalBox| x.visibility == Some(token)).unwrap();
            assert_eq!(m.mean_ap(None), b.mean_ap, "bucket {}", b.visibility);
        }
    }

    /// A stored table reads back equal (so resampled mAPs are those of the fresh one, bit for bit),
    /// and a damaged one is refused with the file and the table named.
    #[test]
    fn stored_tables_read_back_equal_and_a_damaged_one_is_named() {
        let (gt, sub) = scenario();
        let cfg = DetectionConfig::default();
        let mut sets = MatchSets::new();
        sets.insert("all".into(), SampleMatches::new(&gt, &sub, &cfg, &|_| true).unwrap());
        sets.insert(visibility_set(1), SampleMatches::new(&gt, &sub, &cfg, &|b: &EvalBox| b.visibility == Some(1)).unwrap());
        let dir = std::env::temp_dir().join(format!("gp-matches-{}", std::process::id()));
        let path = dir.join("sample_matches.json.gz");
        write_sets(&path, &sets).unwrap();
        let back = read_sets(&path).unwrap();
        assert_eq!(back, sets);
        let w: Vec<u32> = (0..sets["all"].samples.len() as u32).map(|i| i % 3).collect();
        assert_eq!(back["all"].mean_ap(Some(&w)).to_bits(), sets["all"].mean_ap(Some(&w)).to_bits());
        let mut bad = sets.clone();
        bad.get_mut("all").unwrap().curves[0][0].tp.push(1);
        write_sets(&path, &bad).unwrap();
        let e = read_sets(&path).unwrap_err().to_string();
        assert!(e.contains("sample_matches.json.gz") && e.contains("\"all\"") && e.contains("outcomes"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
