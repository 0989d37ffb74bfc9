//! Segmentation transfer (`probe --task semseg`, `finetune --task semseg`): per-point features of the
//! encoder ([`head`]: the up-cast level features gathered back to the grid-sampled points), a linear
//! or lightweight-decoder head over the 16 lidarseg challenge classes, cross-entropy + Lovász-softmax
//! ([`loss`]), and labels for every point of the keyframe file ([`labels`]).
pub mod head;
pub mod labels;
pub mod loss;
