# The paper's 2D-3D-S zero-shot rig: 4 x 220° on a horizontal ring of radius 20 mm, looking outward
# (camera k at azimuth 90°·k), so adjacent cameras are 20·sqrt(2) mm apart.
type: ring
description: 4 x 220 deg ring, radius 20 mm, 90 deg apart, level, looking outward
num_cameras: 4
fov_deg: 220
radius: 0.02
