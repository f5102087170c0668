# A fixed rig written camera by camera: 4 x 190° fisheyes on the corners of a 10 cm square
# (rig frame Z-up, yaw 0 looks along rig +X), e.g. a small robot's four corner cameras.
type: fixed
description: 4 x 190 deg fisheyes at the corners of a 10 cm square, looking diagonally outward
cameras:
  - {name: front_left,  fov_deg: 190, position: [0.05, 0.05, 0.0],   yaw_deg: 45}
  - {name: rear_left,   fov_deg: 190, position: [-0.05, 0.05, 0.0],  yaw_deg: 135}
  - {name: rear_right,  fov_deg: 190, position: [-0.05, -0.05, 0.0], yaw_deg: 225}
  - {name: front_right, fov_deg: 190, position: [0.05, -0.05, 0.0],  yaw_deg: 315}
