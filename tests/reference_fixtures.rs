//! Equality with the reference implementations, on the fixtures in ../shared/data/reference (read
//! its PROVENANCE.md and each meta.json): tensors that unmodified spconv 2.3.8 and Pointcept PT-v3m1
//! (commit d74c646) computed on CPU, single-threaded, from seeded random weights and the real nuScenes
//! demo sweep. The fixtures are read in place (they derive from non-commercial data) and never copied.
//!
//! Tolerances (float32 throughout; the reference and we sum in different orders):
//! * spconv ops: ≤ 1e-5 absolute on outputs of magnitude ≤ 2.5 (the reference is within 2e-7 of a
//!   float64 dense conv, meta.json `convention_checks`); index sets exactly equal.
//! * PT-v3m1: serialization codes, orders, inverses, pooled grids and pooling inverses exactly
//!   equal; features per stage as [`STAGE_TOL`] says, the final decoder output ≤ 1e-5 (issue 12 asks
//!   1e-4).
mod common;
use ghostpoint::nn::kmap::{rows3, KernelMap, KmapBackend};
use ghostpoint::nn::ptv3::level::{GivenPerms, Hierarchy};
use ghostpoint::nn::ptv3::{PointBatch, Ptv3, Ptv3Config, Ptv3Mode};
use ghostpoint::nn::spconv::{apply_kernel, kernel_from_spconv};
use ghostpoint::util::rng::Rng;
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, Device, Kind, Tensor};

fn read(path: &Path) -> HashMap<String, Tensor> {
    Tensor::read_safetensors(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_iter().collect()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.size(), b.size());
    (a.to_kind(Kind::Double) - b.to_kind(Kind::Double)).abs().max().double_value(&[])
}

/// `(batch [M], grid [M, 3])` int64 from spconv's `[M, 4] = (b, i0, i1, i2)` int32 indices.
fn split_indices(ind: &Tensor) -> (Tensor, Tensor) {
    let ind = ind.to_kind(Kind::Int64);
    (ind.select(1, 0), ind.narrow(1, 1, 3).contiguous())
}

fn index_rows(ind: &Tensor) -> Vec<[i64; 4]> {
    let v: Vec<i64> = Vec::try_from(&ind.to_kind(Kind::Int64).contiguous().view([-1])).unwrap();
    v.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
}

#[test]
fn spconv_subm_strided_and_inverse_equal_spconv() {
    let Some(dir) = common::shared("spconv_subm_strided_and_inverse_equal_spconv") else { return };
    let t = read(&dir.join("data/reference/spconv_ops/spconv_ops.safetensors"));
    let (batch, grid) = split_indices(&t["input.indices"]);
    let x = &t["input.features"];

    // SubMConv3d(4→8, k3): rows in input order, out[i] = b + Σ_κ W[κ]·in[i + κ − 1].
    let subm = KernelMap::submanifold(&batch, &grid, 3, KmapBackend::Hash).unwrap();
    let y1 = apply_kernel(x, &kernel_from_spconv(&t["subm.weight"]).unwrap(), Some(&t["subm.bias"]), &subm).unwrap();
    assert!(t["stage1_subm.indices"].equal(&t["input.indices"]));
    let d1 = max_abs_diff(&y1, &t["stage1_subm.features"]);
    assert!(d1 <= 1e-5, "subm: max |diff| {d1}");

    // SparseConv3d(8→16, k3, s2, p1) in the 24³ grid: the same output set (spconv emits it in hash
    // order, so rows are matched by index) and the same values.
    let (down, ob, og) = KernelMap::strided_in(&batch, &grid, 3, 2, 1, Some([24, 24, 24])).unwrap();
    let y2 = apply_kernel(&y1, &kernel_from_spconv(&t["down.weight"]).unwrap(), Some(&t["down.bias"]), &down).unwrap();
    let y2_theirs_order = y2.index_select(0, &match_rows(&ob, &og, &t["stage2_down.indices"]));
    let d2 = max_abs_diff(&y2_theirs_order, &t["stage2_down.features"]);
    assert!(d2 <= 1e-5, "strided: max |diff| {d2}");
    // Without the spatial shape, inputs in the last cell reach one more output cell (o = 12).
    let (unbounded, _, _) = KernelMap::strided(&batch, &grid, 3, 2, 1).unwrap();
    assert!(unbounded.n_out > down.n_out, "the fixture has voxels at index 23 (meta.json: corner and edge voxels)");

    // SparseInverseConv3d(16→8, key "down2"): back onto the input sites, in input order.
    let inv = down.transposed().unwrap();
    let y3 = apply_kernel(&y2, &kernel_from_spconv(&t["inverse.weight"]).unwrap(), Some(&t["inverse.bias"]), &inv).unwrap();
    assert!(t["stage3_inverse.indices"].equal(&t["input.indices"]));
    let d3 = max_abs_diff(&y3, &t["stage3_inverse.features"]);
    assert!(d3 <= 1e-5, "inverse: max |diff| {d3}");
}

/// Max |ours − Pointcept| allowed per stage of the PT-v3m1 fixture (float32, magnitudes ≤ 6.1).
/// Measured 2026-12-17 (printed by the test): 6e-7 after the stem, ≤ 4.1e-6 at every stage, 1.7e-6
/// on the decoder output.
const STAGE_TOL: f64 = 2e-5;

/// The fixture's model: Pointcept's PT-v3m1 quirks (the `pointcept-m1` preset) at the sizes in
/// meta.json `config` (our `tiny` sizes), encoder–decoder, input serialization not shuffled.
fn fixture_config() -> Ptv3Config {
    let tiny = Ptv3Config::tiny();
    Ptv3Config {
        shuffle_orders: false,
        drop_path: 0.0,
        mode: Ptv3Mode::EncoderDecoder,
        enc_depths: tiny.enc_depths,
        enc_channels: tiny.enc_channels,
        enc_num_head: tiny.enc_num_head,
        enc_patch_size: tiny.enc_patch_size,
        dec_depths: tiny.dec_depths,
        dec_channels: tiny.dec_channels,
        dec_num_head: tiny.dec_num_head,
        dec_patch_size: tiny.dec_patch_size,
        ..Ptv3Config::pointcept_m1()
    }
}

fn fixture_batch(input: &HashMap<String, Tensor>) -> PointBatch {
    let feat: Vec<f32> = Vec::try_from(&input["feat"].contiguous().view([-1])).unwrap();
    let coord: Vec<f32> = Vec::try_from(&input["coord"].contiguous().view([-1])).unwrap();
    let grid: Vec<i32> = Vec::try_from(&input["grid_coord"].contiguous().view([-1])).unwrap();
    let coord: Vec<[f32; 3]> = coord.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let grid: Vec<[i32; 3]> = grid.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let n = input["offset"].int64_value(&[0]) as usize;
    PointBatch::from_rows(&feat, 4, &coord, &grid, &[n], Device::Cpu).unwrap()
}

/// The permutations Pointcept's four poolings drew (`output:pool_perm`, row s − 1 for enc{s}.down).
fn pool_perms(out: &HashMap<String, Tensor>) -> GivenPerms {
    let p: Vec<i64> = Vec::try_from(&out["pool_perm"].contiguous().view([-1])).unwrap();
    GivenPerms { input: None, pooled: p.chunks_exact(4).map(|r| r.iter().map(|&i| i as usize).collect()).collect() }
}

/// Compare a stage against the fixture's head/tail rows and float64 column sums; returns the max
/// abs difference over the compared rows.
fn stage_diff(name: &str, ours: &Tensor, inter: &HashMap<String, Tensor>) -> f64 {
    let n = ours.size()[0];
    let head = max_abs_diff(&ours.narrow(0, 0, 256), &inter[&format!("{name}.feat_head")]);
    let tail = max_abs_diff(&ours.narrow(0, n - 256, 256), &inter[&format!("{name}.feat_tail")]);
    let ours64 = ours.to_kind(Kind::Double);
    let colsum = ours64.sum_dim_intlist([0i64].as_slice(), false, Kind::Double);
    let colabs = ours64.abs().sum_dim_intlist([0i64].as_slice(), false, Kind::Double);
    // Column sums over N rows: the per-row tolerance times N bounds their difference.
    let sum_tol = STAGE_TOL * n as f64;
    let ds = max_abs_diff(&colsum, &inter[&format!("{name}.feat_colsum_f64")]);
    let da = max_abs_diff(&colabs, &inter[&format!("{name}.feat_colabssum_f64")]);
    assert!(ds <= sum_tol && da <= sum_tol, "{name}: column sums differ by {ds} / {da} (bound {sum_tol})");
    println!("{name}: head {head:.2e}, tail {tail:.2e}, column sums {ds:.2e} / {da:.2e} over {n} rows");
    head.max(tail)
}

#[test]
fn ptv3_m1_loads_pointcept_weights_and_reproduces_its_forward() {
    let Some(dir) = common::shared("ptv3_m1_loads_pointcept_weights_and_reproduces_its_forward") else { return };
    let dir = dir.join("data/reference/pointcept_ptv3_tiny");
    let input = read(&dir.join("input.safetensors"));
    let out = read(&dir.join("output.safetensors"));
    let inter = read(&dir.join("intermediates.safetensors"));
    let cfg = fixture_config();
    let vs = nn::VarStore::new(Device::Cpu);
    let model = Ptv3::new(&vs.root(), &cfg).unwrap();
    let report = model.load_pointcept(&dir.join("model.safetensors")).unwrap();
    assert!(report.missing.is_empty() && report.unexpected.is_empty(), "{report:?}");
    let params: i64 = model.pointcept_entries().iter().filter(|e| e.trainable).map(|e| e.numel()).sum();
    assert_eq!(params, 4_526_320, "meta.json num_params");

    let batch = fixture_batch(&input);
    assert_eq!(batch.len(), 15_741);
    // Our Pointcept-style preprocessing of the raw sweep (meta.json `input`: |x|, |y| < 15 m, 0.05 m
    // grid, the first point per voxel) gives the fixture's input bit for bit.
    let sweep = dir.join("../../real/nuscenes/mmdet3d_demo/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin");
    let (raw, _) = ghostpoint::data::pcd::read(&sweep).unwrap();
    let crop: Vec<[f32; 5]> = raw.into_iter().filter(|p| p[0].abs() < 15.0 && p[1].abs() < 15.0).collect();
    assert_eq!(crop.len(), 27_338, "meta.json input.n_cropped");
    let ours = PointBatch::pointcept_grid_sample(&crop, 0.05, Device::Cpu).unwrap();
    assert!(ours.feat.equal(&batch.feat) && ours.grid.equal(&batch.grid) && ours.coord.equal(&batch.coord));
    let perms = pool_perms(&out);

    // Geometry: the same codes, orders and inverses at level 0 (rows follow config.order), the same
    // pooled grids and pooling inverses at levels 1–4.
    let h = Hierarchy::build(&batch, 5, &cfg.orders, cfg.shuffle_plan(), cfg.kmap, &mut Rng::new(0), Some(&perms)).unwrap();
    assert_eq!(h.origins, vec![[0, 0, 0]], "Pointcept's grid starts at 0 on every axis");
    assert_eq!(h.levels[0].ser.depth, 10, "meta.json levels[0].serialized_depth");
    assert!(h.levels[0].ser.code.equal(&out["code"]), "level-0 codes");
    assert!(h.levels[0].ser.order.equal(&out["order"]), "level-0 orders");
    assert!(h.levels[0].ser.inverse.equal(&out["inverse"]), "level-0 inverses");
    for s in 1..5 {
        let grid = &inter[&format!("enc{s}.grid_coord")];
        assert!(h.levels[s].grid.equal(&grid.to_kind(Kind::Int64)), "level-{s} grid");
        let inv = &inter[&format!("enc{s}.pooling_inverse")];
        assert!(h.pools[s - 1].inverse.equal(&inv.to_kind(Kind::Int64)), "pooling inverse into level {s}");
    }

    let y = tch::no_grad(|| model.forward_with(&batch, &mut Rng::new(0), false, Some(&perms))).unwrap();
    let mut worst = stage_diff("embedding", &y.embedding, &inter);
    for s in 0..4 {
        worst = worst.max(stage_diff(&format!("enc{s}"), &y.levels[s].feat, &inter));
    }
    let enc = max_abs_diff(&y.levels[4].feat, &out["enc_feat"]);
    println!("enc4 (deepest, all {} rows): {enc:.2e}", out["enc_n"].int64_value(&[0]));
    // decoder_stages: dec3, dec2, dec1, dec0.
    for (i, s) in [3, 2, 1].into_iter().enumerate() {
        worst = worst.max(stage_diff(&format!("dec{s}"), &y.decoder_stages[i], &inter));
    }
    let dec = y.decoder.as_ref().unwrap();
    let fin = max_abs_diff(dec, &out["feat"]);
    println!("decoder output (all 15,741 rows): {fin:.2e}; worst compared stage rows {worst:.2e}");
    assert!(worst.max(enc) <= STAGE_TOL, "a stage differs by {:.2e}", worst.max(enc));
    assert!(fin <= 1e-5, "decoder output differs by {fin:.2e} (issue 12 asks ≤ 1e-4; measured 1.7e-6)");

    // The quirk matters: with the m2 xCPE input (the summed features) the output moves far away.
    let m2 = Ptv3Config { unpool_cpe_input: ghostpoint::nn::ptv3::UnpoolCpeInput::Summed, ..cfg.clone() };
    let vs2 = nn::VarStore::new(Device::Cpu);
    let model2 = Ptv3::new(&vs2.root(), &m2).unwrap();
    model2.load_pointcept(&dir.join("model.safetensors")).unwrap();
    let y2 = tch::no_grad(|| model2.forward_with(&batch, &mut Rng::new(0), false, Some(&perms))).unwrap();
    assert!(max_abs_diff(y2.decoder.as_ref().unwrap(), &out["feat"]) > 0.1);
}

/// Rows of `ours` reordered to the reference's rows, matched by `(b, i0, i1, i2)` index.
fn match_rows(ours_batch: &Tensor, ours_grid: &Tensor, theirs: &Tensor) -> Tensor {
    let ours: Vec<[i64; 4]> = Vec::<i64>::try_from(ours_batch)
        .unwrap()
        .into_iter()
        .zip(rows3(ours_grid).unwrap())
        .map(|(b, g)| [b, g[0], g[1], g[2]])
        .collect();
    let row_of: HashMap<[i64; 4], i64> = ours.iter().enumerate().map(|(i, r)| (*r, i as i64)).collect();
    let theirs = index_rows(theirs);
    assert_eq!(ours.len(), theirs.len(), "output sites");
    Tensor::from_slice(&theirs.iter().map(|r| *row_of.get(r).unwrap_or_else(|| panic!("site {r:?} missing"))).collect::<Vec<_>>())
}

/// OpenPCDet's VoxelResBackBone8x + HeightCompression on ≈2,000 voxels of the real sweep (fixture 3):
/// our voxelization reproduces spconv's Point2VoxelCPU3d + MeanVFE, the CNN loads OpenPCDet's
/// state_dict by name and reproduces every scale, the encoded tensor and the BEV window.
#[test]
fn voxel_res_backbone_8x_loads_openpcdet_weights_and_reproduces_its_outputs() {
    use ghostpoint::nn::spunet::{load_openpcdet, SpUnet, SpUnetConfig};
    let Some(dir) = common::shared("voxel_res_backbone_8x_loads_openpcdet_weights_and_reproduces_its_outputs") else { return };
    let dir = dir.join("data/reference/openpcdet_voxelres8x");
    let input = read(&dir.join("input.safetensors"));
    let out = read(&dir.join("output.safetensors"));
    let cfg = SpUnetConfig::default();

    // Voxelization: the same voxels in the same (first-appearance) order, counts and means.
    let pts: Vec<f32> = Vec::try_from(&input["points"].contiguous().view([-1])).unwrap();
    let v = cfg.grid().voxelize(&pts, 5, cfg.max_points_per_voxel, cfg.max_voxels).unwrap();
    let coords = input["voxel_coords"].to_kind(Kind::Int64);
    let n = coords.size()[0];
    assert_eq!(v.coords.len() as i64, n, "meta.json: 2,004 voxels");
    let zyx = Tensor::from_slice(&v.coords.iter().flat_map(|c| c.map(|x| x as i64)).collect::<Vec<_>>()).view([n, 3]);
    assert!(zyx.equal(&coords.narrow(1, 1, 3)), "voxel coordinates and their order");
    let counts: Vec<i32> = Vec::try_from(&input["voxel_num_points"]).unwrap();
    assert_eq!(v.num_points.iter().map(|&c| c as i32).collect::<Vec<_>>(), counts);
    let feat = Tensor::from_slice(&v.features.concat()).view([n, 5]);
    let dv = max_abs_diff(&feat, &input["voxel_features"]);
    assert!(dv <= 1e-5, "mean VFE differs by {dv:.2e} (features up to 255)");

    let vs = nn::VarStore::new(Device::Cpu);
    let model = SpUnet::new(&vs.root(), &cfg).unwrap();
    let report = load_openpcdet(&vs, &dir.join("model.safetensors")).unwrap();
    assert!(report.missing.is_empty() && report.unexpected.is_empty(), "{report:?}");
    let batch = coords.select(1, 0);
    let y = tch::no_grad(|| model.forward(&input["voxel_features"], &batch, &coords.narrow(1, 1, 3), false)).unwrap();

    // x_conv1 keeps the input rows; x_conv2..4 and the encoded tensor come in spconv's hash order.
    let d1 = max_abs_diff(&y.x_conv[0].feat, &out["x_conv1.features"]);
    assert!(out["x_conv1.indices"].equal(&input["voxel_coords"]));
    let mut worst = d1;
    for s in 1..4 {
        let t = &y.x_conv[s];
        let perm = match_rows(&t.batch, &t.grid, &out[&format!("x_conv{}.indices", s + 1)]);
        let d = max_abs_diff(&t.feat.index_select(0, &perm), &out[&format!("x_conv{}.features", s + 1)]);
        println!("x_conv{}: {} rows, max |diff| {d:.2e}", s + 1, perm.size()[0]);
        worst = worst.max(d);
    }
    let e = &y.encoded;
    assert_eq!(e.shape, [2, 180, 180]);
    let perm = match_rows(&e.batch, &e.grid, &out["encoded_spconv_tensor.indices"]);
    let de = max_abs_diff(&e.feat.index_select(0, &perm), &out["encoded_spconv_tensor.features"]);
    println!("x_conv1 max |diff| {d1:.2e}; encoded ({} rows) {de:.2e}", perm.size()[0]);
    assert!(worst.max(de) <= 1e-4, "a scale differs by {:.2e}", worst.max(de));
    // Not vacuous: the outputs are far from zero, and the same network with its own random weights
    // lands far from the reference.
    assert!(out["encoded_spconv_tensor.features"].abs().max().double_value(&[]) > 0.1);
    let vs_random = nn::VarStore::new(Device::Cpu);
    let random = SpUnet::new(&vs_random.root(), &cfg).unwrap();
    let yr = tch::no_grad(|| random.forward(&input["voxel_features"], &batch, &coords.narrow(1, 1, 3), false)).unwrap();
    assert!(max_abs_diff(&yr.x_conv[0].feat, &out["x_conv1.features"]) > 0.1);

    // Height compression: [1, 256, 180, 180], channel c·2 + d; the stored 20 × 20 window at (80, 80)
    // and exact zeros outside it.
    let bev = e.height_compression(1).unwrap();
    assert_eq!(bev.size(), vec![1, 256, 180, 180]);
    let win = bev.narrow(2, 80, 20).narrow(3, 80, 20);
    let dw = max_abs_diff(&win, &out["spatial_features_window"]);
    assert!(dw <= 1e-4, "BEV window differs by {dw:.2e}");
    let outside = bev.abs().sum(Kind::Double).double_value(&[]) - win.abs().sum(Kind::Double).double_value(&[]);
    assert_eq!(outside, 0.0, "the BEV is zero outside the window");
}
