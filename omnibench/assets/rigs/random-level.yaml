# The demo rig: like `random` (4 cameras, FOV uniform in [160°, 360°], centres uniform in a 10 cm
# ball) but upright, as real robot rigs are: each camera's yaw is uniform, its pitch and roll uniform
# within ±10°. Used by the demo-train/demo-test presets; the paper's hm3d-* presets keep `random`.
type: random
description: 4 cameras, FOV uniform in [160, 360] deg, centres uniform in a 10 cm ball, upright (uniform yaw, pitch/roll within +-10 deg)
num_cameras: 4
fov_deg: [160, 360]
radius: 0.1
rotation: level
max_tilt_deg: 10
