//! PTv3 properties on the tiny config (CPU): shapes, input-order invariance, determinism, gradients
//! to every parameter, checkpoint round trips, parameter counts and Pointcept names.
use super::procedural_scan::{concat, synthetic_scan};
use super::*;
use crate::nn::ptv3::export::Layout;
use crate::util::rng::Rng;
use tch::{nn, Device, Kind, Tensor};

fn small_batch(seed: u64) -> PointBatch {
    let mut rng = Rng::new(seed);
    let scans: Vec<_> = (0..2).map(|_| synthetic_scan(&mut rng, 6, 600, 5.0)).collect();
    let (p, g, o) = concat(&scans);
    PointBatch::from_parts(&p, &g, &o, Device::Cpu).unwrap()
}

fn tiny(mode: Ptv3Mode) -> Ptv3Config {
    let mut c = Ptv3Config::tiny().with_mode(mode);
    c.enc_patch_size = vec![32; 5];
    c.dec_patch_size = vec![32; 4];
    c
}

fn build(cfg: &Ptv3Config, seed: i64) -> (nn::VarStore, Ptv3) {
    tch::manual_seed(seed);
    let vs = nn::VarStore::new(Device::Cpu);
    let m = Ptv3::new(&vs.root(), cfg).unwrap();
    (vs, m)
}

fn max_abs(t: &Tensor) -> f64 {
    t.abs().max().double_value(&[])
}

#[test]
fn forward_shapes_in_both_modes() {
    let b = small_batch(1);
    let n0 = b.len() as i64;
    assert!(n0 > 1000, "{n0} points");
    let h = crate::nn::ptv3::level::Hierarchy::build(
        &b,
        5,
        &crate::nn::serialize::Curve::ALL,
        crate::nn::ptv3::level::ShufflePlan::ALWAYS,
        Default::default(),
        &mut Rng::new(0),
        None,
    )
    .unwrap();
    let sizes: Vec<i64> = h.levels.iter().map(|l| l.len()).collect();
    let pairs = h.levels[0].kmap(3).unwrap().counts.iter().sum::<i64>();
    assert!(pairs > n0 / 2 && sizes[4] < sizes[0] / 4, "levels {sizes:?}, level-0 neighbour pairs {pairs}");
    eprintln!("levels {sizes:?}, level-0 neighbour pairs {pairs}");
    let (_vs, m) = build(&tiny(Ptv3Mode::EncoderDecoder), 0);
    let out = m.forward(&b, &mut Rng::new(0), false).unwrap();
    assert_eq!(out.decoder.as_ref().unwrap().size(), vec![n0, 32]);
    assert!(out.upcast.is_none());
    assert_eq!(out.levels.len(), 5);
    for (s, l) in out.levels.iter().enumerate() {
        let n = l.feat.size()[0];
        assert_eq!(l.feat.size()[1], Ptv3Config::tiny().enc_channels[s]);
        assert_eq!((l.grid.size(), l.coord.size(), l.batch.size()), (vec![n, 3], vec![n, 3], vec![n]));
        if s > 0 {
            let prev = out.levels[s - 1].feat.size()[0];
            assert!(n < prev || (s > 1 && n == prev), "level {s}: {n} cells, level {} has {prev}", s - 1);
            assert_eq!(out.pooling_inverse[s - 1].size(), vec![out.levels[s - 1].feat.size()[0]]);
        }
    }
    // Pooled cells are floor(grid / 2^s) of the input cells (per-sample-min input frame).
    let g0 = &out.levels[0].grid;
    let inv = out.pooling_inverse[0].shallow_clone();
    let parent = out.levels[1].grid.index_select(0, &inv);
    assert!(parent.equal(&g0.floor_divide_scalar(2)));

    let (_vs, m) = build(&tiny(Ptv3Mode::EncoderOnly { up_cast_level: 2 }), 0);
    let out = m.forward(&b, &mut Rng::new(0), false).unwrap();
    let up = out.upcast.unwrap();
    let n2 = out.levels[2].feat.size()[0];
    assert_eq!(up.feat.size(), vec![n2, 64 + 128 + 256]);
    assert_eq!(m.out_channels(), 448);
    assert_eq!(up.point_to_voxel.size(), vec![n0]);
    // The first channels are the level-2 encoder features themselves.
    assert!(up.feat.narrow(1, 0, 64).equal(&out.levels[2].feat));
    // Every input point maps into its level-2 cell, keys are unique.
    let cell = up.grid.index_select(0, &up.point_to_voxel);
    assert!(cell.equal(&b.grid.floor_divide_scalar(4)));
    assert_eq!(up.key.internal_unique2(true, false, false).0.size()[0], n2);
    assert!(out.decoder.is_none());

    // Sonata counts up-cast steps from the deepest level: 1 step → level 3, 128 + 256 channels.
    let (_vs, m) = build(&tiny(Ptv3Mode::EncoderOnly { up_cast_level: 1 }), 0);
    let out = m.forward(&b, &mut Rng::new(0), false).unwrap();
    let up = out.upcast.unwrap();
    assert_eq!((up.level, up.feat.size()), (3, vec![out.levels[3].feat.size()[0], 384]));
}

#[test]
fn output_is_independent_of_input_point_order() {
    let b = small_batch(2);
    let n = b.len();
    let mut rng = Rng::new(11);
    // Permute within samples (rows stay grouped by sample, as offsets require).
    let mut perm = Vec::new();
    let mut start = 0;
    for &o in &b.offsets {
        let mut seg: Vec<usize> = (start..o).collect();
        rng.shuffle(&mut seg);
        perm.extend(seg);
        start = o;
    }
    let pb = b.permuted_within_samples(&perm).unwrap();
    for mode in [Ptv3Mode::EncoderDecoder, Ptv3Mode::EncoderOnly { up_cast_level: 2 }] {
        let (_vs, m) = build(&tiny(mode), 3);
        let a = m.forward(&b, &mut Rng::new(5), false).unwrap();
        let p = m.forward(&pb, &mut Rng::new(5), false).unwrap();
        if let (Some(da), Some(dp)) = (&a.decoder, &p.decoder) {
            let back = da.index_select(0, &Tensor::from_slice(&perm.iter().map(|&i| i as i64).collect::<Vec<_>>()));
            let d = max_abs(&(back - dp));
            assert!(d < 1e-4 * (1.0 + max_abs(dp)), "decoder differs by {d}");
        }
        if let (Some(ua), Some(up)) = (&a.upcast, &p.upcast) {
            // Match level-2 voxels by key.
            let (sa, ia) = ua.key.sort(0, false);
            let (sp, ip) = up.key.sort(0, false);
            assert!(sa.equal(&sp));
            let d = max_abs(&(ua.feat.index_select(0, &ia) - up.feat.index_select(0, &ip)));
            assert!(d < 1e-4 * (1.0 + max_abs(&up.feat)), "upcast differs by {d}");
        }
        assert_eq!(n, pb.len());
    }
}

/// A sample's features do not depend on the samples batched with it (what data parallelism relies
/// on): scan A alone, and after a larger scan B whose grid starts 40 cells lower on x (so that one
/// batch-wide origin or one batch-wide curve depth would move A's codes and patches), give the same
/// up-cast features in eval mode (no batch statistics, no drop path).
#[test]
fn a_sample_encodes_alike_alone_and_batched() {
    let mut rng = Rng::new(21);
    let a = synthetic_scan(&mut rng, 6, 500, 5.0);
    let b = synthetic_scan(&mut rng, 8, 700, 9.0);
    let shift = |g: &[[i32; 3]], dx: i32| g.iter().map(|c| [c[0] + dx, c[1], c[2]]).collect::<Vec<_>>();
    let ga = shift(&a.grid, 40);
    let alone = PointBatch::from_parts(&a.points, &ga, &[a.points.len()], Device::Cpu).unwrap();
    let mut p = b.points.clone();
    p.extend_from_slice(&a.points);
    let mut g = b.grid.clone();
    g.extend(ga.iter().copied());
    let both = PointBatch::from_parts(&p, &g, &[b.points.len(), p.len()], Device::Cpu).unwrap();
    let (_vs, m) = build(&tiny(Ptv3Mode::EncoderOnly { up_cast_level: 2 }), 6);
    let ua = m.forward(&alone, &mut Rng::new(5), false).unwrap().upcast.unwrap();
    let ub = m.forward(&both, &mut Rng::new(5), false).unwrap().upcast.unwrap();
    let rows = ub.batch.eq(1).nonzero().squeeze_dim(1);
    let (fb, gb) = (ub.feat.index_select(0, &rows), ub.grid.index_select(0, &rows));
    // Match cells by their caller-frame coordinates.
    let key = |g: &Tensor| g.select(1, 0) * 1_000_000 + g.select(1, 1) * 1000 + g.select(1, 2);
    let (ka, ia) = key(&ua.grid).sort(0, false);
    let (kb, ib) = key(&gb).sort(0, false);
    assert!(ka.equal(&kb), "the same cells");
    let d = max_abs(&(ua.feat.index_select(0, &ia) - fb.index_select(0, &ib)));
    assert!(d < 1e-5 * (1.0 + max_abs(&ua.feat)), "A's features differ by {d} when batched with B");
}

#[test]
fn deterministic_under_a_seed() {
    let b = small_batch(3);
    let cfg = tiny(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
    let (_vs, m) = build(&cfg, 4);
    let run = |seed: u64| m.forward(&b, &mut Rng::new(seed), true).unwrap().upcast.unwrap().feat;
    let (a, a2, c) = (run(7), run(7), run(8));
    assert!(a.equal(&a2), "same seed must give identical output");
    assert!(!a.equal(&c), "a different seed changes shuffles and drop-path");
    // A second model with copied weights gives the same output.
    let (mut vs2, m2) = build(&cfg, 40);
    vs2.copy(&_vs).unwrap();
    assert!(m2.forward(&b, &mut Rng::new(7), true).unwrap().upcast.unwrap().feat.equal(&a));
}

#[test]
fn gradients_reach_every_parameter() {
    let b = small_batch(4);
    for mode in [Ptv3Mode::EncoderDecoder, Ptv3Mode::EncoderOnly { up_cast_level: 2 }] {
        let (vs, m) = build(&tiny(mode), 5);
        let out = m.forward(&b, &mut Rng::new(1), true).unwrap();
        let y = out.decoder.or(out.upcast.map(|u| u.feat)).unwrap();
        let probe = Tensor::randn(y.size(), (Kind::Float, Device::Cpu));
        (y * probe).sum(Kind::Float).backward();
        let mut n = 0;
        for (name, v) in vs.variables() {
            if v.requires_grad() {
                let g = v.grad();
                assert!(g.defined() && max_abs(&g) > 0.0, "{mode:?}: no gradient for {name}");
                n += 1;
            }
        }
        let entries = m.pointcept_entries();
        assert_eq!(n, entries.iter().filter(|e| e.trainable).count());
    }
}

#[test]
fn checkpoint_round_trips_with_internal_and_pointcept_names() {
    let b = small_batch(5);
    let cfg = tiny(Ptv3Mode::EncoderDecoder);
    let (vs, m) = build(&cfg, 6);
    // A training forward moves the BatchNorm running statistics away from their init.
    m.forward(&b, &mut Rng::new(1), true).unwrap();
    let want = m.forward(&b, &mut Rng::new(2), false).unwrap().decoder.unwrap();
    let dir = std::env::temp_dir().join(format!("gp-ptv3-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let internal = dir.join("model.safetensors");
    export::save_varstore(&vs, &internal).unwrap();
    let (mut vs2, m2) = build(&cfg, 99);
    assert!(!m2.forward(&b, &mut Rng::new(2), false).unwrap().decoder.unwrap().equal(&want));
    export::load_varstore(&mut vs2, &internal).unwrap();
    assert!(m2.forward(&b, &mut Rng::new(2), false).unwrap().decoder.unwrap().equal(&want));

    let pc = dir.join("pointcept.safetensors");
    m.save_pointcept(&pc).unwrap();
    let file = Tensor::read_safetensors(&pc).unwrap();
    let stem = file.iter().find(|(n, _)| n == "embedding.stem.conv.weight").unwrap();
    assert_eq!(stem.1.size(), vec![16, 5, 5, 5, 5]);
    let (_vs3, m3) = build(&cfg, 98);
    let report = m3.load_pointcept(&pc).unwrap();
    assert!(report.missing.is_empty() && report.unexpected.is_empty(), "{report:?}");
    assert!(m3.forward(&b, &mut Rng::new(2), false).unwrap().decoder.unwrap().equal(&want));
    // An encoder-only model loads the encoder part and reports the decoder entries as unexpected.
    let (_vs4, m4) = build(&tiny(Ptv3Mode::EncoderOnly { up_cast_level: 2 }), 97);
    let r4 = m4.load_pointcept(&pc).unwrap();
    assert!(r4.missing.is_empty() && r4.unexpected.iter().all(|n| n.starts_with("dec.")) && !r4.unexpected.is_empty());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn parameter_counts_match_pointcept() {
    let mut cfg = Ptv3Config::nuscenes_base();
    cfg.in_channels = 4;
    let t4 = ParamTable::for_config(&cfg).unwrap();
    assert_eq!((t4.total_with_decoder, t4.total_encoder_only), (46_158_272, 38_664_640));
    cfg.in_channels = 5;
    let t5 = ParamTable::for_config(&cfg).unwrap();
    assert_eq!((t5.total_with_decoder, t5.total_encoder_only), (46_162_272, 38_668_640));
    assert_eq!(t5.rows[0], ("embedding".to_string(), 125 * 5 * 32 + 64));
    // Per block 40C² + 17C (§A8): enc3 blocks, C = 256.
    let blk = t5.rows.iter().find(|r| r.0 == "enc.enc3.block0").unwrap().1;
    assert_eq!(blk, 40 * 256 * 256 + 17 * 256);
    let text = t5.to_string();
    assert!(text.contains("46162272") && text.contains("enc.enc1.down"), "{text}");
    // The encoder-only model is exactly the encoder rows.
    let tiny_cfg = Ptv3Config::tiny().with_mode(Ptv3Mode::EncoderOnly { up_cast_level: 2 });
    let (vs, _m) = build(&tiny_cfg, 0);
    let n: i64 = vs.trainable_variables().iter().map(|v| v.numel() as i64).sum();
    assert_eq!(n, ParamTable::for_config(&tiny_cfg).unwrap().total_encoder_only);
}

#[test]
fn export_names_and_shapes_match_the_checked_in_pointcept_list() {
    let text = include_str!("../../../data/ptv3_pointcept_names_nuscenes_base.txt");
    let want: Vec<String> = text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()).map(|l| l.to_string()).collect();
    let mut cfg = Ptv3Config::nuscenes_base();
    cfg.in_channels = 4;
    let vs = nn::VarStore::new(Device::Cpu);
    let m = tch::no_grad(|| Ptv3::new(&vs.root(), &cfg)).unwrap();
    let got: Vec<String> = m
        .pointcept_entries()
        .iter()
        .map(|e| format!("{} [{}]", e.name, e.shape().iter().map(|s| s.to_string()).collect::<Vec<_>>().join(",")))
        .collect();
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(g, w);
    }
    assert!(m.pointcept_entries().iter().any(|e| e.layout == Layout::BnCounter));
}

#[test]
fn m1_unpool_cpe_switch_changes_the_decoder_only() {
    let b = small_batch(6);
    let mut cfg = tiny(Ptv3Mode::EncoderDecoder);
    let (vs, m) = build(&cfg, 8);
    cfg.unpool_cpe_input = UnpoolCpeInput::SkipOnly;
    let (mut vs1, m1) = build(&cfg, 9);
    vs1.copy(&vs).unwrap();
    let a = m.forward(&b, &mut Rng::new(3), false).unwrap();
    let c = m1.forward(&b, &mut Rng::new(3), false).unwrap();
    let d = max_abs(&(&a.levels[4].feat - &c.levels[4].feat));
    assert!(a.levels[4].feat.equal(&c.levels[4].feat), "encoder differs by {d}");
    assert!(!a.decoder.unwrap().equal(&c.decoder.unwrap()));
}

#[test]
fn bad_batches_are_errors() {
    let b = small_batch(7);
    let mut cfg = tiny(Ptv3Mode::EncoderDecoder);
    cfg.in_channels = 4;
    let (_vs, m) = build(&cfg, 0);
    let e = m.forward(&b, &mut Rng::new(0), false).unwrap_err().to_string();
    assert!(e.contains("5 feature channels"), "{e}");
    // One point per sample cannot train BatchNorm at the deepest level.
    let one = PointBatch::from_parts(&[[0.0; 5]], &[[0, 0, 0]], &[1], Device::Cpu).unwrap();
    let (_vs, m) = build(&tiny(Ptv3Mode::EncoderDecoder), 0);
    assert!(m.forward(&one, &mut Rng::new(0), true).is_err());
    // …but it runs in eval mode (one short patch per level).
    let out = m.forward(&one, &mut Rng::new(0), false).unwrap();
    assert_eq!(out.decoder.unwrap().size(), vec![1, 32]);
    // Grids wider than 16 bits are refused.
    let wide = PointBatch::from_parts(&[[0.0; 5], [1.0; 5]], &[[0, 0, 0], [70_000, 0, 0]], &[2], Device::Cpu).unwrap();
    assert!(m.forward(&wide, &mut Rng::new(0), false).is_err());
}
