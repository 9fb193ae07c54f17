# Beyond the paper (docs/model.md, "Fleets"): 3 chargers, 20 static rUAVs on a 10 x 10 grid
# (cells 4, 6, 7, 8, 9, 11, 12, 19, 27, 30, 41, 46, 50, 53, 55, 64, 68, 70, 74, 83; index = row x 10 + col).
# The paper's Table I physics; decisions (D) as in scenario-1.
name: city-10x10
grid:
  rows: 10
  cols: 10
  cell_size_m: 10.0
chargers:
  count: 3
ruavs:
  - cell: [0, 4]
  - cell: [0, 6]
  - cell: [0, 7]
  - cell: [0, 8]
  - cell: [0, 9]
  - cell: [1, 1]
  - cell: [1, 2]
  - cell: [1, 9]
  - cell: [2, 7]
  - cell: [3, 0]
  - cell: [4, 1]
  - cell: [4, 6]
  - cell: [5, 0]
  - cell: [5, 3]
  - cell: [5, 5]
  - cell: [6, 4]
  - cell: [6, 8]
  - cell: [7, 0]
  - cell: [7, 4]
  - cell: [8, 3]
radio:
  pt_w: 35.0                 # transmit power
  gt_dbi: 25.0               # transmitter antenna gain
  gr_dbi: 25.0               # receiver antenna gain
  freq_hz: 25.0e+9           # charging wave frequency
  efficiency: 1.0            # full RF-to-DC conversion, as the paper assumes
  separation_m: 1.0          # (D) charger altitude above the rUAVs
battery:
  capacity_wh: 100.0
  consumption_w: 50.0
  reserve_wh: 20.0           # (D) an rUAV below this leaves the network
  init_range_wh: [60.0, 100.0]
  levels: 5                  # observed battery levels
step_s: 20.0                 # time step T
reward:
  mu: 100.0                  # per Wh harvested
  nu: -50.0                  # per rUAV that leaves in the step
qlearning:                   # the paper's protocol
  episodes: 50000
  eps_zero_episode: 40000    # epsilon linear from 1 to 0 at this episode
  alpha: 0.4
  gamma: 0.95
deployment:                  # fleets fly offline only (the companion flies one charger); defaults apply
  ruav_system_ids: [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30]
  ruav_altitude_m: 10.0
