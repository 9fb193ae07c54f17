# Beyond the paper (docs/model.md, "Fleets"): 1 charger, moving rUAVs on a 5 x 5 grid.
# (D) on a path the cell during step t is path[(t // every) % len(path)]; a random walk moves with
# probability p each step to a uniform neighbouring cell (skipped off the grid or onto an occupied cell).
name: mobile-5x5
grid:
  rows: 5
  cols: 5
  cell_size_m: 10.0
ruavs:
  - cell: [0, 0]
    mobility: path
    path: [[0, 0], [0, 1], [0, 2], [1, 2], [1, 1], [1, 0]]
    every: 3
  - cell: [4, 4]
    mobility: path
    path: [[4, 4], [3, 4], [3, 3], [4, 3]]
    every: 5
  - cell: [2, 2]
    mobility: random_walk
    p: 0.1
  - cell: [4, 0]                # static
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
  ruav_system_ids: [11, 12, 13, 14]
  ruav_altitude_m: 10.0
