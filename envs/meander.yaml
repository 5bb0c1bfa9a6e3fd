# Strong meandering: four times the corner noise of 'paper' and a slower mean flow, so the plume snakes and breaks up.
name: meander
description: "Strong meandering: stronger corner noise, slower mean flow, wider direction spread"
region: [0.0, 100.0, 0.0, 100.0]
dt: 1.0
max_steps: 600
vehicle_speed: 1.0
success_radius: 2.0
lost_after: 80.0
flow:
  kind: farrell
  speed: 0.7
  direction_deg: [-30.0, 30.0]
  grid: [21, 21]
  diffusivity: [4.0, 4.0]
  noise_gain: 1.2                  # corner noise std = 0.85 m/s
  noise_damping: 0.1
  noise_bandwidth: 0.2
  substeps: 6
plume:
  model: filaments
  release_rate: 10.0
  max_age: 180.0
  initial_size: 0.5
  growth_rate: 0.02
  dispersion: 0.4
  spin_up: 90.0
source:
  x: [15.0, 45.0]
  y: [30.0, 70.0]
start:
  downstream: [15.0, 40.0]
  crosswind: [-10.0, 10.0]
sensor:
  threshold: 0.05
