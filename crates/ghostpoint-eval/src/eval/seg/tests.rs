//! Hand-worked cases of the devkit's rules (each expected value computed in the comment beside it).
use super::lidarseg::ConfusionMatrix;
use super::panoptic::{PanopticAccumulator, PanopticScan};

const CAR: u8 = 4;
const CONSTRUCTION: u8 = 5;
const DRIVEABLE: u8 = 11;

#[test]
fn lidarseg_ignore_row_and_column_and_nan_classes() {
    let mut cm = ConfusionMatrix::default();
    // gt:   car car car ignore driveable
    // pred: car car drv  constr driveable
    cm.update(&[CAR, CAR, CAR, 0, DRIVEABLE], &[CAR, CAR, DRIVEABLE, CONSTRUCTION, DRIVEABLE]);
    let m = cm.metrics();
    // car: TP 2, GT 3, pred 2 → 2 / 3. driveable: TP 1, GT 1, pred 2 → 1 / 2. The point on ignore
    // ground truth is dropped with its prediction, so construction has neither: NaN, out of the mean.
    assert_eq!(m.iou_per_class[CAR as usize], 2.0 / 3.0);
    assert_eq!(m.iou_per_class[DRIVEABLE as usize], 0.5);
    assert!(m.iou_per_class[CONSTRUCTION as usize].is_nan() && m.iou_per_class[0].is_nan());
    assert!((m.miou - 7.0 / 12.0).abs() < 1e-15);
    // (3 · 2/3 + 1 · 1/2) / 4 labelled points.
    assert!((m.freq_weighted_iou - 0.625).abs() < 1e-15);
    let json = serde_json::to_value(&m).unwrap();
    assert!(json["iou_per_class"]["ignore"].is_null() && json["iou_per_class"]["car"].as_f64() == Some(2.0 / 3.0));
}

fn scan(acc: &mut PanopticAccumulator, gt: &[(u8, u32, usize)], pred: &[(u8, u32, usize)]) {
    let expand = |segs: &[(u8, u32, usize)]| -> (Vec<u8>, Vec<u32>) {
        segs.iter().flat_map(|&(c, s, n)| std::iter::repeat_n((c, s), n)).unzip()
    };
    let (gc, gs) = expand(gt);
    let (pc, ps) = expand(pred);
    assert_eq!(gc.len(), pc.len());
    acc.add(&PanopticScan { gt_class: &gc, gt_segment: &gs, pred_class: &pc, pred_segment: &ps });
}

#[test]
fn panoptic_merge_split_and_the_small_segment_rule() {
    let mut acc = PanopticAccumulator::new(15);
    // Scan 1: two GT cars of 20 points merged into one predicted car of 40: IoU 20/40 = 0.5 is not
    // > 0.5, so no match: FN 2, FP 1.
    scan(&mut acc, &[(CAR, 17001, 20), (CAR, 17002, 20)], &[(CAR, 4001, 40)]);
    // Scan 2: a GT car of 20 split 15 / 5: the 15-point piece matches (IoU 15/20); the 5-point piece
    // is below 15 points, so it is no FP. Stuff: 30 driveable points, one segment on each side.
    scan(&mut acc, &[(CAR, 17001, 20), (DRIVEABLE, 24000, 30)], &[(CAR, 4001, 15), (CAR, 4002, 5), (DRIVEABLE, 11000, 30)]);
    assert_eq!((acc.tp[CAR as usize], acc.fp[CAR as usize], acc.fn_[CAR as usize]), (1, 1, 2));
    let m = acc.metrics();
    let car = m.classes[CAR as usize];
    // SQ 0.75; RQ = 1 / (1 + 0.5 + 1) = 0.4; PQ 0.3.
    assert!((car.sq - 0.75).abs() < 1e-15 && (car.rq - 0.4).abs() < 1e-15 && (car.pq - 0.3).abs() < 1e-15);
    let drv = m.classes[DRIVEABLE as usize];
    assert_eq!((drv.pq, drv.sq, drv.rq, drv.iou), (1.0, 1.0, 1.0, 1.0));
    // Semantic IoU of car: every car point is predicted car (60 of 60) → 1.
    assert_eq!(car.iou, 1.0);
    // Means over the 16 classes, the 14 empty ones as 0: PQ (0.3 + 1) / 16; PQ† = (0.3 + 1) / 16 too
    // (car's PQ and driveable's IoU).
    assert!((m.all.means.pq - 1.3 / 16.0).abs() < 1e-15 && (m.all.pq_dagger - 1.3 / 16.0).abs() < 1e-15);
    assert!((m.all.means.miou - 2.0 / 16.0).abs() < 1e-15);
    // Groups: things (10) hold car, stuff (6) driveable.
    assert!((m.group(true).pq - 0.03).abs() < 1e-15 && (m.group(false).pq - 1.0 / 6.0).abs() < 1e-15);
}

#[test]
fn panoptic_drops_ignore_ground_truth_but_counts_predicted_ignore_as_a_miss() {
    let mut acc = PanopticAccumulator::new(1);
    // 10 ignore GT points predicted as a car segment: dropped before matching, so no FP; in the
    // semantic confusion the ignore GT column is zeroed, so no car FP either.
    // 10 car GT points predicted class 0: a FN of car's IoU (column sum) and an unmatched GT segment.
    scan(&mut acc, &[(0, 0, 10), (CAR, 17001, 10)], &[(CAR, 4001, 10), (0, 0, 10)]);
    assert_eq!((acc.tp[CAR as usize], acc.fp[CAR as usize], acc.fn_[CAR as usize]), (0, 0, 1));
    let m = acc.metrics();
    assert_eq!(m.classes[CAR as usize].iou, 0.0);
    assert_eq!(m.classes[0].iou, 0.0);
}
