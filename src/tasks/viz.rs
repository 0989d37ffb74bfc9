//! `ghostpoint viz bev|dump|curves|pr`: the PNG renderings (see `src/viz`).
//!
//! * `bev`: one scan of a nuScenes tree, points coloured by height, ground-truth boxes (green, solid)
//!   and a results file's predictions (red, dashed) with heading markers (the paper's Fig. 4).
//! * `dump`: one view of a pretraining dump: `instances.png` / `instances_halluc.png` (pseudo-instances
//!   without / with their hallucinated voxels, Fig. 5a/b), `pca.png` / `pca_halluc.png` (teacher
//!   features → RGB, Fig. 5c/d), `q.png` (Q_vis / Q_mask / Q_unobs beside the real points),
//!   `centroids.png` (visible-only centroid → hallucinated centroid → box centre, Fig. 1) and
//!   `fig5.png` (the four Fig. 5 panels side by side).
//! * `curves`: loss terms, lr, momentum, Q composition, instances, hallucination quality, step time
//!   and validation metrics over steps, one panel each, from `metrics.jsonl` (+ `val.jsonl`).
//! * `pr`: precision–recall per class, one line per distance threshold, from `metrics_details.json`.
use crate::cli::{ScanArgs, VizBevArgs, VizCurvesArgs, VizDumpArgs, VizPrArgs};
use crate::data::classes::DetClass;
use crate::data::nuscenes::source::{NuScenesSource, NuScenesView};
use crate::data::scan::Scan;
use crate::data::source::ScanSource;
use crate::error::{Error, Result};
use crate::geom::boxes::Box3d;
use crate::geom::transform::Quat;
use crate::ssl::metrics::{PretrainRow, Timings};
use crate::viz::bev::{Bev, LegendItem, Swatch, Window};
use crate::viz::canvas::{Canvas, Line};
use crate::viz::color::{self, Rgb};
use crate::viz::dump::{centroid_bias, ViewDump, Q_MASK, Q_UNOBS, Q_VIS};
use crate::viz::pca::RgbMap;
use crate::viz::plot::{grid, Plot};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// A predicted box in the scan's LiDAR frame.
#[derive(Debug, Clone)]
pub struct Prediction {
    pub bbox: Box3d,
    pub class: String,
    pub score: f64,
}

/// A scan with its ground truth and (optionally) predictions, all in the LiDAR frame.
pub struct LoadedScan {
    pub scan: Scan,
    pub token: String,
    pub predictions: Vec<Prediction>,
}

/// Load the scan chosen by `a` and the predictions of `a.results` for it (score ≥ threshold).
pub fn load_scan(a: &ScanArgs) -> Result<LoadedScan> {
    let view = NuScenesView {
        dataroot: a.dataroot.clone(),
        version: a.version.clone(),
        split: a.split.clone(),
        sweeps: a.sweeps,
        point_labels: false,
    };
    let src = NuScenesSource::open(view)?;
    let i = match &a.sample {
        Some(t) => (0..src.len()).find(|&i| src.token(i) == t).ok_or_else(|| {
            Error::data(&a.dataroot, format!("sample {t:?} is not in split {:?} of {}", a.split, a.version))
        })?,
        None if a.index < src.len() => a.index,
        None => {
            return Err(Error::config("--index", format!("{} is past the {} samples of split {:?}", a.index, src.len(), a.split)))
        }
    };
    let scan = src.load(i)?;
    let token = src.token(i).to_string();
    let predictions = match &a.results {
        Some(r) => {
            let db = &src.db;
            let sd = db.lidar_of(src.samples[i])?;
            let global_to_lidar = db.ego_pose_of(sd).compose(&db.calib_of(sd)).inverse();
            read_predictions(r, &token)?
                .into_iter()
                .filter(|p| p.score >= a.score_threshold)
                .map(|p| Prediction { bbox: p.bbox.transformed(&global_to_lidar), ..p })
                .collect()
        }
        None => Vec::new(),
    };
    Ok(LoadedScan { scan, token, predictions })
}

/// The boxes of `token` in a nuScenes results JSON (global frame, as written).
pub fn read_predictions(path: &Path, token: &str) -> Result<Vec<Prediction>> {
    let v: Value = crate::util::fsx::read_json(path)?;
    let list = v
        .get("results")
        .and_then(|r| r.as_object())
        .ok_or_else(|| Error::data(path, "expected an object with a `results` map (nuScenes submission JSON)"))?
        .get(token)
        .and_then(|l| l.as_array())
        .ok_or_else(|| Error::data(path, format!("`results` has no list for sample {token:?}")))?;
    let nums = |b: &Value, key: &str, n: usize, i: usize| -> Result<Vec<f64>> {
        let a = b.get(key).and_then(|x| x.as_array()).filter(|a| a.len() == n).ok_or_else(|| {
            Error::data(path, format!("results[{token:?}][{i}].{key}: expected {n} numbers"))
        })?;
        a.iter()
            .map(|x| x.as_f64().ok_or_else(|| Error::data(path, format!("results[{token:?}][{i}].{key}: not a number"))))
            .collect()
    };
    list.iter()
        .enumerate()
        .map(|(i, b)| {
            let t = nums(b, "translation", 3, i)?;
            let s = nums(b, "size", 3, i)?;
            let r = nums(b, "rotation", 4, i)?;
            let bbox = Box3d::from_nuscenes([t[0], t[1], t[2]], [s[0], s[1], s[2]], Quat::from_wxyz([r[0], r[1], r[2], r[3]]));
            Ok(Prediction {
                bbox,
                class: b.get("detection_name").and_then(|x| x.as_str()).unwrap_or("").to_string(),
                score: b.get("detection_score").and_then(|x| x.as_f64()).unwrap_or(0.0),
            })
        })
        .collect()
}

/// Height colour of the BEV points: turbo over z ∈ [−2.5, 2.5] m, toned down.
fn height_color(z: f32) -> Rgb {
    color::mix(color::turbo((z + 2.5) / 5.0), color::BEV_POINT, 0.25)
}

/// `viz bev`: render and write the image; returns it.
pub fn bev(a: &VizBevArgs) -> Result<Canvas> {
    let s = load_scan(&a.scan)?;
    let img = render_bev(&s, a.range, a.size)?;
    img.save_png(&a.out)?;
    Ok(img)
}

/// The BEV image of a loaded scan: a square of side `size` px showing ±`range` m around the sensor.
pub fn render_bev(s: &LoadedScan, range: f64, size: u32) -> Result<Canvas> {
    if !(range > 0.0) {
        return Err(Error::config("--range", format!("{range} must be positive")));
    }
    let mut b = Bev::new(size, size, Window { center: [0.0, 0.0], half_x: range })?;
    let xy: Vec<[f32; 2]> = s.scan.points.iter().map(|p| [p[0], p[1]]).collect();
    let cols: Vec<Rgb> = s.scan.points.iter().map(|p| height_color(p[2])).collect();
    b.points(&xy, &cols, (size as f32 / 1024.0).max(0.7), 0.85);
    b.ego();
    let gt: Vec<&Box3d> = s.scan.boxes.iter().filter(|a| a.label.is_some()).map(|a| &a.bbox).collect();
    for bx in &gt {
        b.draw_box(bx, color::GT, 2.0, Line::Solid);
    }
    for p in &s.predictions {
        b.draw_box(&p.bbox, color::PRED, 1.5, Line::Dashed);
    }
    b.title(&format!("{}  ·  sample {}", s.scan.scene, short(&s.token)));
    let mut legend = vec![
        LegendItem::new(format!("ground truth ({})", gt.len()), color::GT, Swatch::Box(Line::Solid)),
        LegendItem::new("point, blue → red: z −2 → +2 m", height_color(0.0), Swatch::Dot),
    ];
    if !s.predictions.is_empty() {
        legend.insert(1, LegendItem::new(format!("prediction ({})", s.predictions.len()), color::PRED, Swatch::Box(Line::Dashed)));
    }
    b.legend(&legend);
    b.scale_bar();
    Ok(b.canvas)
}

fn short(token: &str) -> &str {
    &token[..token.len().min(12)]
}

/// The dump file for `p`: the file itself, or a run directory's latest `dumps/step_N.safetensors`.
pub fn resolve_dump(p: &Path) -> Result<PathBuf> {
    if p.is_file() {
        return Ok(p.to_path_buf());
    }
    let dir = p.join("dumps");
    let rd = std::fs::read_dir(&dir)
        .map_err(|_| Error::data(p, "neither a dump file nor a run directory with dumps/ (pretrain --set dump_every=N)"))?;
    rd.flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let step = n.strip_prefix("step_")?.strip_suffix(".safetensors")?.parse::<u64>().ok()?;
            Some((step, e.path()))
        })
        .max_by_key(|(s, _)| *s)
        .map(|(_, p)| p)
        .ok_or_else(|| Error::data(&dir, "no step_N.safetensors dump in it"))
}

/// `ssl.neighbourhood.ks` of the run a dump belongs to (`<run>/dumps/step_N.safetensors`), if readable.
pub fn run_ks(dump: &Path) -> Option<usize> {
    let cfg = dump.parent()?.parent()?.join("config.yaml");
    let text = std::fs::read_to_string(cfg).ok()?;
    let v: serde_yaml::Value = serde_yaml::from_str(&text).ok()?;
    v.get("ssl")?.get("neighbourhood")?.get("ks")?.as_u64().map(|k| k as usize)
}

/// Metres a ghost voxel may lie from its instance: the dilation radius (ks / 2 loss cells).
pub fn reach(ks: usize, loss_cell: f64) -> f64 {
    (ks / 2) as f64 * loss_cell
}

fn dump_window(d: &ViewDump, ghost: &[i64], range: Option<f64>, aspect: f64) -> Window {
    if let Some(r) = range {
        return Window { center: [0.0, 0.0], half_x: r };
    }
    let inst = d.voxel_xyz.iter().zip(&d.instance).filter(|(_, &i)| i >= 0).map(|(p, _)| [p[0] as f64, p[1] as f64]);
    let gh = d.q_centres.iter().zip(ghost).filter(|(_, &i)| i >= 0).map(|(p, _)| [p[0] as f64, p[1] as f64]);
    let mut w = Window::fit(inst.chain(gh), 4.0, 10.0, aspect);
    w.half_x = w.half_x.min(60.0);
    w
}

/// What `viz dump` wrote.
pub struct DumpImages {
    pub files: Vec<PathBuf>,
    pub instances: usize,
    pub arrows: usize,
}

/// `viz dump`: every dump image of one view into the output folder.
pub fn dump(a: &VizDumpArgs) -> Result<DumpImages> {
    let file = resolve_dump(&a.dump)?;
    let out = match &a.out_dir {
        Some(o) => o.clone(),
        None => {
            let stem = file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "dump".into());
            let run = file.parent().and_then(|d| d.parent()).unwrap_or(Path::new("."));
            run.join("viz").join(if a.view == 0 { stem } else { format!("{stem}-view{}", a.view) })
        }
    };
    let d = ViewDump::read(&file, a.view)?;
    let ks = a.ks.or_else(|| run_ks(&file)).unwrap_or(5);
    render_dump(&d, ks, a.range, a.size, &out)
}

/// Render a view's images into `out` (see the module doc for the file names).
pub fn render_dump(d: &ViewDump, ks: usize, range: Option<f64>, size: u32, out: &Path) -> Result<DumpImages> {
    let ghost = d.ghost_instance(reach(ks, d.loss_cell));
    let win = dump_window(d, &ghost, range, 1.0);
    let new = || Bev::new(size, size, win);
    let vox_xy: Vec<[f32; 2]> = d.voxel_xyz.iter().map(|p| [p[0], p[1]]).collect();
    let pts_xy: Vec<[f32; 2]> = d.points.iter().map(|p| [p[0], p[1]]).collect();
    let q_xy: Vec<[f32; 2]> = d.q_centres.iter().map(|p| [p[0], p[1]]).collect();
    let n_inst = d.n_instances();
    let n_unobs = d.q_kind.iter().filter(|&&k| k == Q_UNOBS).count();
    let n_attached = ghost.iter().filter(|&&g| g >= 0).count();
    let vr = |b: &Bev| (0.5 * d.loss_cell * b.scale).max(1.2) as f32;
    let boxes = |b: &mut Bev| {
        for bx in &d.boxes {
            b.draw_box(bx, color::GT, 1.5, Line::Solid);
        }
    };
    let gt_item = || LegendItem::new(format!("ground-truth box ({})", d.boxes.len()), color::GT, Swatch::Box(Line::Solid));
    let faint = |b: &mut Bev| {
        let c = vec![Rgb(85, 85, 95); pts_xy.len()];
        b.points(&pts_xy, &c, 0.8, 0.6);
    };
    let inst_colors: Vec<Rgb> =
        d.instance.iter().map(|&i| if i >= 0 { color::instance(i as usize) } else { Rgb(70, 70, 80) }).collect();
    let mut files = Vec::new();
    let mut save = |c: &Canvas, name: &str| -> Result<()> {
        let p = out.join(name);
        c.save_png(&p)?;
        files.push(p);
        Ok(())
    };
    // Pseudo-instances, without and with their hallucinated voxels (Fig. 5a / 5b).
    let draw_instances = |halluc: bool| -> Result<Bev> {
        let mut b = new()?;
        faint(&mut b);
        let r = vr(&b);
        b.points(&vox_xy, &inst_colors, r, 1.0);
        if halluc {
            let (gxy, gc): (Vec<[f32; 2]>, Vec<Rgb>) = q_xy
                .iter()
                .zip(&ghost)
                .filter(|(_, &g)| g >= 0)
                .map(|(p, &g)| (*p, color::mix(color::instance(g as usize), color::WHITE, 0.35)))
                .unzip();
            b.squares(&gxy, &gc, d.loss_cell, 0.55);
        }
        boxes(&mut b);
        b.title(if halluc { "pseudo-instances + hallucinated voxels" } else { "pseudo-instances (observed voxels)" });
        let mut legend = vec![
            LegendItem::new(format!("pseudo-instance ({n_inst}), colour = id"), color::instance(0), Swatch::Dot),
            LegendItem::new("voxel without instance", Rgb(70, 70, 80), Swatch::Dot),
        ];
        if halluc {
            legend.push(LegendItem::new(
                format!("hallucinated voxel ({n_attached} of {n_unobs} Q_unobs)"),
                color::mix(color::instance(0), color::WHITE, 0.35),
                Swatch::Dot,
            ));
        }
        if !d.boxes.is_empty() {
            legend.push(gt_item());
        }
        b.legend(&legend);
        b.scale_bar();
        Ok(b)
    };
    let inst_a = draw_instances(false)?;
    save(&inst_a.canvas, "instances.png")?;
    let inst_b = draw_instances(true)?;
    save(&inst_b.canvas, "instances_halluc.png")?;
    // PCA of the teacher's features (Fig. 5c / 5d): basis fitted on the observed voxels.
    let mut panels = vec![inst_a.canvas, inst_b.canvas];
    if d.channels > 0 && !d.voxel_xyz.is_empty() {
        let map = RgbMap::fit(&d.teacher_feat, d.channels)?;
        let cols = map.colors(&d.teacher_feat, d.channels);
        let explained = map.pca.variance.iter().sum::<f64>() / map.pca.total_variance.max(1e-30);
        let mut b = new()?;
        let r = vr(&b);
        b.points(&vox_xy, &cols, r, 1.0);
        boxes(&mut b);
        b.title(&format!("PCA of teacher features (3 PCs: {:.0} % of variance)", 100.0 * explained));
        let mut legend = vec![LegendItem::new(format!("observed voxel ({}), RGB = PC1-3", d.voxel_xyz.len()), cols[0], Swatch::Dot)];
        if !d.boxes.is_empty() {
            legend.push(gt_item());
        }
        b.legend(&legend);
        b.scale_bar();
        save(&b.canvas, "pca.png")?;
        panels.push(b.canvas);
        if let Some(qf) = &d.q_teacher_feat {
            let qcols = map.colors(qf, d.channels);
            let mut b = new()?;
            let r = vr(&b);
            b.points(&vox_xy, &cols, r, 1.0);
            let (gxy, gc): (Vec<[f32; 2]>, Vec<Rgb>) =
                q_xy.iter().zip(&qcols).zip(&d.q_kind).filter(|(_, &k)| k == Q_UNOBS).map(|((p, c), _)| (*p, *c)).unzip();
            b.squares(&gxy, &gc, d.loss_cell, 0.8);
            boxes(&mut b);
            b.title("PCA: observed + hallucinated (teacher on Q_unobs)");
            let mut legend = vec![
                LegendItem::new("observed voxel", cols[0], Swatch::Dot),
                LegendItem::new(format!("hallucinated voxel ({})", gxy.len()), gc.first().copied().unwrap_or(cols[0]), Swatch::Dot),
            ];
            if !d.boxes.is_empty() {
                legend.push(gt_item());
            }
            b.legend(&legend);
            b.scale_bar();
            save(&b.canvas, "pca_halluc.png")?;
            panels.push(b.canvas);
        }
    }
    // Q by part, beside the real points.
    {
        let mut b = new()?;
        faint(&mut b);
        let n = |k: u8| d.q_kind.iter().filter(|&&x| x == k).count();
        for (kind, c) in [(Q_VIS, color::Q_VIS), (Q_MASK, color::Q_MASK), (Q_UNOBS, color::Q_UNOBS)] {
            let xy: Vec<[f32; 2]> = q_xy.iter().zip(&d.q_kind).filter(|(_, &k)| k == kind).map(|(p, _)| *p).collect();
            b.squares(&xy, &vec![c; xy.len()], d.loss_cell, 0.9);
        }
        boxes(&mut b);
        b.title("neighbourhood set Q = Q_vis ∪ Q_mask ∪ Q_unobs");
        let mut legend = vec![
            LegendItem::new("real points (view)", Rgb(120, 120, 130), Swatch::Dot),
            LegendItem::new(format!("Q_vis ({})", n(Q_VIS)), color::Q_VIS, Swatch::Dot),
            LegendItem::new(format!("Q_mask ({})", n(Q_MASK)), color::Q_MASK, Swatch::Dot),
            LegendItem::new(format!("Q_unobs, hallucinated ({})", n(Q_UNOBS)), color::Q_UNOBS, Swatch::Dot),
        ];
        if !d.boxes.is_empty() {
            legend.push(gt_item());
        }
        b.legend(&legend);
        b.scale_bar();
        save(&b.canvas, "q.png")?;
    }
    // Centroid bias (Fig. 1).
    let bias = centroid_bias(d, &ghost, 5);
    {
        let mut b = new()?;
        let r = vr(&b);
        let faded: Vec<Rgb> = inst_colors.iter().map(|c| color::mix(*c, color::BEV_BG, 0.55)).collect();
        b.points(&vox_xy, &faded, r, 1.0);
        let (gxy, gc): (Vec<[f32; 2]>, Vec<Rgb>) = q_xy
            .iter()
            .zip(&ghost)
            .filter(|(_, &g)| g >= 0)
            .map(|(p, _)| (*p, color::mix(color::Q_UNOBS, color::BEV_BG, 0.5)))
            .unzip();
        b.squares(&gxy, &gc, d.loss_cell, 0.7);
        boxes(&mut b);
        let (mut ev, mut eh, mut n) = (0.0, 0.0, 0usize);
        for c in &bias {
            b.arrow(c.visible, c.hallucinated, color::HAL_CENTROID, 2.0);
            if let Some(bc) = c.box_center {
                b.arrow(c.hallucinated, bc, color::CENTER, 1.2);
                let p = b.px(bc[0], bc[1]);
                b.canvas.cross(p[0], p[1], 5.0, color::CENTER, 2.0);
                ev += ((c.visible[0] - bc[0]).powi(2) + (c.visible[1] - bc[1]).powi(2)).sqrt();
                eh += ((c.hallucinated[0] - bc[0]).powi(2) + (c.hallucinated[1] - bc[1]).powi(2)).sqrt();
                n += 1;
            }
            let p = b.px(c.visible[0], c.visible[1]);
            b.canvas.dot(p[0], p[1], 3.5, color::VIS_CENTROID, 1.0);
        }
        if n > 0 {
            b.title(&format!(
                "centroid bias: visible {:.2} m → hallucinated {:.2} m from box centres ({n} objects)",
                ev / n as f64,
                eh / n as f64
            ));
        } else {
            b.title(&format!("centroid bias: {} pseudo-instances with hallucinated voxels", bias.len()));
        }
        let mut legend = vec![
            LegendItem::new("visible-only centroid", color::VIS_CENTROID, Swatch::Dot),
            LegendItem::new("→ with hallucinated voxels", color::HAL_CENTROID, Swatch::Arrow),
            LegendItem::new("hallucinated voxel", color::mix(color::Q_UNOBS, color::BEV_BG, 0.3), Swatch::Dot),
        ];
        if !d.boxes.is_empty() {
            legend.push(LegendItem::new("→ ground-truth box centre", color::CENTER, Swatch::Cross));
            legend.push(gt_item());
        }
        b.legend(&legend);
        b.scale_bar();
        save(&b.canvas, "centroids.png")?;
    }
    // Fig. 5: the panels side by side.
    let pw = size / 2;
    let mut fig = Canvas::new(pw * panels.len() as u32, pw, color::WHITE)?;
    for (k, p) in panels.iter().enumerate() {
        fig.paste(&downscale(p, 2)?, (k as u32 * pw) as i64, 0);
    }
    save(&fig, "fig5.png")?;
    Ok(DumpImages { files, instances: n_inst, arrows: bias.len() })
}

/// Box-filter downscale by an integer factor.
fn downscale(c: &Canvas, f: u32) -> Result<Canvas> {
    let (w, h) = (c.width() / f, c.height() / f);
    let mut o = Canvas::new(w.max(1), h.max(1), color::WHITE)?;
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            for dy in 0..f {
                for dx in 0..f {
                    let p = c.rgb_at(x * f + dx, y * f + dy).unwrap_or(color::WHITE);
                    acc[0] += p.0 as u32;
                    acc[1] += p.1 as u32;
                    acc[2] += p.2 as u32;
                }
            }
            let n = f * f;
            o.blend(x as i64, y as i64, Rgb((acc[0] / n) as u8, (acc[1] / n) as u8, (acc[2] / n) as u8), 1.0);
        }
    }
    Ok(o)
}

/// Rows of a JSONL file (blank lines skipped); errors name the line.
pub fn read_jsonl(path: &Path) -> Result<Vec<serde_json::Map<String, Value>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| match serde_json::from_str::<Value>(l) {
            Ok(Value::Object(m)) => Ok(m),
            Ok(_) => Err(Error::data(path, format!("line {}: expected a JSON object", i + 1))),
            Err(e) => Err(Error::data(path, format!("line {}: {e}", i + 1))),
        })
        .collect()
}

fn series(rows: &[serde_json::Map<String, Value>], key: &str) -> Vec<(f64, f64)> {
    rows.iter()
        .filter_map(|r| {
            let x = r.get("step")?.as_f64()?;
            let y = r.get(key).map(|v| v.as_f64().unwrap_or(f64::NAN)).unwrap_or(f64::NAN);
            Some((x, y))
        })
        .collect()
}

/// The curve panels of a run whose rows are not pretraining rows (detection), by key (only those
/// with data).
pub fn curve_plots(metrics: &[serde_json::Map<String, Value>], val: &[serde_json::Map<String, Value>]) -> Vec<Plot> {
    let keys: std::collections::BTreeSet<String> = metrics.iter().flat_map(|r| r.keys().cloned()).collect();
    let with = |prefix: &str| -> Vec<String> {
        let mut v: Vec<String> = keys.iter().filter(|k| k.starts_with(prefix)).cloned().collect();
        // loss.total first.
        v.sort_by_key(|k| (!k.ends_with(".total"), k.clone()));
        v
    };
    let panels: Vec<(&str, &str, Vec<String>)> = vec![
        ("Loss terms", "loss", with("loss.")),
        ("Learning rate", "lr", vec!["lr".into()]),
        ("Gradient norm", "norm", vec!["grad_norm".into()]),
        ("Time per step", "ms", with("time.")),
    ];
    let mut out = Vec::new();
    for (title, ylab, ks) in panels {
        let mut p = Plot::new(title, "step", ylab);
        for (i, k) in ks.iter().enumerate() {
            let pts = series(metrics, k);
            if pts.iter().any(|p| p.1.is_finite()) {
                let name = k.strip_prefix("loss.").or_else(|| k.strip_prefix("time.")).unwrap_or(k).to_string();
                let style = if i > 0 && k.ends_with(".total") { Line::Dashed } else { Line::Solid };
                p.add(name, pts, color::categorical(i), style);
            }
        }
        if p.has_data() {
            if title == "Learning rate" || title == "Gradient norm" {
                // A single series needs no legend.
                p.series[0].name.clear();
            }
            out.push(p);
        }
    }
    out.extend(validation_plot(val));
    out
}

/// The curve panels of a pretraining run, read through its typed rows.
pub fn pretrain_plots(rows: &[PretrainRow], val: &[serde_json::Map<String, Value>]) -> Vec<Plot> {
    let x = |r: &PretrainRow| r.step as f64;
    let series = |f: &dyn Fn(&PretrainRow) -> Option<f64>| -> Vec<(f64, f64)> {
        rows.iter().map(|r| (x(r), f(r).unwrap_or(f64::NAN))).collect()
    };
    type Getter = Box<dyn Fn(&PretrainRow) -> Option<f64>>;
    let loss_names: Vec<&'static str> = rows.first().map(|r| r.losses.terms().iter().map(|t| t.0).collect()).unwrap_or_default();
    let losses: Vec<(String, Getter)> = loss_names
        .iter()
        .map(|&n| {
            let g: Getter = Box::new(move |r: &PretrainRow| r.losses.terms().iter().find(|t| t.0 == n).map(|t| t.1));
            (n.to_string(), g)
        })
        .collect();
    let times: Vec<(String, Getter)> = (0..8)
        .map(|i| {
            let name = Timings::default().parts()[i].0.to_string();
            let g: Getter = Box::new(move |r: &PretrainRow| Some(r.timings.parts()[i].1));
            (name, g)
        })
        .collect();
    let one = |name: &str, g: Getter| vec![(name.to_string(), g)];
    type Panel = (&'static str, &'static str, Vec<(String, Getter)>);
    let panels: Vec<Panel> = vec![
        ("Loss terms", "loss", losses),
        ("Learning rate", "lr", one("lr", Box::new(|r| Some(r.lr)))),
        ("EMA momentum", "momentum", one("momentum", Box::new(|r| Some(r.momentum)))),
        (
            "Q composition",
            "voxels a step",
            vec![
                ("q.vis".into(), Box::new(|r: &PretrainRow| Some(r.counts.q_vis as f64)) as Getter),
                ("q.mask".into(), Box::new(|r: &PretrainRow| Some(r.counts.q_mask as f64))),
                ("q.unobs".into(), Box::new(|r: &PretrainRow| Some(r.counts.q_unobs as f64))),
            ],
        ),
        ("Pseudo-instances", "instances a step", one("n_instances", Box::new(|r| Some(r.counts.n_instances as f64)))),
        (
            "Offset targets",
            "m",
            vec![
                ("mean_pit_magnitude".into(), Box::new(|r: &PretrainRow| r.counts.mean_pit_magnitude) as Getter),
                ("target_len_vis".into(), Box::new(|r: &PretrainRow| r.counts.offset_target_len_vis)),
                ("target_len_unobs".into(), Box::new(|r: &PretrainRow| r.counts.offset_target_len_unobs)),
            ],
        ),
        (
            "Centroid error to GT box centre",
            "m (BEV)",
            vec![
                ("visible_centroid_err".into(), Box::new(|r: &PretrainRow| r.quality.visible_centroid_err) as Getter),
                ("halluc_centroid_err".into(), Box::new(|r: &PretrainRow| r.quality.halluc_centroid_err)),
            ],
        ),
        (
            "Against GT boxes",
            "fraction",
            vec![
                ("Q_unobs in boxes".into(), Box::new(|r: &PretrainRow| r.quality.unobs_in_box) as Getter),
                ("instance purity".into(), Box::new(|r: &PretrainRow| r.quality.instance_purity)),
            ],
        ),
        ("Gradient norm", "norm", one("grad_norm", Box::new(|r| Some(r.grad_norm)))),
        ("Time per step", "ms", times),
    ];
    let mut out = Vec::new();
    for (title, ylab, ks) in panels {
        let mut p = Plot::new(title, "step", ylab);
        for (i, (name, g)) in ks.iter().enumerate() {
            let pts = series(g.as_ref());
            if pts.iter().any(|p| p.1.is_finite()) {
                let style = if i > 0 && name == "total" { Line::Dashed } else { Line::Solid };
                p.add(name.clone(), pts, color::categorical(i), style);
            }
        }
        if p.has_data() {
            if p.series.len() == 1 && ks.len() == 1 {
                // A single series needs no legend.
                p.series[0].name.clear();
            }
            out.push(p);
        }
    }
    out.extend(validation_plot(val));
    out
}

fn validation_plot(val: &[serde_json::Map<String, Value>]) -> Option<Plot> {
    let mut p = Plot::new("Validation", "step", "metric");
    for (i, k) in ["mAP", "NDS", "car_ap_2m"].iter().enumerate() {
        let pts = series(val, k);
        if pts.iter().any(|p| p.1.is_finite()) {
            p.add(k.to_string(), pts, color::categorical(i), Line::Solid);
        }
    }
    p.has_data().then_some(p)
}

/// `viz curves`: all panels of a run in one PNG.
pub fn curves(a: &VizCurvesArgs) -> Result<PathBuf> {
    let (metrics_path, run) = if a.run.is_file() {
        (a.run.clone(), a.run.parent().map(|p| p.to_path_buf()).unwrap_or_default())
    } else {
        (a.run.join("metrics.jsonl"), a.run.clone())
    };
    let out = a.out.clone().unwrap_or_else(|| run.join("viz/curves.png"));
    render_curves(&metrics_path, &run.join("val.jsonl"), &out)?;
    Ok(out)
}

/// Curves of `metrics` (and `val` when it exists) into `out`.
pub fn render_curves(metrics: &Path, val: &Path, out: &Path) -> Result<Canvas> {
    let vrows = if val.exists() { read_jsonl(val)? } else { Vec::new() };
    // A pretraining run's rows are read through their typed struct; other runs' (detection) by key.
    let plots = match crate::ssl::metrics::read_rows(metrics) {
        Ok(rows) if !rows.is_empty() => pretrain_plots(&rows, &vrows),
        _ => curve_plots(&read_jsonl(metrics)?, &vrows),
    };
    if plots.is_empty() {
        return Err(Error::data(metrics, "no row has a `step` and a numeric metric to plot"));
    }
    let c = grid(&plots, 3, 560, 360)?;
    c.save_png(out)?;
    Ok(c)
}

/// One class's curves from metrics_details.json: (threshold, recall, precision, AP).
pub type ClassCurves = Vec<(f64, Vec<f64>, Vec<f64>, f64)>;

/// Read metrics_details.json: per class (in DetClass order), its curves by threshold.
pub fn read_pr(path: &Path) -> Result<Vec<(DetClass, ClassCurves)>> {
    let v: Value = crate::util::fsx::read_json(path)?;
    let m = v.as_object().ok_or_else(|| Error::data(path, "expected an object keyed by \"class:threshold\""))?;
    let mut by: std::collections::BTreeMap<usize, (DetClass, ClassCurves)> = Default::default();
    for (k, e) in m {
        let (c, t) = k.split_once(':').ok_or_else(|| Error::data(path, format!("key {k:?}: expected \"class:threshold\"")))?;
        let class = DetClass::from_name(c).ok_or_else(|| Error::data(path, format!("key {k:?}: unknown class {c:?}")))?;
        let th: f64 = t.parse().map_err(|_| Error::data(path, format!("key {k:?}: threshold {t:?} is not a number")))?;
        let arr = |name: &str| -> Result<Vec<f64>> {
            e.get(name)
                .and_then(|a| a.as_array())
                .ok_or_else(|| Error::data(path, format!("{k}.{name}: expected an array")))?
                .iter()
                .map(|x| Ok(x.as_f64().unwrap_or(f64::NAN)))
                .collect()
        };
        let (recall, precision) = (arr("recall")?, arr("precision")?);
        if recall.len() != precision.len() {
            return Err(Error::data(path, format!("{k}: recall has {} points, precision {}", recall.len(), precision.len())));
        }
        let md = crate::eval::nuscenes::accumulate::MetricData {
            recall: recall.clone(),
            precision: precision.clone(),
            ..crate::eval::nuscenes::accumulate::MetricData::no_predictions()
        };
        let ap = if precision.len() == crate::eval::nuscenes::accumulate::NELEM {
            crate::eval::nuscenes::metrics::calc_ap(&md, 0.1, 0.1)
        } else {
            f64::NAN
        };
        let idx = DetClass::ALL.iter().position(|x| *x == class).unwrap_or(99);
        by.entry(idx).or_insert_with(|| (class, Vec::new())).1.push((th, recall, precision, ap));
    }
    let mut out: Vec<(DetClass, ClassCurves)> = by.into_values().collect();
    for (_, c) in &mut out {
        c.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(out)
}

/// `viz pr`.
pub fn pr(a: &VizPrArgs) -> Result<PathBuf> {
    let details = if a.details.is_dir() { a.details.join("eval/metrics_details.json") } else { a.details.clone() };
    let out = a.out.clone().unwrap_or_else(|| details.with_file_name("pr.png"));
    render_pr(&details, &a.classes, &out)?;
    Ok(out)
}

/// PR curves of `details` (only `classes` when not empty) into `out`.
pub fn render_pr(details: &Path, classes: &[String], out: &Path) -> Result<Canvas> {
    for c in classes {
        if DetClass::from_name(c).is_none() {
            return Err(Error::config("--classes", format!("unknown class {c:?}")));
        }
    }
    let data = read_pr(details)?;
    let plots: Vec<Plot> = data
        .iter()
        .filter(|(c, _)| classes.is_empty() || classes.iter().any(|x| x == c.name()))
        .map(|(c, curves)| {
            let mean_ap = curves.iter().map(|x| x.3).sum::<f64>() / curves.len().max(1) as f64;
            let mut p = Plot::new(format!("{}  (AP {:.3})", c.name(), mean_ap), "recall", "precision");
            p.x_range = Some((-0.02, 1.02));
            p.y_range = Some((-0.02, 1.05));
            // Curves often coincide (every threshold at precision 1): earlier thresholds are drawn wider
            // underneath the later ones, so each stays visible.
            let n = curves.len();
            for (i, (t, r, pr, ap)) in curves.iter().enumerate() {
                p.add(format!("{t} m: AP {ap:.3}"), r.iter().copied().zip(pr.iter().copied()).collect(), color::categorical(i), Line::Solid);
                if let Some(s) = p.series.last_mut() {
                    s.width = 2.0 + 2.5 * (n - 1 - i) as f32;
                }
            }
            p
        })
        .collect();
    if plots.is_empty() {
        return Err(Error::data(details, "no class to plot"));
    }
    let c = grid(&plots, 5.min(plots.len()), 400, 340)?;
    c.save_png(out)?;
    Ok(c)
}
