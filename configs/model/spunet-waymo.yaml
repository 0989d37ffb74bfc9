# CenterPoint's sparse CNN backbone for Waymo, OpenPCDet's VoxelResBackBone8x (waymo centerpoint.yaml):
# 0.1 × 0.1 × 0.15 m voxels over [-75.2, 75.2]² × [-2, 4], 5 points a voxel, 150,000 voxels.
type: spunet
in_channels: 5
voxel_size: [0.1, 0.1, 0.15]
point_cloud_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
max_points_per_voxel: 5
max_voxels: 150000
