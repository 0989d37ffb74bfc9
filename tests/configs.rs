//! Every shipped config parses and validates (a row file that drifted from the schema fails here).
#[test]
fn all_pretrain_and_model_configs_load() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for e in std::fs::read_dir(dir.join("pretrain")).unwrap().flatten() {
        let p = e.path();
        if p.extension().map(|x| x == "yaml").unwrap_or(false) {
            ghostpoint::config::load::<ghostpoint::tasks::pretrain::PretrainConfig>(Some(&p), &["device=cpu".into()])
                .unwrap_or_else(|err| panic!("{}: {err}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 25, "{n} pretrain configs");
    // `--set data.dataroot=…`, as every row file's header suggests, works on a file that leaves
    // `data` at its default (before, the override built a `data` without its `type` tag: an error).
    let dos = dir.join("pretrain/dos.yaml");
    let c = ghostpoint::config::load::<ghostpoint::tasks::pretrain::PretrainConfig>(Some(&dos), &["data.dataroot=/x/y".into()])
        .unwrap();
    match c.data {
        ghostpoint::data::source::DataSource::Nuscenes(v) => assert_eq!(v.dataroot, std::path::PathBuf::from("/x/y")),
        other => panic!("{other:?}"),
    }
    let mut spunet = 0;
    for e in std::fs::read_dir(dir.join("model")).unwrap().flatten() {
        let m = ghostpoint::nn::ModelFile::load(&e.path()).unwrap_or_else(|err| panic!("{}: {err}", e.path().display()));
        spunet += matches!(m, ghostpoint::nn::ModelFile::Spunet(_)) as usize;
    }
    assert_eq!(spunet, 2, "spunet-nuscenes.yaml and spunet-waymo.yaml");
    // Every detection config, the CNN ones with the grid their header states.
    let mut cnn = Vec::new();
    for sub in ["detect", "evidence"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap().flatten() {
            let p = e.path();
            if sub == "evidence" && !p.ends_with("detect.yaml") {
                continue;
            }
            let c = ghostpoint::config::load::<ghostpoint::tasks::detect::DetectConfig>(Some(&p), &["device=cpu".into()])
                .unwrap_or_else(|err| panic!("{}: {err}", p.display()));
            if let ghostpoint::det::config::EncoderConfig::Spunet(s) = &c.model.encoder {
                let g = c.model.grid();
                cnn.push((p.file_name().unwrap().to_string_lossy().to_string(), s.voxel_size, g.width, s.bev_channels()));
            }
        }
    }
    cnn.sort_by(|a, b| a.0.cmp(&b.0));
    assert_eq!(
        cnn,
        vec![
            ("centerpoint-nuscenes.yaml".to_string(), [0.075, 0.075, 0.2], 180, 256),
            ("tiny-spunet-waymo.yaml".to_string(), [0.1, 0.1, 0.15], 188, 256),
            ("tiny-spunet.yaml".to_string(), [0.1, 0.1, 0.2], 128, 256),
        ]
    );
}
