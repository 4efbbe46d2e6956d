description: >-
  Perpendicular crossing resolved in the vertical channel: own UAV east at 5 m/s at 50 m,
  intruder north at 5 m/s at 52 m; both reach (150, 0) at t = 30 s. Vertical maneuver.
own:
  position: [0.0, 0.0, 50.0]
  velocity: [5.0, 0.0, 0.0]
intruders:
  - position: [150.0, -150.0, 52.0]
    velocity: [0.0, 5.0, 0.0]
safety_distance: 20.0
horizon: 60.0
maneuver: vertical
