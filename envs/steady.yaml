# The easy case: a uniform, steady flow along +x; the plume is a straight Gaussian stream (eq. 1).
name: steady
description: "Uniform steady flow along +x: a straight plume, the easy case"
region: [0.0, 100.0, 0.0, 100.0]
dt: 1.0
max_steps: 500
vehicle_speed: 1.0
success_radius: 2.0
lost_after: 60.0
flow:
  kind: uniform
  speed: 1.0
  direction_deg: [0.0, 0.0]
plume:
  model: filaments
  release_rate: 10.0
  max_age: 150.0
  initial_size: 0.5
  growth_rate: 0.02
  dispersion: 0.3
  spin_up: 80.0
source:
  x: [15.0, 45.0]
  y: [30.0, 70.0]
start:
  downstream: [20.0, 50.0]
  crosswind: [-10.0, 10.0]
sensor:
  threshold: 0.05
