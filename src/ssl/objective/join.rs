//! V^vis ⊆ V^o: every student (visible) loss voxel is one of the teacher's occupied voxels, because
//! both views share one grid and masking removes whole loss cells (spec §1.1, §1.4). The join is by
//! cell key, exact.
use crate::error::{Error, Result};
use std::collections::HashMap;

#[derive(Debug, Clone, PartialEq)]
pub struct VisJoin {
    /// Teacher row (in V^o) of each student row (in V^vis).
    pub vis_to_o: Vec<i64>,
    /// Student row of each teacher row, `u32::MAX` for masked voxels (V^mask = V^o \ V^vis).
    pub o_to_vis: Vec<u32>,
}

impl VisJoin {
    /// `t_keys`: keys of V^o; `s_keys`: keys of V^vis (unique within each).
    pub fn new(t_keys: &[i64], s_keys: &[i64]) -> Result<VisJoin> {
        let trow: HashMap<i64, usize> = t_keys.iter().enumerate().map(|(i, &k)| (k, i)).collect();
        let mut o_to_vis = vec![u32::MAX; t_keys.len()];
        let vis_to_o = s_keys
            .iter()
            .enumerate()
            .map(|(s, k)| {
                let t = *trow.get(k).ok_or_else(|| {
                    Error::runtime("a student voxel is not among the teacher's (V^vis ⊄ V^o): the views' grids differ")
                })?;
                o_to_vis[t] = s as u32;
                Ok(t as i64)
            })
            .collect::<Result<_>>()?;
        Ok(VisJoin { vis_to_o, o_to_vis })
    }

    /// Teacher voxel `o` is visible to the student.
    pub fn is_visible(&self, o: usize) -> bool {
        self.o_to_vis[o] != u32::MAX
    }

    /// The student row of a visible teacher voxel.
    pub fn student_row(&self, o: usize) -> Option<usize> {
        let s = self.o_to_vis[o];
        (s != u32::MAX).then_some(s as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joins_by_key_and_refuses_a_student_voxel_the_teacher_lacks() {
        let j = VisJoin::new(&[10, 11, 12, 13], &[12, 10]).unwrap();
        assert_eq!(j.vis_to_o, vec![2, 0]);
        assert_eq!(j.o_to_vis, vec![1, u32::MAX, 0, u32::MAX]);
        assert!(j.is_visible(0) && !j.is_visible(1));
        assert_eq!((j.student_row(2), j.student_row(3)), (Some(0), None));
        let e = VisJoin::new(&[10, 11], &[12]).unwrap_err();
        assert!(e.to_string().contains("V^vis ⊄ V^o"), "{e}");
    }
}
