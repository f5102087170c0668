# The paper's HM3D training/test rig: 4 cameras, random relative poses, FOV ~ U[160°, 360°].
# Re-drawn for every group from the group's seed.
type: random
description: 4 cameras, FOV uniform in [160, 360] deg, centres uniform in a 10 cm ball, orientations uniform on SO(3)
num_cameras: 4
fov_deg: [160, 360]
radius: 0.1
rotation: uniform
