//! Neural-network components in plain libtorch (tch): the sparse 3-D operators (voxel hashing,
//! space-filling-curve serialization, kernel maps, sparse convolution, segment reductions, serialized
//! patch attention) and Point Transformer V3 built from them.
pub mod attention;
pub mod kmap;
pub mod layers;
pub mod ptv3;
pub mod segment;
pub mod serialize;
pub mod spconv;
pub mod spunet;
pub mod voxel;
