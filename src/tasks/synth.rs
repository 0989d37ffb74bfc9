//! `ghostpoint synth`: simulate the occlusion-heavy synthetic world and write it as a nuScenes tree.
use crate::error::Result;
use crate::util::files;
use ghostpoint_synth::nuscenes_tree::tables_only::{write_tables_only, TablesSpec};
use ghostpoint_synth::nuscenes_tree::{write_tree, TreeSpec, TreeSummary};
use ghostpoint_synth::synth::SynthConfig;
use std::path::Path;
use std::time::Instant;

/// Generate the tree; also writes `<out>/synth.json` (the config and what was written).
pub fn run(spec: &TreeSpec) -> Result<(TreeSummary, f64)> {
    let n = spec.sim.scenes as u64;
    let bar = crate::util::progress::bar(n, "synth");
    let t0 = Instant::now();
    let summary = write_tree(spec, &bar)?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    files::write_json_atomic(
        spec.out.join("synth.json"),
        &serde_json::json!({"version": spec.version, "config": spec.sim, "summary": summary, "seconds": secs, "ghostpoint_version": env!("CARGO_PKG_VERSION")}),
    )?;
    Ok((summary, secs))
}

/// `--tables-only`: the tables of `sim.scenes` scenes of `sim.scene_seconds` (2 keyframes a second,
/// `sim.sweeps_per_keyframe` sweeps between) with `objects` objects each, without ray casting.
pub fn tables_only(out: &Path, version: &str, sim: &SynthConfig, objects: usize) -> Result<(TreeSummary, f64)> {
    let t0 = Instant::now();
    let summary = write_tables_only(&TablesSpec {
        out: out.to_path_buf(),
        version: version.to_string(),
        seed: sim.seed,
        scenes: sim.scenes,
        keyframes_per_scene: ((sim.scene_seconds * 2.0).round() as usize).max(1),
        sweeps_per_keyframe: sim.sweeps_per_keyframe,
        objects_per_scene: objects,
    })?;
    Ok((summary, t0.elapsed().as_secs_f64()))
}
