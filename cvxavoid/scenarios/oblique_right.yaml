description: >-
  Mirror image of oblique_left (y -> -y): the intruder comes from the right (-y) of the
  own UAV, which flies east at 5 m/s. Lateral maneuver; the optimal side should mirror too.
own:
  position: [0.0, 0.0, 0.0]
  velocity: [5.0, 0.0, 0.0]
intruders:
  - position: [95.0, -123.0, 0.0]
    velocity: [2.0, 4.0, 0.0]
safety_distance: 25.0
horizon: 60.0
maneuver: lateral
