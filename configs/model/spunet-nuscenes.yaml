# CenterPoint's sparse CNN backbone for nuScenes, OpenPCDet's VoxelResBackBone8x
# (cbgs_voxel0075_res3d_centerpoint.yaml): 0.075 × 0.075 × 0.2 m voxels over [-54, 54]² × [-5, 3],
# 10 points a voxel, mean VFE; 2,695,312 parameters at 5 input features.
type: spunet
in_channels: 5
voxel_size: [0.075, 0.075, 0.2]
point_cloud_range: [-54.0, -54.0, -5.0, 54.0, 54.0, 3.0]
max_points_per_voxel: 10
max_voxels: 160000
