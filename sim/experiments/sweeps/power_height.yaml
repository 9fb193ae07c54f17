# Worked example of docs/sweeps.md: flying-time gain over transmit power x charger height,
# two learners (the paper's protocol and the improved `decay`), 5 seeds, scenario 1.
#   tuav sweep sim/experiments/sweeps/power_height.yaml --out runs/power-height
#   python -m sim.experiments.sweeps.plot runs/power-height/results.csv docs/sweeps_power_height.png
missions:
  scenario-1: ../../../mission_configs/scenario-1.yaml
grid:
  radio.pt_w: [15.0, 25.0, 35.0, 45.0, 55.0]
  radio.separation_m: [0.5, 1.0, 2.0]   # the charger's height above the rUAVs, h
learners: [paper, decay]
seeds: {start: 0, count: 5}
policies: [random, static, oracle, no-charge]
evaluation: {episodes: 10000, seed: 0}
