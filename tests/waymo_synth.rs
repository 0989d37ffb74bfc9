use ghostpoint::data::synth::{simulate_scene, Occlusion, SynthConfig};
#[test]
fn baseline_hash() {
    let cfg = SynthConfig { seed: 5, scenes: 2, scene_seconds: 0.5, sweeps_per_keyframe: 1, beams: 32, beam_drop: 0.1, occlusion: Occlusion::Heavy };
    let mut h: u64 = 1469598103934665603;
    let mut mix = |v: u64| { h = (h ^ v).wrapping_mul(1099511628211); };
    for k in 0..2 {
        let s = simulate_scene(&cfg, k).unwrap();
        for f in &s.frames {
            for p in &f.points { for v in p.xyz { mix(v.to_bits() as u64) } mix(p.intensity.to_bits() as u64); mix(p.ring as u64); mix(p.category as u64); mix(p.instance as u64); }
            for o in &f.objects { mix(o.num_lidar_pts as u64); mix(o.visibility.to_bits() as u64); mix(o.bbox.center[0].to_bits()); }
        }
    }
    eprintln!("BASELINE_HASH {h:016x}");
}
