name: simulation3
description: >
  The paper's Simulation III (Table 3): four identical UAVs at 5 m/s from the y axis, r_n = 5 s
  (r = 5 |v_r| per pair), vertical maneuvers, priority UAV1 > UAV2 > UAV3 > UAV4. Targets are
  Table 3's (x = 150 m; the paper's Fig. 13 draws x = 200 m). All at one flight level (z = 0).
normalized_safety: 5.0
maneuver: vertical
uavs:
  - {name: UAV1, start: [0.0, 150.0, 0.0], end: [150.0, 0.0, 0.0], speed: 5.0}
  - {name: UAV2, start: [0.0, 100.0, 0.0], end: [150.0, 150.0, 0.0], speed: 5.0}
  - {name: UAV3, start: [0.0, 50.0, 0.0], end: [150.0, 50.0, 0.0], speed: 5.0}
  - {name: UAV4, start: [0.0, 0.0, 0.0], end: [150.0, 100.0, 0.0], speed: 5.0}
