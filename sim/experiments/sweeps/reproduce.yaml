# The sweep behind `tuav reproduce` (sim/experiments/reproduce.py): the paper's Fig. 3-5 and the results table.
# Seven settings: scenarios 1-3 at the paper's 35 W, scenario 1 also at 15, 25, 45 and 55 W;
# both training protocols from 5 seeds each; the four reference policies; 10,000 common
# evaluation episodes per setting. `tuav reproduce --seeds/--seed/--episodes/--eval-episodes`
# change seeds, training.episodes and evaluation on top of this file.
missions:
  scenario-1: ../../../mission_configs/scenario-1.yaml
  scenario-2: ../../../mission_configs/scenario-2.yaml
  scenario-3: ../../../mission_configs/scenario-3.yaml
cases:
  - {mission: scenario-1, radio.pt_w: 35.0}
  - {mission: scenario-2, radio.pt_w: 35.0}
  - {mission: scenario-3, radio.pt_w: 35.0}
  - {mission: scenario-1, radio.pt_w: 15.0}
  - {mission: scenario-1, radio.pt_w: 25.0}
  - {mission: scenario-1, radio.pt_w: 45.0}
  - {mission: scenario-1, radio.pt_w: 55.0}
learners: [paper, decay]
seeds: {start: 0, count: 5}
policies: [random, static, oracle, no-charge]
evaluation: {episodes: 10000, seed: 0}
