//! Submission files: `{"meta": {...}, "results": {sample_token: [box, ...]}}`, as the devkit's
//! `load_prediction` reads them and as `nuscenes.eval.detection` documents them.
//!
//! Reading validates what the devkit asserts (or would crash on) and reports it as an error that
//! names the file, the sample token and the box index: a missing `results`/`meta`, wrong array
//! lengths, NaN or infinite numbers (a NaN velocity is allowed, as in the devkit: it only turns that
//! match's velocity error into NaN), unknown `detection_name` / `attribute_name`, more than
//! `max_boxes_per_sample` boxes in a sample, and a sample set that differs from the ground truth's
//! (the devkit requires equality; we list the missing and the extra tokens). Stricter than the devkit
//! (which would accept, then misbehave or crash later): a box whose `sample_token` differs from the
//! key it is listed under, non-positive sizes, an all-zero quaternion, a missing `detection_score`
//! (the devkit silently uses -1), and a sample token listed twice. Python's bare `NaN` token is
//! accepted ([`crate::eval::pyjson::sanitize_python_json`]). Extra keys in a box are ignored, like
//! the devkit does; `num_pts` is read when present (the devkit reads it too), `ego_translation` is
//! ignored (the devkit recomputes it).
use super::{EvalBox, EvalBoxes, ResultsMeta, Submission, ATTRIBUTE_NAMES};
use crate::data::classes::DetClass;
use crate::error::{Error, Result};
use crate::eval::pyjson;
use serde::de::{self, MapAccess, SeqAccess, Visitor};
use serde::ser::{SerializeMap, SerializeSeq, SerializeStruct};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::collections::BTreeSet;
use std::path::Path;

/// One box as found in the file, before validation.
#[derive(Deserialize, Default)]
#[serde(default)]
struct RawBox {
    sample_token: Option<String>,
    translation: Option<Vec<Option<f64>>>,
    size: Option<Vec<Option<f64>>>,
    rotation: Option<Vec<Option<f64>>>,
    velocity: Option<Vec<Option<f64>>>,
    detection_name: Option<String>,
    /// Outer `None`: key absent; inner `None`: `null` / NaN.
    #[serde(deserialize_with = "present")]
    detection_score: Option<Option<f64>>,
    attribute_name: Option<String>,
    num_pts: Option<i64>,
}

/// Deserialize a present key as `Some`, so that `null` becomes `Some(None)` rather than `None`.
fn present<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> std::result::Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// The list of boxes of one sample; errors carry the box index.
struct BoxList(Vec<RawBox>);

impl<'de> Deserialize<'de> for BoxList {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = BoxList;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a list of boxes")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<BoxList, A::Error> {
                let mut out = Vec::new();
                loop {
                    let i = out.len();
                    match seq.next_element::<RawBox>().map_err(|e| de::Error::custom(format!("box {i}: {e}")))? {
                        Some(b) => out.push(b),
                        None => return Ok(BoxList(out)),
                    }
                }
            }
        }
        d.deserialize_seq(V)
    }
}

/// `results` with the file's sample order kept; errors carry the sample token.
struct OrderedResults(Vec<(String, Vec<RawBox>)>);

impl<'de> Deserialize<'de> for OrderedResults {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OrderedResults;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object mapping sample tokens to lists of boxes")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<OrderedResults, A::Error> {
                let mut out = Vec::new();
                while let Some(token) = map.next_key::<String>()? {
                    let boxes = map.next_value::<BoxList>().map_err(|e| de::Error::custom(format!("results[{token:?}]: {e}")))?;
                    out.push((token, boxes.0));
                }
                Ok(OrderedResults(out))
            }
        }
        d.deserialize_map(V)
    }
}

#[derive(Deserialize)]
struct RawSubmission {
    meta: ResultsMeta,
    results: OrderedResults,
}

fn numbers<const N: usize>(v: &Option<Vec<Option<f64>>>, key: &str, allow_nan: bool) -> std::result::Result<[f64; N], String> {
    let v = v.as_ref().ok_or_else(|| format!("missing `{key}`"))?;
    if v.len() != N {
        return Err(format!("`{key}` must have {N} elements, has {}", v.len()));
    }
    let mut out = [0.0; N];
    for (i, x) in v.iter().enumerate() {
        match x {
            Some(x) if x.is_finite() => out[i] = *x,
            None if allow_nan => out[i] = f64::NAN,
            None => return Err(format!("`{key}[{i}]` is NaN or null")),
            Some(x) => return Err(format!("`{key}[{i}]` is {x}")),
        }
    }
    Ok(out)
}

fn validate(raw: RawBox, key_token: &str) -> std::result::Result<EvalBox, String> {
    let sample_token = raw.sample_token.ok_or("missing `sample_token`")?;
    if sample_token != key_token {
        return Err(format!("`sample_token` is {sample_token:?} but the box is listed under {key_token:?}"));
    }
    let translation = numbers::<3>(&raw.translation, "translation", false)?;
    let size = numbers::<3>(&raw.size, "size", false)?;
    if let Some(i) = size.iter().position(|s| *s <= 0.0) {
        return Err(format!("`size[{i}]` must be positive, is {}", size[i]));
    }
    let rotation = numbers::<4>(&raw.rotation, "rotation", false)?;
    if rotation.iter().all(|q| *q == 0.0) {
        return Err("`rotation` is the zero quaternion".into());
    }
    let velocity = numbers::<2>(&raw.velocity, "velocity", true)?;
    let name = raw.detection_name.ok_or("missing `detection_name`")?;
    let detection_name = DetClass::from_name(&name).ok_or_else(|| format!("unknown detection_name {name:?}"))?;
    let detection_score = match raw.detection_score {
        None => return Err("missing `detection_score`".into()),
        Some(None) => return Err("`detection_score` is NaN or null".into()),
        Some(Some(s)) if !s.is_finite() => return Err(format!("`detection_score` is {s}")),
        Some(Some(s)) => s,
    };
    let attribute_name = raw.attribute_name.ok_or("missing `attribute_name`")?;
    if !attribute_name.is_empty() && !ATTRIBUTE_NAMES.contains(&attribute_name.as_str()) {
        return Err(format!("unknown attribute_name {attribute_name:?}"));
    }
    Ok(EvalBox {
        sample_token,
        translation,
        size,
        rotation,
        velocity,
        ego_translation: [0.0; 3],
        num_pts: raw.num_pts.unwrap_or(-1),
        detection_name,
        detection_score,
        attribute_name,
        visibility: None,
    })
}

/// Checks every evaluated box must pass (for boxes built in memory rather than read from a file):
/// listed under its own sample token, finite translation / size / rotation / score, positive sizes,
/// a non-zero quaternion, no infinite velocity (NaN is allowed), a known attribute or `""`.
pub fn check_box(b: &EvalBox, key_token: &str) -> std::result::Result<(), String> {
    if b.sample_token != key_token {
        return Err(format!("`sample_token` is {:?} but the box is listed under {key_token:?}", b.sample_token));
    }
    if let Some(v) = b.translation.iter().chain(&b.size).chain(&b.rotation).find(|v| !v.is_finite()) {
        return Err(format!("non-finite translation / size / rotation value {v}"));
    }
    if b.size.iter().any(|s| *s <= 0.0) {
        return Err(format!("sizes must be positive, got {:?}", b.size));
    }
    if b.rotation.iter().all(|q| *q == 0.0) {
        return Err("`rotation` is the zero quaternion".into());
    }
    if b.velocity.iter().any(|v| v.is_infinite()) || !b.detection_score.is_finite() {
        return Err(format!("infinite velocity {:?} or non-finite score {}", b.velocity, b.detection_score));
    }
    if !b.attribute_name.is_empty() && !ATTRIBUTE_NAMES.contains(&b.attribute_name.as_str()) {
        return Err(format!("unknown attribute_name {:?}", b.attribute_name));
    }
    Ok(())
}

/// Compare two token sets; describe the difference (counts and a few examples).
pub fn describe_token_mismatch<'a>(expected: impl Iterator<Item = &'a String>, got: &BTreeSet<&String>) -> Option<String> {
    let expected: BTreeSet<&str> = expected.map(|s| s.as_str()).collect();
    let got: BTreeSet<&str> = got.iter().map(|s| s.as_str()).collect();
    let missing: Vec<&&str> = expected.difference(&got).collect();
    let extra: Vec<&&str> = got.difference(&expected).collect();
    if missing.is_empty() && extra.is_empty() {
        return None;
    }
    let show = |v: &[&&str]| v.iter().take(5).map(|t| format!("{t:?}")).collect::<Vec<_>>().join(", ");
    let mut msg = String::from("the results must cover exactly the ground-truth samples:");
    if !missing.is_empty() {
        msg += &format!(" {} sample(s) missing (e.g. {})", missing.len(), show(&missing));
    }
    if !extra.is_empty() {
        msg += &format!(" {} unknown sample(s) (e.g. {})", extra.len(), show(&extra));
    }
    Some(msg)
}

/// Read and validate a submission. `gt_samples` are the sample tokens of the evaluated split.
pub fn load_results<'a>(
    path: impl AsRef<Path>,
    gt_samples: impl Iterator<Item = &'a String>,
    max_boxes_per_sample: usize,
) -> Result<Submission> {
    let path = path.as_ref();
    let sub = read_submission(path, max_boxes_per_sample)?;
    let got: BTreeSet<&String> = sub.boxes.keys().collect();
    if let Some(msg) = describe_token_mismatch(gt_samples, &got) {
        return Err(Error::data(path, msg));
    }
    Ok(sub)
}

/// Read and validate a submission's boxes without comparing its samples with a split (a picture of
/// one sample, a merge of partial files); [`load_results`] adds that check.
pub fn read_submission(path: impl AsRef<Path>, max_boxes_per_sample: usize) -> Result<Submission> {
    let path = path.as_ref();
    let bytes = crate::util::files::read_decompressed(path)?;
    let bytes = pyjson::sanitize_python_json(&bytes).map_err(|m| Error::data(path, m))?;
    let raw: RawSubmission = serde_json::from_slice(&bytes).map_err(|e| Error::data(path, format!("{e}")))?;
    let mut boxes = EvalBoxes::new();
    let mut sample_order = Vec::with_capacity(raw.results.0.len());
    for (token, list) in raw.results.0 {
        if boxes.contains_key(&token) {
            return Err(Error::data(path, format!("sample {token:?} is listed twice in `results`")));
        }
        if list.len() > max_boxes_per_sample {
            return Err(Error::data(
                path,
                format!("sample {token:?} has {} boxes; at most {max_boxes_per_sample} are allowed", list.len()),
            ));
        }
        let mut v = Vec::with_capacity(list.len());
        for (i, b) in list.into_iter().enumerate() {
            v.push(validate(b, &token).map_err(|m| Error::data(path, format!("sample {token:?} box {i}: {m}")))?);
        }
        sample_order.push(token.clone());
        boxes.insert(token, v);
    }
    Ok(Submission { meta: raw.meta, boxes, sample_order })
}

/// A box as written to a submission (the devkit's `DetectionBox.serialize` minus the GT-only fields).
struct OutBox<'a>(&'a EvalBox);

impl Serialize for OutBox<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let b = self.0;
        let mut st = s.serialize_struct("box", 8)?;
        st.serialize_field("sample_token", &b.sample_token)?;
        st.serialize_field("translation", &b.translation)?;
        st.serialize_field("size", &b.size)?;
        st.serialize_field("rotation", &b.rotation)?;
        st.serialize_field("velocity", &b.velocity)?;
        st.serialize_field("detection_name", b.detection_name.name())?;
        st.serialize_field("detection_score", &b.detection_score)?;
        st.serialize_field("attribute_name", &b.attribute_name)?;
        st.end()
    }
}

struct OutResults<'a>(&'a Submission);

impl Serialize for OutResults<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        struct List<'a>(&'a [EvalBox]);
        impl Serialize for List<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
                let mut seq = s.serialize_seq(Some(self.0.len()))?;
                for b in self.0 {
                    seq.serialize_element(&OutBox(b))?;
                }
                seq.end()
            }
        }
        let mut m = s.serialize_map(Some(self.0.sample_order.len()))?;
        for t in &self.0.sample_order {
            let boxes = self.0.boxes.get(t).map(|v| v.as_slice()).unwrap_or(&[]);
            m.serialize_entry(t, &List(boxes))?;
        }
        m.end()
    }
}

/// Write a submission (samples in `sample_order`), atomically. Every number must be finite (the devkit
/// reads NaN only through Python's non-standard token, which we do not write), every box must sit
/// under its own sample token, and `sample_order` must list every sample once.
pub fn write_submission(path: impl AsRef<Path>, sub: &Submission) -> Result<()> {
    let path = path.as_ref();
    let order: BTreeSet<&String> = sub.sample_order.iter().collect();
    if order.len() != sub.sample_order.len() || order.len() != sub.boxes.len() || sub.boxes.keys().any(|k| !order.contains(k)) {
        return Err(Error::runtime(format!(
            "{}: sample_order must list every sample of the submission exactly once",
            path.display()
        )));
    }
    for (token, boxes) in &sub.boxes {
        for (i, b) in boxes.iter().enumerate() {
            let check = check_box(b, token).and_then(|_| {
                if b.velocity.iter().any(|v| v.is_nan()) {
                    Err("non-finite velocity".to_string())
                } else {
                    Ok(())
                }
            });
            if let Err(m) = check {
                return Err(Error::runtime(format!("{}: sample {token:?} box {i}: {m}", path.display())));
            }
        }
    }
    #[derive(Serialize)]
    struct Out<'a> {
        meta: &'a ResultsMeta,
        results: OutResults<'a>,
    }
    crate::util::files::write_atomic_with(path, |w| {
        pyjson::to_writer_compact(&mut *w, &Out { meta: &sub.meta, results: OutResults(sub) }).map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::transform::Quat;

    fn pred(token: &str, x: f64, score: f64) -> EvalBox {
        EvalBox {
            sample_token: token.into(),
            translation: [x, 1.0, 0.5],
            size: [2.0, 4.5, 1.6],
            rotation: Quat::from_yaw(0.3).to_wxyz(),
            velocity: [1.0, -0.5],
            ego_translation: [0.0; 3],
            num_pts: -1,
            detection_name: DetClass::Car,
            detection_score: score,
            attribute_name: "vehicle.moving".into(),
            visibility: None,
        }
    }

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("gp-nus-res-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn roundtrip_keeps_order_and_values() {
        let mut boxes = EvalBoxes::new();
        boxes.insert("b".into(), vec![pred("b", 1.0, 0.9), pred("b", 2.0, 0.25)]);
        boxes.insert("a".into(), vec![]);
        let sub = Submission { meta: ResultsMeta::lidar_only(), boxes, sample_order: vec!["b".into(), "a".into()] };
        let p = tmp("rt.json");
        write_submission(&p, &sub).unwrap();
        let gt: Vec<String> = vec!["a".into(), "b".into()];
        let back = load_results(&p, gt.iter(), 500).unwrap();
        assert_eq!(back.sample_order, sub.sample_order);
        assert_eq!(back.boxes, sub.boxes);
        assert_eq!(back.meta, sub.meta);
        // Token set mismatch: missing and extra tokens are both named.
        let gt2: Vec<String> = vec!["a".into(), "c".into()];
        let e = load_results(&p, gt2.iter(), 500).unwrap_err().to_string();
        assert!(e.contains("rt.json") && e.contains("missing") && e.contains("\"c\"") && e.contains("\"b\""), "{e}");
        // Too many boxes.
        let e = load_results(&p, gt.iter(), 1).unwrap_err().to_string();
        assert!(e.contains("\"b\"") && e.contains("at most 1"), "{e}");
    }

    fn load_str(body: &str) -> String {
        let p = tmp("bad.json");
        std::fs::write(&p, body).unwrap();
        let gt = ["t".to_string()];
        match load_results(&p, gt.iter(), 500) {
            Ok(_) => "ok".into(),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn invalid_files_are_reported_with_token_and_index() {
        let good = r#"{"sample_token": "t", "translation": [1, 2, 3], "size": [1, 2, 1], "rotation": [1, 0, 0, 0],
            "velocity": [0, 0], "detection_name": "car", "detection_score": 0.5, "attribute_name": ""}"#;
        let wrap = |b: &str| format!(r#"{{"meta": {{"use_lidar": true}}, "results": {{"t": [{good}, {b}]}}}}"#);
        assert_eq!(load_str(&wrap(good)), "ok");
        let cases = [
            (good.replace("\"car\"", "\"lorry\""), "unknown detection_name \"lorry\""),
            (good.replace("[1, 2, 3]", "[1, 2]"), "`translation` must have 3 elements"),
            (good.replace("[1, 2, 3]", "[1, NaN, 3]"), "`translation[1]` is NaN"),
            (good.replace("\"velocity\": [0, 0]", "\"velocity\": [NaN, 0]"), "ok"),
            (good.replace("0.5", "NaN"), "`detection_score` is NaN"),
            (good.replace(", \"detection_score\": 0.5", ""), "missing `detection_score`"),
            (good.replace("\"attribute_name\": \"\"", "\"attribute_name\": \"flying\""), "unknown attribute_name"),
            (good.replace("\"sample_token\": \"t\"", "\"sample_token\": \"u\""), "listed under \"t\""),
            (good.replace("[1, 2, 1]", "[1, 0, 1]"), "`size[1]` must be positive"),
            (good.replace("[1, 0, 0, 0]", "[0, 0, 0, 0]"), "zero quaternion"),
            (good.replace("\"translation\": [1, 2, 3]", "\"translation\": \"x\""), "box 1"),
        ];
        for (b, want) in cases {
            let got = load_str(&wrap(&b));
            if want == "ok" {
                assert_eq!(got, "ok");
            } else {
                assert!(got.contains(want) && got.contains("bad.json") && got.contains("\"t\""), "want {want:?}, got {got}");
                if !want.starts_with("box") {
                    assert!(got.contains("box 1"), "{got}");
                }
            }
        }
        assert!(load_str(r#"{"meta": {}}"#).contains("results"));
        assert!(load_str(r#"{"results": {"t": []}}"#).contains("meta"));
        assert!(load_str(r#"{"meta": {}, "results": {"t": [], "t": []}}"#).contains("twice"));
        assert!(load_str(r#"{"meta": {}, "results": {"t": [{"velocity": [Infinity, 0]}]}}"#).contains("Infinity"));
    }

    #[test]
    fn writer_rejects_non_finite_values() {
        let mut b = pred("t", 1.0, 0.5);
        b.velocity = [f64::NAN, 0.0];
        let mut boxes = EvalBoxes::new();
        boxes.insert("t".into(), vec![b]);
        let e = write_submission(tmp("nan.json"), &Submission::new(ResultsMeta::lidar_only(), boxes)).unwrap_err().to_string();
        assert!(e.contains("non-finite velocity") && e.contains("\"t\" box 0"), "{e}");
    }
}
