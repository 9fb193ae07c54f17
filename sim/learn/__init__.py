"""Learners: tabular Q-learning (one charger, joint table) and the DQN family for fleets."""
