description: >-
  Oblique crossing: the intruder comes from the left (+y) of the own UAV, which flies
  east at 5 m/s, and crosses its route at an angle
  (closest approach 2.2 m at t = 31.1 s). Lateral maneuver.
own:
  position: [0.0, 0.0, 0.0]
  velocity: [5.0, 0.0, 0.0]
intruders:
  - position: [95.0, 123.0, 0.0]
    velocity: [2.0, -4.0, 0.0]
safety_distance: 25.0
horizon: 60.0
maneuver: lateral
