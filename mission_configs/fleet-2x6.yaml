# Beyond the paper (docs/model.md, "Fleets"): 2 chargers, 6 static rUAVs on a 4 x 4 grid.
# The paper's Table I physics, as scenario-1..3; decisions (D) as there.
name: fleet-2x6
grid:
  rows: 4
  cols: 4
  cell_size_m: 10.0
chargers:
  count: 2                   # start cells: distinct, uniform each episode
ruavs:
  - cell: [0, 0]
  - cell: [0, 3]
  - cell: [1, 2]
  - cell: [2, 0]
  - cell: [3, 1]
  - cell: [3, 3]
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
  ruav_system_ids: [11, 12, 13, 14, 15, 16]
  ruav_altitude_m: 10.0
