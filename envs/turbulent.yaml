# Turbulent: the paper's task in a flow whose centreline swings slowly over many plume widths, with thin filaments,
# so that a vehicle on the time-mean centreline reads nothing most of the time (intermittency <= 0.4 from 20 m).
name: turbulent
description: "Intermittent: slow, strong centreline meander (several plume widths) and thin filaments"
region: [0.0, 100.0, 0.0, 100.0]   # x_min, x_max, y_min, y_max [m]
dt: 1.0                            # env step [s]
max_steps: 500                     # truncation (outcome 'timeout')
vehicle_speed: 1.0                 # [m/s] over ground
success_radius: 2.0                # [m]
lost_after: 60.0                   # [s] without a detection -> 'lost'
vehicles_per_plume: 1
flow:
  kind: farrell
  speed: 1.0                       # mean flow [m/s]
  direction_deg: [-20.0, 20.0]     # drawn per plume [deg from +x]
  grid: [21, 21]                   # nodes over the region (5 m spacing)
  diffusivity: [2.0, 2.0]          # [m^2/s]
  noise_gain: 2.0                  # corner noise std = 2.0*sqrt(0.05/0.4) = 0.71 m/s
  noise_damping: 0.1
  noise_bandwidth: 0.05            # [rad/s]: slow swings (period ~ 2 min), so the whole centreline meanders
  substeps: 3                      # FTCS stability needs h <= 0.34 s here
plume:
  model: filaments
  release_rate: 10.0               # filaments per second (paper: 10 per time unit)
  max_age: 150.0                   # [s]; ring capacity = 1500 filaments per plume
  initial_size: 0.5                # [m]
  growth_rate: 0.005               # filament variance growth [m^2/s]: filaments stay thin
  dispersion: 0.1                  # random walk [m/sqrt(s)]: the instantaneous plume stays narrow
  amount: 1.0
  spin_up: 80.0                    # [s] simulated before t = 0 (the plume reaches 50 m downstream)
source:                            # the source is drawn uniformly in this box [m]
  x: [15.0, 45.0]
  y: [25.0, 75.0]
start:                             # the vehicle starts downstream of the source, where the plume can be met
  downstream: [20.0, 50.0]         # [m] along the plume's mean flow
  crosswind: [-10.0, 10.0]         # [m]
  margin: 2.0
sensor:
  threshold: 0.05                  # detection threshold [concentration]
  concentration_noise: 0.0
  flow_noise: 0.0
reward:                            # eq. 28
  detection: 1.0
  no_detection: 0.0
  found: 100.0
  lost: -100.0
  out: -100.0
