//! Neural-network components in plain libtorch (tch): the sparse 3-D operators (voxel hashing,
//! space-filling-curve serialization, kernel maps, sparse convolution, segment reductions, serialized
//! patch attention) and Point Transformer V3 built from them.
pub mod attention;
pub mod kmap;
pub mod layers;
pub mod ptv3;
pub mod segment;
pub mod serialize;
pub mod span;
pub mod spconv;
pub mod spunet;
pub mod voxel;

/// A network config file of its own (`configs/model/*.yaml`, `ghostpoint model --config`): a file with
/// `type: spunet` at its top level is the sparse CNN, any other is PTv3.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelFile {
    Ptv3(ptv3::Ptv3Config),
    Spunet(spunet::SpUnetConfig),
}

impl ModelFile {
    pub fn load(path: &std::path::Path) -> crate::error::Result<Self> {
        Ok(if spunet::is_spunet_file(path)? {
            ModelFile::Spunet(crate::config::load(Some(path), &[])?)
        } else {
            ModelFile::Ptv3(crate::config::load(Some(path), &[])?)
        })
    }
}
