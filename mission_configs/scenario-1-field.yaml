# Scenario 1 on the map: scenario-1.yaml with its grid placed by latitude and longitude. The grid's
# south-west corner is PX4 SIH's default home (47.397742, 8.545594, 489.4 m AMSL; the mock vehicle's
# too), where the EKF origin of a vehicle booted there lies, so the cells land where scenario-1's
# origin_ned_m [0, 0] puts them. ArduCopter SITL's default home is elsewhere (Canberra): start it with
# --home 47.397742,8.545594,489.4,0 to fly this mission. Same name and fingerprint as scenario-1, so
# the shipped scenario-1 policy flies it.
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
  origin:                         # the grid's south-west corner on the map (docs/field.md)
    lat: 47.397742
    lon: 8.545594
    heading_deg: 0.0              # rows grow north, columns east
    alt_m: 10.0                   # the rUAVs' altitude above home; the charger flies at this + separation
    alt_ref: home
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
fence:                            # the autopilot's own fence: the grid + geofence_margin_m, altitude_max_m
  action: rtl                     # on a breach: rtl | land | report
  after_flight: restore           # restore the autopilot's fence as it was | remove the polygon | keep
