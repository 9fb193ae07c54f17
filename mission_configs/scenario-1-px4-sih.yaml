# Scenario 1 for PX4 SIH: scenario-1.yaml plus PX4 SIH's measured hover error and hop between cells
# (the `hover_error` and `transit` sections, docs/model.md). Same name and fingerprint, so the shipped
# scenario-1 policy flies it; the companion and the rUAV emulator ignore both sections.
name: scenario-1
grid:
  rows: 3
  cols: 3
  cell_size_m: 10.0          # cell side L
ruavs:                       # hotspot drones, (row, col); rows grow north, columns east
  - cell: [0, 0]
  - cell: [0, 2]
  - cell: [2, 1]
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
deployment:
  ruav_system_ids: [11, 12, 13]   # MAVLink system id of each rUAV, in the order above
  origin_ned_m: [0.0, 0.0]        # grid's south-west corner in the autopilot's local NED frame
  ruav_altitude_m: 10.0           # charger flies at this + radio.separation_m
  # The charger's limits (the mock sets PX4 MPC_XY_VEL_MAX / MPC_ACC_HOR_MAX or ArduPilot
  # WPNAV_SPEED / WPNAV_ACCEL from them; on a real vehicle set those to match). The model moves
  # between cells at once; a one-cell hop takes ~2.2 s at these limits (3.2 s at 8 m/s, 4 m/s2),
  # and scenario-2/3's policies move almost every step, so slower chargers lose harvest in transit.
  max_speed_m_s: 12.0
  max_accel_m_s2: 8.0
  start_cell: null                # null: the cell nearest the charger after takeoff
  on_end: land                    # land | hold
failsafe:
  heartbeat_timeout_s: 1.5        # autopilot heartbeat lost -> stop commanding
  resume_after_link_loss: true    # re-enter OFFBOARD/GUIDED once the link is back and stable
  link_stable_s: 2.0
  ruav_telemetry_timeout_s: 5.0   # a silent rUAV counts as gone (level 0)
  geofence_margin_m: 2.0          # setpoints are clamped to the grid plus this margin
  altitude_min_m: 2.0
  altitude_max_m: 50.0
  command_retries: 3              # COMMAND_LONG resends without an ACK, then fail
  command_timeout_s: 1.0
# (D) Measured with `tuav hover-error --mission mission_configs/scenario-1.yaml` on 15 calibration
# flights of PX4 SIH (v1.16.0-alpha0, ../shared/sitl) at 5x: a whole `make sitl-accuracy` run on PX4
# (scenario-1, -2 and -3, five battery sets each, 2026-12-19 18:42 UTC), none of them in
# results/sitl_accuracy.md. (The first calibration, on five flights with 33 hops, had hops 0.4-0.7 s
# shorter: single hops scatter, sd 1.7 s for a diagonal one; each flight's own vertical mean ranged
# from -0.015 to +0.065 m: PX4 SIH's hover differs from flight to flight, docs/end-to-end.md.)
# Hover: 42963 samples, 2143 s of 3663 s of episode (15 s after each setpoint change left out);
# horizontal offset median 0.280 m, p95 0.705 m; vertical |offset| median 0.091 m, p95 0.265 m.
hover_error:
  horizontal_rms_m: 0.376         # sqrt(E[dn^2 + de^2]), isotropic normal
  vertical_mean_m: 0.027          # up: the charger hovers this much above its setpoint on average
  vertical_sd_m: 0.131
  measured_on: "PX4 SIH 5x, tuav hover-error, 15 calibration flights (2026-12-19)"
# Hops: 18 orthogonal, 67 diagonal, at the mission's 12 m/s and 8 m/s2 (set on the autopilot).
transit:
  orthogonal_lost_s: 2.97         # seconds of the new cell's power a one-cell hop costs
  orthogonal_kept_s: 0.86         # seconds of the old cell's power still received on the way
  diagonal_lost_s: 3.59
  diagonal_kept_s: 0.76
  measured_on: "PX4 SIH 5x, tuav hover-error, 15 calibration flights (2026-12-19)"
