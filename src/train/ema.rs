//! The EMA teacher: θ̃ ← m θ̃ + (1 − m) θ over every variable, paired by name (not by order), under
//! no_grad. Also copies running statistics (BatchNorm buffers) the same way.
use crate::error::{Error, Result};
use tch::nn::VarStore;

/// Check that two stores have the same variable names and shapes.
pub fn check_same_tree(teacher: &VarStore, student: &VarStore) -> Result<()> {
    let t = teacher.variables();
    let s = student.variables();
    if t.len() != s.len() {
        return Err(Error::runtime(format!("teacher has {} variables, student {}", t.len(), s.len())));
    }
    for (k, v) in &s {
        match t.get(k) {
            None => return Err(Error::runtime(format!("teacher lacks variable {k}"))),
            Some(tv) if tv.size() != v.size() => {
                return Err(Error::runtime(format!("variable {k}: teacher {:?}, student {:?}", tv.size(), v.size())))
            }
            _ => {}
        }
    }
    Ok(())
}

/// θ̃ ← m θ̃ + (1 − m) θ.
pub fn ema_update(teacher: &VarStore, student: &VarStore, m: f64) {
    let s = student.variables();
    tch::no_grad(|| {
        for (k, mut tv) in teacher.variables() {
            if let Some(sv) = s.get(&k) {
                if m >= 1.0 {
                    continue;
                }
                let _ = tv.g_mul_scalar_(m).g_add_(&(sv * (1.0 - m)));
            }
        }
    });
}

/// θ̃ ← θ.
pub fn copy_into(teacher: &VarStore, student: &VarStore) {
    let s = student.variables();
    tch::no_grad(|| {
        for (k, mut tv) in teacher.variables() {
            if let Some(sv) = s.get(&k) {
                tv.copy_(sv);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Kind, Tensor};

    #[test]
    fn momentum_one_keeps_teacher_and_half_averages() {
        let build = |seed: i64| {
            tch::manual_seed(seed);
            let vs = VarStore::new(tch::Device::Cpu);
            let _ = nn::linear(vs.root() / "a", 4, 2, Default::default());
            vs
        };
        let (t, s) = (build(1), build(2));
        check_same_tree(&t, &s).unwrap();
        let before = t.variables()["a.weight"].copy();
        ema_update(&t, &s, 1.0);
        assert!(t.variables()["a.weight"].equal(&before));
        ema_update(&t, &s, 0.5);
        let want: Tensor = (&before + &s.variables()["a.weight"]) * 0.5;
        assert!((t.variables()["a.weight"].shallow_clone() - want).abs().max().double_value(&[]) < 1e-6);
        copy_into(&t, &s);
        assert!(t.variables()["a.weight"].equal(&s.variables()["a.weight"]));
        let _ = Kind::Float;
    }
}
